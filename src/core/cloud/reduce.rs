//! Resolution reduction of a decoded cloud, before anything else sees it: the node, `replay`
//! and `extract` reduce every cloud the same way, so that training data and deployment see the
//! same density whatever the camera's resolution.
//!
//! - Organized clouds wider than `max_width` pixels are binned by the smallest integer factor
//!   `k` with `ceil(width / k) <= max_width`: each `k × k` block of the image becomes one pixel
//!   of a `ceil(height / k) × ceil(width / k)` grid. Its point is one of the block's valid
//!   points, the one of median range (distance from the cloud frame's origin, the sensor for a
//!   cloud in its camera's frame), with that point's colour. An actual measured point, never
//!   an average: a block across a depth edge gives a point of one surface, not a flying pixel
//!   between the two. A block without a valid point stays invalid.
//! - Unorganized clouds are voxel-downsampled on a `voxel_m` grid (in the cloud's frame): one
//!   point per occupied voxel, the centroid of its points with their mean colour, in the order
//!   the voxels first occur.

use super::{Grid, PointCloud};

/// How clouds are reduced; `0` switches either reduction off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudReduction {
    /// Organized clouds wider than this are binned down to at most this width (pixels).
    pub max_width: usize,
    /// Voxel edge for unorganized clouds (m).
    pub voxel_m: f64,
}

impl CloudReduction {
    /// No reduction: every cloud passes unchanged.
    pub const NONE: CloudReduction = CloudReduction { max_width: 0, voxel_m: 0.0 };

    /// The binning factor for an organized cloud `width` pixels wide (1 = unchanged).
    pub fn bin_factor(&self, width: usize) -> usize {
        if self.max_width == 0 || width <= self.max_width {
            1
        } else {
            width.div_ceil(self.max_width)
        }
    }

    /// Decodes `raw` at the reduced resolution: an organized cloud to be binned straight into
    /// its bins ([`super::decode_point_cloud_binned`], no full-resolution cloud in between),
    /// anything else decoded, then [`Self::apply`]'d. The same cloud either way.
    pub fn decode(&self, raw: &super::RawCloud<'_>) -> Result<PointCloud, super::CloudError> {
        let k = self.bin_factor(raw.width as usize);
        if raw.height > 1 && k > 1 {
            super::decode_point_cloud_binned(raw, k)
        } else {
            Ok(self.apply(super::decode_point_cloud(raw)?))
        }
    }

    /// `cloud` at the reduced resolution (unchanged when no reduction applies to it). One
    /// camera's cloud: a fused cloud of several image tiles is left as it is.
    pub fn apply(&self, cloud: PointCloud) -> PointCloud {
        match &cloud.grid {
            Some(g) if g.height > 1 && g.tiles.len() > 1 => cloud,
            Some(g) if g.height > 1 => {
                let k = self.bin_factor(g.width);
                if k > 1 {
                    bin_organized(&cloud, g, k)
                } else {
                    cloud
                }
            }
            _ if self.voxel_m > 0.0 => voxel_downsample(&cloud, self.voxel_m),
            _ => cloud,
        }
    }
}

/// The id of the member of median range among a block's `(range², id)` members, in the order
/// given (ties fall as that order makes them: both binning paths list a block's points
/// row-major). `members` must not be empty; it is reordered.
pub(super) fn median_range(members: &mut [(f32, u32)]) -> u32 {
    let mid = (members.len() - 1) / 2;
    members.select_nth_unstable_by(mid, |a, b| a.0.total_cmp(&b.0)).1 .1
}

/// Squared distance from the frame's origin.
pub(super) fn range2(p: &[f32; 3]) -> f32 {
    p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
}

/// `k × k` binning of an organized cloud (module docs).
fn bin_organized(cloud: &PointCloud, g: &Grid, k: usize) -> PointCloud {
    let (bh, bw) = (g.height.div_ceil(k), g.width.div_ceil(k));
    // The block of every point (one u32 division each), then the points grouped by block (a
    // counting sort): block b holds order[start[b]..start[b + 1]].
    let (w32, k32, bw32) = (g.width as u32, k as u32, bw as u32);
    let block: Vec<u32> = g
        .pixel
        .iter()
        .map(|&p| {
            let row = p / w32;
            (row / k32) * bw32 + (p - row * w32) / k32
        })
        .collect();
    let mut start = vec![0u32; bh * bw + 1];
    for &b in &block {
        start[b as usize + 1] += 1;
    }
    for b in 0..bh * bw {
        start[b + 1] += start[b];
    }
    let mut fill = start.clone();
    let mut order = vec![0u32; g.pixel.len()];
    for (i, &b) in block.iter().enumerate() {
        order[fill[b as usize] as usize] = i as u32;
        fill[b as usize] += 1;
    }
    let blocks = (0..bh * bw).filter(|&b| start[b + 1] > start[b]).count();
    let mut out = PointCloud {
        xyz: Vec::with_capacity(blocks),
        rgb: Vec::with_capacity(blocks),
        grid: Some(Grid::single(bh, bw, Vec::with_capacity(blocks))),
        frame_id: cloud.frame_id.clone(),
        stamp_ns: cloud.stamp_ns,
    };
    let mut members: Vec<(f32, u32)> = Vec::with_capacity(k * k);
    for b in 0..bh * bw {
        let (s, e) = (start[b] as usize, start[b + 1] as usize);
        if s == e {
            continue;
        }
        members.clear();
        members.extend(order[s..e].iter().map(|&i| (range2(&cloud.xyz[i as usize]), i)));
        let i = median_range(&mut members);
        out.xyz.push(cloud.xyz[i as usize]);
        out.rgb.push(cloud.rgb[i as usize]);
        if let Some(grid) = out.grid.as_mut() {
            grid.pixel.push(b as u32);
        }
    }
    out
}

/// Centroid per occupied voxel (module docs).
fn voxel_downsample(cloud: &PointCloud, voxel_m: f64) -> PointCloud {
    use std::collections::HashMap;
    let mut index: HashMap<[i64; 3], usize> = HashMap::with_capacity(cloud.len() / 4 + 1);
    let mut sums: Vec<([f64; 3], [u32; 3], u32)> = Vec::new();
    for (p, c) in cloud.xyz.iter().zip(&cloud.rgb) {
        let key = [0, 1, 2].map(|a| (p[a] as f64 / voxel_m).floor() as i64);
        let slot = *index.entry(key).or_insert_with(|| {
            sums.push(([0.0; 3], [0; 3], 0));
            sums.len() - 1
        });
        let s = &mut sums[slot];
        for a in 0..3 {
            s.0[a] += p[a] as f64;
            s.1[a] += c[a] as u32;
        }
        s.2 += 1;
    }
    let (xyz, rgb) = sums
        .iter()
        .map(|(xyz, rgb, n)| {
            let n = *n as f64;
            (
                [0, 1, 2].map(|a| (xyz[a] / n) as f32),
                [0, 1, 2].map(|a| (rgb[a] as f64 / n).round() as u8),
            )
        })
        .unzip();
    PointCloud { xyz, rgb, grid: None, frame_id: cloud.frame_id.clone(), stamp_ns: cloud.stamp_ns }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `h × w` organized cloud whose pixel (r, c) holds `f(r, c)` (None = invalid).
    fn organized(
        h: usize,
        w: usize,
        f: impl Fn(usize, usize) -> Option<([f32; 3], [u8; 3])>,
    ) -> PointCloud {
        let mut c = PointCloud {
            grid: Some(Grid::single(h, w, Vec::new())),
            frame_id: "camera".into(),
            stamp_ns: 7,
            ..Default::default()
        };
        for r in 0..h {
            for col in 0..w {
                if let Some((p, rgb)) = f(r, col) {
                    c.xyz.push(p);
                    c.rgb.push(rgb);
                    c.grid.as_mut().unwrap().pixel.push((r * w + col) as u32);
                }
            }
        }
        c
    }

    #[test]
    fn the_factor_is_the_smallest_that_fits_max_width() {
        let r = CloudReduction { max_width: 128, voxel_m: 0.0 };
        assert_eq!([128, 129, 256, 257, 640].map(|w| r.bin_factor(w)), [1, 2, 2, 3, 5]);
        assert_eq!(CloudReduction::NONE.bin_factor(4096), 1);
    }

    #[test]
    fn narrow_enough_clouds_and_no_reduction_pass_unchanged() {
        let c = organized(4, 6, |r, col| Some(([r as f32, col as f32, 1.0], [1, 2, 3])));
        assert_eq!(CloudReduction { max_width: 6, voxel_m: 0.01 }.apply(c.clone()), c);
        assert_eq!(CloudReduction::NONE.apply(c.clone()), c);
        let mut flat = c.clone();
        flat.grid = None;
        assert_eq!(CloudReduction { max_width: 2, voxel_m: 0.0 }.apply(flat.clone()), flat);
    }

    #[test]
    fn binning_keeps_the_organized_layout_and_drops_empty_blocks() {
        // 5 x 7 at factor 2: a 3 x 4 grid. The block of rows 0-1 / cols 2-3 is all invalid.
        let c = organized(5, 7, |r, col| {
            (!(r < 2 && (2..4).contains(&col)))
                .then_some(([col as f32, r as f32, 1.0], [r as u8, col as u8, 9]))
        });
        let out = CloudReduction { max_width: 4, voxel_m: 0.0 }.apply(c);
        let g = out.grid.as_ref().unwrap();
        assert_eq!((g.height, g.width), (3, 4));
        assert_eq!(out.len(), 11);
        assert!(!g.pixel.contains(&1), "the empty block stays invalid: {:?}", g.pixel);
        assert_eq!(g.pixel.len(), out.len());
        assert_eq!((out.frame_id.as_str(), out.stamp_ns), ("camera", 7));
        // Every output point is an input point of its block, with that point's colour.
        for (i, &b) in g.pixel.iter().enumerate() {
            let (br, bc) = (b as usize / 4, b as usize % 4);
            let [x, y, _] = out.xyz[i];
            let (col, r) = (x as usize, y as usize);
            assert!(r / 2 == br && col / 2 == bc, "point {i} from ({r}, {col}) in block {b}");
            assert_eq!(out.rgb[i], [r as u8, col as u8, 9]);
        }
    }

    #[test]
    fn a_block_across_a_depth_edge_yields_a_measured_point_not_an_average() {
        // Factor 3: three pixels on a surface 1 m away, six on one 2 m away. The median-range
        // point lies on the far surface; an average would lie at ~1.67 m, on neither.
        let c = organized(3, 3, |r, col| {
            let z = if r == 0 { 1.0 } else { 2.0 };
            Some(([0.01 * col as f32, 0.01 * r as f32, z], [(10.0 * z) as u8, 0, 0]))
        });
        let out = CloudReduction { max_width: 1, voxel_m: 0.0 }.apply(c.clone());
        assert_eq!(out.len(), 1);
        assert!(c.xyz.contains(&out.xyz[0]), "{:?} is not a measured point", out.xyz[0]);
        assert_eq!((out.xyz[0][2], out.rgb[0]), (2.0, [20, 0, 0]));
        // Two valid pixels: the nearer one (the lower median).
        let two = organized(2, 2, |r, col| {
            (r == col).then_some(([0.0, 0.0, 1.0 + r as f32], [r as u8, 0, 0]))
        });
        let out = CloudReduction { max_width: 1, voxel_m: 0.0 }.apply(two);
        assert_eq!(out.xyz, vec![[0.0, 0.0, 1.0]]);
    }

    #[test]
    fn unorganized_clouds_become_one_centroid_per_voxel() {
        let c = PointCloud {
            xyz: vec![[0.001, 0.001, 0.001], [0.5, 0.5, 0.5], [0.003, 0.005, 0.007]],
            rgb: vec![[10, 20, 30], [1, 1, 1], [20, 40, 60]],
            grid: None,
            frame_id: "base_link".into(),
            stamp_ns: 3,
        };
        let out = CloudReduction { max_width: 128, voxel_m: 0.01 }.apply(c);
        assert_eq!(out.len(), 2);
        assert_eq!(out.rgb, vec![[15, 30, 45], [1, 1, 1]]);
        for (a, b) in out.xyz[0].iter().zip([0.002, 0.003, 0.004]) {
            assert!((a - b).abs() < 1e-6, "{:?}", out.xyz[0]);
        }
        assert_eq!(out.xyz[1], [0.5, 0.5, 0.5]);
        assert_eq!((out.grid, out.stamp_ns), (None, 3));
    }
}
