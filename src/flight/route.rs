//! The whole flight planned offline: every step (and the transits between them) solved,
//! feasibility-checked and fence-checked with margin. `swarmsign check` prints this; `fly`
//! re-plans it from the vehicle's real start point and refuses to arm unless every step passes.

use std::fmt;

use nalgebra::{Point3, Vector3};

use super::message::{expand, Expansion};
use super::script::{FlightScript, Frame, StepSpec};
use super::sizing::{flown_size, resized, sized_for, MAX_CORRECTION};
use crate::fence::{FenceVerdict, Geofence};
use crate::kineme::KinemeSpec;
use crate::plan::{plan, PlanRequest};
use crate::sim::dynamics::VehicleModel;
use crate::traj::allocation::Allocation;
use crate::traj::feasibility::{self, FeasibilityReport, Limit, VehicleLimits};
use crate::traj::{minsnap, Piece, PiecewisePoly};

/// Bisection steps for the largest feasible size towards the sized one (1/64 of the way).
const SIZING_BISECTIONS: usize = 6;

/// What a planned segment does.
#[derive(Debug, Clone, PartialEq)]
pub enum SegmentKind {
    /// The autopilot's own takeoff (checked as a vertical climb).
    Takeoff,
    /// A straight transit.
    Transit,
    /// Holding position.
    Hover,
    /// A kineme (its spec, in LOCAL_NED).
    Kineme(Box<KinemeSpec>),
}

/// Names a segment the way `check` prints it ("kineme circle 0.90 m"), padded as asked.
impl fmt::Display for SegmentKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SegmentKind::Takeoff => f.pad("takeoff"),
            SegmentKind::Transit => f.pad("transit"),
            SegmentKind::Hover => f.pad("hover"),
            SegmentKind::Kineme(s) => f.pad(&format!("kineme {} {:.2} m", s.shape, s.size_m)),
        }
    }
}

/// One planned segment: a trajectory in LOCAL_NED and its verdicts.
#[derive(Debug, Clone)]
pub struct Segment {
    /// Script step number (1-based) that produced it.
    pub step: usize,
    /// What it does.
    pub kind: SegmentKind,
    /// The trajectory, LOCAL_NED, starting at t = 0.
    pub trajectory: PiecewisePoly,
    /// Dynamic feasibility.
    pub feasibility: FeasibilityReport,
    /// Fence containment (with the fence's margin).
    pub fence: FenceVerdict,
    /// That margin (m).
    pub fence_margin_m: f64,
    /// When the segment is refused, the smallest feasible duration (kinemes only).
    pub feasible_duration_s: Option<f64>,
    /// Other reasons to refuse it (a message's receiver out of range, for one).
    pub refusals: Vec<String>,
    /// A kineme planned at another size for the autopilot's response ([`super::sizing`]).
    pub sizing: Option<KinemeSizing>,
}

/// How a kineme's planned size was chosen for the autopilot's response.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinemeSizing {
    /// The size it means (m): what the autopilot should fly and receivers read.
    pub meant_m: f64,
    /// The size the response needs it planned at (m); the plan holds less where the vehicle's
    /// limits allow no more.
    pub wanted_m: f64,
    /// The size the response flies the plan at, as a receiver reads it (m; `None`: not
    /// measured).
    pub flown_m: Option<f64>,
}

/// A sized kineme whose response is predicted to read further off the size meant than this
/// share is flagged in the route: the codebook's levels are 0.15 m apart, 8 % of its 0.9 m.
pub const SIZING_WARNING: f64 = 0.05;

impl KinemeSizing {
    /// How far off the size meant the response reads it, as a share, where that is more than
    /// [`SIZING_WARNING`].
    pub fn off_by(&self) -> Option<f64> {
        let off = self.flown_m? / self.meant_m - 1.0;
        (off.abs() > SIZING_WARNING).then_some(off)
    }
}

impl Segment {
    /// Whether this segment may be flown.
    pub fn ok(&self) -> bool {
        self.feasibility.feasible() && self.fence.is_inside() && self.refusals.is_empty()
    }

    /// Why not, one line per reason.
    pub fn reasons(&self) -> Vec<String> {
        let mut out = self.refusals.clone();
        out.extend(self.feasibility.describe_violations());
        out.extend(self.fence.refusal(self.fence_margin_m));
        if let Some(t) = self.feasible_duration_s {
            out.push(format!("feasible with a duration of {t:.2} s or more"));
        }
        out
    }

    /// Smallest clearance to the fence [m], when proved inside.
    pub fn clearance_m(&self) -> Option<f64> {
        match self.fence {
            FenceVerdict::Inside {
                min_clearance_m, ..
            } => Some(min_clearance_m),
            _ => None,
        }
    }
}

/// The planned flight.
#[derive(Debug, Clone)]
pub struct Route {
    /// Script name.
    pub name: String,
    /// Where it starts (LOCAL_NED).
    pub start_ned_m: Point3<f64>,
    /// Segments in flight order.
    pub segments: Vec<Segment>,
    /// The message steps as worked out for this start: (step number, expansion).
    pub messages: Vec<(usize, Expansion)>,
}

impl Route {
    /// Whether every segment may be flown.
    pub fn ok(&self) -> bool {
        self.segments.iter().all(Segment::ok)
    }

    /// Total duration of the planned segments [s].
    pub fn duration_s(&self) -> f64 {
        self.segments.iter().map(|s| s.trajectory.duration()).sum()
    }

    /// The highest speed the companion's setpoints ask for [m/s] (the autopilot's own takeoff
    /// is not streamed).
    pub fn top_speed_m_s(&self) -> f64 {
        self.segments
            .iter()
            .filter(|s| s.kind != SegmentKind::Takeoff)
            .map(|s| s.feasibility.get(Limit::Speed).peak)
            .fold(0.0, f64::max)
    }

    /// The first refused segment and its reasons, for the error message.
    pub fn first_failure(&self) -> Option<(&Segment, Vec<String>)> {
        self.segments
            .iter()
            .find(|s| !s.ok())
            .map(|s| (s, s.reasons()))
    }
}

impl fmt::Display for Route {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "flight '{}' from [{:.2}, {:.2}, {:.2}] m NED: {} segments, {:.1} s",
            self.name,
            self.start_ned_m.x,
            self.start_ned_m.y,
            self.start_ned_m.z,
            self.segments.len(),
            self.duration_s()
        )?;
        for (step, e) in &self.messages {
            let n = e.spec.normal;
            write!(
                f,
                "  step {step}: message \"{} {} {}\" = {} {:.2} m in {:.1} s, normal [{:.2}, {:.2}, {:.2}] NED",
                e.message.word,
                e.message.level,
                e.message.direction.name(),
                e.spec.shape,
                e.spec.size_m,
                e.spec.duration_s,
                n[0],
                n[1],
                n[2],
            )?;
            match &e.receiver {
                Some(r) => write!(
                    f,
                    ", for the receiver at [{:.2}, {:.2}, {:.2}] m NED ({:.2} m away, bearing {:.0}°)",
                    r.ned_m.x, r.ned_m.y, r.ned_m.z, r.range_m, r.bearing_deg
                )?,
                None => write!(f, ", for every receiver (world frame)")?,
            }
            writeln!(f, ": transit, hover, kineme, hover")?;
        }
        writeln!(
            f,
            "  {:>4}  {:<22} {:>8} {:>9} {:>9} {:>9} {:>10}  ok",
            "step", "segment", "time s", "speed", "thrust g", "rate d/s", "clearance"
        )?;
        for s in &self.segments {
            let r = &s.feasibility;
            writeln!(
                f,
                "  {:>4}  {:<22} {:>8.2} {:>9.2} {:>9.2} {:>9.1} {:>10}  {}",
                s.step,
                s.kind,
                s.trajectory.duration(),
                r.get(Limit::Speed).peak,
                r.get(Limit::ThrustMax).peak,
                r.get(Limit::BodyRate).peak,
                s.clearance_m().map_or("-".into(), |c| format!("{c:.2} m")),
                if s.ok() { "yes" } else { "NO" }
            )?;
            if let (Some(z), SegmentKind::Kineme(spec)) = (s.sizing, &s.kind) {
                let reached = (spec.size_m - z.wanted_m).abs() < 5e-4;
                match (z.off_by(), z.flown_m) {
                    (Some(off), Some(flown)) => writeln!(
                        f,
                        "          warning: planned at {:.2} m, the autopilot's response flies it at \
                         {flown:.2} m, not the {:.2} m meant ({:+.0} %: {}): receivers may read \
                         another level",
                        spec.size_m,
                        z.meant_m,
                        off * 100.0,
                        if reached {
                            format!("no size within ±{:.0} % does", MAX_CORRECTION * 100.0)
                        } else {
                            "the vehicle's limits allow no larger correction".into()
                        }
                    )?,
                    _ if reached => writeln!(
                        f,
                        "          planned at {:.2} m so that the autopilot's response flies it at {:.2} m",
                        spec.size_m, z.meant_m
                    )?,
                    _ => writeln!(
                        f,
                        "          planned at {:.2} m, short of the {:.2} m at which the autopilot's response \
                         would fly it at {:.2} m: the vehicle's limits allow no more",
                        spec.size_m, z.wanted_m, z.meant_m
                    )?,
                }
            }
            if !s.ok() {
                for reason in s.reasons() {
                    writeln!(f, "          - {reason}")?;
                }
            }
        }
        Ok(())
    }
}

/// A trajectory that stays at `p` for `duration` seconds.
pub fn hover(p: Point3<f64>, duration: f64) -> PiecewisePoly {
    let mut coeffs = [[0.0; 9]; 3];
    for axis in 0..3 {
        coeffs[axis][0] = p[axis];
    }
    PiecewisePoly::new(vec![Piece { duration, coeffs }])
}

/// The fastest average speed of a transit (m/s): PX4's offboard response (a third of a second
/// behind, and its stray) carried paper_pattern.toml's 1.5 m goto in 2 s (0.75 m/s) 0.38 m off
/// its setpoints in the modelled response and 0.491 m off in the simulated PX4, a hair under the
/// 0.5 m threshold; the forecast wants 2.5 s.
const TRANSIT_SPEED_MAX_M_S: f64 = 0.5;

/// A straight rest-to-rest minimum-snap transit at a quarter of the speed limit on average (at
/// most [`TRANSIT_SPEED_MAX_M_S`]) and at least 2 s long: gentle near people, and far inside every
/// limit (stretched further if the vehicle's limits still bind).
pub fn transit(from: Point3<f64>, to: Point3<f64>, limits: &VehicleLimits) -> PiecewisePoly {
    let distance = (to - from).norm();
    if distance < 1e-3 {
        return hover(to, 0.5);
    }
    let average = (0.25 * limits.speed_max_m_s).min(TRANSIT_SPEED_MAX_M_S);
    let nominal = (distance / average).max(2.0);
    let traj = minsnap::solve(&[from, to], &[nominal]).expect("two distinct finite points solve");
    feasibility::stretch_to_feasible(&traj, limits, feasibility::gravity_ned(), 16.0)
        .map(|s| s.trajectory)
        .unwrap_or(traj)
}

fn checked(
    step: usize,
    kind: SegmentKind,
    trajectory: PiecewisePoly,
    limits: &VehicleLimits,
    fence: &Geofence,
) -> Segment {
    let feasibility = feasibility::check(&trajectory, limits, feasibility::gravity_ned());
    let verdict = fence.check_trajectory(&trajectory, fence.margin_m());
    Segment {
        step,
        kind,
        trajectory,
        feasibility,
        fence: verdict,
        fence_margin_m: fence.margin_m(),
        feasible_duration_s: None,
        refusals: Vec::new(),
        sizing: None,
    }
}

/// A kineme planned as `plan` does it (exact minimum snap, feasibility and fence gate).
fn kineme_segment(
    step: usize,
    spec: KinemeSpec,
    limits: &VehicleLimits,
    fence: &Geofence,
) -> Segment {
    let report = plan(&PlanRequest {
        spec: spec.clone(),
        limits: limits.clone(),
        fence: fence.clone(),
        allocation: Allocation::Proportional,
    })
    .expect("a validated kineme solves");
    Segment {
        step,
        kind: SegmentKind::Kineme(Box::new(spec)),
        trajectory: report.trajectory,
        feasibility: report.feasibility,
        fence: report.fence,
        fence_margin_m: fence.margin_m(),
        feasible_duration_s: report.feasible_duration_s,
        refusals: Vec::new(),
        sizing: None,
    }
}

/// [`kineme_segment`] of `spec` sized for `response` ([`super::sizing`]), or as planned. The
/// sizing never makes a feasible kineme infeasible: where the size the response needs breaks
/// a vehicle limit, the kineme is planned at the largest step towards it that keeps them all;
/// a kineme infeasible at the size asked for is refused at that size.
fn sized_kineme_segment(
    step: usize,
    spec: KinemeSpec,
    response: Option<&VehicleModel>,
    limits: &VehicleLimits,
    fence: &Geofence,
) -> Segment {
    let Some(model) = response else {
        return kineme_segment(step, spec, limits, fence);
    };
    let sized = sized_for(&spec, model);
    let wanted_m = sized.spec.size_m;
    let mut seg = kineme_segment(step, sized.spec, limits, fence);
    if !seg.feasibility.feasible() {
        let asked = kineme_segment(step, spec.clone(), limits, fence);
        if asked.feasibility.feasible() {
            // bisect on the share of the way from the asked size (feasible) to the wanted one
            let (mut good, mut low, mut high) = (asked, 0.0, 1.0);
            for _ in 0..SIZING_BISECTIONS {
                let share = (low + high) / 2.0;
                let size_m = spec.size_m + share * (wanted_m - spec.size_m);
                match resized(&spec, size_m).map(|s| kineme_segment(step, s, limits, fence)) {
                    Some(c) if c.feasibility.feasible() => (good, low) = (c, share),
                    _ => high = share,
                }
            }
            seg = good;
        } else {
            // refused whatever its size: named as the step asks for it
            return asked;
        }
    }
    let flown_m = match &seg.kind {
        SegmentKind::Kineme(planned) if planned.size_m != wanted_m => {
            flown_size(&spec, planned, model)
        }
        _ => sized.flown_m,
    };
    seg.sizing = Some(KinemeSizing {
        meant_m: sized.meant_m,
        wanted_m,
        flown_m,
    });
    seg
}

/// The start point of a segment.
fn start_of(seg: &Segment) -> Point3<f64> {
    Point3::from(seg.trajectory.eval(0.0, 0))
}

/// A kineme segment moved to start at `p`, planned and checked again there.
fn starting_at(seg: Segment, p: Point3<f64>, limits: &VehicleLimits, fence: &Geofence) -> Segment {
    let offset = p - start_of(&seg);
    let SegmentKind::Kineme(spec) = &seg.kind else {
        return seg;
    };
    if offset.norm() <= 1e-9 {
        return seg;
    }
    let mut moved_spec = (**spec).clone();
    moved_spec.centre_m = (Vector3::from(moved_spec.centre_m) + offset).into();
    let mut moved = kineme_segment(seg.step, moved_spec, limits, fence);
    moved.sizing = seg.sizing;
    moved
}

/// The end point of a segment.
fn end_of(seg: &Segment) -> Point3<f64> {
    Point3::from(seg.trajectory.eval(seg.trajectory.duration(), 0))
}

/// The fence verdict of a single point held at time `at_s`.
fn point_verdict(fence: &Geofence, p: Point3<f64>, at_s: f64) -> FenceVerdict {
    let clearance = fence.clearance(&p);
    if clearance >= fence.margin_m() {
        FenceVerdict::Inside {
            min_clearance_m: clearance,
            at_s,
            certified_min_m: clearance,
        }
    } else {
        FenceVerdict::Breach {
            at_s,
            point: p,
            by_m: fence.margin_m() - clearance,
            worst_by_m: fence.margin_m() - clearance,
        }
    }
}

/// Plans every step from `start` (LOCAL_NED: the ground point for a takeoff start, the hover
/// point otherwise). With `response` (the autopilot's, [`super::sizing`]) every kineme is
/// planned at the size that autopilot flies at the size the step asks for; without, as asked.
pub fn plan_route(
    script: &FlightScript,
    start: Point3<f64>,
    limits: &VehicleLimits,
    fence: &Geofence,
    response: Option<&VehicleModel>,
) -> Route {
    let origin = match script.flight.frame {
        Frame::Start => start.coords,
        Frame::LocalNed => Vector3::zeros(),
    };
    let mut here = start;
    let mut segments = Vec::new();
    let mut messages = Vec::new();
    for (i, step) in script.steps.iter().enumerate() {
        let n = i + 1;
        match step {
            StepSpec::Takeoff { alt_m } => {
                let top = start - Vector3::z() * *alt_m;
                let mut seg = checked(
                    n,
                    SegmentKind::Takeoff,
                    transit(here, top, limits),
                    limits,
                    fence,
                );
                // The autopilot flies the takeoff from the floor, which is the fence's own edge:
                // what the companion must prove is the hover point it starts streaming from.
                seg.fence = point_verdict(fence, top, seg.trajectory.duration());
                segments.push(seg);
                here = top;
            }
            StepSpec::Goto { pos_m } => {
                let target = Point3::from(Vector3::from(*pos_m) + origin);
                segments.push(checked(
                    n,
                    SegmentKind::Transit,
                    transit(here, target, limits),
                    limits,
                    fence,
                ));
                here = target;
            }
            StepSpec::Hover { duration_s } => {
                segments.push(checked(
                    n,
                    SegmentKind::Hover,
                    hover(here, *duration_s),
                    limits,
                    fence,
                ));
            }
            StepSpec::Kineme {
                shape,
                size_m,
                normal,
                angle_deg,
                duration_s,
                centre_m,
            } => {
                let spec_at = |centre: Point3<f64>| {
                    KinemeSpec::new(
                        *shape,
                        *size_m,
                        (*normal).into(),
                        angle_deg.to_radians(),
                        *duration_s,
                        centre,
                    )
                    .expect("validated with the script")
                };
                let spec = match centre_m {
                    Some(c) => spec_at(Point3::from(Vector3::from(*c) + origin)),
                    None => {
                        // Place the kineme so that its first waypoint is where the vehicle is.
                        let first = spec_at(Point3::origin()).waypoints()[0];
                        spec_at(here - first.coords)
                    }
                };
                let mut seg = sized_kineme_segment(n, spec, response, limits, fence);
                if centre_m.is_none() {
                    // sizing scales about the centre: the first waypoint moves with it
                    seg = starting_at(seg, here, limits, fence);
                }
                let entry = start_of(&seg);
                if (entry - here).norm() > 1e-6 {
                    segments.push(checked(
                        n,
                        SegmentKind::Transit,
                        transit(here, entry, limits),
                        limits,
                        fence,
                    ));
                }
                here = end_of(&seg);
                segments.push(seg);
            }
            StepSpec::Message(m) => {
                let centre = match m.centre_m {
                    Some(c) => Point3::from(Vector3::from(c) + origin),
                    None => here,
                };
                let e =
                    expand(m, &script.codebook, centre, origin).expect("validated with the script");
                // the kineme as sized: the transit and hover go to where it starts
                let mut seg = sized_kineme_segment(n, e.spec.clone(), response, limits, fence);
                seg.refusals = e.refusals.clone();
                let entry = start_of(&seg);
                segments.push(checked(
                    n,
                    SegmentKind::Transit,
                    transit(here, entry, limits),
                    limits,
                    fence,
                ));
                segments.push(checked(
                    n,
                    SegmentKind::Hover,
                    hover(entry, m.hover_s),
                    limits,
                    fence,
                ));
                here = end_of(&seg);
                segments.push(seg);
                if m.after_hover_s > 0.0 {
                    segments.push(checked(
                        n,
                        SegmentKind::Hover,
                        hover(here, m.after_hover_s),
                        limits,
                        fence,
                    ));
                }
                messages.push((n, e));
            }
            StepSpec::Land => {}
        }
    }
    Route {
        name: script.flight.name.clone(),
        start_ned_m: start,
        segments,
        messages,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn lab() -> Geofence {
        Geofence::from_toml_str(include_str!("../../configs/fences/lab.toml")).unwrap()
    }

    /// `s` planned from the origin for the default quadrotor in the lab, as asked.
    fn route_of(s: &FlightScript) -> Route {
        plan_route(
            s,
            Point3::origin(),
            &VehicleLimits::default_quad(),
            &lab(),
            None,
        )
    }

    fn script(steps: &str) -> FlightScript {
        let text =
            format!("[flight]\nname = \"t\"\n[[step]]\ntype = \"takeoff\"\nalt_m = 1.2\n{steps}");
        FlightScript::from_toml_str(&text, "t.toml", PathBuf::from(".")).unwrap()
    }

    #[test]
    fn segments_chain_without_jumps_and_pass() {
        let s = script(
            "[[step]]\ntype = \"goto\"\npos_m = [0.5, 0, -1.2]\n[[step]]\ntype = \"kineme\"\nshape = \"circle\"\nsize_m = 0.6\nnormal = [0, 1, 0]\nduration_s = 8\ncentre_m = [0, 0, -1.3]\n[[step]]\ntype = \"hover\"\nduration_s = 2\n",
        );
        let route = route_of(&s);
        assert!(route.ok(), "{route}");
        // takeoff, goto, transit to the kineme's entry, kineme, hover.
        assert_eq!(route.segments.len(), 5);
        for w in route.segments.windows(2) {
            let end = w[0].trajectory.eval(w[0].trajectory.duration(), 0);
            let start = w[1].trajectory.eval(0.0, 0);
            assert!((end - start).norm() < 1e-9, "jump between segments");
        }
    }

    #[test]
    fn kineme_crossing_the_fence_is_refused_with_reason() {
        let s = script(
            "[[step]]\ntype = \"kineme\"\nshape = \"square\"\nsize_m = 0.8\nnormal = [0, 1, 0]\nduration_s = 8\ncentre_m = [1.6, 0, -1.2]\n",
        );
        let route = route_of(&s);
        assert!(!route.ok());
        let (seg, reasons) = route.first_failure().unwrap();
        assert!(
            matches!(seg.kind, SegmentKind::Kineme(_)) || matches!(seg.kind, SegmentKind::Transit)
        );
        assert!(
            reasons.iter().any(|r| r.contains("leaves the fence")),
            "{reasons:?}"
        );
    }

    #[test]
    fn frame_start_shifts_everything_with_the_start_point() {
        let s = script("[[step]]\ntype = \"goto\"\npos_m = [0.5, 0.5, -1.0]\n");
        let a = route_of(&s);
        let b = plan_route(
            &s,
            Point3::new(0.1, -0.2, 0.2),
            &VehicleLimits::default_quad(),
            &lab(),
            None,
        );
        let end = |r: &Route| r.segments.last().unwrap().trajectory.eval(1e9, 0);
        assert!((end(&b) - end(&a) - Vector3::new(0.1, -0.2, 0.2)).norm() < 1e-9);
    }

    fn message(extra: &str) -> FlightScript {
        script(&format!(
            "[[step]]\ntype = \"message\"\nword = \"orbit\"\nlevel = 1\ndirection = \"right\"\n{extra}"
        ))
    }

    #[test]
    fn a_message_step_expands_into_transit_hover_kineme_hover() {
        let s = message("receiver_m = [-4, 0, -1.2]\nhover_s = 3\n");
        let start = Point3::new(0.2, 0.1, 0.0);
        let route = plan_route(&s, start, &VehicleLimits::default_quad(), &lab(), None);
        assert!(route.ok(), "{route}");
        let kinds: Vec<String> = route.segments[1..]
            .iter()
            .map(|g| format!("{}", g.kind))
            .collect();
        assert_eq!(kinds, ["transit", "hover", "kineme circle 0.60 m", "hover"]);
        assert!(route.segments[1..].iter().all(|g| g.step == 2));
        assert!((route.segments[2].trajectory.duration() - 3.0).abs() < 1e-12);
        // centred where the takeoff ended; a receiver due south sees east as its right
        let SegmentKind::Kineme(spec) = &route.segments[3].kind else {
            panic!("a kineme");
        };
        let top = start - Vector3::z() * 1.2;
        assert!((Point3::from(spec.centre_m) - top).norm() < 1e-9);
        assert!((Vector3::from(spec.normal) - Vector3::y()).norm() < 1e-9);
        let (step, e) = &route.messages[0];
        assert_eq!(*step, 2);
        assert!((e.receiver.unwrap().range_m - 4.0).abs() < 1e-9);
        let text = route.to_string();
        assert!(
            text.contains("message \"orbit 1 right\" = circle 0.60 m"),
            "{text}"
        );
    }

    #[test]
    fn message_steps_that_cannot_be_read_or_flown_are_refused_with_reason() {
        let limits = VehicleLimits::default_quad();
        let far = message("receiver_bearing_deg = 45\nreceiver_range_m = 6.8\n");
        let route = plan_route(&far, Point3::origin(), &limits, &lab(), None);
        let (seg, reasons) = route.first_failure().expect("refused");
        assert!(matches!(seg.kind, SegmentKind::Kineme(_)));
        assert!(
            reasons[0].contains("beyond") && reasons[0].contains("by 0.80 m"),
            "{reasons:?}"
        );
        let fast = message("receiver_m = [-4, 0, -1.2]\nduration_s = 1.5\n");
        let route = plan_route(&fast, Point3::origin(), &limits, &lab(), None);
        let (_, reasons) = route.first_failure().expect("refused");
        assert!(
            reasons
                .iter()
                .any(|r| r.contains("feasible with a duration of")),
            "{reasons:?}"
        );
        let outside = message("receiver_m = [-4, 0, -1.2]\ncentre_m = [1.9, 0, -1.2]\n");
        let route = plan_route(&outside, Point3::origin(), &limits, &lab(), None);
        let (_, reasons) = route.first_failure().expect("refused");
        assert!(
            reasons.iter().any(|r| r.contains("leaves the fence")),
            "{reasons:?}"
        );
    }

    #[test]
    fn sizing_never_makes_a_feasible_kineme_infeasible() {
        // a 0.6 m rose in 8 s, its plane facing east, is feasible as asked; a vehicle that takes
        // little of the feed-forward needs it planned much larger, which breaks the body-rate
        // limit
        let s = script(
            "[[step]]\ntype = \"message\"\nword = \"land\"\nlevel = 1\ndirection = \"right\"\n\
             receiver_bearing_deg = 180\nreceiver_range_m = 4\ncentre_m = [0, 0, -1.4]\n",
        );
        let sluggish = VehicleModel {
            feed_forward: 0.3,
            ..VehicleModel::default()
        };
        let limits = VehicleLimits::default_quad();
        let route = plan_route(&s, Point3::origin(), &limits, &lab(), Some(&sluggish));
        assert!(route.ok(), "{route}");
        let seg = route
            .segments
            .iter()
            .find(|s| matches!(s.kind, SegmentKind::Kineme(_)))
            .unwrap();
        let (SegmentKind::Kineme(spec), Some(z)) = (&seg.kind, seg.sizing) else {
            panic!("{route}");
        };
        assert_eq!(z.meant_m, 0.6);
        assert!(
            z.wanted_m > spec.size_m + 1e-4 && spec.size_m > 0.6,
            "planned {} m, wanted {} m",
            spec.size_m,
            z.wanted_m
        );
        // the step towards the wanted size stops within 1/64 of the way of the limit
        let further = resized(spec, spec.size_m + (z.wanted_m - 0.6) / 32.0).unwrap();
        let report = crate::plan::plan(&PlanRequest {
            spec: further,
            limits,
            fence: lab(),
            allocation: Allocation::Proportional,
        })
        .unwrap();
        assert!(!report.feasibility.feasible());
        assert!(
            route
                .to_string()
                .contains("the vehicle's limits allow no larger correction"),
            "{route}"
        );
    }

    #[test]
    fn sized_kinemes_chain_without_jumps() {
        // a sized kineme is larger or smaller than asked: its entry moves, and the transit and
        // hover before it must go there, a kineme placed by its first waypoint start there
        let px4 = crate::flight::sizing::response_of(crate::mav::Flavour::Px4);
        for steps in [
            "[[step]]\ntype = \"message\"\nword = \"ok\"\nlevel = 2\ndirection = \"toward\"\n\
             receiver_bearing_deg = 180\nreceiver_range_m = 4\ncentre_m = [0, 0, -1.4]\n",
            "[[step]]\ntype = \"kineme\"\nshape = \"square\"\nsize_m = 0.6\nnormal = [0, 1, 0]\nduration_s = 8\n",
            "[[step]]\ntype = \"kineme\"\nshape = \"square\"\nsize_m = 0.6\nnormal = [0, 1, 0]\nduration_s = 8\ncentre_m = [0, 0, -1.4]\n",
        ] {
            let s = script(steps);
            let route = plan_route(&s, Point3::origin(), &VehicleLimits::default_quad(), &lab(), Some(&px4));
            assert!(route.segments.iter().any(|s| s.sizing.is_some()), "{route}");
            for w in route.segments.windows(2) {
                let end = w[0].trajectory.eval(w[0].trajectory.duration(), 0);
                let start = w[1].trajectory.eval(0.0, 0);
                assert!((end - start).norm() < 1e-9, "{} then {}: a jump of {:.3} m", w[0].kind, w[1].kind, (end - start).norm());
            }
        }
    }
}
