//! The scene box in the base frame, and the one place that maps metres to the
//! normalised [-1, 1] coordinates the network works in.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A scene box that is empty or not finite on one axis.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("scene bounds axis {axis}: need finite min < max, got min {min} max {max}")]
pub struct BoundsError {
    pub axis: usize,
    pub min: f32,
    pub max: f32,
}

/// Axis-aligned scene box in the base frame (metres). Points outside are dropped, and
/// translations are normalised so that `min` maps to -1 and `max` to +1 on each axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SceneBounds {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

impl SceneBounds {
    /// Errors when the box is empty or not finite.
    pub fn new(min: [f32; 3], max: [f32; 3]) -> Result<Self, BoundsError> {
        for axis in 0..3 {
            if !(min[axis].is_finite() && max[axis].is_finite() && max[axis] > min[axis]) {
                return Err(BoundsError { axis, min: min[axis], max: max[axis] });
            }
        }
        Ok(Self { min, max })
    }

    pub fn contains(&self, p: &[f32; 3]) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] && p[a] <= self.max[a])
    }

    pub fn contains_f64(&self, p: &[f64; 3]) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] as f64 && p[a] <= self.max[a] as f64)
    }

    /// Metres in the base frame → [-1, 1] per axis.
    pub fn normalize(&self, p: [f32; 3]) -> [f32; 3] {
        let mut n = [0.0; 3];
        for a in 0..3 {
            n[a] = 2.0 * (p[a] - self.min[a]) / (self.max[a] - self.min[a]) - 1.0;
        }
        n
    }

    /// [-1, 1] per axis → metres in the base frame.
    pub fn denormalize(&self, n: [f32; 3]) -> [f32; 3] {
        let mut p = [0.0; 3];
        for a in 0..3 {
            p[a] = self.min[a] + (n[a] + 1.0) * 0.5 * (self.max[a] - self.min[a]);
        }
        p
    }

    pub fn center(&self) -> [f32; 3] {
        self.denormalize([0.0; 3])
    }

    pub fn size(&self) -> [f32; 3] {
        [self.max[0] - self.min[0], self.max[1] - self.min[1], self.max[2] - self.min[2]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalize_round_trips_and_maps_corners() {
        let b = SceneBounds::new([-0.3, -0.5, 0.6], [0.7, 0.5, 1.6]).unwrap();
        assert_eq!(b.normalize([-0.3, -0.5, 0.6]), [-1.0, -1.0, -1.0]);
        assert_eq!(b.normalize([0.7, 0.5, 1.6]), [1.0, 1.0, 1.0]);
        let p = [0.1, 0.2, 0.9];
        let q = b.denormalize(b.normalize(p));
        for a in 0..3 {
            assert!((p[a] - q[a]).abs() < 1e-6);
        }
    }

    #[test]
    fn rejects_empty_box() {
        assert!(SceneBounds::new([0.0; 3], [1.0, 0.0, 1.0]).is_err());
        assert!(SceneBounds::new([0.0; 3], [f32::NAN, 1.0, 1.0]).is_err());
    }
}
