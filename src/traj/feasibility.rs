//! Dynamic feasibility of a trajectory for a quadrotor, proven over the whole duration.
//!
//! Differential flatness gives the mass-normalised thrust `f = |a − g|` (g the gravity vector of
//! the trajectory's frame) and the body rate `|ω_xy| = |j_⊥| / f ≤ |j| / f` (Mueller, Hehn &
//! D'Andrea 2015, eq. 6-8). Each limit is checked by branch and bound over time: on an interval,
//! the Bernstein control points of v, a, j bound the derivative (convex hull), which bounds every
//! quantity from above; intervals whose bound exceeds the limit are bisected, and a sampled value
//! above the limit is a real violation. The check therefore never passes a trajectory that breaks
//! a limit between samples.

use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::path::Path;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::poly::{bernstein_1d, derivative_coeffs, poly_mul, Piece, PiecewisePoly};

/// Standard gravity (m/s²).
pub const G: f64 = 9.80665;

/// Gravity vector in LOCAL_NED (z down).
pub fn gravity_ned() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, G)
}

/// A vehicle's dynamic limits (`configs/vehicles/*.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleLimits {
    /// Human-readable name.
    pub name: String,
    /// Lowest mass-normalised thrust, in units of g (keeps the motors spinning and controllable).
    pub thrust_min_g: f64,
    /// Highest mass-normalised thrust, in units of g.
    pub thrust_max_g: f64,
    /// Highest roll/pitch body rate (deg/s).
    pub body_rate_max_deg_s: f64,
    /// Highest speed (m/s).
    pub speed_max_m_s: f64,
    /// Highest tilt of the thrust axis from vertical (deg).
    pub tilt_max_deg: f64,
    /// Highest yaw rate (deg/s). Kinemes hold yaw constant, so this binds only yaw manoeuvres.
    pub yaw_rate_max_deg_s: f64,
    /// Deceleration the vehicle can count on when braking (m/s²) (stopping-distance monitor).
    pub braking_acc_m_s2: f64,
}

/// Why vehicle limits could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LimitsError {
    /// The file could not be read.
    #[error("cannot read vehicle file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The TOML is malformed or has unknown or missing keys.
    #[error("vehicle file {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What the parser said (names the key).
        message: String,
    },
    /// A value is out of its range.
    #[error("vehicle file {path}: {key} {problem}")]
    Invalid {
        /// The file.
        path: String,
        /// The key.
        key: &'static str,
        /// What is wrong.
        problem: String,
    },
}

/// The default quadrotor, embedded so that the binary works without its config folder.
pub const DEFAULT_VEHICLE_TOML: &str = include_str!("../../configs/vehicles/default.toml");

impl VehicleLimits {
    /// Parses and validates limits; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, LimitsError> {
        let limits: VehicleLimits = toml::from_str(text).map_err(|e| LimitsError::Parse {
            path: origin.to_string(),
            message: e.message().to_string(),
        })?;
        limits.validate(origin)?;
        Ok(limits)
    }

    /// Loads limits from a TOML file.
    pub fn load(path: &Path) -> Result<Self, LimitsError> {
        let text = std::fs::read_to_string(path).map_err(|source| LimitsError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The embedded default quadrotor.
    pub fn default_quad() -> Self {
        Self::from_toml_str(DEFAULT_VEHICLE_TOML, "configs/vehicles/default.toml")
            .expect("embedded vehicle config is valid")
    }

    fn validate(&self, origin: &str) -> Result<(), LimitsError> {
        let bad = |key, problem: String| {
            Err(LimitsError::Invalid {
                path: origin.to_string(),
                key,
                problem,
            })
        };
        let positive = [
            ("thrust_max_g", self.thrust_max_g),
            ("body_rate_max_deg_s", self.body_rate_max_deg_s),
            ("speed_max_m_s", self.speed_max_m_s),
            ("yaw_rate_max_deg_s", self.yaw_rate_max_deg_s),
            ("braking_acc_m_s2", self.braking_acc_m_s2),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(key, format!("must be positive, got {v}"));
            }
        }
        if !(self.thrust_min_g >= 0.0 && self.thrust_min_g < 1.0) {
            return bad(
                "thrust_min_g",
                format!(
                    "must be in [0, 1) (hover needs 1 g), got {}",
                    self.thrust_min_g
                ),
            );
        }
        if self.thrust_max_g <= 1.0 {
            return bad(
                "thrust_max_g",
                format!("must exceed 1 (hover needs 1 g), got {}", self.thrust_max_g),
            );
        }
        if !(self.tilt_max_deg > 0.0 && self.tilt_max_deg < 90.0) {
            return bad(
                "tilt_max_deg",
                format!("must be in (0, 90), got {}", self.tilt_max_deg),
            );
        }
        Ok(())
    }
}

/// The quantities that a limit bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Limit {
    /// Highest thrust.
    ThrustMax,
    /// Lowest thrust.
    ThrustMin,
    /// Highest body rate.
    BodyRate,
    /// Highest speed.
    Speed,
    /// Highest tilt.
    Tilt,
}

impl Limit {
    /// Every limit, in report order.
    pub const ALL: [Limit; 5] = [
        Limit::ThrustMax,
        Limit::ThrustMin,
        Limit::BodyRate,
        Limit::Speed,
        Limit::Tilt,
    ];

    /// Name and unit for humans.
    pub fn label(self) -> (&'static str, &'static str) {
        match self {
            Limit::ThrustMax => ("peak thrust", "g"),
            Limit::ThrustMin => ("lowest thrust", "g"),
            Limit::BodyRate => ("peak body rate", "deg/s"),
            Limit::Speed => ("peak speed", "m/s"),
            Limit::Tilt => ("peak tilt", "deg"),
        }
    }
}

/// The outcome for one limit, in human units (g, deg/s, m/s, deg).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LimitCheck {
    /// Which limit.
    pub limit: Limit,
    /// Extreme value found (a real value of the trajectory).
    pub peak: f64,
    /// When it occurs (s).
    pub at_s: f64,
    /// The limit's value.
    pub bound: f64,
    /// Certified bound on the extreme over the whole duration (upper for maxima, lower for the
    /// thrust minimum).
    pub certified: f64,
    /// Whether the limit holds over the whole duration.
    pub ok: bool,
}

impl LimitCheck {
    /// How far beyond the limit the peak goes (positive = violation), in the limit's unit.
    pub fn excess(&self) -> f64 {
        match self.limit {
            Limit::ThrustMin => self.bound - self.peak,
            _ => self.peak - self.bound,
        }
    }
}

/// The feasibility verdict for a trajectory.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FeasibilityReport {
    /// One entry per limit, in [`Limit::ALL`] order.
    pub checks: Vec<LimitCheck>,
}

impl FeasibilityReport {
    /// Whether every limit holds.
    pub fn feasible(&self) -> bool {
        self.checks.iter().all(|c| c.ok)
    }

    /// The check for one limit.
    pub fn get(&self, limit: Limit) -> &LimitCheck {
        self.checks
            .iter()
            .find(|c| c.limit == limit)
            .expect("every limit is checked")
    }

    /// The violated limits, worst relative excess first.
    pub fn violations(&self) -> Vec<&LimitCheck> {
        let mut v: Vec<&LimitCheck> = self.checks.iter().filter(|c| !c.ok).collect();
        v.sort_by(|a, b| (b.excess() / b.bound).total_cmp(&(a.excess() / a.bound)));
        v
    }

    /// One line per violation, e.g. "peak body rate 312.4 deg/s exceeds 220.0 deg/s by 92.4 at t = 2.31 s".
    pub fn describe_violations(&self) -> Vec<String> {
        self.violations()
            .into_iter()
            .map(|c| {
                let (name, unit) = c.limit.label();
                let verb = if c.limit == Limit::ThrustMin { "is below" } else { "exceeds" };
                if c.excess() > 0.0 {
                    format!(
                        "{name} {:.3} {unit} {verb} {:.3} {unit} by {:.3} at t = {:.2} s",
                        c.peak,
                        c.bound,
                        c.excess(),
                        c.at_s
                    )
                } else {
                    format!(
                        "{name} could not be proven within {:.3} {unit} (peak found {:.3}, bound {:.3})",
                        c.bound, c.peak, c.certified
                    )
                }
            })
            .collect()
    }
}

/// A max-type quantity: its value at a time and an upper bound over a piece's sub-interval.
trait Quantity {
    fn value(&self, traj: &PiecewisePoly, t: f64) -> f64;
    fn upper_bound(&self, piece: &Piece, t0: f64, t1: f64) -> f64;
}

struct Thrust {
    g: Vector3<f64>,
}
struct NegThrust {
    g: Vector3<f64>,
}
struct BodyRate {
    g: Vector3<f64>,
}
struct Speed;
struct Tilt {
    g: Vector3<f64>,
}

fn max_norm(points: &[Vector3<f64>], offset: Vector3<f64>) -> f64 {
    points
        .iter()
        .map(|p| (p - offset).norm())
        .fold(0.0, f64::max)
}

/// Lower bound of |f| over the convex hull of the specific-force control points: the larger of
/// the distance from the origin to their bounding box and their smallest projection on the up
/// axis. The box distance tends to |f| itself as the interval shrinks, so bounds built on it
/// (the body rate divides by its square) converge to the true value.
fn thrust_lower_bound(piece: &Piece, t0: f64, t1: f64, g: Vector3<f64>) -> f64 {
    let up = -g.normalize();
    let f: Vec<Vector3<f64>> = piece.bernstein(2, t0, t1).iter().map(|a| a - g).collect();
    let lo = f
        .iter()
        .fold(Vector3::repeat(f64::INFINITY), |m, v| m.inf(v));
    let hi = f
        .iter()
        .fold(Vector3::repeat(f64::NEG_INFINITY), |m, v| m.sup(v));
    let gap = Vector3::from_fn(|i, _| {
        if lo[i] > 0.0 {
            lo[i]
        } else if hi[i] < 0.0 {
            -hi[i]
        } else {
            0.0
        }
    });
    let up_min = f.iter().map(|v| v.dot(&up)).fold(f64::INFINITY, f64::min);
    gap.norm().max(up_min).max(0.0)
}

impl Quantity for Thrust {
    fn value(&self, traj: &PiecewisePoly, t: f64) -> f64 {
        (traj.eval(t, 2) - self.g).norm()
    }
    fn upper_bound(&self, piece: &Piece, t0: f64, t1: f64) -> f64 {
        max_norm(&piece.bernstein(2, t0, t1), self.g)
    }
}

impl Quantity for NegThrust {
    fn value(&self, traj: &PiecewisePoly, t: f64) -> f64 {
        -(traj.eval(t, 2) - self.g).norm()
    }
    fn upper_bound(&self, piece: &Piece, t0: f64, t1: f64) -> f64 {
        -thrust_lower_bound(piece, t0, t1, self.g)
    }
}

impl Quantity for BodyRate {
    fn value(&self, traj: &PiecewisePoly, t: f64) -> f64 {
        let f = traj.eval(t, 2) - self.g;
        let j = traj.eval(t, 3);
        let z = f.normalize();
        (j - z * j.dot(&z)).norm() / f.norm()
    }
    fn upper_bound(&self, piece: &Piece, t0: f64, t1: f64) -> f64 {
        // |ω_xy| = |j × f| / |f|²; j × f is a polynomial (degree 5 + 6), bounded by its Bernstein
        // control points, so the bound tightens to the true value as intervals shrink.
        let f_lo = thrust_lower_bound(piece, t0, t1, self.g);
        if f_lo <= 0.0 {
            return f64::INFINITY;
        }
        let j: Vec<Vec<f64>> = (0..3)
            .map(|ax| derivative_coeffs(&piece.coeffs[ax], 3))
            .collect();
        let f: Vec<Vec<f64>> = (0..3)
            .map(|ax| {
                let mut a = derivative_coeffs(&piece.coeffs[ax], 2);
                a[0] -= self.g[ax];
                a
            })
            .collect();
        let cross_axis = |u: usize, v: usize| -> Vec<f64> {
            let (p, q) = (poly_mul(&j[u], &f[v]), poly_mul(&j[v], &f[u]));
            let diff: Vec<f64> = p.iter().zip(&q).map(|(x, y)| x - y).collect();
            bernstein_1d(&diff, t0, t1)
        };
        let (cx, cy, cz) = (cross_axis(1, 2), cross_axis(2, 0), cross_axis(0, 1));
        let cross_max = (0..cx.len())
            .map(|i| Vector3::new(cx[i], cy[i], cz[i]).norm())
            .fold(0.0, f64::max);
        cross_max / (f_lo * f_lo)
    }
}

impl Quantity for Speed {
    fn value(&self, traj: &PiecewisePoly, t: f64) -> f64 {
        traj.eval(t, 1).norm()
    }
    fn upper_bound(&self, piece: &Piece, t0: f64, t1: f64) -> f64 {
        max_norm(&piece.bernstein(1, t0, t1), Vector3::zeros())
    }
}

impl Quantity for Tilt {
    fn value(&self, traj: &PiecewisePoly, t: f64) -> f64 {
        let f = traj.eval(t, 2) - self.g;
        let up = -self.g.normalize();
        (f.dot(&up) / f.norm()).clamp(-1.0, 1.0).acos()
    }
    fn upper_bound(&self, piece: &Piece, t0: f64, t1: f64) -> f64 {
        // tan(tilt) ≤ max |f_⊥| / min f·u over the hull (both attained at control points).
        let up = -self.g.normalize();
        let cps = piece.bernstein(2, t0, t1);
        let f_up = cps
            .iter()
            .map(|a| (a - self.g).dot(&up))
            .fold(f64::INFINITY, f64::min);
        if f_up <= 0.0 {
            return std::f64::consts::PI;
        }
        let f_perp = cps
            .iter()
            .map(|a| {
                let f = a - self.g;
                (f - up * f.dot(&up)).norm()
            })
            .fold(0.0, f64::max);
        (f_perp / f_up).atan()
    }
}

/// An interval of one piece in the branch-and-bound queue, ordered by its upper bound.
struct Interval {
    bound: f64,
    piece: usize,
    t0: f64,
    t1: f64,
}
impl PartialEq for Interval {
    fn eq(&self, o: &Self) -> bool {
        self.bound == o.bound
    }
}
impl Eq for Interval {}
impl PartialOrd for Interval {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Interval {
    fn cmp(&self, o: &Self) -> Ordering {
        self.bound.total_cmp(&o.bound)
    }
}

/// Result of maximising a quantity: the best value found, where, and a certified upper bound.
struct Maximum {
    value: f64,
    at_s: f64,
    upper: f64,
}

/// What the branch and bound refines for.
#[derive(Clone, Copy)]
enum Goal {
    /// The peak to this relative tolerance, and the verdict against the limit.
    Peak(f64),
    /// Only the verdict against the limit.
    Verdict,
}

/// Branch and bound for the maximum of `q` over the trajectory: always pops the interval with the
/// highest bound, so that bound is a certified upper bound on the whole trajectory.
fn maximise(
    q: &dyn Quantity,
    traj: &PiecewisePoly,
    limit: f64,
    goal: Goal,
    max_splits: usize,
) -> Maximum {
    let knots = traj.knots();
    let mut best = Maximum {
        value: f64::NEG_INFINITY,
        at_s: 0.0,
        upper: f64::INFINITY,
    };
    let consider = |best: &mut Maximum, t: f64| {
        let v = q.value(traj, t);
        if v > best.value {
            best.value = v;
            best.at_s = t;
        }
    };
    let mut heap = BinaryHeap::new();
    for (i, piece) in traj.pieces().iter().enumerate() {
        consider(&mut best, knots[i]);
        consider(&mut best, knots[i] + 0.5 * piece.duration);
        heap.push(Interval {
            bound: q.upper_bound(piece, 0.0, piece.duration),
            piece: i,
            t0: 0.0,
            t1: piece.duration,
        });
    }
    consider(&mut best, traj.duration());
    for _ in 0..max_splits {
        let Some(top) = heap.pop() else { break };
        let decided = top.bound <= limit || best.value > limit;
        let done = match goal {
            Goal::Verdict => decided,
            Goal::Peak(rel_tol) => {
                decided && top.bound - best.value <= rel_tol * best.value.abs().max(1e-9)
            }
        };
        if done {
            heap.push(top);
            break;
        }
        let mid = 0.5 * (top.t0 + top.t1);
        consider(&mut best, knots[top.piece] + mid);
        let piece = &traj.pieces()[top.piece];
        for (a, b) in [(top.t0, mid), (mid, top.t1)] {
            heap.push(Interval {
                bound: q.upper_bound(piece, a, b),
                piece: top.piece,
                t0: a,
                t1: b,
            });
        }
    }
    best.upper = heap
        .peek()
        .map_or(best.value, |top| top.bound.max(best.value));
    best
}

/// Relative tolerance on reported peaks.
const PEAK_REL_TOL: f64 = 2e-3;
/// Bisection budget per limit; generous, since one split costs about a microsecond.
const MAX_SPLITS: usize = 20_000;

/// Checks every limit over the whole duration. `gravity` is the gravity vector in the
/// trajectory's frame ([`gravity_ned`] for flight).
pub fn check(
    traj: &PiecewisePoly,
    limits: &VehicleLimits,
    gravity: Vector3<f64>,
) -> FeasibilityReport {
    let checks = Limit::ALL
        .into_iter()
        .map(|limit| check_one(traj, limits, gravity, limit))
        .collect();
    FeasibilityReport { checks }
}

/// The quantity behind a limit, the limit in SI units, and the factor from SI to report units.
fn quantity(
    limit: Limit,
    limits: &VehicleLimits,
    g: Vector3<f64>,
) -> (Box<dyn Quantity>, f64, f64) {
    let g_units = g.norm();
    let deg = 180.0 / std::f64::consts::PI;
    match limit {
        Limit::ThrustMax => (
            Box::new(Thrust { g }),
            limits.thrust_max_g * g_units,
            1.0 / g_units,
        ),
        Limit::ThrustMin => (
            Box::new(NegThrust { g }),
            -limits.thrust_min_g * g_units,
            -1.0 / g_units,
        ),
        Limit::BodyRate => (
            Box::new(BodyRate { g }),
            limits.body_rate_max_deg_s / deg,
            deg,
        ),
        Limit::Speed => (Box::new(Speed), limits.speed_max_m_s, 1.0),
        Limit::Tilt => (Box::new(Tilt { g }), limits.tilt_max_deg / deg, deg),
    }
}

/// Checks one limit over the whole duration, with its peak to 0.2 %.
pub fn check_one(
    traj: &PiecewisePoly,
    limits: &VehicleLimits,
    gravity: Vector3<f64>,
    limit: Limit,
) -> LimitCheck {
    let (q, bound_si, scale) = quantity(limit, limits, gravity);
    let m = maximise(
        q.as_ref(),
        traj,
        bound_si,
        Goal::Peak(PEAK_REL_TOL),
        MAX_SPLITS,
    );
    LimitCheck {
        limit,
        peak: m.value * scale,
        at_s: m.at_s,
        bound: bound_si * scale,
        certified: m.upper * scale,
        ok: m.upper <= bound_si,
    }
}

/// Fast yes/no: whether every limit provably holds (stops refining a limit as soon as its bound
/// is under the limit). For generators that only need the verdict.
pub fn is_feasible(traj: &PiecewisePoly, limits: &VehicleLimits, gravity: Vector3<f64>) -> bool {
    // Cheapest and most often binding first.
    [
        Limit::Speed,
        Limit::ThrustMax,
        Limit::ThrustMin,
        Limit::Tilt,
        Limit::BodyRate,
    ]
    .into_iter()
    .all(|limit| {
        let (q, bound, _) = quantity(limit, limits, gravity);
        let m = maximise(q.as_ref(), traj, bound, Goal::Verdict, MAX_SPLITS);
        m.value <= bound && m.upper <= bound
    })
}

/// Result of time stretching.
#[derive(Debug, Clone, PartialEq)]
pub struct Stretch {
    /// Factor applied to the duration (≥ 1).
    pub factor: f64,
    /// The stretched, feasible trajectory.
    pub trajectory: PiecewisePoly,
}

/// The smallest duration ≥ the current one at which the same path is feasible (to 0.1 %), found
/// by bisection on the stretch factor `k` (v, a, j scale as 1/k, 1/k², 1/k³). Returns `None` when
/// no factor up to `max_factor` works (e.g. a thrust floor that slowing down cannot meet).
pub fn stretch_to_feasible(
    traj: &PiecewisePoly,
    limits: &VehicleLimits,
    gravity: Vector3<f64>,
    max_factor: f64,
) -> Option<Stretch> {
    let ok = |k: f64| is_feasible(&traj.time_stretched(k), limits, gravity);
    if ok(1.0) {
        return Some(Stretch {
            factor: 1.0,
            trajectory: traj.clone(),
        });
    }
    let mut hi = 1.0;
    loop {
        hi *= 2.0;
        if hi > max_factor {
            hi = max_factor;
            if !ok(hi) {
                return None;
            }
            break;
        }
        if ok(hi) {
            break;
        }
    }
    let mut lo = hi / 2.0_f64.max(1.0);
    lo = lo.max(1.0);
    while hi / lo > 1.001 {
        let mid = (lo * hi).sqrt();
        if ok(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(Stretch {
        factor: hi,
        trajectory: traj.time_stretched(hi),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::traj::poly::NCOEF;

    /// x(t) = A sin(ω t) approximated by nothing: a single degree-8 piece with known derivatives,
    /// here p(t) = c t^3 on one axis so that v, a, j are closed-form.
    fn cubic(c: f64, t: f64) -> PiecewisePoly {
        let mut coeffs = [[0.0; NCOEF]; 3];
        coeffs[0][3] = c;
        PiecewisePoly::new(vec![Piece {
            duration: t,
            coeffs,
        }])
    }

    #[test]
    fn peaks_match_closed_form() {
        // p = c t³: v = 3c t², a = 6c t, j = 6c, all maximal at the end.
        let (c, t) = (0.1, 2.0);
        let traj = cubic(c, t);
        let limits = VehicleLimits::default_quad();
        let r = check(&traj, &limits, gravity_ned());
        let speed = r.get(Limit::Speed);
        assert!((speed.peak - 3.0 * c * t * t).abs() < 1e-9, "{speed:?}");
        assert!(speed.certified >= speed.peak && speed.certified <= speed.peak * (1.0 + 3e-3));
        let a = 6.0 * c * t;
        let thrust = r.get(Limit::ThrustMax);
        assert!((thrust.peak - (a * a + G * G).sqrt() / G).abs() < 1e-9);
        let tilt = r.get(Limit::Tilt);
        assert!((tilt.peak - (a / G).atan().to_degrees()).abs() < 1e-6);
        // Jerk along x is perpendicular to thrust at t = 0 (f = -g): rate = 6c / g there; as the
        // thrust tilts, the perpendicular part shrinks: the maximum is at t = 0.
        let rate = r.get(Limit::BodyRate);
        assert!(
            (rate.peak - (6.0 * c / G).to_degrees()).abs() < 1e-6,
            "{rate:?}"
        );
        assert!(r.feasible());
    }

    #[test]
    fn violation_between_samples_is_caught_and_quantified() {
        // Speed peaks at t = T: 3 c T² = 3.6 m/s > 3 m/s.
        let traj = cubic(0.3, 2.0);
        let r = check(&traj, &VehicleLimits::default_quad(), gravity_ned());
        assert!(!r.feasible());
        let v = r.get(Limit::Speed);
        assert!(!v.ok && (v.excess() - 0.6).abs() < 1e-9 && (v.at_s - 2.0).abs() < 1e-9);
        let text = r.describe_violations().join("\n");
        assert!(
            text.contains("peak speed 3.600 m/s exceeds 3.000 m/s by 0.600"),
            "{text}"
        );
    }

    #[test]
    fn stretching_finds_the_smallest_feasible_duration() {
        // Speed 3c T²/k must drop to 3: k = 1.2 exactly; other limits are slack here.
        let traj = cubic(0.3, 2.0);
        let s = stretch_to_feasible(&traj, &VehicleLimits::default_quad(), gravity_ned(), 16.0)
            .unwrap();
        assert!((s.factor - 1.2).abs() < 2e-3, "{}", s.factor);
        assert!(s.factor >= 1.2 - 1e-12);
        assert!(check(&s.trajectory, &VehicleLimits::default_quad(), gravity_ned()).feasible());
    }

    #[test]
    fn limits_reject_bad_values_and_unknown_keys() {
        let bad = DEFAULT_VEHICLE_TOML.replace("speed_max_m_s = 3.0", "speed_max_m_s = -1.0");
        let e = VehicleLimits::from_toml_str(&bad, "v.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("speed_max_m_s") && e.contains("v.toml"), "{e}");
        let extra = format!("{DEFAULT_VEHICLE_TOML}\nwarp_drive = true\n");
        let e = VehicleLimits::from_toml_str(&extra, "v.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("warp_drive"), "{e}");
    }
}
