//! The plain core: point clouds, poses, kinematics, network layers, the PDFactor model,
//! diffusion, text encoders, safety checks and motion planning. Plain Rust: no ROS message
//! types, no DDS, no file formats of ROS.

pub mod cloud;
pub mod diffusion;
pub mod frames;
pub mod kinematics;
pub mod model;
pub mod nn;
pub mod planning;
pub mod policy;
pub mod pose;
pub mod safety;
pub mod text;
