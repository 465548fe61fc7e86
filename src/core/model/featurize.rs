//! Point featurizer, scatter-max projection onto the three planes, and patch gathering.
//!
//! Point inputs: 6 channels per point, `[r, g, b]` mapped from 0..=255 to [-1, 1]
//! (`v/127.5 − 1`) and the normalised `[x, y, z]` (`SceneBounds::normalize`, [-1, 1]).
//!
//! Organized clouds (a [`Grid`] of height > 1) are a 6-channel image of the sensor's size in
//! which pixels without a kept point (invalid, or cropped away) are 0. Then
//! `feat = conv2(GELU(conv1(image)))` (3×3, padding 1, both `Conv2d`), read at the kept
//! pixels. Only the pixels the result depends on are computed: conv2 at kept pixels, conv1 at
//! kept pixels and their 8 neighbours, as im2col products in chunks (bounded memory, same
//! numbers as the full-image convolution). A cloud fused from several cameras is one canvas of
//! image tiles (`Grid::tiles`): each tile is convolved as its own image, zero-padded at its
//! edges, so that fusing changes no camera's features. Unorganized clouds go through the per-point MLP
//! `fc2(GELU(fc1(input)))` of the same width.

use crate::core::cloud::Grid;
use crate::core::model::ModelError;
use crate::core::nn::layers::{gelu_inplace, Linear};
use crate::multiversion;

/// Largest organized image accepted (the pixel maps are dense): 64 Mpixel.
pub const MAX_GRID_PIXELS: usize = 1 << 26;

/// Rows per im2col chunk (bounds the scratch memory: CHUNK × 9·C floats).
const CHUNK: usize = 2048;

/// Scratch of the featurizer; grows with the cloud size, then is reused.
#[derive(Debug, Default, Clone)]
pub struct FeaturizeWorkspace {
    inputs: Vec<f32>,
    pix_map: Vec<i32>,
    row_tile: Vec<u16>,
    s1_map: Vec<i32>,
    s1_list: Vec<u32>,
    y1: Vec<f32>,
    cols: Vec<f32>,
    /// Output: `[n_points × C]`.
    pub feats: Vec<f32>,
}

fn grow(v: &mut Vec<f32>, n: usize) {
    if v.len() < n {
        v.resize(n, 0.0);
    }
}

/// Fills `out[n × 6]` with the point inputs.
pub fn point_inputs(xyz_norm: &[[f32; 3]], rgb: &[[u8; 3]], out: &mut [f32]) {
    for (i, (p, c)) in xyz_norm.iter().zip(rgb).enumerate() {
        let o = &mut out[i * 6..i * 6 + 6];
        for a in 0..3 {
            o[a] = c[a] as f32 / 127.5 - 1.0;
            o[3 + a] = p[a];
        }
    }
}

/// Conv weights as `(ky, kx, c)`-ordered linears (see `Conv2d::to_linear_kkc`).
#[derive(Debug, Clone, PartialEq)]
pub struct FeaturizerKernels {
    pub conv1: Linear,
    pub conv2: Linear,
    pub mlp1: Linear,
    pub mlp2: Linear,
}

impl FeaturizerKernels {
    pub fn out_dim(&self) -> usize {
        self.conv2.out_dim
    }

    /// FLOPs for `n` points (organized: conv1 counted on `n` pixels, a lower bound).
    pub fn flops(&self, n: usize, organized: bool) -> u64 {
        if organized {
            self.conv1.flops(n) + self.conv2.flops(n)
        } else {
            self.mlp1.flops(n) + self.mlp2.flops(n)
        }
    }

    /// Point features into `ws.feats[n × C]`.
    pub fn run(
        &self,
        xyz_norm: &[[f32; 3]],
        rgb: &[[u8; 3]],
        grid: Option<&Grid>,
        ws: &mut FeaturizeWorkspace,
    ) -> Result<(), ModelError> {
        let n = xyz_norm.len();
        if rgb.len() != n {
            return Err(ModelError::Input(format!("{} colours for {n} points", rgb.len())));
        }
        let c = self.out_dim();
        grow(&mut ws.inputs, n * 6);
        point_inputs(xyz_norm, rgb, &mut ws.inputs[..n * 6]);
        grow(&mut ws.feats, n * c);
        match grid {
            Some(g) if g.height > 1 => self.run_organized(n, g, ws),
            _ => {
                let hid = self.mlp1.out_dim;
                grow(&mut ws.y1, CHUNK * hid);
                for start in (0..n).step_by(CHUNK) {
                    let m = CHUNK.min(n - start);
                    self.mlp1.forward(&ws.inputs[start * 6..(start + m) * 6], m, &mut ws.y1);
                    gelu_inplace(&mut ws.y1[..m * hid]);
                    self.mlp2.forward(
                        &ws.y1[..m * hid],
                        m,
                        &mut ws.feats[start * c..(start + m) * c],
                    );
                }
                Ok(())
            }
        }
    }

    fn run_organized(
        &self,
        n: usize,
        g: &Grid,
        ws: &mut FeaturizeWorkspace,
    ) -> Result<(), ModelError> {
        let (h, w) = (g.height, g.width);
        let npix = h.checked_mul(w).filter(|&n| n <= MAX_GRID_PIXELS).ok_or_else(|| {
            ModelError::Input(format!("organized grid {h}x{w} exceeds {MAX_GRID_PIXELS} pixels"))
        })?;
        if g.pixel.len() != n {
            return Err(ModelError::Input(format!(
                "grid has {} pixel indices for {n} points",
                g.pixel.len()
            )));
        }
        g.validate().map_err(|e| ModelError::Input(e.to_string()))?;
        let c = self.out_dim();
        let c1 = self.conv1.out_dim;
        ws.row_tile.clear();
        ws.row_tile.extend(g.row_tiles());
        ws.pix_map.clear();
        ws.pix_map.resize(npix, -1);
        for (i, &p) in g.pixel.iter().enumerate() {
            ws.pix_map[p as usize] = i as i32;
        }
        // Pixels conv1 must be evaluated at: kept pixels and their neighbours in their tile.
        ws.s1_map.clear();
        ws.s1_map.resize(npix, -1);
        ws.s1_list.clear();
        for &p in &g.pixel {
            let (r, col) = ((p as usize) / w, (p as usize) % w);
            let [r_lo, r_hi, c_hi] = tile_bounds(g, &ws.row_tile, r);
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (rr, cc) = (r as i64 + dy, col as i64 + dx);
                    if rr < r_lo || cc < 0 || rr >= r_hi || cc >= c_hi {
                        continue;
                    }
                    let q = rr as usize * w + cc as usize;
                    if ws.s1_map[q] < 0 {
                        ws.s1_map[q] = ws.s1_list.len() as i32;
                        ws.s1_list.push(q as u32);
                    }
                }
            }
        }
        let n1 = ws.s1_list.len();
        grow(&mut ws.y1, n1 * c1);
        grow(&mut ws.cols, CHUNK * 9 * c1.max(6));
        // conv1 + GELU at the S1 pixels.
        for start in (0..n1).step_by(CHUNK) {
            let m = CHUNK.min(n1 - start);
            let k = 9 * 6;
            for (row, &q) in ws.s1_list[start..start + m].iter().enumerate() {
                let dst = &mut ws.cols[row * k..(row + 1) * k];
                gather_3x3(
                    q as usize,
                    w,
                    tile_bounds(g, &ws.row_tile, q as usize / w),
                    6,
                    &ws.pix_map,
                    &ws.inputs,
                    dst,
                );
            }
            self.conv1.forward(&ws.cols[..m * k], m, &mut ws.y1[start * c1..(start + m) * c1]);
        }
        gelu_inplace(&mut ws.y1[..n1 * c1]);
        // conv2 at the kept pixels.
        for start in (0..n).step_by(CHUNK) {
            let m = CHUNK.min(n - start);
            let k = 9 * c1;
            for (row, &p) in g.pixel[start..start + m].iter().enumerate() {
                let dst = &mut ws.cols[row * k..(row + 1) * k];
                gather_3x3(
                    p as usize,
                    w,
                    tile_bounds(g, &ws.row_tile, p as usize / w),
                    c1,
                    &ws.s1_map,
                    &ws.y1,
                    dst,
                );
            }
            self.conv2.forward(&ws.cols[..m * k], m, &mut ws.feats[start * c..(start + m) * c]);
        }
        Ok(())
    }
}

/// `[first row, end row, end column]` of the tile holding canvas row `r`.
#[inline]
fn tile_bounds(g: &Grid, row_tile: &[u16], r: usize) -> [i64; 3] {
    let t = &g.tiles[row_tile[r] as usize];
    [t.row0 as i64, (t.row0 + t.height) as i64, t.width as i64]
}

/// im2col row of the 3×3 neighbourhood of pixel `p` of a canvas `w` wide in `(ky, kx, c)`
/// order: `map[q]` is the row of `src` (rows of `ch`) holding pixel q, or negative for a zero
/// pixel; neighbours outside `[r_lo, r_hi, c_hi]` (the pixel's tile) are zero padding.
fn gather_3x3(
    p: usize,
    w: usize,
    [r_lo, r_hi, c_hi]: [i64; 3],
    ch: usize,
    map: &[i32],
    src: &[f32],
    dst: &mut [f32],
) {
    let (r, c) = ((p / w) as i64, (p % w) as i64);
    for ky in 0..3i64 {
        for kx in 0..3i64 {
            let o = &mut dst[((ky * 3 + kx) as usize) * ch..((ky * 3 + kx) as usize + 1) * ch];
            let (rr, cc) = (r + ky - 1, c + kx - 1);
            let idx = if rr < r_lo || cc < 0 || rr >= r_hi || cc >= c_hi {
                -1
            } else {
                map[rr as usize * w + cc as usize]
            };
            if idx < 0 {
                o.fill(0.0);
            } else {
                let s = idx as usize * ch;
                o.copy_from_slice(&src[s..s + ch]);
            }
        }
    }
}

/// Cell index of a normalised coordinate on an axis of `res` cells: `⌊(v+1)/2 · res⌋`
/// clamped to `0..res`.
#[inline]
pub fn cell_index(v: f32, res: usize) -> usize {
    let i = ((v + 1.0) * 0.5 * res as f32).floor();
    if i.is_nan() || i < 0.0 {
        0
    } else {
        (i as usize).min(res - 1)
    }
}

multiversion! {
    fn max_into(dst: &mut [f32], src: &[f32]) {
        for (d, s) in dst.iter_mut().zip(src) {
            *d = d.max(*s);
        }
    }
}

/// Max-pools point features onto the planes HW `[H×W×C]`, DH `[D×H×C]`, WD `[W×D×C]`
/// (cells of `plane_res = [H, W, D]`). Cells no point falls in are 0.
pub fn scatter_max(
    xyz_norm: &[[f32; 3]],
    feats: &[f32],
    c: usize,
    plane_res: [usize; 3],
    planes: &mut [Vec<f32>; 3],
) {
    let [rh, rw, rd] = plane_res;
    let sizes = [rh * rw, rd * rh, rw * rd];
    for (plane, &cells) in planes.iter_mut().zip(&sizes) {
        plane.clear();
        plane.resize(cells * c, f32::NEG_INFINITY);
    }
    for (i, p) in xyz_norm.iter().enumerate() {
        let (hi, wi, di) = (cell_index(p[0], rh), cell_index(p[1], rw), cell_index(p[2], rd));
        let f = &feats[i * c..(i + 1) * c];
        let cells = [hi * rw + wi, di * rh + hi, wi * rd + di];
        for (plane, &cell) in planes.iter_mut().zip(&cells) {
            max_into(&mut plane[cell * c..(cell + 1) * c], f);
        }
    }
    for plane in planes.iter_mut() {
        for v in plane.iter_mut() {
            if *v == f32::NEG_INFINITY {
                *v = 0.0;
            }
        }
    }
}

/// Gathers the non-overlapping `p×p` patches of a `[rows × cols × c]` plane into
/// `out[(rows/p)(cols/p) × p·p·c]`, patches row-major, each in `(pi, pj, c)` order.
pub fn gather_patches(
    plane: &[f32],
    rows: usize,
    cols: usize,
    c: usize,
    p: usize,
    out: &mut [f32],
) {
    let (tr, tc) = (rows / p, cols / p);
    let k = p * p * c;
    for ti in 0..tr {
        for tj in 0..tc {
            let dst = &mut out[(ti * tc + tj) * k..(ti * tc + tj + 1) * k];
            for pi in 0..p {
                let src_row = (ti * p + pi) * cols + tj * p;
                dst[pi * p * c..(pi + 1) * p * c]
                    .copy_from_slice(&plane[src_row * c..(src_row + p) * c]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::model::weights::Conv2d;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn cell_index_edges() {
        assert_eq!(cell_index(-1.0, 32), 0);
        assert_eq!(cell_index(1.0, 32), 31);
        assert_eq!(cell_index(0.0, 32), 16);
        assert_eq!(cell_index(-0.0001, 32), 15);
        assert_eq!(cell_index(5.0, 8), 7);
        assert_eq!(cell_index(f32::NAN, 8), 0);
    }

    #[test]
    fn scatter_max_axes_and_empty_cells() {
        let pts = [[-1.0, -1.0, 1.0], [-0.9, -0.95, 0.99], [0.99, 0.0, -1.0]];
        let feats = [1.0, -5.0, 3.0, -2.0, 0.5, 7.0];
        let mut planes = [vec![], vec![], vec![]];
        scatter_max(&pts, &feats, 2, [4, 2, 8], &mut planes);
        let (rh, rw, rd) = (4, 2, 8);
        // HW: point 0 and 1 share cell (h0, w0) → max per channel.
        assert_eq!(&planes[0][0..2], &[3.0, -2.0]);
        // point 2: h=3, w=1
        assert_eq!(&planes[0][(3 * rw + 1) * 2..(3 * rw + 1) * 2 + 2], &[0.5, 7.0]);
        // DH plane [D×H]: point 0 at d=7, h=0.
        assert_eq!(&planes[1][(7 * rh) * 2..(7 * rh) * 2 + 2], &[3.0, -2.0]);
        // WD plane [W×D]: point 2 at w=1, d=0.
        assert_eq!(&planes[2][rd * 2..rd * 2 + 2], &[0.5, 7.0]); // row w=1, col d=0
                                                                 // Empty cells are 0, and nothing is -inf.
        assert_eq!(&planes[0][2..4], &[0.0, 0.0]);
        assert!(planes.iter().all(|p| p.iter().all(|v| v.is_finite())));
    }

    #[test]
    fn patches_are_gathered_pi_pj_c() {
        // 4×4 plane, 1 channel, value = row*10 + col; patch 2.
        let plane: Vec<f32> = (0..16).map(|i| ((i / 4) * 10 + i % 4) as f32).collect();
        let mut out = vec![0.0; 16];
        gather_patches(&plane, 4, 4, 1, 2, &mut out);
        assert_eq!(&out[0..4], &[0.0, 1.0, 10.0, 11.0]);
        assert_eq!(&out[4..8], &[2.0, 3.0, 12.0, 13.0]);
        assert_eq!(&out[8..12], &[20.0, 21.0, 30.0, 31.0]);
    }

    /// Full-image reference convolution (torch semantics, padding 1).
    fn conv_ref(img: &[f32], h: usize, w: usize, conv: &Conv2d) -> Vec<f32> {
        let (ci, co) = (conv.in_ch, conv.out_ch);
        let mut out = vec![0.0f32; h * w * co];
        for r in 0..h {
            for c in 0..w {
                for o in 0..co {
                    let mut acc = conv.bias[o] as f64;
                    for i in 0..ci {
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let (rr, cc) = (r as i64 + ky as i64 - 1, c as i64 + kx as i64 - 1);
                                if rr < 0 || cc < 0 || rr >= h as i64 || cc >= w as i64 {
                                    continue;
                                }
                                acc += img[(rr as usize * w + cc as usize) * ci + i] as f64
                                    * conv.weight[((o * ci + i) * 3 + ky) * 3 + kx] as f64;
                            }
                        }
                    }
                    out[(r * w + c) * co + o] = acc as f32;
                }
            }
        }
        out
    }

    /// conv1 (6 → c) and conv2 (c → c), 3×3, weights and biases uniform in ±0.5.
    fn random_convs(rng: &mut ChaCha8Rng, c: usize) -> (Conv2d, Conv2d) {
        let mut conv1 = Conv2d::zeros(6, c, 3);
        let mut conv2 = Conv2d::zeros(c, c, 3);
        for v in conv1
            .weight
            .iter_mut()
            .chain(conv1.bias.iter_mut())
            .chain(conv2.weight.iter_mut())
            .chain(conv2.bias.iter_mut())
        {
            *v = rng.random_range(-0.5..0.5);
        }
        (conv1, conv2)
    }

    #[test]
    fn sparse_organized_conv_equals_full_image_conv() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (h, w, c) = (9, 11, 5);
        let (conv1, conv2) = random_convs(&mut rng, c);
        // Keep about half of the pixels, in a random order.
        let mut pixels: Vec<u32> = (0..(h * w) as u32).filter(|_| rng.random_bool(0.5)).collect();
        pixels.reverse();
        let n = pixels.len();
        let xyz: Vec<[f32; 3]> = (0..n)
            .map(|_| {
                [
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                ]
            })
            .collect();
        let rgb: Vec<[u8; 3]> =
            (0..n).map(|_| [rng.random(), rng.random(), rng.random()]).collect();
        let grid = Grid::single(h, w, pixels.clone());
        let k = FeaturizerKernels {
            conv1: conv1.to_linear_kkc(),
            conv2: conv2.to_linear_kkc(),
            mlp1: Linear::zeros(6, c, true),
            mlp2: Linear::zeros(c, c, true),
        };
        let mut ws = FeaturizeWorkspace::default();
        k.run(&xyz, &rgb, Some(&grid), &mut ws).unwrap();
        // Reference: dense image with zeros at missing pixels.
        let mut img = vec![0.0f32; h * w * 6];
        let mut inputs = vec![0.0; n * 6];
        point_inputs(&xyz, &rgb, &mut inputs);
        for (i, &p) in pixels.iter().enumerate() {
            img[p as usize * 6..p as usize * 6 + 6].copy_from_slice(&inputs[i * 6..i * 6 + 6]);
        }
        let mut y1 = conv_ref(&img, h, w, &conv1);
        for v in y1.iter_mut() {
            *v = crate::core::nn::simd::gelu_f32(*v);
        }
        let y2 = conv_ref(&y1, h, w, &conv2);
        for (i, &p) in pixels.iter().enumerate() {
            for o in 0..c {
                let got = ws.feats[i * c + o];
                let want = y2[p as usize * c + o];
                assert!((got - want).abs() < 1e-4, "point {i} ch {o}: {got} vs {want}");
            }
        }
        // Bad pixel index → error, not panic.
        let bad = Grid::single(h, w, vec![(h * w) as u32; n]);
        assert!(k.run(&xyz, &rgb, Some(&bad), &mut ws).is_err());
    }

    fn random_cloud(rng: &mut ChaCha8Rng, h: usize, w: usize) -> crate::core::cloud::PointCloud {
        let pixels: Vec<u32> = (0..(h * w) as u32).filter(|_| rng.random_bool(0.7)).collect();
        let n = pixels.len();
        crate::core::cloud::PointCloud {
            xyz: (0..n)
                .map(|_| [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.5])
                .collect(),
            rgb: (0..n).map(|_| [rng.random(), rng.random(), rng.random()]).collect(),
            grid: Some(Grid::single(h, w, pixels)),
            frame_id: "base_link".into(),
            stamp_ns: 0,
        }
    }

    #[test]
    fn fused_cameras_are_convolved_each_in_its_own_image() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let c = 4;
        let (conv1, conv2) = random_convs(&mut rng, c);
        let k = FeaturizerKernels {
            conv1: conv1.to_linear_kkc(),
            conv2: conv2.to_linear_kkc(),
            mlp1: Linear::zeros(6, c, true),
            mlp2: Linear::zeros(c, c, true),
        };
        // Two cameras of different sizes: the narrower one's right edge and the shared row
        // boundary must be padding, not the other camera's pixels.
        let a = random_cloud(&mut rng, 5, 7);
        let b = random_cloud(&mut rng, 4, 5);
        let fused = crate::core::cloud::PointCloud::fuse(&[a.clone(), b.clone()]).unwrap();
        let g = fused.grid.as_ref().unwrap();
        assert_eq!((g.height, g.width, g.tiles.len()), (9, 7, 2));
        let mut ws = FeaturizeWorkspace::default();
        k.run(&fused.xyz, &fused.rgb, Some(g), &mut ws).unwrap();
        let got = ws.feats[..fused.len() * c].to_vec();
        let mut want = Vec::new();
        for part in [&a, &b] {
            k.run(&part.xyz, &part.rgb, part.grid.as_ref(), &mut ws).unwrap();
            want.extend_from_slice(&ws.feats[..part.len() * c]);
        }
        assert_eq!(got.len(), want.len());
        for (i, (x, y)) in got.iter().zip(&want).enumerate() {
            assert!((x - y).abs() < 1e-5, "feature {i}: fused {x} vs alone {y}");
        }
        // The same canvas read as one image mixes the cameras: the tiles matter.
        let one = Grid::single(g.height, g.width, g.pixel.clone());
        k.run(&fused.xyz, &fused.rgb, Some(&one), &mut ws).unwrap();
        let mixed =
            ws.feats[..fused.len() * c].iter().zip(&want).any(|(x, y)| (x - y).abs() > 1e-3);
        assert!(mixed);
        // A pixel past its tile's width is an error.
        let mut bad = g.clone();
        bad.pixel[a.len()] = (5 * 7 + 6) as u32; // row 5 is camera b's, 5 wide
        assert!(k.run(&fused.xyz, &fused.rgb, Some(&bad), &mut ws).is_err());
    }
}
