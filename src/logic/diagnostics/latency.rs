//! The last N latencies of one kind, with nearest-rank percentiles.

use std::collections::VecDeque;

/// The default number of latencies [`LatencyWindow`] keeps.
pub const LATENCY_WINDOW: usize = 50;

/// The newest `capacity` latencies (ms).
#[derive(Debug, Clone)]
pub struct LatencyWindow {
    capacity: usize,
    samples: VecDeque<f64>,
}

impl Default for LatencyWindow {
    fn default() -> Self {
        Self::new(LATENCY_WINDOW)
    }
}

impl LatencyWindow {
    /// Keeps the newest `capacity` samples (at least one).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self { capacity, samples: VecDeque::with_capacity(capacity) }
    }

    /// One latency; non-finite or negative ones (a clock that jumped) are dropped.
    pub fn record(&mut self, ms: f64) {
        if !(ms.is_finite() && ms >= 0.0) {
            return;
        }
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back(ms);
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The `p`-th percentile (0 < p ≤ 100) by nearest rank: the smallest sample with at least
    /// p % of the samples at or below it. None without samples.
    pub fn percentile(&self, p: f64) -> Option<f64> {
        if self.samples.is_empty() || !(p > 0.0 && p <= 100.0) {
            return None;
        }
        let mut sorted: Vec<f64> = self.samples.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let rank = ((p / 100.0) * n as f64).ceil() as usize;
        sorted.get(rank.clamp(1, n) - 1).copied()
    }

    pub fn p50(&self) -> Option<f64> {
        self.percentile(50.0)
    }

    pub fn p95(&self) -> Option<f64> {
        self.percentile(95.0)
    }

    pub fn max(&self) -> Option<f64> {
        self.percentile(100.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_by_nearest_rank() {
        let mut w = LatencyWindow::new(100);
        // Shuffled 1..=100: order must not matter.
        for k in 0..100u32 {
            w.record(((k * 37) % 100 + 1) as f64);
        }
        assert_eq!((w.p50(), w.p95(), w.max()), (Some(50.0), Some(95.0), Some(100.0)));
        assert_eq!(w.percentile(1.0), Some(1.0));
        assert_eq!(w.percentile(0.0), None);
        assert_eq!(w.percentile(101.0), None);
    }

    #[test]
    fn small_windows_give_real_samples() {
        let mut w = LatencyWindow::default();
        assert_eq!(w.p95(), None);
        w.record(12.0);
        assert_eq!((w.p50(), w.p95()), (Some(12.0), Some(12.0)));
        w.record(30.0);
        w.record(20.0);
        // 3 samples: p50 is rank 2 (20), p95 rank 3 (30): one slow inference shows in p95.
        assert_eq!((w.p50(), w.p95()), (Some(20.0), Some(30.0)));
    }

    #[test]
    fn only_the_newest_samples_count() {
        let mut w = LatencyWindow::new(50);
        for _ in 0..200 {
            w.record(1000.0);
        }
        for _ in 0..50 {
            w.record(10.0);
        }
        assert_eq!((w.len(), w.p95()), (50, Some(10.0)), "old slow inferences still counted");
        // 3 slow ones in the last 50 push p95 (rank 48) over only when they are > 5 %.
        for _ in 0..3 {
            w.record(900.0);
        }
        assert_eq!(w.p95(), Some(900.0));
        let mut w = LatencyWindow::new(50);
        for _ in 0..48 {
            w.record(10.0);
        }
        w.record(900.0);
        w.record(900.0);
        assert_eq!(w.p95(), Some(10.0), "2 of 50 is 4 %: below p95");
    }

    #[test]
    fn bad_samples_are_dropped() {
        let mut w = LatencyWindow::new(0);
        w.record(f64::NAN);
        w.record(-1.0);
        w.record(f64::INFINITY);
        assert!(w.is_empty());
        w.record(5.0);
        w.record(7.0);
        assert_eq!((w.len(), w.p50()), (1, Some(7.0)), "capacity 0 keeps one");
    }
}
