//! pdfactor: the PDFactor manipulation policy (policy diffusion field over tri-perspective
//! planes) as a library, plus the ROS 2 wiring that runs it as a node on a UR5 workcell.
//!
//! Core modules (`cloud`, `pose`, `model`, `diffusion`, `policy`, `kinematics`, `node`) know
//! nothing of ROS; `ros` converts messages to and from these plain types at the edge.

pub mod cloud;
pub mod bag;
pub mod bridge;
pub mod diffusion;
pub mod kinematics;
pub mod model;
pub mod node;
pub mod policy;
pub mod pose;
pub mod replay;
pub mod ros;
pub mod safety;
pub mod text;
pub mod train;
