//! The arm model that the node, `extract`, replay and the bridge build from their `robot.*`
//! parameters: forward kinematics to the TCP (the policy's proprioception) from the robot
//! description's `tcp` link when a URDF is configured, else from the UR closed form, and the
//! closed-form kinematics that IK and the safety checks use.
//!
//! Loading a URDF checks that its `tcp` link and the closed form (`robot.model` +
//! `robot.tcp_offset_z`) are the same TCP over a fixed spread of configurations, so a node whose
//! URDF and model disagree fails at start with the size of the disagreement instead of feeding
//! the policy one TCP while IK solves for another.

use std::f64::consts::FRAC_PI_2;
use std::path::Path;

use nalgebra::Isometry3;
use thiserror::Error;

use super::ik::{pose_error, JointLimits};
use super::ur::{UrKinematics, UrModel};
use super::urdf::{UrdfError, UrdfModel};

/// The link of a robot description that is the TCP (between the finger pads).
pub const TCP_LINK: &str = "tcp";

/// Largest URDF-vs-closed-form TCP disagreement accepted at load (m, and rad).
const AGREE_M: f64 = 1e-6;
const AGREE_RAD: f64 = 1e-6;

/// Configurations the agreement check runs over: home-like, stretched, folded, wrists turned.
const CHECK_Q: [[f64; 6]; 6] = [
    [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0],
    [0.3, -1.2, 1.4, -1.8, -1.5, 0.5],
    [-2.1, -0.4, 0.3, 0.9, 1.2, -2.8],
    [1.7, -2.6, 2.4, -3.0, 0.4, 3.0],
    [3.0, -0.1, -2.9, 1.5, -2.2, 1.1],
    [-0.7, -1.9, -1.2, 2.6, 2.9, -0.3],
];

#[derive(Debug, Error)]
pub enum ArmModelError {
    #[error("robot.model: {0}")]
    Model(#[from] crate::core::kinematics::ur::UnknownModel),
    #[error("robot.urdf {path}: {source}")]
    Urdf { path: String, source: UrdfError },
    #[error(
        "robot.urdf {path}: its 'tcp' link disagrees with robot.model {model} + robot.tcp_offset_z {tcp_offset_z} \
         by {mm:.3} mm / {deg:.4}° at q = {q:?}: fix one of the two"
    )]
    Disagrees { path: String, model: String, tcp_offset_z: f64, mm: f64, deg: f64, q: [f64; 6] },
}

/// Forward kinematics for proprioception plus the closed form for IK (see the module docs).
#[derive(Debug, Clone)]
pub struct ArmModel {
    /// Closed-form kinematics of the same arm: IK, the safety checks and their FK.
    pub closed_form: UrKinematics,
    /// The robot description and the index of its `tcp` link, when one is configured.
    urdf: Option<(UrdfModel, usize)>,
}

impl ArmModel {
    /// The UR closed form only (`robot.urdf` empty).
    pub fn closed_form(model: UrModel, tcp_offset_z: f64) -> Self {
        Self { closed_form: UrKinematics::new(model, tcp_offset_z), urdf: None }
    }

    /// From the `robot.*` parameters: `urdf` empty means the closed form only; a relative
    /// path is taken from the working directory.
    pub fn from_params(model: &str, tcp_offset_z: f64, urdf: &str) -> Result<Self, ArmModelError> {
        let m: UrModel = model.parse()?;
        if urdf.trim().is_empty() {
            return Ok(Self::closed_form(m, tcp_offset_z));
        }
        let description = UrdfModel::from_file(Path::new(urdf))
            .map_err(|source| ArmModelError::Urdf { path: urdf.to_string(), source })?;
        Self::with_description(m, tcp_offset_z, description, urdf)
    }

    /// With an already parsed description; `origin` names it in errors.
    pub fn with_description(
        model: UrModel,
        tcp_offset_z: f64,
        description: UrdfModel,
        origin: &str,
    ) -> Result<Self, ArmModelError> {
        let closed_form = UrKinematics::new(model, tcp_offset_z);
        let tcp = description.link_index(TCP_LINK).ok_or_else(|| ArmModelError::Urdf {
            path: origin.to_string(),
            source: UrdfError::NoFrame(TCP_LINK.to_string()),
        })?;
        for q in CHECK_Q {
            let (dt, dr) =
                pose_error(&description.link_poses(&q)[tcp], &closed_form.tcp_in_base_link(&q));
            if dt > AGREE_M || dr > AGREE_RAD {
                return Err(ArmModelError::Disagrees {
                    path: origin.to_string(),
                    model: format!("{model:?}").to_lowercase(),
                    tcp_offset_z,
                    mm: dt * 1e3,
                    deg: dr.to_degrees(),
                    q,
                });
            }
        }
        Ok(Self { closed_form, urdf: Some((description, tcp)) })
    }

    /// TCP pose in base_link at arm joints `q` (UR_JOINT_NAMES order): the URDF's `tcp` link
    /// when a description is loaded, else the closed form.
    pub fn tcp_in_base_link(&self, q: &[f64; 6]) -> Isometry3<f64> {
        match &self.urdf {
            Some((d, tcp)) => d.link_poses(q)[*tcp],
            None => self.closed_form.tcp_in_base_link(q),
        }
    }

    /// The loaded robot description, if any.
    pub fn description(&self) -> Option<&UrdfModel> {
        self.urdf.as_ref().map(|(d, _)| d)
    }

    /// Joint position limits: the description's when loaded, else the UR's.
    pub fn limits(&self) -> JointLimits {
        self.description().map_or_else(JointLimits::ur, |d| d.limits)
    }

    /// What the proprioception comes from, for logs.
    pub fn describe(&self) -> String {
        match &self.urdf {
            Some((d, _)) => {
                format!("URDF '{}' ({TCP_LINK} link), checked against the closed form", d.name)
            }
            None => "UR closed form (no robot.urdf)".to_string(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> String {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("urdf").join(name).display().to_string()
    }

    #[test]
    fn urdf_fk_is_the_closed_form_for_the_shipped_descriptions() {
        for (file, model, offset) in [("ur5e_2f85.urdf", "ur5e", 0.152), ("ur5.urdf", "ur5", 0.152)]
        {
            let arm = match ArmModel::from_params(model, offset, &shipped(file)) {
                Ok(a) => a,
                Err(ArmModelError::Disagrees { tcp_offset_z, mm, .. }) => {
                    panic!("{file}: {mm} mm at offset {tcp_offset_z}")
                }
                Err(e) => panic!("{file}: {e}"),
            };
            assert!(arm.description().is_some());
            let q = [0.4, -1.0, 1.1, -1.6, -1.4, 0.9];
            let (dt, dr) =
                pose_error(&arm.tcp_in_base_link(&q), &arm.closed_form.tcp_in_base_link(&q));
            assert!(dt < 1e-9 && dr < 1e-9, "{file}: {dt} m / {dr} rad");
        }
    }

    #[test]
    fn a_wrong_tcp_offset_or_model_is_refused_with_its_size() {
        let e = ArmModel::from_params("ur5e", 0.10, &shipped("ur5e_2f85.urdf")).unwrap_err();
        match e {
            ArmModelError::Disagrees { mm, .. } => assert!((mm - 52.0).abs() < 0.01, "{mm}"),
            other => panic!("{other}"),
        }
        assert!(matches!(
            ArmModel::from_params("ur5", 0.152, &shipped("ur5e_2f85.urdf")),
            Err(ArmModelError::Disagrees { .. })
        ));
        assert!(matches!(ArmModel::from_params("ur10", 0.152, ""), Err(ArmModelError::Model(_))));
        let missing = ArmModel::from_params("ur5e", 0.152, "/nonexistent/robot.urdf")
            .unwrap_err()
            .to_string();
        assert!(missing.contains("/nonexistent/robot.urdf"), "{missing}");
    }

    #[test]
    fn a_description_without_a_tcp_link_is_refused() {
        let text = std::fs::read_to_string(shipped("ur5e_2f85.urdf"))
            .unwrap()
            .replace("\"tcp\"", "\"pads\"");
        let d = UrdfModel::from_urdf_str(&text).unwrap();
        let e =
            ArmModel::with_description(UrModel::Ur5e, 0.152, d, "edited").unwrap_err().to_string();
        assert!(e.contains("'tcp'"), "{e}");
    }

    #[test]
    fn without_a_description_it_is_the_closed_form() {
        let arm = ArmModel::from_params("ur5e", 0.152, " ").unwrap();
        assert!(arm.description().is_none());
        let q = [0.1, -1.3, 1.2, -1.4, -1.5, 0.2];
        assert_eq!(arm.tcp_in_base_link(&q), arm.closed_form.tcp_in_base_link(&q));
        assert_eq!(arm.limits(), JointLimits::ur());
    }
}
