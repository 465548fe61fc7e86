//! The process's ROS time: the wall clock, or `/clock` with `use_sim_time` (as rclpy and rclcpp
//! nodes do). Every time the decision cores see (receipt times, `now_s`) and every status stamp
//! comes from here, so with sim time ages and staleness follow the simulation and nothing goes
//! stale while its clock stands still.

use std::sync::atomic::{AtomicI64, Ordering};
use std::time::{Instant, SystemTime};

use crate::msgs::tf::Clock;
use crate::msgs::Time;

/// No `/clock` message yet (sim time is 0 until the first, as in rclcpp).
const NO_CLOCK: i64 = i64::MIN;

#[derive(Debug)]
pub struct RosClock {
    started: Instant,
    /// The newest `/clock` (ns) with `use_sim_time`; `None` for the wall clock.
    sim_ns: Option<AtomicI64>,
}

impl RosClock {
    pub fn new(use_sim_time: bool) -> Self {
        Self { started: Instant::now(), sim_ns: use_sim_time.then(|| AtomicI64::new(NO_CLOCK)) }
    }

    pub fn uses_sim_time(&self) -> bool {
        self.sim_ns.is_some()
    }

    /// Whether time can be told: always for the wall clock; after the first `/clock` for sim
    /// time.
    pub fn started(&self) -> bool {
        self.sim_ns.as_ref().is_none_or(|t| t.load(Ordering::Acquire) != NO_CLOCK)
    }

    /// A `/clock` message (ignored on the wall clock).
    pub fn on_clock(&self, msg: &Clock) {
        if let Some(t) = &self.sim_ns {
            t.store(msg.clock.to_nanos(), Ordering::Release);
        }
    }

    /// Seconds for the decision cores: since the start on the wall clock (monotonic), `/clock`
    /// with sim time.
    pub fn now_s(&self) -> f64 {
        match &self.sim_ns {
            None => self.started.elapsed().as_secs_f64(),
            Some(t) => t.load(Ordering::Acquire).max(0) as f64 * 1e-9,
        }
    }

    /// The stamp of what is published now: wall time, or `/clock`.
    pub fn stamp(&self) -> Time {
        match &self.sim_ns {
            None => wall_time(),
            Some(t) => Time::from_nanos(t.load(Ordering::Acquire).max(0)),
        }
    }
}

/// The wall clock as a ROS time.
pub fn wall_time() -> Time {
    let ns = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0);
    Time::from_nanos(ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_time_follows_clock_messages_and_stands_still_without_them() {
        let c = RosClock::new(true);
        assert!(!c.started());
        assert_eq!((c.now_s(), c.stamp()), (0.0, Time::default()));
        c.on_clock(&Clock { clock: Time { sec: 100, nanosec: 500_000_000 } });
        assert!(c.started());
        assert_eq!(c.now_s(), 100.5);
        std::thread::sleep(std::time::Duration::from_millis(20));
        assert_eq!(c.now_s(), 100.5, "no /clock, no time");
        assert_eq!(c.stamp(), Time { sec: 100, nanosec: 500_000_000 });
        let wall = RosClock::new(false);
        wall.on_clock(&Clock { clock: Time { sec: 5, nanosec: 0 } });
        assert!(wall.started() && wall.stamp().sec > 1_700_000_000);
    }
}
