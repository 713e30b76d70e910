//! `swarmsign demo`: one drone flies messages, others watch and decode them, all on loopback.
//!
//! Everything runs in this process, through the same code as on real vehicles:
//! - the **transmitter** is a simulated autopilot flown by [`crate::flight::fly`] with a script
//!   made from codebook messages (word → shape, level → size, direction → plane normal);
//! - each **receiver** is a second simulated autopilot, flown by `fly` too (take off, hover,
//!   watch), at the kinemes' height. Its camera looks along its body x axis. With a
//!   receiver-frame codebook every receiver looks north, `range` metres south of the kinemes'
//!   centre, at a bearing, and the messages are addressed to a receiver due south; with a
//!   world-frame codebook the receivers stand all around the centre, each yawed to face it, the
//!   messages are broadcast, and each listener turns what its camera saw into world directions
//!   with its own drone's attitude (ATTITUDE_QUATERNION from its autopilot);
//! - the **observation model** ([`crate::sim::observer`]) turns both true poses into what the
//!   receiver's estimator reports (camera frame, the dataset's noise, 30 Hz, latency, lost frames)
//!   and sends it as UDP JSON lines to the receiver's listener; with a camera
//!   ([`crate::sim::camera_observer`], `--camera`) each frame is rendered from the true poses
//!   and the transmitter's tag tracked in it instead of the noise model's draw;
//! - each **listener** is [`crate::receiver::listen`] on a UDP source with the shipped model.
//!
//! Run on a current-thread runtime with a paused clock (`swarmsign demo` does, unless
//! `--realtime`), every part steps on one simulated clock: time moves only when every task
//! waits, loopback datagrams arrive before it moves, and the observers draw their noise per frame.
//! A seed then gives the same readings on every run, whatever else the machine does.
//!
//! A kineme counts as decoded by a receiver when a report's segment overlaps the kineme's flight
//! time by more than half of the shorter of the two; it is correct when word, size level and
//! direction all match what was sent. Latency: from the end of the kineme's trajectory to the
//! report reaching the demo.

use std::fmt::Write as _;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

use crate::decoder::{BackendChoice, Decoder};
use crate::fence;
use crate::flight::route::SegmentKind;
use crate::flight::script::FlightScript;
use crate::flight::sizing::{response_error_m, response_of, sized_for};
use crate::flight::{fly, FlyOptions, SegmentFlown};
use crate::frames::ned_to_camera;
use crate::kineme::codebook::{Codebook, CodebookMessage, DirectionFrame};
use crate::kineme::KinemeSpec;
use crate::mav::link::LinkConfig;
use crate::mav::vehicle::{Vehicle, VehicleConfig};
use crate::mav::Flavour;
use crate::receiver::attitude::{CameraAttitude, CameraMount};
use crate::receiver::ego::EgoMotion;
use crate::receiver::sources::{self, Source};
use crate::receiver::{listen, ListenConfig, Report, Sinks};
use crate::sim::camera_observer::{CameraObserver, CameraSettings};
use crate::sim::observer::{self, Observer, ObserverConfig, WorldVehicle};
use crate::sim::{self, SimConfig, SimHandle};
use crate::traj::feasibility::VehicleLimits;
use crate::traj::feasibility::{gravity_ned, is_feasible, stretch_to_feasible};
use crate::traj::plan_kineme;

/// Height of the kinemes and of the receivers above their take-off spots (m).
const ALTITUDE_M: f64 = 1.3;
/// The paper's operating domain ends at this range (m).
pub const DOMAIN_RANGE_M: f64 = 6.0;
/// Longest kineme flown (s): the 12 s window must also hold non-kineme poses on both sides.
const MAX_KINEME_S: f64 = 11.0;
/// Distance of the receiver the messages are addressed to (m): it sets no direction (only its
/// bearing does), but it must lie in the codebook's operating range.
const NOMINAL_RECEIVER_RANGE_M: f64 = 4.0;

/// Settings of a demo.
#[derive(Debug, Clone)]
pub struct DemoConfig {
    /// Messages to send.
    pub messages: usize,
    /// Receivers' distances to the kinemes' centre (m), one receiver each.
    pub ranges_m: Vec<f64>,
    /// Seed of the message draw and of the observation noise.
    pub seed: u64,
    /// The decoder model.
    pub model: PathBuf,
    /// Which inference engine.
    pub backend: BackendChoice,
    /// The codebook.
    pub codebook: Codebook,
    /// The observation model (its seed is offset per receiver).
    pub observer: ObserverConfig,
    /// Firmware of the simulated autopilots.
    pub flavour: Flavour,
    /// Hover at each kineme's entry point before it is flown (s): the transmitter's preamble
    /// (see [`transmitter_script`]).
    pub hover_s: f64,
    /// Hover after each kineme (s), before the transit to the next.
    pub after_hover_s: f64,
    /// Write the poses each receiver decoded (what its estimator reported, its own motion taken
    /// out) to `DIR/rx{i}.jsonl` (replayable by `swarmsign listen --replay`; times share the
    /// summary's epoch).
    pub record: Option<PathBuf>,
    /// Vehicles that fly exactly what their controller commands, without the firmware's measured
    /// stray ([`crate::sim::SimConfig::ideal_vehicle`]): what the decoder makes of ideal kinemes.
    pub ideal_vehicle: bool,
    /// Read the transmitter from pixels: each receiver renders its camera's frames of the
    /// transmitter and tracks its tag ([`crate::sim::camera_observer`]) instead of the noise
    /// model; with `record`, the frames are kept too (`DIR/rx{i}_frames/`).
    pub camera: Option<CameraSettings>,
    /// What of each receiver's own motion its listener takes out, from its drone's telemetry
    /// ([`crate::receiver::ego`]).
    pub ego_motion: EgoMotion,
}

impl DemoConfig {
    /// The defaults: 6 messages, one receiver at 4 m, the shipped model and codebook.
    pub fn new(model: PathBuf) -> Self {
        Self {
            messages: 6,
            ranges_m: vec![4.0],
            seed: 1,
            model,
            backend: BackendChoice::Auto,
            codebook: Codebook::embedded(),
            observer: ObserverConfig::default(),
            flavour: Flavour::Px4,
            hover_s: 4.0,
            after_hover_s: crate::flight::message::AFTER_HOVER_S,
            record: None,
            ideal_vehicle: false,
            camera: None,
            ego_motion: EgoMotion::default(),
        }
    }

    /// `n` receivers evenly from 2 to 6 m (4 m for one).
    pub fn spread_ranges(n: usize) -> Vec<f64> {
        match n {
            0 => Vec::new(),
            1 => vec![4.0],
            _ => (0..n)
                .map(|i| 2.0 + 4.0 * i as f64 / (n - 1) as f64)
                .collect(),
        }
    }
}

/// Where a receiver sits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Placement {
    /// Distance to the kinemes' centre (m).
    pub range_m: f64,
    /// Bearing of the kinemes' centre from the camera axis, positive to the right (deg).
    pub bearing_deg: f64,
    /// The receiver's heading (deg, clockwise from north).
    pub heading_deg: f64,
    /// Take-off spot in the world frame (the transmitter's LOCAL_NED; m).
    pub origin_m: [f64; 3],
}

/// Where the receivers sit for a codebook whose directions are in `frame`. Receiver frame: all
/// look north, south of the centre, at 0°, +20°, -20°, +10°, -10° of bearing. World frame: the
/// first due south, the others evenly around the centre, each facing it.
pub fn placements(ranges_m: &[f64], frame: DirectionFrame) -> Vec<Placement> {
    const BEARINGS: [f64; 5] = [0.0, 20.0, -20.0, 10.0, -10.0];
    let n = ranges_m.len() as f64;
    ranges_m
        .iter()
        .enumerate()
        .map(|(i, &r)| match frame {
            DirectionFrame::Receiver => {
                let b = BEARINGS[i % BEARINGS.len()];
                let (s, c) = b.to_radians().sin_cos();
                Placement {
                    range_m: r,
                    bearing_deg: b,
                    heading_deg: 0.0,
                    origin_m: [-r * c, -r * s, 0.0],
                }
            }
            DirectionFrame::World => {
                // compass bearing of the receiver seen from the centre; it faces the other way
                let from_centre = 180.0 + 360.0 * i as f64 / n;
                let (s, c) = from_centre.to_radians().sin_cos();
                Placement {
                    range_m: r,
                    bearing_deg: 0.0,
                    heading_deg: (from_centre + 180.0).rem_euclid(360.0),
                    origin_m: [r * c, r * s, 0.0],
                }
            }
        })
        .collect()
}

/// A message and the duration it is flown in.
#[derive(Debug, Clone, PartialEq)]
pub struct Planned {
    /// The message.
    pub message: CodebookMessage,
    /// Kineme duration (s): the codebook's, or longer where the vehicle cannot fly it that fast.
    pub duration_s: f64,
}

/// The plane normal (NED) of a message for a receiver that looks north.
fn normal_ned(book: &Codebook, m: &CodebookMessage) -> Option<Vector3<f64>> {
    let north = ned_to_camera(&UnitQuaternion::identity()).inverse();
    book.normal_ned(m, &north).ok()
}

/// The duration a message is flown in by a `flavour` autopilot: the codebook's, stretched (plus
/// 2 %, rounded up to 0.1 s) where the vehicle's limits need it for the kineme sized for that
/// autopilot ([`crate::flight::sizing`]), and by [`RESPONSE_STEP_S`] steps more until the
/// kineme sized for the duration is feasible and the autopilot's modelled response stays within
/// [`kineme_response_budget_m`] of it; `None` if it needs more than [`MAX_KINEME_S`].
pub fn flyable_duration(
    book: &Codebook,
    m: &CodebookMessage,
    limits: &VehicleLimits,
    flavour: Flavour,
) -> Option<f64> {
    let spec = KinemeSpec::new(
        book.shape_of(&m.word).ok()?,
        book.levels_m[m.level],
        normal_ned(book, m)?,
        0.0,
        book.duration_s,
        Point3::new(0.0, 0.0, -ALTITUDE_M),
    )
    .ok()?;
    let model = response_of(flavour);
    let budget_m = kineme_response_budget_m(flavour);
    let traj = plan_kineme(&sized_for(&spec, &model).spec).ok()?;
    let stretch =
        stretch_to_feasible(&traj, limits, gravity_ned(), MAX_KINEME_S / book.duration_s)?;
    let mut d = if stretch.factor > 1.0 {
        (book.duration_s * stretch.factor * 1.02 * 10.0).ceil() / 10.0
    } else {
        book.duration_s
    };
    // and slow enough for the autopilot to follow within the budget, sized for that duration
    // (a kineme sized at another duration is planned at another size: it may need more)
    loop {
        let at_d = KinemeSpec {
            duration_s: d,
            ..spec.clone()
        };
        let traj = plan_kineme(&sized_for(&at_d, &model).spec).ok()?;
        if is_feasible(&traj, limits, gravity_ned()) && response_error_m(&traj, &model) <= budget_m
        {
            return Some(d);
        }
        d += RESPONSE_STEP_S;
        if d > MAX_KINEME_S {
            return None;
        }
    }
}

/// The most a demo kineme may come off its setpoints in its autopilot's modelled response (m),
/// whatever the forecast would allow: the simulated ArduPilot aborted seed 31's 28th message, a
/// 0.9 m spiral in 8 s, 0.51 m off (ArduCopter 4.5.7 SITL flew it 0.49 m off).
const RESPONSE_BUDGET_MAX_M: f64 = 0.35;
/// The estimate's 1-sigma the demo's kinemes leave room for (m): a vision-grade estimate.
const ESTIMATE_ROOM_SIGMA_M: f64 = 0.05;

/// The most a demo kineme may come off its setpoints in its `flavour` autopilot's modelled
/// response (m): what the transmitter's preflight forecast leaves under the default tracking
/// threshold for the vehicle's stray and [`ESTIMATE_ROOM_SIGMA_M`], at most
/// [`RESPONSE_BUDGET_MAX_M`] (PX4: 0.31 m, its stray taking 0.17 m; ArduPilot 0.35 m).
fn kineme_response_budget_m(flavour: Flavour) -> f64 {
    use crate::flight::estimate::{response_budget_m, STRAY_SIGMAS};
    response_budget_m(
        crate::flight::script::DEFAULT_TRACKING_ERROR_MAX_M,
        ESTIMATE_ROOM_SIGMA_M,
        STRAY_SIGMAS * crate::flight::sizing::stray_sigma_m(flavour),
    )
    .min(RESPONSE_BUDGET_MAX_M)
}
/// Steps in which a kineme is slowed to fit that budget (s).
const RESPONSE_STEP_S: f64 = 0.5;

/// The transmitter's flight script: take off, then one message step per message (transit to
/// the kineme's entry point, a preamble hover of `hover_s`, the kineme, a hover of
/// `after_hover_s`; see [`crate::flight::message`]); land. With a receiver-frame codebook the receivers all look
/// north, so every message is addressed to a receiver due south of the kinemes' centre, at
/// their height; with a world-frame codebook the messages are broadcast.
///
/// Without the preamble a transit straight into a kineme reads as part of it: in a recorded
/// demo, triangles with their lead-in chord were read as squares.
pub fn transmitter_script(
    messages: &[Planned],
    hover_s: f64,
    after_hover_s: f64,
    frame: DirectionFrame,
) -> String {
    let mut s = String::from(
        "[flight]\nname = \"demo transmitter\"\nframe = \"start\"\nstart = \"takeoff\"\n\
         end = \"land\"\nabort = \"land\"\nparams = \"skip\"\n\n",
    );
    let _ = writeln!(s, "[[step]]\ntype = \"takeoff\"\nalt_m = {ALTITUDE_M}\n");
    let receiver = match frame {
        DirectionFrame::Receiver => format!(
            "receiver_m = [{}, 0, {}]\n",
            -NOMINAL_RECEIVER_RANGE_M, -ALTITUDE_M
        ),
        DirectionFrame::World => String::new(),
    };
    for p in messages {
        let m = &p.message;
        let _ = writeln!(
            s,
            "[[step]]\ntype = \"message\"\nword = \"{}\"\nlevel = {}\ndirection = \"{}\"\n\
             {receiver}centre_m = [0, 0, {}]\nhover_s = {hover_s}\nafter_hover_s = {after_hover_s}\n\
             duration_s = {}\n",
            m.word,
            m.level,
            m.direction.name(),
            -ALTITUDE_M,
            p.duration_s,
        );
    }
    s
}

fn receiver_script(hover_s: f64, heading_deg: f64) -> String {
    format!(
        "[flight]\nname = \"demo receiver\"\nframe = \"start\"\nstart = \"takeoff\"\n\
         end = \"land\"\nabort = \"land\"\nparams = \"skip\"\nyaw_deg = {heading_deg}\n\n\
         [[step]]\ntype = \"takeoff\"\nalt_m = {ALTITUDE_M}\n\n\
         [[step]]\ntype = \"hover\"\nduration_s = {hover_s}\n"
    )
}

/// `n` flyable messages drawn without repetition (until the codebook is used up) by `seed`.
pub fn draw_messages(
    book: &Codebook,
    n: usize,
    seed: u64,
    limits: &VehicleLimits,
    flavour: Flavour,
) -> Vec<Planned> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let all: Vec<Planned> = book
        .all_messages()
        .into_iter()
        .filter_map(|message| {
            let duration_s = flyable_duration(book, &message, limits, flavour)?;
            Some(Planned {
                message,
                duration_s,
            })
        })
        .collect();
    if all.is_empty() {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let mut batch = all.clone();
        batch.shuffle(&mut rng);
        out.extend(batch.into_iter().take(n - out.len()));
    }
    out
}

/// One kineme as flown.
#[derive(Debug, Clone, Serialize)]
pub struct Sent {
    /// The message.
    pub message: CodebookMessage,
    /// Flight time of its trajectory (s since the demo's epoch).
    pub start_s: f64,
    /// End of its trajectory (s since the epoch).
    pub end_s: f64,
}

/// What one receiver made of one kineme.
#[derive(Debug, Clone, Serialize)]
pub struct KinemeOutcome {
    /// Index into the sent kinemes.
    pub sent: usize,
    /// The matching report, if any.
    pub decoded: Option<CodebookMessage>,
    /// Class, size level and direction all right.
    pub correct: bool,
    /// From the kineme's end to the report (s).
    pub latency_s: Option<f64>,
}

/// One receiver's results.
#[derive(Debug, Clone, Serialize)]
pub struct ReceiverResult {
    /// Where it was.
    pub placement: Placement,
    /// Per sent kineme.
    pub outcomes: Vec<KinemeOutcome>,
    /// Reports that matched no kineme.
    pub spurious: usize,
    /// Input counters of its listener.
    pub input: crate::receiver::input::InputStats,
}

impl ReceiverResult {
    /// Kinemes decoded (any reading).
    pub fn decoded(&self) -> usize {
        self.outcomes.iter().filter(|o| o.decoded.is_some()).count()
    }

    /// Kinemes decoded exactly.
    pub fn correct(&self) -> usize {
        self.outcomes.iter().filter(|o| o.correct).count()
    }

    /// Kinemes whose direction was read right (whatever the word and level), of `sent`.
    pub fn directions_right(&self, sent: &[Sent]) -> usize {
        self.outcomes
            .iter()
            .filter(|o| {
                o.decoded
                    .as_ref()
                    .is_some_and(|d| d.direction == sent[o.sent].message.direction)
            })
            .count()
    }

    /// Latencies of the decoded kinemes (s).
    pub fn latencies(&self) -> Vec<f64> {
        self.outcomes.iter().filter_map(|o| o.latency_s).collect()
    }
}

/// The demo's result.
#[derive(Debug, Clone, Serialize)]
pub struct DemoResult {
    /// Kinemes flown.
    pub sent: Vec<Sent>,
    /// Messages the script held.
    pub planned: usize,
    /// The transmitter's flight outcome.
    pub flight: String,
    /// Per receiver.
    pub receivers: Vec<ReceiverResult>,
    /// Information per message: log2 of the messages the codebook can carry.
    pub bits_per_message: f64,
}

impl DemoResult {
    /// Mean time from one kineme's end to the next (s): the message period with the protocol's
    /// hovers and transits included. None with fewer than two messages.
    pub fn message_period_s(&self) -> Option<f64> {
        let (first, last) = (self.sent.first()?, self.sent.last()?);
        (self.sent.len() > 1).then(|| (last.end_s - first.end_s) / (self.sent.len() - 1) as f64)
    }

    /// Issue 13's demo target, the demo's pass mark: every planned message flown, and every
    /// receiver reads at least 99 % of them exactly with at most one spurious reading per 50
    /// messages (so 50 messages allow no miss and one spurious; fewer than 50 allow neither).
    pub fn meets_targets(&self) -> bool {
        let n = self.sent.len();
        n == self.planned
            && self
                .receivers
                .iter()
                .all(|r| 100 * r.correct() >= 99 * n && r.spurious <= n / 50)
    }
}

/// Events printed while the demo runs.
#[derive(Debug, Clone)]
pub enum Live {
    /// A kineme's trajectory ended.
    Sent(usize, CodebookMessage),
    /// A receiver reported a message.
    Decoded {
        /// Receiver index.
        receiver: usize,
        /// The report.
        report: Box<Report>,
        /// Seconds since the epoch at arrival.
        at_s: f64,
    },
}

/// Why the demo could not run.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The model could not be loaded.
    #[error("model {path}")]
    Model {
        /// The file.
        path: String,
        /// The cause (boxed: it is large, and errors travel in every Result).
        source: Box<crate::decoder::DecoderError>,
    },
    /// A sim, link or script failed before anything flew.
    #[error("{0}")]
    Setup(String),
    /// The transmitter's flight did not start.
    #[error("transmitter flight")]
    Flight(#[from] crate::flight::FlightError),
}

fn setup<E: std::fmt::Display>(what: &str) -> impl FnOnce(E) -> DemoError + '_ {
    move |e| DemoError::Setup(format!("{what}: {e}"))
}

struct Drone {
    sim: SimHandle,
    vehicle: Arc<Vehicle>,
}

async fn drone(demo: &DemoConfig, seed: u64) -> Result<Drone, DemoError> {
    let mut cfg = SimConfig::new(demo.flavour);
    cfg.seed = seed;
    cfg.ideal_vehicle = demo.ideal_vehicle;
    // set up for swarmsign, as `fly --dry-run` is (firmware_params/): the gains the transmitter
    // sizes its kinemes for
    cfg.params = crate::sim::autopilot::shipped_params(demo.flavour);
    let sim = sim::spawn(cfg).await.map_err(setup("starting a sim"))?;
    let vehicle = Vehicle::connect(VehicleConfig::new(LinkConfig::new(sim.companion_address())))
        .await
        .map_err(setup("connecting to a sim"))?;
    Ok(Drone {
        sim,
        vehicle: Arc::new(vehicle),
    })
}

/// Sends observer samples to a UDP listener as JSON lines.
fn udp_delivery(to: SocketAddr) -> std::io::Result<impl FnMut(crate::decoder::PoseSample) -> bool> {
    let sock = std::net::UdpSocket::bind("127.0.0.1:0")?;
    sock.set_nonblocking(true)?;
    Ok(move |s: crate::decoder::PoseSample| {
        let line = format!(
            "{}\n",
            serde_json::json!({"t": s.t_s, "p": s.position_m, "q": s.quat_wxyz})
        );
        // A full socket buffer loses the frame, as a congested link would.
        let _ = sock.send_to(line.as_bytes(), to);
        true
    })
}

/// The sent kineme of a flown segment, if it is one; `k` kinemes were flown before it.
fn kineme_sent(
    seg: &SegmentFlown,
    messages: &[Planned],
    k: usize,
    epoch: Instant,
) -> Option<(usize, Sent)> {
    let SegmentKind::Kineme(_) = seg.kind else {
        return None;
    };
    let secs = |t: Instant| t.saturating_duration_since(epoch).as_secs_f64();
    Some((
        k,
        Sent {
            message: messages[k].message.clone(),
            start_s: secs(seg.started),
            end_s: secs(seg.ended),
        },
    ))
}

/// Runs the demo; `on_live` sees each kineme sent and each report as it happens. Raising
/// `interrupt` (Ctrl-C) aborts the transmitter's flight (it lands) and ends the demo.
pub async fn run(
    cfg: &DemoConfig,
    interrupt: watch::Receiver<bool>,
    on_live: impl FnMut(Live) + Send,
) -> Result<DemoResult, DemoError> {
    let limits = VehicleLimits::default_quad();
    let (messages, script) = plan_transmission(cfg, &limits)?;
    let places = placements(&cfg.ranges_m, cfg.codebook.direction_frame);
    let decoders = load_decoders(cfg, places.len())?;
    let epoch = Instant::now();
    let tx = drone(cfg, cfg.seed).await?;
    let mut rig = ReceiverRig::new(receiver_hover_s(cfg, &messages))?;
    for (i, (place, decoder)) in places.iter().zip(decoders).enumerate() {
        rig.spawn(cfg, i, place, decoder, &tx, epoch, &limits)
            .await?;
    }
    let mut tally = Tally {
        epoch,
        sent: Vec::new(),
        arrivals: Vec::new(),
        on_live,
    };
    let flight = transmit(
        &tx, &script, &limits, interrupt, &messages, &mut rig, &mut tally,
    )
    .await?;
    let receivers = rig.finish(cfg, &places, &mut tally).await?;
    Ok(DemoResult {
        sent: tally.sent,
        planned: messages.len(),
        flight,
        receivers,
        bits_per_message: (cfg.codebook.all_messages().len() as f64).log2(),
    })
}

/// The messages to send, and the transmitter's script that flies them.
fn plan_transmission(
    cfg: &DemoConfig,
    limits: &VehicleLimits,
) -> Result<(Vec<Planned>, FlightScript), DemoError> {
    let messages = draw_messages(&cfg.codebook, cfg.messages, cfg.seed, limits, cfg.flavour);
    if messages.is_empty() {
        return Err(DemoError::Setup(
            "no codebook message is flyable within the vehicle limits".into(),
        ));
    }
    let script = FlightScript::with_codebook(
        &transmitter_script(
            &messages,
            cfg.hover_s,
            cfg.after_hover_s,
            cfg.codebook.direction_frame,
        ),
        "demo transmitter",
        PathBuf::from("."),
        cfg.codebook.clone(),
    )
    .map_err(setup("transmitter script"))?;
    Ok((messages, script))
}

/// One decoder per receiver, loaded before anything flies so that a bad model fails at once.
fn load_decoders(cfg: &DemoConfig, n: usize) -> Result<Vec<Decoder>, DemoError> {
    (0..n)
        .map(|_| {
            Decoder::load(&cfg.model, cfg.backend.clone()).map_err(|source| DemoError::Model {
                path: cfg.model.display().to_string(),
                source: Box::new(source),
            })
        })
        .collect()
}

/// How long the receivers hover: the whole transmission, with room to spare (they are stopped
/// when it is over).
fn receiver_hover_s(cfg: &DemoConfig, messages: &[Planned]) -> f64 {
    30.0 + messages
        .iter()
        .map(|p| p.duration_s + cfg.hover_s + 10.0)
        .sum::<f64>()
}

/// What the demo saw, in order, passed on to `on_live` as it happens.
struct Tally<F> {
    epoch: Instant,
    sent: Vec<Sent>,
    arrivals: Vec<(usize, Report, f64)>,
    on_live: F,
}

impl<F: FnMut(Live)> Tally<F> {
    fn segment_flown(&mut self, seg: &SegmentFlown, messages: &[Planned]) {
        if let Some((k, s)) = kineme_sent(seg, messages, self.sent.len(), self.epoch) {
            (self.on_live)(Live::Sent(k, s.message.clone()));
            self.sent.push(s);
        }
    }

    fn report(&mut self, receiver: usize, report: Report) {
        let at_s = self.epoch.elapsed().as_secs_f64();
        (self.on_live)(Live::Decoded {
            receiver,
            report: Box::new(report.clone()),
            at_s,
        });
        self.arrivals.push((receiver, report, at_s));
    }
}

/// The receiving drones: each hovers, watches the transmitter through its camera model and
/// decodes live; their reports come in on one channel.
struct ReceiverRig {
    hover_s: f64,
    stop_tx: watch::Sender<bool>,
    interrupt_tx: watch::Sender<bool>,
    reports_tx: Option<mpsc::UnboundedSender<(usize, Report)>>,
    reports: mpsc::UnboundedReceiver<(usize, Report)>,
    receivers: Vec<Receiver>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

/// One receiving drone and its tasks.
struct Receiver {
    drone: Drone,
    listener: tokio::task::JoinHandle<
        Result<crate::receiver::ListenSummary, crate::decoder::DecoderError>,
    >,
    flight:
        tokio::task::JoinHandle<Result<crate::flight::FlightSummary, crate::flight::FlightError>>,
}

impl ReceiverRig {
    fn new(hover_s: f64) -> Result<Self, DemoError> {
        let (reports_tx, reports) = mpsc::unbounded_channel();
        Ok(Self {
            hover_s,
            stop_tx: watch::channel(false).0,
            interrupt_tx: watch::channel(false).0,
            reports_tx: Some(reports_tx),
            reports,
            receivers: Vec::new(),
            tasks: Vec::new(),
        })
    }

    /// Starts receiver `i` at `place`: its drone and hover flight, its observer of the
    /// transmitter, its pose input and its live decoder.
    #[allow(clippy::too_many_arguments)]
    async fn spawn(
        &mut self,
        cfg: &DemoConfig,
        i: usize,
        place: &Placement,
        decoder: Decoder,
        tx: &Drone,
        epoch: Instant,
        limits: &VehicleLimits,
    ) -> Result<(), DemoError> {
        let d = drone(cfg, cfg.seed + 1 + i as u64).await?;
        let (ev_tx, ev_rx) = mpsc::channel(1024);
        let src = sources::start(
            &Source::Udp {
                bind: "127.0.0.1:0".into(),
            },
            ev_tx,
            epoch,
        )
        .await
        .map_err(setup("receiver pose input"))?;
        let to = src.local_addr.expect("a UDP source has an address");
        let transmitter = WorldVehicle {
            truth: tx.sim.truth(),
            origin_m: Vector3::zeros(),
        };
        let world = WorldVehicle {
            truth: d.sim.truth(),
            origin_m: Vector3::from(place.origin_m),
        };
        let mut ocfg = cfg.observer.clone();
        ocfg.seed = cfg.seed.wrapping_mul(1000) + i as u64;
        let deliver = udp_delivery(to).map_err(setup("observer output"))?;
        let kept_poses = match &cfg.record {
            Some(d) => Some(std::io::BufWriter::new(
                std::fs::File::create(d.join(format!("rx{i}.jsonl")))
                    .map_err(setup("pose recording"))?,
            )),
            None => None,
        };
        self.tasks.push(match &cfg.camera {
            None => observer::spawn(transmitter, world, Observer::new(ocfg), epoch, deliver),
            Some(camera) => {
                let frames = cfg.record.as_ref().map(|d| d.join(format!("rx{i}_frames")));
                let eyes = CameraObserver::new(ocfg, camera.clone(), frames.as_deref())
                    .map_err(setup("receiver camera"))?;
                observer::spawn(transmitter, world, eyes, epoch, deliver)
            }
        });
        self.tasks.push(src.task);
        let (chan_tx, mut chan_rx) = mpsc::unbounded_channel();
        let fwd = self
            .reports_tx
            .clone()
            .expect("receivers start before the transmission");
        self.tasks.push(tokio::spawn(async move {
            while let Some(r) = chan_rx.recv().await {
                let _ = fwd.send((i, r));
            }
        }));
        // The receiver's own attitude names world directions and, with its position, takes
        // its own motion out of what its camera sees.
        let mut lcfg = ListenConfig::new(cfg.codebook.clone());
        lcfg.camera = Some(CameraAttitude::Vehicle {
            state: d.vehicle.state(),
            mount: CameraMount::default(),
        });
        lcfg.ego_motion = cfg.ego_motion;
        lcfg.pose_latency_s = cfg.observer.latency_s;
        let stop = self.stop_tx.subscribe();
        let listener = tokio::spawn(async move {
            let sinks = Sinks {
                channel: Some(chan_tx),
                poses: std::sync::Mutex::new(kept_poses),
                ..Sinks::default()
            };
            listen(decoder, ev_rx, &sinks, &lcfg, stop).await
        });
        let vehicle = d.vehicle.clone();
        let script = FlightScript::from_toml_str(
            &receiver_script(self.hover_s, place.heading_deg),
            "demo receiver",
            ".".into(),
        )
        .map_err(setup("receiver script"))?;
        let limits = limits.clone();
        let opts = FlyOptions {
            interrupt: self.interrupt_tx.subscribe(),
            takeoff_timeout: Duration::from_secs(30),
            progress: None,
            preflight: None,
            mocap: None,
            csv_log: None,
            size_for_autopilot: true,
        };
        let flight =
            tokio::spawn(async move { fly(vehicle, &script, &limits, &fence::lab(), opts).await });
        self.receivers.push(Receiver {
            drone: d,
            listener,
            flight,
        });
        Ok(())
    }

    /// Stops every receiver, collects its last reports and scores it against what was sent.
    async fn finish<F: FnMut(Live)>(
        mut self,
        cfg: &DemoConfig,
        places: &[Placement],
        tally: &mut Tally<F>,
    ) -> Result<Vec<ReceiverResult>, DemoError> {
        // The last kineme's decode comes within a second of its end; the landing gave it time.
        let _ = self.stop_tx.send(true);
        let _ = self.interrupt_tx.send(true);
        let mut results = Vec::new();
        for (i, r) in std::mem::take(&mut self.receivers).into_iter().enumerate() {
            let summary = r
                .listener
                .await
                .map_err(|e| DemoError::Setup(format!("listener task: {e}")))?
                .map_err(|source| DemoError::Model {
                    path: cfg.model.display().to_string(),
                    source: Box::new(source),
                })?;
            r.flight.abort();
            drop(r.drone);
            while let Ok((j, report)) = self.reports.try_recv() {
                tally.report(j, report);
            }
            let mine: Vec<(Report, f64)> = tally
                .arrivals
                .iter()
                .filter(|(j, _, _)| *j == i)
                .map(|(_, r, at)| (r.clone(), *at))
                .collect();
            results.push(score_receiver(places[i], &tally.sent, &mine, summary.input));
        }
        for t in self.tasks {
            t.abort();
        }
        Ok(results)
    }
}

/// Flies the transmitter's script through the real `fly` path, tallying each kineme flown and
/// each receiver's report as they come; returns the flight's outcome.
async fn transmit<F: FnMut(Live)>(
    tx: &Drone,
    script: &FlightScript,
    limits: &VehicleLimits,
    interrupt: watch::Receiver<bool>,
    messages: &[Planned],
    rig: &mut ReceiverRig,
    tally: &mut Tally<F>,
) -> Result<String, DemoError> {
    // Only the receivers' own forwarders hold senders now: the channel closes with them.
    rig.reports_tx = None;
    let (progress_tx, mut progress_rx) = mpsc::unbounded_channel::<SegmentFlown>();
    let opts = FlyOptions {
        interrupt,
        takeoff_timeout: Duration::from_secs(30),
        progress: Some(progress_tx),
        preflight: None,
        mocap: None,
        csv_log: None,
        size_for_autopilot: true,
    };
    let vehicle = tx.vehicle.clone();
    let (s2, l2) = (script.clone(), limits.clone());
    let mut flight = tokio::spawn(async move { fly(vehicle, &s2, &l2, &fence::lab(), opts).await });
    let summary = loop {
        tokio::select! {
            biased; // fixed order: a lockstep run is repeatable
            res = &mut flight => break res,
            Some(seg) = progress_rx.recv() => tally.segment_flown(&seg, messages),
            Some((i, r)) = rig.reports.recv() => tally.report(i, r),
        }
    };
    while let Ok(seg) = progress_rx.try_recv() {
        tally.segment_flown(&seg, messages);
    }
    match summary {
        Ok(Ok(s)) => Ok(s.outcome.to_string()),
        Ok(Err(e)) => Err(DemoError::Flight(e)),
        Err(e) => Err(DemoError::Setup(format!("transmitter task: {e}"))),
    }
}

/// Overlap of two intervals over the shorter one's length.
fn overlap_fraction(a: (f64, f64), b: (f64, f64)) -> f64 {
    let ov = a.1.min(b.1) - a.0.max(b.0);
    let shorter = (a.1 - a.0).min(b.1 - b.0).max(1e-9);
    ov / shorter
}

/// Matches one receiver's reports to the kinemes sent.
pub fn score_receiver(
    placement: Placement,
    sent: &[Sent],
    reports: &[(Report, f64)],
    input: crate::receiver::input::InputStats,
) -> ReceiverResult {
    let mut used = vec![false; reports.len()];
    let outcomes = sent
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let hit = reports.iter().enumerate().find(|(j, (r, _))| {
                !used[*j]
                    && overlap_fraction((s.start_s, s.end_s), (r.message.start_s, r.message.end_s))
                        > 0.5
            });
            match hit {
                Some((j, (r, at))) => {
                    used[j] = true;
                    KinemeOutcome {
                        sent: k,
                        decoded: r.meaning.clone(),
                        correct: r.meaning.as_ref() == Some(&s.message),
                        latency_s: Some(at - s.end_s),
                    }
                }
                None => KinemeOutcome {
                    sent: k,
                    decoded: None,
                    correct: false,
                    latency_s: None,
                },
            }
        })
        .collect();
    ReceiverResult {
        placement,
        outcomes,
        spurious: used.iter().filter(|u| !**u).count(),
        input,
    }
}

fn reading(m: &CodebookMessage) -> String {
    format!("{} L{} {}", m.word, m.level, m.direction.name())
}

/// The closing tables: each message as sent and as each receiver read it; then per receiver
/// (range, bearing) decoded, correct, latency.
pub fn format_summary(r: &DemoResult) -> String {
    let mut s = String::new();
    let _ = write!(s, "{:>4}  {:<22}", "#", "sent");
    for i in 0..r.receivers.len() {
        let _ = write!(s, "  {:<28}", format!("rx{i} decoded"));
    }
    s.push('\n');
    for (k, sent) in r.sent.iter().enumerate() {
        let _ = write!(s, "{:>4}  {:<22}", k + 1, reading(&sent.message));
        for rx in &r.receivers {
            let o = &rx.outcomes[k];
            let cell = match (&o.decoded, o.latency_s) {
                (Some(m), Some(lat)) => format!(
                    "{} {} {:.2} s",
                    if o.correct { "ok " } else { "BAD" },
                    reading(m),
                    lat
                ),
                _ => "--- not decoded".to_string(),
            };
            let _ = write!(s, "  {cell:<28}");
        }
        s.push('\n');
    }
    let _ = writeln!(
        s,
        "transmitter: {} of {} messages flown, flight {}",
        r.sent.len(),
        r.planned,
        r.flight
    );
    let _ = writeln!(
        s,
        "{:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>9} {:>9} {:>10} {:>10}",
        "range_m",
        "bearing",
        "heading",
        "sent",
        "decoded",
        "correct",
        "direction",
        "spurious",
        "lat_mean_s",
        "lat_max_s"
    );
    for rx in &r.receivers {
        let lat = rx.latencies();
        let (mean, max) = if lat.is_empty() {
            ("–".to_string(), "–".to_string())
        } else {
            let mean = lat.iter().sum::<f64>() / lat.len() as f64;
            let max = lat.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (format!("{mean:.2}"), format!("{max:.2}"))
        };
        let _ = writeln!(
            s,
            "{:>8.1} {:>7.0}° {:>7.0}° {:>8} {:>8} {:>4} {:>3.0}% {:>4} {:>3.0}% {:>9} {:>10} {:>10}",
            rx.placement.range_m,
            rx.placement.bearing_deg,
            rx.placement.heading_deg,
            r.sent.len(),
            rx.decoded(),
            rx.correct(),
            100.0 * rx.correct() as f64 / r.sent.len().max(1) as f64,
            rx.directions_right(&r.sent),
            100.0 * rx.directions_right(&r.sent) as f64 / r.sent.len().max(1) as f64,
            rx.spurious,
            mean,
            max
        );
    }
    let inside: Vec<&ReceiverResult> = r
        .receivers
        .iter()
        .filter(|rx| rx.placement.range_m <= DOMAIN_RANGE_M)
        .collect();
    let readings = inside.len() * r.sent.len();
    if readings > 0 {
        let exact: usize = inside.iter().map(|rx| rx.correct()).sum();
        let mut lat: Vec<f64> = inside.iter().flat_map(|rx| rx.latencies()).collect();
        lat.sort_by(f64::total_cmp);
        let q = |f: f64| {
            lat.get(((lat.len() as f64 - 1.0) * f).round() as usize)
                .copied()
        };
        let _ = write!(
            s,
            "within {DOMAIN_RANGE_M} m: {exact} of {readings} readings exact ({:.1} %)",
            100.0 * exact as f64 / readings as f64
        );
        if let (Some(p50), Some(max)) = (q(0.5), q(1.0)) {
            let _ = write!(
                s,
                "; latency after the kineme's end: median {p50:.2} s, max {max:.2} s"
            );
        }
        s.push('\n');
    }
    if let Some(period) = r.message_period_s() {
        let _ = writeln!(
            s,
            "message rate: {:.3} bit/s ({:.2} bits a message, one every {period:.2} s with the \
             hovers and transits)",
            r.bits_per_message / period,
            r.bits_per_message
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn receiver(correct: usize, sent: usize, spurious: usize) -> ReceiverResult {
        ReceiverResult {
            placement: placements(&[4.0], DirectionFrame::Receiver)[0],
            outcomes: (0..sent)
                .map(|k| KinemeOutcome {
                    sent: k,
                    decoded: None,
                    correct: k < correct,
                    latency_s: None,
                })
                .collect(),
            spurious,
            input: Default::default(),
        }
    }

    #[test]
    fn the_pass_mark_is_99_percent_exact_and_one_spurious_reading_per_50_messages() {
        let book = Codebook::embedded();
        let message = book
            .message("orbit", 1, crate::kineme::codebook::Direction::Toward)
            .unwrap();
        let result = |n: usize, receivers: Vec<ReceiverResult>| DemoResult {
            sent: vec![
                Sent {
                    message: message.clone(),
                    start_s: 0.0,
                    end_s: 8.0,
                };
                n
            ],
            planned: 50,
            flight: "completed".into(),
            receivers,
            bits_per_message: 1.0,
        };
        assert!(result(50, vec![receiver(50, 50, 0), receiver(50, 50, 1)]).meets_targets());
        assert!(
            !result(50, vec![receiver(50, 50, 2)]).meets_targets(),
            "two spurious"
        );
        assert!(
            !result(50, vec![receiver(49, 50, 0)]).meets_targets(),
            "49 of 50 is 98 %"
        );
        assert!(
            !result(49, vec![receiver(49, 49, 0)]).meets_targets(),
            "a message not flown"
        );
        let mut ten = result(10, vec![receiver(10, 10, 1)]);
        ten.planned = 10;
        assert!(
            !ten.meets_targets(),
            "10 messages allow no spurious reading"
        );
        ten.receivers[0].spurious = 0;
        assert!(ten.meets_targets());
    }

    #[test]
    fn the_message_rate_counts_the_protocols_hovers() {
        let book = Codebook::embedded();
        let sent = [(2.0, 10.0), (17.0, 25.0), (32.0, 40.0)]
            .map(|(start_s, end_s)| Sent {
                message: book
                    .message("orbit", 1, crate::kineme::codebook::Direction::Toward)
                    .unwrap(),
                start_s,
                end_s,
            })
            .to_vec();
        let mut r = DemoResult {
            sent,
            planned: 3,
            flight: "completed".into(),
            receivers: Vec::new(),
            // 7 signed shapes x 4 levels x 6 directions + 2 sign-free ones x 4 x 3 axes
            bits_per_message: (book.all_messages().len() as f64).log2(),
        };
        assert_eq!(book.all_messages().len(), 192);
        assert_eq!(r.message_period_s(), Some(15.0));
        assert!(format_summary(&r)
            .contains("message rate: 0.506 bit/s (7.58 bits a message, one every 15.00 s"));
        r.sent.truncate(1);
        assert_eq!(r.message_period_s(), None);
        assert!(!format_summary(&r).contains("message rate"));
    }

    /// A codebook of 6 s kinemes on ArduPilot: every 0.9 m message gets a duration at which the
    /// kineme, sized for that duration, is feasible. (Sized at 6 s and stretched, then sized
    /// again at the longer duration, the 0.9 m rose came out larger and asked 247 deg/s of body
    /// rate against 220: the demo's transmitter was refused before it started.)
    #[test]
    fn a_flyable_duration_is_feasible_at_the_size_planned_for_it() {
        let mut book = Codebook::embedded();
        book.duration_s = 6.0;
        let limits = VehicleLimits::default_quad();
        let model = response_of(Flavour::ArduPilot);
        for m in book.all_messages().into_iter().filter(|m| m.level == 3) {
            let d = flyable_duration(&book, &m, &limits, Flavour::ArduPilot).expect("flyable");
            let spec = KinemeSpec::new(
                book.shape_of(&m.word).unwrap(),
                book.levels_m[m.level],
                normal_ned(&book, &m).unwrap(),
                0.0,
                d,
                Point3::new(0.0, 0.0, -ALTITUDE_M),
            )
            .unwrap();
            let traj = plan_kineme(&sized_for(&spec, &model).spec).unwrap();
            assert!(is_feasible(&traj, &limits, gravity_ned()), "{m:?} at {d} s");
        }
    }

    #[test]
    fn the_script_flies_every_message_inside_the_fence() {
        let book = Codebook::embedded();
        let limits = VehicleLimits::default_quad();
        let msgs = draw_messages(&book, 60, 3, &limits, Flavour::Px4);
        assert_eq!(msgs.len(), 60);
        // the slowest kineme still leaves non-kineme poses in a 12 s window
        assert!(msgs
            .iter()
            .all(|p| p.duration_s >= book.duration_s && p.duration_s <= MAX_KINEME_S));
        let script = FlightScript::from_toml_str(
            &transmitter_script(&msgs, 4.0, 0.7, DirectionFrame::Receiver),
            "t",
            ".".into(),
        )
        .unwrap();
        let route = crate::flight::route::plan_route(
            &script,
            nalgebra::Point3::new(0.0, 0.0, 0.2),
            &limits,
            &fence::lab(),
            Some(&response_of(Flavour::Px4)),
        );
        assert!(route.ok(), "{route}");
        let kinemes = route
            .segments
            .iter()
            .filter(|s| matches!(s.kind, SegmentKind::Kineme(_)))
            .count();
        assert_eq!(kinemes, 60);
        // each kineme is followed by the hover asked for
        for pair in route.segments.windows(2) {
            if matches!(pair[0].kind, SegmentKind::Kineme(_)) {
                assert_eq!(pair[1].kind, SegmentKind::Hover);
                assert!((pair[1].trajectory.duration() - 0.7).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn receivers_sit_at_their_range_and_bearing() {
        let p = placements(&DemoConfig::spread_ranges(3), DirectionFrame::Receiver);
        assert_eq!(p.len(), 3);
        for q in &p {
            let o = Vector3::from(q.origin_m);
            assert!((o.norm() - q.range_m).abs() < 1e-9);
            // seen from the receiver (looking north), the centre is at the bearing
            let bearing = (-o.y).atan2(-o.x).to_degrees();
            assert!((bearing - q.bearing_deg).abs() < 1e-9);
        }
        assert_eq!(p[0].range_m, 2.0);
        assert_eq!(p[2].range_m, 6.0);
    }

    fn sent(start: f64, end: f64, m: &CodebookMessage) -> Sent {
        Sent {
            message: m.clone(),
            start_s: start,
            end_s: end,
        }
    }

    #[test]
    fn reports_match_the_kineme_they_overlap() {
        let book = Codebook::embedded();
        let msgs: Vec<CodebookMessage> =
            draw_messages(&book, 2, 1, &VehicleLimits::default_quad(), Flavour::Px4)
                .into_iter()
                .map(|p| p.message)
                .collect();
        let report = |start: f64, end: f64, m: &CodebookMessage| Report {
            neighbour: 0,
            message: crate::decoder::Message {
                class_id: book.shape_of(&m.word).unwrap().class_id(),
                class_name: String::new(),
                probability: 0.9,
                size_m: 0.6,
                normal: [0.0, 0.0, 1.0],
                model_normal: [0.0, 0.0, 1.0],
                model_size_m: 0.6,
                start_s: start,
                end_s: end,
                window_start_s: 0.0,
            },
            meaning: Some(m.clone()),
            decoded_at_s: end + 0.3,
        };
        let s = vec![sent(10.0, 18.0, &msgs[0]), sent(30.0, 38.0, &msgs[1])];
        // first right, second read as the first message, one spurious report between
        let reports = vec![
            (report(10.2, 17.9, &msgs[0]), 18.4),
            (report(21.0, 24.0, &msgs[0]), 24.5),
            (report(30.1, 38.2, &msgs[0]), 38.9),
        ];
        let p = placements(&[4.0], DirectionFrame::Receiver)[0];
        let r = score_receiver(p, &s, &reports, Default::default());
        assert_eq!(r.decoded(), 2);
        assert_eq!(r.correct(), usize::from(msgs[0] == msgs[1]) + 1);
        assert_eq!(r.spurious, 1);
        assert!((r.outcomes[0].latency_s.unwrap() - 0.4).abs() < 1e-9);
    }
}
