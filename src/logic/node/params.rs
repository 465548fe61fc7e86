//! The policy node's parameters (section `pdfactor: ros__parameters:`): the cell's keys
//! shared with the bridge (`crate::logic::params::cell_params!`) and the node's own topics,
//! triggers, policy and markers.
//!
//! The file format is the ROS 2 parameters YAML:
//! ```yaml
//! pdfactor:
//!   ros__parameters:
//!     base_frame: base_link
//!     topics:
//!       points: /points
//! ```
//! Nested mappings flatten to dotted keys (`topics.points`), as `ros2 param` shows them.

use serde_norway::Value;

use crate::logic::params::{cell_params, markdown_rows, s, ParamType};
pub use crate::logic::params::{ParamError, ParamValue};

cell_params! {
    struct NodeParams;
    head {
        base_frame: String = s("base_link"); "base_frame"; "Frame the decisions are made in and every output is expressed in; clouds in other frames are moved into it along /tf and /tf_static.";
        cloud_topics: Vec<String> = vec![s("/points")]; "topics.points"; "PointCloud2 input (best effort, depth 1) in base_frame or a frame /tf or /tf_static connects to it; a list for several cameras (fused in base_frame).";
        topic_instruction: String = s("/instruction"); "topics.instruction"; "std_msgs/String instruction input (reliable). Empty string ends the episode.";
        topic_joint_states: String = s("/joint_states"); "topics.joint_states"; "sensor_msgs/JointState input; joints matched by name.";
        topic_trigger: String = s("/pdfactor/trigger"); "topics.trigger"; "std_msgs/Empty: infer now on the latest inputs, even if the robot is not at rest.";
        topic_action: String = s("/pdfactor/action"); "topics.action"; "pdfactor_msgs/KeyframeAction output (reliable).";
        topic_target_pose: String = s("/pdfactor/target_pose"); "topics.target_pose"; "geometry_msgs/PoseStamped of the chosen target, for RViz.";
        topic_markers: String = s("/pdfactor/markers"); "topics.markers"; "visualization_msgs/MarkerArray: target gripper and sampled candidates.";
        topic_status: String = s("/pdfactor/status"); "topics.status"; "pdfactor_msgs/PolicyStatus output (reliable), on every transition and at status_rate_hz.";
        topic_execution_status: String = s("/pdfactor/bridge_status"); "topics.execution_status"; "std_msgs/String JSON statuses of the executor (reliable; the bridge's topics.status): after an action the node waits for its final status (done or failed, by `sequence`) and infers next on a later cloud. '' = none: trigger.retry_s paces the node.";
        topic_stop: String = s("/pdfactor/stop"); "topics.stop"; "std_msgs/Bool stop input (reliable, transient local): true pauses inference until ~/resume; false alone resumes nothing.";
    }
    robot {
        robot_urdf: String = s(""); "robot.urdf"; "Robot description with a `tcp` link, for the proprioception FK (relative paths: from the working directory); '' = the closed form. Checked against robot.model + robot.tcp_offset_z at start.";
    }
    safety {
        safety_collision_nudge_m: f64 = 0.01; "safety.collision_nudge_m"; "A candidate refused only by the collision check moves to the nearest pose this close that passes every check, before lower-ranked candidates are tried (m; 0 = off, at most 0.05).";
    }
    tail {
        cloud_max_width: i64 = 128; "cloud.max_width"; "Organized clouds wider than this are binned by the smallest integer factor that fits: per k×k block its valid point of median range (pixels; 0 = off). Set it to the training camera's width (the sim's 128).";
        cloud_voxel_m: f64 = 0.005; "cloud.voxel_m"; "Unorganized clouds: one point (centroid, mean colour) per voxel of this edge (m; 0 = off).";
        cloud_sync_s: f64 = 0.1; "cloud.sync_s"; "Several cameras: wait at most this long after the newest cloud's receipt for every camera's cloud stamped within this of it (s; 0 = off).";
        rest_velocity: f64 = 0.02; "trigger.rest_velocity"; "The arm is at rest when every joint speed is below this (rad/s).";
        settle_time_s: f64 = 0.3; "trigger.settle_time_s"; "How long the arm must stay at rest before a cloud counts as taken at rest (s).";
        auto_trigger: bool = true; "trigger.auto"; "Infer automatically on a new cloud taken at rest; false = only on the trigger topic.";
        retry_s: f64 = 2.0; "trigger.retry_s"; "Without topics.execution_status: after an action, wait at most this long (s, on the cloud stamps) for the arm to move before inferring again (0 = on the next cloud).";
        moved_rad: f64 = crate::logic::node::episode::MOVED_RAD; "trigger.moved_rad"; "After an action the arm has moved (executed it) once a joint is this far from where it was at the decision (rad), or the gripper opening changed by a tenth of its range.";
        executor_result_timeout_s: f64 = 60.0; "executor.result_timeout_s"; "No final status for an action this long after it was published ends the episode, with that reason (s; with topics.execution_status).";
        executor_max_failures: i64 = 2; "executor.max_failures"; "Failed actions in a row retried on a later cloud; one more ends the episode with the failure as the reason (0 = the first ends it).";
        max_keyframes: i64 = 20; "trigger.max_keyframes"; "Keyframes per episode after which the episode ends (0 = no limit).";
        status_rate_hz: f64 = 2.0; "status_rate_hz"; "Rate of periodic status messages (Hz).";
        policy_weights: String = s(""); "policy.weights"; "safetensors file of a trained model ('' requires policy.random_weights).";
        policy_stages: i64 = 1; "policy.stages"; "1 = PDFactor; 2 = PDFactor-2: a second network refines each decision in the view zoomed in on the first stage's choice (policy.fine_weights).";
        policy_fine_weights: String = s(""); "policy.fine_weights"; "With policy.stages 2: safetensors file of the second stage (its zoom factor in its metadata; '' requires policy.random_weights, zoom 4).";
        policy_preset: String = s("micro"); "policy.preset"; "Model preset when running random weights: micro, tiny, small, base.";
        policy_random_weights: bool = false; "policy.random_weights"; "Run seeded random weights (plumbing tests only: actions are marked untrained).";
        policy_seed: i64 = 0; "policy.seed"; "Seed for random weights and for sampling noise.";
        policy_candidates: i64 = 32; "policy.candidates"; "Candidates sampled in parallel per decision (the densest mode is chosen).";
        policy_steps: i64 = 10; "policy.steps"; "Few-step diffusion sampling steps.";
        policy_eta: f64 = 0.0; "policy.eta"; "DDIM eta (0 = deterministic given the initial noise, 1 = DDPM-like).";
        text_encoder_dir: String = s(""); "policy.text_encoder_dir"; "Frozen text encoder directory, family from its config.json: a sentence-transformers BERT or a Hugging Face CLIP text model ('' = all-MiniLM-L6-v2 in the project venv).";
        publish_candidates: bool = true; "markers.candidates"; "Publish every sampled candidate as a marker.";
        diagnostics_rate_hz: f64 = 1.0; "diagnostics.rate_hz"; "Rate of diagnostic_msgs/DiagnosticArray on /diagnostics: input rates and ages, state, latencies (Hz; 0 = none).";
        diagnostics_latency_budget_ms: f64 = 500.0; "diagnostics.latency_budget_ms"; "/diagnostics WARNs when the p95 inference latency (decode + encode + sampling + safety) of the last 50 actions exceeds this (ms).";
    }
}

impl NodeParams {
    /// Checks ranges and cross-parameter rules.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.validate_cell()?;
        let inv =
            |key: &str, reason: String| Err(ParamError::Invalid { key: key.to_string(), reason });
        for (key, v) in [
            ("trigger.rest_velocity", self.rest_velocity),
            ("status_rate_hz", self.status_rate_hz),
            ("trigger.moved_rad", self.moved_rad),
            ("executor.result_timeout_s", self.executor_result_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return inv(key, format!("must be > 0, got {v}"));
            }
        }
        crate::logic::params::validate_diagnostics_rate(self.diagnostics_rate_hz)?;
        if !(self.diagnostics_latency_budget_ms.is_finite()
            && self.diagnostics_latency_budget_ms > 0.0)
        {
            return inv(
                "diagnostics.latency_budget_ms",
                format!("must be a finite number > 0, got {}", self.diagnostics_latency_budget_ms),
            );
        }
        if !(self.settle_time_s.is_finite() && self.settle_time_s >= 0.0) {
            return inv(
                "trigger.settle_time_s",
                format!("must be >= 0, got {}", self.settle_time_s),
            );
        }
        if !(self.retry_s.is_finite() && self.retry_s >= 0.0) {
            return inv("trigger.retry_s", format!("must be >= 0, got {}", self.retry_s));
        }
        if !(0..=1000).contains(&self.executor_max_failures) {
            return inv(
                "executor.max_failures",
                format!("must be in 0..=1000, got {}", self.executor_max_failures),
            );
        }
        if self.cloud_topics.is_empty() || self.cloud_topics.len() > crate::core::cloud::MAX_TILES {
            return inv(
                "topics.points",
                format!(
                    "needs 1 to {} topics, got {}",
                    crate::core::cloud::MAX_TILES,
                    self.cloud_topics.len()
                ),
            );
        }
        for (k, topic) in self.cloud_topics.iter().enumerate() {
            if topic.trim().is_empty() {
                return inv("topics.points", format!("topic {k} is empty"));
            }
            if self.cloud_topics[..k].contains(topic) {
                return inv("topics.points", format!("{topic} is listed twice"));
            }
        }
        if !(0..=65536).contains(&self.cloud_max_width) {
            return inv(
                "cloud.max_width",
                format!("must be in 0..=65536, got {}", self.cloud_max_width),
            );
        }
        if !(self.cloud_voxel_m.is_finite() && (0.0..=0.5).contains(&self.cloud_voxel_m)) {
            return inv(
                "cloud.voxel_m",
                format!("must be between 0 and 0.5, got {}", self.cloud_voxel_m),
            );
        }
        if !(self.cloud_sync_s.is_finite() && (0.0..=1.0).contains(&self.cloud_sync_s)) {
            return inv(
                "cloud.sync_s",
                format!("must be between 0 and 1, got {}", self.cloud_sync_s),
            );
        }
        if self.max_keyframes < 0 {
            return inv(
                "trigger.max_keyframes",
                format!("must be >= 0, got {}", self.max_keyframes),
            );
        }
        if !(1..=1024).contains(&self.policy_candidates) {
            return inv(
                "policy.candidates",
                format!("must be in 1..=1024, got {}", self.policy_candidates),
            );
        }
        if !(1..=2).contains(&self.policy_stages) {
            return inv("policy.stages", format!("must be 1 or 2, got {}", self.policy_stages));
        }
        if self.policy_stages == 1 && !self.policy_fine_weights.is_empty() {
            return inv(
                "policy.fine_weights",
                "is set but policy.stages is 1: set policy.stages 2 to run it".into(),
            );
        }
        if !(1..=1000).contains(&self.policy_steps) {
            return inv("policy.steps", format!("must be in 1..=1000, got {}", self.policy_steps));
        }
        if !(0.0..=1.0).contains(&self.policy_eta) {
            return inv("policy.eta", format!("must be in [0, 1], got {}", self.policy_eta));
        }
        if !(self.safety_collision_nudge_m.is_finite()
            && (0.0..=0.05).contains(&self.safety_collision_nudge_m))
        {
            return inv(
                "safety.collision_nudge_m",
                format!("must be between 0 and 0.05, got {}", self.safety_collision_nudge_m),
            );
        }
        if self.policy_weights.is_empty() && !self.policy_random_weights {
            return inv("policy.weights", "no weights file given; set policy.weights, or policy.random_weights: true for plumbing tests".into());
        }
        if self.policy_stages == 2
            && self.policy_fine_weights.is_empty()
            && !self.policy_random_weights
        {
            return inv("policy.fine_weights", "policy.stages is 2 but no second-stage weights file is given; set policy.fine_weights".into());
        }
        Ok(())
    }

    /// The arm model of `robot.model`, `robot.tcp_offset_z` and `robot.urdf` (loads and checks
    /// the URDF when one is given).
    pub fn arm_model(
        &self,
    ) -> Result<crate::core::kinematics::arm::ArmModel, crate::core::kinematics::arm::ArmModelError>
    {
        crate::core::kinematics::arm::ArmModel::from_params(
            &self.robot_model,
            self.tcp_offset_z,
            &self.robot_urdf,
        )
    }

    /// How clouds are reduced before the policy sees them (`cloud.*`).
    pub fn cloud_reduction(&self) -> crate::core::cloud::CloudReduction {
        crate::core::cloud::CloudReduction {
            max_width: self.cloud_max_width.max(0) as usize,
            voxel_m: self.cloud_voxel_m,
        }
    }

    /// How the episode machine waits for the executor: `None` without `topics.execution_status`.
    pub fn executor_wait(&self) -> Option<crate::logic::node::episode::ExecutorWait> {
        (!self.topic_execution_status.is_empty()).then_some(
            crate::logic::node::episode::ExecutorWait {
                result_timeout_s: self.executor_result_timeout_s,
                max_failures: self.executor_max_failures as u32,
            },
        )
    }

    /// The parameter table as Markdown, for the README.
    pub fn markdown_table() -> String {
        markdown_rows(Self::TABLE, NodeParams::default().values())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OK: &str = "pdfactor:\n  ros__parameters:\n    base_frame: world\n    topics:\n      points: /cam/points\n    scene:\n      min: [0, -1, 0]\n      max: [1, 1, 1.5]\n    policy:\n      random_weights: true\n      candidates: 8\n";

    #[test]
    fn loads_nested_keys_and_keeps_defaults() {
        let p = NodeParams::from_yaml_str(OK, "pdfactor", "t.yaml").unwrap();
        assert_eq!(p.base_frame, "world");
        assert_eq!(p.cloud_topics, vec!["/cam/points".to_string()]);
        assert_eq!(p.scene_min, vec![0.0, -1.0, 0.0]);
        assert_eq!(p.policy_candidates, 8);
        assert_eq!(p.topic_instruction, "/instruction");
    }

    #[test]
    fn unknown_key_is_named() {
        let y = OK.replace("candidates: 8", "candidatez: 8");
        let e = NodeParams::from_yaml_str(&y, "pdfactor", "t.yaml").unwrap_err();
        assert!(e.to_string().contains("policy.candidatez"), "{e}");
    }

    #[test]
    fn ill_typed_key_is_named() {
        let y = OK.replace("candidates: 8", "candidates: many");
        let e = NodeParams::from_yaml_str(&y, "pdfactor", "t.yaml").unwrap_err();
        assert!(matches!(&e, ParamError::Type { key, .. } if key == "policy.candidates"), "{e}");
        let y = OK.replace("points: /cam/points", "points: 3");
        let e = NodeParams::from_yaml_str(&y, "pdfactor", "t.yaml").unwrap_err();
        assert!(e.to_string().contains("topics.points"), "{e}");
    }

    #[test]
    fn missing_section_and_invalid_values() {
        let e = NodeParams::from_yaml_str("other:\n  ros__parameters: {}\n", "pdfactor", "t.yaml")
            .unwrap_err();
        assert!(matches!(e, ParamError::NoNodeSection { .. }));
        let y = OK.replace("max: [1, 1, 1.5]", "max: [1, -2, 1.5]");
        assert!(NodeParams::from_yaml_str(&y, "pdfactor", "t.yaml").is_err());
        let y = OK.replace("random_weights: true", "random_weights: false");
        let e = NodeParams::from_yaml_str(&y, "pdfactor", "t.yaml").unwrap_err();
        assert!(e.to_string().contains("policy.weights"), "{e}");
    }

    #[test]
    fn two_stages_need_a_second_weights_file() {
        let two = OK.replace("candidates: 8", "candidates: 8\n      stages: 2");
        let p = NodeParams::from_yaml_str(&two, "pdfactor", "t.yaml").unwrap();
        assert_eq!((p.policy_stages, p.policy_fine_weights.as_str()), (2, ""));
        let trained = two.replace("random_weights: true", "weights: a.safetensors");
        let e = NodeParams::from_yaml_str(&trained, "pdfactor", "t.yaml").unwrap_err();
        assert!(e.to_string().contains("policy.fine_weights"), "{e}");
        let both = trained.replace("stages: 2", "stages: 2\n      fine_weights: b.safetensors");
        assert!(NodeParams::from_yaml_str(&both, "pdfactor", "t.yaml").is_ok());
        let one = both.replace("stages: 2", "stages: 1");
        let e = NodeParams::from_yaml_str(&one, "pdfactor", "t.yaml").unwrap_err();
        assert!(e.to_string().contains("policy.stages is 1"), "{e}");
        let three = two.replace("stages: 2", "stages: 3");
        let e = NodeParams::from_yaml_str(&three, "pdfactor", "t.yaml").unwrap_err();
        assert!(e.to_string().contains("policy.stages"), "{e}");
    }

    #[test]
    fn gripper_opening_maps_joint_range() {
        let p = NodeParams::default();
        assert_eq!(p.gripper_opening(0.0), 1.0);
        assert_eq!(p.gripper_opening(0.8), 0.0);
        assert!((p.gripper_opening(0.4) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn overrides_apply_over_the_file_and_are_checked() {
        let o = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let p = NodeParams::from_yaml_str_with(
            OK,
            "pdfactor",
            "t.yaml",
            &o(&["topics.execution_status:=", "policy.candidates:=4", "trigger.auto:=false"]),
        )
        .unwrap();
        assert_eq!((p.topic_execution_status.as_str(), p.policy_candidates), ("", 4));
        let off =
            NodeParams::from_yaml_str_with(OK, "pdfactor", "t.yaml", &o(&["cloud.max_width:=0"]))
                .unwrap();
        assert_eq!(off.cloud_reduction().bin_factor(640), 1);
        assert_eq!(NodeParams::default().cloud_reduction().bin_factor(640), 5);
        assert!(!p.auto_trigger && p.executor_wait().is_none());
        assert!(NodeParams::from_yaml_str(OK, "pdfactor", "t.yaml")
            .unwrap()
            .executor_wait()
            .is_some());
        for (bad, names) in [
            ("policy.candidates=4", "key:=value"),
            ("policy.candidatez:=4", "policy.candidatez"),
            ("policy.candidates:=many", "policy.candidates"),
            ("policy.candidates:=0", "policy.candidates"),
            ("executor.result_timeout_s:=0", "executor.result_timeout_s"),
            ("cloud.max_width:=-1", "cloud.max_width"),
            ("cloud.voxel_m:=1.0", "cloud.voxel_m"),
            ("cloud.sync_s:=-0.1", "cloud.sync_s"),
            ("cloud.sync_s:=2", "cloud.sync_s"),
        ] {
            let e = NodeParams::from_yaml_str_with(OK, "pdfactor", "t.yaml", &o(&[bad]))
                .unwrap_err()
                .to_string();
            assert!(e.contains(names), "{bad}: {e}");
        }
    }

    #[test]
    fn table_covers_every_value() {
        assert_eq!(NodeParams::TABLE.len(), NodeParams::default().values().len());
        assert!(NodeParams::markdown_table().contains("`policy.weights`"));
    }
}
