//! Serde structs for the messages only the bridge uses, field for field in .msg order (CDR is
//! positional): trajectory_msgs/JointTrajectory(+Point) and std_msgs/Float64.

use ros2_client::Message;
use serde::{Deserialize, Serialize};

use super::msgs::{Duration, Header};

/// trajectory_msgs/JointTrajectoryPoint
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointTrajectoryPoint {
    pub positions: Vec<f64>,
    pub velocities: Vec<f64>,
    pub accelerations: Vec<f64>,
    pub effort: Vec<f64>,
    pub time_from_start: Duration,
}

/// trajectory_msgs/JointTrajectory
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointTrajectory {
    pub header: Header,
    pub joint_names: Vec<String>,
    pub points: Vec<JointTrajectoryPoint>,
}

/// std_msgs/Float64
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Float64 {
    pub data: f64,
}

impl Message for JointTrajectoryPoint {}
impl Message for JointTrajectory {}
impl Message for Float64 {}

/// builtin_interfaces/Duration from seconds (non-negative, finite).
pub fn duration_from_secs(s: f64) -> Duration {
    let ns = (s.max(0.0) * 1e9).round() as i64;
    Duration { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_split_into_sec_and_nanosec() {
        assert_eq!(duration_from_secs(1.25), Duration { sec: 1, nanosec: 250_000_000 });
        assert_eq!(duration_from_secs(-3.0), Duration { sec: 0, nanosec: 0 });
    }

    #[test]
    fn trajectory_round_trips_through_cdr() {
        // The layout against rclpy is what tests/ros/test_bridge.py checks (the sim receives it).
        let t = JointTrajectory {
            header: Header { frame_id: "a".into(), ..Header::default() },
            joint_names: vec!["j".into()],
            points: vec![JointTrajectoryPoint { positions: vec![1.0], time_from_start: duration_from_secs(0.5), ..Default::default() }],
        };
        let bytes = cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&t).unwrap();
        let back: JointTrajectory = cdr_encoding::from_bytes::<_, byteorder::LittleEndian>(&bytes).unwrap().0;
        assert_eq!(back, t);
    }
}
