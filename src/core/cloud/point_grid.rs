//! A uniform grid over cloud points for the safety checks and the planner's collision world:
//! built once per decision in two linear passes (a counting sort into a dense box of cells),
//! queried by box, and thinned in place (the robot's own points, the object to grasp).
//!
//! Only points inside a region of interest are indexed (the places a robot part can be); the
//! cells cover their bounding box, so memory follows the points, not the region.

/// Points in the cells of a dense box, cell by cell.
#[derive(Debug, Clone, Default)]
pub struct PointGrid {
    cell_m: f64,
    /// Cell index of the box's first cell on each axis.
    origin: [i64; 3],
    dims: [usize; 3],
    /// Cell `c` holds `points[start[c]..end[c]]` (`end[c] <= start[c + 1]` once points were
    /// dropped).
    start: Vec<u32>,
    end: Vec<u32>,
    points: Vec<[f32; 3]>,
    len: usize,
}

/// Query boxes grow by this on every side (m).
const BOUNDARY_M: f64 = 1e-5;

/// Most cells a grid allocates; beyond it the cells grow (fewer, larger cells) instead.
const MAX_CELLS: usize = 1 << 22;

impl PointGrid {
    /// Indexes the finite points of `xyz` that lie inside the box `lo..=hi`, on cells of edge
    /// `cell_m` (grown when the points' extent would need more than 4 M cells).
    pub fn new(xyz: &[[f32; 3]], cell_m: f64, lo: [f64; 3], hi: [f64; 3]) -> Self {
        let inside = |p: &[f32; 3]| {
            (0..3).all(|a| p[a].is_finite() && p[a] as f64 >= lo[a] && p[a] as f64 <= hi[a])
        };
        let (mut pmin, mut pmax) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        let mut kept: Vec<[f32; 3]> = Vec::with_capacity(xyz.len());
        for p in xyz.iter().filter(|p| inside(p)) {
            for a in 0..3 {
                pmin[a] = pmin[a].min(p[a] as f64);
                pmax[a] = pmax[a].max(p[a] as f64);
            }
            kept.push(*p);
        }
        let n = kept.len();
        if n == 0 {
            return Self { cell_m, start: vec![0], end: vec![0], ..Self::default() };
        }
        let mut cell_m = cell_m;
        let (origin, dims) = loop {
            let origin = [0, 1, 2].map(|a| (pmin[a] / cell_m).floor() as i64);
            let dims =
                [0, 1, 2].map(|a| ((pmax[a] / cell_m).floor() as i64 - origin[a] + 1) as usize);
            if dims.iter().product::<usize>() <= MAX_CELLS {
                break (origin, dims);
            }
            cell_m *= 2.0;
        };
        let cells = dims.iter().product::<usize>();
        // Cell coordinates by truncation from the box's corner (no `floor`: without SSE4.1 it
        // is a libm call per axis and point).
        // In f32 with a signed conversion (cvttss2si): the unsigned and f64 forms cost several
        // times more per point.
        let corner = [0, 1, 2].map(|a| (origin[a] as f64 * cell_m) as f32);
        let inv = (1.0 / cell_m) as f32;
        let top = [0, 1, 2].map(|a| dims[a] as i32 - 1);
        let index = |p: &[f32; 3]| {
            let c = |a: usize| (((p[a] - corner[a]) * inv) as i32).clamp(0, top[a]) as u32;
            (c(0) * dims[1] as u32 + c(1)) * dims[2] as u32 + c(2)
        };
        let cell_of: Vec<u32> = kept.iter().map(index).collect();
        let mut start = vec![0u32; cells + 1];
        for &c in &cell_of {
            start[c as usize + 1] += 1;
        }
        for c in 0..cells {
            start[c + 1] += start[c];
        }
        let mut end = start[..cells].to_vec();
        let mut points = vec![[0.0f32; 3]; n];
        for (&c, p) in cell_of.iter().zip(&kept) {
            points[end[c as usize] as usize] = *p;
            end[c as usize] += 1;
        }
        start.truncate(cells);
        Self { cell_m, origin, dims, start, end, points, len: n }
    }

    /// Points indexed (and not dropped).
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The cells overlapping the box `lo..=hi`, as index ranges per axis (empty if none).
    fn cell_ranges(&self, lo: [f64; 3], hi: [f64; 3]) -> Option<[std::ops::Range<usize>; 3]> {
        if self.len == 0 {
            return None;
        }
        let mut r: [std::ops::Range<usize>; 3] = [0..0, 0..0, 0..0];
        for a in 0..3 {
            // Grown by a margin far above the f32 rounding of the indexing, so that a point on
            // a cell boundary is found whichever side it was filed on.
            let (l, h) = (
                ((lo[a] - BOUNDARY_M) / self.cell_m).floor(),
                ((hi[a] + BOUNDARY_M) / self.cell_m).floor(),
            );
            if l.is_nan() || h.is_nan() {
                return None;
            }
            // In f64: a huge or infinite box must not overflow the integer cell indices.
            let o = self.origin[a] as f64;
            let (l, h) = ((l - o).max(0.0), (h - o).min(self.dims[a] as f64 - 1.0));
            if l > h {
                return None;
            }
            r[a] = l as usize..h as usize + 1;
        }
        Some(r)
    }

    /// Calls `f` on the points of the cells overlapping `lo..=hi` (a superset of the points
    /// inside it) until it returns `Some`, and returns that.
    pub fn find_near<T>(
        &self,
        lo: [f64; 3],
        hi: [f64; 3],
        mut f: impl FnMut(&[f32; 3]) -> Option<T>,
    ) -> Option<T> {
        let [rx, ry, rz] = self.cell_ranges(lo, hi)?;
        for x in rx {
            for y in ry.clone() {
                let row = (x * self.dims[1] + y) * self.dims[2];
                for c in row + rz.start..row + rz.end {
                    for p in &self.points[self.start[c] as usize..self.end[c] as usize] {
                        if let Some(t) = f(p) {
                            return Some(t);
                        }
                    }
                }
            }
        }
        None
    }

    /// Among the points of the cells overlapping `lo..=hi`, keeps those for which `keep`
    /// holds. Returns how many were dropped.
    pub fn retain_near(
        &mut self,
        lo: [f64; 3],
        hi: [f64; 3],
        mut keep: impl FnMut(&[f32; 3]) -> bool,
    ) -> usize {
        let Some([rx, ry, rz]) = self.cell_ranges(lo, hi) else { return 0 };
        let mut dropped = 0;
        for x in rx {
            for y in ry.clone() {
                let row = (x * self.dims[1] + y) * self.dims[2];
                for c in row + rz.start..row + rz.end {
                    let (s, e) = (self.start[c] as usize, self.end[c] as usize);
                    let mut w = s;
                    for r in s..e {
                        let p = self.points[r];
                        if keep(&p) {
                            self.points[w] = p;
                            w += 1;
                        }
                    }
                    dropped += e - w;
                    self.end[c] = w as u32;
                }
            }
        }
        self.len -= dropped;
        dropped
    }

    /// Keeps, among all points, those for which `keep` holds. Returns how many were dropped.
    pub fn retain(&mut self, keep: impl FnMut(&[f32; 3]) -> bool) -> usize {
        self.retain_near([f64::NEG_INFINITY; 3], [f64::INFINITY; 3], keep)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(xyz: &[[f32; 3]], lo: [f64; 3], hi: [f64; 3]) -> Vec<[f32; 3]> {
        let mut v: Vec<_> = xyz
            .iter()
            .filter(|p| (0..3).all(|a| p[a] as f64 >= lo[a] && p[a] as f64 <= hi[a]))
            .copied()
            .collect();
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        v
    }

    fn pseudo_random_cloud(n: usize) -> Vec<[f32; 3]> {
        let mut s = 12345u64;
        let mut r = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
        };
        (0..n).map(|_| [r(), r(), r()]).collect()
    }

    #[test]
    fn box_queries_see_every_point_inside_the_box() {
        let mut xyz = pseudo_random_cloud(5000);
        xyz.push([f32::NAN, 0.0, 0.0]);
        xyz.push([5.0, 0.0, 0.0]); // outside the region
        let g = PointGrid::new(&xyz, 0.1, [-1.0; 3], [1.0; 3]);
        assert_eq!(g.len(), 5000);
        for (lo, hi) in [([-0.3, -0.2, 0.0], [0.1, 0.4, 0.05]), ([0.9, 0.9, 0.9], [3.0, 3.0, 3.0])]
        {
            let mut seen = Vec::new();
            g.find_near(lo, hi, |p| {
                if (0..3).all(|a| p[a] as f64 >= lo[a] && p[a] as f64 <= hi[a]) {
                    seen.push(*p);
                }
                None::<()>
            });
            seen.sort_by(|a, b| a.partial_cmp(b).unwrap());
            assert_eq!(seen, brute(&xyz[..5000], lo, hi));
        }
        assert!(g.find_near([2.0; 3], [3.0; 3], |_| Some(())).is_none());
    }

    #[test]
    fn retain_drops_in_place_and_queries_follow() {
        let xyz = pseudo_random_cloud(3000);
        let mut g = PointGrid::new(&xyz, 0.05, [-1.0; 3], [1.0; 3]);
        let near_origin = |p: &[f32; 3]| p.iter().map(|v| v * v).sum::<f32>() < 0.09;
        let expected = xyz.iter().filter(|p| near_origin(p)).count();
        let dropped = g.retain_near([-0.3; 3], [0.3; 3], |p| !near_origin(p));
        assert_eq!((dropped, g.len()), (expected, 3000 - expected));
        assert!(g.find_near([-1.0; 3], [1.0; 3], |p| near_origin(p).then_some(())).is_none());
        let dropped = g.retain(|p| p[0] < 0.0);
        assert_eq!(g.len() + dropped, 3000 - expected);
        assert!(g.find_near([-1.0; 3], [1.0; 3], |p| (p[0] >= 0.0).then_some(())).is_none());
    }

    #[test]
    fn a_far_outlier_grows_the_cells_instead_of_the_memory() {
        let xyz = vec![[0.0, 0.0, 0.0], [1000.0, 1000.0, 1000.0]];
        let g = PointGrid::new(&xyz, 0.01, [-1e4; 3], [1e4; 3]);
        assert!(g.start.len() <= MAX_CELLS && g.len() == 2);
        assert_eq!(g.find_near([999.0; 3], [1001.0; 3], |p| Some(*p)), Some([1000.0; 3]));
        let empty = PointGrid::new(&[], 0.05, [0.0; 3], [1.0; 3]);
        assert!(empty.is_empty() && empty.find_near([0.0; 3], [1.0; 3], |_| Some(())).is_none());
    }
}
