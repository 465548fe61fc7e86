//! PDFactor-2's zoom-in: the second stage looks at the scene box shrunk `zoom` times about the
//! first stage's translation, stretched back onto the scene box, so that its planes have
//! `zoom` times finer cells around the target (the paper's "zooming in the point cloud centered
//! around the predicted action from the first stage").
//!
//! The view is a uniform scaling about the target: a point `p` (metres, base frame) appears at
//! `(p − center)·zoom + scene_center`, where `scene_center = (min + max) / 2` of the scene box.
//! Rotations are unchanged, so the second stage's rotations and gripper states mean what the
//! first stage's do; only its translations map back (`to_base`). Points whose view falls
//! outside the scene box are dropped, as the first stage drops points outside the box. The
//! trainer (`scripts/pdfactor_train/data.py`, `zoom_sample`) applies the same map in the same
//! float32 operations; `tests/train/test_parity.py` checks the two agree.
//!
//! A second-stage weights file is an ordinary weights file whose metadata also holds
//! [`ZOOM_KEY`] (the factor, a JSON number).

use crate::core::cloud::{PointCloud, SceneBounds};
use crate::core::model::ModelError;

/// Metadata key of a second-stage weights file: its zoom factor.
pub const ZOOM_KEY: &str = "pdfactor_zoom";

/// Zoom factors a second stage may have (1 would be the first stage's view again).
pub const ZOOM_RANGE: std::ops::RangeInclusive<f32> = 1.5..=16.0;

/// Checks a zoom factor read from a file or a parameter.
pub fn check_zoom(zoom: f32) -> Result<f32, ModelError> {
    if zoom.is_finite() && ZOOM_RANGE.contains(&zoom) {
        Ok(zoom)
    } else {
        Err(ModelError::Config(format!(
            "zoom factor {zoom} outside {}..={}",
            ZOOM_RANGE.start(),
            ZOOM_RANGE.end()
        )))
    }
}

/// The second stage's view of the scene around one first-stage translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZoomView {
    center_in_base: [f32; 3],
    zoom: f32,
    scene_center: [f32; 3],
}

impl ZoomView {
    /// The view `zoom` times closer about `center_in_base` (metres, base frame).
    pub fn new(bounds: &SceneBounds, center_in_base: [f32; 3], zoom: f32) -> Self {
        let scene_center = [0, 1, 2].map(|a| 0.5 * (bounds.min[a] + bounds.max[a]));
        Self { center_in_base, zoom, scene_center }
    }

    pub fn zoom(&self) -> f32 {
        self.zoom
    }

    pub fn center_in_base(&self) -> [f32; 3] {
        self.center_in_base
    }

    /// A base-frame point as the second stage sees it (metres in the stretched scene box).
    pub fn to_view(&self, p_in_base: [f32; 3]) -> [f32; 3] {
        [0, 1, 2]
            .map(|a| (p_in_base[a] - self.center_in_base[a]) * self.zoom + self.scene_center[a])
    }

    /// A point of the view back in the base frame.
    pub fn to_base(&self, p_in_view: [f32; 3]) -> [f32; 3] {
        [0, 1, 2]
            .map(|a| (p_in_view[a] - self.scene_center[a]) / self.zoom + self.center_in_base[a])
    }

    /// The cloud as the second stage sees it: every point mapped by [`Self::to_view`], those
    /// outside `bounds` dropped (colours and pixel indices follow their points).
    pub fn view_cloud(&self, cloud: &PointCloud, bounds: &SceneBounds) -> PointCloud {
        let mut out = PointCloud {
            xyz: Vec::new(),
            rgb: Vec::new(),
            grid: cloud.grid.as_ref().map(|g| crate::core::cloud::Grid {
                height: g.height,
                width: g.width,
                pixel: Vec::new(),
                tiles: g.tiles.clone(),
            }),
            frame_id: cloud.frame_id.clone(),
            stamp_ns: cloud.stamp_ns,
        };
        for (i, p) in cloud.xyz.iter().enumerate() {
            let v = self.to_view(*p);
            if bounds.contains(&v) {
                out.xyz.push(v);
                out.rgb.push(cloud.rgb[i]);
                if let (Some(src), Some(dst)) = (&cloud.grid, out.grid.as_mut()) {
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
    use crate::core::cloud::Grid;

    fn bounds() -> SceneBounds {
        SceneBounds::new([0.2, -0.5, -0.05], [1.0, 0.5, 0.6]).unwrap()
    }

    #[test]
    fn the_center_maps_to_the_scene_center_and_back() {
        let b = bounds();
        let v = ZoomView::new(&b, [0.55, 0.1, 0.02], 3.0);
        let c = v.to_view([0.55, 0.1, 0.02]);
        assert_eq!(c, [0.6, 0.0, 0.275]);
        // 1 cm in the base frame is 3 cm in the view, on every axis (rotations are unchanged).
        let d = v.to_view([0.56, 0.1, 0.02]);
        assert!((d[0] - c[0] - 0.03).abs() < 1e-6 && d[1] == c[1] && d[2] == c[2]);
        for p in [[0.3f32, -0.2, 0.1], [0.9, 0.4, 0.5]] {
            let q = v.to_base(v.to_view(p));
            assert!((0..3).all(|a| (p[a] - q[a]).abs() < 1e-6), "{p:?} -> {q:?}");
        }
    }

    #[test]
    fn the_view_keeps_the_points_near_the_center_with_their_pixels() {
        let b = bounds();
        let v = ZoomView::new(&b, [0.5, 0.0, 0.0], 4.0);
        // The view spans 0.2 × 0.25 × 0.1625 m about the center.
        let cloud = PointCloud {
            xyz: vec![[0.5, 0.0, 0.0], [0.59, 0.12, 0.08], [0.61, 0.0, 0.0], [0.5, 0.0, -0.09]],
            rgb: vec![[1, 1, 1], [2, 2, 2], [3, 3, 3], [4, 4, 4]],
            grid: Some(Grid::single(2, 2, vec![0, 1, 2, 3])),
            frame_id: "base_link".into(),
            stamp_ns: 7,
        };
        let seen = v.view_cloud(&cloud, &b);
        assert_eq!(seen.rgb, vec![[1, 1, 1], [2, 2, 2]]);
        assert_eq!(seen.grid.as_ref().unwrap().pixel, vec![0, 1]);
        assert!(seen.xyz.iter().all(|p| b.contains(p)));
        assert_eq!(seen.stamp_ns, 7);
    }

    #[test]
    fn zoom_factors_outside_the_range_are_refused() {
        assert!(check_zoom(3.0).is_ok());
        for z in [1.0, 0.5, -2.0, 17.0, f32::NAN, f32::INFINITY] {
            assert!(check_zoom(z).is_err(), "{z}");
        }
    }
}
