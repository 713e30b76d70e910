//! A kineme's size from the poses the model segmented, instead of the model's size head.
//!
//! The codebook's levels are 0.15 m apart. The shipped model's size head errs by about 0.06 m
//! (MAE, operating domain), which put a quarter to a third of a recorded demo's kinemes on the
//! wrong level (tools/train/demo_eval.py). The segment's own geometry is much tighter:
//!
//! 1. smooth the positions with a moving average over [`SMOOTH_S`]: the estimator's white noise
//!    (σ up to about 0.1 m along the line of sight at 6 m) would otherwise inflate the extent;
//! 2. project them on their PCA plane, which drops the out-of-plane noise;
//! 3. take the diameter, the largest distance between two projected points;
//! 4. divide by the diameter of the shape's own plan at size 1 m, flown in the segment's duration
//!    and put through steps 1 to 3. A spec's size and its flown path's diameter differ by a factor
//!    of the shape (a square's path is √2 its size), and smoothing rounds the corners: both cancel
//!    in the ratio. The plan's geometry does not depend on its duration; only the smoothing does.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

use crate::kineme::{KinemeSpec, Shape};
use crate::traj::plan_kineme;

/// Moving-average length (s).
pub const SMOOTH_S: f64 = 0.5;

/// The size (m) of a kineme of `class` whose segmented positions, sampled at `rate_hz`, are
/// `positions`; `None` for class 0, too few points, or a flat spread.
pub fn segment_size(positions: &[Vector3<f64>], class: u8, rate_hz: f64) -> Option<f64> {
    let shape = Shape::from_class_id(class)?;
    let k = ((SMOOTH_S * rate_hz).round() as usize).max(1);
    let measured = smoothed_diameter(positions, k)?;
    let reference = reference_diameter(shape, positions.len(), rate_hz, k)?;
    Some(measured / reference)
}

/// Diameter of the moving average (`k` samples) of `points` in their PCA plane.
fn smoothed_diameter(points: &[Vector3<f64>], k: usize) -> Option<f64> {
    if points.len() < k + 2 {
        return None;
    }
    let smooth: Vec<Vector3<f64>> = points
        .windows(k)
        .map(|w| w.iter().sum::<Vector3<f64>>() / k as f64)
        .collect();
    let c = smooth.iter().sum::<Vector3<f64>>() / smooth.len() as f64;
    let mut cov = Matrix3::zeros();
    for p in &smooth {
        cov += (p - c) * (p - c).transpose();
    }
    if !cov.iter().all(|v| v.is_finite()) || cov.trace() <= 0.0 {
        return None;
    }
    let eig = SymmetricEigen::new(cov);
    let normal = eig.eigenvalues.imin();
    let mut axes = (0..3).filter(|&i| i != normal).map(|i| eig.eigenvectors.column(i));
    let (u, v) = (axes.next()?.into_owned(), axes.next()?.into_owned());
    let plane: Vec<(f64, f64)> = smooth
        .iter()
        .map(|p| ((p - c).dot(&u), (p - c).dot(&v)))
        .collect();
    let mut d2: f64 = 0.0;
    for (i, a) in plane.iter().enumerate() {
        for b in &plane[i + 1..] {
            d2 = d2.max((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2));
        }
    }
    (d2 > 0.0).then(|| d2.sqrt())
}

/// [`smoothed_diameter`] of `shape`'s noiseless plan at size 1 m, `samples` long.
fn reference_diameter(shape: Shape, samples: usize, rate_hz: f64, k: usize) -> Option<f64> {
    let duration = samples as f64 / rate_hz;
    let spec = KinemeSpec::new(
        shape,
        1.0,
        Vector3::z(),
        0.0,
        duration,
        Point3::new(0.0, 0.0, 5.0),
    )
    .ok()?;
    let traj = plan_kineme(&spec).ok()?;
    let path: Vec<Vector3<f64>> = (0..samples)
        .map(|i| traj.eval(i as f64 / rate_hz, 0))
        .collect();
    smoothed_diameter(&path, k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// A kineme as the estimator sees it: planned, tilted, `depth` metres away, noisy.
    fn observed(shape: Shape, size: f64, depth: f64, sigma: f64, seed: u64) -> Vec<Vector3<f64>> {
        let spec = KinemeSpec::new(
            shape,
            size,
            Vector3::new(0.3, -0.4, 0.8).normalize(),
            0.7,
            8.0,
            Point3::new(0.5, -0.2, depth),
        )
        .unwrap();
        let traj = plan_kineme(&spec).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma).unwrap();
        (0..240)
            .map(|i| {
                traj.eval(i as f64 / 30.0, 0)
                    + Vector3::from_fn(|_, _| noise.sample(&mut rng))
            })
            .collect()
    }

    #[test]
    fn every_shape_measures_its_own_size() {
        for class in 1..=9u8 {
            let shape = Shape::from_class_id(class).unwrap();
            for size in [0.45, 0.9] {
                let s = segment_size(&observed(shape, size, 4.0, 0.0, 1), class, 30.0).unwrap();
                assert!((s - size).abs() < 1e-6, "{shape}: {s} for {size}");
            }
        }
    }

    #[test]
    fn noise_at_six_metres_keeps_the_level() {
        // σ 0.05 m per axis per frame, about the estimator's mean at 6 m; the codebook's levels are
        // 0.075 m from the midpoints.
        for class in 1..=9u8 {
            let shape = Shape::from_class_id(class).unwrap();
            for seed in 0..3 {
                let s = segment_size(&observed(shape, 0.6, 6.0, 0.05, seed), class, 30.0).unwrap();
                assert!((s - 0.6).abs() < 0.05, "{shape} seed {seed}: {s}");
            }
        }
    }

    #[test]
    fn too_little_is_nothing() {
        let pts = vec![Vector3::new(0.0, 0.0, 3.0); 5];
        assert_eq!(segment_size(&pts, 1, 30.0), None);
        assert_eq!(segment_size(&observed(Shape::Circle, 0.5, 3.0, 0.0, 0), 0, 30.0), None);
    }
}
