//! Offboard kineme flight: flight scripts, the offline check, the 20 Hz streamer and the in-flight
//! monitors, wired together by [`fly`].
//!
//! The order of a flight, and why:
//! 1. On the mocap / vision bridge: wait for poses, set a global origin and home where the
//!    autopilot has none ([`origin`]), and wait until it fuses the poses. Judge the autopilot's
//!    position estimate against the tracking threshold ([`estimate`]): a kineme flight on an
//!    estimate that wanders as much as the threshold is refused.
//! 2. Plan every segment from the vehicle's real start point (the fence placed on the ground it
//!    starts from) and refuse before arming if any fails ([`route`]): an infeasible or
//!    fence-crossing kineme never arms the motors. Refuse a route whose tracking error forecast
//!    on this estimate and this firmware's lag exceeds its threshold ([`estimate::Forecast`]).
//!    Then check the autopilot's parameters against the firmware file (refuse or warn by
//!    policy).
//! 3. Arm and take off with the autopilot's own takeoff, or start from a pilot's hover.
//! 4. Stream hold setpoints for 2 s, then request OFFBOARD / GUIDED and confirm it from the
//!    heartbeat (PX4 refuses offboard without a setpoint stream); one retry after 2 s more.
//! 5. Fly each segment as planned from the one start point (kinemes where the script puts
//!    them, drift corrected rather than carried on), with the monitors checked every tick
//!    ([`monitor`]).
//! 6. End in a hold or a landing. An abort hovers, then runs the configured action; a pilot who
//!    takes over gets the vehicle at once and is never fought.

pub mod estimate;
pub mod log;
pub mod message;
pub mod monitor;
pub mod origin;
pub mod route;
pub mod script;
pub mod sizing;
pub mod stream;

use std::fmt;
use std::sync::Arc;
use std::time::Duration;

use nalgebra::Point3;
use tokio::sync::{mpsc, watch};
use tokio::time::{timeout, Instant};

use crate::fence::Geofence;
use crate::mav::params::{self, ParamEntry};
use crate::mav::telemetry::Landed;
use crate::mav::vehicle::{ParamChange, Vehicle, VehicleError};
use crate::mav::{Flavour, FlightMode};
use crate::traj::feasibility::VehicleLimits;
use monitor::{Abort, MonitorConfig};
use route::{plan_route, Route, SegmentKind};
use script::{AbortAction, FlightScript, ParamPolicy, Start};
use stream::{StreamerConfig, StreamerHandle, Target, TickStats};

/// The firmware files, embedded so that `fly` checks parameters from any directory.
pub fn firmware_params(flavour: Flavour) -> Vec<ParamEntry> {
    let (name, text) = match flavour {
        Flavour::Px4 => (
            "px4_offboard.params",
            include_str!("../../firmware_params/px4_offboard.params"),
        ),
        Flavour::ArduPilot => (
            "ardupilot_guided.parm",
            include_str!("../../firmware_params/ardupilot_guided.parm"),
        ),
    };
    params::parse_file_text(name, text).expect("embedded firmware parameter files parse")
}

/// The settings a firmware needs to fly on the mocap / vision bridge (`firmware_params/`).
pub fn mocap_params(flavour: Flavour) -> Vec<ParamEntry> {
    let (name, text) = match flavour {
        Flavour::Px4 => (
            "px4_mocap.params",
            include_str!("../../firmware_params/px4_mocap.params"),
        ),
        Flavour::ArduPilot => (
            "ardupilot_mocap.parm",
            include_str!("../../firmware_params/ardupilot_mocap.parm"),
        ),
    };
    params::parse_file_text(name, text).expect("embedded firmware parameter files parse")
}

/// Why a flight did not start.
#[derive(Debug, thiserror::Error)]
pub enum FlightError {
    /// The plan failed a check: nothing was armed.
    #[error("flight refused before it started: step {step} ({segment}): {reasons}")]
    Refused {
        /// Script step.
        step: usize,
        /// Segment label.
        segment: String,
        /// Why.
        reasons: String,
    },
    /// The position estimate is too coarse for the script's kinemes: nothing was armed.
    #[error("flight refused before it started: {0}")]
    EstimateTooCoarse(String),
    /// Parameters differ from the firmware file and the policy is to refuse.
    #[error(
        "flight refused before it started: {0} parameter(s) differ from the firmware file: {1}"
    )]
    Params(usize, String),
    /// No position telemetry to start from.
    #[error("no position telemetry from the autopilot within {0:?}")]
    NoPosition(Duration),
    /// The flight flies on a mocap / vision bridge that has no poses: nothing was armed.
    #[error("flight refused before it started: {0}")]
    NoExternalPose(String),
    /// The autopilot has no global origin or home and would not take one: nothing was armed.
    #[error("flight refused before it started: {0}")]
    NoOrigin(String),
    /// The vehicle is not in the state the script's start needs.
    #[error("cannot start: {0}")]
    BadStart(String),
    /// The flight armed the vehicle for its takeoff, then failed before offboard: the script's
    /// abort action ran, so that it is not left in the air.
    #[error("{cause}; after the takeoff the abort action ran: {action}")]
    AfterTakeoff {
        /// Why the flight did not go on.
        cause: Box<FlightError>,
        /// The abort action and whether the autopilot confirmed it.
        action: EndAction,
    },
    /// A vehicle action failed (arm, takeoff, mode change).
    #[error("{action} failed: {source}{}", said(autopilot_said))]
    Vehicle {
        /// What was attempted.
        action: &'static str,
        /// The cause.
        source: VehicleError,
        /// What the autopilot said (STATUSTEXT) while the action ran: its own reason.
        autopilot_said: Vec<String>,
    },
}

/// `; the autopilot said "A", "B"`, or nothing.
fn said(texts: &[String]) -> String {
    if texts.is_empty() {
        return String::new();
    }
    let quoted: Vec<String> = texts.iter().map(|t| format!("{t:?}")).collect();
    format!("; the autopilot said {}", quoted.join(", "))
}

/// Runs one vehicle action; a failure carries what the autopilot said while it ran (a refusal's
/// STATUSTEXT comes beside its COMMAND_ACK, so a little after it is waited for too).
async fn vehicle_action<T, E: Into<VehicleError>>(
    vehicle: &Vehicle,
    action: &'static str,
    run: impl std::future::Future<Output = Result<T, E>>,
) -> Result<T, FlightError> {
    let since = Instant::now();
    match run.await {
        Ok(v) => Ok(v),
        Err(e) => {
            tokio::time::sleep(Duration::from_millis(200)).await;
            Err(FlightError::Vehicle {
                action,
                source: e.into(),
                autopilot_said: vehicle.state().borrow().status_texts_since(since),
            })
        }
    }
}

impl fmt::Display for EndAction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.failure {
            None => write!(f, "{} (confirmed)", self.name),
            Some(why) => write!(f, "{} (NOT confirmed: {why})", self.name),
        }
    }
}

impl FlightError {
    /// True when the flight was refused (its plan, estimate, parameters or start state, or the
    /// autopilot denying an action): the exit status 2 of `fly` and `send`. False for errors
    /// of the link or the autopilot's silence (exit status 1).
    pub fn is_refusal(&self) -> bool {
        match self {
            Self::Refused { .. }
            | Self::EstimateTooCoarse(_)
            | Self::Params(..)
            | Self::NoExternalPose(_)
            | Self::NoOrigin(_)
            | Self::BadStart(_)
            // aborted after the takeoff, like an abort in flight
            | Self::AfterTakeoff { .. } => true,
            Self::NoPosition(_) => false,
            Self::Vehicle { source, .. } => match source {
                VehicleError::Command(c) => c.is_refusal(),
                VehicleError::NoSuchMode(..) | VehicleError::ModeNotConfirmed { .. } => true,
                _ => false,
            },
        }
    }
}

/// How the flight ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Every segment flew and the end action ran.
    Completed,
    /// A monitor or Ctrl-C stopped it; the abort action ran.
    Aborted(Abort),
    /// A pilot, the GCS or a lost link took it: the companion let go.
    HandedOff(Abort),
}

/// "completed", "aborted: WHY" or "handed off: WHY".
impl fmt::Display for Outcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Outcome::Completed => write!(f, "completed"),
            Outcome::Aborted(a) => write!(f, "aborted: {a}"),
            Outcome::HandedOff(a) => write!(f, "handed off: {a}"),
        }
    }
}

/// What `fly` reports.
#[derive(Debug)]
pub struct FlightSummary {
    /// The planned route.
    pub route: Route,
    /// How it ended.
    pub outcome: Outcome,
    /// Segments flown to their end.
    pub segments_flown: usize,
    /// Time from offboard to the end (s).
    pub offboard_s: f64,
    /// Streamer timing.
    pub ticks: TickStats,
    /// Planned vs actual.
    pub log: log::FlightLog,
    /// The action run at the end or on abort, and whether the autopilot confirmed it.
    pub end_action: Option<EndAction>,
    /// Parameters the flight changed for its own use (the takeoff's), each with whether it was
    /// put back: a flight leaves the autopilot's settings as it found them.
    pub params_restored: Vec<(ParamChange, bool)>,
    /// The position estimate as judged before arming.
    pub estimate: estimate::EstimateVerdict,
}

impl fmt::Display for FlightSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let total = self
            .route
            .segments
            .iter()
            .filter(|s| s.kind != SegmentKind::Takeoff)
            .count();
        writeln!(f, "flight '{}'", self.route.name)?;
        match &self.outcome {
            Outcome::Completed => writeln!(f, "  outcome      completed")?,
            Outcome::Aborted(a) => writeln!(f, "  outcome      ABORTED: {a}")?,
            Outcome::HandedOff(a) => writeln!(f, "  outcome      HANDED OFF: {a}")?,
        }
        writeln!(
            f,
            "  segments     {} of {} flown",
            self.segments_flown, total
        )?;
        writeln!(
            f,
            "  offboard     {:.1} s, {} setpoints at 20 Hz",
            self.offboard_s, self.ticks.sent
        )?;
        writeln!(
            f,
            "  timing       jitter p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms, missed ticks {}, bunched {}",
            self.ticks.jitter_quantile(0.5) * 1e3,
            self.ticks.jitter_quantile(0.99) * 1e3,
            self.ticks.jitter_quantile(1.0) * 1e3,
            self.ticks.missed,
            self.ticks.bunched
        )?;
        writeln!(
            f,
            "  tracking     max error {:.3} m, RMS {:.3} m",
            self.log.max_error_m(),
            self.log.rms_error_m()
        )?;
        writeln!(f, "  estimate     {}", self.estimate)?;
        for (change, ok) in &self.params_restored {
            let how = if *ok { "restored" } else { "NOT restored" };
            writeln!(f, "  parameter    {change} for the takeoff, {how}")?;
        }
        if let Some(action) = &self.end_action {
            writeln!(f, "  end          {action}")?;
        }
        Ok(())
    }
}

/// Run-time options of a flight.
pub struct FlyOptions {
    /// Raised (true) by Ctrl-C.
    pub interrupt: watch::Receiver<bool>,
    /// How long the autopilot's takeoff may take.
    pub takeoff_timeout: Duration,
    /// Where to report each segment flown to its end (the demo times its kinemes with it).
    pub progress: Option<mpsc::UnboundedSender<SegmentFlown>>,
    /// Where to report what a person should read before the vehicle arms (the estimate's
    /// accuracy against the script's thresholds).
    pub preflight: Option<mpsc::UnboundedSender<String>>,
    /// The mocap / vision bridge the estimate depends on (`fly --mocap-udp`): the flight is
    /// refused without its poses and aborts when they stop.
    pub mocap: Option<MocapWatch>,
    /// Where to write the flight log's CSV while the vehicle flies (see [`log::LiveCsv`]).
    pub csv_log: Option<std::path::PathBuf>,
    /// Plan each kineme at the size the autopilot's response flies at the size asked for
    /// ([`sizing`]; true by default in `fly` and `send`), or (false) at the size asked for.
    pub size_for_autopilot: bool,
}

/// A mocap / vision bridge as a flight watches it.
#[derive(Debug, Clone)]
pub struct MocapWatch {
    /// The bridge's status.
    pub status: watch::Receiver<crate::mocap::BridgeStatus>,
    /// No pose for this long aborts the flight.
    pub stale_after: Duration,
    /// The global origin to set when the autopilot has none (no GNSS): [`origin::DEFAULT_ORIGIN`]
    /// unless the user knows the site's.
    pub origin: crate::fence::GeoOrigin,
}

/// In flight, an estimate further than this from the poses (m) means the EKF no longer fuses
/// them. Between the last pose and the last LOCAL_POSITION_NED lie a few tens of milliseconds:
/// at a kineme's 1 m/s, a few centimetres.
pub const FUSION_GAP_MAX_M: f64 = 0.25;
/// Before arming, the estimate must hold within this of the poses (m) ...
pub const FUSION_GAP_ARM_M: f64 = 0.1;
/// ... for this many checks in a row, one every 100 ms ...
const FUSION_CHECKS: u32 = 5;
/// ... within this long of the first fresh pose.
const FUSION_WAIT: Duration = Duration::from_secs(5);

impl MocapWatch {
    /// How long since the bridge forwarded a pose (`None`: never).
    pub fn age(&self) -> Option<Duration> {
        self.status.borrow().last_forwarded.map(|t| t.elapsed())
    }

    /// How far the autopilot's estimate in `state` is from the last pose forwarded (m); `None`
    /// until both exist.
    pub fn fusion_gap_m(&self, state: &crate::mav::telemetry::VehicleState) -> Option<f64> {
        let pose = self.status.borrow().last_pose_m?;
        let estimate = state.position.as_ref()?.value.position_m;
        Some((estimate - pose).norm())
    }

    /// The abort when the poses are too old, or the autopilot's estimate has left them.
    pub fn check(&self, state: &crate::mav::telemetry::VehicleState) -> Result<(), Abort> {
        match self.age() {
            Some(a) if a <= self.stale_after => {}
            age => {
                return Err(Abort::ExternalPoseLost {
                    age,
                    max: self.stale_after,
                })
            }
        }
        match self.fusion_gap_m(state) {
            Some(gap_m) if gap_m > FUSION_GAP_MAX_M => Err(Abort::EstimateOffPoses {
                gap_m,
                max_m: FUSION_GAP_MAX_M,
            }),
            _ => Ok(()),
        }
    }
}

/// Waits (up to 3 s) until the bridge forwards poses; refuses the flight if it does not.
async fn check_mocap(vehicle: &Vehicle, opts: &FlyOptions) -> Result<(), FlightError> {
    let Some(m) = &opts.mocap else {
        return Ok(());
    };
    let mut status = m.status.clone();
    let fresh = |s: &crate::mocap::BridgeStatus| {
        s.last_forwarded
            .is_some_and(|t| t.elapsed() <= m.stale_after)
    };
    let ok = tokio::time::timeout(Duration::from_secs(3), status.wait_for(fresh))
        .await
        .is_ok_and(|r| r.is_ok());
    let s = m.status.borrow().clone();
    let line =
        format!(
        "mocap bridge: {} pose(s) forwarded, {} rejected, {} before the heartbeat; clock offset {}",
        s.forwarded,
        s.rejected,
        s.waited,
        s.offset_ns
            .map_or("not synced".to_string(), |o| format!("{:.3} s", o as f64 * 1e-9))
    );
    if let Some(tx) = &opts.preflight {
        let _ = tx.send(line.clone());
    }
    if !ok {
        return Err(FlightError::NoExternalPose(format!(
            "no fresh mocap / vision pose within 3 s ({line})"
        )));
    }
    // Without GNSS the autopilot needs an origin and a home before its modes work (before the
    // fusion check: an origin that moves the local frame would show there).
    let report = origin::ensure_origin_and_home(vehicle, &m.origin)
        .await
        .map_err(FlightError::NoOrigin)?;
    if let Some(tx) = &opts.preflight {
        let _ = tx.send(report.to_string());
    }
    // Arm only once the autopilot fuses the poses: its estimate must sit on them (PX4 armed
    // right after the first forwarded pose, before EKF2 had fused any).
    let mut gap = None;
    let fused = tokio::time::timeout(FUSION_WAIT, async {
        let mut agreeing = 0;
        while agreeing < FUSION_CHECKS {
            tokio::time::sleep(Duration::from_millis(100)).await;
            gap = m.fusion_gap_m(&vehicle.state().borrow());
            agreeing = match gap {
                Some(g) if g <= FUSION_GAP_ARM_M => agreeing + 1,
                _ => 0,
            };
        }
    })
    .await
    .is_ok();
    if fused {
        return Ok(());
    }
    let how_far = gap.map_or("no position estimate".to_string(), |g| {
        format!("its estimate is {g:.2} m from them")
    });
    Err(FlightError::NoExternalPose(format!(
        "the autopilot does not fuse the mocap / vision poses: after {} s {how_far} (needs <= \
         {FUSION_GAP_ARM_M:.2} m); check its settings (firmware_params/*_mocap.*) and that no \
         camera offset (PX4 EKF2_EV_POS_*, ArduPilot VISO_POS_*) is set",
        FUSION_WAIT.as_secs()
    )))
}

/// A segment streamed to its end.
#[derive(Debug, Clone)]
pub struct SegmentFlown {
    /// Index in the route.
    pub index: usize,
    /// Script step (1-based).
    pub step: usize,
    /// What it was.
    pub kind: SegmentKind,
    /// When its trajectory was handed to the streamer.
    pub started: Instant,
    /// When the streamer reported its end.
    pub ended: Instant,
}

async fn wait_position(vehicle: &Vehicle, within: Duration) -> Result<Point3<f64>, FlightError> {
    vehicle
        .wait_for(within, |s| s.position.is_some())
        .await
        .and_then(|s| s.position.map(|p| p.value.position_m))
        .ok_or(FlightError::NoPosition(within))
}

/// Checks the vehicle's parameters against the firmware files as the script's policy says;
/// returns those that differ, with the vehicle's values (none when skipped).
async fn check_params(
    vehicle: &Vehicle,
    policy: ParamPolicy,
    mocap: bool,
) -> Result<Vec<(String, f64)>, FlightError> {
    if policy == ParamPolicy::Skip {
        return Ok(Vec::new());
    }
    let flavour = vehicle.autopilot().flavour();
    let mut entries = firmware_params(flavour);
    if mocap {
        entries.extend(mocap_params(flavour));
    }
    let mismatches = params::check(&vehicle.params(), &entries)
        .await
        .map_err(|e| FlightError::Vehicle {
            action: "parameter check",
            source: VehicleError::Param(e),
            autopilot_said: Vec::new(),
        })?;
    if mismatches.is_empty() {
        return Ok(Vec::new());
    }
    let list: Vec<String> = mismatches
        .iter()
        .map(|m| match m.actual {
            Some(a) => format!("{} is {a} (want {})", m.name, m.wanted),
            None => format!("{} missing (want {})", m.name, m.wanted),
        })
        .collect();
    if policy == ParamPolicy::Refuse {
        return Err(FlightError::Params(mismatches.len(), list.join(", ")));
    }
    tracing::warn!(
        "parameters differ from the firmware file: {}",
        list.join(", ")
    );
    Ok(mismatches
        .iter()
        .filter_map(|m| Some((m.name.clone(), m.actual?)))
        .collect())
}

/// Reports the estimate's accuracy against the tracking threshold; refuses a kineme flight that
/// the estimate cannot meet.
async fn check_estimate(
    vehicle: &Vehicle,
    script: &FlightScript,
    opts: &FlyOptions,
) -> Result<estimate::EstimateVerdict, FlightError> {
    let verdict = estimate::survey(vehicle, script).await;
    tracing::info!("{verdict}");
    if let Some(tx) = &opts.preflight {
        let _ = tx.send(verdict.to_string());
    }
    match verdict {
        estimate::EstimateVerdict::TooCoarse { .. } => {
            Err(FlightError::EstimateTooCoarse(verdict.to_string()))
        }
        _ => Ok(verdict),
    }
}

/// Refuses a flight that would abort on its own tracking threshold on this estimate and this
/// firmware's response ([`estimate::Forecast`]): PX4 on GNSS passed the 1-sigma check with
/// 0.204 m, then aborted mid-kineme on 0.51 m; ArduPilot's GUIDED shaping carried a 0.9 m
/// spiral 0.49 m off its setpoints, where a forecast from the top speed and a lag said 0.15 m.
/// The response is the simulated autopilot's with the shipped parameters, but for those the
/// parameter check found `differing` on the vehicle (with `params = "skip"` none are read).
fn check_forecast(
    vehicle: &Vehicle,
    estimate: &estimate::EstimateVerdict,
    route: &Route,
    differing: &[(String, f64)],
    opts: &FlyOptions,
) -> Result<(), FlightError> {
    if !matches!(estimate, estimate::EstimateVerdict::Fits { .. }) {
        return Ok(());
    }
    let model = sizing::response_with(vehicle.autopilot().flavour(), differing);
    let worst = route
        .segments
        .iter()
        .filter(|s| s.kind != SegmentKind::Takeoff)
        .map(|s| (sizing::response_error_m(&s.trajectory, &model), s))
        .max_by(|a, b| a.0.total_cmp(&b.0));
    let Some((response_m, segment)) = worst else {
        return Ok(());
    };
    let name = format!("step {}'s {}", segment.step, segment.kind);
    let stray = sizing::stray_sigma_m(vehicle.autopilot().flavour());
    let Some(mut forecast) = estimate::Forecast::new(estimate, response_m, stray, name) else {
        return Ok(());
    };
    if forecast.aborts() {
        let budget = forecast.response_budget_m();
        forecast.slower = sizing::stretch_to_follow(&segment.trajectory, &model, budget)
            .map(|k| k * segment.trajectory.duration());
    }
    tracing::info!("{forecast}");
    if let Some(tx) = &opts.preflight {
        let _ = tx.send(forecast.to_string());
    }
    if forecast.aborts() {
        return Err(FlightError::EstimateTooCoarse(forecast.to_string()));
    }
    Ok(())
}

/// Whether the vehicle is where the script's start needs it: in the air for `start = "hover"`,
/// disarmed on the ground for a takeoff. Checked before the route is planned from its position:
/// planned from the ground, a hover start's kineme lies under the floor, and the refusal would
/// blame the fence.
fn check_start_state(vehicle: &Vehicle, script: &FlightScript) -> Result<(), FlightError> {
    let state = vehicle.state().borrow().clone();
    let on_ground = state.landed == Some(Landed::OnGround);
    match script.flight.start {
        Start::Hover if state.armed != Some(true) || on_ground => {
            Err(FlightError::BadStart(format!(
                "start = \"hover\" needs the vehicle armed and in the air, and it is {}: take \
                 off first (`send --takeoff ALT`, or a script whose first step is a takeoff)",
                if state.armed == Some(true) {
                    "armed on the ground"
                } else {
                    "disarmed"
                }
            )))
        }
        Start::Takeoff if state.armed == Some(true) => Err(FlightError::BadStart(
            "start = \"takeoff\" needs the vehicle disarmed on the ground".into(),
        )),
        _ => Ok(()),
    }
}

/// Arms and takes off (script start = takeoff; a pilot's hover was checked by
/// [`check_start_state`]); returns the point to start streaming from, and the parameters the
/// takeoff changed and put back.
async fn start_flight(
    vehicle: &Vehicle,
    script: &FlightScript,
    route: &Route,
    wait: Duration,
) -> Result<(Point3<f64>, Vec<(ParamChange, bool)>), FlightError> {
    let mut restored = Vec::new();
    let state = vehicle.state().borrow().clone();
    match script.flight.start {
        Start::Hover => {}
        Start::Takeoff => {
            let top = route.segments[0].trajectory.eval(f64::INFINITY, 0);
            let alt = (route.start_ned_m.z - top.z) as f32;
            if let Some(mode) = vehicle.autopilot().pre_arm_mode(state.mode) {
                vehicle_action(vehicle, "the mode to arm in", vehicle.set_mode(mode)).await?;
            }
            wait_armable(vehicle).await;
            vehicle_action(vehicle, "arm", vehicle.arm()).await?;
            // Judge the takeoff by the telemetry, not the ack: on a lossy link a retried takeoff
            // can be refused ("already taking off") while the first one is climbing.
            let started = Instant::now();
            let takeoff = vehicle.takeoff(alt).await;
            let arrived = vehicle
                .wait_for(wait, |s| {
                    s.position.as_ref().is_some_and(|p| {
                        (p.value.position_m.z - top.z).abs() < 0.15
                            && p.value.velocity_m_s.norm() < 0.25
                    })
                })
                .await;
            // Climbed or timed out, the firmware has read the takeoff's parameters: put the
            // pilot's values back before anything else can go wrong.
            if let Ok(changed) = &takeoff {
                restored = vehicle.restore_params(changed).await;
                for (c, ok) in &restored {
                    let how = if *ok { "restored" } else { "NOT restored" };
                    tracing::info!("takeoff: {c}, {how}");
                }
            }
            match (arrived, takeoff) {
                (Some(_), _) => {}
                (None, Err(source)) => {
                    return Err(FlightError::Vehicle {
                        action: "takeoff",
                        source,
                        autopilot_said: vehicle.state().borrow().status_texts_since(started),
                    })
                }
                (None, Ok(_)) => {
                    return Err(FlightError::BadStart(format!(
                        "takeoff did not reach {alt:.2} m within {wait:?}"
                    )));
                }
            }
        }
    }
    Ok((
        wait_position(vehicle, Duration::from_secs(1)).await?,
        restored,
    ))
}

/// How long arming waits for the autopilot's pre-arm checks to pass.
const ARMABLE_WAIT: Duration = Duration::from_secs(20);

/// Waits, up to [`ARMABLE_WAIT`], until the autopilot says arming would pass (SYS_STATUS's
/// PREARM_CHECK health bit), where it says so at all: PX4 v1.16 refused an arm right after a
/// new global origin ("Preflight Fail: horizontal position unstable") and took one later. The
/// arm that follows a timeout carries the autopilot's reason.
async fn wait_armable(vehicle: &Vehicle) {
    if vehicle.state().borrow().prearm_ok != Some(false) {
        return;
    }
    tracing::info!("waiting up to {ARMABLE_WAIT:?} for the autopilot's pre-arm checks");
    vehicle
        .wait_for(ARMABLE_WAIT, |s| s.prearm_ok != Some(false))
        .await;
}

/// Waits for the streamer to report `id` done, an abort, or its end.
async fn wait_segment(streamer: &mut StreamerHandle, id: u64) -> Result<(), Abort> {
    loop {
        {
            let s = streamer.status.borrow_and_update();
            if let Some(a) = &s.abort {
                return Err(a.clone());
            }
            if s.done == Some(id) {
                return Ok(());
            }
            if s.stopped {
                return Err(Abort::LinkLost);
            }
        }
        if streamer.status.changed().await.is_err() {
            return Err(Abort::LinkLost);
        }
    }
}

/// The action run at the end of a flight or on its abort.
#[derive(Debug, Clone, PartialEq)]
pub struct EndAction {
    /// `land`, `hold` or `rtl`.
    pub name: String,
    /// Why the autopilot did not confirm it; `None` when it did.
    pub failure: Option<String>,
}

impl EndAction {
    /// The autopilot confirmed the action.
    pub fn confirmed(&self) -> bool {
        self.failure.is_none()
    }
}

/// Runs the end or abort action. A failure says when the autopilot last sent a heartbeat: after
/// "no COMMAND_ACK" the question is whether it is still there at all.
async fn run_action(vehicle: &Vehicle, action: AbortAction) -> EndAction {
    let result = match action {
        AbortAction::Hold => vehicle.hold().await,
        AbortAction::Rtl => vehicle.set_mode(FlightMode::ReturnToLaunch).await,
        AbortAction::Land => match vehicle.land().await {
            Ok(()) => Ok(()),
            Err(e) => Err(VehicleError::Command(e)),
        },
    };
    let failure = result.err().map(|e| {
        let state = vehicle.state().borrow().clone();
        let heartbeat = match state.last_heartbeat {
            _ if state.link_lost => "the autopilot's heartbeat is gone".to_string(),
            Some(at) => format!(
                "the autopilot's last heartbeat came {:.1} s ago",
                at.elapsed().as_secs_f64()
            ),
            None => "no heartbeat ever came from the autopilot".to_string(),
        };
        let why = format!("{e}; {heartbeat}");
        tracing::error!("{action} failed: {why}");
        why
    });
    EndAction {
        name: action.to_string(),
        failure,
    }
}

/// Flies a script: see the module docs for the order. Returns `Err` only when the flight did not
/// start (nothing flew in offboard); every started flight ends in a [`FlightSummary`].
pub async fn fly(
    vehicle: Arc<Vehicle>,
    script: &FlightScript,
    limits: &VehicleLimits,
    fence: &Geofence,
    opts: FlyOptions,
) -> Result<FlightSummary, FlightError> {
    check_mocap(&vehicle, &opts).await?;
    let ground = wait_position(&vehicle, Duration::from_secs(5)).await?;
    check_start_state(&vehicle, script)?;
    // The estimate first: a coarse one also misplaces the start point the route is planned from.
    let estimate = check_estimate(&vehicle, script, &opts).await?;
    let fence = &fence_for_flight(&vehicle, script, fence, ground, &opts).await;
    let response = opts
        .size_for_autopilot
        .then(|| sizing::response_of(vehicle.autopilot().flavour()));
    let route = plan_checked(script, ground, limits, fence, response.as_ref())?;
    let differing = check_params(&vehicle, script.flight.params, opts.mocap.is_some()).await?;
    check_forecast(&vehicle, &estimate, &route, &differing, &opts)?;
    let (hover_point, params_restored) =
        match start_flight(&vehicle, script, &route, opts.takeoff_timeout).await {
            Ok(started) => started,
            Err(cause) => return Err(safe_after(&vehicle, script, cause).await),
        };
    let mut streamer = spawn_streamer(&vehicle, script, limits, fence, &opts, hover_point);
    if let Err(cause) = enter_offboard(&vehicle, &mut streamer).await {
        return Err(safe_after(&vehicle, script, cause).await);
    }
    let offboard_at = Instant::now();
    let (flown, outcome) = fly_segments(&route, &mut streamer, &opts).await;
    let offboard_s = offboard_at.elapsed().as_secs_f64();
    let end_action = finish(&vehicle, script, &route, &outcome, &mut streamer).await;
    let _ = streamer.target.send(Target::Stop);
    let (ticks, log) = streamer.join.await.unwrap_or_default();
    Ok(FlightSummary {
        route,
        outcome,
        segments_flown: flown,
        offboard_s,
        ticks,
        log,
        end_action,
        params_restored,
        estimate,
    })
}

/// The fence in this flight's local frame: heights above the ground are measured from the
/// take-off point's z, or for a hover start from home's (HOME_POSITION), or, with neither, from
/// z = 0. Said in the preflight lines.
async fn fence_for_flight(
    vehicle: &Vehicle,
    script: &FlightScript,
    fence: &Geofence,
    start: Point3<f64>,
    opts: &FlyOptions,
) -> Geofence {
    if fence.altitudes() == crate::fence::Altitudes::Local {
        return fence.clone();
    }
    let (ground_z, from) = match script.flight.start {
        Start::Takeoff => (Some(start.z), "the take-off point"),
        Start::Hover => (home_z(vehicle).await, "home"),
    };
    let line = match ground_z {
        Some(z) => format!("fence heights above the ground at local z {z:+.2} m ({from})"),
        None => "fence heights above local z 0: no home position to measure the ground by".into(),
    };
    tracing::info!("{line}");
    if let Some(tx) = &opts.preflight {
        let _ = tx.send(line);
    }
    fence.on_ground_at(ground_z.unwrap_or(0.0))
}

/// Home's local z, asked for when none came yet (HOME_POSITION is streamed slowly, if at all).
async fn home_z(vehicle: &Vehicle) -> Option<f64> {
    if vehicle.state().borrow().home_ned_m.is_none() {
        let _ = vehicle.request_message(origin::HOME_POSITION_ID).await;
    }
    vehicle
        .wait_for(Duration::from_secs(1), |s| s.home_ned_m.is_some())
        .await
        .and_then(|s| s.home_ned_m)
        .map(|h| h.value.z)
}

/// Waits, at most `limit`, until the vehicle is disarmed (or its heartbeat is gone); true when
/// it was. A flight on the mocap / vision bridge calls it before the bridge stops: after an
/// abort or a pilot's takeover the vehicle still flies on the poses (PX4 v1.16 SITL, left
/// without them when swarmsign exited at the start of its landing, drifted 1.3 to 4 m as its
/// estimate's accuracy grew to 17.8 m, and landed outside the fence).
pub async fn until_disarmed(vehicle: &Vehicle, limit: Duration) -> bool {
    vehicle
        .wait_for(limit, |s| s.armed == Some(false) || s.link_lost)
        .await
        .is_some()
}

/// A flight that failed before offboard: if it armed the vehicle for its own takeoff, the
/// script's abort action runs, so that the vehicle is never left in the air (or armed) by a
/// flight that gave up. A pilot's hover (start = "hover") was never ours and is left alone.
async fn safe_after(vehicle: &Vehicle, script: &FlightScript, cause: FlightError) -> FlightError {
    let armed = vehicle.state().borrow().armed == Some(true);
    if script.flight.start != Start::Takeoff || !armed {
        return cause;
    }
    tracing::error!("{cause}: running the abort action");
    let action = run_action(vehicle, script.flight.abort).await;
    FlightError::AfterTakeoff {
        cause: Box::new(cause),
        action,
    }
}

/// Plans every segment from the vehicle's real start point; refuses before arming if any fails.
fn plan_checked(
    script: &FlightScript,
    ground: Point3<f64>,
    limits: &VehicleLimits,
    fence: &Geofence,
    response: Option<&crate::sim::dynamics::VehicleModel>,
) -> Result<Route, FlightError> {
    let route = plan_route(script, ground, limits, fence, response);
    if let Some((seg, reasons)) = route.first_failure() {
        return Err(FlightError::Refused {
            step: seg.step,
            segment: seg.kind.to_string(),
            reasons: reasons.join("; "),
        });
    }
    Ok(route)
}

/// Starts the 20 Hz streamer holding `hover_point`, with the script's monitors.
fn spawn_streamer(
    vehicle: &Arc<Vehicle>,
    script: &FlightScript,
    limits: &VehicleLimits,
    fence: &Geofence,
    opts: &FlyOptions,
    hover_point: Point3<f64>,
) -> StreamerHandle {
    stream::spawn(
        StreamerConfig {
            vehicle: vehicle.clone(),
            fence: fence.clone(),
            monitor: MonitorConfig {
                tracking_error_max_m: script.flight.tracking_error_max_m,
                battery_min_pct: script.flight.battery_min_pct,
                telemetry_timeout: Duration::from_millis(500),
                braking_acc_m_s2: limits.braking_acc_m_s2,
            },
            interrupt: opts.interrupt.clone(),
            yaw_rad: script.flight.yaw_deg.to_radians(),
            mocap: opts.mocap.clone(),
            live_csv: opts.csv_log.as_deref().and_then(|path| {
                log::LiveCsv::create(path)
                    .inspect_err(|e| tracing::warn!("flight log {}: {e}", path.display()))
                    .ok()
            }),
        },
        hover_point,
    )
}

/// Switches to OFFBOARD / GUIDED once setpoints flow, and hands the monitors control. PX4
/// accepts OFFBOARD only after about a second of setpoints: stream 2 s first, and on a refusal
/// once more (a loaded link or CPU can starve the first second). On failure the streamer is
/// stopped and nothing flew.
async fn enter_offboard(
    vehicle: &Vehicle,
    streamer: &mut StreamerHandle,
) -> Result<(), FlightError> {
    let mut offboard = Ok(Ok(()));
    for _attempt in 0..2 {
        tokio::time::sleep(Duration::from_secs(2)).await;
        // The status borrow must end before the await: holding it would block the streamer.
        let abort = streamer.status.borrow().abort.clone();
        offboard = match abort {
            Some(a) => Err(a),
            None => Ok(vehicle.set_mode_offboard().await),
        };
        if !matches!(offboard, Ok(Err(_))) {
            break;
        }
    }
    let failure = match offboard {
        Ok(Ok(())) => {
            let _ = streamer.in_control.send(true);
            return Ok(());
        }
        Ok(Err(source)) => FlightError::Vehicle {
            action: "switch to offboard",
            source,
            autopilot_said: Vec::new(),
        },
        Err(abort) => FlightError::BadStart(format!("before offboard: {abort}")),
    };
    let _ = streamer.target.send(Target::Stop);
    let _ = (&mut streamer.join).await;
    Err(failure)
}

/// Flies the route's segments in order until the end or the first abort; returns how many
/// were flown to their end and how the flight ended.
async fn fly_segments(
    route: &Route,
    streamer: &mut StreamerHandle,
    opts: &FlyOptions,
) -> (usize, Outcome) {
    let mut flown = 0;
    for (id, seg) in route.segments.iter().enumerate() {
        if seg.kind == SegmentKind::Takeoff {
            continue;
        }
        let started = Instant::now();
        let _ = streamer.target.send(Target::Follow {
            id: id as u64,
            // As planned: one anchor per flight (the start point the route was planned from), so
            // kinemes are flown where the script puts them and drift is corrected, not carried
            // into the next segment (re-anchoring each one moved a circle 0.15 m off its centre
            // in PX4 SITL and reset the tracking error). Segments join end to start, so the
            // setpoint never jumps.
            trajectory: Arc::new(seg.trajectory.clone()),
        });
        match wait_segment(streamer, id as u64).await {
            Ok(()) => {
                flown += 1;
                if let Some(tx) = &opts.progress {
                    let _ = tx.send(SegmentFlown {
                        index: id,
                        step: seg.step,
                        kind: seg.kind.clone(),
                        started,
                        ended: Instant::now(),
                    });
                }
            }
            Err(abort) if abort.hands_off() => return (flown, Outcome::HandedOff(abort)),
            Err(abort) => return (flown, Outcome::Aborted(abort)),
        }
    }
    (flown, Outcome::Completed)
}

/// Runs the end of the flight: nothing after a hand-off, the script's abort action after an
/// abort, a hold or a landing after a completed route. Returns the action and whether the
/// autopilot confirmed it.
async fn finish(
    vehicle: &Vehicle,
    script: &FlightScript,
    route: &Route,
    outcome: &Outcome,
    streamer: &mut StreamerHandle,
) -> Option<EndAction> {
    match outcome {
        Outcome::HandedOff(_) => None,
        Outcome::Aborted(_) => {
            // The streamer hovers at the last good setpoint while the action takes over; it ends
            // itself once the heartbeat shows the new mode.
            let action = run_action(vehicle, script.flight.abort).await;
            let _ = timeout(Duration::from_secs(5), async {
                while !streamer.status.borrow().stopped {
                    if streamer.status.changed().await.is_err() {
                        break;
                    }
                }
            })
            .await;
            Some(action)
        }
        Outcome::Completed => {
            if let Some(last) = route.segments.last() {
                let end_point = last.trajectory.eval(f64::INFINITY, 0);
                let _ = streamer.target.send(Target::Hold(Point3::from(end_point)));
            }
            // The end action leaves offboard on purpose: no longer a reason to abort.
            let _ = streamer.in_control.send(false);
            let action = if script.ends_landed() {
                AbortAction::Land
            } else {
                AbortAction::Hold
            };
            let result = run_action(vehicle, action).await;
            // Once the heartbeat shows the end action's mode the autopilot reads no setpoints:
            // stop them then, not once the vehicle is down (ArduPilot 4.5.7 SITL got 4-5 s of
            // them in LAND). Until then they keep offboard's stream alive.
            if vehicle
                .wait_for(Duration::from_secs(5), |s| !s.is_companion_control())
                .await
                .is_some()
            {
                let _ = streamer.target.send(Target::Stop);
            }
            if action == AbortAction::Land {
                vehicle
                    .wait_for(Duration::from_secs(30), |s| {
                        s.landed == Some(Landed::OnGround) || s.armed == Some(false)
                    })
                    .await;
            }
            Some(result)
        }
    }
}
