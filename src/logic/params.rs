//! Table-driven ROS 2 parameters, for the node and the bridge alike: one table row defines each
//! key, its type, default and documentation. The table drives the YAML loader (unknown or
//! ill-typed keys are errors naming the key), the ROS 2 parameter declarations and the
//! parameter tables of the documentation (`pdfactor params --markdown`). The keys that describe
//! the cell (scene box, robot, safety checks, staleness) are defined once, in [`cell_params!`],
//! for both.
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
    StringArray(Vec<String>),
}

#[derive(Debug, Error)]
pub enum ParamError {
    #[error("cannot read parameters file {path}: {reason}")]
    Io { path: String, reason: String },
    #[error("parameters file {path} is not valid YAML: {reason}")]
    Yaml { path: String, reason: String },
    #[error(
        "parameters file {path}: no '{node}: ros__parameters:' mapping (top-level keys: {found:?})"
    )]
    NoNodeSection { path: String, node: String, found: Vec<String> },
    #[error("unknown parameter '{0}' (see `pdfactor params` for the list)")]
    Unknown(String),
    #[error("parameter '{key}' must be {expected}, got {got}")]
    Type { key: String, expected: &'static str, got: String },
    #[error("parameter '{key}': {reason}")]
    Invalid { key: String, reason: String },
    #[error("parameter override '{text}': {reason}")]
    Override { text: String, reason: String },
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
        seq.iter()
            .map(|x| x.as_f64().ok_or_else(|| type_err(key, "a list of numbers", v)))
            .collect()
    }
    fn to_param(&self) -> ParamValue {
        ParamValue::DoubleArray(self.clone())
    }
}

/// A list of strings; a single string is a list of one (`topics.points: /points`).
impl ParamType for Vec<String> {
    const TYPE: &'static str = "string[]";
    fn from_yaml(key: &str, v: &Value) -> Result<Self, ParamError> {
        if let Some(one) = v.as_str() {
            return Ok(vec![one.to_string()]);
        }
        let seq =
            v.as_sequence().ok_or_else(|| type_err(key, "a string or a list of strings", v))?;
        seq.iter()
            .map(|x| {
                x.as_str()
                    .map(str::to_string)
                    .ok_or_else(|| type_err(key, "a string or a list of strings", v))
            })
            .collect()
    }
    fn to_param(&self) -> ParamValue {
        ParamValue::StringArray(self.clone())
    }
}

/// Defines a parameter struct from a table of `field: type = default; "key"; "doc";` rows
/// (`params! { struct Name; rows }`): the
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
                Self::from_yaml_str_with(text, node_name, path, &[])
            }

            /// As [`Self::load`], then `overrides` (`key:=value`, as `ros2 run ... -p` takes
            /// them; the value is YAML) on top of the file, before validation.
            pub fn load_with(path: &std::path::Path, node_name: &str, overrides: &[String]) -> Result<Self, ParamError> {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| ParamError::Io { path: path.display().to_string(), reason: e.to_string() })?;
                Self::from_yaml_str_with(&text, node_name, &path.display().to_string(), overrides)
            }

            /// As [`Self::load_with`], from the file's text.
            pub fn from_yaml_str_with(text: &str, node_name: &str, path: &str, overrides: &[String]) -> Result<Self, ParamError> {
                let mut params = Self::default();
                $crate::logic::params::for_each_param(text, node_name, path, |k, v| params.set(k, v))?;
                for o in overrides {
                    let (key, value) = $crate::logic::params::parse_override(o)?;
                    params.set(&key, &value)?;
                }
                params.validate()?;
                Ok(params)
            }
        }
    };
}
pub(crate) use params;

pub(crate) fn s(v: &str) -> String {
    v.to_string()
}

/// Defines a parameter struct whose table holds the cell's keys (scene box, robot, safety
/// checks, staleness) between its own rows: `cell_params! { struct Name; head { rows } robot {
/// rows } safety { rows } tail { rows } }` puts `head`, then `scene.*` and `robot.*`, then the
/// struct's own `robot` rows, the shared `safety.*`, its own `safety` rows, `staleness.*`, and
/// `tail`. It also defines `scene_bounds()`, `safety_config()`, `gripper_opening()` and
/// `validate_cell()` (the shared keys' checks, for the struct's `validate()` to call).
macro_rules! cell_params {
    (struct $name:ident; head { $($head:tt)* } robot { $($robot:tt)* } safety { $($safety:tt)* } tail { $($tail:tt)* }) => {
        $crate::logic::params::params! {
            struct $name;
            $($head)*
            scene_min: Vec<f64> = vec![0.2, -0.5, -0.05]; "scene.min"; "Scene box minimum corner in base_frame (m): cloud points outside are dropped, targets outside refused.";
            scene_max: Vec<f64> = vec![1.0, 0.5, 0.6]; "scene.max"; "Scene box maximum corner in base_frame (m).";
            robot_model: String = $crate::logic::params::s("ur5e"); "robot.model"; "Arm, ur5 or ur5e: its closed-form kinematics serve IK and the safety checks.";
            tcp_offset_z: f64 = 0.152; "robot.tcp_offset_z"; "TCP (between the finger pads) offset from tool0 along its z axis (m); a URDF's tcp link must agree.";
            gripper_joint: String = $crate::logic::params::s("finger_joint"); "robot.gripper_joint"; "Gripper joint name in joint_states ('' = none: gripper assumed open).";
            gripper_open_position: f64 = 0.0; "robot.gripper_open_position"; "Gripper joint position (and the bridge's gripper command) when fully open.";
            gripper_closed_position: f64 = 0.8; "robot.gripper_closed_position"; "Gripper joint position (and the bridge's gripper command) when fully closed.";
            $($robot)*
            safety_check_reach: bool = true; "safety.check_reach"; "Refuse targets no IK solution within the joint limits reaches (nearest to the current joints).";
            safety_max_step_m: f64 = 0.75; "safety.max_step_m"; "Refuse targets farther than this from the current TCP (m).";
            safety_max_step_deg: f64 = 150.0; "safety.max_step_deg"; "Refuse targets rotated more than this from the current TCP (degrees; 180 = no limit).";
            safety_check_collision: bool = true; "safety.check_collision"; "Refuse targets where the gripper (box model) reaches below scene.min z or comes within the margin of a cloud point.";
            safety_collision_margin_m: f64 = -0.003; "safety.collision_margin_m"; "A cloud point collides when closer than this to the gripper boxes (m; 0 = inside them, > 0 demands clearance, < 0 tolerates penetration, at least -0.01).";
            safety_grasp_radius_m: f64 = 0.04; "safety.grasp_radius_m"; "Cloud points within this radius of the target TCP are the object to grasp, not obstacles (m).";
            safety_self_filter_m: f64 = 0.01; "safety.self_filter_m"; "Cloud points within this distance of the gripper boxes or arm-link capsules at the current joints are the robot itself (m).";
            $($safety)*
            cloud_timeout_s: f64 = 2.0; "staleness.cloud_s"; "A cloud received longer ago than this is not used (s).";
            joint_states_timeout_s: f64 = 0.5; "staleness.joint_states_s"; "Joint states received longer ago than this are not used (s).";
            tf_history_s: f64 = 10.0; "tf.history_s"; "Seconds of /tf history kept per transform; a cloud is moved into base_frame along /tf and /tf_static at its stamp, which must lie inside it.";
            use_sim_time: bool = false; "use_sim_time"; "Time is /clock (rosgraph_msgs/Clock) instead of the wall clock: ages, staleness and status stamps follow it, and nothing goes stale while it stands still.";
            $($tail)*
        }

        impl $name {
            /// The scene box of `scene.min` / `scene.max`.
            pub fn scene_bounds(&self) -> Result<$crate::core::cloud::SceneBounds, $crate::logic::params::ParamError> {
                $crate::logic::params::scene_bounds(&self.scene_min, &self.scene_max)
            }

            /// The safety checks' configuration (`safety.*`).
            pub fn safety_config(&self) -> $crate::core::safety::SafetyConfig {
                $crate::core::safety::SafetyConfig {
                    check_reach: self.safety_check_reach,
                    max_step_m: self.safety_max_step_m,
                    max_step_rad: self.safety_max_step_deg.to_radians(),
                    check_collision: self.safety_check_collision,
                    collision_margin_m: self.safety_collision_margin_m,
                    grasp_radius_m: self.safety_grasp_radius_m,
                    self_filter_m: self.safety_self_filter_m,
                    ..$crate::core::safety::SafetyConfig::default()
                }
            }

            /// Gripper opening 0 (closed) ..= 1 (open) from the gripper joint position.
            pub fn gripper_opening(&self, position: f64) -> f32 {
                let t = (position - self.gripper_closed_position) / (self.gripper_open_position - self.gripper_closed_position);
                t.clamp(0.0, 1.0) as f32
            }

            /// Checks the cell's keys: the same rules for the node and the bridge.
            fn validate_cell(&self) -> Result<(), $crate::logic::params::ParamError> {
                $crate::logic::params::validate_cell(&$crate::logic::params::CellValues {
                    scene_min: &self.scene_min,
                    scene_max: &self.scene_max,
                    robot_model: &self.robot_model,
                    tcp_offset_z: self.tcp_offset_z,
                    gripper_joint: &self.gripper_joint,
                    gripper_open_position: self.gripper_open_position,
                    gripper_closed_position: self.gripper_closed_position,
                    safety_max_step_m: self.safety_max_step_m,
                    safety_max_step_deg: self.safety_max_step_deg,
                    safety_collision_margin_m: self.safety_collision_margin_m,
                    safety_grasp_radius_m: self.safety_grasp_radius_m,
                    safety_self_filter_m: self.safety_self_filter_m,
                    cloud_timeout_s: self.cloud_timeout_s,
                    joint_states_timeout_s: self.joint_states_timeout_s,
                    tf_history_s: self.tf_history_s,
                })
            }
        }
    };
}
pub(crate) use cell_params;

/// The values of the cell's keys that [`validate_cell`] checks.
pub(crate) struct CellValues<'a> {
    pub scene_min: &'a [f64],
    pub scene_max: &'a [f64],
    pub robot_model: &'a str,
    pub tcp_offset_z: f64,
    pub gripper_joint: &'a str,
    pub gripper_open_position: f64,
    pub gripper_closed_position: f64,
    pub safety_max_step_m: f64,
    pub safety_max_step_deg: f64,
    pub safety_collision_margin_m: f64,
    pub safety_grasp_radius_m: f64,
    pub safety_self_filter_m: f64,
    pub cloud_timeout_s: f64,
    pub joint_states_timeout_s: f64,
    pub tf_history_s: f64,
}

/// The rules of the cell's keys, named by key.
pub(crate) fn validate_cell(c: &CellValues) -> Result<(), ParamError> {
    let inv = |key: &str, reason: String| Err(ParamError::Invalid { key: key.to_string(), reason });
    scene_bounds(c.scene_min, c.scene_max)?;
    if let Err(e) = c.robot_model.parse::<crate::core::kinematics::ur::UrModel>() {
        return inv("robot.model", e.to_string());
    }
    for (key, v) in [
        ("robot.tcp_offset_z", c.tcp_offset_z),
        ("robot.gripper_open_position", c.gripper_open_position),
        ("robot.gripper_closed_position", c.gripper_closed_position),
    ] {
        if !v.is_finite() {
            return inv(key, format!("must be finite, got {v}"));
        }
    }
    for (key, v) in [
        ("staleness.cloud_s", c.cloud_timeout_s),
        ("staleness.joint_states_s", c.joint_states_timeout_s),
        ("tf.history_s", c.tf_history_s),
        ("safety.max_step_m", c.safety_max_step_m),
        ("safety.max_step_deg", c.safety_max_step_deg),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return inv(key, format!("must be a finite number > 0, got {v}"));
        }
    }
    for (key, v) in [
        ("safety.grasp_radius_m", c.safety_grasp_radius_m),
        ("safety.self_filter_m", c.safety_self_filter_m),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return inv(key, format!("must be a finite number >= 0, got {v}"));
        }
    }
    if !(c.safety_collision_margin_m.is_finite() && c.safety_collision_margin_m >= -0.01) {
        return inv(
            "safety.collision_margin_m",
            format!("must be a finite number >= -0.01, got {}", c.safety_collision_margin_m),
        );
    }
    if c.gripper_open_position == c.gripper_closed_position && !c.gripper_joint.is_empty() {
        return inv("robot.gripper_closed_position", "equals robot.gripper_open_position".into());
    }
    Ok(())
}

/// `diagnostics.rate_hz` (node and bridge alike): 0 (off) up to 100 Hz.
pub(crate) fn validate_diagnostics_rate(rate_hz: f64) -> Result<(), ParamError> {
    if rate_hz.is_finite() && (0.0..=100.0).contains(&rate_hz) {
        Ok(())
    } else {
        Err(ParamError::Invalid {
            key: "diagnostics.rate_hz".into(),
            reason: format!("must be between 0 (off) and 100, got {rate_hz}"),
        })
    }
}

/// The scene box of the `scene.min` / `scene.max` parameters (node and bridge alike).
pub fn scene_bounds(
    min: &[f64],
    max: &[f64],
) -> Result<crate::core::cloud::SceneBounds, ParamError> {
    let corner = |key: &str, x: &[f64]| -> Result<[f32; 3], ParamError> {
        match x {
            [a, b, c] => Ok([*a as f32, *b as f32, *c as f32]),
            _ => Err(ParamError::Invalid {
                key: key.to_string(),
                reason: format!("needs 3 numbers, got {}", x.len()),
            }),
        }
    };
    crate::core::cloud::SceneBounds::new(corner("scene.min", min)?, corner("scene.max", max)?)
        .map_err(|e| ParamError::Invalid { key: "scene.min".into(), reason: e.to_string() })
}

/// A parameter table (key, type, doc) with its default values as Markdown.
pub(crate) fn markdown_rows(
    table: &[(&str, &str, &str)],
    defaults: Vec<(&'static str, ParamValue)>,
) -> String {
    let mut out = String::from("| parameter | type | default | meaning |\n|---|---|---|---|\n");
    for ((key, ty, doc), (_, v)) in table.iter().zip(defaults) {
        let d = match v {
            ParamValue::Bool(b) => b.to_string(),
            ParamValue::Integer(i) => i.to_string(),
            ParamValue::Double(x) => format!("{x}"),
            ParamValue::String(s) if s.is_empty() => "''".into(),
            ParamValue::String(s) => s,
            ParamValue::DoubleArray(a) => format!("{a:?}"),
            ParamValue::StringArray(a) => format!("[{}]", a.join(", ")),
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
    let doc: Value = serde_norway::from_str(text)
        .map_err(|e| ParamError::Yaml { path: path.to_string(), reason: e.to_string() })?;
    let top = doc.as_mapping().ok_or_else(|| ParamError::Yaml {
        path: path.to_string(),
        reason: "top level is not a mapping".into(),
    })?;
    let mut found_any = false;
    for name in [String::from("/**"), node_name.to_string(), format!("/{node_name}")] {
        let Some(rp) =
            top.get(Value::String(name)).and_then(|section| section.get("ros__parameters"))
        else {
            continue;
        };
        found_any = true;
        let mut flat = Vec::new();
        flatten("", rp, &mut flat)?;
        for (k, v) in flat {
            set(&k, v)?;
        }
    }
    if !found_any {
        let found = top.keys().map(|k| k.as_str().unwrap_or("?").to_string()).collect();
        return Err(ParamError::NoNodeSection {
            path: path.to_string(),
            node: node_name.to_string(),
            found,
        });
    }
    Ok(())
}

/// `key:=value` (the value in YAML: `0.5`, `true`, `/topic`, `''`, `[1, 2]`).
pub fn parse_override(text: &str) -> Result<(String, Value), ParamError> {
    let bad = |reason: &str| ParamError::Override { text: text.to_string(), reason: reason.into() };
    let (key, value) = text.split_once(":=").ok_or_else(|| bad("expected key:=value"))?;
    let key = key.trim();
    if key.is_empty() {
        return Err(bad("empty key"));
    }
    let value = if value.trim().is_empty() {
        Value::String(String::new())
    } else {
        serde_norway::from_str(value).map_err(|e| bad(&format!("value is not YAML: {e}")))?
    };
    Ok((key.to_string(), value))
}

pub(crate) fn flatten<'a>(
    prefix: &str,
    v: &'a Value,
    out: &mut Vec<(String, &'a Value)>,
) -> Result<(), ParamError> {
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
