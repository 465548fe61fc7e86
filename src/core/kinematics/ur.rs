//! UR forward kinematics from the Denavit–Hartenberg parameters Universal Robots publishes.
//!
//! The DH chain starts in the controller's `base` frame, which is `base_link` rotated by π
//! about z (ur_description). Everything the policy sees is in `base_link`, so
//! `tcp_in_base_link = Rz(π) · DH(q) · Tz(tcp_offset)`.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// UR joint names in chain order (ur_description / ur_robot_driver).
pub const UR_JOINT_NAMES: [&str; 6] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UrModel {
    Ur5,
    Ur5e,
}

/// A robot model name that is not a known UR arm.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown robot model '{0}' (known: ur5, ur5e)")]
pub struct UnknownModel(pub String);

impl std::str::FromStr for UrModel {
    type Err = UnknownModel;
    fn from_str(s: &str) -> Result<Self, UnknownModel> {
        match s {
            "ur5" => Ok(Self::Ur5),
            "ur5e" => Ok(Self::Ur5e),
            other => Err(UnknownModel(other.to_string())),
        }
    }
}

/// DH parameters of one UR arm (metres, radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UrDh {
    pub d: [f64; 6],
    pub a: [f64; 6],
    pub alpha: [f64; 6],
}

impl UrDh {
    pub fn of(model: UrModel) -> Self {
        let alpha = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];
        match model {
            UrModel::Ur5 => Self {
                d: [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823],
                a: [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0],
                alpha,
            },
            UrModel::Ur5e => Self {
                d: [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996],
                a: [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0],
                alpha,
            },
        }
    }

    /// Flange (`tool0`) pose in the controller's `base` frame.
    pub fn flange_in_base(&self, q: &[f64; 6]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (i, &qi) in q.iter().enumerate() {
            let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), qi);
            let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), self.alpha[i]);
            t = t
                * Isometry3::from_parts(Translation3::new(0.0, 0.0, self.d[i]), rz)
                * Isometry3::from_parts(Translation3::new(self.a[i], 0.0, 0.0), rx);
        }
        t
    }

    /// Every DH frame in the controller's `base` frame: `frames[0]` = base, `frames[i]` = frame i
    /// after joint i (`frames[6]` = flange).
    #[allow(clippy::needless_range_loop)] // i indexes q, d, a, alpha and out together
    pub fn frames_in_base(&self, q: &[f64; 6]) -> [Isometry3<f64>; 7] {
        let mut out = [Isometry3::identity(); 7];
        for (i, &qi) in q.iter().enumerate() {
            let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), qi);
            let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), self.alpha[i]);
            out[i + 1] = out[i]
                * Isometry3::from_parts(Translation3::new(0.0, 0.0, self.d[i]), rz)
                * Isometry3::from_parts(Translation3::new(self.a[i], 0.0, 0.0), rx);
        }
        out
    }
}

/// Forward kinematics to the TCP in `base_link`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UrKinematics {
    pub dh: UrDh,
    /// TCP offset from the flange along the flange's z axis (metres).
    pub tcp_offset_z: f64,
}

impl UrKinematics {
    pub fn new(model: UrModel, tcp_offset_z: f64) -> Self {
        Self { dh: UrDh::of(model), tcp_offset_z }
    }

    /// The controller's `base` frame in `base_link` (Rz(π)).
    pub fn base_link_from_base() -> Isometry3<f64> {
        Isometry3::rotation(Vector3::z() * PI)
    }

    pub fn tcp_in_base_link(&self, q: &[f64; 6]) -> Isometry3<f64> {
        let base_link_from_base = Isometry3::rotation(Vector3::z() * PI);
        base_link_from_base
            * self.dh.flange_in_base(q)
            * Isometry3::translation(0.0, 0.0, self.tcp_offset_z)
    }
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum JointError {
    #[error("joint_states lacks {missing:?} (got names {got:?})")]
    Missing { missing: Vec<String>, got: Vec<String> },
    #[error("joint_states has {names} names but {positions} positions")]
    LengthMismatch { names: usize, positions: usize },
    #[error("joint '{0}' has a non-finite position")]
    NonFinite(String),
    #[error("joint '{0}' appears more than once")]
    Duplicate(String),
}

/// Picks the six UR joints out of a JointState-like (names, values) pair, by name.
pub fn arm_joints(names: &[String], positions: &[f64]) -> Result<[f64; 6], JointError> {
    if names.len() != positions.len() {
        return Err(JointError::LengthMismatch { names: names.len(), positions: positions.len() });
    }
    let mut q = [0.0; 6];
    let mut missing = Vec::new();
    for (i, want) in UR_JOINT_NAMES.iter().enumerate() {
        let mut at = names.iter().enumerate().filter(|(_, n)| n == want).map(|(k, _)| k);
        if let (Some(_), Some(_)) = (at.next(), at.next()) {
            return Err(JointError::Duplicate(want.to_string()));
        }
        match names.iter().position(|n| n == want) {
            Some(k) => {
                if !positions[k].is_finite() {
                    return Err(JointError::NonFinite(want.to_string()));
                }
                q[i] = positions[k];
            }
            None => missing.push(want.to_string()),
        }
    }
    if !missing.is_empty() {
        return Err(JointError::Missing { missing, got: names.to_vec() });
    }
    Ok(q)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_states_with_repeated_missing_or_non_finite_joints_are_refused() {
        let names: Vec<String> = UR_JOINT_NAMES.iter().map(|s| s.to_string()).collect();
        assert_eq!(arm_joints(&names, &[0.1; 6]), Ok([0.1; 6]));
        let mut twice = names.clone();
        twice.push("elbow_joint".into());
        assert_eq!(arm_joints(&twice, &[0.1; 7]), Err(JointError::Duplicate("elbow_joint".into())));
        assert!(matches!(arm_joints(&names[1..], &[0.1; 5]), Err(JointError::Missing { .. })));
        assert!(matches!(arm_joints(&names, &[0.1; 5]), Err(JointError::LengthMismatch { .. })));
        let mut nan = [0.1; 6];
        nan[2] = f64::NAN;
        assert_eq!(arm_joints(&names, &nan), Err(JointError::NonFinite("elbow_joint".into())));
    }

    #[test]
    fn zero_configuration_matches_closed_form() {
        // At q = 0 the UR arm is stretched along -x of `base`: flange at
        // (a2 + a3, -(d4 + d6), d1 - d5) in `base`, so (-(a2+a3), d4+d6, d1-d5) in base_link.
        for model in [UrModel::Ur5, UrModel::Ur5e] {
            let dh = UrDh::of(model);
            let k = UrKinematics::new(model, 0.0);
            let p = k.tcp_in_base_link(&[0.0; 6]).translation.vector;
            let want = Vector3::new(-(dh.a[1] + dh.a[2]), dh.d[3] + dh.d[5], dh.d[0] - dh.d[4]);
            assert!((p - want).norm() < 1e-12, "{model:?}: {p:?} vs {want:?}");
        }
    }

    #[test]
    fn closed_form_position_for_random_joints() {
        // Flange position in `base` written out by hand from the DH rows (independent of the
        // matrix product in `flange_in_base`).
        let dh = UrDh::of(UrModel::Ur5);
        let (d1, a2, a3, d4, d5, d6) = (dh.d[0], dh.a[1], dh.a[2], dh.d[3], dh.d[4], dh.d[5]);
        let mut s = 7u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 * PI - PI
        };
        for _ in 0..100 {
            let q = [rnd(), rnd(), rnd(), rnd(), rnd(), rnd()];
            let (c1, s1) = (q[0].cos(), q[0].sin());
            let (c5, s5) = (q[4].cos(), q[4].sin());
            let q23 = q[1] + q[2];
            let q234 = q23 + q[3];
            let x = c1 * (a2 * q[1].cos() + a3 * q23.cos() + d5 * q234.sin()) + s1 * (d4 + d6 * c5)
                - d6 * c1 * q234.cos() * s5;
            let y = s1 * (a2 * q[1].cos() + a3 * q23.cos() + d5 * q234.sin())
                - c1 * (d4 + d6 * c5)
                - d6 * s1 * q234.cos() * s5;
            let z = d1 + a2 * q[1].sin() + a3 * q23.sin() - d5 * q234.cos() - d6 * q234.sin() * s5;
            let p = dh.flange_in_base(&q).translation.vector;
            assert!((p - Vector3::new(x, y, z)).norm() < 1e-9, "q {q:?}: {p:?} vs {x} {y} {z}");
        }
    }

    #[test]
    fn dh_frames_end_at_the_flange() {
        let dh = UrDh::of(UrModel::Ur5e);
        let q = [0.3, -1.2, 1.4, -1.8, -FRAC_PI_2, 0.5];
        let f = dh.frames_in_base(&q);
        assert_eq!(f[0], Isometry3::identity());
        let flange = dh.flange_in_base(&q);
        assert!((f[6].translation.vector - flange.translation.vector).norm() < 1e-12);
        assert!(f[6].rotation.angle_to(&flange.rotation) < 1e-12);
        // Shoulder frame origin at d1 on the base axis, whatever q.
        assert!((f[1].translation.vector - Vector3::new(0.0, 0.0, dh.d[0])).norm() < 1e-12);
    }

    #[test]
    fn tcp_offset_is_along_flange_z() {
        let k0 = UrKinematics::new(UrModel::Ur5e, 0.0);
        let k = UrKinematics::new(UrModel::Ur5e, 0.15);
        let q = [0.3, -1.2, 1.4, -1.8, -FRAC_PI_2, 0.5];
        let f = k0.tcp_in_base_link(&q);
        let t = k.tcp_in_base_link(&q);
        let z_axis = f.rotation * Vector3::z();
        assert!((t.translation.vector - f.translation.vector - z_axis * 0.15).norm() < 1e-12);
    }

    #[test]
    fn joints_matched_by_name_not_index() {
        let names: Vec<String> = [
            "finger_joint",
            "wrist_3_joint",
            "elbow_joint",
            "shoulder_pan_joint",
            "wrist_2_joint",
            "shoulder_lift_joint",
            "wrist_1_joint",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let pos = vec![0.8, 6.0, 3.0, 1.0, 5.0, 2.0, 4.0];
        assert_eq!(arm_joints(&names, &pos).unwrap(), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let bad: Vec<String> = vec!["joint_a".into(), "joint_b".into()];
        assert!(matches!(arm_joints(&bad, &[0.0, 0.0]), Err(JointError::Missing { .. })));
        assert!(matches!(arm_joints(&names, &pos[..3]), Err(JointError::LengthMismatch { .. })));
    }
}
