//! A received cloud in the frame the decisions use: decoded in its own frame, then moved along
//! the transform tree at its stamp. Shared by the node, the bridge's scene monitor, `replay` and
//! `extract`, so all of them accept the same clouds and name the same missing transforms.

use thiserror::Error;

use crate::core::cloud::{CloudError, PointCloud};
use crate::core::frames::{TfError, TransformLookup};
use crate::msgs::convert::cloud_from_msg;
use crate::msgs::PointCloud2;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum CloudInputError {
    #[error(transparent)]
    Decode(#[from] CloudError),
    #[error(transparent)]
    Transform(#[from] TfError),
}

/// `msg` decoded and expressed in `frame` (a cloud already in `frame` needs no transform).
pub fn cloud_in_frame(
    msg: &PointCloud2,
    frame: &str,
    tf: &dyn TransformLookup,
) -> Result<PointCloud, CloudInputError> {
    let mut cloud = cloud_from_msg(msg)?;
    let frame = crate::core::cloud::canonical_frame(frame);
    if cloud.frame_id != frame {
        let frame_from_cloud = tf.lookup(frame, &cloud.frame_id, cloud.stamp_ns)?;
        cloud.transform_into(frame, &frame_from_cloud);
    }
    Ok(cloud)
}
