//! Point clouds as plain Rust data: decoding of `sensor_msgs/PointCloud2` payloads,
//! validation, resolution reduction, cropping to the scene bounds and normalisation.

mod bounds;
mod decode;
mod point_grid;
mod reduce;

pub use bounds::{BoundsError, SceneBounds};
pub use decode::{
    canonical_frame, datatype, decode_point_cloud, decode_point_cloud_binned, CloudError,
    FieldDesc, RawCloud,
};
pub use point_grid::PointGrid;
pub use reduce::CloudReduction;

/// One camera's image in an organized [`Grid`]: rows `row0..row0 + height`, columns
/// `0..width` of the canvas.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GridTile {
    pub row0: usize,
    pub height: usize,
    pub width: usize,
}

/// Organized layout of a cloud that came from depth images (height > 1): a canvas of
/// `height × width` pixels holding one [`GridTile`] per camera, stacked top to bottom. The
/// featurizer's convolutions see each tile as its own image (zero padding at its edges).
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub height: usize,
    pub width: usize,
    /// For each kept point, its pixel index `row * width + col` in the canvas.
    pub pixel: Vec<u32>,
    /// The cameras' images, top to bottom, covering every row; one for a single camera.
    pub tiles: Vec<GridTile>,
}

impl Grid {
    /// One camera's `height × width` image.
    pub fn single(height: usize, width: usize, pixel: Vec<u32>) -> Self {
        Self { height, width, pixel, tiles: vec![GridTile { row0: 0, height, width }] }
    }

    /// Checks that the tiles cover the rows top to bottom without gaps, fit the width, and that
    /// every pixel index lies inside the tile of its row.
    pub fn validate(&self) -> Result<(), GridError> {
        let mut row = 0;
        for (k, t) in self.tiles.iter().enumerate() {
            if t.row0 != row || t.height == 0 || t.width == 0 || t.width > self.width {
                return Err(GridError::Tiles(format!(
                    "tile {k} ({}+{} rows, {} wide) does not follow row {row} within the {}x{} canvas",
                    t.row0, t.height, t.width, self.height, self.width
                )));
            }
            row += t.height;
        }
        if row != self.height {
            return Err(GridError::Tiles(format!(
                "tiles cover {row} rows of a canvas {} high",
                self.height
            )));
        }
        let rows = self.row_tiles();
        for &p in &self.pixel {
            let (r, c) = (p as usize / self.width.max(1), p as usize % self.width.max(1));
            match rows.get(r) {
                Some(&k) if c < self.tiles[k as usize].width => {}
                _ => {
                    return Err(GridError::Pixel {
                        pixel: p,
                        height: self.height,
                        width: self.width,
                    })
                }
            }
        }
        Ok(())
    }

    /// The tile index of every canvas row.
    pub fn row_tiles(&self) -> Vec<u16> {
        let mut out = Vec::with_capacity(self.height);
        for (k, t) in self.tiles.iter().enumerate() {
            out.extend(std::iter::repeat_n(k as u16, t.height));
        }
        out
    }
}

/// A [`Grid`] whose tiles or pixel indices do not fit its canvas.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GridError {
    #[error("organized grid: {0}")]
    Tiles(String),
    #[error("pixel index {pixel} outside the tiles of the {height}x{width} grid")]
    Pixel { pixel: u32, height: usize, width: usize },
}

/// Why clouds cannot be fused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FuseError {
    #[error("no clouds to fuse")]
    Empty,
    #[error("clouds in different frames: '{0}' and '{1}'")]
    Frames(String, String),
    #[error("more than {MAX_TILES} cameras")]
    TooMany,
}

/// The most cameras one fused cloud holds.
pub const MAX_TILES: usize = 16;

/// A decoded cloud: only finite points are kept; colours are 0..=255.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    /// Points in the base frame, metres.
    pub xyz: Vec<[f32; 3]>,
    /// One colour per point (black when the cloud carries none).
    pub rgb: Vec<[u8; 3]>,
    /// Present when the source cloud was organized (height > 1); pixel indices per point.
    pub grid: Option<Grid>,
    pub frame_id: String,
    /// Acquisition time (header stamp), nanoseconds since the epoch.
    pub stamp_ns: i64,
}

impl PointCloud {
    /// One cloud of several cameras' clouds, each already in the same frame: the points in
    /// order, the stamp of the oldest (one part: a copy of it). When every part is organized, their images become the
    /// tiles of one canvas (as wide as the widest, stacked in order); otherwise the result is
    /// unorganized.
    pub fn fuse(parts: &[PointCloud]) -> Result<PointCloud, FuseError> {
        let first = parts.first().ok_or(FuseError::Empty)?;
        if parts.len() > MAX_TILES {
            return Err(FuseError::TooMany);
        }
        if let Some(other) = parts.iter().find(|c| c.frame_id != first.frame_id) {
            return Err(FuseError::Frames(first.frame_id.clone(), other.frame_id.clone()));
        }
        if parts.len() == 1 {
            return Ok(first.clone());
        }
        let n: usize = parts.iter().map(PointCloud::len).sum();
        let organized = parts.iter().all(|c| c.grid.as_ref().is_some_and(|g| g.height > 1));
        let mut out = PointCloud {
            xyz: Vec::with_capacity(n),
            rgb: Vec::with_capacity(n),
            grid: None,
            frame_id: first.frame_id.clone(),
            stamp_ns: parts.iter().map(|c| c.stamp_ns).min().unwrap_or(first.stamp_ns),
        };
        let mut canvas = organized.then(|| {
            let width = parts.iter().filter_map(|c| c.grid.as_ref()).map(|g| g.width).max();
            Grid {
                height: 0,
                width: width.unwrap_or(0),
                pixel: Vec::with_capacity(n),
                tiles: Vec::with_capacity(parts.len()),
            }
        });
        for part in parts {
            out.xyz.extend_from_slice(&part.xyz);
            out.rgb.extend_from_slice(&part.rgb);
            if let (Some(c), Some(g)) = (canvas.as_mut(), part.grid.as_ref()) {
                for t in &g.tiles {
                    c.tiles.push(GridTile { row0: c.height + t.row0, ..*t });
                }
                let (row0, w) = (c.height, c.width);
                c.pixel.extend(g.pixel.iter().map(|&p| {
                    let (r, col) = (p as usize / g.width, p as usize % g.width);
                    ((row0 + r) * w + col) as u32
                }));
                c.height += g.height;
            }
        }
        out.grid = canvas;
        Ok(out)
    }

    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }

    /// Re-expresses the points in `frame`, `frame_from_cloud` mapping the cloud's frame to it
    /// (computed in f64). The organized layout and colours stay.
    pub fn transform_into(&mut self, frame: &str, frame_from_cloud: &nalgebra::Isometry3<f64>) {
        let m = frame_from_cloud.to_homogeneous();
        for p in &mut self.xyz {
            let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
            for (r, out) in p.iter_mut().enumerate() {
                *out = (m[(r, 0)] * x + m[(r, 1)] * y + m[(r, 2)] * z + m[(r, 3)]) as f32;
            }
        }
        self.frame_id = frame.to_string();
    }

    /// Keeps only the points inside `bounds` (closed box), preserving the organized layout.
    pub fn crop(&self, bounds: &SceneBounds) -> PointCloud {
        let mut out = PointCloud {
            xyz: Vec::with_capacity(self.xyz.len()),
            rgb: Vec::with_capacity(self.xyz.len()),
            grid: self.grid.as_ref().map(|g| Grid {
                height: g.height,
                width: g.width,
                pixel: Vec::new(),
                tiles: g.tiles.clone(),
            }),
            frame_id: self.frame_id.clone(),
            stamp_ns: self.stamp_ns,
        };
        for (i, p) in self.xyz.iter().enumerate() {
            if bounds.contains(p) {
                out.xyz.push(*p);
                out.rgb.push(self.rgb[i]);
                if let (Some(src), Some(dst)) = (&self.grid, out.grid.as_mut()) {
                    dst.pixel.push(src.pixel[i]);
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(frame: &str, stamp_ns: i64, grid: Option<(usize, usize, Vec<u32>)>) -> PointCloud {
        let n = grid.as_ref().map_or(2, |g| g.2.len());
        PointCloud {
            xyz: (0..n).map(|i| [i as f32, stamp_ns as f32, 0.0]).collect(),
            rgb: vec![[1, 2, 3]; n],
            grid: grid.map(|(h, w, p)| Grid::single(h, w, p)),
            frame_id: frame.into(),
            stamp_ns,
        }
    }

    #[test]
    fn fuse_stacks_organized_cameras_as_tiles() {
        let a = cloud("base_link", 20, Some((2, 3, vec![0, 5])));
        let b = cloud("base_link", 10, Some((3, 2, vec![1, 4])));
        let f = PointCloud::fuse(&[a.clone(), b.clone()]).unwrap();
        assert_eq!(f.len(), 4);
        assert_eq!(f.stamp_ns, 10, "the oldest camera's stamp");
        assert_eq!(&f.xyz[2..], &b.xyz[..]);
        let g = f.grid.as_ref().unwrap();
        assert_eq!((g.height, g.width), (5, 3));
        let t = |row0, height, width| GridTile { row0, height, width };
        assert_eq!(g.tiles, vec![t(0, 2, 3), t(2, 3, 2)]);
        // b's pixel 1 = (0, 1) → canvas (2, 1); pixel 4 = (2, 0) → canvas (4, 0).
        assert_eq!(g.pixel, vec![0, 5, 7, 12]);
        assert_eq!(g.validate(), Ok(()));
        // Fusing fused clouds keeps every tile; a crop keeps the layout.
        let ff = PointCloud::fuse(&[f.clone(), a.clone()]).unwrap();
        assert_eq!(ff.grid.as_ref().unwrap().tiles.len(), 3);
        assert_eq!(ff.grid.as_ref().unwrap().validate(), Ok(()));
        let bounds = SceneBounds::new([-1.0, -1.0, -1.0], [0.5, 100.0, 1.0]).unwrap();
        let cropped = f.crop(&bounds);
        assert_eq!(cropped.grid.as_ref().unwrap().tiles, g.tiles);
        assert_eq!(cropped.grid.as_ref().unwrap().pixel, vec![0, 7]);
    }

    #[test]
    fn fuse_refuses_mixed_frames_and_unorganized_parts_make_it_unorganized() {
        let a = cloud("base_link", 1, Some((2, 2, vec![0])));
        assert_eq!(PointCloud::fuse(&[]), Err(FuseError::Empty));
        assert_eq!(
            PointCloud::fuse(&[a.clone(), cloud("camera", 1, None)]),
            Err(FuseError::Frames("base_link".into(), "camera".into()))
        );
        let f = PointCloud::fuse(&[a.clone(), cloud("base_link", 1, None)]).unwrap();
        assert_eq!((f.len(), f.grid), (3, None));
        assert_eq!(PointCloud::fuse(std::slice::from_ref(&a)).unwrap(), a);
    }

    #[test]
    fn grid_validation_names_the_fault() {
        let mut g = Grid::single(2, 3, vec![5]);
        assert_eq!(g.validate(), Ok(()));
        g.pixel.push(6);
        assert!(matches!(g.validate(), Err(GridError::Pixel { pixel: 6, .. })));
        g.pixel.pop();
        g.tiles.push(GridTile { row0: 2, height: 1, width: 3 });
        assert!(matches!(g.validate(), Err(GridError::Tiles(_))));
    }
}
