//! The motion stream of one sample: bounded random walk → hover → kineme → hover → random walk.
//!
//! Times are relative to the kineme's start (t = 0), in seconds, and positions are in the observer
//! frame. Every piece is a rest-to-rest minimum-snap trajectory (the solver pins velocity,
//! acceleration and jerk to zero at both ends), so velocity and acceleration are zero at every
//! junction with a hover. A class-0 stream is the same with a kineme of zero duration: walk, the
//! two hovers back to back, walk.

use nalgebra::{Point3, Vector3};
use rand::Rng;
use rand_distr::{Distribution, UnitSphere};

use super::config::WalkSection;
use crate::traj::minsnap::{self, MinSnapError};
use crate::traj::poly::NCOEF;
use crate::traj::{Piece, PiecewisePoly};

/// Shortest walk segment time [s]: a reflection at the bounds can shorten a step to almost nothing,
/// and a near-zero segment time makes the min-snap system ill-conditioned.
const MIN_SEGMENT_S: f64 = 0.2;

/// Uniform draw from a closed range (a constant when the bounds are equal).
pub(crate) fn uniform<R: Rng>(rng: &mut R, r: [f64; 2]) -> f64 {
    if r[1] > r[0] {
        rng.random_range(r[0]..r[1])
    } else {
        r[0]
    }
}

/// Reflects `x` into `[lo, hi]` (mirror at the walls, then clamp for steps longer than the box).
fn reflect(x: f64, lo: f64, hi: f64) -> f64 {
    let y = if x > hi {
        2.0 * hi - x
    } else if x < lo {
        2.0 * lo - x
    } else {
        x
    };
    y.clamp(lo, hi)
}

/// One step of a walk from `cur` along the unit vector `dir`: the next waypoint (a random
/// length, reflected into the bounds) and the segment's time (its length over a random mean
/// speed, no shorter than the acceleration budget allows).
fn step<R: Rng>(
    rng: &mut R,
    cur: Point3<f64>,
    dir: Vector3<f64>,
    cfg: &WalkSection,
) -> (Point3<f64>, f64) {
    let len = uniform(rng, cfg.step_m);
    let speed = uniform(rng, cfg.speed_m_s);
    let raw = cur + dir * len;
    let next = Point3::new(
        reflect(raw.x, cfg.bounds_x_m[0], cfg.bounds_x_m[1]),
        reflect(raw.y, cfg.bounds_y_m[0], cfg.bounds_y_m[1]),
        reflect(raw.z, cfg.bounds_z_m[0], cfg.bounds_z_m[1]),
    );
    let len = (next - cur).norm();
    // Rest-to-rest minimum snap over L in T peaks at 7.5 L / T² (s(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷).
    let t = (len / speed)
        .max((7.5 * len / cfg.acc_m_s2).sqrt())
        .max(MIN_SEGMENT_S);
    (next, t)
}

/// The non-communicative motion on one side of a kineme: with probability `transit_share` a
/// [`transit_walk`], else the paper's smooth [`random_walk`]. Draws nothing extra when the share
/// is 0, so configs without transits keep their bytes.
pub(crate) fn walk<R: Rng>(
    rng: &mut R,
    anchor: Point3<f64>,
    min_duration_s: f64,
    cfg: &WalkSection,
    reverse: bool,
) -> Result<PiecewisePoly, MinSnapError> {
    if cfg.transit_share > 0.0 && rng.random::<f64>() < cfg.transit_share {
        transit_walk(rng, anchor, min_duration_s, cfg, reverse)
    } else {
        random_walk(rng, anchor, min_duration_s, cfg, reverse)
    }
}

/// A walk as a flight script flies it, from `anchor`, at least `min_duration_s` long: straight
/// legs from rest to rest (a share of them vertical), each followed by a hover. With `reverse`
/// it ends at `anchor`: drawn outward, then flown back (each hover before the leg home from it).
pub(crate) fn transit_walk<R: Rng>(
    rng: &mut R,
    anchor: Point3<f64>,
    min_duration_s: f64,
    cfg: &WalkSection,
    reverse: bool,
) -> Result<PiecewisePoly, MinSnapError> {
    // (from, to, leg time, hover at `to`), outward from the anchor
    let mut legs = Vec::new();
    let (mut total, mut cur) = (0.0, anchor);
    while total < min_duration_s || legs.is_empty() {
        let dir = if rng.random::<f64>() < cfg.vertical_share {
            Vector3::new(0.0, if rng.random::<bool>() { 1.0 } else { -1.0 }, 0.0)
        } else {
            let d: [f64; 3] = UnitSphere.sample(rng);
            Vector3::from(d)
        };
        let (next, t) = step(rng, cur, dir, cfg);
        let hover = uniform(rng, cfg.transit_hover_s);
        legs.push((cur, next, t, hover));
        total += t + hover;
        cur = next;
    }
    let mut pieces = Vec::new();
    let leg = |pieces: &mut Vec<Piece>, a: Point3<f64>, b: Point3<f64>, t: f64| {
        minsnap::solve(&[a, b], &[t]).map(|p| pieces.extend_from_slice(p.pieces()))
    };
    if reverse {
        for &(from, to, t, hover) in legs.iter().rev() {
            pieces.extend(hover_piece(to, hover));
            leg(&mut pieces, to, from, t)?;
        }
    } else {
        for &(from, to, t, hover) in &legs {
            leg(&mut pieces, from, to, t)?;
            pieces.extend(hover_piece(to, hover));
        }
    }
    Ok(PiecewisePoly::new(pieces))
}

/// A piece that holds `p` for `duration_s` (none for a zero hover).
fn hover_piece(p: Point3<f64>, duration_s: f64) -> Option<Piece> {
    (duration_s > 0.0).then(|| {
        let mut coeffs = [[0.0; NCOEF]; 3];
        for (axis, c) in coeffs.iter_mut().enumerate() {
            c[0] = p[axis];
        }
        Piece {
            duration: duration_s,
            coeffs,
        }
    })
}

/// A bounded 3-D random walk from `anchor`, at least `min_duration_s` long: waypoints are steps of
/// random direction (uniform on the sphere) and length, reflected into the bounds; each segment's
/// time is its length over a random mean speed. Rest at both ends.
///
/// With `reverse`, the walk *ends* at `anchor` (it is drawn outward from the anchor, then
/// reversed in time), for the stretch before the kineme.
pub(crate) fn random_walk<R: Rng>(
    rng: &mut R,
    anchor: Point3<f64>,
    min_duration_s: f64,
    cfg: &WalkSection,
    reverse: bool,
) -> Result<PiecewisePoly, MinSnapError> {
    let mut waypoints = vec![anchor];
    let mut times = Vec::new();
    let mut total = 0.0;
    let mut cur = anchor;
    while total < min_duration_s || times.is_empty() {
        let dir: [f64; 3] = UnitSphere.sample(rng);
        let (next, t) = step(rng, cur, Vector3::from(dir), cfg);
        waypoints.push(next);
        times.push(t);
        total += t;
        cur = next;
    }
    if reverse {
        waypoints.reverse();
        times.reverse();
    }
    minsnap::solve(&waypoints, &times)
}

/// What a stream sample is: position, acceleration (for the orientation) in the observer frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct StreamState {
    /// Position [m].
    pub pos: Vector3<f64>,
    /// Velocity [m/s].
    pub vel: Vector3<f64>,
    /// Acceleration [m/s²].
    pub acc: Vector3<f64>,
}

/// The stream around one kineme (or around a hover, for class 0).
#[derive(Debug, Clone)]
pub(crate) struct Stream {
    /// Walk that ends, at rest, at the kineme's start point at t = −hover; `None` if the window
    /// does not reach it.
    pub walk_before: Option<PiecewisePoly>,
    /// The kineme, `None` for class 0.
    pub kineme: Option<PiecewisePoly>,
    /// Kineme start and end points (equal for class 0).
    pub start: Point3<f64>,
    /// Kineme end point.
    pub end: Point3<f64>,
    /// Kineme duration T [s] (0 for class 0).
    pub t_exec_s: f64,
    /// Hover before the kineme [s].
    pub hover_before_s: f64,
    /// Hover after the kineme [s].
    pub hover_after_s: f64,
    /// Walk that starts, at rest, at the kineme's end point at t = T + hover.
    pub walk_after: Option<PiecewisePoly>,
}

impl Stream {
    /// State at time `t` (relative to the kineme start).
    pub fn state(&self, t: f64) -> StreamState {
        let rest = |p: Point3<f64>| StreamState {
            pos: p.coords,
            vel: Vector3::zeros(),
            acc: Vector3::zeros(),
        };
        let poly = |traj: &PiecewisePoly, local: f64| {
            let (i, tau) = traj.locate(local);
            let piece = &traj.pieces()[i];
            StreamState {
                pos: piece.eval(tau, 0),
                vel: piece.eval(tau, 1),
                acc: piece.eval(tau, 2),
            }
        };
        let h = self.hover_before_s;
        if t < -h {
            return match &self.walk_before {
                Some(w) => poly(w, t + h + w.duration()),
                None => rest(self.start),
            };
        }
        if t < 0.0 {
            return rest(self.start);
        }
        if t < self.t_exec_s {
            if let Some(k) = &self.kineme {
                return poly(k, t);
            }
        }
        let t_after = t - self.t_exec_s - self.hover_after_s;
        if t_after < 0.0 {
            return rest(self.end);
        }
        match &self.walk_after {
            Some(w) => poly(w, t_after),
            None => rest(self.end),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn walk_is_bounded_long_enough_and_rests_at_the_anchor() {
        let cfg = WalkSection::default();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let anchor = Point3::new(1.0, -2.0, 3.0);
        for reverse in [false, true] {
            let w = random_walk(&mut rng, anchor, 5.0, &cfg, reverse).unwrap();
            assert!(w.duration() >= 5.0);
            let t_anchor = if reverse { w.duration() } else { 0.0 };
            assert!((w.eval(t_anchor, 0) - anchor.coords).norm() < 1e-9);
            for d in 1..=2 {
                assert!(
                    w.eval(t_anchor, d).norm() < 1e-9,
                    "derivative {d} not zero at the anchor"
                );
            }
            for k in 0..=200 {
                let p = w.eval(w.duration() * k as f64 / 200.0, 0);
                // Waypoints are inside; the smooth path may overshoot them a little.
                assert!(
                    p.x > -6.5 && p.x < 6.5 && p.y > -6.5 && p.y < 6.5 && p.z > 0.0 && p.z < 7.5,
                    "{p}"
                );
            }
        }
    }

    #[test]
    fn transits_are_straight_legs_from_rest_to_rest_with_hovers_between() {
        let cfg = WalkSection {
            vertical_share: 0.5,
            ..WalkSection::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let anchor = Point3::new(0.5, 1.0, 4.0);
        let (mut vertical, mut hovers) = (0, 0);
        for reverse in [false, true] {
            for _ in 0..20 {
                let w = transit_walk(&mut rng, anchor, 8.0, &cfg, reverse).unwrap();
                assert!(w.duration() >= 8.0);
                let t_anchor = if reverse { w.duration() } else { 0.0 };
                assert!((w.eval(t_anchor, 0) - anchor.coords).norm() < 1e-9);
                for (i, piece) in w.pieces().iter().enumerate() {
                    let (a, b) = (piece.eval(0.0, 0), piece.eval(piece.duration, 0));
                    // every piece starts and ends at rest
                    for tau in [0.0, piece.duration] {
                        assert!(
                            piece.eval(tau, 1).norm() < 1e-9,
                            "piece {i} moves at its end"
                        );
                    }
                    if (b - a).norm() < 1e-12 {
                        hovers += 1;
                        let mid = piece.eval(piece.duration / 2.0, 0);
                        assert!((mid - a).norm() < 1e-12, "a hover that moves");
                        continue;
                    }
                    // a leg: every point on the chord between its ends
                    let u = (b - a).normalize();
                    for k in 1..10 {
                        let p = piece.eval(piece.duration * k as f64 / 10.0, 0) - a;
                        assert!((p - u * p.dot(&u)).norm() < 1e-9, "leg {i} leaves its line");
                    }
                    if (b - a).x.abs() < 1e-12 && (b - a).z.abs() < 1e-12 {
                        vertical += 1;
                    }
                }
            }
        }
        // about half the legs vertical, and hovers between them
        assert!(
            vertical > 20 && hovers > 20,
            "{vertical} vertical legs, {hovers} hovers"
        );
    }

    #[test]
    fn walk_draws_nothing_extra_without_transits() {
        let cfg = WalkSection::default();
        let anchor = Point3::new(0.0, 0.0, 3.0);
        let mut a = ChaCha8Rng::seed_from_u64(3);
        let mut b = ChaCha8Rng::seed_from_u64(3);
        let w1 = walk(&mut a, anchor, 4.0, &cfg, false).unwrap();
        let w2 = random_walk(&mut b, anchor, 4.0, &cfg, false).unwrap();
        assert_eq!(w1, w2);
        assert_eq!(a.random::<u64>(), b.random::<u64>());
    }

    #[test]
    fn reflection_stays_in_the_box() {
        assert_eq!(reflect(7.0, -6.0, 6.0), 5.0);
        assert_eq!(reflect(-6.5, -6.0, 6.0), -5.5);
        assert_eq!(reflect(30.0, -6.0, 6.0), -6.0);
        assert_eq!(reflect(1.0, -6.0, 6.0), 1.0);
    }
}
