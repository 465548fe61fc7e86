//! tf2_msgs/TFMessage (on `/tf` and `/tf_static`) and rosgraph_msgs/Clock (on `/clock`).

use serde::{Deserialize, Serialize};

use super::{ros_type, Header, Quaternion, RosType, Time, Vector3};

/// geometry_msgs/Transform: `parent_from_child` of a TransformStamped.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// geometry_msgs/TransformStamped: header.frame_id is the parent.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// tf2_msgs/TFMessage
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// rosgraph_msgs/Clock
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Clock {
    pub clock: Time,
}

ros_type!(
    Transform => "geometry_msgs/msg/Transform",
    TransformStamped => "geometry_msgs/msg/TransformStamped",
    TfMessage => "tf2_msgs/msg/TFMessage",
    Clock => "rosgraph_msgs/msg/Clock",
);

/// tf2's fixed topics.
pub const TOPIC_TF: &str = "/tf";
pub const TOPIC_TF_STATIC: &str = "/tf_static";
