//! Trajectories: piecewise polynomials, the exact minimum-snap solver, time allocation, the
//! constrained QP, and dynamic feasibility.

pub mod allocation;
pub mod feasibility;
pub mod minsnap;
pub mod poly;
pub mod qp;

pub use poly::{Piece, PiecewisePoly};

use crate::kineme::KinemeSpec;

/// The exact minimum-snap trajectory of a kineme, with the paper's time allocation (proportional to
/// the distance between waypoints, scaled to the spec's duration).
pub fn plan_kineme(spec: &KinemeSpec) -> Result<PiecewisePoly, minsnap::MinSnapError> {
    let waypoints = spec.waypoints();
    let times = minsnap::proportional_times(&waypoints, spec.duration_s);
    minsnap::solve(&waypoints, &times)
}
