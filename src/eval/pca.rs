//! The PCA normal baseline of the paper: the eigenvector of the smallest eigenvalue of the
//! positions' covariance is the normal of the motion plane.
//!
//! PCA fixes the plane, not the sign. To compare with signed labels, the sign is taken from the
//! traversal, as the labels' right-hand rule is: the normal is flipped to agree with the signed
//! area vector `Σ (q_i − c) × (q_{i+1} − c)` of the path `q` smoothed over [`SIGN_SMOOTH_S`].
//! The smoothing is for the star: its minimum-snap path overshoots the five sharp tips in loops
//! that nearly cancel its swept area (0.05 m² at 0.6 m, against 0.6 m² for the square). On the
//! raw path the sign was wrong for 30 % of the live test set's stars and for every star of a
//! recorded demo; smoothed, for 1.3 % and none, and no other shape got worse (the winding angle
//! about the centre, tried too, fails the rose, whose petals pass through the centre). For the lemniscate and the Lissajous figure, whose
//! traversal fixes no sign, it follows the labels' rule instead: it points into the camera's
//! half-space (`n · centre ≤ 0`). The baseline is computed on the whole window, and on the
//! communicative part only (the true segmentation's kineme poses), as in the paper.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// Moving-average length (s) of the path whose swept area signs the normal.
pub const SIGN_SMOOTH_S: f64 = 1.0;

use crate::kineme::Shape;

/// The PCA normal of `positions` (observer frame, sampled at `rate_hz`), signed as the module
/// docs say for `class`; `None` for fewer than 3 points or a degenerate spread.
pub fn pca_normal(positions: &[Vector3<f64>], class: u8, rate_hz: f64) -> Option<[f64; 3]> {
    if positions.len() < 3 {
        return None;
    }
    let n = positions.len() as f64;
    let c = positions.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for p in positions {
        let d = p - c;
        cov += d * d.transpose();
    }
    cov /= n;
    if !cov.iter().all(|v| v.is_finite()) || cov.trace() <= 0.0 {
        return None;
    }
    let eig = SymmetricEigen::new(cov);
    let k = eig.eigenvalues.imin();
    let mut normal: Vector3<f64> = eig.eigenvectors.column(k).into_owned();
    let sign_free = Shape::from_class_id(class).is_some_and(|s| !s.traversal_fixes_normal_sign());
    if sign_free {
        if normal.dot(&c) > 0.0 {
            normal = -normal;
        }
    } else {
        let k = ((SIGN_SMOOTH_S * rate_hz).round() as usize).clamp(1, positions.len() / 2);
        let smooth: Vec<Vector3<f64>> = positions
            .windows(k)
            .map(|w| w.iter().sum::<Vector3<f64>>() / k as f64)
            .collect();
        let area: Vector3<f64> = smooth
            .windows(2)
            .map(|w| (w[0] - c).cross(&(w[1] - c)))
            .sum();
        if normal.dot(&area) < 0.0 {
            normal = -normal;
        }
    }
    Some(normal.normalize().into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_in_a_tilted_plane() {
        let n = Vector3::new(0.0, 0.6, 0.8);
        let u = Vector3::x();
        let v = n.cross(&u);
        let pts: Vec<Vector3<f64>> = (0..100)
            .map(|k| {
                let a = k as f64 / 100.0 * std::f64::consts::TAU;
                Vector3::new(0.0, 0.0, 3.0) + u * a.cos() * 0.4 + v * a.sin() * 0.4
            })
            .collect();
        let est = pca_normal(&pts, Shape::Circle.class_id(), 30.0).unwrap();
        assert!((Vector3::from(est) - n).norm() < 1e-9, "{est:?}");
        let rev: Vec<_> = pts.iter().rev().copied().collect();
        let est = pca_normal(&rev, Shape::Circle.class_id(), 30.0).unwrap();
        assert!((Vector3::from(est) + n).norm() < 1e-9, "{est:?}");
    }

    #[test]
    fn loops_that_reverse_the_swept_area_do_not_flip_the_sign() {
        // a circle traversed counter-clockwise about +z with fast clockwise epicycles whose own
        // swept area (15 × π 0.3²) outweighs the circle's (π): the raw area points down
        let pts: Vec<Vector3<f64>> = (0..240)
            .map(|i| {
                let t = i as f64 / 240.0 * std::f64::consts::TAU;
                Vector3::new(
                    t.cos() + 0.3 * (15.0 * t).cos(),
                    t.sin() - 0.3 * (15.0 * t).sin(),
                    4.0,
                )
            })
            .collect();
        let c = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        let raw: Vector3<f64> = pts.windows(2).map(|w| (w[0] - c).cross(&(w[1] - c))).sum();
        assert!(raw.z < 0.0);
        let est = pca_normal(&pts, Shape::Circle.class_id(), 30.0).unwrap();
        assert!((Vector3::from(est) - Vector3::z()).norm() < 1e-6, "{est:?}");
    }

    #[test]
    fn planned_kinemes_get_their_own_normal() {
        use crate::kineme::KinemeSpec;
        use nalgebra::Point3;
        for shape in Shape::ALL {
            if !shape.traversal_fixes_normal_sign() {
                continue;
            }
            for n in [Vector3::z(), -Vector3::y(), Vector3::new(0.6, 0.0, -0.8)] {
                let spec =
                    KinemeSpec::new(shape, 0.6, n, 0.4, 8.0, Point3::new(0.3, 0.1, 4.0)).unwrap();
                let traj = crate::traj::plan_kineme(&spec).unwrap();
                let pts: Vec<Vector3<f64>> =
                    (0..240).map(|i| traj.eval(i as f64 / 30.0, 0)).collect();
                let est = Vector3::from(pca_normal(&pts, shape.class_id(), 30.0).unwrap());
                assert!(est.dot(&spec.normal()) > 0.99, "{shape} {n:?}: {est:?}");
            }
        }
    }
}
