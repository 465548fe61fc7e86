//! Conversions between ROS messages and the core types, in one place.

use crate::core::cloud::{
    decode_point_cloud, CloudError, CloudReduction, FieldDesc, PointCloud, RawCloud,
};

use crate::core::frames::{TfBuffer, TfError};
use crate::core::pose::isometry;

use super::tf::TfMessage;
use super::{Point, PointCloud2, Pose, Quaternion};

/// Decodes a `sensor_msgs/PointCloud2`, in its own frame.
pub fn cloud_from_msg(msg: &PointCloud2) -> Result<PointCloud, CloudError> {
    with_raw(msg, decode_point_cloud)
}

/// Decodes a `sensor_msgs/PointCloud2` at the resolution `reduction` gives, in its own frame.
pub fn reduced_cloud_from_msg(
    msg: &PointCloud2,
    reduction: &CloudReduction,
) -> Result<PointCloud, CloudError> {
    with_raw(msg, |raw| reduction.decode(raw))
}

fn with_raw<T>(msg: &PointCloud2, f: impl FnOnce(&RawCloud<'_>) -> T) -> T {
    let fields: Vec<FieldDesc> = msg
        .fields
        .iter()
        .map(|f| FieldDesc {
            name: f.name.clone(),
            offset: f.offset,
            datatype: f.datatype,
            count: f.count,
        })
        .collect();
    let raw = RawCloud {
        frame_id: &msg.header.frame_id,
        stamp_ns: msg.header.stamp.to_nanos(),
        height: msg.height,
        width: msg.width,
        fields: &fields,
        is_bigendian: msg.is_bigendian,
        point_step: msg.point_step,
        row_step: msg.row_step,
        data: &msg.data,
    };
    f(&raw)
}

/// Position (m) + quaternion xyzw → geometry_msgs/Pose.
pub fn pose_msg(position: [f64; 3], q_xyzw: [f64; 4]) -> Pose {
    Pose {
        position: Point { x: position[0], y: position[1], z: position[2] },
        orientation: Quaternion { x: q_xyzw[0], y: q_xyzw[1], z: q_xyzw[2], w: q_xyzw[3] },
    }
}

/// Adds every transform of a tf2_msgs/TFMessage (from `/tf_static` when `is_static`) to `buf`,
/// logging each new edge of the tree; the ones refused (empty names, not finite, a loop), for the
/// caller to log.
pub fn insert_tf_message(buf: &mut TfBuffer, msg: &TfMessage, is_static: bool) -> Vec<TfError> {
    let mut refused = Vec::new();
    for t in &msg.transforms {
        let (v, q) = (&t.transform.translation, &t.transform.rotation);
        let parent = crate::core::cloud::canonical_frame(&t.header.frame_id);
        let child = crate::core::cloud::canonical_frame(&t.child_frame_id);
        let result = match isometry([v.x, v.y, v.z], [q.x, q.y, q.z, q.w]) {
            Some(parent_from_child) => {
                buf.insert(parent, child, t.header.stamp.to_nanos(), parent_from_child, is_static)
            }
            None => Err(TfError::Invalid {
                parent: parent.to_string(),
                child: child.to_string(),
                reason: "its rotation is not a finite, non-zero quaternion",
            }),
        };
        match result {
            Ok(true) => tracing::info!(
                "transform '{parent}' -> '{child}' received ({})",
                if is_static { "/tf_static" } else { "/tf" }
            ),
            Ok(false) => {}
            Err(e) => refused.push(e),
        }
    }
    refused
}
