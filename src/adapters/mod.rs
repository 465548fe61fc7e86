//! Adapters between the decision logic and the outside world: the ROS 2 edge (`ros`: DDS
//! subscriptions, publishers, parameters), rosbag2 files (`bag`), and the offline drivers that
//! read them: `replay` (a bag through the node's core) and `extract` (bags to training shards).

pub mod bag;
pub mod extract;
pub mod replay;
pub mod ros;
