//! Labels of a window, and the rules behind them.
//!
//! - `class`: the kineme's class id; 0 for a non-communicative sample. The window offset of a
//!   kineme sample is drawn so that at least `max(2 samples, min_completeness · T·F)` of the kineme
//!   lies in the window, so a kineme window always carries its kineme's class, and a class-0 window
//!   holds no kineme sample at all (`seg` is all 0).
//! - `seg[i]`: the kineme's class id for the window samples inside the kineme, i.e. at times
//!   `t ∈ [t_start, t_start + T)` on the sample grid, 0 for random walk and hover.
//! - `completeness` Φ_r = (number of samples with `seg == class`) / (T·F), the paper's definition;
//!   T and the window offset lie on the sample grid, so T·F is a whole number and Φ_r ∈ (0, 1]
//!   exactly. 0 for class 0.
//! - `size`: the planned kineme's size (largest distance between two points of the path) [m],
//!   before controller noise; 0 for class 0.
//! - `normal`: unit normal of the kineme's plane, observer frame, right-hand rule of the
//!   traversal. The lemniscate and the Lissajous figure have no traversal sense (see
//!   `kineme::shapes`): for them the normal is drawn, then flipped if needed so that it points into
//!   the camera's half-space (`normal · centre ≤ 0`), so the label is a function of the observable
//!   path and the model is not asked to learn a coin flip. Zero for class 0.
//! - `snr`: the paper's SNR, size of the perfect kineme over size of the observed one, both
//!   measured on the kineme samples in the window: the diameter of the true (flown) positions over
//!   the diameter of the observed ones. NaN for class 0 (no kineme: no value).
//! - `t_exec_s`: the kineme's duration T [s] (so Φ_r can be checked from `seg`); 0 for class 0.

use nalgebra::Vector3;

use crate::kineme::Shape;

/// Largest distance between two points, exact, O(n²) on coordinate arrays (vectorises well; n ≤
/// a few hundred).
pub fn diameter(points: &[Vector3<f64>]) -> f64 {
    let xs: Vec<f64> = points.iter().map(|p| p.x).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.y).collect();
    let zs: Vec<f64> = points.iter().map(|p| p.z).collect();
    let mut best = 0.0f64;
    for i in 0..points.len() {
        let (x, y, z) = (xs[i], ys[i], zs[i]);
        let mut row = 0.0f64;
        for j in i + 1..points.len() {
            let dx = xs[j] - x;
            let dy = ys[j] - y;
            let dz = zs[j] - z;
            row = row.max(dx * dx + dy * dy + dz * dz);
        }
        best = best.max(row);
    }
    best.sqrt()
}

/// The paper's SNR: diameter of the true kineme samples over that of the observed ones.
pub fn snr(truth: &[Vector3<f64>], observed: &[Vector3<f64>]) -> f64 {
    let obs = diameter(observed);
    if obs > 0.0 {
        diameter(truth) / obs
    } else {
        0.0
    }
}

/// The canonical label normal: for shapes whose traversal does not fix the sign, flipped into the
/// camera's half-space (`n · centre ≤ 0`); others keep the right-hand-rule sign.
pub fn canonical_normal(shape: Shape, normal: Vector3<f64>, centre: Vector3<f64>) -> Vector3<f64> {
    if !shape.traversal_fixes_normal_sign() && normal.dot(&centre) > 0.0 {
        -normal
    } else {
        normal
    }
}

/// Completeness Φ_r from the segmentation labels: kineme samples over T·F.
pub fn completeness(seg: &[u8], class: u8, kineme_samples: usize) -> f64 {
    if class == 0 || kineme_samples == 0 {
        return 0.0;
    }
    seg.iter().filter(|&&s| s == class).count() as f64 / kineme_samples as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diameter_of_a_square() {
        let pts = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(1.0, 1.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
        ];
        assert!((diameter(&pts) - 2f64.sqrt()).abs() < 1e-15);
        assert_eq!(diameter(&pts[..1]), 0.0);
    }

    #[test]
    fn sign_free_shapes_face_the_camera() {
        let c = Vector3::new(0.0, 0.0, 3.0);
        let n = Vector3::new(0.0, 0.6, 0.8);
        assert_eq!(canonical_normal(Shape::Lemniscate, n, c), -n);
        assert_eq!(canonical_normal(Shape::Lissajous, -n, c), -n);
        assert_eq!(canonical_normal(Shape::Circle, n, c), n);
    }
}
