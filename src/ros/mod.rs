//! ROS 2 wiring (ros2-client): message structs, conversions to the core types, and the node.

pub mod bridge_msgs;
pub mod bridge_node;
pub mod convert;
pub mod core;
pub mod inputs;
pub mod markers;
pub mod msgs;
pub mod node;
pub mod play;
