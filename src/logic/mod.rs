//! Decision logic shared by live and offline use, above the plain core and below the adapters:
//! the policy node's core (episode state machine, rest, staleness, candidate choice), the
//! planner bridge's core, and keyframes for training data. Times are passed in; nothing here
//! talks DDS or opens a file format.

pub mod bridge;
pub mod cloud_input;
pub mod data;
pub mod diagnostics;
pub mod halt;
pub mod node;
pub mod params;
