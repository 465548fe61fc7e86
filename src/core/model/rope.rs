//! 3D rotary position embedding (paper §3.3, eq. 6).
//!
//! Each head's `head_dim` numbers are split as `[axis h: r | axis w: r | axis d: r | rest]`
//! with `r = 2·⌊head_dim/6⌋`; the rest is not rotated. Within an axis chunk the pairs are
//! `(k, k + r/2)` for `k < r/2` ("rotate half", GPT-NeoX / HF LLaMA style) with angle
//! `pos_axis · θ^(−2k/r)`:
//!
//! ```text
//! x'[k]       = x[k] cos − x[k + r/2] sin
//! x'[k + r/2] = x[k + r/2] cos + x[k] sin
//! ```
//!
//! Positions `(h, w, d)` per token: plane HW token (i, j) → (i, j, 0); plane DH token (i, j)
//! (rows z, cols x) → (j, 0, i); plane WD token (i, j) (rows y, cols z) → (0, i, j); language
//! token n → (M + n, M + n, M + n) with `M = max(H', W', D')`.

use crate::core::model::config::ModelConfig;

/// Per-token `(h, w, d)` positions in token order (HW, DH, WD plane tokens, then `n_lang`
/// language tokens).
pub fn token_positions(cfg: &ModelConfig, n_lang: usize) -> Vec<[f32; 3]> {
    let [th, tw, td] = cfg.token_res();
    let mut pos = Vec::with_capacity(cfg.num_plane_tokens() + n_lang);
    for i in 0..th {
        for j in 0..tw {
            pos.push([i as f32, j as f32, 0.0]);
        }
    }
    for i in 0..td {
        for j in 0..th {
            pos.push([j as f32, 0.0, i as f32]);
        }
    }
    for i in 0..tw {
        for j in 0..td {
            pos.push([0.0, i as f32, j as f32]);
        }
    }
    let m = th.max(tw).max(td) as f32;
    for n in 0..n_lang {
        let p = m + n as f32;
        pos.push([p, p, p]);
    }
    pos
}

/// Precomputed cos/sin for a run of token positions.
#[derive(Debug, Clone, PartialEq)]
pub struct RopeTable {
    /// Rotated dims per axis (r).
    pub axis_dims: usize,
    pub n_tokens: usize,
    /// `[n_tokens][3][r/2]`.
    cos: Vec<f32>,
    sin: Vec<f32>,
}

impl RopeTable {
    pub fn new(positions: &[[f32; 3]], axis_dims: usize, theta: f32) -> Self {
        let half = axis_dims / 2;
        let mut cos = Vec::with_capacity(positions.len() * 3 * half);
        let mut sin = Vec::with_capacity(positions.len() * 3 * half);
        for p in positions {
            for &pa in p {
                for k in 0..half {
                    let freq = (theta as f64).powf(-2.0 * k as f64 / axis_dims as f64);
                    let ang = pa as f64 * freq;
                    cos.push(ang.cos() as f32);
                    sin.push(ang.sin() as f32);
                }
            }
        }
        Self { axis_dims, n_tokens: positions.len(), cos, sin }
    }

    /// Rotates the first `n` rows of `x` in place: row `t` holds `heads` heads of `head_dim`
    /// numbers starting at `t * row_stride` (e.g. the q or k part of a fused qkv buffer).
    pub fn apply(&self, x: &mut [f32], row_stride: usize, n: usize, heads: usize, head_dim: usize) {
        let half = self.axis_dims / 2;
        assert!(n <= self.n_tokens, "RoPE table holds {} tokens, asked for {n}", self.n_tokens);
        assert!(3 * self.axis_dims <= head_dim);
        for t in 0..n {
            let cs = &self.cos[t * 3 * half..(t + 1) * 3 * half];
            let sn = &self.sin[t * 3 * half..(t + 1) * 3 * half];
            let row = &mut x[t * row_stride..t * row_stride + heads * head_dim];
            for head in row.chunks_exact_mut(head_dim) {
                for a in 0..3 {
                    let chunk = &mut head[a * self.axis_dims..(a + 1) * self.axis_dims];
                    let (lo, hi) = chunk.split_at_mut(half);
                    let c = &cs[a * half..(a + 1) * half];
                    let s = &sn[a * half..(a + 1) * half];
                    for k in 0..half {
                        let (x1, x2) = (lo[k], hi[k]);
                        lo[k] = x1 * c[k] - x2 * s[k];
                        hi[k] = x2 * c[k] + x1 * s[k];
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn positions_follow_the_design() {
        let cfg = ModelConfig::micro(); // token grid 8×8×8
        let pos = token_positions(&cfg, 3);
        assert_eq!(pos.len(), 192 + 3);
        assert_eq!(pos[1], [0.0, 1.0, 0.0]); // HW (0,1)
        assert_eq!(pos[8], [1.0, 0.0, 0.0]); // HW (1,0)
        assert_eq!(pos[64 + 1], [1.0, 0.0, 0.0]); // DH (0,1): d=0, h=1
        assert_eq!(pos[64 + 8], [0.0, 0.0, 1.0]); // DH (1,0): d=1
        assert_eq!(pos[128 + 9], [0.0, 1.0, 1.0]); // WD (1,1)
        assert_eq!(pos[192], [8.0, 8.0, 8.0]);
        assert_eq!(pos[194], [10.0, 10.0, 10.0]);
    }

    fn dot(a: &[f32], b: &[f32]) -> f64 {
        a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum()
    }

    #[test]
    fn rotation_preserves_norm_and_depends_on_relative_position() {
        let hd = 32;
        let r = 10;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let q: Vec<f32> = (0..hd).map(|_| rng.random_range(-1.0..1.0)).collect();
        let k: Vec<f32> = (0..hd).map(|_| rng.random_range(-1.0..1.0)).collect();
        let rotated_dot = |pq: [f32; 3], pk: [f32; 3]| {
            let t = RopeTable::new(&[pq, pk], r, 10000.0);
            let mut x = [q.clone(), k.clone()].concat();
            t.apply(&mut x, hd, 2, 1, hd);
            let n0 = dot(&x[..hd], &x[..hd]);
            assert!((n0 - dot(&q, &q)).abs() < 1e-4);
            // Unrotated tail untouched.
            assert_eq!(&x[3 * r..hd], &q[3 * r..]);
            dot(&x[..hd], &x[hd..])
        };
        let a = rotated_dot([1.0, 2.0, 3.0], [4.0, 0.0, 5.0]);
        let b = rotated_dot([11.0, 7.0, 0.0], [14.0, 5.0, 2.0]);
        assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        let c = rotated_dot([1.0, 2.0, 3.0], [4.0, 0.0, 6.0]);
        assert!((a - c).abs() > 1e-3);
        // Position 0 is the identity.
        let t = RopeTable::new(&[[0.0; 3]], r, 10000.0);
        let mut x = q.clone();
        t.apply(&mut x, hd, 1, 1, hd);
        assert_eq!(x, q);
    }

    #[test]
    fn matches_explicit_formula() {
        let hd = 12; // r = 4, pairs (0,2),(1,3) per axis
        let t = RopeTable::new(&[[2.0, 3.0, 5.0]], 4, 100.0);
        let mut x: Vec<f32> = (0..hd).map(|i| i as f32 + 1.0).collect();
        let orig = x.clone();
        t.apply(&mut x, hd, 1, 1, hd);
        for (a, p) in [2.0f64, 3.0, 5.0].iter().enumerate() {
            for k in 0..2 {
                let ang = p * 100f64.powf(-2.0 * k as f64 / 4.0);
                let (x1, x2) = (orig[a * 4 + k] as f64, orig[a * 4 + k + 2] as f64);
                assert!((x[a * 4 + k] as f64 - (x1 * ang.cos() - x2 * ang.sin())).abs() < 1e-5);
                assert!((x[a * 4 + k + 2] as f64 - (x2 * ang.cos() + x1 * ang.sin())).abs() < 1e-5);
            }
        }
    }
}
