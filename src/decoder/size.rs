//! A kineme's size from the poses the model segmented, instead of the model's size head.
//!
//! The codebook's levels are 0.15 m apart. The shipped model's size head errs by about 0.06 m
//! (MAE, operating domain), which put a quarter to a third of a recorded demo's kinemes on the
//! wrong level (tools/train/demo_eval.py). The segment's own geometry is much tighter:
//!
//! 1. smooth the positions with a moving average over [`SMOOTH_S`]: the estimator's white noise
//!    (σ up to about 0.1 m along the line of sight at 6 m) would otherwise inflate the extent;
//! 2. project them on their PCA plane, which drops the out-of-plane noise;
//! 3. take the width: over 90 directions in the plane, the largest spread between the 2nd and
//!    98th percentiles of the projected points. The largest distance between two points, tried
//!    first, lets the noise's tails and the estimator's outliers decide: replayed on a recorded
//!    50-message demo, exact readings within 6 m went from 238 to 246 of 250 with the width;
//! 4. divide by the width of the shape's plan at size 1 m, in the segment's duration, put through
//!    steps 1 to 3. A spec's size and its path's width differ by a factor of the shape (a
//!    square's path is √2 its size), and smoothing rounds the corners: both cancel in the ratio.
//!
//! The reference is the plan itself, not a vehicle's flight of it: the size a receiver reads is
//! the size that was flown, and a transmitter whose autopilot flies kinemes larger or smaller
//! than planned sizes them for it ([`crate::flight::sizing`]). The reference was once the plan
//! flown by PX4's default gains; that vehicle flies sharp shapes up to 14 % wider than their
//! plans (the Lissajous figure), so a kineme flown as planned read up to 12 % small, a level
//! low at 0.9 m (the `--ideal-vehicle` camera demo: 80 of 150 exact, nearly every miss a level
//! low).

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

use crate::kineme::{KinemeSpec, Shape};
use crate::traj::plan_kineme;

/// Directions (over half a turn) whose widths are compared.
const WIDTH_DIRECTIONS: usize = 90;
/// Share of the points left out at each end of a width.
const WIDTH_QUANTILE: f64 = 0.02;

/// Moving-average length (s).
pub const SMOOTH_S: f64 = 0.5;

/// The size (m) of a kineme of `class` whose segmented positions, sampled at `rate_hz`, are
/// `positions` less `pad` on each side: poses just outside the segment, which the protocol's
/// hovers hold still at the kineme's ends; `None` for class 0, too few points, or a flat
/// spread. The pad keeps the ends of the path in: the segmentation often gives the kineme's
/// slow last few tenths of a second to the hover, which cut the spiral's outer turn, whose end
/// is its widest point.
pub fn segment_size(
    positions: &[Vector3<f64>],
    pad: usize,
    class: u8,
    rate_hz: f64,
) -> Option<f64> {
    let shape = Shape::from_class_id(class)?;
    let measured = path_width(positions, rate_hz)?;
    let reference = reference_width(shape, positions.len().checked_sub(2 * pad)?, pad, rate_hz)?;
    Some(measured / reference)
}

/// The width of a path sampled at `rate_hz` as the receiver measures it (steps 1 to 3 of the
/// module docs): what a transmitter compares its flight of a kineme with its plan by.
pub fn path_width(positions: &[Vector3<f64>], rate_hz: f64) -> Option<f64> {
    smoothed_width(positions, ((SMOOTH_S * rate_hz).round() as usize).max(1))
}

/// Width of the moving average (`k` samples) of `points` in their PCA plane.
fn smoothed_width(points: &[Vector3<f64>], k: usize) -> Option<f64> {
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
    let mut axes = (0..3)
        .filter(|&i| i != normal)
        .map(|i| eig.eigenvectors.column(i));
    let (u, v) = (axes.next()?.into_owned(), axes.next()?.into_owned());
    let plane: Vec<(f64, f64)> = smooth
        .iter()
        .map(|p| ((p - c).dot(&u), (p - c).dot(&v)))
        .collect();
    // The widest of WIDTH_DIRECTIONS directions, each between two quantiles: the extreme points
    // are where the estimator's outliers and the noise's tails land.
    let mut widest: f64 = 0.0;
    let mut proj = Vec::with_capacity(plane.len());
    for k in 0..WIDTH_DIRECTIONS {
        let (s, co) = (std::f64::consts::PI * k as f64 / WIDTH_DIRECTIONS as f64).sin_cos();
        proj.clear();
        proj.extend(plane.iter().map(|(x, y)| x * co + y * s));
        proj.sort_by(f64::total_cmp);
        let at = |q: f64| proj[((proj.len() - 1) as f64 * q).round() as usize];
        widest = widest.max(at(1.0 - WIDTH_QUANTILE) - at(WIDTH_QUANTILE));
    }
    (widest > 0.0).then_some(widest)
}

/// [`path_width`] of `shape`'s plan at size 1 m, `samples` long at `rate_hz`, held still for
/// `pad` samples before and after.
fn reference_width(shape: Shape, samples: usize, pad: usize, rate_hz: f64) -> Option<f64> {
    let duration = samples as f64 / rate_hz;
    let spec = KinemeSpec::new(shape, 1.0, Vector3::z(), 0.0, duration, Point3::origin()).ok()?;
    let traj = plan_kineme(&spec).ok()?;
    let path = sample(&traj, samples, rate_hz);
    let (first, last) = (*path.first()?, *path.last()?);
    let padded: Vec<Vector3<f64>> = std::iter::repeat_n(first, pad)
        .chain(path)
        .chain(std::iter::repeat_n(last, pad))
        .collect();
    path_width(&padded, rate_hz)
}

/// `samples` positions of `traj` at `rate_hz` from its start (its end held after it).
pub fn sample(
    traj: &crate::traj::PiecewisePoly,
    samples: usize,
    rate_hz: f64,
) -> Vec<Vector3<f64>> {
    (0..samples)
        .map(|i| traj.eval((i as f64 / rate_hz).min(traj.duration()), 0))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// A kineme as the estimator sees it: flown as planned, tilted, `depth` metres away, noisy.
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
        sample(&traj, 240, 30.0)
            .into_iter()
            .map(|p| p + Vector3::from_fn(|_, _| noise.sample(&mut rng)))
            .collect()
    }

    #[test]
    fn every_shape_measures_its_own_size() {
        for class in 1..=9u8 {
            let shape = Shape::from_class_id(class).unwrap();
            for size in [0.45, 0.9] {
                // the tilt, the centre and the in-plane angle are what differ from the reference
                let s = segment_size(&observed(shape, size, 4.0, 0.0, 1), 0, class, 30.0).unwrap();
                assert!((s - size).abs() < 0.01 * size, "{shape}: {s} for {size}");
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
                let s =
                    segment_size(&observed(shape, 0.6, 6.0, 0.05, seed), 0, class, 30.0).unwrap();
                assert!((s - 0.6).abs() < 0.05, "{shape} seed {seed}: {s}");
            }
        }
    }

    #[test]
    fn too_little_is_nothing() {
        let pts = vec![Vector3::new(0.0, 0.0, 3.0); 5];
        assert_eq!(segment_size(&pts, 0, 1, 30.0), None);
        assert_eq!(
            segment_size(&observed(Shape::Circle, 0.5, 3.0, 0.0, 0), 0, 0, 30.0),
            None
        );
    }
}
