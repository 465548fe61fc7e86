//! Node parameters: one table defines each key, its type, default and documentation. The table
//! drives the YAML loader (unknown or ill-typed keys are errors naming the key), the ROS 2
//! parameter declarations and the README's parameter table (`pdfactor params --markdown`).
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
use thiserror::Error;

/// A parameter value as ROS 2 types it.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    Bool(bool),
    Integer(i64),
    Double(f64),
    String(String),
    DoubleArray(Vec<f64>),
}

#[derive(Debug, Error)]
pub enum ParamError {
    #[error("cannot read parameters file {path}: {reason}")]
    Io { path: String, reason: String },
    #[error("parameters file {path} is not valid YAML: {reason}")]
    Yaml { path: String, reason: String },
    #[error("parameters file {path}: no '{node}: ros__parameters:' mapping (top-level keys: {found:?})")]
    NoNodeSection { path: String, node: String, found: Vec<String> },
    #[error("unknown parameter '{0}' (see `pdfactor params` for the list)")]
    Unknown(String),
    #[error("parameter '{key}' must be {expected}, got {got}")]
    Type { key: String, expected: &'static str, got: String },
    #[error("parameter '{key}': {reason}")]
    Invalid { key: String, reason: String },
}

pub(crate) trait ParamType: Sized {
    const TYPE: &'static str;
    fn from_yaml(key: &str, v: &Value) -> Result<Self, ParamError>;
    fn to_param(&self) -> ParamValue;
}

fn type_err(key: &str, expected: &'static str, v: &Value) -> ParamError {
    let got = serde_norway::to_string(v).unwrap_or_else(|_| format!("{v:?}"));
    ParamError::Type { key: key.to_string(), expected, got: got.trim().to_string() }
}

impl ParamType for String {
    const TYPE: &'static str = "string";
    fn from_yaml(key: &str, v: &Value) -> Result<Self, ParamError> {
        v.as_str().map(str::to_string).ok_or_else(|| type_err(key, "a string", v))
    }
    fn to_param(&self) -> ParamValue {
        ParamValue::String(self.clone())
    }
}

impl ParamType for bool {
    const TYPE: &'static str = "bool";
    fn from_yaml(key: &str, v: &Value) -> Result<Self, ParamError> {
        v.as_bool().ok_or_else(|| type_err(key, "a bool", v))
    }
    fn to_param(&self) -> ParamValue {
        ParamValue::Bool(*self)
    }
}

impl ParamType for i64 {
    const TYPE: &'static str = "integer";
    fn from_yaml(key: &str, v: &Value) -> Result<Self, ParamError> {
        v.as_i64().ok_or_else(|| type_err(key, "an integer", v))
    }
    fn to_param(&self) -> ParamValue {
        ParamValue::Integer(*self)
    }
}

impl ParamType for f64 {
    const TYPE: &'static str = "double";
    fn from_yaml(key: &str, v: &Value) -> Result<Self, ParamError> {
        // ROS accepts an integer literal for a double parameter only as an error; we are kinder
        // because YAML writers often drop the ".0".
        v.as_f64().ok_or_else(|| type_err(key, "a number", v))
    }
    fn to_param(&self) -> ParamValue {
        ParamValue::Double(*self)
    }
}

impl ParamType for Vec<f64> {
    const TYPE: &'static str = "double[]";
    fn from_yaml(key: &str, v: &Value) -> Result<Self, ParamError> {
        let seq = v.as_sequence().ok_or_else(|| type_err(key, "a list of numbers", v))?;
        seq.iter().map(|x| x.as_f64().ok_or_else(|| type_err(key, "a list of numbers", v))).collect()
    }
    fn to_param(&self) -> ParamValue {
        ParamValue::DoubleArray(self.clone())
    }
}

/// Defines a parameter struct from a table of `field: type = default; "key"; "doc";` rows
/// (`params! { struct Name; rows }`; without `struct Name;` it defines `NodeParams`): the
/// struct, `Default`, `TABLE` (key, type, doc), `set(key, yaml)`, `values()` and the loaders
/// `load(path, node)` / `from_yaml_str(text, node, path)` (which end with the struct's own
/// `validate()`).
macro_rules! params {
    (struct $name:ident; $( $field:ident : $ty:ty = $default:expr ; $key:literal ; $doc:literal ; )*) => {
        /// All parameters of this node. See its `params!` table (and README) for meanings.
        #[derive(Debug, Clone, PartialEq)]
        pub struct $name { $( #[doc = $doc] pub $field: $ty, )* }

        impl Default for $name {
            fn default() -> Self { Self { $( $field: $default, )* } }
        }

        impl $name {
            /// (key, type, documentation) of every parameter.
            pub const TABLE: &'static [(&'static str, &'static str, &'static str)] =
                &[ $( ($key, <$ty as ParamType>::TYPE, $doc), )* ];

            fn set(&mut self, key: &str, v: &Value) -> Result<(), ParamError> {
                match key {
                    $( $key => { self.$field = <$ty as ParamType>::from_yaml(key, v)?; Ok(()) } )*
                    _ => Err(ParamError::Unknown(key.to_string())),
                }
            }

            /// Every parameter with its current value, in table order.
            pub fn values(&self) -> Vec<(&'static str, ParamValue)> {
                vec![ $( ($key, self.$field.to_param()), )* ]
            }

            /// Loads `node_name: ros__parameters:` from a ROS 2 parameters YAML file. Keys absent
            /// from the file keep their defaults; `/**` sections (all nodes) apply first.
            pub fn load(path: &std::path::Path, node_name: &str) -> Result<Self, ParamError> {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| ParamError::Io { path: path.display().to_string(), reason: e.to_string() })?;
                Self::from_yaml_str(&text, node_name, &path.display().to_string())
            }

            /// As [`Self::load`], from the file's text (`path` names it in errors).
            pub fn from_yaml_str(text: &str, node_name: &str, path: &str) -> Result<Self, ParamError> {
                let mut params = Self::default();
                $crate::logic::node::params::for_each_param(text, node_name, path, |k, v| params.set(k, v))?;
                params.validate()?;
                Ok(params)
            }
        }
    };
    ($($rows:tt)*) => { params! { struct NodeParams; $($rows)* } };
}
pub(crate) use params;

pub(crate) fn s(v: &str) -> String {
    v.to_string()
}

params! {
    base_frame: String = s("base_link"); "base_frame"; "Frame every input must be in and every output is expressed in.";
    topic_points: String = s("/points"); "topics.points"; "PointCloud2 input (best-effort, depth 1), calibrated into base_frame.";
    topic_instruction: String = s("/instruction"); "topics.instruction"; "std_msgs/String instruction input (reliable). Empty string ends the episode.";
    topic_joint_states: String = s("/joint_states"); "topics.joint_states"; "sensor_msgs/JointState input; joints matched by name.";
    topic_trigger: String = s("/pdfactor/trigger"); "topics.trigger"; "std_msgs/Empty: infer now on the latest inputs, even if the robot is not at rest.";
    topic_action: String = s("/pdfactor/action"); "topics.action"; "pdfactor_msgs/KeyframeAction output (reliable).";
    topic_target_pose: String = s("/pdfactor/target_pose"); "topics.target_pose"; "geometry_msgs/PoseStamped of the chosen target, for RViz.";
    topic_markers: String = s("/pdfactor/markers"); "topics.markers"; "visualization_msgs/MarkerArray: target gripper and sampled candidates.";
    topic_status: String = s("/pdfactor/status"); "topics.status"; "pdfactor_msgs/PolicyStatus output (reliable), on every transition and at status_rate_hz.";
    scene_min: Vec<f64> = vec![0.2, -0.5, -0.05]; "scene.min"; "Scene box minimum corner in base_frame (m); points outside are dropped and actions outside rejected.";
    scene_max: Vec<f64> = vec![1.0, 0.5, 0.6]; "scene.max"; "Scene box maximum corner in base_frame (m).";
    robot_model: String = s("ur5e"); "robot.model"; "Arm, ur5 or ur5e: its closed-form kinematics serve IK and the safety checks, and proprioception when robot.urdf is empty.";
    robot_urdf: String = s(""); "robot.urdf"; "Robot description with a `tcp` link, for the proprioception FK (relative paths: from the working directory); '' = the closed form. Checked against robot.model + robot.tcp_offset_z at start.";
    tcp_offset_z: f64 = 0.152; "robot.tcp_offset_z"; "TCP (between the finger pads) offset from tool0 along its z axis (m).";
    gripper_joint: String = s("finger_joint"); "robot.gripper_joint"; "Gripper joint name in joint_states ('' = none: gripper assumed open).";
    gripper_open_position: f64 = 0.0; "robot.gripper_open_position"; "Gripper joint position when fully open.";
    gripper_closed_position: f64 = 0.8; "robot.gripper_closed_position"; "Gripper joint position when fully closed.";
    rest_velocity: f64 = 0.02; "trigger.rest_velocity"; "The arm is at rest when every joint speed is below this (rad/s).";
    settle_time_s: f64 = 0.3; "trigger.settle_time_s"; "How long the arm must stay at rest before a cloud counts as taken at rest (s).";
    auto_trigger: bool = true; "trigger.auto"; "Infer automatically on a new cloud taken at rest; false = only on the trigger topic.";
    retry_s: f64 = 2.0; "trigger.retry_s"; "After an action, wait for the arm to move before inferring again, at most this long (s, on the cloud stamps): an action the executor refused is retried after it instead of on every new cloud (0 = infer on the next cloud).";
    moved_rad: f64 = crate::logic::node::episode::MOVED_RAD; "trigger.moved_rad"; "After an action, the arm counts as having moved (the action executed) once a joint is this far from where it was when the action was decided (rad), or the gripper opening changed by a tenth of its range; speed blips in place (a settling grasp) do not count.";
    max_keyframes: i64 = 20; "trigger.max_keyframes"; "Keyframes per episode after which the episode ends (0 = no limit).";
    cloud_timeout_s: f64 = 2.0; "staleness.cloud_s"; "A cloud received longer ago than this is not used (s).";
    joint_states_timeout_s: f64 = 0.5; "staleness.joint_states_s"; "Joint states received longer ago than this are not used (s).";
    status_rate_hz: f64 = 2.0; "status_rate_hz"; "Rate of periodic status messages (Hz).";
    policy_weights: String = s(""); "policy.weights"; "safetensors file of a trained model ('' requires policy.random_weights).";
    policy_preset: String = s("micro"); "policy.preset"; "Model preset when running random weights: micro, tiny, small, base.";
    policy_random_weights: bool = false; "policy.random_weights"; "Run seeded random weights (plumbing tests only: actions are marked untrained).";
    policy_seed: i64 = 0; "policy.seed"; "Seed for random weights and for sampling noise.";
    policy_candidates: i64 = 32; "policy.candidates"; "Candidates sampled in parallel per decision (the densest mode is chosen).";
    policy_steps: i64 = 10; "policy.steps"; "Few-step diffusion sampling steps.";
    policy_eta: f64 = 0.0; "policy.eta"; "DDIM eta (0 = deterministic given the initial noise, 1 = DDPM-like).";
    text_encoder_dir: String = s(""); "policy.text_encoder_dir"; "Directory of the frozen text encoder, family read from its config.json: a sentence-transformers BERT (model_type bert) or a Hugging Face CLIP text model (model_type clip_text_model, or clip with text_config) ('' = all-MiniLM-L6-v2 shipped in the project venv).";
    publish_candidates: bool = true; "markers.candidates"; "Publish every sampled candidate as a marker.";
    safety_check_reach: bool = true; "safety.check_reach"; "Refuse targets no IK solution within the joint limits reaches (nearest to the current joints).";
    safety_max_step_m: f64 = 0.75; "safety.max_step_m"; "Refuse targets farther than this from the current TCP (m).";
    safety_max_step_deg: f64 = 150.0; "safety.max_step_deg"; "Refuse targets rotated more than this from the current TCP (degrees; 180 = no limit).";
    safety_check_collision: bool = true; "safety.check_collision"; "Refuse targets where the gripper (box model) reaches below scene.min z or comes within the margin of a cloud point.";
    safety_collision_margin_m: f64 = -0.003; "safety.collision_margin_m"; "A cloud point collides when closer than this to the gripper boxes (m; 0 = inside them, > 0 demands clearance, < 0 tolerates penetration, at least -0.01).";
    safety_grasp_radius_m: f64 = 0.04; "safety.grasp_radius_m"; "Cloud points within this radius of the target TCP are the object to grasp, not obstacles (m).";
    safety_collision_nudge_m: f64 = 0.01; "safety.collision_nudge_m"; "A candidate refused only by the collision check is moved to the nearest pose within this distance that passes every check, before lower-ranked candidates are tried (m; 0 = off, at most 0.05).";
    safety_self_filter_m: f64 = 0.01; "safety.self_filter_m"; "Cloud points within this distance of the gripper boxes or arm-link capsules at the current joints are the robot itself (m).";
}

impl NodeParams {
    /// The safety checks' configuration (`safety.*`).
    pub fn safety_config(&self) -> crate::core::safety::SafetyConfig {
        crate::core::safety::SafetyConfig {
            check_reach: self.safety_check_reach,
            max_step_m: self.safety_max_step_m,
            max_step_rad: self.safety_max_step_deg.to_radians(),
            check_collision: self.safety_check_collision,
            collision_margin_m: self.safety_collision_margin_m,
            grasp_radius_m: self.safety_grasp_radius_m,
            self_filter_m: self.safety_self_filter_m,
            ..crate::core::safety::SafetyConfig::default()
        }
    }

    /// Checks ranges and cross-parameter rules.
    pub fn validate(&self) -> Result<(), ParamError> {
        let inv = |key: &str, reason: String| Err(ParamError::Invalid { key: key.to_string(), reason });
        if self.scene_min.len() != 3 {
            return inv("scene.min", format!("needs 3 numbers, got {}", self.scene_min.len()));
        }
        if self.scene_max.len() != 3 {
            return inv("scene.max", format!("needs 3 numbers, got {}", self.scene_max.len()));
        }
        self.scene_bounds()?;
        if let Err(e) = self.robot_model.parse::<crate::core::kinematics::ur::UrModel>() {
            return inv("robot.model", e.to_string());
        }
        for (key, v) in [
            ("trigger.rest_velocity", self.rest_velocity),
            ("staleness.cloud_s", self.cloud_timeout_s),
            ("staleness.joint_states_s", self.joint_states_timeout_s),
            ("status_rate_hz", self.status_rate_hz),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return inv(key, format!("must be > 0, got {v}"));
            }
        }
        if !(self.settle_time_s.is_finite() && self.settle_time_s >= 0.0) {
            return inv("trigger.settle_time_s", format!("must be >= 0, got {}", self.settle_time_s));
        }
        if !(self.retry_s.is_finite() && self.retry_s >= 0.0) {
            return inv("trigger.retry_s", format!("must be >= 0, got {}", self.retry_s));
        }
        if !(self.moved_rad.is_finite() && self.moved_rad > 0.0) {
            return inv("trigger.moved_rad", format!("must be > 0, got {}", self.moved_rad));
        }
        if self.max_keyframes < 0 {
            return inv("trigger.max_keyframes", format!("must be >= 0, got {}", self.max_keyframes));
        }
        if !(1..=1024).contains(&self.policy_candidates) {
            return inv("policy.candidates", format!("must be in 1..=1024, got {}", self.policy_candidates));
        }
        if !(1..=1000).contains(&self.policy_steps) {
            return inv("policy.steps", format!("must be in 1..=1000, got {}", self.policy_steps));
        }
        if !(0.0..=1.0).contains(&self.policy_eta) {
            return inv("policy.eta", format!("must be in [0, 1], got {}", self.policy_eta));
        }
        for (key, v) in [
            ("safety.max_step_m", self.safety_max_step_m),
            ("safety.max_step_deg", self.safety_max_step_deg),
            ("safety.grasp_radius_m", self.safety_grasp_radius_m),
            ("safety.self_filter_m", self.safety_self_filter_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return inv(key, format!("must be a finite number >= 0, got {v}"));
            }
        }
        if !(self.safety_collision_nudge_m.is_finite() && (0.0..=0.05).contains(&self.safety_collision_nudge_m)) {
            return inv("safety.collision_nudge_m", format!("must be between 0 and 0.05, got {}", self.safety_collision_nudge_m));
        }
        if !(self.safety_collision_margin_m.is_finite() && self.safety_collision_margin_m >= -0.01) {
            return inv("safety.collision_margin_m", format!("must be a finite number >= -0.01, got {}", self.safety_collision_margin_m));
        }
        if self.safety_max_step_m == 0.0 || self.safety_max_step_deg == 0.0 {
            return inv("safety.max_step_m", "a zero step limit refuses every action".into());
        }
        if self.policy_weights.is_empty() && !self.policy_random_weights {
            return inv("policy.weights", "no weights file given; set policy.weights, or policy.random_weights: true for plumbing tests".into());
        }
        if self.gripper_open_position == self.gripper_closed_position && !self.gripper_joint.is_empty() {
            return inv("robot.gripper_closed_position", "equals robot.gripper_open_position".into());
        }
        Ok(())
    }

    /// The scene box of `scene.min` / `scene.max`.
    pub fn scene_bounds(&self) -> Result<crate::core::cloud::SceneBounds, ParamError> {
        scene_bounds(&self.scene_min, &self.scene_max)
    }

    /// The arm model of `robot.model`, `robot.tcp_offset_z` and `robot.urdf` (loads and checks
    /// the URDF when one is given).
    pub fn arm_model(&self) -> Result<crate::core::kinematics::arm::ArmModel, crate::core::kinematics::arm::ArmModelError> {
        crate::core::kinematics::arm::ArmModel::from_params(&self.robot_model, self.tcp_offset_z, &self.robot_urdf)
    }

    /// Gripper opening 0 (closed) ..= 1 (open) from the gripper joint position.
    pub fn gripper_opening(&self, position: f64) -> f32 {
        let t = (position - self.gripper_closed_position) / (self.gripper_open_position - self.gripper_closed_position);
        t.clamp(0.0, 1.0) as f32
    }

    /// The parameter table as Markdown, for the README.
    pub fn markdown_table() -> String {
        markdown_rows(Self::TABLE, NodeParams::default().values())
    }
}

/// The scene box of the `scene.min` / `scene.max` parameters (node and bridge alike).
pub(crate) fn scene_bounds(min: &[f64], max: &[f64]) -> Result<crate::core::cloud::SceneBounds, ParamError> {
    let corner = |key: &str, x: &[f64]| -> Result<[f32; 3], ParamError> {
        match x {
            [a, b, c] => Ok([*a as f32, *b as f32, *c as f32]),
            _ => Err(ParamError::Invalid { key: key.to_string(), reason: format!("needs 3 numbers, got {}", x.len()) }),
        }
    };
    crate::core::cloud::SceneBounds::new(corner("scene.min", min)?, corner("scene.max", max)?)
        .map_err(|e| ParamError::Invalid { key: "scene.min".into(), reason: e.to_string() })
}

/// A parameter table (key, type, doc) with its default values as Markdown.
pub(crate) fn markdown_rows(table: &[(&str, &str, &str)], defaults: Vec<(&'static str, ParamValue)>) -> String {
    let mut out = String::from("| parameter | type | default | meaning |\n|---|---|---|---|\n");
    for ((key, ty, doc), (_, v)) in table.iter().zip(defaults) {
        let d = match v {
            ParamValue::Bool(b) => b.to_string(),
            ParamValue::Integer(i) => i.to_string(),
            ParamValue::Double(x) => format!("{x}"),
            ParamValue::String(s) if s.is_empty() => "''".into(),
            ParamValue::String(s) => s,
            ParamValue::DoubleArray(a) => format!("{a:?}"),
        };
        out.push_str(&format!("| `{key}` | {ty} | `{d}` | {doc} |\n"));
    }
    out
}

/// Calls `set(dotted_key, value)` for every entry under `ros__parameters` of the `/**`,
/// `node_name` and `/node_name` sections of a ROS 2 parameters file, in that order (so a node's
/// own section overrides `/**`). No such section is an error listing the sections found.
pub(crate) fn for_each_param(
    text: &str,
    node_name: &str,
    path: &str,
    mut set: impl FnMut(&str, &Value) -> Result<(), ParamError>,
) -> Result<(), ParamError> {
    let doc: Value = serde_norway::from_str(text).map_err(|e| ParamError::Yaml { path: path.to_string(), reason: e.to_string() })?;
    let top = doc.as_mapping().ok_or_else(|| ParamError::Yaml { path: path.to_string(), reason: "top level is not a mapping".into() })?;
    let mut found_any = false;
    for name in [String::from("/**"), node_name.to_string(), format!("/{node_name}")] {
        let Some(rp) = top.get(Value::String(name)).and_then(|section| section.get("ros__parameters")) else { continue };
        found_any = true;
        let mut flat = Vec::new();
        flatten("", rp, &mut flat)?;
        for (k, v) in flat {
            set(&k, v)?;
        }
    }
    if !found_any {
        let found = top.keys().map(|k| k.as_str().unwrap_or("?").to_string()).collect();
        return Err(ParamError::NoNodeSection { path: path.to_string(), node: node_name.to_string(), found });
    }
    Ok(())
}

pub(crate) fn flatten<'a>(prefix: &str, v: &'a Value, out: &mut Vec<(String, &'a Value)>) -> Result<(), ParamError> {
    match v {
        Value::Mapping(m) => {
            for (k, child) in m {
                let Some(k) = k.as_str() else {
                    return Err(ParamError::Unknown(format!("{prefix}{k:?}")));
                };
                let key = if prefix.is_empty() { k.to_string() } else { format!("{prefix}.{k}") };
                flatten(&key, child, out)?;
            }
            Ok(())
        }
        _ => {
            out.push((prefix.to_string(), v));
            Ok(())
        }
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
        assert_eq!(p.topic_points, "/cam/points");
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
        let e = NodeParams::from_yaml_str("other:\n  ros__parameters: {}\n", "pdfactor", "t.yaml").unwrap_err();
        assert!(matches!(e, ParamError::NoNodeSection { .. }));
        let y = OK.replace("max: [1, 1, 1.5]", "max: [1, -2, 1.5]");
        assert!(NodeParams::from_yaml_str(&y, "pdfactor", "t.yaml").is_err());
        let y = OK.replace("random_weights: true", "random_weights: false");
        let e = NodeParams::from_yaml_str(&y, "pdfactor", "t.yaml").unwrap_err();
        assert!(e.to_string().contains("policy.weights"), "{e}");
    }

    #[test]
    fn gripper_opening_maps_joint_range() {
        let p = NodeParams::default();
        assert_eq!(p.gripper_opening(0.0), 1.0);
        assert_eq!(p.gripper_opening(0.8), 0.0);
        assert!((p.gripper_opening(0.4) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn table_covers_every_value() {
        assert_eq!(NodeParams::TABLE.len(), NodeParams::default().values().len());
        assert!(NodeParams::markdown_table().contains("`policy.weights`"));
    }
}
