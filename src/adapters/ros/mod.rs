//! The ROS 2 edge (ros2-client): the policy node and the planner bridge over DDS, and `play`
//! (a bag published on its topics). Everything else the nodes do lives in `crate::logic`.

pub mod bridge_node;
pub mod clock;
pub mod dds;
pub mod diagnostics;
pub mod fatal;
pub mod messages;
pub mod play;
pub mod policy_node;
pub mod transforms;
