//! Full `ros2msg` message definitions for the types the node writes into bags, in the form
//! rosbag2's MCAP storage (and PyPI `rosbags`) uses: the type's own definition, then every
//! nested type once, each after a line of 80 `=` and `MSG: pkg/Type`.

const SEP: &str =
    "================================================================================\n";

const TIME: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
const HEADER: (&str, &str) =
    ("std_msgs/Header", "builtin_interfaces/Time stamp\nstring frame_id\n");
const POSE: (&str, &str) =
    ("geometry_msgs/Pose", "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n");
const POINT: (&str, &str) = ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n");
const QUATERNION: (&str, &str) =
    ("geometry_msgs/Quaternion", "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n");

const VECTOR3: (&str, &str) = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n");
const TRANSFORM_STAMPED: (&str, &str) = (
    "geometry_msgs/TransformStamped",
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
);
const TRANSFORM: (&str, &str) = (
    "geometry_msgs/Transform",
    "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
);

const POINT_FIELD: (&str, &str) = (
    "sensor_msgs/PointField",
    "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n",
);
const POINT_CLOUD2: &str = "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\nbool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n";
const JOINT_STATE: &str = "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n";

const KEYFRAME_ACTION_MSG: &str = include_str!("../../../msg/msg/KeyframeAction.msg");
const POLICY_STATUS_MSG: &str = include_str!("../../../msg/msg/PolicyStatus.msg");

/// A `.msg` text without comments and blank lines (what rosbag2 stores).
fn strip(msg: &str) -> String {
    let mut out = String::new();
    for line in msg.lines() {
        let code = line.split('#').next().unwrap_or("").trim_end();
        if !code.trim().is_empty() {
            out.push_str(code.trim_start());
            out.push('\n');
        }
    }
    out
}

fn with_deps(own: &str, deps: &[(&str, &str)]) -> String {
    let mut s = strip(own);
    for (name, text) in deps {
        s.push_str(SEP);
        s.push_str("MSG: ");
        s.push_str(name);
        s.push('\n');
        s.push_str(text);
    }
    s
}

/// The full definition of `ty` (e.g. `pdfactor_msgs/msg/KeyframeAction`), or None when the
/// writer does not know the type.
pub fn definition(ty: &str) -> Option<String> {
    Some(match ty {
        "pdfactor_msgs/msg/KeyframeAction" => {
            with_deps(KEYFRAME_ACTION_MSG, &[HEADER, TIME, POSE, POINT, QUATERNION])
        }
        "pdfactor_msgs/msg/PolicyStatus" => with_deps(POLICY_STATUS_MSG, &[HEADER, TIME]),
        "geometry_msgs/msg/PoseStamped" => with_deps(
            "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
            &[HEADER, TIME, POSE, POINT, QUATERNION],
        ),
        "std_msgs/msg/String" => "string data\n".to_string(),
        "std_msgs/msg/Empty" => String::new(),
        "sensor_msgs/msg/PointCloud2" => with_deps(POINT_CLOUD2, &[HEADER, TIME, POINT_FIELD]),
        "sensor_msgs/msg/JointState" => with_deps(JOINT_STATE, &[HEADER, TIME]),
        "tf2_msgs/msg/TFMessage" => with_deps(
            "geometry_msgs/TransformStamped[] transforms\n",
            &[TRANSFORM_STAMPED, HEADER, TIME, TRANSFORM, VECTOR3, QUATERNION],
        ),
        "rosgraph_msgs/msg/Clock" => with_deps("builtin_interfaces/Time clock\n", &[TIME]),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn definitions_keep_constants_and_fields_and_list_dependencies() {
        let d = definition("pdfactor_msgs/msg/PolicyStatus").unwrap();
        assert!(d.starts_with("uint8 STATE_IDLE=0\n"), "{d}");
        assert!(
            d.contains("\nfloat32 latency_total_ms\n")
                && d.contains("MSG: builtin_interfaces/Time\nint32 sec\n")
        );
        assert!(!d.contains('#'));
        let k = definition("pdfactor_msgs/msg/KeyframeAction").unwrap();
        assert_eq!(k.matches("MSG: ").count(), 5);
        assert!(definition("sensor_msgs/msg/Image").is_none());
    }
}
