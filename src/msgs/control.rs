//! Serde structs for the messages only the bridge uses, field for field in .msg order (CDR is
//! positional): trajectory_msgs/JointTrajectory(+Point), trajectory_msgs/MultiDOFJointTrajectory
//! (+Point), std_msgs/Float64 and the control_msgs/FollowJointTrajectory action of the UR
//! driver's trajectory controller (control_msgs 5.x, ROS 2 Jazzy; the sim builds the same
//! definitions from `interfaces/control_msgs`).

use serde::{Deserialize, Serialize};

use super::{ros_type, Duration, Header, Quaternion, RosType, Vector3};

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

/// geometry_msgs/Transform
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// geometry_msgs/Twist
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// trajectory_msgs/MultiDOFJointTrajectoryPoint
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MultiDofJointTrajectoryPoint {
    pub transforms: Vec<Transform>,
    pub velocities: Vec<Twist>,
    pub accelerations: Vec<Twist>,
    pub time_from_start: Duration,
}

/// trajectory_msgs/MultiDOFJointTrajectory (empty for an arm: it only has single-DOF joints).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MultiDofJointTrajectory {
    pub header: Header,
    pub joint_names: Vec<String>,
    pub points: Vec<MultiDofJointTrajectoryPoint>,
}

/// control_msgs/JointTolerance (0 = the controller's default, -1 = unlimited).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointTolerance {
    pub name: String,
    pub position: f64,
    pub velocity: f64,
    pub acceleration: f64,
}

/// control_msgs/JointComponentTolerance
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointComponentTolerance {
    pub joint_name: String,
    pub component: u16,
    pub position: f64,
    pub velocity: f64,
    pub acceleration: f64,
}

/// control_msgs/action/FollowJointTrajectory goal.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FollowJointTrajectoryGoal {
    pub trajectory: JointTrajectory,
    pub multi_dof_trajectory: MultiDofJointTrajectory,
    pub path_tolerance: Vec<JointTolerance>,
    pub component_path_tolerance: Vec<JointComponentTolerance>,
    pub goal_tolerance: Vec<JointTolerance>,
    pub component_goal_tolerance: Vec<JointComponentTolerance>,
    pub goal_time_tolerance: Duration,
}

/// control_msgs/action/FollowJointTrajectory result.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FollowJointTrajectoryResult {
    pub error_code: i32,
    pub error_string: String,
}

impl FollowJointTrajectoryResult {
    /// The constant's name for `error_code`.
    pub fn code_name(&self) -> &'static str {
        match self.error_code {
            0 => "SUCCESSFUL",
            -1 => "INVALID_GOAL",
            -2 => "INVALID_JOINTS",
            -3 => "OLD_HEADER_TIMESTAMP",
            -4 => "PATH_TOLERANCE_VIOLATED",
            -5 => "GOAL_TOLERANCE_VIOLATED",
            _ => "unknown error_code",
        }
    }
}

/// control_msgs/action/FollowJointTrajectory feedback.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FollowJointTrajectoryFeedback {
    pub header: Header,
    pub joint_names: Vec<String>,
    pub desired: JointTrajectoryPoint,
    pub actual: JointTrajectoryPoint,
    pub error: JointTrajectoryPoint,
    pub multi_dof_joint_names: Vec<String>,
    pub multi_dof_desired: MultiDofJointTrajectoryPoint,
    pub multi_dof_actual: MultiDofJointTrajectoryPoint,
    pub multi_dof_error: MultiDofJointTrajectoryPoint,
}

ros_type!(
    JointTrajectoryPoint => "trajectory_msgs/msg/JointTrajectoryPoint",
    JointTrajectory => "trajectory_msgs/msg/JointTrajectory",
    Float64 => "std_msgs/msg/Float64",
    FollowJointTrajectoryGoal => "control_msgs/action/FollowJointTrajectory_Goal",
    FollowJointTrajectoryResult => "control_msgs/action/FollowJointTrajectory_Result",
    FollowJointTrajectoryFeedback => "control_msgs/action/FollowJointTrajectory_Feedback",
);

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
            points: vec![JointTrajectoryPoint {
                positions: vec![1.0],
                time_from_start: duration_from_secs(0.5),
                ..Default::default()
            }],
        };
        let bytes = cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&t).unwrap();
        let back: JointTrajectory =
            cdr_encoding::from_bytes::<_, byteorder::LittleEndian>(&bytes).unwrap().0;
        assert_eq!(back, t);
    }

    #[test]
    fn follow_joint_trajectory_goal_round_trips_and_names_error_codes() {
        // The layout against rclpy is what tests/ros/test_bridge.py checks (the sim's action server).
        let g = FollowJointTrajectoryGoal {
            trajectory: JointTrajectory { joint_names: vec!["j".into()], ..Default::default() },
            goal_tolerance: vec![JointTolerance {
                name: "j".into(),
                position: 0.01,
                ..Default::default()
            }],
            goal_time_tolerance: duration_from_secs(2.0),
            ..Default::default()
        };
        let bytes = cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&g).unwrap();
        let back: FollowJointTrajectoryGoal =
            cdr_encoding::from_bytes::<_, byteorder::LittleEndian>(&bytes).unwrap().0;
        assert_eq!(back, g);
        assert_eq!(
            FollowJointTrajectoryResult { error_code: -5, error_string: String::new() }.code_name(),
            "GOAL_TOLERANCE_VIOLATED"
        );
    }
}
