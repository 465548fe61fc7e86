//! Serde structs for every ROS 2 message the node touches, field for field in the order of
//! the .msg definitions (CDR is positional). Checked against bytes serialised by rclpy in
//! `tests/cdr_fixtures.rs`.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

pub mod control;
pub mod convert;
pub mod diagnostics;
pub mod operator;
pub mod tf;

/// A message struct with its ROS 2 type name (`package/msg/Name`): the one list of type names
/// that bag decoding, bag writing and the DDS topics all use.
pub trait RosType: DeserializeOwned + Serialize {
    const TYPE_NAME: &'static str;
    /// The package part of [`Self::TYPE_NAME`].
    fn package() -> &'static str {
        Self::TYPE_NAME.split('/').next().unwrap_or_default()
    }
    /// The name part of [`Self::TYPE_NAME`].
    fn name() -> &'static str {
        Self::TYPE_NAME.rsplit('/').next().unwrap_or_default()
    }
}

macro_rules! ros_type {
    ($($t:ty => $n:literal),* $(,)?) => { $(impl RosType for $t { const TYPE_NAME: &'static str = $n; })* };
}
pub(crate) use ros_type;

/// builtin_interfaces/Time
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn from_nanos(ns: i64) -> Self {
        Self {
            sec: ns.div_euclid(1_000_000_000) as i32,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        }
    }
    pub fn to_nanos(self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }
}

/// builtin_interfaces/Duration
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Duration {
    pub sec: i32,
    pub nanosec: u32,
}

/// std_msgs/Header
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// std_msgs/String
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StringMsg {
    pub data: String,
}

/// std_msgs/Empty (rosidl adds one dummy byte so the struct is not empty).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Empty {
    #[serde(default)]
    pub structure_needs_at_least_one_member: u8,
}

/// std_msgs/ColorRGBA
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ColorRGBA {
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub a: f32,
}

/// geometry_msgs/Point
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// geometry_msgs/Vector3
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// geometry_msgs/Quaternion
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}

/// geometry_msgs/Pose
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// geometry_msgs/PoseStamped
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// sensor_msgs/PointField
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PointField {
    pub name: String,
    pub offset: u32,
    pub datatype: u8,
    pub count: u32,
}

/// sensor_msgs/PointCloud2
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PointCloud2 {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
    pub is_dense: bool,
}

/// sensor_msgs/JointState
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

/// sensor_msgs/CompressedImage (part of visualization_msgs/Marker since Iron).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// visualization_msgs/UVCoordinate
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct UvCoordinate {
    pub u: f32,
    pub v: f32,
}

/// visualization_msgs/MeshFile
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MeshFile {
    pub filename: String,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// visualization_msgs/Marker (Jazzy layout).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Marker {
    pub header: Header,
    pub ns: String,
    pub id: i32,
    #[serde(rename = "type")]
    pub type_: i32,
    pub action: i32,
    pub pose: Pose,
    pub scale: Vector3,
    pub color: ColorRGBA,
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub points: Vec<Point>,
    pub colors: Vec<ColorRGBA>,
    pub texture_resource: String,
    pub texture: CompressedImage,
    pub uv_coordinates: Vec<UvCoordinate>,
    pub text: String,
    pub mesh_resource: String,
    pub mesh_file: MeshFile,
    pub mesh_use_embedded_materials: bool,
}

/// visualization_msgs/Marker type and action constants.
pub mod marker {
    pub const ARROW: i32 = 0;
    pub const CUBE: i32 = 1;
    pub const SPHERE: i32 = 2;
    pub const CYLINDER: i32 = 3;
    pub const LINE_LIST: i32 = 5;
    pub const SPHERE_LIST: i32 = 7;
    pub const ADD: i32 = 0;
    pub const DELETEALL: i32 = 3;
}

/// visualization_msgs/MarkerArray
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MarkerArray {
    pub markers: Vec<Marker>,
}

/// pdfactor_msgs/KeyframeAction (msg/msg/KeyframeAction.msg)
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct KeyframeAction {
    pub header: Header,
    pub pose: Pose,
    pub gripper_open: bool,
    pub collision_avoidance: bool,
    pub confidence: f32,
    pub instruction: String,
    pub episode_id: u32,
    pub keyframe_index: u32,
    pub sequence: u64,
    pub untrained: bool,
}

/// pdfactor_msgs/PolicyStatus (msg/msg/PolicyStatus.msg)
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PolicyStatus {
    pub header: Header,
    pub state: u8,
    pub state_name: String,
    pub reason: String,
    pub instruction: String,
    pub episode_id: u32,
    pub keyframes_in_episode: u32,
    pub last_action_sequence: u64,
    pub cloud_age_s: f32,
    pub joint_state_age_s: f32,
    pub instruction_age_s: f32,
    pub robot_at_rest: bool,
    pub latency_decode_ms: f32,
    pub latency_encode_ms: f32,
    pub latency_sample_ms: f32,
    pub latency_safety_ms: f32,
    pub latency_total_ms: f32,
    pub policy: String,
    pub untrained: bool,
}

ros_type!(
    Time => "builtin_interfaces/msg/Time",
    Duration => "builtin_interfaces/msg/Duration",
    Header => "std_msgs/msg/Header",
    StringMsg => "std_msgs/msg/String",
    Empty => "std_msgs/msg/Empty",
    ColorRGBA => "std_msgs/msg/ColorRGBA",
    Point => "geometry_msgs/msg/Point",
    Vector3 => "geometry_msgs/msg/Vector3",
    Quaternion => "geometry_msgs/msg/Quaternion",
    Pose => "geometry_msgs/msg/Pose",
    PoseStamped => "geometry_msgs/msg/PoseStamped",
    PointField => "sensor_msgs/msg/PointField",
    PointCloud2 => "sensor_msgs/msg/PointCloud2",
    JointState => "sensor_msgs/msg/JointState",
    CompressedImage => "sensor_msgs/msg/CompressedImage",
    UvCoordinate => "visualization_msgs/msg/UVCoordinate",
    MeshFile => "visualization_msgs/msg/MeshFile",
    Marker => "visualization_msgs/msg/Marker",
    MarkerArray => "visualization_msgs/msg/MarkerArray",
    KeyframeAction => "pdfactor_msgs/msg/KeyframeAction",
    PolicyStatus => "pdfactor_msgs/msg/PolicyStatus",
);
