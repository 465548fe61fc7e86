//! The receipt rate and age of one input stream, over a sliding window of receipt times.

use std::collections::VecDeque;

/// The default window of [`RateTracker`] (s).
pub const RATE_WINDOW_S: f64 = 5.0;
/// Receipt times kept at most: 2 kHz over the default window; beyond it the oldest go, and the
/// rate is measured over the shorter span that remains.
const MAX_SAMPLES: usize = 10_000;

/// Receipt times of one input (seconds on the caller's clock), the last `window_s` of them.
#[derive(Debug, Clone)]
pub struct RateTracker {
    window_s: f64,
    times: VecDeque<f64>,
    total: u64,
    last_s: Option<f64>,
}

impl Default for RateTracker {
    fn default() -> Self {
        Self::new(RATE_WINDOW_S)
    }
}

impl RateTracker {
    /// A tracker over the last `window_s` seconds (a non-finite or non-positive window is the
    /// default one).
    pub fn new(window_s: f64) -> Self {
        let window_s =
            if window_s.is_finite() && window_s > 0.0 { window_s } else { RATE_WINDOW_S };
        Self { window_s, times: VecDeque::new(), total: 0, last_s: None }
    }

    /// A message received at `at_s`. Times going backwards (another thread's clock reading
    /// raced this one) are taken as the newest time seen.
    pub fn record(&mut self, at_s: f64) {
        if !at_s.is_finite() {
            return;
        }
        let at_s = self.last_s.map_or(at_s, |l| at_s.max(l));
        self.last_s = Some(at_s);
        self.total += 1;
        self.times.push_back(at_s);
        if self.times.len() > MAX_SAMPLES {
            self.times.pop_front();
        }
        self.expire(at_s);
    }

    fn expire(&mut self, now_s: f64) {
        while self.times.front().is_some_and(|&t| t <= now_s - self.window_s) {
            self.times.pop_front();
        }
    }

    /// Messages per second over the window as of `now_s`: (n − 1) intervals over the time from
    /// the oldest receipt in the window to now, so that a stream that stopped decays towards 0
    /// instead of keeping its last rate; 0 with fewer than two receipts in the window.
    pub fn rate_hz(&self, now_s: f64) -> f64 {
        let in_window: Vec<f64> =
            self.times.iter().copied().filter(|&t| t > now_s - self.window_s).collect();
        match (in_window.len(), in_window.first()) {
            (n, Some(&oldest)) if n >= 2 => {
                let span = now_s.max(self.last_s.unwrap_or(now_s)) - oldest;
                if span > 0.0 {
                    (n - 1) as f64 / span
                } else {
                    0.0
                }
            }
            _ => 0.0,
        }
    }

    /// Seconds since the newest receipt (None: never received).
    pub fn age_s(&self, now_s: f64) -> Option<f64> {
        self.last_s.map(|t| (now_s - t).max(0.0))
    }

    /// Messages received since the start.
    pub fn total(&self) -> u64 {
        self.total
    }

    pub fn window_s(&self) -> f64 {
        self.window_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feed(t: &mut RateTracker, hz: f64, from_s: f64, to_s: f64) {
        let mut k = 0;
        loop {
            let at = from_s + k as f64 / hz;
            if at > to_s {
                break;
            }
            t.record(at);
            k += 1;
        }
    }

    #[test]
    fn a_steady_stream_reads_its_rate() {
        let mut t = RateTracker::new(5.0);
        feed(&mut t, 10.0, 0.0, 20.0);
        // Read anywhere between two messages: within one interval of the truth.
        for now in [20.0, 20.05, 20.099] {
            let r = t.rate_hz(now);
            assert!((r - 10.0).abs() < 0.25, "{r} at {now}");
        }
        assert_eq!(t.age_s(20.05).map(|a| (a * 1e3).round()), Some(50.0));
        assert_eq!(t.total(), 201);
    }

    #[test]
    fn the_window_forgets_an_earlier_rate() {
        let mut t = RateTracker::new(5.0);
        feed(&mut t, 100.0, 0.0, 10.0);
        feed(&mut t, 2.0, 10.5, 30.0);
        let r = t.rate_hz(30.0);
        assert!((r - 2.0).abs() < 0.25, "{r}: the 100 Hz burst 20 s ago still counts");
    }

    #[test]
    fn a_stopped_stream_decays_to_zero() {
        let mut t = RateTracker::new(5.0);
        feed(&mut t, 10.0, 0.0, 10.0);
        let fresh = t.rate_hz(10.0);
        let three_s_later = t.rate_hz(13.0);
        assert!(three_s_later < 0.5 * fresh, "{fresh} -> {three_s_later}");
        assert_eq!(t.rate_hz(15.5), 0.0, "nothing in the last 5 s");
        assert_eq!(t.age_s(15.5), Some(5.5));
    }

    #[test]
    fn nothing_or_one_message_has_no_rate() {
        let mut t = RateTracker::default();
        assert_eq!((t.rate_hz(1.0), t.age_s(1.0), t.total()), (0.0, None, 0));
        t.record(1.0);
        assert_eq!((t.rate_hz(1.0), t.age_s(3.0)), (0.0, Some(2.0)));
        // Two at the same instant: no interval to divide by, and no NaN.
        t.record(1.0);
        assert_eq!(t.rate_hz(1.0), 0.0);
    }

    #[test]
    fn bad_times_and_windows_do_not_poison_it() {
        let mut t = RateTracker::new(f64::NAN);
        assert_eq!(t.window_s(), RATE_WINDOW_S);
        t.record(f64::NAN);
        t.record(f64::INFINITY);
        assert_eq!(t.total(), 0);
        t.record(2.0);
        t.record(1.0); // raced: counts as 2.0
        assert_eq!(t.age_s(2.5), Some(0.5));
        assert!(t.rate_hz(2.5).is_finite());
    }

    #[test]
    fn a_flood_is_bounded_and_still_measured() {
        let mut t = RateTracker::new(5.0);
        feed(&mut t, 5000.0, 0.0, 5.0);
        assert!(t.times.len() <= MAX_SAMPLES);
        let r = t.rate_hz(5.0);
        assert!((r - 5000.0).abs() < 50.0, "{r}");
    }
}
