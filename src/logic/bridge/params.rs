//! `pdfactor bridge` parameters: the same table-driven ROS 2 parameters YAML as the node, in the
//! section `pdfactor_bridge: ros__parameters:`. The cell's keys (`scene.*`, `robot.*`,
//! `safety.*`, `staleness.*`) are the node's, defined once (`crate::logic::params::cell_params!`):
//! the bridge re-runs the node's safety checks before executing. `planner.*`, `motion.*` and
//! `execution.*` are its own.

use serde_norway::Value;

use crate::logic::params::{cell_params, markdown_rows, s, ParamError, ParamType, ParamValue};

/// The longest duration parameter accepted (s).
pub const MAX_DURATION_S: f64 = 86_400.0;

cell_params! {
    struct BridgeParams;
    head {
        base_frame: String = s("base_link"); "base_frame"; "Frame actions must be in; clouds in other frames are moved into it along /tf and /tf_static.";
        topic_action: String = s("/pdfactor/action"); "topics.action"; "pdfactor_msgs/KeyframeAction input (reliable).";
        topic_joint_states: String = s("/joint_states"); "topics.joint_states"; "sensor_msgs/JointState input (best effort); joints matched by name.";
        topic_points: String = s("/points"); "topics.points"; "PointCloud2 obstacles (best effort; in base_frame or a frame /tf connects to it).";
        topic_trajectory: String = s("/scaled_joint_trajectory_controller/joint_trajectory"); "topics.trajectory"; "trajectory_msgs/JointTrajectory output of execution.interface topic (UR driver's scaled_joint_trajectory_controller).";
        topic_follow_joint_trajectory: String = s("/scaled_joint_trajectory_controller/follow_joint_trajectory"); "topics.follow_joint_trajectory"; "control_msgs/FollowJointTrajectory action of the UR driver's controller, used when execution.interface is action.";
        topic_gripper_command: String = s("/gripper_controller/command"); "topics.gripper_command"; "std_msgs/Float64 gripper position command, sent after the arm arrives.";
        topic_status: String = s("/pdfactor/bridge_status"); "topics.status"; "std_msgs/String JSON status: state idle|paused|planning|executing|gripper|done|failed, reason, sequence, timings.";
        topic_stop: String = s("/pdfactor/stop"); "topics.stop"; "std_msgs/Bool stop input (reliable, transient local): true stops the motion and pauses the bridge until ~/resume; false alone resumes nothing.";
    }
    robot {
        robot_urdf: String = s("urdf/ur5e_2f85.urdf"); "robot.urdf"; "Robot description whose collision geometry the planner checks (relative paths: from the working directory).";
    }
    safety {}
    tail {
        table_z: f64 = 0.0; "planner.table_z"; "Table top z in base_frame (m): moving links must stay above it.";
        table_band_m: f64 = 0.01; "planner.table_band_m"; "Cloud points below table_z + this are the table, not obstacles (m).";
        clearance_m: f64 = 0.015; "planner.clearance_m"; "Robot collision geometry must stay this far from every obstacle point along the path (m).";
        target_radius_m: f64 = 0.06; "planner.target_radius_m"; "Cloud points within this radius of the target TCP are the target object, not obstacles (m).";
        grasp_radius_m: f64 = 0.04; "planner.grasp_radius_m"; "Cloud points within this radius of the current TCP are what the gripper holds (m).";
        contact_clearance_m: f64 = 0.003; "planner.contact_clearance_m"; "On the straight path of an action with collision_avoidance false (grasp, push, pull, press) the gripper's geometry needs only this clearance, in (0, planner.clearance_m]; the arm keeps planner.clearance_m (m).";
        self_filter_m: f64 = 0.03; "planner.self_filter_m"; "Cloud points within this distance of the robot's collision geometry at the current joints are the robot (m).";
        check_step_rad: f64 = 0.01; "planner.check_step_rad"; "Collision checks along a joint segment every this much of the largest joint motion (rad).";
        rrt_step_rad: f64 = 0.15; "planner.rrt_step_rad"; "RRT-Connect extension step (rad, max norm).";
        sample_margin_rad: f64 = 1.2; "planner.sample_margin_rad"; "RRT-Connect samples the joint box around start and goal widened by this (rad).";
        max_time_s: f64 = 3.0; "planner.max_time_s"; "RRT-Connect time budget (s).";
        max_iterations: i64 = 20000; "planner.max_iterations"; "RRT-Connect iteration budget.";
        shortcut_attempts: i64 = 150; "planner.shortcut_attempts"; "Random shortcut attempts on an RRT path.";
        planner_seed: i64 = 0; "planner.seed"; "RRT-Connect RNG seed (plans are reproducible per seed and scene).";
        velocity_scale: f64 = 0.5; "motion.velocity_scale"; "Fraction of the UR's 180°/s joint speed limit used, in (0, 1].";
        acceleration: f64 = 2.0; "motion.acceleration"; "Joint acceleration limit (rad/s²).";
        sample_period_s: f64 = 0.05; "motion.sample_period_s"; "Trajectory point spacing (s).";
        interface: String = s("topic"); "execution.interface"; "How trajectories reach the controller: topic (JointTrajectory on topics.trajectory; arrival judged from joint_states) or action (a FollowJointTrajectory goal with goal_tolerance_rad per joint and arrival_timeout_s as goal_time_tolerance; the controller's result decides, then joint_states confirm).";
        action_timeout_s: f64 = 5.0; "execution.action_timeout_s"; "With interface action: the action server must be found and accept or reject a goal within this (s).";
        goal_tolerance_rad: f64 = 0.005; "execution.goal_tolerance_rad"; "Arrived when every joint is this close to the goal (rad).";
        arrival_timeout_s: f64 = 5.0; "execution.arrival_timeout_s"; "Margin after the trajectory's duration × execution.duration_scaling: not at the goal by then stops the arm (check duration); with interface action, also how long joint_states may take to confirm the controller's success (check arrival) (s).";
        duration_scaling: f64 = 1.2; "execution.duration_scaling"; "Execution may take the planned duration × this + execution.arrival_timeout_s (MoveIt's allowed_execution_duration_scaling), >= 1.";
        max_action_age_s: f64 = 2.0; "execution.max_action_age_s"; "Refused (check age) when the action's stamp (its observation) is further than this from the newest joint state's stamp, either way, when it would start (s).";
        start_tolerance_rad: f64 = 0.01; "execution.start_tolerance_rad"; "Refused (check start_state) when any joint is further than this from the trajectory's start when it would be sent (MoveIt's allowed_start_tolerance) (rad).";
        path_tolerance_rad: f64 = 0.1; "execution.path_tolerance_rad"; "Stopped (check path_tolerance) when the arm is further than this (largest joint) from every point of the trajectory over the last execution.path_lag_s before the joint state's time (rad).";
        path_lag_s: f64 = 0.5; "execution.path_lag_s"; "How far the arm may lag the trajectory's timing (a loaded simulator, a controller's speed scaling) before its distance to the path counts; a stopped arm is off the path this long plus path_tolerance_rad of planned motion later (s).";
        scene_monitoring: bool = true; "execution.scene_monitoring"; "Check every cloud received while the arm moves against the remaining path (self-filtered at the recent joints, the held object excluded); an obstacle within planner.clearance_m stops the arm (check scene).";
        stop_time_s: f64 = 0.1; "execution.stop_time_s"; "A stop on the topic interface commands a hold this far ahead, where the arm comes to rest decelerating from its planned speed (s); the action interface cancels the goal and the controller holds.";
        gripper_time_s: f64 = 3.0; "execution.gripper_time_s"; "After a command that changes the gripper: wait until its joint reaches the command or stalls for 0.3 s (an object), at most this long (s; the whole time without gripper feedback).";
        cloud_settle_s: f64 = 0.25; "execution.cloud_settle_s"; "Only clouds received this long after the last motion ended are used (one taken while the arm moved shows it elsewhere) (s).";
        execute_untrained: bool = false; "execution.execute_untrained"; "Execute actions flagged untrained (plumbing only; never on a real arm).";
        diagnostics_rate_hz: f64 = 1.0; "diagnostics.rate_hz"; "Rate of diagnostic_msgs/DiagnosticArray on /diagnostics: input rates and ages, state, outcome counts, planning and execution times (Hz; 0 = none).";
    }
}

impl BridgeParams {
    /// Checks ranges.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.validate_cell()?;
        let inv =
            |key: &str, reason: String| Err(ParamError::Invalid { key: key.to_string(), reason });
        for (key, v) in [
            ("planner.check_step_rad", self.check_step_rad),
            ("planner.rrt_step_rad", self.rrt_step_rad),
            ("planner.max_time_s", self.max_time_s),
            ("motion.acceleration", self.acceleration),
            ("motion.sample_period_s", self.sample_period_s),
            ("execution.goal_tolerance_rad", self.goal_tolerance_rad),
            ("execution.arrival_timeout_s", self.arrival_timeout_s),
            ("execution.action_timeout_s", self.action_timeout_s),
            ("execution.max_action_age_s", self.max_action_age_s),
            ("execution.start_tolerance_rad", self.start_tolerance_rad),
            ("execution.path_tolerance_rad", self.path_tolerance_rad),
            ("execution.stop_time_s", self.stop_time_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return inv(key, format!("must be a finite number > 0, got {v}"));
            }
        }
        for (key, v) in [
            ("planner.table_band_m", self.table_band_m),
            ("planner.clearance_m", self.clearance_m),
            ("planner.target_radius_m", self.target_radius_m),
            ("planner.grasp_radius_m", self.grasp_radius_m),
            ("planner.self_filter_m", self.self_filter_m),
            ("planner.sample_margin_rad", self.sample_margin_rad),
            ("execution.gripper_time_s", self.gripper_time_s),
            ("execution.cloud_settle_s", self.cloud_settle_s),
            ("execution.path_lag_s", self.path_lag_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return inv(key, format!("must be a finite number >= 0, got {v}"));
            }
        }
        if !(self.contact_clearance_m > 0.0 && self.contact_clearance_m <= self.clearance_m) {
            return inv(
                "planner.contact_clearance_m",
                format!(
                    "must be in (0, planner.clearance_m = {}], got {}",
                    self.clearance_m, self.contact_clearance_m
                ),
            );
        }
        // Durations become std::time::Duration and deadlines: a day is far beyond any motion.
        for (key, v) in [
            ("planner.max_time_s", self.max_time_s),
            ("execution.arrival_timeout_s", self.arrival_timeout_s),
            ("execution.action_timeout_s", self.action_timeout_s),
            ("execution.gripper_time_s", self.gripper_time_s),
            ("execution.cloud_settle_s", self.cloud_settle_s),
            ("execution.max_action_age_s", self.max_action_age_s),
            ("execution.stop_time_s", self.stop_time_s),
            ("execution.path_lag_s", self.path_lag_s),
        ] {
            if v > MAX_DURATION_S {
                return inv(key, format!("must be at most {MAX_DURATION_S} s, got {v}"));
            }
        }
        if !(self.duration_scaling.is_finite() && (1.0..=100.0).contains(&self.duration_scaling)) {
            return inv(
                "execution.duration_scaling",
                format!("must be in [1, 100], got {}", self.duration_scaling),
            );
        }
        crate::logic::params::validate_diagnostics_rate(self.diagnostics_rate_hz)?;
        if !self.table_z.is_finite() {
            return inv("planner.table_z", "must be finite".into());
        }
        if !(self.velocity_scale > 0.0 && self.velocity_scale <= 1.0) {
            return inv(
                "motion.velocity_scale",
                format!("must be in (0, 1], got {}", self.velocity_scale),
            );
        }
        for (key, v) in [
            ("planner.max_iterations", self.max_iterations),
            ("planner.shortcut_attempts", self.shortcut_attempts),
            ("planner.seed", self.planner_seed),
        ] {
            if v < 0 {
                return inv(key, format!("must be >= 0, got {v}"));
            }
        }
        if !matches!(self.interface.as_str(), "topic" | "action") {
            return inv(
                "execution.interface",
                format!("must be topic or action, got '{}'", self.interface),
            );
        }
        if self.gripper_open_position == self.gripper_closed_position {
            return inv(
                "robot.gripper_closed_position",
                "equals robot.gripper_open_position".into(),
            );
        }
        Ok(())
    }

    /// The node's safety checks with these thresholds.
    pub fn scene_config(&self) -> crate::core::planning::scene::SceneConfig {
        crate::core::planning::scene::SceneConfig {
            table_z: self.table_z,
            table_band_m: self.table_band_m,
            clearance_m: self.clearance_m,
            target_radius_m: self.target_radius_m,
            grasp_radius_m: self.grasp_radius_m,
            self_filter_m: self.self_filter_m,
            contact_clearance_m: self.contact_clearance_m,
        }
    }

    pub fn planner_config(
        &self,
        limits: crate::core::kinematics::ik::JointLimits,
    ) -> crate::core::planning::plan::PlannerConfig {
        crate::core::planning::plan::PlannerConfig {
            limits,
            check_step_rad: self.check_step_rad,
            rrt: crate::core::planning::rrt::RrtConfig {
                step_rad: self.rrt_step_rad,
                sample_margin_rad: self.sample_margin_rad,
                max_time: std::time::Duration::from_secs_f64(self.max_time_s),
                max_iterations: self.max_iterations as usize,
                seed: self.planner_seed as u64,
            },
            shortcut_attempts: self.shortcut_attempts as usize,
        }
    }

    /// The parameter table as Markdown, for the README.
    pub fn markdown_table() -> String {
        markdown_rows(Self::TABLE, Self::default().values())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loads_the_bridge_section_and_names_unknown_keys() {
        let y = "pdfactor_bridge:\n  ros__parameters:\n    planner:\n      clearance_m: 0.02\n    motion:\n      velocity_scale: 0.3\n";
        let p = BridgeParams::from_yaml_str(y, "pdfactor_bridge", "t.yaml").unwrap();
        assert_eq!(p.clearance_m, 0.02);
        assert_eq!(p.velocity_scale, 0.3);
        assert_eq!(p.topic_trajectory, "/scaled_joint_trajectory_controller/joint_trajectory");
        let e = BridgeParams::from_yaml_str(
            &y.replace("clearance_m", "clearence_m"),
            "pdfactor_bridge",
            "t.yaml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("planner.clearence_m"), "{e}");
        let e = BridgeParams::from_yaml_str(&y.replace("0.3", "1.5"), "pdfactor_bridge", "t.yaml")
            .unwrap_err();
        assert!(e.to_string().contains("motion.velocity_scale"), "{e}");
        let y_if =
            "pdfactor_bridge:\n  ros__parameters:\n    execution:\n      interface: service\n";
        let e = BridgeParams::from_yaml_str(y_if, "pdfactor_bridge", "t.yaml").unwrap_err();
        assert!(
            e.to_string().contains("execution.interface")
                && e.to_string().contains("topic or action"),
            "{e}"
        );
        assert_eq!(
            BridgeParams::from_yaml_str(
                &y_if.replace("service", "action"),
                "pdfactor_bridge",
                "t.yaml"
            )
            .unwrap()
            .interface,
            "action"
        );
        for bad in ["0.0", "0.03"] {
            let y = format!("pdfactor_bridge:\n  ros__parameters:\n    planner:\n      contact_clearance_m: {bad}\n");
            let e = BridgeParams::from_yaml_str(&y, "pdfactor_bridge", "t.yaml").unwrap_err();
            assert!(e.to_string().contains("planner.contact_clearance_m"), "{e}");
        }
        // Durations that std::time::Duration cannot hold, or that no motion needs, are refused
        // by name instead of panicking later.
        for (key, bad) in [
            ("action_timeout_s", "1.0e300"),
            ("arrival_timeout_s", "1.0e6"),
            ("duration_scaling", "0.5"),
            ("max_action_age_s", "-1.0"),
            ("path_tolerance_rad", ".nan"),
        ] {
            let y = format!(
                "pdfactor_bridge:\n  ros__parameters:\n    execution:\n      {key}: {bad}\n"
            );
            let e = BridgeParams::from_yaml_str(&y, "pdfactor_bridge", "t.yaml").unwrap_err();
            assert!(e.to_string().contains(&format!("execution.{key}")), "{e}");
        }
        assert!(BridgeParams::from_yaml_str(
            "pdfactor:\n  ros__parameters: {}\n",
            "pdfactor_bridge",
            "t.yaml"
        )
        .is_err());
    }

    #[test]
    fn the_cell_keys_are_the_nodes_own() {
        use crate::logic::node::params::NodeParams;
        let cell = |k: &str| {
            ["scene.", "robot.", "safety.", "staleness."].iter().any(|p| k.starts_with(p))
        };
        let node: Vec<_> = NodeParams::TABLE
            .iter()
            .zip(NodeParams::default().values())
            .filter(|(r, _)| cell(r.0))
            .collect();
        let bridge: Vec<_> = BridgeParams::TABLE
            .iter()
            .zip(BridgeParams::default().values())
            .filter(|(r, _)| cell(r.0))
            .collect();
        // Every cell key the bridge reads is the node's, with the same type, doc and default,
        // except robot.urdf (the planner needs a description; the node defaults to none).
        let mut shared = 0;
        for (row, value) in &bridge {
            if row.0 == "robot.urdf" {
                continue;
            }
            let (nrow, nvalue) = node
                .iter()
                .find(|(r, _)| r.0 == row.0)
                .unwrap_or_else(|| panic!("{} is not a node key", row.0));
            assert_eq!((row, value), (nrow, nvalue), "{}", row.0);
            shared += 1;
        }
        assert_eq!(shared, 16);
        let (p, b) = (NodeParams::default(), BridgeParams::default());
        assert_eq!(p.safety_config(), b.safety_config());
        assert_eq!(p.scene_bounds().unwrap(), b.scene_bounds().unwrap());
    }

    #[test]
    fn table_covers_every_value_and_configs_carry_them() {
        assert_eq!(BridgeParams::TABLE.len(), BridgeParams::default().values().len());
        assert!(BridgeParams::markdown_table().contains("`planner.clearance_m`"));
        let p = BridgeParams::default();
        assert_eq!(p.scene_config().clearance_m, p.clearance_m);
        assert_eq!(p.safety_config().max_step_m, p.safety_max_step_m);
        assert_eq!(
            p.planner_config(crate::core::kinematics::ik::JointLimits::ur()).rrt.step_rad,
            p.rrt_step_rad
        );
    }
}
