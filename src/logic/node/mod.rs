//! The policy node's decision logic, shared by the live node and `replay` (no DDS, no clock of
//! its own): parameters, rest detection, the episode state machine, joint-state tracking,
//! candidate selection through the safety checks, markers, building the policy from
//! parameters, and [`core::NodeCore`], which ties them together.

pub mod build_policy;
pub mod core;
pub mod episode;
pub mod execution_result;
pub mod inputs;
pub mod markers;
pub mod params;
pub mod rest;
pub mod select;
