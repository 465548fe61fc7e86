//! Detects when the arm has come to rest, in the clock of the joint-state stamps.

/// Tracks joint speeds and remembers since when the arm has been still.
#[derive(Debug, Clone)]
pub struct RestDetector {
    threshold: f64,
    settle_ns: i64,
    rest_since_ns: Option<i64>,
    last: Option<(i64, Vec<f64>)>,
    latest_stamp_ns: Option<i64>,
}

impl RestDetector {
    /// `threshold`: max joint speed (rad/s) that counts as still; `settle_s`: how long it must last.
    pub fn new(threshold: f64, settle_s: f64) -> Self {
        Self {
            threshold,
            settle_ns: (settle_s * 1e9) as i64,
            rest_since_ns: None,
            last: None,
            latest_stamp_ns: None,
        }
    }

    /// Feeds one joint sample (arm joints, plus the gripper joint when there is one: a closing
    /// gripper is motion too). `velocities` are used when the driver publishes them; otherwise
    /// speeds are estimated from consecutive positions.
    pub fn update(&mut self, stamp_ns: i64, q: &[f64], velocities: Option<&[f64]>) {
        if let Some(latest) = self.latest_stamp_ns {
            if stamp_ns < latest {
                // Time went backwards (a restarted publisher or bag loop): start over.
                self.rest_since_ns = None;
                self.last = None;
            }
        }
        let speed = match velocities {
            Some(v) => v.iter().fold(0.0f64, |m, x| m.max(x.abs())),
            None => match &self.last {
                Some((t0, q0)) if stamp_ns > *t0 && q0.len() == q.len() => {
                    let dt = (stamp_ns - *t0) as f64 * 1e-9;
                    q.iter().zip(q0.iter()).fold(0.0f64, |m, (a, b)| m.max((a - b).abs() / dt))
                }
                // First sample or same stamp: no evidence of motion yet.
                _ => 0.0,
            },
        };
        if speed.is_finite() && speed < self.threshold {
            if self.rest_since_ns.is_none() {
                self.rest_since_ns = Some(stamp_ns);
            }
        } else {
            self.rest_since_ns = None;
        }
        self.last = Some((stamp_ns, q.to_vec()));
        self.latest_stamp_ns = Some(stamp_ns);
    }

    /// True when the arm has been still for at least the settle time, as of the latest sample.
    pub fn at_rest(&self) -> bool {
        match (self.rest_since_ns, self.latest_stamp_ns) {
            (Some(since), Some(latest)) => latest - since >= self.settle_ns,
            _ => false,
        }
    }

    /// Earliest stamp a cloud may carry to count as taken with the arm settled.
    pub fn settled_from_ns(&self) -> Option<i64> {
        self.rest_since_ns.map(|t| t + self.settle_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    #[test]
    fn settles_after_settle_time_and_resets_on_motion() {
        let mut r = RestDetector::new(0.02, 0.3);
        let q = [0.0; 6];
        let moving = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
        r.update(0, &q, Some(&moving));
        assert!(!r.at_rest());
        r.update(10 * MS, &q, Some(&[0.0; 6]));
        r.update(200 * MS, &q, Some(&[0.0; 6]));
        assert!(!r.at_rest(), "only 190 ms still");
        r.update(310 * MS, &q, Some(&[0.001; 6]));
        assert!(r.at_rest());
        assert_eq!(r.settled_from_ns(), Some(310 * MS));
        r.update(320 * MS, &q, Some(&moving));
        assert!(!r.at_rest());
        assert_eq!(r.settled_from_ns(), None);
    }

    #[test]
    fn estimates_speed_from_positions_without_velocities() {
        let mut r = RestDetector::new(0.02, 0.1);
        r.update(0, &[0.0; 6], None);
        r.update(100 * MS, &[0.01, 0.0, 0.0, 0.0, 0.0, 0.0], None); // 0.1 rad/s: moving
        assert_eq!(r.settled_from_ns(), None);
        r.update(200 * MS, &[0.01, 0.0, 0.0, 0.0, 0.0, 0.0], None);
        r.update(300 * MS, &[0.01, 0.0, 0.0, 0.0, 0.0, 0.0], None);
        assert!(r.at_rest());
    }

    #[test]
    fn time_going_backwards_restarts() {
        let mut r = RestDetector::new(0.02, 0.1);
        r.update(1000 * MS, &[0.0; 6], Some(&[0.0; 6]));
        r.update(1200 * MS, &[0.0; 6], Some(&[0.0; 6]));
        assert!(r.at_rest());
        r.update(10 * MS, &[0.0; 6], Some(&[0.0; 6]));
        assert!(!r.at_rest());
        assert_eq!(r.settled_from_ns(), Some(110 * MS));
    }
}
