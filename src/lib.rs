//! pdfactor: the PDFactor manipulation policy (policy diffusion field over tri-perspective
//! planes) as a library, and the ROS 2 edge that runs it as a node on a UR5 workcell.
//!
//! Layers, each using only those listed before it (`tests/layering.rs` checks this):
//! 1. [`core`]: clouds, poses, kinematics, network layers, the model, diffusion, text encoders,
//!    safety checks and motion planning; plain Rust, no ROS types.
//! 2. [`msgs`]: the ROS 2 message structs (serde, CDR) with their type names, and conversions
//!    between them and the core types; no DDS.
//! 3. [`logic`]: decision logic shared by live and offline use: the policy node's core, the
//!    planner bridge's core, keyframes; the time is passed in.
//! 4. [`adapters`]: the ROS 2 edge (ros2-client), rosbag2 files, replay and extract.
//!
//! The binary (`src/main.rs`) sits on top.

pub mod adapters;
pub mod core;
pub mod logic;
pub mod msgs;
