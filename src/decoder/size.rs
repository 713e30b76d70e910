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
//! 4. divide by the width of the shape's plan at size 1 m, in the segment's duration, flown by
//!    the reference vehicle ([`crate::sim::dynamics`] with PX4's default gains, fed 20 Hz
//!    setpoints as the streamer sends them) and put through steps 1 to 3. A spec's size and its
//!    path's width differ by a factor of the shape (a square's path is √2 its size); the
//!    vehicle swings wide where the path turns fast (about +10 % for the star, the Lissajous
//!    figure and the rose against their plans, in a recorded demo); smoothing rounds the corners.
//!    All three cancel in the ratio.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

use crate::flight::stream::PERIOD;
use crate::kineme::{KinemeSpec, Shape};
use crate::sim::dynamics::{Quad, Target, VehicleModel};
use crate::traj::plan_kineme;

/// Directions (over half a turn) whose widths are compared.
const WIDTH_DIRECTIONS: usize = 90;
/// Share of the points left out at each end of a width.
const WIDTH_QUANTILE: f64 = 0.02;

/// Physics steps per setpoint of the reference flight.
const STEPS_PER_SETPOINT: usize = 5;

/// Moving-average length (s).
pub const SMOOTH_S: f64 = 0.5;

/// The size (m) of a kineme of `class` whose segmented positions, sampled at `rate_hz`, are
/// `positions`; `None` for class 0, too few points, or a flat spread.
pub fn segment_size(positions: &[Vector3<f64>], class: u8, rate_hz: f64) -> Option<f64> {
    let shape = Shape::from_class_id(class)?;
    let k = ((SMOOTH_S * rate_hz).round() as usize).max(1);
    let measured = smoothed_width(positions, k)?;
    let reference = reference_width(shape, positions.len(), rate_hz, k)?;
    Some(measured / reference)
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

/// [`smoothed_width`] of `shape`'s plan at size 1 m, `samples` long, as the reference vehicle
/// flies it.
fn reference_width(shape: Shape, samples: usize, rate_hz: f64, k: usize) -> Option<f64> {
    let duration = samples as f64 / rate_hz;
    // A level plane: the flight stays clear of the vertical limits, which a 1 m kineme in a
    // segment's time never reaches in any plane.
    let spec = KinemeSpec::new(
        shape,
        1.0,
        Vector3::z(),
        0.0,
        duration,
        Point3::new(0.0, 0.0, -5.0),
    )
    .ok()?;
    let traj = plan_kineme(&spec).ok()?;
    let path = fly(&traj, samples, rate_hz);
    smoothed_width(&path, k)
}

/// Positions of the reference vehicle flying `traj` (NED) from rest at its start, `samples` of
/// them at `rate_hz`.
fn fly(traj: &crate::traj::PiecewisePoly, samples: usize, rate_hz: f64) -> Vec<Vector3<f64>> {
    let model = VehicleModel::default();
    let period = PERIOD.as_secs_f64();
    let dt = period / STEPS_PER_SETPOINT as f64;
    let mut quad = Quad::new(100.0);
    quad.p = Point3::from(traj.eval(0.0, 0));
    quad.on_ground = false;
    let mut path = Vec::with_capacity(samples);
    let mut t = 0.0_f64;
    while path.len() < samples {
        let ts = t.min(traj.duration());
        let target = Target {
            position: Some(Point3::from(traj.eval(ts, 0))),
            velocity: traj.eval(ts, 1),
            acceleration: traj.eval(ts, 2),
            ..Target::default()
        };
        for _ in 0..STEPS_PER_SETPOINT {
            quad.step(&model, &target, dt, true, Vector3::zeros());
            t += dt;
            while path.len() < samples && path.len() as f64 / rate_hz <= t {
                path.push(quad.p.coords);
            }
        }
    }
    path
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// A kineme as the estimator sees it: planned, tilted, `depth` metres away, flown by the
    /// reference vehicle, noisy.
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
        fly(&traj, 240, 30.0)
            .into_iter()
            .map(|p| p + Vector3::from_fn(|_, _| noise.sample(&mut rng)))
            .collect()
    }

    #[test]
    fn every_shape_measures_its_own_size() {
        for class in 1..=9u8 {
            let shape = Shape::from_class_id(class).unwrap();
            for size in [0.45, 0.9] {
                // the tilt is the only difference from the reference: the vehicle responds a
                // little differently in vertical planes (its vertical limits), within 3 %
                let s = segment_size(&observed(shape, size, 4.0, 0.0, 1), class, 30.0).unwrap();
                assert!((s - size).abs() < 0.03 * size, "{shape}: {s} for {size}");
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
    fn the_vehicle_swings_wide_of_sharp_plans() {
        // why the reference is flown: the star's flight is wider than its plan
        let spec =
            KinemeSpec::new(Shape::Star, 0.6, Vector3::z(), 0.0, 8.0, Point3::origin()).unwrap();
        let traj = plan_kineme(&spec).unwrap();
        let planned: Vec<Vector3<f64>> = (0..240).map(|i| traj.eval(i as f64 / 30.0, 0)).collect();
        let (p, f) = (
            smoothed_width(&planned, 15).unwrap(),
            smoothed_width(&fly(&traj, 240, 30.0), 15).unwrap(),
        );
        assert!(f > 1.03 * p, "flown {f} planned {p}");
    }

    #[test]
    fn too_little_is_nothing() {
        let pts = vec![Vector3::new(0.0, 0.0, 3.0); 5];
        assert_eq!(segment_size(&pts, 1, 30.0), None);
        assert_eq!(
            segment_size(&observed(Shape::Circle, 0.5, 3.0, 0.0, 0), 0, 30.0),
            None
        );
    }
}
