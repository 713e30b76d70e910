//! Whole-trajectory containment: a proof for every instant, not only for the samples.
//!
//! On a time interval a piece's path lies in the convex hull of its Bernstein control points
//! ([`crate::traj::poly::Piece::bernstein`]). Two lower bounds on a region's clearance over that
//! hull follow:
//! - convex inclusion zone: its signed distance is concave (the signed distance of a convex set is
//!   convex with the opposite sign), so its minimum over the hull is reached at a control point;
//! - any zone: signed distances are 1-Lipschitz, so over a ball (centre `c`, radius `r`) holding
//!   the hull the clearance is at least `clearance(c) - r`.
//!
//! An interval whose bound reaches the margin is proved. Otherwise its start is sampled (a
//! breach there ends the search) and it is halved by de Casteljau subdivision, left half first,
//! down to [`LEAF_S`]; a leaf that is neither proved nor breached at its start, middle or end is
//! unproven. Because earlier time is always settled first, the first breach found is the first in
//! time to within one leaf. Rounding in the control points (~1e-14 m) is ignored.

use std::ops::ControlFlow;

use nalgebra::{Point3, Vector3};

use super::{FenceVerdict, Geofence};
use crate::traj::poly::{PiecewisePoly, NCOEF};

/// Shortest interval that is still halved (s).
pub const LEAF_S: f64 = 1e-3;
/// Spacing of the samples that report the smallest clearance and the worst breach (s).
pub const SAMPLE_DT_S: f64 = 0.01;

/// Bernstein control points of one piece on one interval: positions, held as `Vector3` the way
/// `Piece::bernstein` returns them, so that de Casteljau can average them.
type Hull = [Vector3<f64>; NCOEF];

pub(super) fn check(fence: &Geofence, traj: &PiecewisePoly, margin_m: f64) -> FenceVerdict {
    let mut search = Search {
        fence,
        margin_m,
        certified_min_m: f64::INFINITY,
        unproven: None,
    };
    for (piece, &t0) in traj.pieces().iter().zip(traj.knots()) {
        let hull: Hull = piece
            .bernstein(0, 0.0, piece.duration)
            .try_into()
            .expect("a position piece has NCOEF control points");
        if let ControlFlow::Break((at_s, point)) = search.visit(&hull, t0, t0 + piece.duration) {
            return breach(fence, traj, margin_m, at_s, point);
        }
    }
    match search.unproven {
        Some((at_s, lower_bound_m)) => FenceVerdict::Unproven {
            at_s,
            lower_bound_m,
        },
        None => {
            let (min_clearance_m, at_s) = samples(fence, traj)
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .expect("at least two samples");
            FenceVerdict::Inside {
                min_clearance_m,
                at_s,
                certified_min_m: search.certified_min_m,
            }
        }
    }
}

struct Search<'a> {
    fence: &'a Geofence,
    margin_m: f64,
    /// Smallest lower bound over the proved intervals (m).
    certified_min_m: f64,
    /// First leaf that could not be settled: its start time (s) and lower bound (m).
    unproven: Option<(f64, f64)>,
}

impl Search<'_> {
    /// Settles the interval `[a, b]` (global times) whose control points are `hull`; breaks with
    /// the time and place of a breach.
    fn visit(&mut self, hull: &Hull, a: f64, b: f64) -> ControlFlow<(f64, Point3<f64>)> {
        let bound = self.lower_bound(hull);
        if bound >= self.margin_m {
            self.certified_min_m = self.certified_min_m.min(bound);
            return ControlFlow::Continue(());
        }
        self.sample(hull[0], a)?;
        let (left, right) = split(hull);
        let mid = 0.5 * (a + b);
        if b - a <= LEAF_S {
            self.sample(right[0], mid)?;
            self.sample(hull[NCOEF - 1], b)?;
            self.unproven.get_or_insert((a, bound));
            return ControlFlow::Continue(());
        }
        self.visit(&left, a, mid)?;
        self.visit(&right, mid, b)
    }

    /// Breaks if the path point `p` at time `t` is closer than the margin to the fence.
    fn sample(&self, p: Vector3<f64>, t: f64) -> ControlFlow<(f64, Point3<f64>)> {
        let p = Point3::from(p);
        if self.fence.clearance(&p) < self.margin_m {
            ControlFlow::Break((t, p))
        } else {
            ControlFlow::Continue(())
        }
    }

    /// Lower bound on the fence clearance over the hull of `hull`.
    fn lower_bound(&self, hull: &Hull) -> f64 {
        let (centre, radius) = enclosing_ball(hull);
        let inclusion = self.fence.inclusion.iter().map(|zone| {
            if zone.is_convex() {
                hull.iter()
                    .map(|v| zone.signed_distance(&Point3::from(*v)))
                    .fold(f64::INFINITY, f64::min)
            } else {
                zone.signed_distance(&centre) - radius
            }
        });
        let exclusion = self
            .fence
            .exclusion
            .iter()
            .map(|zone| -zone.signed_distance(&centre) - radius);
        inclusion.chain(exclusion).fold(f64::INFINITY, f64::min)
    }
}

/// A ball holding every control point: the centre of their bounding box and the largest distance
/// from it.
fn enclosing_ball(hull: &Hull) -> (Point3<f64>, f64) {
    let lo = hull.iter().fold(hull[0], |m, v| m.inf(v));
    let hi = hull.iter().fold(hull[0], |m, v| m.sup(v));
    let centre = (lo + hi) / 2.0;
    let radius = hull.iter().map(|v| (v - centre).norm()).fold(0.0, f64::max);
    (Point3::from(centre), radius)
}

/// De Casteljau subdivision at the middle: control points of the two halves.
fn split(hull: &Hull) -> (Hull, Hull) {
    let mut work = *hull;
    let mut left = *hull;
    let mut right = *hull;
    for k in 1..NCOEF {
        for i in 0..NCOEF - k {
            work[i] = (work[i] + work[i + 1]) / 2.0;
        }
        left[k] = work[0];
        right[NCOEF - 1 - k] = work[NCOEF - 1 - k];
    }
    (left, right)
}

/// `(clearance, time)`, in m and s, every [`SAMPLE_DT_S`] from the start to the end, both included.
fn samples<'a>(
    fence: &'a Geofence,
    traj: &'a PiecewisePoly,
) -> impl Iterator<Item = (f64, f64)> + 'a {
    let duration = traj.duration();
    let n = (duration / SAMPLE_DT_S).ceil() as usize;
    (0..=n).map(move |k| {
        let t = (k as f64 * SAMPLE_DT_S).min(duration);
        (fence.clearance(&Point3::from(traj.eval(t, 0))), t)
    })
}

fn breach(
    fence: &Geofence,
    traj: &PiecewisePoly,
    margin_m: f64,
    at_s: f64,
    point: Point3<f64>,
) -> FenceVerdict {
    let by_m = margin_m - fence.clearance(&point);
    let worst_by_m = samples(fence, traj)
        .map(|(clearance, _)| margin_m - clearance)
        .fold(by_m, f64::max);
    FenceVerdict::Breach {
        at_s,
        point,
        by_m,
        worst_by_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::traj::poly::Piece;

    fn wavy_piece() -> crate::traj::poly::Piece {
        let mut coeffs = [[0.0; NCOEF]; 3];
        for (axis, row) in coeffs.iter_mut().enumerate() {
            for (k, c) in row.iter_mut().enumerate() {
                *c = ((axis * 5 + k * 3) % 7) as f64 / 7.0 - 0.4;
            }
        }
        Piece {
            duration: 1.1,
            coeffs,
        }
    }

    #[test]
    fn split_halves_match_the_piece() {
        let piece = wavy_piece();
        let hull: Hull = piece.bernstein(0, 0.2, 1.0).try_into().unwrap();
        let (left, right) = split(&hull);
        let want_left = piece.bernstein(0, 0.2, 0.6);
        let want_right = piece.bernstein(0, 0.6, 1.0);
        for i in 0..NCOEF {
            assert!((left[i] - want_left[i]).norm() < 1e-12);
            assert!((right[i] - want_right[i]).norm() < 1e-12);
        }
    }

    #[test]
    fn ball_holds_every_control_point() {
        let hull: Hull = wavy_piece().bernstein(0, 0.0, 1.1).try_into().unwrap();
        let (c, r) = enclosing_ball(&hull);
        assert!(hull
            .iter()
            .all(|v| (Point3::from(*v) - c).norm() <= r + 1e-15));
    }
}
