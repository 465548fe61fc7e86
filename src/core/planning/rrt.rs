//! RRT-Connect (Kuffner & LaValle 2000) in joint space: two trees, from the start and from the
//! goal, each step extends one towards a random sample and then greedily connects the other
//! to the new node; the trees swap roles every iteration. Edges are straight joint-space
//! segments checked by the caller's collision function.
//!
//! Samples are drawn uniformly from the joint box spanned by start and goal, widened by
//! `sample_margin_rad` and clipped to the joint limits: keeping the search local avoids
//! wrapping joints around by 2π (the UR allows ±2π) for no reason.

use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::core::kinematics::ik::JointLimits;

use super::scene::lerp;

/// RRT-Connect settings.
#[derive(Debug, Clone, PartialEq)]
pub struct RrtConfig {
    /// Largest joint-space step of one extension (rad, max norm).
    pub step_rad: f64,
    /// Sampling box margin around start and goal (rad).
    pub sample_margin_rad: f64,
    /// Give up after this long.
    pub max_time: Duration,
    /// Give up after this many iterations.
    pub max_iterations: usize,
    /// RNG seed (plans are reproducible for a given seed and scene).
    pub seed: u64,
}

impl Default for RrtConfig {
    fn default() -> Self {
        Self {
            step_rad: 0.15,
            sample_margin_rad: 1.2,
            max_time: Duration::from_secs(3),
            max_iterations: 20_000,
            seed: 0,
        }
    }
}

/// Statistics of one search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RrtStats {
    pub iterations: usize,
    pub nodes: usize,
}

struct Tree {
    q: Vec<[f64; 6]>,
    parent: Vec<usize>,
}

impl Tree {
    fn new(root: [f64; 6]) -> Self {
        Self { q: vec![root], parent: vec![usize::MAX] }
    }

    fn nearest(&self, x: &[f64; 6]) -> usize {
        let mut best = (f64::INFINITY, 0);
        for (i, q) in self.q.iter().enumerate() {
            let d: f64 = (0..6).map(|k| (q[k] - x[k]).powi(2)).sum();
            if d < best.0 {
                best = (d, i);
            }
        }
        best.1
    }

    fn push(&mut self, q: [f64; 6], parent: usize) -> usize {
        self.q.push(q);
        self.parent.push(parent);
        self.q.len() - 1
    }

    /// Root → node path.
    fn path_to(&self, mut i: usize) -> Vec<[f64; 6]> {
        let mut out = vec![self.q[i]];
        while self.parent[i] != usize::MAX {
            i = self.parent[i];
            out.push(self.q[i]);
        }
        out.reverse();
        out
    }
}

fn max_dist(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    (0..6).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max)
}

enum Extend {
    Reached(usize),
    Advanced(usize),
    Trapped,
}

fn extend(
    tree: &mut Tree,
    target: &[f64; 6],
    step: f64,
    free: &mut impl FnMut(&[f64; 6], &[f64; 6]) -> bool,
) -> Extend {
    let near = tree.nearest(target);
    let from = tree.q[near];
    let d = max_dist(&from, target);
    let (to, reached) =
        if d <= step { (*target, true) } else { (lerp(&from, target, step / d), false) };
    if !free(&from, &to) {
        return Extend::Trapped;
    }
    let i = tree.push(to, near);
    if reached {
        Extend::Reached(i)
    } else {
        Extend::Advanced(i)
    }
}

/// Searches a collision-free path of straight segments from `start` to `goal`. `free(a, b)`
/// must return whether the segment a → b is collision free (ends included). Returns the
/// waypoints, start and goal included, or `None` when the budget runs out.
pub fn rrt_connect(
    start: &[f64; 6],
    goal: &[f64; 6],
    limits: &JointLimits,
    cfg: &RrtConfig,
    mut free: impl FnMut(&[f64; 6], &[f64; 6]) -> bool,
) -> (Option<Vec<[f64; 6]>>, RrtStats) {
    let t0 = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut lo = [0.0; 6];
    let mut hi = [0.0; 6];
    for k in 0..6 {
        lo[k] = (start[k].min(goal[k]) - cfg.sample_margin_rad).max(limits.lower[k]);
        hi[k] = (start[k].max(goal[k]) + cfg.sample_margin_rad).min(limits.upper[k]);
    }
    let mut a = Tree::new(*start);
    let mut b = Tree::new(*goal);
    // `a_is_start` tracks which tree grows from the start after swaps.
    let mut a_is_start = true;
    let mut iterations = 0;
    while iterations < cfg.max_iterations && t0.elapsed() < cfg.max_time {
        iterations += 1;
        let mut x = [0.0; 6];
        for k in 0..6 {
            x[k] = if hi[k] > lo[k] { rng.random_range(lo[k]..hi[k]) } else { lo[k] };
        }
        if let Extend::Advanced(new) | Extend::Reached(new) =
            extend(&mut a, &x, cfg.step_rad, &mut free)
        {
            let target = a.q[new];
            // Connect: extend b towards the new node until it gets there or is trapped.
            loop {
                match extend(&mut b, &target, cfg.step_rad, &mut free) {
                    Extend::Advanced(_) => continue,
                    Extend::Reached(j) => {
                        let mut pa = a.path_to(new);
                        let mut pb = b.path_to(j);
                        pb.reverse();
                        pa.pop(); // same configuration as pb[0]
                        pa.extend(pb);
                        if !a_is_start {
                            pa.reverse();
                        }
                        let stats = RrtStats { iterations, nodes: a.q.len() + b.q.len() };
                        return (Some(pa), stats);
                    }
                    Extend::Trapped => break,
                }
            }
        }
        std::mem::swap(&mut a, &mut b);
        a_is_start = !a_is_start;
    }
    (None, RrtStats { iterations, nodes: a.q.len() + b.q.len() })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2D-like obstacle in joints 0/1: a wall at |q0| < 0.3 for q1 < 1.0.
    fn wall_free(a: &[f64; 6], b: &[f64; 6]) -> bool {
        (0..=50).all(|k| {
            let q = lerp(a, b, k as f64 / 50.0);
            !(q[0].abs() < 0.3 && q[1] < 1.0)
        })
    }

    #[test]
    fn finds_a_path_around_a_wall_and_every_edge_is_free() {
        let start = [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let goal = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert!(!wall_free(&start, &goal));
        let cfg = RrtConfig { sample_margin_rad: 1.5, ..RrtConfig::default() };
        let (path, stats) = rrt_connect(&start, &goal, &JointLimits::ur(), &cfg, wall_free);
        let path = path.expect("a path over the wall exists (q1 > 1)");
        assert_eq!(path[0], start);
        assert_eq!(*path.last().unwrap(), goal);
        for w in path.windows(2) {
            assert!(wall_free(&w[0], &w[1]));
            assert!(max_dist(&w[0], &w[1]) <= cfg.step_rad + 1e-12);
        }
        assert!(path.iter().any(|q| q[1] >= 1.0), "goes over the wall");
        assert!(stats.iterations > 0);
    }

    #[test]
    fn gives_up_when_no_path_exists() {
        let cfg = RrtConfig { max_iterations: 300, ..RrtConfig::default() };
        let (path, stats) = rrt_connect(
            &[0.0; 6],
            &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            &JointLimits::ur(),
            &cfg,
            |_, b| b[0] < 0.5,
        );
        assert!(path.is_none());
        assert_eq!(stats.iterations, 300);
    }
}
