//! Checks every proposed keyframe must pass before the node publishes it. The full set
//! (reachability, collision) belongs to the kinematics/safety work; these are the checks
//! that need nothing but the proposal and the scene box.

use crate::cloud::SceneBounds;
use crate::policy::Candidate;

/// Why a candidate was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    NonFinite,
    OutsideBounds([f64; 3]),
    NotUnitQuaternion(f64),
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::NonFinite => write!(f, "non-finite pose"),
            Refusal::OutsideBounds(p) => write!(f, "target ({:.3}, {:.3}, {:.3}) outside the scene bounds", p[0], p[1], p[2]),
            Refusal::NotUnitQuaternion(n) => write!(f, "orientation quaternion norm {n:.4} is not 1"),
        }
    }
}

pub fn check_candidate(c: &Candidate, bounds: &SceneBounds) -> Result<(), Refusal> {
    if !(c.position.iter().all(|v| v.is_finite()) && c.orientation_xyzw.iter().all(|v| v.is_finite())) {
        return Err(Refusal::NonFinite);
    }
    if !bounds.contains_f64(&c.position) {
        return Err(Refusal::OutsideBounds(c.position));
    }
    let n = c.orientation_xyzw.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (n - 1.0).abs() > 1e-3 {
        return Err(Refusal::NotUnitQuaternion(n));
    }
    Ok(())
}

/// The first candidate (best first) that passes every check, with its index, or the
/// refusal of the best one when none passes.
pub fn first_safe<'a>(candidates: &'a [Candidate], bounds: &SceneBounds) -> Result<(usize, &'a Candidate), Refusal> {
    let mut first_refusal = None;
    for (i, c) in candidates.iter().enumerate() {
        match check_candidate(c, bounds) {
            Ok(()) => return Ok((i, c)),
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

    fn cand(p: [f64; 3], q: [f64; 4]) -> Candidate {
        Candidate { position: p, orientation_xyzw: q, gripper_open_prob: 1.0, collision_prob: 0.0, density: 1.0 }
    }

    #[test]
    fn refuses_unsafe_and_falls_back() {
        let b = SceneBounds::new([0.0, -0.5, 0.0], [1.0, 0.5, 0.5]).unwrap();
        let id = [0.0, 0.0, 0.0, 1.0];
        assert_eq!(check_candidate(&cand([0.5, 0.0, 0.1], id), &b), Ok(()));
        assert!(matches!(check_candidate(&cand([1.5, 0.0, 0.1], id), &b), Err(Refusal::OutsideBounds(_))));
        assert_eq!(check_candidate(&cand([f64::NAN, 0.0, 0.1], id), &b), Err(Refusal::NonFinite));
        assert!(matches!(check_candidate(&cand([0.5, 0.0, 0.1], [0.0, 0.0, 0.0, 2.0]), &b), Err(Refusal::NotUnitQuaternion(_))));
        let list = [cand([2.0, 0.0, 0.0], id), cand([0.5, 0.0, 0.1], id)];
        assert_eq!(first_safe(&list, &b).unwrap().0, 1);
        assert!(matches!(first_safe(&list[..1], &b), Err(Refusal::OutsideBounds(_))));
    }
}
