//! A kineme's size from the poses the model segmented, instead of the model's size head.
//!
//! The codebook's levels are 0.15 m apart. The shipped model's size head errs by about 0.06 m
//! (MAE, operating domain), which put a quarter to a third of a recorded demo's kinemes on the
//! wrong level (tools/train/demo_eval.py). The segment's own geometry is tighter: the shape's
//! plan at 1 m is fitted to the segment's positions by least squares, over a scale, a rotation
//! and an offset (Umeyama's similarity fit), at the timing that fits best (the kineme's start
//! up to [`MAX_OFFSET_S`] off the segment's, its duration a share of the segment's among
//! [`DURATION_SHARES`]), once more without the [`TRIM`] worst-fitting poses (the estimator's
//! outliers); the scale is the size.
//!
//! Until session 21 the size was the path's width (the widest spread, over 90 directions in
//! its PCA plane, between the 2nd and 98th percentiles of the smoothed positions) over the
//! plan's. A width is a maximum, so anything that moves the vehicle off its path widens it: a
//! transmitter that strays as PX4 v1.16 SIH did (0.085 m, correlated over 1 s) read 0.03-0.17 m
//! large on average (every shape, 0.45-0.9 m, eight draws each: 171 of 288 a level off), where
//! the fit reads -0.03 to +0.04 m (65 of 288). The fit averages what is zero-mean; the width
//! keeps its extremes. The reference is still the plan, not a vehicle's flight of it: a
//! transmitter whose autopilot flies kinemes larger or smaller than planned sizes them for it
//! ([`crate::flight::sizing`]), measuring its response the same way.

use nalgebra::{Matrix3, Point3, Vector3};

use crate::kineme::{KinemeSpec, Shape};
use crate::traj::plan_kineme;

/// Durations of the kineme tried, as shares of the segment's: the segmentation's ends are a
/// few tenths of a second off, more so for a kineme flown late.
pub const DURATION_SHARES: [f64; 9] = [0.84, 0.88, 0.92, 0.96, 1.0, 1.04, 1.08, 1.12, 1.16];
/// The kineme's start is tried up to this far either side of the segment's (s).
pub const MAX_OFFSET_S: f64 = 0.5;
/// Share of the poses, those fitting worst, left out of the final fit.
pub const TRIM: f64 = 0.05;
/// The plan is tabulated this many times faster than the poses come, for the fits' look-ups.
const TABLE_OVERSAMPLING: usize = 4;

/// The size (m) of a kineme of `class` whose segmented positions, sampled at `rate_hz`, are
/// `positions` less `pad` on each side: poses just outside the segment, which the protocol's
/// hovers hold still at the kineme's ends; `None` for class 0, too few points, or no fit. The
/// pad keeps the ends of the path in: the segmentation often gives the kineme's slow last few
/// tenths of a second to the hover, which cut the spiral's outer turn, whose end is its widest
/// point.
pub fn segment_size(
    positions: &[Vector3<f64>],
    pad: usize,
    class: u8,
    rate_hz: f64,
) -> Option<f64> {
    let shape = Shape::from_class_id(class)?;
    let core = positions.len().checked_sub(2 * pad)?;
    if core < 10 {
        return None;
    }
    let plan = Tabulated::new(shape, core as f64 / rate_hz, rate_hz)?;
    let template = |share: f64, offset: i64| -> Vec<Vector3<f64>> {
        (0..positions.len() as i64)
            .map(|i| plan.at(((i - pad as i64 - offset) as f64 / rate_hz) / share))
            .collect()
    };
    // coarse: every share, every second sample of offset; then the neighbours of the best
    let max_offset = (MAX_OFFSET_S * rate_hz).round() as i64;
    let all = vec![1.0; positions.len()];
    let score = |share: f64, offset: i64| similarity(&template(share, offset), positions, &all);
    let consider = |best: &mut Option<(Similarity, f64, i64)>, share: f64, offset: i64| {
        if let Some(f) = score(share, offset) {
            if best.as_ref().is_none_or(|(b, ..)| f.residual < b.residual) {
                *best = Some((f, share, offset));
            }
        }
    };
    let mut best = None;
    for share in DURATION_SHARES {
        for offset in (-max_offset..=max_offset).step_by(2) {
            consider(&mut best, share, offset);
        }
    }
    let (share, offset) = best.as_ref().map(|(_, s, o)| (*s, *o))?;
    let step = DURATION_SHARES[1] - DURATION_SHARES[0];
    for ds in [-0.5 * step, 0.0, 0.5 * step] {
        for d_off in -1..=1 {
            consider(&mut best, share + ds, offset + d_off);
        }
    }
    let (fit, share, offset) = best?;
    // once more without the poses that fit worst
    let t = template(share, offset);
    let mut residuals: Vec<(f64, usize)> = t
        .iter()
        .zip(positions)
        .enumerate()
        .map(|(i, (a, b))| ((fit.apply(a) - b).norm(), i))
        .collect();
    residuals.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut weights = all;
    for (_, i) in residuals
        .iter()
        .take((TRIM * positions.len() as f64) as usize)
    {
        weights[*i] = 0.0;
    }
    similarity(&t, positions, &weights).map(|f| f.scale)
}

/// The plan of a shape at 1 m, tabulated for fast look-ups at any time.
struct Tabulated {
    points: Vec<Vector3<f64>>,
    rate_hz: f64,
}

impl Tabulated {
    fn new(shape: Shape, duration_s: f64, rate_hz: f64) -> Option<Self> {
        let spec =
            KinemeSpec::new(shape, 1.0, Vector3::z(), 0.0, duration_s, Point3::origin()).ok()?;
        let traj = plan_kineme(&spec).ok()?;
        let rate_hz = rate_hz * TABLE_OVERSAMPLING as f64;
        let n = (traj.duration() * rate_hz).ceil() as usize + 1;
        let points = (0..n)
            .map(|k| traj.eval((k as f64 / rate_hz).min(traj.duration()), 0))
            .collect();
        Some(Self { points, rate_hz })
    }

    /// The plan `t_s` after its start, held at its ends.
    fn at(&self, t_s: f64) -> Vector3<f64> {
        let x = (t_s * self.rate_hz).clamp(0.0, (self.points.len() - 1) as f64);
        let k = (x.floor() as usize).min(self.points.len() - 2);
        self.points[k].lerp(&self.points[k + 1], x - k as f64)
    }
}

/// `scale * rotation * (x - from) + to`.
struct Similarity {
    scale: f64,
    rotation: Matrix3<f64>,
    from: Vector3<f64>,
    to: Vector3<f64>,
    /// Weighted sum of squared residuals.
    residual: f64,
}

impl Similarity {
    fn apply(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * (x - self.from)) + self.to
    }
}

/// The weighted least-squares similarity (proper rotation) taking `a` onto `b`; `None` when
/// `a` does not span a plane.
fn similarity(a: &[Vector3<f64>], b: &[Vector3<f64>], w: &[f64]) -> Option<Similarity> {
    let total: f64 = w.iter().sum();
    let mean =
        |p: &[Vector3<f64>]| p.iter().zip(w).map(|(x, wi)| x * *wi).sum::<Vector3<f64>>() / total;
    let (ca, cb) = (mean(a), mean(b));
    let (mut h, mut aa, mut bb) = (Matrix3::zeros(), 0.0, 0.0);
    for ((x, y), wi) in a.iter().zip(b).zip(w) {
        let (x, y) = (x - ca, y - cb);
        h += *wi * y * x.transpose();
        aa += *wi * x.norm_squared();
        bb += *wi * y.norm_squared();
    }
    if !(aa > 1e-12) || !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let d = (u * v_t).determinant().signum();
    let rotation = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
    let sv = svd.singular_values;
    let trace = sv[0] + sv[1] + d * sv[2];
    Some(Similarity {
        scale: trace / aa,
        rotation,
        from: ca,
        to: cb,
        residual: bb - trace * trace / aa,
    })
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

    /// A transmitter that strays as PX4 v1.16 SIH did (0.085 m per axis, correlated over 1 s)
    /// moves off its path both ways: the fit keeps the size within half a level on average,
    /// where the width read 0.03-0.17 m large (module docs).
    #[test]
    fn a_straying_transmitter_keeps_its_size_on_average() {
        let unit = Normal::new(0.0, 1.0).unwrap();
        let mut worst: f64 = 0.0;
        for class in 1..=9u8 {
            let shape = Shape::from_class_id(class).unwrap();
            let mut bias = 0.0;
            for seed in 0..8u64 {
                let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
                let a = (1.0 / 30.0) / 1.0_f64;
                let mut off = Vector3::zeros();
                let pts: Vec<Vector3<f64>> = observed(shape, 0.6, 4.0, 0.0, seed)
                    .into_iter()
                    .map(|p| {
                        let kick = Vector3::from_fn(|_, _| unit.sample(&mut rng));
                        off = off * (1.0 - a) + kick * 0.085 * (2.0 * a).sqrt();
                        p + off
                    })
                    .collect();
                bias += segment_size(&pts, 0, class, 30.0).unwrap() - 0.6;
            }
            worst = worst.max((bias / 8.0).abs());
        }
        // the fit reads +0.01 to +0.06 m here (its freedom fits some of the stray), the width
        // read the circle 0.17 m large: more than a level (0.075 m to the boundary)
        assert!(worst < 0.07, "a shape reads {worst:.3} m off on average");
    }

    #[test]
    fn a_kineme_flown_late_and_slow_is_read_at_its_size() {
        // the segment holds the kineme 0.3 s late and 10 % slower than its own length says
        let spec =
            KinemeSpec::new(Shape::Star, 0.75, Vector3::z(), 0.3, 8.8, Point3::origin()).unwrap();
        let traj = plan_kineme(&spec).unwrap();
        let pts: Vec<Vector3<f64>> = (0..260)
            .map(|i| traj.eval((i as f64 / 30.0 - 0.3).clamp(0.0, 8.8), 0))
            .collect();
        let s = segment_size(&pts, 10, Shape::Star.class_id(), 30.0).unwrap();
        assert!((s - 0.75).abs() < 0.01, "{s}");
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
