//! Orientation along the path from differential flatness, in the observer frame, as R6D.
//!
//! The thrust axis is along the specific force `a − g` (Mellinger & Kumar 2011, eq. 6-8; with a
//! level camera the observer-frame gravity is `g = (0, G, 0)`, y down). The body frame is FLU
//! (x forward, y left, z up = thrust axis). Given the yaw ψ, the heading reference is the
//! horizontal direction `x_c = (sin ψ, 0, −cos ψ)` (ψ = 0: body x points at the camera plane, −z;
//! ψ > 0 turns it toward +x); then `y_b = z_b × x_c / |…|`, `x_b = y_b × z_b`, `R = [x_b y_b z_b]`
//! maps body vectors to the observer frame.
//!
//! R6D is the first two columns of `R`, column-major: `[r00, r10, r20, r01, r11, r21]` = `x_b`
//! then `y_b` (Zhou et al. 2019, "On the continuity of rotation representations").

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::traj::feasibility::G;

/// Gravity in the observer frame with a level camera (y down) [m/s²].
pub fn gravity_observer() -> Vector3<f64> {
    Vector3::new(0.0, G, 0.0)
}

/// Attitude (body FLU → observer) from the acceleration and the yaw.
pub fn attitude(acc: &Vector3<f64>, yaw_rad: f64) -> Rotation3<f64> {
    let f = acc - gravity_observer();
    // Free fall (f = 0) cannot happen on a feasible trajectory (thrust ≥ thrust_min_g > 0 or the
    // check rejects); fall back to level for robustness.
    let z_b = if f.norm() > 1e-9 {
        f.normalize()
    } else {
        -Vector3::y()
    };
    let x_c = Vector3::new(yaw_rad.sin(), 0.0, -yaw_rad.cos());
    let y = z_b.cross(&x_c);
    // A thrust axis horizontal and along the heading is beyond any tilt limit; guard anyway.
    let y_b = if y.norm() > 1e-9 {
        y.normalize()
    } else {
        z_b.cross(&Vector3::y()).normalize()
    };
    let x_b = y_b.cross(&z_b);
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_b, y_b, z_b]))
}

/// R6D: first two columns of the rotation matrix, column-major.
pub fn r6d(r: &Rotation3<f64>) -> [f64; 6] {
    let m = r.matrix();
    [
        m[(0, 0)],
        m[(1, 0)],
        m[(2, 0)],
        m[(0, 1)],
        m[(1, 1)],
        m[(2, 1)],
    ]
}

/// The rotation back from R6D (Gram-Schmidt on the two columns, third = cross product).
pub fn from_r6d(v: &[f64; 6]) -> Rotation3<f64> {
    let a = Vector3::new(v[0], v[1], v[2]).normalize();
    let b = Vector3::new(v[3], v[4], v[5]);
    let b = (b - a * a.dot(&b)).normalize();
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[a, b, a.cross(&b)]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hover_is_level_and_faces_the_camera_at_zero_yaw() {
        let r = attitude(&Vector3::zeros(), 0.0);
        assert!(
            (r * Vector3::z() - (-Vector3::y())).norm() < 1e-12,
            "thrust axis up (−y)"
        );
        assert!(
            (r * Vector3::x() - (-Vector3::z())).norm() < 1e-12,
            "body x toward the camera"
        );
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn thrust_axis_follows_the_specific_force() {
        let acc = Vector3::new(3.0, -1.0, 2.0);
        let r = attitude(&acc, 0.7);
        let f = (acc - gravity_observer()).normalize();
        assert!((r * Vector3::z() - f).norm() < 1e-12);
        let m = r.matrix();
        assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-12);
        // Yaw: body x stays in the vertical plane that holds the heading.
        let x_c = Vector3::new(0.7f64.sin(), 0.0, -0.7f64.cos());
        assert!((r * Vector3::x()).dot(&x_c) > 0.0);
        let back = from_r6d(&r6d(&r));
        assert!((back.matrix() - r.matrix()).norm() < 1e-12);
    }
}
