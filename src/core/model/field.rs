//! The triplane field: three feature planes and the latent at a point (paper eq. 8–9).
//!
//! Plane HW has rows along x and columns along y, DH rows z / columns x, WD rows y /
//! columns z; each is `[rows × cols × dim]`, row-major, channels last. The latent at the
//! normalised point `(x, y, z)` is
//! `z = S(HW, x, y) + S(DH, z, x) + S(WD, y, z)` where `S(P, a, b)` samples plane `P`
//! bilinearly at row coordinate `a` and column coordinate `b`, with the conventions of
//! `torch.nn.functional.grid_sample(..., mode="bilinear", padding_mode="border",
//! align_corners=False)`: a normalised `v ∈ [-1, 1]` on an axis of `R` cells maps to the
//! pixel coordinate `((v + 1)·R − 1)/2`, clamped to `[0, R − 1]` (points outside the box read
//! the border). (In `grid_sample`'s grid the last dimension is `(col, row)`.)

use crate::core::model::config::ModelConfig;
use crate::multiversion;

/// Output of the encoder: three planes of `dim` channels.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    pub dim: usize,
    /// (rows, cols) of HW, DH, WD.
    pub grids: [(usize, usize); 3],
    pub planes: [Vec<f32>; 3],
}

/// Bilinear corner indices and weight along one axis.
#[inline]
fn axis_coord(v: f32, res: usize) -> (usize, usize, f32) {
    let mut p = ((v + 1.0) * res as f32 - 1.0) * 0.5;
    let max = (res - 1) as f32;
    if p.is_nan() {
        p = 0.0;
    }
    let p = p.clamp(0.0, max);
    let i0 = p.floor();
    let i0u = i0 as usize;
    let i1u = (i0u + 1).min(res - 1);
    (i0u, i1u, p - i0)
}

multiversion! {
    fn axpy4(out: &mut [f32], a: &[f32], wa: f32, b: &[f32], wb: f32, c: &[f32], wc: f32, d: &[f32], wd: f32) {
        for i in 0..out.len() {
            out[i] += wa * a[i] + wb * b[i] + wc * c[i] + wd * d[i];
        }
    }
}

impl Field {
    pub fn new(cfg: &ModelConfig) -> Self {
        let grids = cfg.field_grids();
        let dim = cfg.field_dim;
        Self { dim, grids, planes: grids.map(|(r, c)| vec![0.0; r * c * dim]) }
    }

    /// Adds the bilinear sample of plane `k` at (row coord `a`, col coord `b`) to `out`.
    #[inline]
    fn add_sample(&self, k: usize, a: f32, b: f32, out: &mut [f32]) {
        let (rows, cols) = self.grids[k];
        let d = self.dim;
        let (r0, r1, fr) = axis_coord(a, rows);
        let (c0, c1, fc) = axis_coord(b, cols);
        let p = &self.planes[k];
        let at = |r: usize, c: usize| &p[(r * cols + c) * d..(r * cols + c + 1) * d];
        axpy4(
            out,
            at(r0, c0),
            (1.0 - fr) * (1.0 - fc),
            at(r0, c1),
            (1.0 - fr) * fc,
            at(r1, c0),
            fr * (1.0 - fc),
            at(r1, c1),
            fr * fc,
        );
    }

    /// Latent at the normalised point `p` into `out[dim]`.
    pub fn sample(&self, p: [f32; 3], out: &mut [f32]) {
        let out = &mut out[..self.dim];
        out.fill(0.0);
        self.add_sample(0, p[0], p[1], out);
        self.add_sample(1, p[2], p[0], out);
        self.add_sample(2, p[1], p[2], out);
    }

    /// Latents of `n` points whose first 3 numbers start every `stride` floats of `points`
    /// (e.g. action rows), into `out[n × dim]`.
    pub fn sample_rows(&self, points: &[f32], stride: usize, n: usize, out: &mut [f32]) {
        for i in 0..n {
            let p = &points[i * stride..i * stride + 3];
            self.sample([p[0], p[1], p[2]], &mut out[i * self.dim..(i + 1) * self.dim]);
        }
    }

    /// Fills the planes from the field projection output `[n_plane_tokens × u·u·dim]`
    /// (token order HW, DH, WD; per token the `u×u` cells in `(ui, uj, dim)` order).
    pub fn fill_from_tokens(&mut self, tokens: &[f32], upsample: usize) {
        let u = upsample;
        let d = self.dim;
        let mut tok = 0;
        for k in 0..3 {
            let (rows, cols) = self.grids[k];
            let (tr, tc) = (rows / u, cols / u);
            let plane = &mut self.planes[k];
            for ti in 0..tr {
                for tj in 0..tc {
                    let src = &tokens[tok * u * u * d..(tok + 1) * u * u * d];
                    for ui in 0..u {
                        let row = ti * u + ui;
                        let dst = (row * cols + tj * u) * d;
                        plane[dst..dst + u * d].copy_from_slice(&src[ui * u * d..(ui + 1) * u * d]);
                    }
                    tok += 1;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_1ch(grids: [(usize, usize); 3], f: impl Fn(usize, usize, usize) -> f32) -> Field {
        let planes = [0, 1, 2].map(|k| {
            let (r, c) = grids[k];
            (0..r * c).map(|i| f(k, i / c, i % c)).collect()
        });
        Field { dim: 1, grids, planes }
    }

    #[test]
    fn bilinear_is_exact_on_linear_functions_and_uses_torch_coordinates() {
        // Plane values linear in the pixel coordinates: bilinear interpolation reproduces them.
        let grids = [(4, 6), (8, 4), (6, 8)];
        let fld = field_1ch(grids, |k, r, c| (k as f32 + 1.0) * (r as f32 * 2.0 + c as f32 * 0.5));
        let pix = |v: f32, res: usize| {
            (((v + 1.0) * res as f32 - 1.0) / 2.0).clamp(0.0, res as f32 - 1.0)
        };
        let mut out = [0.0f32];
        for p in [[0.1f32, -0.3, 0.6], [0.0, 0.0, 0.0], [-0.7, 0.7, -0.2]] {
            fld.sample(p, &mut out);
            let want = 1.0 * (pix(p[0], 4) * 2.0 + pix(p[1], 6) * 0.5)
                + 2.0 * (pix(p[2], 8) * 2.0 + pix(p[0], 4) * 0.5)
                + 3.0 * (pix(p[1], 6) * 2.0 + pix(p[2], 8) * 0.5);
            assert!((out[0] - want).abs() < 1e-4, "{p:?}: {} vs {want}", out[0]);
        }
        // Cell centres: v = -1 + (2i+1)/R hits pixel i exactly.
        let only_hw = field_1ch(grids, |k, r, c| if k == 0 { (r * 10 + c) as f32 } else { 0.0 });
        only_hw.sample([-1.0 + 3.0 / 4.0, -1.0 + 5.0 / 6.0, 0.0], &mut out);
        assert!((out[0] - 12.0).abs() < 1e-5);
        // Border padding: far outside reads the corner.
        only_hw.sample([5.0, -5.0, 0.0], &mut out);
        assert!((out[0] - 30.0).abs() < 1e-5);
        only_hw.sample([f32::NAN, 0.0, 0.0], &mut out);
        assert!(out[0].is_finite());
    }

    #[test]
    fn fill_from_tokens_pixel_shuffles() {
        // One plane 2×2 tokens, u = 2, dim 1; others empty-ish.
        let mut f = Field {
            dim: 1,
            grids: [(4, 4), (2, 2), (2, 2)],
            planes: [vec![0.0; 16], vec![0.0; 4], vec![0.0; 4]],
        };
        // tokens: HW has 4 tokens, DH 1, WD 1; each token 4 values (ui,uj).
        let mut tokens = vec![];
        for t in 0..6 {
            for c in 0..4 {
                tokens.push((t * 10 + c) as f32);
            }
        }
        f.fill_from_tokens(&tokens, 2);
        // HW token 1 = (ti 0, tj 1) → rows 0..2, cols 2..4.
        let at = |r: usize, c: usize| f.planes[0][r * 4 + c];
        assert_eq!(at(0, 2), 10.0);
        assert_eq!(at(0, 3), 11.0);
        assert_eq!(at(1, 2), 12.0);
        assert_eq!(at(3, 3), 33.0);
        assert_eq!(f.planes[1], vec![40.0, 41.0, 42.0, 43.0]);
        assert_eq!(f.planes[2], vec![50.0, 51.0, 52.0, 53.0]);
    }
}
