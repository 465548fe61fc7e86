//! Picks the candidate the node publishes: the best one that passes every check of
//! `crate::core::safety` (pose, bounds, reach, step, table, collision) against the robot's current
//! joints and the scene cloud. A candidate refused only by the collision check may be moved
//! (nudged) by at most `Nudge::radius_m` to the nearest pose that passes every check.

use crate::core::policy::Candidate;
use crate::core::safety::Checker;

pub use crate::core::safety::Refusal;

/// Candidates refused for collision that are nudged (best first) before the rest are only
/// checked as sampled: each nudge search costs up to a few hundred checks.
const NUDGED_CANDIDATES: usize = 3;

/// Lattice steps per radius of the nudge search (step = radius / this).
const NUDGE_STEPS: i32 = 4;

/// Why nudging exists: a grasp the policy places a few millimetres off (in the simulated cell,
/// a finger or the linkage 2–10 mm into a drawer front the expert clears by 0.5 mm) is refused,
/// and without it the node falls back to a lower-ranked candidate, often one outside the chosen
/// mode altogether. The
/// nearest clear pose within a centimetre keeps the policy's intent; it passes every check, so
/// it is as safe as any other published target.
#[derive(Debug, Clone, PartialEq)]
pub struct Nudge {
    pub radius_m: f64,
    /// Translations tried, nearest first (`radius_m` = 0: none).
    offsets: Vec<[f64; 3]>,
}

impl Nudge {
    /// Translations on a lattice of step `radius_m / 4` within `radius_m` (0 disables).
    pub fn new(radius_m: f64) -> Self {
        let mut offsets = Vec::new();
        if radius_m.is_finite() && radius_m > 0.0 {
            let step = radius_m / NUDGE_STEPS as f64;
            for i in -NUDGE_STEPS..=NUDGE_STEPS {
                for j in -NUDGE_STEPS..=NUDGE_STEPS {
                    for k in -NUDGE_STEPS..=NUDGE_STEPS {
                        let n2 = i * i + j * j + k * k;
                        if n2 > 0 && n2 <= NUDGE_STEPS * NUDGE_STEPS {
                            offsets.push(([i, j, k], n2));
                        }
                    }
                }
            }
            // Nearest first; among equals, upward first (away from the table), then a fixed order.
            offsets.sort_by_key(|&([i, j, k], n2)| (n2, -k, i, j));
            return Self {
                radius_m,
                offsets: offsets
                    .into_iter()
                    .map(|([i, j, k], _)| [i as f64 * step, j as f64 * step, k as f64 * step])
                    .collect(),
            };
        }
        Self { radius_m: 0.0, offsets: Vec::new() }
    }

    /// No nudging.
    pub fn off() -> Self {
        Self::new(0.0)
    }
}

/// A candidate that passed every check of `crate::core::safety`.
#[derive(Debug, Clone, PartialEq)]
pub struct SafeChoice<'a> {
    pub index: usize,
    pub candidate: &'a Candidate,
    /// The position that passed: the candidate's, or its nudged one.
    pub position: [f64; 3],
    /// How far the candidate was moved to clear a collision (m; 0 = as sampled).
    pub nudged_m: f64,
    /// IK solution nearest the current joints.
    pub joints: [f64; 6],
    /// Why the best candidate was refused, when a lower-ranked or nudged one was chosen.
    pub best_refusal: Option<Refusal>,
}

/// The first candidate (best first) passing every check of `checker`, nudged within
/// `nudge.radius_m` when it fails only the collision check (the first `NUDGED_CANDIDATES` of
/// those), or the refusal of the best one when none passes.
pub fn first_safe_checked<'a>(
    candidates: &'a [Candidate],
    checker: &Checker<'_>,
    nudge: &Nudge,
) -> Result<SafeChoice<'a>, Refusal> {
    let mut first_refusal = None;
    let mut nudged = 0;
    for (i, c) in candidates.iter().enumerate() {
        match checker.check(c.position, c.orientation_xyzw) {
            Ok(joints) => {
                return Ok(SafeChoice {
                    index: i,
                    candidate: c,
                    position: c.position,
                    nudged_m: 0.0,
                    joints,
                    best_refusal: first_refusal,
                })
            }
            Err(r) => {
                let collided = matches!(r, Refusal::Collision { .. });
                first_refusal.get_or_insert(r);
                if collided && nudged < NUDGED_CANDIDATES && !nudge.offsets.is_empty() {
                    nudged += 1;
                    for o in &nudge.offsets {
                        let p = [c.position[0] + o[0], c.position[1] + o[1], c.position[2] + o[2]];
                        if let Ok(joints) = checker.check(p, c.orientation_xyzw) {
                            let nudged_m = (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]).sqrt();
                            return Ok(SafeChoice {
                                index: i,
                                candidate: c,
                                position: p,
                                nudged_m,
                                joints,
                                best_refusal: first_refusal,
                            });
                        }
                    }
                }
            }
        }
    }
    Err(first_refusal.unwrap_or(Refusal::NonFinite))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::cloud::SceneBounds;
    use std::f64::consts::FRAC_PI_2;

    fn cand(p: [f64; 3], q: [f64; 4]) -> Candidate {
        Candidate {
            position: p,
            orientation_xyzw: q,
            gripper_open_prob: 1.0,
            collision_prob: 0.0,
            density: 1.0,
        }
    }

    #[test]
    fn refuses_bad_poses_and_falls_back() {
        use crate::core::kinematics::ur::{UrKinematics, UrModel};
        use crate::core::safety::SafetyConfig;
        // Pose and bounds checks only: reach and collision off.
        let cfg = SafetyConfig {
            check_reach: false,
            check_collision: false,
            max_step_m: f64::INFINITY,
            max_step_rad: 4.0,
            ..SafetyConfig::default()
        };
        let k = UrKinematics::new(UrModel::Ur5e, 0.152);
        let b = SceneBounds::new([0.0, -0.5, 0.0], [1.0, 0.5, 0.5]).unwrap();
        let checker = Checker::new(&cfg, b, &k, [0.0; 6], &[]);
        let id = [0.0, 0.0, 0.0, 1.0];
        let check = |c: &Candidate| checker.check(c.position, c.orientation_xyzw).map(|_| ());
        assert_eq!(check(&cand([0.5, 0.0, 0.1], id)), Ok(()));
        assert!(matches!(check(&cand([1.5, 0.0, 0.1], id)), Err(Refusal::OutsideBounds(_))));
        assert_eq!(check(&cand([f64::NAN, 0.0, 0.1], id)), Err(Refusal::NonFinite));
        assert!(matches!(
            check(&cand([0.5, 0.0, 0.1], [0.0, 0.0, 0.0, 2.0])),
            Err(Refusal::NotUnitQuaternion(_))
        ));
        let list = [cand([2.0, 0.0, 0.0], id), cand([0.5, 0.0, 0.1], id)];
        assert_eq!(first_safe_checked(&list, &checker, &Nudge::off()).unwrap().index, 1);
        assert!(matches!(
            first_safe_checked(&list[..1], &checker, &Nudge::off()),
            Err(Refusal::OutsideBounds(_))
        ));
    }

    #[test]
    fn full_checks_fall_back_past_unreachable_colliding_and_large_steps() {
        use crate::core::kinematics::ur::{UrKinematics, UrModel};
        use crate::core::pose::quat_xyzw_from_rotation;
        use crate::core::safety::SafetyConfig;
        use nalgebra::{Rotation3, Vector3};
        let k = UrKinematics::new(UrModel::Ur5e, 0.152);
        let home = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];
        let down = quat_xyzw_from_rotation(&Rotation3::from_axis_angle(
            &Vector3::x_axis(),
            std::f64::consts::PI,
        ));
        let cfg = SafetyConfig { max_step_m: 0.5, ..SafetyConfig::default() };
        let b = SceneBounds::new([-2.0, -2.0, -0.05], [2.0, 2.0, 1.5]).unwrap();
        let obstacle: Vec<[f32; 3]> =
            (0..20).map(|i| [0.6, 0.0, 0.05 + i as f32 * 0.005]).collect();
        let checker = Checker::new(&cfg, b, &k, home, &obstacle);
        let list = [
            cand([1.7, 0.0, 0.3], down),   // out of reach
            cand([0.62, 0.0, 0.08], down), // the obstacle column inside the linkage
            cand([0.3, -0.4, 0.3], down),  // 0.56 m step
            cand([0.45, 0.1, 0.2], down),  // safe
        ];
        let reasons: Vec<&str> = list
            .iter()
            .map(|c| {
                checker.check(c.position, c.orientation_xyzw).map_or_else(|r| r.check(), |_| "ok")
            })
            .collect();
        assert_eq!(reasons[0], "reach");
        assert_eq!(reasons[1], "collision");
        assert_eq!(reasons[2], "step");
        assert_eq!(reasons[3], "ok");
        let choice = first_safe_checked(&list, &checker, &Nudge::off()).unwrap();
        assert_eq!(choice.index, 3);
        let reached = k.tcp_in_base_link(&choice.joints).translation.vector;
        assert!((reached - Vector3::new(0.45, 0.1, 0.2)).norm() < 1e-6);
        assert_eq!(choice.best_refusal.as_ref().map(|r| r.check()), Some("reach"));
        let only_bad = [list[0].clone(), list[1].clone(), list[2].clone()];
        assert_eq!(
            first_safe_checked(&only_bad, &checker, &Nudge::off()).unwrap_err().check(),
            "reach"
        );
    }

    #[test]
    fn nudge_offsets_are_nearest_first_within_the_radius() {
        let n = Nudge::new(0.01);
        // Lattice points of step 2.5 mm in a ball of 4 steps, origin excluded.
        assert_eq!(n.offsets.len(), 256);
        let norm = |o: &[f64; 3]| (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]).sqrt();
        assert!(n.offsets.iter().all(|o| norm(o) <= 0.01 + 1e-12 && norm(o) > 0.0));
        assert!(n.offsets.windows(2).all(|w| norm(&w[0]) <= norm(&w[1]) + 1e-12));
        assert_eq!(n.offsets[0], [0.0, 0.0, 0.0025], "upward first among the nearest");
        assert!(Nudge::off().offsets.is_empty() && Nudge::new(f64::NAN).offsets.is_empty());
    }

    #[test]
    fn a_grasp_a_few_mm_into_a_wall_is_nudged_clear_but_a_deep_one_falls_back() {
        use crate::core::kinematics::ur::{UrKinematics, UrModel};
        use crate::core::pose::quat_xyzw_from_rotation;
        use crate::core::safety::SafetyConfig;
        use nalgebra::{Rotation3, Vector3};
        let k = UrKinematics::new(UrModel::Ur5e, 0.152);
        let home = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];
        // Pointing down (Rx(π)): tool x = world x, the right finger's outer face at TCP x + 0.0745.
        let down = quat_xyzw_from_rotation(&Rotation3::from_axis_angle(
            &Vector3::x_axis(),
            std::f64::consts::PI,
        ));
        let cfg = SafetyConfig::default(); // margin −3 mm
        let b = SceneBounds::new([0.0, -0.5, -0.05], [1.0, 0.5, 0.6]).unwrap();
        // A wall at x = 0.6 (a drawer front), sampled every 5 mm.
        let wall: Vec<[f32; 3]> = (0..=40)
            .flat_map(|j| {
                (0..=60).map(move |l| [0.6f32, -0.1 + j as f32 * 0.005, l as f32 * 0.005])
            })
            .collect();
        let checker = Checker::new(&cfg, b, &k, home, &wall);
        let clear = cand([0.4, 0.1, 0.2], down);
        // The finger 4 mm into the wall: refused as sampled, clear 2.5 mm back.
        let shallow = cand([0.6 - 0.0745 + 0.004, 0.0, 0.15], down);
        assert_eq!(checker.check(shallow.position, down).unwrap_err().check(), "collision");
        let list = [shallow.clone(), clear.clone()];
        assert_eq!(
            first_safe_checked(&list, &checker, &Nudge::off()).unwrap().index,
            1,
            "without nudging: the lower-ranked one"
        );
        let ch = first_safe_checked(&list, &checker, &Nudge::new(0.01)).unwrap();
        assert_eq!(ch.index, 0);
        assert!((ch.nudged_m - 0.0025).abs() < 1e-12, "{}", ch.nudged_m);
        assert!(
            (ch.position[0] - (shallow.position[0] - 0.0025)).abs() < 1e-12
                && ch.position[1] == 0.0
                && ch.position[2] == 0.15,
            "{:?}",
            ch.position
        );
        assert_eq!(ch.best_refusal.as_ref().map(|r| r.check()), Some("collision"));
        let reached = k.tcp_in_base_link(&ch.joints).translation.vector;
        assert!(
            (reached - Vector3::from(ch.position)).norm() < 1e-6,
            "joints reach the nudged pose"
        );
        assert!(checker.check(ch.position, down).is_ok());
        // The wall through the linkage 2.5 cm deep: no pose within 1 cm clears it.
        let deep = cand([0.6 - 0.05, 0.0, 0.15], down);
        let list = [deep, clear];
        let ch = first_safe_checked(&list, &checker, &Nudge::new(0.01)).unwrap();
        assert_eq!((ch.index, ch.nudged_m), (1, 0.0));
    }
}
