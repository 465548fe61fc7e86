//! Picks the candidate the node publishes: the best one that passes every check of
//! `crate::safety` (pose, bounds, reach, step, table, collision) against the robot's current
//! joints and the scene cloud.

use crate::policy::Candidate;
use crate::safety::Checker;

pub use crate::safety::Refusal;

/// A candidate that passed every check of `crate::safety`.
#[derive(Debug, Clone, PartialEq)]
pub struct SafeChoice<'a> {
    pub index: usize,
    pub candidate: &'a Candidate,
    /// IK solution nearest the current joints.
    pub joints: [f64; 6],
    /// Why the best candidate was refused, when a lower-ranked one was chosen.
    pub best_refusal: Option<Refusal>,
}

/// The first candidate (best first) passing every check of `checker`, or the refusal of the
/// best one when none passes.
pub fn first_safe_checked<'a>(candidates: &'a [Candidate], checker: &Checker<'_>) -> Result<SafeChoice<'a>, Refusal> {
    let mut first_refusal = None;
    for (i, c) in candidates.iter().enumerate() {
        match checker.check(c.position, c.orientation_xyzw) {
            Ok(joints) => return Ok(SafeChoice { index: i, candidate: c, joints, best_refusal: first_refusal }),
            Err(r) => {
                first_refusal.get_or_insert(r);
            }
        }
    }
    Err(first_refusal.unwrap_or(Refusal::NonFinite))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::SceneBounds;
    use std::f64::consts::FRAC_PI_2;

    fn cand(p: [f64; 3], q: [f64; 4]) -> Candidate {
        Candidate { position: p, orientation_xyzw: q, gripper_open_prob: 1.0, collision_prob: 0.0, density: 1.0 }
    }

    #[test]
    fn refuses_bad_poses_and_falls_back() {
        use crate::kinematics::ur::{UrKinematics, UrModel};
        use crate::safety::SafetyConfig;
        // Pose and bounds checks only: reach and collision off.
        let cfg = SafetyConfig { check_reach: false, check_collision: false, max_step_m: f64::INFINITY, max_step_rad: 4.0, ..SafetyConfig::default() };
        let k = UrKinematics::new(UrModel::Ur5e, 0.152);
        let b = SceneBounds::new([0.0, -0.5, 0.0], [1.0, 0.5, 0.5]).unwrap();
        let checker = Checker::new(&cfg, b, &k, [0.0; 6], &[]);
        let id = [0.0, 0.0, 0.0, 1.0];
        let check = |c: &Candidate| checker.check(c.position, c.orientation_xyzw).map(|_| ());
        assert_eq!(check(&cand([0.5, 0.0, 0.1], id)), Ok(()));
        assert!(matches!(check(&cand([1.5, 0.0, 0.1], id)), Err(Refusal::OutsideBounds(_))));
        assert_eq!(check(&cand([f64::NAN, 0.0, 0.1], id)), Err(Refusal::NonFinite));
        assert!(matches!(check(&cand([0.5, 0.0, 0.1], [0.0, 0.0, 0.0, 2.0])), Err(Refusal::NotUnitQuaternion(_))));
        let list = [cand([2.0, 0.0, 0.0], id), cand([0.5, 0.0, 0.1], id)];
        assert_eq!(first_safe_checked(&list, &checker).unwrap().index, 1);
        assert!(matches!(first_safe_checked(&list[..1], &checker), Err(Refusal::OutsideBounds(_))));
    }

    #[test]
    fn full_checks_fall_back_past_unreachable_colliding_and_large_steps() {
        use crate::kinematics::ur::{UrKinematics, UrModel};
        use crate::pose::quat_xyzw_from_rotation;
        use crate::safety::SafetyConfig;
        use nalgebra::{Rotation3, Vector3};
        let k = UrKinematics::new(UrModel::Ur5e, 0.152);
        let home = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];
        let down = quat_xyzw_from_rotation(&Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
        let cfg = SafetyConfig { max_step_m: 0.5, ..SafetyConfig::default() };
        let b = SceneBounds::new([-2.0, -2.0, -0.05], [2.0, 2.0, 1.5]).unwrap();
        let obstacle: Vec<[f32; 3]> = (0..20).map(|i| [0.6, 0.0, 0.05 + i as f32 * 0.005]).collect();
        let checker = Checker::new(&cfg, b, &k, home, &obstacle);
        let list = [
            cand([1.7, 0.0, 0.3], down),   // out of reach
            cand([0.62, 0.0, 0.08], down), // the obstacle column inside the linkage
            cand([0.3, -0.4, 0.3], down),  // 0.56 m step
            cand([0.45, 0.1, 0.2], down),  // safe
        ];
        let reasons: Vec<&str> = list.iter().map(|c| checker.check(c.position, c.orientation_xyzw).map_or_else(|r| r.check(), |_| "ok")).collect();
        assert_eq!(reasons[0], "reach");
        assert_eq!(reasons[1], "collision");
        assert_eq!(reasons[2], "step");
        assert_eq!(reasons[3], "ok");
        let choice = first_safe_checked(&list, &checker).unwrap();
        assert_eq!(choice.index, 3);
        let reached = k.tcp_in_base_link(&choice.joints).translation.vector;
        assert!((reached - Vector3::new(0.45, 0.1, 0.2)).norm() < 1e-6);
        assert_eq!(choice.best_refusal.as_ref().map(|r| r.check()), Some("reach"));
        let only_bad = [list[0].clone(), list[1].clone(), list[2].clone()];
        assert_eq!(first_safe_checked(&only_bad, &checker).unwrap_err().check(), "reach");
    }
}
