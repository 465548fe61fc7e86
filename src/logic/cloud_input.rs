//! A received cloud in the frame the decisions use: decoded in its own frame, reduced to the
//! configured resolution (`CloudReduction`), then moved along the transform tree at its stamp.
//! Shared by the node, the bridge's scene monitor, `replay` and `extract`, so all of them accept
//! the same clouds and name the same missing transforms, and the node, `replay` and `extract`
//! see the same points.

use thiserror::Error;

use crate::core::cloud::{CloudError, CloudReduction, PointCloud};
use crate::core::frames::{TfError, TransformLookup};
use crate::msgs::convert::reduced_cloud_from_msg;
use crate::msgs::PointCloud2;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum CloudInputError {
    #[error(transparent)]
    Decode(#[from] CloudError),
    #[error(transparent)]
    Transform(#[from] TfError),
}

/// `msg` decoded, reduced in its own frame (binning ranks a block's points by their distance
/// from the frame's origin: the sensor, for a cloud in its camera's frame) and expressed in
/// `frame` (a cloud already in `frame` needs no transform).
pub fn cloud_in_frame(
    msg: &PointCloud2,
    frame: &str,
    tf: &dyn TransformLookup,
    reduction: &CloudReduction,
) -> Result<PointCloud, CloudInputError> {
    let mut cloud = reduced_cloud_from_msg(msg, reduction)?;
    let frame = crate::core::cloud::canonical_frame(frame);
    if cloud.frame_id != frame {
        let frame_from_cloud = tf.lookup(frame, &cloud.frame_id, cloud.stamp_ns)?;
        cloud.transform_into(frame, &frame_from_cloud);
    }
    Ok(cloud)
}
