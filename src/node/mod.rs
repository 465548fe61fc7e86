//! Node decision logic (no ROS types): parameters, rest detection, the episode state machine,
//! pre-publication checks, and building the policy from parameters.

pub mod build_policy;
pub mod episode;
pub mod params;
pub mod rest;
pub mod safety;
