//! The PCA normal baseline of the paper: the eigenvector of the smallest eigenvalue of the
//! positions' covariance is the normal of the motion plane.
//!
//! PCA fixes the plane, not the sign. To compare with signed labels, the sign is taken from the
//! traversal, as the labels' right-hand rule is: the normal is flipped to agree with the signed
//! area vector `Σ (p_i − c) × (p_{i+1} − c)`. For the lemniscate and the Lissajous figure, whose
//! traversal fixes no sign, it follows the labels' rule instead: it points into the camera's
//! half-space (`n · centre ≤ 0`). The baseline is computed on the whole window, and on the
//! communicative part only (the true segmentation's kineme poses), as in the paper.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use crate::kineme::Shape;

/// The PCA normal of `positions` (observer frame), signed as the module docs say for `class`;
/// `None` for fewer than 3 points or a degenerate spread.
pub fn pca_normal(positions: &[Vector3<f64>], class: u8) -> Option<[f64; 3]> {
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
        let area: Vector3<f64> = positions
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
        let est = pca_normal(&pts, Shape::Circle.class_id()).unwrap();
        assert!((Vector3::from(est) - n).norm() < 1e-9, "{est:?}");
        let rev: Vec<_> = pts.iter().rev().copied().collect();
        let est = pca_normal(&rev, Shape::Circle.class_id()).unwrap();
        assert!((Vector3::from(est) + n).norm() < 1e-9, "{est:?}");
    }
}
