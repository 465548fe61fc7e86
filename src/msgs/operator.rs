//! The operator's controls: std_msgs/Bool on the stop topic and std_srvs/Trigger for the
//! `~/pause` and `~/resume` services of node and bridge.

use serde::{Deserialize, Serialize};

use super::{ros_type, RosType};

/// std_msgs/Bool
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Bool {
    pub data: bool,
}

/// std_srvs/Trigger request. An empty ROS 2 message carries one placeholder byte on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TriggerRequest {
    pub structure_needs_at_least_one_member: u8,
}

/// std_srvs/Trigger response.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TriggerResponse {
    pub success: bool,
    pub message: String,
}

ros_type!(
    Bool => "std_msgs/msg/Bool",
    TriggerRequest => "std_srvs/srv/Trigger_Request",
    TriggerResponse => "std_srvs/srv/Trigger_Response",
);
