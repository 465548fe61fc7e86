//! The one place that owns the rotation conventions.
//!
//! - Inside the policy, a rotation is the continuous 6D representation (Zhou et al. 2019):
//!   the first two columns of the rotation matrix, stored column after column:
//!   `[r00, r10, r20, r01, r11, r21]`. Gram–Schmidt turns any 6 numbers back into a rotation.
//! - At the ROS boundary a rotation is a unit quaternion in `xyzw` order.
//! - An action vector is 9 numbers: normalised translation (3, see `cloud::SceneBounds`)
//!   followed by the 6D rotation.

use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Number of rotation numbers in an action vector.
pub const ROT6D_DIM: usize = 6;
/// Translation (3) + 6D rotation (6).
pub const ACTION_DIM: usize = 3 + ROT6D_DIM;

/// Rotation matrix → 6D (first two columns).
pub fn rot6d_from_matrix(r: &Matrix3<f64>) -> [f64; 6] {
    [r[(0, 0)], r[(1, 0)], r[(2, 0)], r[(0, 1)], r[(1, 1)], r[(2, 1)]]
}

/// 6D → rotation matrix by Gram–Schmidt. Degenerate input (zero or parallel columns)
/// falls back to the identity rather than producing NaN.
pub fn matrix_from_rot6d(v: &[f64; 6]) -> Matrix3<f64> {
    let a = Vector3::new(v[0], v[1], v[2]);
    let b = Vector3::new(v[3], v[4], v[5]);
    let Some(c0) = a.try_normalize(1e-12) else {
        return Matrix3::identity();
    };
    let b_orth = b - c0 * c0.dot(&b);
    let c1 = match b_orth.try_normalize(1e-12) {
        Some(c1) => c1,
        None => {
            // b parallel to a: pick any unit vector orthogonal to c0.
            let helper = if c0.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
            (helper - c0 * c0.dot(&helper)).normalize()
        }
    };
    let c2 = c0.cross(&c1);
    Matrix3::from_columns(&[c0, c1, c2])
}

/// Unit quaternion `[x, y, z, w]` → 6D.
pub fn rot6d_from_quat_xyzw(q: &[f64; 4]) -> [f64; 6] {
    let uq = UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]));
    rot6d_from_matrix(uq.to_rotation_matrix().matrix())
}

/// 6D → unit quaternion `[x, y, z, w]` with w ≥ 0 (one of the two equivalent signs, fixed).
pub fn quat_xyzw_from_rot6d(v: &[f64; 6]) -> [f64; 4] {
    let r = Rotation3::from_matrix_unchecked(matrix_from_rot6d(v));
    quat_xyzw_from_rotation(&r)
}

pub fn quat_xyzw_from_rotation(r: &Rotation3<f64>) -> [f64; 4] {
    let q = UnitQuaternion::from_rotation_matrix(r);
    let (x, y, z, w) = (q.i, q.j, q.k, q.w);
    if w < 0.0 {
        [-x, -y, -z, -w]
    } else {
        [x, y, z, w]
    }
}

/// `[x, y, z, w]` → nalgebra unit quaternion; `None` when not finite or near zero norm.
pub fn unit_quat_from_xyzw(q: &[f64; 4]) -> Option<UnitQuaternion<f64>> {
    if !q.iter().all(|v| v.is_finite()) {
        return None;
    }
    let quat = Quaternion::new(q[3], q[0], q[1], q[2]);
    if quat.norm() < 1e-9 {
        return None;
    }
    Some(UnitQuaternion::from_quaternion(quat))
}

/// Translation (metres) + quaternion xyzw → isometry.
pub fn isometry(position: [f64; 3], q_xyzw: [f64; 4]) -> Option<Isometry3<f64>> {
    let rot = unit_quat_from_xyzw(&q_xyzw)?;
    Some(Isometry3::from_parts(Translation3::new(position[0], position[1], position[2]), rot))
}

/// Geodesic angle between two rotations, radians.
pub fn rotation_angle_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rot6d_round_trip_random_rotations() {
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for _ in 0..200 {
            let axis = Vector3::new(next(), next(), next());
            let angle = next() * std::f64::consts::PI;
            let r = Rotation3::new(axis.normalize() * angle);
            let v = rot6d_from_matrix(r.matrix());
            let back = matrix_from_rot6d(&v);
            assert!((back - r.matrix()).norm() < 1e-12);
        }
    }

    #[test]
    fn gram_schmidt_orthonormalises_noisy_input() {
        let m = matrix_from_rot6d(&[2.0, 0.1, 0.0, 0.3, 0.5, 0.0]);
        assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-12);
        assert!((m.determinant() - 1.0).abs() < 1e-12);
        // First column keeps the direction of the first 3 numbers.
        assert!((m[(0, 0)] - 2.0 / (4.01f64).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn degenerate_6d_is_finite() {
        let m = matrix_from_rot6d(&[0.0; 6]);
        assert!(m.iter().all(|v| v.is_finite()));
        let m = matrix_from_rot6d(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]);
        assert!((m.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn quaternion_xyzw_order_and_sign() {
        // 90° about z: q = (0, 0, sin45, cos45) in xyzw.
        let v = rot6d_from_quat_xyzw(&[0.0, 0.0, -(0.5f64).sqrt(), -(0.5f64).sqrt()]);
        let q = quat_xyzw_from_rot6d(&v);
        assert!((q[2] - (0.5f64).sqrt()).abs() < 1e-12 && (q[3] - (0.5f64).sqrt()).abs() < 1e-12);
        // The first column of Rz(90°) is +y.
        assert!((v[1] - 1.0).abs() < 1e-12);
    }
}
