//! The message structs of `crate::msgs` as ros2-client messages. The structs themselves know
//! nothing of DDS; this is where they become publishable and subscribable.

use ros2_client::{Message, MessageTypeName};

use crate::msgs::control::{
    Float64, FollowJointTrajectoryFeedback, FollowJointTrajectoryGoal, FollowJointTrajectoryResult,
    JointTrajectory, JointTrajectoryPoint,
};
use crate::msgs::diagnostics::{DiagnosticArray, DiagnosticStatus, KeyValue};
use crate::msgs::operator::{Bool, TriggerRequest, TriggerResponse};
use crate::msgs::tf::{Clock, TfMessage, Transform, TransformStamped};
use crate::msgs::{
    ColorRGBA, CompressedImage, Duration, Empty, Header, JointState, KeyframeAction, Marker,
    MarkerArray, MeshFile, Point, PointCloud2, PointField, PolicyStatus, Pose, PoseStamped,
    Quaternion, RosType, StringMsg, Time, UvCoordinate, Vector3,
};

macro_rules! ros_message {
    ($($t:ty),* $(,)?) => { $(impl Message for $t {})* };
}

ros_message!(
    Time,
    Duration,
    Header,
    StringMsg,
    Empty,
    ColorRGBA,
    Point,
    Vector3,
    Quaternion,
    Pose,
    PoseStamped,
    PointField,
    PointCloud2,
    JointState,
    CompressedImage,
    UvCoordinate,
    MeshFile,
    Marker,
    MarkerArray,
    KeyframeAction,
    PolicyStatus,
    JointTrajectoryPoint,
    JointTrajectory,
    Float64,
    FollowJointTrajectoryGoal,
    FollowJointTrajectoryResult,
    FollowJointTrajectoryFeedback,
    Bool,
    TriggerRequest,
    TriggerResponse,
    Transform,
    TransformStamped,
    TfMessage,
    Clock,
    KeyValue,
    DiagnosticStatus,
    DiagnosticArray,
);

/// The DDS type name of a message struct, from its one [`RosType::TYPE_NAME`].
pub fn type_name_of<T: RosType>() -> MessageTypeName {
    MessageTypeName::new(T::package(), T::name())
}
