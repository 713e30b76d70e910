//! Time allocation: how a kineme's duration is split over its segments.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use super::feasibility::{check_one, Limit, VehicleLimits};
use super::minsnap::{self, MinSnapError};
use super::poly::PiecewisePoly;

/// How segment times are chosen for a fixed total duration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Allocation {
    /// Proportional to the distance between waypoints (the paper's).
    #[default]
    Proportional,
    /// Proportional to distance^α, with α chosen to minimise the peak body rate.
    MinBodyRate,
}

/// Segment times ∝ |w_{i+1} − w_i|^α, summing to `total`. α = 1 is the paper's allocation; α < 1
/// gives short segments (tight turns of a sampled curve) relatively more time.
pub fn power_times(waypoints: &[Point3<f64>], total: f64, alpha: f64) -> Vec<f64> {
    let weights: Vec<f64> = waypoints
        .windows(2)
        .map(|w| (w[1] - w[0]).norm().max(1e-9).powf(alpha))
        .collect();
    let sum: f64 = weights.iter().sum();
    weights.iter().map(|w| total * w / sum).collect()
}

/// Solves the min-snap trajectory with the given allocation. `MinBodyRate` runs a golden-section
/// search over α ∈ [0.25, 1] on the certified peak body rate (unimodal in practice; the paper's α = 1
/// is kept when nothing beats it, so it is never worse).
pub fn solve_allocated(
    waypoints: &[Point3<f64>],
    total: f64,
    allocation: Allocation,
    limits: &VehicleLimits,
    gravity: Vector3<f64>,
) -> Result<PiecewisePoly, MinSnapError> {
    let solve = |alpha: f64| minsnap::solve(waypoints, &power_times(waypoints, total, alpha));
    let proportional = solve(1.0)?;
    if allocation == Allocation::Proportional {
        return Ok(proportional);
    }
    let rate = |traj: &PiecewisePoly| check_one(traj, limits, gravity, Limit::BodyRate).certified;
    let cost = |alpha: f64| solve(alpha).map(|t| rate(&t)).unwrap_or(f64::INFINITY);
    let phi = 0.5 * (5f64.sqrt() - 1.0);
    let (mut lo, mut hi) = (0.25, 1.0);
    let (mut x1, mut x2) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
    let (mut f1, mut f2) = (cost(x1), cost(x2));
    for _ in 0..14 {
        if f1 < f2 {
            hi = x2;
            (x2, f2) = (x1, f1);
            x1 = hi - phi * (hi - lo);
            f1 = cost(x1);
        } else {
            lo = x1;
            (x1, f1) = (x2, f2);
            x2 = lo + phi * (hi - lo);
            f2 = cost(x2);
        }
    }
    let (alpha, best) = if f1 < f2 { (x1, f1) } else { (x2, f2) };
    if best < rate(&proportional) {
        solve(alpha)
    } else {
        Ok(proportional)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kineme::{KinemeSpec, Shape};
    use crate::traj::feasibility::gravity_ned;

    #[test]
    fn alpha_one_is_proportional() {
        let spec =
            KinemeSpec::new(Shape::Heart, 0.6, Vector3::y(), 0.0, 6.0, Point3::origin()).unwrap();
        let w = spec.waypoints();
        let a = power_times(&w, 6.0, 1.0);
        let b = minsnap::proportional_times(&w, 6.0);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-9);
        }
    }

    #[test]
    fn better_allocation_never_raises_peak_body_rate_and_keeps_duration() {
        let limits = VehicleLimits::default_quad();
        for shape in [Shape::Circle, Shape::Star, Shape::Heart] {
            let spec =
                KinemeSpec::new(shape, 0.8, Vector3::y(), 0.0, 6.0, Point3::origin()).unwrap();
            let w = spec.waypoints();
            let g = gravity_ned();
            let base = solve_allocated(&w, 6.0, Allocation::Proportional, &limits, g).unwrap();
            let better = solve_allocated(&w, 6.0, Allocation::MinBodyRate, &limits, g).unwrap();
            assert!((better.duration() - 6.0).abs() < 1e-9);
            let r0 = check_one(&base, &limits, g, Limit::BodyRate).certified;
            let r1 = check_one(&better, &limits, g, Limit::BodyRate).certified;
            assert!(r1 <= r0 + 1e-12, "{shape}: {r1} > {r0}");
        }
    }
}
