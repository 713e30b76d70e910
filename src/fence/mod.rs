//! Geofence geometry in `LOCAL_NED` (x north, y east, z down, metres; altitude is `-z`).
//!
//! Heights are above the ground a flight starts from unless the fence says `altitudes =
//! "local"` ([`Altitudes`]): a flight places the fence with [`Geofence::on_ground_at`].
//!
//! A [`Geofence`] is a list of inclusion zones, a list of exclusion zones and a margin. The allowed
//! set is the intersection of the inclusion zones minus every exclusion zone. Intersection, not
//! union, because it is the stricter of the two autopilot rules: ArduPilot intersects inclusion
//! zones by default (its `FENCE_OPTIONS` flag `INCLUSION_UNION` off) while PX4 requires only one
//! of them, so a trajectory inside the intersection passes both.
//!
//! [`Geofence::clearance`] is the signed distance to the allowed set's boundary, positive inside,
//! and [`Geofence::check_trajectory`] proves a whole [`PiecewisePoly`] inside, for every instant.
//!
//! ```
//! use nalgebra::Point3;
//! use swarmsign::fence::Geofence;
//!
//! let fence = Geofence::from_toml_str(
//!     r#"
//!     [[inclusion]]
//!     type = "box"
//!     min_ned_m = [-2.0, -2.0, -2.5]
//!     max_ned_m = [2.0, 2.0, 0.0]
//!     "#,
//! )
//! .unwrap();
//! assert_eq!(fence.margin_m(), 0.3);
//! // 1.5 m north at 1 m altitude: 0.5 m from the north wall.
//! assert!((fence.clearance(&Point3::new(1.5, 0.0, -1.0)) - 0.5).abs() < 1e-12);
//! assert!(fence.contains(&Point3::new(1.5, 0.0, -1.0), 0.3));
//! ```

mod certify;
mod config;
mod error;
mod geometry;
mod qgc;

use std::path::Path;

use nalgebra::{Point3, Vector3};

use crate::traj::poly::PiecewisePoly;

pub use certify::{LEAF_S, SAMPLE_DT_S};
pub use error::{FenceError, Problem};
pub use geometry::{AltBand, Region, Shape};
pub use qgc::{from_qgc_plan, GeoOrigin};

/// Margin (m) when a fence file names none.
pub const DEFAULT_MARGIN_M: f64 = 0.3;

/// Inclusion and exclusion zones plus a margin; see the module docs for the semantics.
#[derive(Debug, Clone, PartialEq)]
pub struct Geofence {
    inclusion: Vec<Region>,
    exclusion: Vec<Region>,
    margin_m: f64,
    altitudes: Altitudes,
}

/// What a fence's heights (altitude bands, box z) are measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Altitudes {
    /// From the ground the flight starts from (default): a flight moves the fence by the
    /// ground's local z ([`Geofence::on_ground_at`]). An EKF's local z on the ground is rarely 0
    /// (PX4 SITL: +0.39 to +0.58 m), and a fence fixed to z = 0 lost a third of its clearance.
    #[default]
    AboveGround,
    /// In the local frame as it is: for a mocap or VIO frame whose z = 0 is the floor.
    Local,
}

/// The outcome of [`Geofence::check_trajectory`]. Callers must treat anything but `Inside` as a
/// refusal.
#[derive(Debug, Clone, PartialEq)]
pub enum FenceVerdict {
    /// Proved: at every instant the clearance is at least the margin.
    Inside {
        /// Smallest clearance at the samples every [`SAMPLE_DT_S`] (m): the true minimum lies
        /// between `certified_min_m` and this.
        min_clearance_m: f64,
        /// Time of that sample (s).
        at_s: f64,
        /// Certified lower bound on the clearance over the whole duration (m), >= the margin.
        certified_min_m: f64,
    },
    /// A sampled point closer than the margin to the fence (or outside it).
    Breach {
        /// The first such time found (s), within [`LEAF_S`] of the first crossing.
        at_s: f64,
        /// Position there, `LOCAL_NED` (m).
        point: Point3<f64>,
        /// How far the point is past the fence shrunk by the margin (m), > 0.
        by_m: f64,
        /// The largest such overshoot over the samples every [`SAMPLE_DT_S`] (m).
        worst_by_m: f64,
    },
    /// Bisection reached [`LEAF_S`] without proof either way (the path grazes the margin).
    Unproven {
        /// Start of the first unsettled interval (s).
        at_s: f64,
        /// Lower bound on the clearance over that interval (m), below the margin.
        lower_bound_m: f64,
    },
}

impl FenceVerdict {
    /// Whether the trajectory was proved inside.
    pub fn is_inside(&self) -> bool {
        matches!(self, FenceVerdict::Inside { .. })
    }

    /// Why a trajectory is refused, for a fence of margin `margin_m`; `None` when inside. A
    /// breach is told by its worst overshoot: at the first crossing the path has only just
    /// touched the margin, so that point's distance says nothing.
    pub fn refusal(&self, margin_m: f64) -> Option<String> {
        match self {
            FenceVerdict::Inside { .. } => None,
            FenceVerdict::Breach {
                at_s,
                point,
                worst_by_m,
                ..
            } => Some(format!(
                "leaves the fence minus its {margin_m:.2} m margin by up to {worst_by_m:.3} m \
                 (first at t = {at_s:.2} s, at [{:.2}, {:.2}, {:.2}] m NED)",
                point.x, point.y, point.z
            )),
            FenceVerdict::Unproven {
                at_s,
                lower_bound_m,
            } => Some(format!(
                "cannot be proved inside the fence minus its {margin_m:.2} m margin near \
                 t = {at_s:.2} s (clearance bound {lower_bound_m:.3} m)"
            )),
        }
    }
}

impl Geofence {
    /// A fence from validated zones. Needs at least one inclusion zone, each bounded (a finite
    /// altitude band), and a finite margin >= 0 (m).
    pub fn new(
        inclusion: Vec<Region>,
        exclusion: Vec<Region>,
        margin_m: f64,
    ) -> Result<Self, Problem> {
        if inclusion.is_empty() {
            return Err(Problem::NoInclusion);
        }
        if let Some(i) = inclusion.iter().position(|r| !r.is_bounded()) {
            return Err(Problem::UnboundedInclusion(i));
        }
        if !(margin_m >= 0.0 && margin_m.is_finite()) {
            return Err(Problem::BadMargin(margin_m));
        }
        Ok(Self {
            inclusion,
            exclusion,
            margin_m,
            altitudes: Altitudes::default(),
        })
    }

    /// The same fence, its heights measured as `altitudes` says.
    pub fn with_altitudes(self, altitudes: Altitudes) -> Self {
        Self { altitudes, ..self }
    }

    /// What the heights are measured from.
    pub fn altitudes(&self) -> Altitudes {
        self.altitudes
    }

    /// The fence in the local frame of a flight whose ground lies at local z `ground_z`: moved
    /// down by it when its heights are above the ground, as it is when they are local.
    pub fn on_ground_at(&self, ground_z: f64) -> Geofence {
        if self.altitudes == Altitudes::Local {
            return self.clone();
        }
        let lower = |zones: &[Region]| zones.iter().map(|r| r.lowered(ground_z)).collect();
        Geofence {
            inclusion: lower(&self.inclusion),
            exclusion: lower(&self.exclusion),
            ..self.clone()
        }
    }

    /// Parses a fence in the TOML format of `configs/fences/` (see `lab.toml`); errors name the
    /// origin `<string>`.
    pub fn from_toml_str(text: &str) -> Result<Self, FenceError> {
        config::parse(text, "<string>")
    }

    /// Zones the vehicle must stay inside.
    pub fn inclusion(&self) -> &[Region] {
        &self.inclusion
    }

    /// Zones the vehicle must stay out of.
    pub fn exclusion(&self) -> &[Region] {
        &self.exclusion
    }

    /// The fence's own margin (m), for callers without a better one.
    pub fn margin_m(&self) -> f64 {
        self.margin_m
    }

    /// Signed distance (m) from `p` (`LOCAL_NED`) to the boundary of the allowed set, positive
    /// inside. Exact inside; outside, minus the largest single-zone violation, so its magnitude
    /// never exceeds the distance back into the allowed set.
    pub fn clearance(&self, p: &Point3<f64>) -> f64 {
        let inside = self.inclusion.iter().map(|r| r.signed_distance(p));
        let outside = self.exclusion.iter().map(|r| -r.signed_distance(p));
        inside.chain(outside).fold(f64::INFINITY, f64::min)
    }

    /// Whether `p` (`LOCAL_NED`) is inside with at least `margin_m` (m) to spare.
    pub fn contains(&self, p: &Point3<f64>, margin_m: f64) -> bool {
        self.clearance(p) >= margin_m
    }

    /// Proves, or refutes, that `traj` keeps at least `margin_m` (m) clearance over its whole
    /// duration, not only at samples. Each piece's path lies in the convex hull of its Bernstein
    /// control points; an interval is proved when a lower bound on the clearance over that hull
    /// reaches the margin, and halved (down to [`LEAF_S`]) when not, sampling as it goes to find
    /// a real breach. Typical kineme trajectories take well under a millisecond.
    pub fn check_trajectory(&self, traj: &PiecewisePoly, margin_m: f64) -> FenceVerdict {
        certify::check(self, traj, margin_m)
    }

    /// For a fence of one polyhedral convex zone (a box, or a convex polygon with its band) and no
    /// exclusions: the zone shrunk by `margin_m` as constraints `a·p <= b` (`p` in `LOCAL_NED`),
    /// exactly the set [`Self::contains`] accepts. `None` otherwise. A margin beyond the zone's
    /// inradius gives an infeasible set. Give a QP a slightly larger margin than the later check
    /// (say +1 cm), so solver tolerance on an active constraint does not read as a breach.
    pub fn halfspaces(&self, margin_m: f64) -> Option<Vec<(Vector3<f64>, f64)>> {
        match (self.inclusion.as_slice(), self.exclusion.is_empty()) {
            ([zone], true) => zone.shrunk_halfspaces(margin_m),
            _ => None,
        }
    }
}

/// The paper's 4 × 4 × 2.5 m indoor flight box (`configs/fences/lab.toml`), embedded so that the
/// binary works from any directory.
pub fn lab() -> Geofence {
    Geofence::from_toml_str(include_str!("../../configs/fences/lab.toml"))
        .expect("the embedded lab fence is valid")
}

/// Loads a fence file (TOML, `configs/fences/*.toml`); errors name the file.
pub fn load(path: &Path) -> Result<Geofence, FenceError> {
    let text = std::fs::read_to_string(path).map_err(|error| FenceError::Io {
        path: path.to_owned(),
        error,
    })?;
    config::parse(&text, &path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point2;

    #[test]
    fn heights_above_the_ground_move_with_it_and_local_ones_do_not() {
        let text = |altitudes: &str| {
            format!(
                "{altitudes}\n[[inclusion]]\ntype = \"box\"\nmin_ned_m = [-2.0, -2.0, -2.5]\n\
                 max_ned_m = [2.0, 2.0, 0.0]\n[[exclusion]]\ntype = \"circle\"\n\
                 centre_ne_m = [1.0, 1.0]\nradius_m = 0.5\nmax_alt_m = 1.0\n"
            )
        };
        let above = Geofence::from_toml_str(&text("")).unwrap();
        assert_eq!(above.altitudes(), Altitudes::AboveGround);
        let moved = above.on_ground_at(0.5);
        // The floor is at the ground (z = 0.5), the ceiling 2.5 m above it.
        assert!((moved.clearance(&Point3::new(0.0, 0.0, 0.2)) - 0.3).abs() < 1e-12);
        assert!((moved.clearance(&Point3::new(0.0, 0.0, -1.9)) - 0.1).abs() < 1e-12);
        // The exclusion's top moved too: 1 m above the ground is z = -0.5.
        assert!(moved.clearance(&Point3::new(1.0, 1.0, -0.4)) < 0.0);
        assert!(moved.clearance(&Point3::new(1.0, 1.0, -0.6)) > 0.0);
        let local = Geofence::from_toml_str(&text("altitudes = \"local\"")).unwrap();
        assert_eq!(local.on_ground_at(0.5), local);
        assert!(Geofence::from_toml_str(&text("altitudes = \"agl\"")).is_err());
    }

    fn lab() -> Geofence {
        let b = Region::aabb(Point3::new(-2.0, -2.0, -2.5), Point3::new(2.0, 2.0, 0.0)).unwrap();
        Geofence::new(vec![b], vec![], DEFAULT_MARGIN_M).unwrap()
    }

    #[test]
    fn exclusion_cuts_a_hole() {
        let pillar = Region::circle(Point2::new(1.0, 0.0), 0.25, AltBand::UNBOUNDED).unwrap();
        let b = lab().inclusion()[0].clone();
        let fence = Geofence::new(vec![b], vec![pillar], 0.3).unwrap();
        let at = |n, e| fence.clearance(&Point3::new(n, e, -1.25));
        assert!((at(1.0, 0.0) + 0.25).abs() < 1e-12);
        assert!((at(0.25, 0.0) - 0.5).abs() < 1e-12);
        // Beside the pillar: 1 m to the north wall, 0.5 m to the pillar.
        assert!((at(1.0, 0.75) - 0.5).abs() < 1e-12);
        assert!(fence.halfspaces(0.3).is_none());
    }

    #[test]
    fn intersection_of_inclusions() {
        let band = AltBand::new(0.0, 3.0).unwrap();
        let a = Region::circle(Point2::new(0.0, 0.0), 2.0, band).unwrap();
        let b = Region::circle(Point2::new(2.0, 0.0), 2.0, band).unwrap();
        let fence = Geofence::new(vec![a, b], vec![], 0.3).unwrap();
        assert!((fence.clearance(&Point3::new(1.0, 0.0, -1.5)) - 1.0).abs() < 1e-12);
        // Inside the first circle only.
        assert!(fence.clearance(&Point3::new(-1.0, 0.0, -1.5)) < 0.0);
    }

    #[test]
    fn construction_rules() {
        assert_eq!(
            Geofence::new(vec![], vec![], 0.3),
            Err(Problem::NoInclusion)
        );
        let open = Region::circle(Point2::origin(), 1.0, AltBand::UNBOUNDED).unwrap();
        assert_eq!(
            Geofence::new(vec![open], vec![], 0.3),
            Err(Problem::UnboundedInclusion(0))
        );
        let b = lab().inclusion()[0].clone();
        assert_eq!(
            Geofence::new(vec![b], vec![], -0.1),
            Err(Problem::BadMargin(-0.1))
        );
    }

    #[test]
    fn lab_halfspaces() {
        let hs = lab().halfspaces(0.3).unwrap();
        assert_eq!(hs.len(), 6);
        let has =
            |a: Vector3<f64>, b: f64| hs.iter().any(|(x, y)| *x == a && (y - b).abs() < 1e-12);
        // North walls: x <= 1.7 and -x <= 1.7; floor z <= -0.3 (altitude >= 0.3 m); ceiling
        // -z <= 2.2.
        assert!(has(Vector3::x(), 1.7) && has(-Vector3::x(), 1.7));
        assert!(has(Vector3::z(), -0.3) && has(-Vector3::z(), 2.2));
    }
}
