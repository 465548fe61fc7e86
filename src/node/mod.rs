//! Node decision logic (no ROS types): parameters, rest detection, the episode state machine.

pub mod episode;
pub mod params;
pub mod rest;
