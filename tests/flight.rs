//! Offboard kineme flights against the simulated autopilot over loopback UDP: a full script, the
//! refusals before arming, and every fault the flight must survive. After every flight the
//! companion's own `.tlog` is read back to prove that no setpoint outside the fence was sent.

mod common;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use nalgebra::{Point3, Vector3};
use tokio::sync::watch;
use tokio::time::Instant;

use swarmsign::fence::{self, Geofence};
use swarmsign::flight::monitor::Abort;
use swarmsign::flight::route::SegmentKind;
use swarmsign::flight::script::FlightScript;
use swarmsign::flight::{fly, FlightError, FlightSummary, FlyOptions, Outcome, SegmentFlown};
use swarmsign::mav::dialect::MavCmd;
use swarmsign::mav::frame::Decoder;
use swarmsign::mav::link::Impairment;
use swarmsign::mav::tlog::read_tlog;
use swarmsign::mav::vehicle::Vehicle;
use swarmsign::mav::{Flavour, FlightMode, MavMessage};
use swarmsign::sim::{self, Faults, SimConfig, SimHandle};
use swarmsign::traj::feasibility::VehicleLimits;

use common::{companion_config, limited};

/// A short flight: takeoff, hover, a 0.5 m circle in 5 s facing east, hover.
const SHORT: &str = r#"
[flight]
name = "test"
params = "skip"
tracking_error_max_m = 0.5
[[step]]
type = "takeoff"
alt_m = 1.0
[[step]]
type = "hover"
duration_s = 1
[[step]]
type = "kineme"
shape = "circle"
size_m = 0.5
normal = [0, 1, 0]
duration_s = 5
[[step]]
type = "hover"
duration_s = 1
"#;

struct Run {
    sim: SimHandle,
    vehicle: Arc<Vehicle>,
    tlog: PathBuf,
    interrupt: watch::Sender<bool>,
    _dir: tempfile::TempDir,
}

async fn start(flavour: Flavour, faults: Faults) -> Run {
    let mut cfg = SimConfig::new(flavour);
    cfg.faults = faults;
    start_sim(cfg).await
}

async fn start_sim(cfg: SimConfig) -> Run {
    // A lossy link needs more attempts per command, as a user of such a link would configure.
    let lossy = cfg.faults.link.loss_pct > 0.0;
    let attempts = if lossy { 8 } else { 3 };
    let dir = tempfile::tempdir().unwrap();
    let tlog = dir.path().join("companion.tlog");
    let sim = sim::spawn(cfg).await.unwrap();
    let mut vc = companion_config(&sim);
    vc.link.tlog = Some(tlog.clone());
    vc.command.attempts = attempts;
    if lossy {
        // On a lossy link two lost heartbeats in a row are common; a 3 s limit then trips on
        // scheduling jitter alone. Such a link's user allows several lost heartbeats.
        vc.link_lost_after = Duration::from_secs(5);
    }
    let vehicle = Arc::new(Vehicle::connect(vc).await.unwrap());
    let (interrupt, _) = watch::channel(false);
    Run {
        sim,
        vehicle,
        tlog,
        interrupt,
        _dir: dir,
    }
}

fn script(text: &str) -> FlightScript {
    FlightScript::from_toml_str(text, "test.toml", PathBuf::from(".")).unwrap()
}

async fn fly_script(run: &Run, text: &str) -> Result<FlightSummary, FlightError> {
    fly_script_sized(run, text, true).await
}

async fn fly_script_sized(
    run: &Run,
    text: &str,
    size_for_autopilot: bool,
) -> Result<FlightSummary, FlightError> {
    let opts = FlyOptions {
        interrupt: run.interrupt.subscribe(),
        takeoff_timeout: Duration::from_secs(20),
        progress: None,
        preflight: None,
        mocap: None,
        csv_log: None,
        size_for_autopilot,
    };
    fly(
        run.vehicle.clone(),
        &script(text),
        &VehicleLimits::default_quad(),
        &fence::lab(),
        opts,
    )
    .await
}

/// Every SET_POSITION_TARGET_LOCAL_NED the companion sent, with its tlog time (µs since epoch).
fn sent_setpoints(tlog: &Path) -> Vec<(u64, Point3<f64>)> {
    let mut decoder = Decoder::new();
    let mut out = Vec::new();
    for (t, raw) in read_tlog(tlog).unwrap() {
        for f in decoder.push(&raw) {
            if let (191, MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp)) =
                (f.header.component_id, &f.msg)
            {
                out.push((t, Point3::new(sp.x as f64, sp.y as f64, sp.z as f64)));
            }
        }
    }
    out
}

/// Commands the companion sent after `after_us`.
fn commands_after(tlog: &Path, after_us: u64) -> Vec<MavCmd> {
    let mut decoder = Decoder::new();
    let mut out = Vec::new();
    for (t, raw) in read_tlog(tlog).unwrap() {
        for f in decoder.push(&raw) {
            if let (191, MavMessage::COMMAND_LONG(c)) = (f.header.component_id, &f.msg) {
                if t > after_us {
                    out.push(c.command);
                }
            }
        }
    }
    out
}

fn assert_all_setpoints_inside(tlog: &Path, fence: &Geofence) {
    let sps = sent_setpoints(tlog);
    assert!(!sps.is_empty(), "the flight sent setpoints");
    for (_, p) in &sps {
        // f32 on the wire: allow its rounding.
        assert!(fence.clearance(p) > -1e-5, "setpoint {p} outside the fence");
    }
}

/// Waits until the companion has streamed in offboard for about `seconds` (the pre-stream is
/// 2 s at 20 Hz; ArduPilot is in GUIDED already during its takeoff, so the mode alone says
/// nothing).
async fn in_offboard_for(sim: &SimHandle, seconds: f64) {
    let count = ((2.0 + seconds) * 20.0) as u64;
    sim.wait_for(Duration::from_secs(30), |t| {
        t.mode == FlightMode::Offboard && t.setpoints_received >= count
    })
    .await
    .expect("the flight reached offboard");
}

/// Two flights in one test need more than the shared limit.
async fn limited_long<F: std::future::Future<Output = ()>>(f: F) {
    tokio::time::timeout(Duration::from_secs(90), f)
        .await
        .expect("test exceeded its time limit");
}

#[tokio::test(start_paused = true)]
async fn full_script_flies_to_the_end_on_px4_and_ardupilot() {
    full_script_flies_to_the_end(&[Flavour::Px4, Flavour::ArduPilot]).await
}

/// The same flight on the wall clock and a multi-threaded runtime, as `fly` runs it: only there
/// do the streamer's 20 Hz ticks meet a real scheduler (no bunched ticks).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wall_clock_full_script_flies_to_the_end_on_px4() {
    full_script_flies_to_the_end(&[Flavour::Px4]).await
}

async fn full_script_flies_to_the_end(flavours: &[Flavour]) {
    limited_long(async {
        for &flavour in flavours {
            let run = start(flavour, Faults::default()).await;
            let summary = fly_script(&run, SHORT).await.unwrap();
            assert_eq!(
                summary.outcome,
                Outcome::Completed,
                "{flavour:?}\n{summary}"
            );
            assert_eq!(summary.segments_flown, 3);
            assert!(summary.log.max_error_m() < 0.5, "{summary}");
            assert_eq!(summary.ticks.bunched, 0);
            common::assert_landing_confirmed(&summary);
            let truth = run.sim.truth().borrow().clone();
            assert!(truth.mode != FlightMode::Offboard, "not left in offboard");
            assert_all_setpoints_inside(&run.tlog, &fence::lab());
            // The flight leaves the autopilot's parameters as it found them, and says what it
            // changed: PX4's takeoff height (default 2.5 m) is the one it needs.
            // The estimate was judged before arming: the sim's is mocap-grade (ArduPilot on
            // GPS: by its receiver's GPS_RAW_INT).
            let estimate = summary.estimate.to_string();
            assert!(estimate.ends_with(": ok"), "{flavour:?}: {estimate}");
            if flavour == Flavour::Px4 {
                let restored: Vec<_> = summary
                    .params_restored
                    .iter()
                    .map(|(c, ok)| (c.name.as_str(), c.was, c.set_to, *ok))
                    .collect();
                assert_eq!(restored, [("MIS_TAKEOFF_ALT", 2.5, 1.0, true)], "{summary}");
                assert!(summary
                    .to_string()
                    .contains("MIS_TAKEOFF_ALT set to 1 (was 2.5)"));
                let now = run.vehicle.params().read("MIS_TAKEOFF_ALT").await.unwrap();
                assert_eq!(now.value, 2.5, "restored after the flight");
            } else {
                assert!(summary.params_restored.is_empty(), "{summary}");
            }
        }
    })
    .await;
}

/// ArduPilot: the first flight's landing leaves Copter in LAND, where it refuses to arm, so the
/// second flight must put it in GUIDED first; and the heading the script asks is held through
/// the kineme (ignoring the setpoints' yaw, Copter steers the nose along its path).
#[tokio::test(start_paused = true)]
async fn ardupilot_flies_twice_in_a_row_at_the_scripts_heading() {
    limited_long(async {
        let run = start(Flavour::ArduPilot, Faults::default()).await;
        let text = SHORT.replace("[flight]\n", "[flight]\nyaw_deg = 90\n");
        let (done, mut done_rx) = watch::channel(false);
        let mut truth = run.sim.truth();
        // The heading whenever the vehicle flies a moving setpoint (the kineme), in degrees.
        let headings = async move {
            let mut seen = Vec::new();
            loop {
                tokio::select! {
                    _ = done_rx.changed() => return seen,
                    r = truth.changed() => {
                        if r.is_err() { return seen; }
                        let t = truth.borrow();
                        let moving = t.last_setpoint.is_some_and(|s| s.target.velocity.norm() > 0.05);
                        if t.mode == FlightMode::Offboard && moving {
                            seen.push(t.attitude.euler_angles().2.to_degrees());
                        }
                    }
                }
            }
        };
        let flights = async {
            for flight in 1..=2 {
                let summary = fly_script(&run, &text)
                    .await
                    .unwrap_or_else(|e| panic!("flight {flight}: {e}"));
                assert_eq!(summary.outcome, Outcome::Completed, "flight {flight}\n{summary}");
                // Landed and disarmed, as the companion sees it (the next heartbeat).
                run.vehicle
                    .wait_for(Duration::from_secs(30), |s| s.armed == Some(false))
                    .await
                    .expect("landed and disarmed");
            }
            done.send(true).unwrap();
        };
        let (seen, ()) = tokio::join!(headings, flights);
        assert!(seen.len() > 100, "{} samples of the kineme", seen.len());
        let off = |y: f64| ((y - 90.0).rem_euclid(360.0) - 180.0).abs() - 180.0;
        let worst = seen.iter().map(|y| off(*y).abs()).fold(0.0, f64::max);
        assert!(worst < 5.0, "heading off 90 deg by up to {worst:.1} deg during the kinemes");
    })
    .await;
}

/// After a completed route the setpoints stop as soon as the heartbeat shows the landing, on
/// both firmwares (they went on until the vehicle was down: 4-5 s into ArduPilot's LAND).
#[tokio::test(start_paused = true)]
async fn setpoints_stop_when_the_landing_begins() {
    limited_long(async {
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let run = start(flavour, Faults::default()).await;
            let landing_seen = async {
                run.vehicle
                    .wait_for(Duration::from_secs(60), |s| {
                        s.mode == Some(FlightMode::Land)
                    })
                    .await
                    .expect("the heartbeat shows the landing");
                swarmsign::mav::tlog::now_us()
            };
            let (summary, seen_us) = tokio::join!(fly_script(&run, SHORT), landing_seen);
            let summary = summary.unwrap();
            assert_eq!(
                summary.outcome,
                Outcome::Completed,
                "{flavour:?}\n{summary}"
            );
            // one 50 ms tick may be on its way
            let late = sent_setpoints(&run.tlog)
                .into_iter()
                .filter(|(t, _)| *t > seen_us + 60_000)
                .count();
            assert_eq!(late, 0, "{flavour:?}: setpoints after the landing began");
        }
    })
    .await;
}

/// The autopilot killed mid-flight: the telemetry stops, the flight aborts, the landing gets no
/// answer, and the summary says that the autopilot has gone quiet (it said only "no
/// COMMAND_ACK after 3 attempts").
#[tokio::test(start_paused = true)]
async fn an_autopilot_killed_mid_flight_is_reported_as_silent() {
    limited(async {
        let run = start(Flavour::Px4, Faults::default()).await;
        let kill = async {
            in_offboard_for(&run.sim, 1.0).await;
            run.sim.kill();
        };
        let (summary, ()) = tokio::join!(fly_script(&run, SHORT), kill);
        let summary = summary.unwrap();
        assert!(
            matches!(
                summary.outcome,
                Outcome::Aborted(Abort::TelemetryStale { .. })
            ),
            "{summary}"
        );
        let end = summary.end_action.clone().expect("the abort action ran");
        let why = end.failure.expect("nobody confirmed it");
        assert!(
            why.contains("no COMMAND_ACK") && why.contains("the autopilot's last heartbeat came"),
            "{why}"
        );
        assert!(summary.to_string().contains("NOT confirmed: "), "{summary}");
    })
    .await;
}

/// A hover-start script (what `send` flies without --takeoff) on a vehicle still on the ground is
/// refused for that, before anything is planned from the ground (it was refused with a fence
/// breach: the kineme, planned from the ground, lay under the floor).
#[tokio::test(start_paused = true)]
async fn a_hover_start_on_the_ground_is_refused_as_landed_not_as_a_fence_breach() {
    limited(async {
        let run = start(Flavour::ArduPilot, Faults::default()).await;
        let hover_start = "[flight]\nname = \"t\"\nparams = \"skip\"\nstart = \"hover\"\nend = \"hold\"\n\
             [[step]]\ntype = \"kineme\"\nshape = \"circle\"\nsize_m = 0.5\nnormal = [0, 1, 0]\nduration_s = 6\n";
        let e = fly_script(&run, hover_start).await.unwrap_err();
        let text = e.to_string();
        assert!(e.is_refusal(), "{text}");
        assert!(
            text.contains("needs the vehicle armed and in the air, and it is disarmed")
                && !text.contains("fence"),
            "{text}"
        );
    })
    .await;
}

/// The fence's heights are above the ground the flight takes off from, not above local z = 0:
/// PX4 SITL's ground sat at z = +0.39 to +0.58 m, which cost a fixed fence a third of its
/// clearance. On ground at z = +0.6 m, a square at 0.8 m above it lies 0.2 m below the lab box's
/// floor at z = 0, and 0.5 m above a floor moved to the ground (the margin is 0.3 m).
#[tokio::test(start_paused = true)]
async fn fence_heights_are_above_the_take_off_ground() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.ground_z_m = 0.6;
        let run = start_sim(cfg).await;
        let low = "[flight]\nname = \"low\"\nparams = \"skip\"\n\
             [[step]]\ntype = \"takeoff\"\nalt_m = 1.1\n\
             [[step]]\ntype = \"kineme\"\nshape = \"square\"\nsize_m = 0.6\nnormal = [0, 1, 0]\nduration_s = 8\n";
        let summary = fly_script(&run, low).await.unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(summary.outcome, Outcome::Completed, "{summary}");
        common::assert_landing_confirmed(&summary);
        // In the local frame as it is, the same flight leaves the box through its floor.
        let local = fence::lab().with_altitudes(fence::Altitudes::Local);
        let lowest = summary
            .route
            .segments
            .iter()
            .filter(|s| matches!(s.kind, SegmentKind::Kineme(_)))
            .flat_map(|s| {
                let t = &s.trajectory;
                (0..=100).map(move |i| t.eval(t.duration() * i as f64 / 100.0, 0))
            })
            .map(|p| local.clearance(&Point3::from(p)))
            .fold(f64::INFINITY, f64::min);
        assert!(lowest < 0.3, "the kineme clears the unmoved floor by {lowest:.2} m");
    })
    .await;
}

/// A tracking abort's figure is the summary's largest error too: the sample that aborted is
/// logged (a summary said "max error 0.491 m" beside its abort "0.50 m exceeds 0.50 m").
#[tokio::test(start_paused = true)]
async fn a_tracking_abort_names_the_error_the_log_shows() {
    limited_long(async {
        let run = start(Flavour::Px4, Faults::default()).await;
        let tight = SHORT.replace("tracking_error_max_m = 0.5", "tracking_error_max_m = 0.3");
        let gust = async {
            let offboard = |t: &swarmsign::sim::SimTruth| {
                t.mode == FlightMode::Offboard && t.setpoints_received >= 70
            };
            if run
                .sim
                .wait_for(Duration::from_secs(30), offboard)
                .await
                .is_some()
            {
                run.sim
                    .push(Vector3::new(0.0, 3.0, 0.0), Duration::from_millis(500))
                    .await;
            }
        };
        let (summary, ()) = tokio::join!(fly_script(&run, &tight), gust);
        let summary = summary.unwrap_or_else(|e| panic!("{e}"));
        let Outcome::Aborted(Abort::TrackingError { error_m, max_m }) = summary.outcome else {
            panic!("{summary}");
        };
        let logged = summary.log.max_error_m();
        assert!(error_m > max_m && logged >= error_m - 1e-9, "{summary}");
        let aborting_row = summary
            .log
            .rows
            .iter()
            .any(|r| r.in_control && r.error_m().is_some_and(|e| (e - error_m).abs() < 1e-9));
        assert!(aborting_row, "the sample that aborted is in the log");
        let text = summary.to_string();
        assert!(
            text.contains(&format!("{error_m:.3} m exceeds 0.300 m")),
            "{text}"
        );
    })
    .await;
}

/// Kinemes are flown where the script puts them: a gust during the hover before the circle
/// pushes the vehicle aside, and the circle's setpoints are still the planned ones (each segment
/// used to be re-anchored on the vehicle's position at its start, which carried the push into
/// the kineme: PX4 SITL flew a circle 0.15 m off its centre).
#[tokio::test(start_paused = true)]
async fn a_kineme_is_flown_where_planned_after_a_gust() {
    limited(async {
        let run = start(Flavour::Px4, Faults::default()).await;
        let (progress, mut flown) = tokio::sync::mpsc::unbounded_channel::<SegmentFlown>();
        let opts = FlyOptions {
            interrupt: run.interrupt.subscribe(),
            takeoff_timeout: Duration::from_secs(20),
            progress: Some(progress),
            preflight: None,
            mocap: None,
            csv_log: None,
            size_for_autopilot: true,
        };
        let (plan, limits, lab) = (script(SHORT), VehicleLimits::default_quad(), fence::lab());
        let flight = fly(run.vehicle.clone(), &plan, &limits, &lab, opts);
        let gust = async {
            in_offboard_for(&run.sim, 0.3).await;
            run.sim
                .push(Vector3::new(0.0, 3.0, 0.0), Duration::from_millis(400))
                .await;
        };
        // The kineme's time span on the tlog's clock.
        let span = async {
            while let Some(seg) = flown.recv().await {
                if matches!(seg.kind, SegmentKind::Kineme(_)) {
                    let now_us = swarmsign::mav::tlog::now_us();
                    let ago_us = |i: Instant| (Instant::now() - i).as_micros() as u64;
                    return Some((now_us - ago_us(seg.started), now_us - ago_us(seg.ended)));
                }
            }
            None
        };
        let (summary, (), span) = tokio::join!(flight, gust, span);
        let summary = summary.unwrap();
        assert_eq!(summary.outcome, Outcome::Completed, "{summary}");
        let (from_us, to_us) = span.expect("the kineme was flown");
        let kineme = summary
            .route
            .segments
            .iter()
            .find(|s| matches!(s.kind, SegmentKind::Kineme(_)))
            .expect("a kineme in the route");
        let t = &kineme.trajectory;
        let planned: Vec<Vector3<f64>> = (0..=5000)
            .map(|k| t.eval(t.duration() * k as f64 / 5000.0, 0))
            .collect();
        let sent: Vec<_> = sent_setpoints(&run.tlog)
            .into_iter()
            .filter(|(t, _)| *t > from_us + 60_000 && *t + 60_000 < to_us)
            .collect();
        assert!(sent.len() > 50, "{} setpoints in the kineme", sent.len());
        let off_plan = |p: &Point3<f64>| {
            planned
                .iter()
                .map(|q| (p.coords - q).norm())
                .fold(f64::INFINITY, f64::min)
        };
        let worst = sent.iter().map(|(_, p)| off_plan(p)).fold(0.0, f64::max);
        assert!(
            worst < 0.005,
            "the circle's setpoints lie up to {worst:.3} m off the plan"
        );
    })
    .await;
}

/// A denied arm refuses the flight with the autopilot's own reason (its STATUSTEXT), on both
/// firmwares: "arm failed: ... denied" alone does not say what to fix.
#[tokio::test(start_paused = true)]
async fn a_denied_arm_refuses_the_flight_with_the_autopilots_reason() {
    limited_long(async {
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let faults = Faults {
                deny_arm: true,
                ..Faults::default()
            };
            let run = start(flavour, faults).await;
            let e = fly_script(&run, SHORT).await.unwrap_err();
            assert!(e.is_refusal(), "{flavour:?}: {e}");
            let text = e.to_string();
            assert!(
                text.starts_with("arm failed")
                    && text.contains("the autopilot said \"PreArm: simulated check failure\""),
                "{flavour:?}: {text}"
            );
        }
    })
    .await;
}

/// An estimate that passes the 1-sigma check can still make the flight abort on its own
/// threshold: PX4 on GNSS reported 0.204 m ("needs <= 0.250 m: ok") and aborted mid-kineme on
/// 0.51 m. The forecast (2.5 sigma plus the largest error of the autopilot's modelled response)
/// refuses it before arming; the same script on a mocap-grade estimate flies.
#[tokio::test(start_paused = true)]
async fn an_estimate_that_would_abort_its_own_threshold_is_refused_before_arming() {
    limited_long(async {
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.estimate_wander_m = 0.2;
        let run = start_sim(cfg).await;
        let err = fly_script(&run, SHORT).await.unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, FlightError::EstimateTooCoarse(_)), "{msg}");
        assert!(
            msg.contains("forecast") && msg.contains("would abort"),
            "{msg}"
        );
        assert!(!msg.contains("  "), "one sentence: {msg}");
        assert!(err.is_refusal());
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(!run.sim.truth().borrow().armed, "never armed");
        let fine = start(Flavour::Px4, Faults::default()).await;
        let summary = fly_script(&fine, SHORT)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(summary.outcome, Outcome::Completed, "{summary}");
    })
    .await;
}

/// The 0.9 m spiral flown in `duration_s`, for a receiver 4 m south; `params` the script's
/// parameter policy.
fn fast_spiral(duration_s: f64, params: &str) -> String {
    format!(
        "[flight]\nname = \"fast spiral\"\nframe = \"start\"\nstart = \"takeoff\"\nend = \"land\"\n\
         abort = \"land\"\nparams = \"{params}\"\n[[step]]\ntype = \"takeoff\"\nalt_m = 1.4\n\
         [[step]]\ntype = \"message\"\nword = \"search\"\nlevel = 3\ndirection = \"toward\"\n\
         receiver_bearing_deg = 180\nreceiver_range_m = 4\ncentre_m = [0, 0, -1.4]\nduration_s = {duration_s}\n"
    )
}

/// The duration a forecast refusal says would do (s).
fn duration_that_would_do(msg: &str) -> f64 {
    msg.split("`send --duration`: ")
        .nth(1)
        .and_then(|r| r.split(" s would do").next())
        .and_then(|d| d.parse().ok())
        .unwrap_or_else(|| panic!("no duration in: {msg}"))
}

/// The forecast leaves room for the vehicle's own stray. With the shipped parameter file the
/// codebook's 0.9 m spiral in 8 s (sized to 0.85 m for the receiver's fit) has a modelled response
/// 0.49 m off its setpoints, under the 0.5 m threshold; the simulated ArduPilot, straying as the
/// firmware did in SITL, flew it 0.503 m off and aborted mid-kineme (session 21). Now it is
/// refused before arming, saying the stray's share and a duration that would do; flown at that
/// duration it completes.
#[tokio::test(start_paused = true)]
async fn a_kineme_the_vehicles_stray_would_push_past_the_threshold_is_refused() {
    limited_long(async {
        let shipped = || {
            let mut cfg = SimConfig::new(Flavour::ArduPilot);
            cfg.params = swarmsign::sim::autopilot::shipped_params(Flavour::ArduPilot);
            cfg
        };
        let run = start_sim(shipped()).await;
        let err = fly_script(&run, &fast_spiral(8.0, "warn"))
            .await
            .unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, FlightError::EstimateTooCoarse(_)), "{msg}");
        assert!(
            msg.contains("kineme spiral") && msg.contains("stray") && msg.contains("would abort"),
            "{msg}"
        );
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(!run.sim.truth().borrow().armed, "never armed");
        let slower = duration_that_would_do(&msg).ceil();
        assert!((8.5..=12.0).contains(&slower), "{msg}");
        let run = start_sim(shipped()).await;
        let summary = fly_script(&run, &fast_spiral(slower, "warn"))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(summary.outcome, Outcome::Completed, "{summary}");
    })
    .await;
}

/// ArduCopter 4.5.7 SITL flew the codebook's 0.9 m spiral in 8 s 0.494 m off its setpoints, a
/// hair under the 0.5 m threshold, and the simulated ArduPilot 0.51 m off: it aborted. The
/// forecast from the route's top speed and a lag said 0.15 m and armed. Now the autopilot's
/// modelled response forecasts it. With its defaults (read by the parameter check: its
/// vertical acceleration a third of the shipped file's) the vehicle cannot follow it: refused
/// before arming, naming the kineme and a duration that would do, and flown at that duration
/// it completes. (With the shipped file: the test above.)
#[tokio::test(start_paused = true)]
async fn a_kineme_the_autopilot_cannot_follow_is_refused_with_a_duration_that_would_do() {
    limited_long(async {
        let defaults = start(Flavour::ArduPilot, Faults::default()).await;
        let err = fly_script(&defaults, &fast_spiral(8.0, "warn"))
            .await
            .unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, FlightError::EstimateTooCoarse(_)), "{msg}");
        assert!(
            msg.contains("kineme spiral") && msg.contains("would abort"),
            "{msg}"
        );
        let slower = duration_that_would_do(&msg).ceil();
        assert!((9.0..=13.0).contains(&slower), "{msg}");
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(!defaults.sim.truth().borrow().armed, "never armed");
        let defaults = start(Flavour::ArduPilot, Faults::default()).await;
        let summary = fly_script(&defaults, &fast_spiral(slower, "warn"))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(summary.outcome, Outcome::Completed, "{summary}");
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn a_gnss_grade_estimate_refuses_a_kineme_flight_before_arming() {
    limited_long(async {
        // PX4 reports its EKF's accuracy; ArduPilot on GPS reports its receiver's (it flew:
        // "ArduPilot gives no metres").
        for (flavour, source) in [
            (Flavour::Px4, "ESTIMATOR_STATUS"),
            (Flavour::ArduPilot, "GPS_RAW_INT"),
        ] {
            let mut cfg = SimConfig::new(flavour);
            cfg.estimate_wander_m = 0.5;
            let run = start_sim(cfg).await;
            let err = fly_script(&run, SHORT).await.unwrap_err();
            let msg = err.to_string();
            assert!(matches!(err, FlightError::EstimateTooCoarse(_)), "{msg}");
            // The figures: ~0.5 m reported against the 0.25 m that a 0.5 m threshold allows.
            assert!(msg.contains(source) && msg.contains("<= 0.250 m"), "{msg}");
            tokio::time::sleep(Duration::from_millis(300)).await;
            assert!(!run.sim.truth().borrow().armed, "never armed");
            assert!(sent_setpoints(&run.tlog).is_empty());
        }
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn offboard_without_a_setpoint_stream_is_refused_and_reported() {
    limited(async {
        let run = start(Flavour::Px4, Faults::default()).await;
        run.vehicle.arm().await.unwrap();
        run.vehicle.takeoff(1.0).await.unwrap();
        let err = run.vehicle.set_mode_offboard().await.unwrap_err();
        assert!(
            err.to_string().contains("rejected") || err.to_string().contains("not confirmed"),
            "{err}"
        );
        assert_ne!(run.sim.truth().borrow().mode, FlightMode::Offboard);
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn a_kineme_that_would_cross_the_fence_is_refused_before_arming() {
    limited(async {
        let run = start(Flavour::Px4, Faults::default()).await;
        let text = SHORT.replace(
            "duration_s = 5\n",
            "duration_s = 5\ncentre_m = [1.6, 0, -1.0]\n",
        );
        let err = fly_script(&run, &text).await.unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, FlightError::Refused { .. }), "{msg}");
        assert!(msg.contains("leaves the fence"), "{msg}");
        assert!(msg.contains("step 3 (transit)"), "{msg}");
        // A kineme too fast to fly is named as `check` prints it, never as Rust debug text.
        let fast = SHORT.replace("duration_s = 5\n", "duration_s = 0.8\n");
        let msg = fly_script(&run, &fast).await.unwrap_err().to_string();
        assert!(msg.contains("step 3 (kineme circle 0.50 m): "), "{msg}");
        assert!(!msg.contains("KinemeSpec") && !msg.contains('{'), "{msg}");
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(!run.sim.truth().borrow().armed, "never armed");
        assert!(sent_setpoints(&run.tlog).is_empty());
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn a_gust_towards_the_fence_aborts_before_the_vehicle_leaves_it() {
    limited(async {
        let run = start(Flavour::Px4, Faults::default()).await;
        // Hover 1.2 m from the north wall; a gust pushes north.
        let text = SHORT.replace(
            "[[step]]\ntype = \"hover\"\nduration_s = 1\n[[step]]\ntype = \"kineme\"",
            "[[step]]\ntype = \"goto\"\npos_m = [0.8, 0, -1.0]\n[[step]]\ntype = \"hover\"\nduration_s = 8\n[[step]]\ntype = \"kineme\"",
        );
        let sim = &run.sim;
        let gust = async {
            sim.wait_for(Duration::from_secs(20), |t| t.mode == FlightMode::Offboard && t.position_m.x > 0.75)
                .await;
            tokio::time::sleep(Duration::from_millis(500)).await;
            sim.push(Vector3::new(8.0, 0.0, 0.0), Duration::from_millis(1500)).await;
        };
        let (summary, _) = tokio::join!(fly_script(&run, &text), gust);
        let summary = summary.unwrap();
        match &summary.outcome {
            Outcome::Aborted(Abort::StoppingPointOutsideFence { .. }) | Outcome::Aborted(Abort::TrackingError { .. }) => {}
            other => panic!("expected an abort before the wall, got {other:?}\n{summary}"),
        }
        // Both reasons are raised only after the same tick's vehicle-inside-the-fence check passed
        // (monitor::check tests the position first), so the abort came while the vehicle was still
        // inside. What the gust does afterwards is physics: the sim keeps pushing for 1.5 s.
        assert!(summary.end_action.as_ref().is_some_and(|a| a.name == "land"));
        assert_all_setpoints_inside(&run.tlog, &fence::lab());
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn a_pilot_taking_over_gets_the_vehicle_at_once_and_is_never_fought() {
    limited(async {
        let run = start(Flavour::Px4, Faults::default()).await;
        let (sim, vehicle) = (&run.sim, run.vehicle.clone());
        let pilot = async {
            in_offboard_for(sim, 3.0).await;
            sim.pilot_set_mode(FlightMode::Position).await;
            // When the companion learns of it (the next heartbeat).
            vehicle
                .wait_for(Duration::from_secs(3), |s| {
                    s.mode == Some(FlightMode::Position)
                })
                .await
                .expect("the heartbeat shows the pilot's mode");
            swarmsign::mav::tlog::now_us()
        };
        let (summary, seen_us) = tokio::join!(fly_script(&run, SHORT), pilot);
        let summary = summary.unwrap();
        assert!(
            matches!(
                summary.outcome,
                Outcome::HandedOff(Abort::ModeChanged { .. })
            ),
            "{summary}"
        );
        assert_eq!(summary.end_action, None, "no action against the pilot");
        tokio::time::sleep(Duration::from_secs(2)).await;
        assert_eq!(
            run.sim.truth().borrow().mode,
            FlightMode::Position,
            "the pilot keeps control"
        );
        // Streaming stopped within one tick (plus scheduling slack) of seeing the new mode.
        let late: Vec<_> = sent_setpoints(&run.tlog)
            .into_iter()
            .filter(|(t, _)| *t > seen_us + 80_000)
            .collect();
        assert!(
            late.is_empty(),
            "{} setpoints after the takeover",
            late.len()
        );
        assert!(
            commands_after(&run.tlog, seen_us).is_empty(),
            "no commands after the takeover"
        );
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn autopilot_heartbeat_loss_stops_the_companion() {
    limited(async {
        let run = start(Flavour::Px4, Faults::default()).await;
        let sim = &run.sim;
        let cut = async {
            in_offboard_for(sim, 1.0).await;
            sim.set_heartbeat(false).await;
        };
        let (summary, _) = tokio::join!(fly_script(&run, SHORT), cut);
        let summary = summary.unwrap();
        assert!(
            matches!(summary.outcome, Outcome::HandedOff(Abort::LinkLost)),
            "{summary}"
        );
        assert_all_setpoints_inside(&run.tlog, &fence::lab());
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn twenty_percent_loss_and_fifty_ms_latency_still_fly_the_script() {
    limited_long(async {
        for link in [
            Impairment {
                loss_pct: 20.0,
                ..Impairment::default()
            },
            Impairment {
                latency: Duration::from_millis(50),
                ..Impairment::default()
            },
        ] {
            let run = start(
                Flavour::Px4,
                Faults {
                    link,
                    ..Faults::default()
                },
            )
            .await;
            let summary = fly_script(&run, SHORT).await.unwrap();
            assert_eq!(summary.outcome, Outcome::Completed, "{link:?}\n{summary}");
            assert!(summary.log.max_error_m() < 0.5, "{summary}");
            assert_all_setpoints_inside(&run.tlog, &fence::lab());
        }
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn a_battery_drop_and_ctrl_c_abort_cleanly_into_a_landing() {
    limited_long(async {
        // Battery drop.
        let run = start(Flavour::Px4, Faults::default()).await;
        let sim = &run.sim;
        let drop = async {
            in_offboard_for(sim, 2.0).await;
            sim.set_battery_pct(12.0).await;
        };
        let (summary, _) = tokio::join!(fly_script(&run, SHORT), drop);
        let summary = summary.unwrap();
        assert!(
            matches!(summary.outcome, Outcome::Aborted(Abort::BatteryLow { .. })),
            "{summary}"
        );
        common::assert_landing_confirmed(&summary);
        assert_ne!(run.sim.truth().borrow().mode, FlightMode::Offboard);
        assert_all_setpoints_inside(&run.tlog, &fence::lab());

        // Ctrl-C.
        let run = start(Flavour::ArduPilot, Faults::default()).await;
        let (sim, interrupt) = (&run.sim, &run.interrupt);
        let press = async {
            in_offboard_for(sim, 2.0).await;
            interrupt.send(true).unwrap();
        };
        let (summary, _) = tokio::join!(fly_script(&run, SHORT), press);
        let summary = summary.unwrap();
        assert_eq!(
            summary.outcome,
            Outcome::Aborted(Abort::Interrupted),
            "{summary}"
        );
        common::assert_landing_confirmed(&summary);
        assert_ne!(
            run.sim.truth().borrow().mode,
            FlightMode::Offboard,
            "never left in offboard"
        );
        assert_all_setpoints_inside(&run.tlog, &fence::lab());
    })
    .await;
}

/// The size a receiver reads off the vehicle's path through a flight's one kineme: the longest
/// run of rows whose setpoint moves (a take-off's last climb may move it too), and 0.3 s of
/// hover either side (the receiver's pad).
fn read_flown_size(summary: &FlightSummary, class: u8) -> f64 {
    let rows = &summary.log.rows;
    let moving: Vec<usize> = (1..rows.len())
        .filter(|&i| (rows[i].setpoint - rows[i - 1].setpoint).norm() > 1e-6)
        .collect();
    let runs = moving.chunk_by(|a, b| b - a == 1);
    let kineme = runs.max_by_key(|r| r.len()).expect("the setpoint moves");
    let (first, last) = (kineme[0] - 1, *kineme.last().unwrap());
    let pad = 6; // 0.3 s at the streamer's 20 Hz
    let path: Vec<Vector3<f64>> = rows[first - pad..=last + pad]
        .iter()
        .map(|r| r.position.expect("a position with every row").coords)
        .collect();
    swarmsign::decoder::size::segment_size(&path, pad, class, 20.0).unwrap()
}

/// Planned at the size asked for, the simulated ArduPilot (GUIDED's jerk-limited shaping of
/// the target, as 4.5.7 SITL flew it: 1.32 x 1.49 the plan) flies a 0.45 m Lissajous figure
/// wide; sized for its response, at the size meant.
#[tokio::test(start_paused = true)]
async fn kinemes_are_flown_at_the_size_they_mean() {
    common::limited_for(Duration::from_secs(180), async {
        let text = SHORT
            .replace("shape = \"circle\"", "shape = \"lissajous\"")
            .replace("size_m = 0.5", "size_m = 0.45")
            .replace("duration_s = 5\n", "duration_s = 8\n");
        let mut read = Vec::new();
        for sized in [false, true] {
            let mut cfg = SimConfig::new(Flavour::ArduPilot);
            cfg.ideal_vehicle = true; // no stray: the response alone
            cfg.params = swarmsign::sim::autopilot::shipped_params(Flavour::ArduPilot);
            let run = start_sim(cfg).await;
            let summary = fly_script_sized(&run, &text, sized).await.unwrap();
            assert!(matches!(summary.outcome, Outcome::Completed), "{summary}");
            let SegmentKind::Kineme(planned) = &summary.route.segments[2].kind else {
                panic!("{}", summary.route);
            };
            read.push((planned.size_m, read_flown_size(&summary, 8)));
        }
        let [(as_asked, read_as_asked), (sized, read_sized)] = read[..] else {
            unreachable!()
        };
        eprintln!(
            "as asked: read {read_as_asked:.3} m; sized to {sized:.3} m: read {read_sized:.3} m"
        );
        assert_eq!(as_asked, 0.45);
        assert!(sized < 0.4, "sized to {sized} m");
        assert!(
            read_as_asked > 0.45 * 1.15,
            "as asked: read {read_as_asked} m"
        );
        assert!(
            (read_sized - 0.45).abs() < 0.45 * 0.04,
            "sized to {sized} m: read {read_sized} m"
        );
    })
    .await;
}
