//! A uniform grid over cloud points for the safety checks and the planner's collision world:
//! built once per decision in two linear passes (a counting sort into a dense box of cells),
//! queried by box, and thinned in place (the robot's own points, the object to grasp).
//!
//! Only points inside a region of interest are indexed (the places a robot part can be). The
//! cells cover the region when it needs at most 256 k of them, else the extent of the points
//! inside it (memory then follows the points, not the region).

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

thread_local! {
    /// `PointGrid::new`'s (cell, point) buffer, kept by each thread that builds grids: 8 bytes
    /// per point indexed in the largest grid the thread has built (2.9 MB at 369 k points).
    static FILED: std::cell::RefCell<Vec<(u32, u32)>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Query boxes grow by this on every side (m).
const BOUNDARY_M: f64 = 1e-5;

/// Most cells a grid allocates; beyond it the cells grow (fewer, larger cells) instead.
const MAX_CELLS: usize = 1 << 22;

/// Most cells of a grid laid over the whole region (saves a pass over the points to find their
/// extent); a larger region gets the points' extent instead.
const REGION_CELLS: usize = 1 << 18;

impl PointGrid {
    /// Indexes the finite points of `xyz` that lie inside the box `lo..=hi`, on cells of edge
    /// `cell_m` (grown when the points' extent would need more than 4 M cells).
    pub fn new(xyz: &[[f32; 3]], cell_m: f64, lo: [f64; 3], hi: [f64; 3]) -> Self {
        let empty = Self { cell_m, start: vec![0], end: vec![0], ..Self::default() };
        if lo.iter().chain(&hi).any(|v| v.is_nan()) {
            return empty;
        }
        // The box in f32, bounds rounded inwards and kept finite: for an f32 `p`,
        // `lo32 <= p <= hi32` holds exactly when `p` is finite and `lo <= p <= hi` in f64, and
        // the comparisons stay in f32 (the f64 ones cost a conversion per axis and point).
        let lo32 = lo.map(|v| f32_at_least(v).max(f32::MIN));
        let hi32 = hi.map(|v| f32_at_most(v).min(f32::MAX));
        // `&`, not `&&`: six comparisons without a branch each.
        let inside = |p: &[f32; 3]| {
            (p[0] >= lo32[0])
                & (p[0] <= hi32[0])
                & (p[1] >= lo32[1])
                & (p[1] <= hi32[1])
                & (p[2] >= lo32[2])
                & (p[2] <= hi32[2])
        };
        // The cells cover the region when it is finite and small enough (no pass to find the
        // points' extent), else the extent of the points inside it.
        let (cell_m, (origin, dims)) = match box_cells(lo, hi, cell_m, REGION_CELLS) {
            Some(cells) => (cell_m, cells),
            None => {
                let (mut pmin, mut pmax) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
                for p in xyz.iter().filter(|p| inside(p)) {
                    for a in 0..3 {
                        pmin[a] = pmin[a].min(p[a] as f64);
                        pmax[a] = pmax[a].max(p[a] as f64);
                    }
                }
                if pmin[0] > pmax[0] {
                    return empty;
                }
                let mut cell_m = cell_m;
                loop {
                    if let Some(cells) = box_cells(pmin, pmax, cell_m, MAX_CELLS) {
                        break (cell_m, cells);
                    }
                    cell_m *= 2.0;
                }
            }
        };
        let cells = dims.iter().product::<usize>();
        let index = CellIndex::new(origin, dims, cell_m);
        let index = |p: &[f32; 3]| index.of(p);
        // The indexed points as (cell, position in `xyz`), counted per cell, in a buffer this
        // thread keeps from one grid to the next (a fresh one costs a page fault per 4 KiB).
        // A camera's neighbouring pixels mostly share a cell: runs of one cell are counted in a
        // register, not by a store and reload per point.
        FILED.with_borrow_mut(|filed| {
            filed.clear();
            let mut start = vec![0u32; cells + 1];
            let (mut run_cell, mut run) = (0u32, 0u32);
            for (i, p) in xyz.iter().enumerate() {
                if !inside(p) {
                    continue;
                }
                let c = index(p);
                filed.push((c, i as u32));
                if c != run_cell {
                    start[run_cell as usize + 1] += run;
                    (run_cell, run) = (c, 0);
                }
                run += 1;
            }
            start[run_cell as usize + 1] += run;
            let n = filed.len();
            if n == 0 {
                return empty;
            }
            for c in 0..cells {
                start[c + 1] += start[c];
            }
            // Filed cell by cell; within a run of one cell the write cursor stays in a register.
            let mut end = start[..cells].to_vec();
            let mut points = vec![[0.0f32; 3]; n];
            let (mut run_cell, mut cursor) = (0u32, start[0] as usize);
            for &(c, i) in filed.iter() {
                if c != run_cell {
                    end[run_cell as usize] = cursor as u32;
                    run_cell = c;
                    cursor = end[c as usize] as usize;
                }
                points[cursor] = xyz[i as usize];
                cursor += 1;
            }
            end[run_cell as usize] = cursor as u32;
            start.truncate(cells);
            Self { cell_m, origin, dims, start, end, points, len: n }
        })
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

/// A point's cell in a dense box of cells, x-major.
struct CellIndex {
    corner: [f32; 3],
    inv_cell: f32,
    top: [i32; 3],
    dims: [u32; 3],
}

impl CellIndex {
    fn new(origin: [i64; 3], dims: [usize; 3], cell_m: f64) -> Self {
        Self {
            corner: [0, 1, 2].map(|a| (origin[a] as f64 * cell_m) as f32),
            inv_cell: (1.0 / cell_m) as f32,
            top: dims.map(|d| d as i32 - 1),
            dims: dims.map(|d| d as u32),
        }
    }

    /// By truncation from the box's corner (no `floor`: without SSE4.1 it is a libm call per
    /// axis and point), in f32 with a signed conversion (cvttss2si: the unsigned and f64 forms
    /// cost several times more per point); `max`/`min`, not `clamp`, which checks its bounds.
    /// Always inlined: called from two loops, it was not, and the call cost a third of the
    /// indexing.
    #[inline(always)]
    fn of(&self, p: &[f32; 3]) -> u32 {
        let c = |a: usize| {
            (((p[a] - self.corner[a]) * self.inv_cell) as i32).max(0).min(self.top[a]) as u32
        };
        (c(0) * self.dims[1] + c(1)) * self.dims[2] + c(2)
    }
}

/// The cells of edge `cell_m` covering the box `lo..=hi` (first cell index per axis, cells per
/// axis), or `None` when the box is not finite or needs more than `max_cells`.
fn box_cells(
    lo: [f64; 3],
    hi: [f64; 3],
    cell_m: f64,
    max_cells: usize,
) -> Option<([i64; 3], [usize; 3])> {
    let (l, h) = (lo.map(|v| (v / cell_m).floor()), hi.map(|v| (v / cell_m).floor()));
    // In f64 first: an infinite or huge box must not overflow the integer cell indices.
    let per_axis = [0, 1, 2].map(|a| h[a] - l[a] + 1.0);
    if !per_axis.iter().all(|d| d.is_finite() && *d >= 1.0)
        || per_axis.iter().product::<f64>() > max_cells as f64
    {
        return None;
    }
    Some((l.map(|v| v as i64), per_axis.map(|d| d as usize)))
}

/// The smallest `f32` at or above `v` (`+inf` above the largest finite `f32`).
fn f32_at_least(v: f64) -> f32 {
    let f = v as f32;
    if (f as f64) < v {
        f.next_up()
    } else {
        f
    }
}

/// The largest `f32` at or below `v` (`-inf` below the smallest finite `f32`).
fn f32_at_most(v: f64) -> f32 {
    let f = v as f32;
    if (f as f64) > v {
        f.next_down()
    } else {
        f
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

    /// The grid's points inside the box [lo, hi], sorted (`find_near` visits a superset).
    fn found_in_box(g: &PointGrid, lo: [f64; 3], hi: [f64; 3]) -> Vec<[f32; 3]> {
        let mut seen = Vec::new();
        g.find_near(lo, hi, |p| {
            if (0..3).all(|a| p[a] as f64 >= lo[a] && p[a] as f64 <= hi[a]) {
                seen.push(*p);
            }
            None::<()>
        });
        seen.sort_by(|a, b| a.partial_cmp(b).unwrap());
        seen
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
            assert_eq!(found_in_box(&g, lo, hi), brute(&xyz[..5000], lo, hi));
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
    fn the_f32_box_test_is_the_f64_one() {
        // Bounds between two f32s, on one, beyond the f32 range, infinite.
        let bounds =
            [0.1, -0.1, 0.5, 1e-40, -1e-40, 3.5e38, -3.5e38, f64::INFINITY, f64::NEG_INFINITY];
        let points = [
            0.1f32,
            -0.1,
            0.5,
            0.0,
            1e-40,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
        ];
        for &lo in &bounds {
            for &hi in &bounds {
                let (lo32, hi32) = (f32_at_least(lo).max(f32::MIN), f32_at_most(hi).min(f32::MAX));
                for &p in &points {
                    for q in [p, p.next_up(), p.next_down()] {
                        let f64_test = q.is_finite() && q as f64 >= lo && q as f64 <= hi;
                        assert_eq!(q >= lo32 && q <= hi32, f64_test, "{lo} <= {q} <= {hi}");
                    }
                }
            }
        }
    }

    #[test]
    fn a_grid_over_the_region_and_one_over_the_points_agree() {
        // A region of few cells is covered whole; [-1e3, 1e3]³ at 5 cm is too many: the grid
        // then covers the points' extent.
        let xyz = pseudo_random_cloud(4000);
        let small = PointGrid::new(&xyz, 0.05, [-0.5; 3], [0.5; 3]);
        let huge = PointGrid::new(&xyz, 0.05, [-1e3; 3], [1e3; 3]);
        assert_eq!(small.dims, [21; 3]);
        assert!(huge.dims.iter().all(|&d| d <= 41));
        let inside: Vec<_> =
            xyz.iter().filter(|p| p.iter().all(|v| v.abs() <= 0.5)).copied().collect();
        assert_eq!(small.len(), inside.len());
        for (lo, hi) in [([-0.3, -0.2, 0.0], [0.1, 0.4, 0.05]), ([-0.5; 3], [0.5; 3])] {
            assert_eq!(found_in_box(&small, lo, hi), brute(&inside, lo, hi));
            assert_eq!(found_in_box(&huge, lo, hi), brute(&xyz, lo, hi));
        }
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
