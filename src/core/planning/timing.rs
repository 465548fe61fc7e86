//! Time parameterisation of a joint path (straight segments between waypoints) under
//! per-joint velocity and acceleration limits.
//!
//! Each segment is a synchronised trapezoidal (or, when short, triangular) velocity profile
//! from rest to rest: all joints follow `q(t) = a + (b − a)·s(t)` with one path parameter
//! `s ∈ [0, 1]`, whose speed and acceleration are the largest that keep every joint within
//! its limits (`ṡ ≤ min vᵢ/|Δqᵢ|`, `s̈ ≤ min aᵢ/|Δqᵢ|`). Stopping at every waypoint is slower
//! than blending, but the executed path is then exactly the collision-checked polyline (a
//! blend would cut corners the planner never checked); shortcut smoothing keeps waypoints few.
//! The result is sampled every `dt` with positions and velocities; every waypoint is a sample,
//! with zero velocity.

use thiserror::Error;

/// Joint velocity and acceleration limits (rad/s, rad/s²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLimits {
    pub velocity: [f64; 6],
    pub acceleration: [f64; 6],
}

impl MotionLimits {
    /// The UR5/UR5e's 180°/s on every joint (ur_description joint_limits.yaml) scaled by
    /// `velocity_scale`, and `acceleration` rad/s² on every joint.
    pub fn ur(velocity_scale: f64, acceleration: f64) -> Self {
        Self {
            velocity: [std::f64::consts::PI * velocity_scale; 6],
            acceleration: [acceleration; 6],
        }
    }
}

/// One trajectory sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajPoint {
    /// Time from the start (s).
    pub t: f64,
    pub q: [f64; 6],
    pub qd: [f64; 6],
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum TimingError {
    #[error("velocity/acceleration limits must be finite and > 0")]
    BadLimits,
    #[error("sample period must be finite and > 0")]
    BadPeriod,
    #[error("a path needs at least one waypoint")]
    EmptyPath,
}

/// Rest-to-rest profile of the path parameter over one segment.
#[derive(Debug, Clone, Copy)]
struct Profile {
    /// Peak ṡ, acceleration time, total time.
    v: f64,
    a: f64,
    t_acc: f64,
    total: f64,
}

impl Profile {
    #[allow(clippy::needless_range_loop)] // k indexes delta and both limit arrays
    fn new(delta: &[f64; 6], lim: &MotionLimits) -> Option<Self> {
        let mut v = f64::INFINITY;
        let mut a = f64::INFINITY;
        for k in 0..6 {
            let d = delta[k].abs();
            if d > 0.0 {
                v = v.min(lim.velocity[k] / d);
                a = a.min(lim.acceleration[k] / d);
            }
        }
        if !v.is_finite() {
            return None; // zero-length segment
        }
        let (v, t_acc, total) = if v * v / a >= 1.0 {
            // Triangle: accelerate to s = 1/2, decelerate.
            let t_acc = (1.0 / a).sqrt();
            (a * t_acc, t_acc, 2.0 * t_acc)
        } else {
            let t_acc = v / a;
            (v, t_acc, 1.0 / v + t_acc)
        };
        Some(Self { v, a, t_acc, total })
    }

    /// (s, ṡ) at time t in [0, total].
    fn at(&self, t: f64) -> (f64, f64) {
        let t = t.clamp(0.0, self.total);
        if t < self.t_acc {
            (0.5 * self.a * t * t, self.a * t)
        } else if t <= self.total - self.t_acc {
            (0.5 * self.a * self.t_acc * self.t_acc + self.v * (t - self.t_acc), self.v)
        } else {
            let r = self.total - t;
            (1.0 - 0.5 * self.a * r * r, self.a * r)
        }
    }
}

/// Times `waypoints` under `limits`, sampled every `dt` seconds (and at every waypoint).
pub fn time_parameterise(
    waypoints: &[[f64; 6]],
    limits: &MotionLimits,
    dt: f64,
) -> Result<Vec<TrajPoint>, TimingError> {
    if !(limits.velocity.iter().chain(&limits.acceleration).all(|v| v.is_finite() && *v > 0.0)) {
        return Err(TimingError::BadLimits);
    }
    if !(dt.is_finite() && dt > 0.0) {
        return Err(TimingError::BadPeriod);
    }
    let first = waypoints.first().ok_or(TimingError::EmptyPath)?;
    let mut out = vec![TrajPoint { t: 0.0, q: *first, qd: [0.0; 6] }];
    let mut t0 = 0.0;
    for w in waypoints.windows(2) {
        let (a, b) = (w[0], w[1]);
        let mut delta = [0.0; 6];
        for k in 0..6 {
            delta[k] = b[k] - a[k];
        }
        let Some(p) = Profile::new(&delta, limits) else { continue };
        let n = (p.total / dt).ceil().max(1.0) as usize;
        for i in 1..=n {
            let t = if i == n { p.total } else { i as f64 * p.total / n as f64 };
            let (s, sd) = p.at(t);
            let mut q = [0.0; 6];
            let mut qd = [0.0; 6];
            for k in 0..6 {
                q[k] = if i == n { b[k] } else { a[k] + delta[k] * s };
                qd[k] = if i == n { 0.0 } else { delta[k] * sd };
            }
            out.push(TrajPoint { t: t0 + t, q, qd });
        }
        t0 += p.total;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path() -> Vec<[f64; 6]> {
        vec![
            [0.0; 6],
            [1.0, -0.5, 0.2, 0.0, 0.0, 0.0],
            [1.0, -0.5, 0.2, 0.0, 0.0, 0.0],
            [1.02, -0.49, 0.2, 0.3, -2.0, 0.1],
        ]
    }

    #[test]
    fn endpoints_are_exact_and_every_waypoint_is_a_stop() {
        let lim = MotionLimits::ur(0.5, 2.0);
        let wp = path();
        let tr = time_parameterise(&wp, &lim, 0.02).unwrap();
        assert_eq!(tr[0].q, wp[0]);
        assert_eq!(tr.last().unwrap().q, *wp.last().unwrap());
        assert_eq!(tr.last().unwrap().qd, [0.0; 6]);
        for w in &wp {
            assert!(tr.iter().any(|p| p.q == *w && p.qd == [0.0; 6]), "waypoint {w:?} is a stop");
        }
        assert!(tr.windows(2).all(|w| w[1].t > w[0].t), "strictly increasing time");
        assert!(tr.windows(2).all(|w| w[1].t - w[0].t <= 0.02 + 1e-12));
    }

    #[test]
    fn velocity_and_acceleration_limits_hold_and_are_reached() {
        let lim = MotionLimits {
            velocity: [1.0, 0.8, 1.5, 2.0, 2.0, 2.0],
            acceleration: [2.0, 1.0, 3.0, 4.0, 4.0, 4.0],
        };
        let tr = time_parameterise(&path(), &lim, 0.005).unwrap();
        let mut peak_ratio: f64 = 0.0;
        for w in tr.windows(2) {
            let dt = w[1].t - w[0].t;
            for k in 0..6 {
                assert!(
                    w[0].qd[k].abs() <= lim.velocity[k] + 1e-9,
                    "joint {k} speed {}",
                    w[0].qd[k]
                );
                // Finite-difference speed and acceleration (the profile is piecewise quadratic).
                let v = (w[1].q[k] - w[0].q[k]) / dt;
                assert!(v.abs() <= lim.velocity[k] + 1e-9, "joint {k} fd speed {v}");
                let acc = (w[1].qd[k] - w[0].qd[k]) / dt;
                assert!(acc.abs() <= lim.acceleration[k] + 1e-6, "joint {k} acceleration {acc}");
                peak_ratio = peak_ratio.max(w[0].qd[k].abs() / lim.velocity[k]);
            }
        }
        // The first segment (1 rad on joint 0) is long enough to cruise at joint 0's limit.
        assert!(peak_ratio > 0.999, "{peak_ratio}");
    }

    #[test]
    fn short_segment_is_triangular_and_duration_matches_closed_form() {
        let lim = MotionLimits::ur(1.0, 2.0);
        // 0.1 rad at a = 2: triangle, T = 2·sqrt(0.1/2).
        let tr =
            time_parameterise(&[[0.0; 6], [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]], &lim, 0.001).unwrap();
        assert!((tr.last().unwrap().t - 2.0 * (0.05f64).sqrt()).abs() < 1e-12);
        // 6 rad at v = π, a = 2: trapezoid (π²/2 rad to reach and leave v < 6), T = d/v + v/a.
        let tr =
            time_parameterise(&[[0.0; 6], [6.0, 0.0, 0.0, 0.0, 0.0, 0.0]], &lim, 0.01).unwrap();
        let pi = std::f64::consts::PI;
        assert!((tr.last().unwrap().t - (6.0 / pi + pi / 2.0)).abs() < 1e-12);
        assert!(time_parameterise(&[], &lim, 0.01).is_err());
        assert!(time_parameterise(&path(), &MotionLimits::ur(0.0, 1.0), 0.01).is_err());
        // A single waypoint is a trajectory of one point.
        assert_eq!(time_parameterise(&[[0.5; 6]], &lim, 0.01).unwrap().len(), 1);
    }
}
