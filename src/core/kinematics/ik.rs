//! Closed-form inverse kinematics of the UR arms (up to 8 branches), after K. Hawkins,
//! "Analytic Inverse Kinematics for the Universal Robots UR-5/UR-10 Arms" (2013), written
//! for the DH convention of `ur.rs`: `T_i = Rz(θi) Tz(di) Tx(ai) Rx(αi)`, and for targets
//! given as TCP poses in `base_link`, undoing `tcp_in_base_link = Rz(π) · DH(q) · Tz(tcp)`.
//!
//! Derivation used (base frame, flange pose `R, p`):
//! * wrist centre `p05 = p − d6·z6`; `p05x·s1 − p05y·c1 = d4` gives θ1 (2 branches);
//! * `z6x·s1 − z6y·c1 = c5` gives θ5 (2 branches);
//! * `M = (Rz(θ1) Rx(π/2))ᵀ R = Rz(θ234) Ry(−θ5) Rz(θ6)` (ZYZ) gives θ6 from its third row
//!   and θ234 from `M Rz(θ6)ᵀ Ry(−θ5)ᵀ = Rz(θ234)`;
//! * `p04 = p05 − d5·z4` in frame 1 is a planar 2-link problem in (a2, a3): θ3 (2 branches), θ2;
//!   θ4 = θ234 − θ2 − θ3.

use std::f64::consts::{PI, TAU};

use nalgebra::{Isometry3, Matrix3, Rotation3, Vector3};
use thiserror::Error;

use super::ur::UrKinematics;

/// Below this |sin θ5| the wrist is singular (z6 ∥ z4): θ6 is then taken from the current joints.
const WRIST_SINGULAR: f64 = 1e-7;
/// A branch whose FK misses the target by more than this (m, rad) is dropped.
const RESIDUAL_TOL: f64 = 1e-6;

/// Per-joint position limits (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub lower: [f64; 6],
    pub upper: [f64; 6],
}

impl JointLimits {
    /// ur_description's defaults for the UR5/UR5e: ±2π everywhere, elbow ±π.
    pub fn ur() -> Self {
        let mut lower = [-TAU; 6];
        let mut upper = [TAU; 6];
        lower[2] = -PI;
        upper[2] = PI;
        Self { lower, upper }
    }

    pub fn contains(&self, q: &[f64; 6]) -> bool {
        (0..6).all(|i| q[i] >= self.lower[i] && q[i] <= self.upper[i])
    }
}

impl Default for JointLimits {
    fn default() -> Self {
        Self::ur()
    }
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum IkError {
    #[error("IK target or current joints are not finite")]
    NonFinite,
    #[error("target out of reach: {0}")]
    Unreachable(&'static str),
    #[error("{branches} IK branch(es) reach the target but none within the joint limits")]
    OutsideLimits { branches: usize },
}

fn wrap(a: f64) -> f64 {
    let mut x = a.rem_euclid(TAU);
    if x > PI {
        x -= TAU;
    }
    x
}

/// Pose error between two isometries: (translation m, rotation angle rad).
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let dt = (a.translation.vector - b.translation.vector).norm();
    let dr = a.rotation.angle_to(&b.rotation);
    (dt, dr)
}

impl UrKinematics {
    /// Flange pose in the controller's `base` frame for a TCP target in `base_link`.
    fn flange_target(&self, tcp_in_base_link: &Isometry3<f64>) -> Isometry3<f64> {
        let base_from_base_link = Isometry3::rotation(Vector3::z() * PI).inverse();
        base_from_base_link
            * tcp_in_base_link
            * Isometry3::translation(0.0, 0.0, -self.tcp_offset_z)
    }

    /// Every closed-form IK branch (at most 8) reaching `tcp_in_base_link`, angles in (−π, π].
    /// `q6_hint` is used for θ6 when the wrist is singular (sin θ5 ≈ 0), where θ6 is free.
    /// Branches are verified by FK; an error when none reaches the target.
    pub fn ik_branches(
        &self,
        tcp_in_base_link: &Isometry3<f64>,
        q6_hint: f64,
    ) -> Result<Vec<[f64; 6]>, IkError> {
        let t = tcp_in_base_link;
        if !(t.translation.vector.iter().all(|v| v.is_finite())
            && t.rotation.coords.iter().all(|v| v.is_finite())
            && q6_hint.is_finite())
        {
            return Err(IkError::NonFinite);
        }
        let dh = &self.dh;
        let (d1, a2, a3, d4, d5, d6) = (dh.d[0], dh.a[1], dh.a[2], dh.d[3], dh.d[4], dh.d[5]);
        let f = self.flange_target(t);
        let r: Matrix3<f64> = *f.rotation.to_rotation_matrix().matrix();
        let p = f.translation.vector;
        let z6 = r.column(2).into_owned();
        let p05 = p - z6 * d6;
        let rxy = p05.x.hypot(p05.y);
        if rxy < d4 {
            return Err(IkError::Unreachable(
                "wrist centre inside the shoulder offset cylinder (|p05_xy| < d4)",
            ));
        }
        let phi = p05.y.atan2(p05.x);
        let asin = (d4 / rxy).clamp(-1.0, 1.0).asin();
        let mut out = Vec::with_capacity(8);
        let mut why = "wrist (θ5) cannot reach the orientation";
        for th1 in [phi + asin, phi + PI - asin] {
            let (s1, c1) = th1.sin_cos();
            let c5 = (z6.x * s1 - z6.y * c1).clamp(-1.0, 1.0);
            let a5 = c5.acos();
            for th5 in [a5, -a5] {
                let s5 = th5.sin();
                // M = (Rz(θ1) Rx(π/2))ᵀ R; rows of the transpose: (c1, s1, 0), (0, 0, 1), (s1, −c1, 0).
                let r01 = Matrix3::new(c1, 0.0, s1, s1, 0.0, -c1, 0.0, 1.0, 0.0);
                let m = r01.transpose() * r;
                // At the wrist singularity only θ4 + θ6 (θ5 = 0) or θ4 − θ6 (θ5 = π) is fixed:
                // snap θ5 and keep the current θ6.
                let (th5, th6) = if s5.abs() < WRIST_SINGULAR {
                    (if c5 > 0.0 { 0.0 } else { PI }, q6_hint)
                } else {
                    (th5, (-m[(2, 1)] / s5).atan2(m[(2, 0)] / s5))
                };
                let rz6 = Rotation3::from_axis_angle(&Vector3::z_axis(), th6);
                let ry5 = Rotation3::from_axis_angle(&Vector3::y_axis(), -th5);
                let n = m * rz6.matrix().transpose() * ry5.matrix().transpose();
                let th234 = n[(1, 0)].atan2(n[(0, 0)]);
                let (s234, c234) = th234.sin_cos();
                let z4 = Vector3::new(c1 * s234, s1 * s234, -c234);
                let p04 = p05 - z4 * d5;
                let x = c1 * p04.x + s1 * p04.y;
                let y = p04.z - d1;
                let c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3);
                if c3.abs() > 1.0 + 1e-12 {
                    why = "wrist too far from (or too close to) the shoulder for the upper arm and forearm";
                    continue;
                }
                let a3c = c3.clamp(-1.0, 1.0).acos();
                for th3 in [a3c, -a3c] {
                    let s3 = th3.sin();
                    let th2 = y.atan2(x) - (a3 * s3).atan2(a2 + a3 * c3.clamp(-1.0, 1.0));
                    let th4 = th234 - th2 - th3;
                    let q = [wrap(th1), wrap(th2), wrap(th3), wrap(th4), wrap(th5), wrap(th6)];
                    let (dt, dr) = pose_error(&self.tcp_in_base_link(&q), t);
                    if dt <= RESIDUAL_TOL && dr <= RESIDUAL_TOL {
                        out.push(q);
                    } else {
                        why = "no branch reproduces the target (numerically degenerate)";
                    }
                }
            }
        }
        if out.is_empty() {
            return Err(IkError::Unreachable(why));
        }
        Ok(out)
    }

    /// The IK solution within `limits` nearest (Euclidean in joint space) to `current`, over
    /// every branch and every 2π-equivalent of each joint angle. This is what the arm would
    /// move to for a TCP target in `base_link`.
    pub fn ik_nearest(
        &self,
        tcp_in_base_link: &Isometry3<f64>,
        current: &[f64; 6],
        limits: &JointLimits,
    ) -> Result<[f64; 6], IkError> {
        if !current.iter().all(|v| v.is_finite()) {
            return Err(IkError::NonFinite);
        }
        let branches = self.ik_branches(tcp_in_base_link, current[5])?;
        let mut best: Option<([f64; 6], f64)> = None;
        for b in &branches {
            let mut q = [0.0; 6];
            let mut ok = true;
            for i in 0..6 {
                match nearest_equivalent(b[i], current[i], limits.lower[i], limits.upper[i]) {
                    Some(v) => q[i] = v,
                    None => {
                        ok = false;
                        break;
                    }
                }
            }
            if !ok {
                continue;
            }
            let d: f64 = (0..6).map(|i| (q[i] - current[i]).powi(2)).sum();
            if best.as_ref().is_none_or(|(_, bd)| d < *bd) {
                best = Some((q, d));
            }
        }
        best.map(|(q, _)| q).ok_or(IkError::OutsideLimits { branches: branches.len() })
    }
}

/// `a + 2πk` within [lo, hi] nearest to `near`, if any.
fn nearest_equivalent(a: f64, near: f64, lo: f64, hi: f64) -> Option<f64> {
    let k = ((near - a) / TAU).round();
    let mut best: Option<f64> = None;
    for dk in [-1.0, 0.0, 1.0] {
        let v = a + (k + dk) * TAU;
        if v >= lo - 1e-12
            && v <= hi + 1e-12
            && best.is_none_or(|b| (v - near).abs() < (b - near).abs())
        {
            best = Some(v.clamp(lo, hi));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::kinematics::ur::UrModel;
    use nalgebra::UnitQuaternion;

    fn rng(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed;
        move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn round_trip_1000_random_poses_both_models() {
        let limits = JointLimits::ur();
        for model in [UrModel::Ur5, UrModel::Ur5e] {
            let k = UrKinematics::new(model, 0.152);
            let mut u = rng(42);
            let (mut max_dt, mut max_dr, mut exact) = (0.0f64, 0.0f64, 0);
            let t0 = std::time::Instant::now();
            for _ in 0..1000 {
                let q: [f64; 6] = std::array::from_fn(|i| {
                    if i == 2 {
                        (u() * 2.0 - 1.0) * 3.1
                    } else {
                        (u() * 2.0 - 1.0) * 6.2
                    }
                });
                let target = k.tcp_in_base_link(&q);
                let cur: [f64; 6] = std::array::from_fn(|i| q[i] + (u() - 0.5) * 0.2);
                let sol = k.ik_nearest(&target, &cur, &limits).expect("FK pose must be reachable");
                assert!(limits.contains(&sol));
                let (dt, dr) = pose_error(&k.tcp_in_base_link(&sol), &target);
                max_dt = max_dt.max(dt);
                max_dr = max_dr.max(dr);
                // q itself is a solution within the limits, so the chosen one is at least as near.
                let dist =
                    |a: &[f64; 6]| (0..6).map(|i| (a[i] - cur[i]).powi(2)).sum::<f64>().sqrt();
                assert!(
                    dist(&sol) <= dist(&q) + 1e-6,
                    "{model:?}: {sol:?} farther from {cur:?} than {q:?}"
                );
                if (0..6).all(|i| (sol[i] - q[i]).abs() < 1e-6) {
                    exact += 1;
                }
            }
            assert!(
                max_dt <= 1e-6 && max_dr <= 1e-6,
                "{model:?}: round trip {max_dt} m {max_dr} rad"
            );
            // Away from branch-merging singularities the nearest solution is q itself.
            assert!(
                exact >= 900,
                "{model:?}: nearest branch was the sampled q only {exact}/1000 times"
            );
            eprintln!("{model:?}: IK round trip max {max_dt:.2e} m {max_dr:.2e} rad, {exact}/1000 = sampled q, {:.1} us/solve (test profile)", t0.elapsed().as_secs_f64() * 1e6 / 1000.0);
        }
    }

    #[test]
    fn finds_eight_branches_for_a_generic_pose() {
        let k = UrKinematics::new(UrModel::Ur5, 0.0);
        let q = [0.1, -0.5, 0.5, 0.0, 0.8, 0.0];
        let b = k.ik_branches(&k.tcp_in_base_link(&q), 0.0).unwrap();
        assert_eq!(b.len(), 8);
        for s in &b {
            let (dt, dr) = pose_error(&k.tcp_in_base_link(s), &k.tcp_in_base_link(&q));
            assert!(dt < 1e-9 && dr < 1e-9);
        }
        // Pairwise distinct.
        for i in 0..8 {
            for j in 0..i {
                assert!((0..6).any(|a| (b[i][a] - b[j][a]).abs() > 1e-6));
            }
        }
    }

    #[test]
    fn unreachable_poses_are_errors() {
        let k = UrKinematics::new(UrModel::Ur5e, 0.152);
        let l = JointLimits::ur();
        let cur = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0];
        let rot = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI);
        // Far outside the ~0.85 m + tool reach.
        let far = Isometry3::from_parts(Vector3::new(2.0, 0.0, 0.3).into(), rot);
        assert!(matches!(k.ik_nearest(&far, &cur, &l), Err(IkError::Unreachable(_))));
        // Wrist centre on the base axis (inside the d4 cylinder).
        let axis = Isometry3::from_parts(
            Vector3::new(0.0, 0.0, 0.6 + 0.0996 + 0.152).into(),
            UnitQuaternion::identity(),
        );
        assert!(matches!(k.ik_nearest(&axis, &cur, &l), Err(IkError::Unreachable(_))));
        let nan = Isometry3::from_parts(Vector3::new(f64::NAN, 0.0, 0.3).into(), rot);
        assert_eq!(k.ik_nearest(&nan, &cur, &l), Err(IkError::NonFinite));
    }

    #[test]
    fn limits_exclude_branches() {
        let k = UrKinematics::new(UrModel::Ur5e, 0.152);
        let q = [0.4, -1.1, 1.3, -1.7, -1.4, 0.7];
        let t = k.tcp_in_base_link(&q);
        // Only the sampled branch's elbow sign allowed, and the shoulder narrowed: the answer
        // must be q even when the current joints are nearer to another branch.
        let mut l = JointLimits::ur();
        l.lower[2] = 0.0;
        l.lower[0] = 0.0;
        l.upper[0] = 1.0;
        l.lower[4] = -PI;
        l.upper[4] = 0.0;
        let sol = k.ik_nearest(&t, &[0.4, -1.1, -1.3, -1.7, 1.4, 0.7], &l).unwrap();
        assert!(l.contains(&sol));
        let (dt, dr) = pose_error(&k.tcp_in_base_link(&sol), &t);
        assert!(dt < 1e-9 && dr < 1e-9);
        // Limits no branch satisfies.
        let mut none = JointLimits::ur();
        none.lower[0] = 2.0;
        none.upper[0] = 2.1;
        assert!(matches!(k.ik_nearest(&t, &q, &none), Err(IkError::OutsideLimits { .. })));
    }

    #[test]
    fn wrist_singularity_keeps_current_q6() {
        let k = UrKinematics::new(UrModel::Ur5e, 0.152);
        let q = [0.3, -1.2, 1.4, -1.8, 0.0, 0.5];
        let t = k.tcp_in_base_link(&q);
        let sol = k.ik_nearest(&t, &q, &JointLimits::ur()).unwrap();
        let (dt, dr) = pose_error(&k.tcp_in_base_link(&sol), &t);
        assert!(dt < 1e-9 && dr < 1e-9, "{dt} {dr}");
        assert!((sol[5] - 0.5).abs() < 1e-9, "{sol:?}");
    }

    #[test]
    fn nearest_equivalent_wraps_within_limits() {
        assert!((nearest_equivalent(-0.1, 6.0, -TAU, TAU).unwrap() - (TAU - 0.1)).abs() < 1e-12);
        // 0.1 + 2π is beyond +2π: the in-limit equivalent is 0.1 itself.
        assert!((nearest_equivalent(0.1, 6.0, -TAU, TAU).unwrap() - 0.1).abs() < 1e-12);
        assert!((nearest_equivalent(3.0, -3.0, -PI, PI).unwrap() - 3.0).abs() < 1e-12);
        assert_eq!(nearest_equivalent(3.0, 0.0, -1.0, 1.0), None);
    }
}
