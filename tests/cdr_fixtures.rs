//! The Rust message structs must produce exactly the CDR bytes rclpy produces for the same
//! values (fixtures written by scripts/cdr_reference.py with rclpy's serialize_message; a
//! pytest keeps them in sync with rclpy), and read those bytes back to the same values (the
//! bridge's JointTrajectory is checked against the simulated cell's rclpy controller instead).

use std::path::PathBuf;

use byteorder::LittleEndian;
use pdfactor::msgs::*;
use serde::{de::DeserializeOwned, Serialize};
use serde_json::Value;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/cdr")
}

fn check<T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(ros_type: &str) {
    let index: Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures().join("values.json")).unwrap())
            .unwrap();
    let entry = &index["messages"][ros_type];
    assert!(entry.is_object(), "no fixture for {ros_type}");
    let value: T = serde_json::from_value(entry["value"].clone())
        .unwrap_or_else(|e| panic!("{ros_type}: values.json does not fit the struct: {e}"));
    let file = fixtures().join(entry["file"].as_str().unwrap());
    let bytes = std::fs::read(&file).unwrap();
    assert_eq!(&bytes[..4], &[0, 1, 0, 0], "{ros_type}: little-endian CDR encapsulation header");
    let content = entry["content_size"].as_u64().unwrap() as usize;
    let ours = cdr_encoding::to_vec::<T, LittleEndian>(&value).unwrap();
    assert_eq!(ours.as_slice(), &bytes[4..content], "{ros_type}: CDR bytes differ from rclpy's");
    let (back, _) = cdr_encoding::from_bytes::<T, LittleEndian>(&bytes[4..]).unwrap();
    assert_eq!(back, value, "{ros_type}: decoding rclpy's bytes");
}

#[test]
fn std_msgs() {
    check::<StringMsg>("std_msgs/msg/String");
    check::<Header>("std_msgs/msg/Header");
    check::<Empty>("std_msgs/msg/Empty");
    check::<Time>("builtin_interfaces/msg/Time");
}

#[test]
fn sensor_msgs() {
    check::<JointState>("sensor_msgs/msg/JointState");
    check::<PointField>("sensor_msgs/msg/PointField");
    check::<PointCloud2>("sensor_msgs/msg/PointCloud2");
}

#[test]
fn geometry_and_visualization_msgs() {
    check::<Pose>("geometry_msgs/msg/Pose");
    check::<PoseStamped>("geometry_msgs/msg/PoseStamped");
    check::<MarkerArray>("visualization_msgs/msg/MarkerArray");
}

#[test]
fn pdfactor_msgs() {
    check::<KeyframeAction>("pdfactor_msgs/msg/KeyframeAction");
    check::<PolicyStatus>("pdfactor_msgs/msg/PolicyStatus");
}

#[test]
fn fixture_cloud_decodes_to_the_documented_points() {
    let index: Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures().join("values.json")).unwrap())
            .unwrap();
    let bytes = std::fs::read(fixtures().join("sensor_msgs__PointCloud2.bin")).unwrap();
    let (msg, _) = cdr_encoding::from_bytes::<PointCloud2, LittleEndian>(&bytes[4..]).unwrap();
    let cloud = pdfactor::msgs::convert::cloud_from_msg(&msg).unwrap();
    let pts = index["notes"]["pointcloud2_points"].as_array().unwrap();
    assert_eq!(cloud.len(), pts.len());
    for (i, p) in pts.iter().enumerate() {
        let want = [
            p["x"].as_f64().unwrap() as f32,
            p["y"].as_f64().unwrap() as f32,
            p["z"].as_f64().unwrap() as f32,
        ];
        assert_eq!(cloud.xyz[i], want);
        let rgb: Vec<u8> =
            p["rgb"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as u8).collect();
        assert_eq!(cloud.rgb[i].to_vec(), rgb);
    }
    assert_eq!(cloud.grid.as_ref().map(|g| (g.height, g.width)), Some((2, 2)));
}

#[test]
fn tf_clock_and_diagnostics_msgs() {
    check::<pdfactor::msgs::tf::TfMessage>("tf2_msgs/msg/TFMessage");
    check::<pdfactor::msgs::tf::Clock>("rosgraph_msgs/msg/Clock");
    check::<pdfactor::msgs::diagnostics::DiagnosticArray>("diagnostic_msgs/msg/DiagnosticArray");
}

#[test]
fn gripper_and_stop_msgs() {
    check::<pdfactor::msgs::control::Float64>("std_msgs/msg/Float64");
    check::<pdfactor::msgs::operator::Bool>("std_msgs/msg/Bool");
}
