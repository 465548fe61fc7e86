//! Point clouds as plain Rust data: decoding of `sensor_msgs/PointCloud2` payloads,
//! validation, resolution reduction, cropping to the scene bounds and normalisation.

mod bounds;
mod decode;
mod point_grid;
mod reduce;

pub use bounds::{BoundsError, SceneBounds};
pub use decode::{canonical_frame, datatype, decode_point_cloud, CloudError, FieldDesc, RawCloud};
pub use point_grid::PointGrid;
pub use reduce::CloudReduction;

/// Organized layout of a cloud that came from a depth image (height > 1).
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub height: usize,
    pub width: usize,
    /// For each kept point, its pixel index `row * width + col` in the organized image.
    pub pixel: Vec<u32>,
}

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
