//! Conversions between ROS messages and the core types, in one place.

use crate::core::cloud::{decode_point_cloud, CloudError, FieldDesc, PointCloud, RawCloud};

use super::{Point, PointCloud2, Pose, Quaternion};

/// Decodes a `sensor_msgs/PointCloud2` that must be in `base_frame`.
pub fn cloud_from_msg(msg: &PointCloud2, base_frame: &str) -> Result<PointCloud, CloudError> {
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
    decode_point_cloud(&raw, base_frame)
}

/// Position (m) + quaternion xyzw → geometry_msgs/Pose.
pub fn pose_msg(position: [f64; 3], q_xyzw: [f64; 4]) -> Pose {
    Pose {
        position: Point { x: position[0], y: position[1], z: position[2] },
        orientation: Quaternion { x: q_xyzw[0], y: q_xyzw[1], z: q_xyzw[2], w: q_xyzw[3] },
    }
}
