//! The mocap / vision bridge end to end against the simulated autopilot on loopback: a fake
//! motion-capture system watches the sim's true pose and sends UDP JSON lines to the bridge,
//! which forwards them as ODOMETRY on the flight's own link; the sim, configured by
//! firmware_params/*_mocap.*, takes its estimate from them.

mod common;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use tokio::sync::{mpsc, watch};

use swarmsign::fence;
use swarmsign::flight::monitor::Abort;
use swarmsign::flight::script::FlightScript;
use swarmsign::flight::{
    fly, mocap_params, FlightError, FlightSummary, FlyOptions, MocapWatch, Outcome, SegmentFlown,
};
use swarmsign::mav::vehicle::Vehicle;
use swarmsign::mav::Flavour;
use swarmsign::mocap::{self, MocapConfig};
use swarmsign::sim::{self, SimConfig, SimHandle, SimTruth};
use swarmsign::traj::feasibility::VehicleLimits;

use common::companion_config;

/// Take off, a 0.6 m circle in 6 s in the vertical plane facing east, hover. The tracking
/// threshold is wide so that the GNSS-grade flight is allowed too (its estimate's 1-sigma is
/// 0.5 m), and both flights' errors can be compared.
const CIRCLE: &str = r#"
[flight]
name = "mocap"
params = "skip"
tracking_error_max_m = 3.0
[[step]]
type = "takeoff"
alt_m = 1.0
[[step]]
type = "hover"
duration_s = 1
[[step]]
type = "kineme"
shape = "circle"
size_m = 0.6
normal = [0, 1, 0]
duration_s = 6
[[step]]
type = "hover"
duration_s = 1
"#;

/// A sim whose own estimate is GNSS-grade (0.5 m wander), with or without the mocap settings.
async fn start(flavour: Flavour, mocap_settings: bool) -> (SimHandle, Arc<Vehicle>) {
    start_with(flavour, mocap_settings, sim::Faults::default()).await
}

async fn start_with(
    flavour: Flavour,
    mocap_settings: bool,
    faults: sim::Faults,
) -> (SimHandle, Arc<Vehicle>) {
    let mut cfg = SimConfig::new(flavour);
    cfg.faults = faults;
    cfg.estimate_wander_m = 0.5;
    cfg.seed = 11;
    if mocap_settings {
        cfg.params = mocap_params(flavour)
            .into_iter()
            .map(|e| (e.name, e.value))
            .collect();
    }
    let sim = sim::spawn(cfg).await.unwrap();
    let vehicle = Arc::new(Vehicle::connect(companion_config(&sim)).await.unwrap());
    (sim, vehicle)
}

/// A motion-capture system: the true pose every 10 ms with 2 mm of seeded noise, as NED JSON
/// lines to `to`, until `stop` turns true.
fn fake_mocap(
    truth: watch::Receiver<SimTruth>,
    to: SocketAddr,
    stop: watch::Receiver<bool>,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let noise = Normal::new(0.0, 0.002).unwrap();
        let mut tick = tokio::time::interval(Duration::from_millis(10));
        loop {
            tick.tick().await;
            if *stop.borrow() {
                return;
            }
            let (p, q, t) = {
                let s = truth.borrow();
                (s.position_m, s.attitude, s.time_s)
            };
            let mut n = || noise.sample(&mut rng);
            let line = format!(
                "{{\"t\":{t},\"p\":[{},{},{}],\"q\":[{},{},{},{}]}}\n",
                p.x + n(),
                p.y + n(),
                p.z + n(),
                q.w,
                q.i,
                q.j,
                q.k
            );
            let _ = sock.send_to(line.as_bytes(), to).await;
        }
    })
}

/// A 20 m box, its floor 3 m below the ground: the GNSS-grade estimate wanders out of the 4 m
/// lab box, and below the ground, now and then (the fence is checked on the estimate).
fn wide_fence() -> fence::Geofence {
    fence::Geofence::from_toml_str(
        "margin_m = 0.3\n[[inclusion]]\ntype = \"box\"\nmin_ned_m = [-10.0, -10.0, -10.0]\nmax_ned_m = [10.0, 10.0, 3.0]\n",
    )
    .unwrap()
}

async fn fly_with(
    vehicle: &Arc<Vehicle>,
    mocap: Option<MocapWatch>,
    progress: Option<mpsc::UnboundedSender<SegmentFlown>>,
) -> Result<FlightSummary, FlightError> {
    fly_reporting(vehicle, CIRCLE, mocap, progress, None).await
}

/// Flies the script `text`, the preflight lines sent to `preflight`.
async fn fly_reporting(
    vehicle: &Arc<Vehicle>,
    text: &str,
    mocap: Option<MocapWatch>,
    progress: Option<mpsc::UnboundedSender<SegmentFlown>>,
    preflight: Option<mpsc::UnboundedSender<String>>,
) -> Result<FlightSummary, FlightError> {
    let script = FlightScript::from_toml_str(text, "mocap.toml", PathBuf::from(".")).unwrap();
    let opts = FlyOptions {
        interrupt: watch::channel(false).1,
        takeoff_timeout: Duration::from_secs(60),
        progress,
        preflight,
        mocap,
        csv_log: None,
        size_for_autopilot: true,
    };
    fly(
        vehicle.clone(),
        &script,
        &VehicleLimits::default_quad(),
        &wide_fence(),
        opts,
    )
    .await
}

/// The bridge on the flight's link, fed by a fake mocap until `stop`; returns the watch the
/// flight uses.
async fn bridge_with_mocap(
    sim: &SimHandle,
    vehicle: &Vehicle,
    stop: watch::Receiver<bool>,
) -> (MocapWatch, mocap::Bridge, tokio::task::JoinHandle<()>) {
    let cfg = MocapConfig::default();
    let stale_after = cfg.stale_after;
    let bridge = mocap::spawn(vehicle.link().clone(), "127.0.0.1:0", cfg)
        .await
        .unwrap();
    let feeder = fake_mocap(sim.truth(), bridge.local_addr, stop);
    let watch = MocapWatch {
        status: bridge.status.clone(),
        stale_after,
        origin: swarmsign::flight::origin::DEFAULT_ORIGIN,
    };
    (watch, bridge, feeder)
}

async fn limited<F: std::future::Future<Output = ()>>(f: F) {
    tokio::time::timeout(Duration::from_secs(180), f)
        .await
        .expect("test exceeded its time limit");
}

#[tokio::test(start_paused = true)]
async fn a_kineme_on_mocap_tracks_far_better_than_on_the_gnss_grade_estimate() {
    limited(async {
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let (_sim, vehicle) = start(flavour, false).await;
            let gnss = fly_with(&vehicle, None, None).await.unwrap();
            assert_eq!(gnss.outcome, Outcome::Completed, "{gnss}");

            let (sim, vehicle) = start(flavour, true).await;
            let never = watch::channel(false).1;
            let (watch, bridge, feeder) = bridge_with_mocap(&sim, &vehicle, never).await;
            let on_mocap = fly_with(&vehicle, Some(watch), None).await.unwrap();
            assert_eq!(on_mocap.outcome, Outcome::Completed, "{on_mocap}");
            let (a, b) = (gnss.log.rms_error_m(), on_mocap.log.rms_error_m());
            eprintln!("{flavour:?}: RMS tracking error on GNSS {a:.3} m, on mocap {b:.3} m");
            // On mocap what is left is the controller's lag and stray and the EKF's offset from
            // the poses: PX4 v1.16 SIH with its default gains on the bridge tracked its estimate
            // to 0.142-0.182 m RMS (docs/sitl/px4-v1.16-default-gains.md), ArduPilot 4.5.7 to
            // 0.043-0.063 m (run 3, its default position gains).
            assert!(
                b < 0.2 && b * 3.0 < a,
                "{flavour:?}: RMS tracking error on mocap {b:.3} m, on GNSS {a:.3} m"
            );
            // every pose went out, synced to the autopilot's clock, and none was stamped so
            // far off it that the EKF ignored it
            let s = bridge.status.borrow().clone();
            assert!(s.forwarded > 500 && s.offset_ns.is_some(), "{s:?}");
            assert_eq!(sim.truth().borrow().vision_rejected, 0, "{s:?}");
            feeder.abort();
            bridge.task.abort();
        }
    })
    .await;
}

/// Indoors, without GNSS, neither firmware has a global origin: PX4 then refuses Hold (where it
/// arms after a companion's landing) and ArduPilot GUIDED. The first flight on the bridge sets
/// the origin (home follows), the second finds it and sets nothing, and both fly.
#[tokio::test(start_paused = true)]
async fn without_gnss_the_first_flight_sets_the_origin_and_a_second_flight_flies_too() {
    limited(async {
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let (sim, vehicle) = start(flavour, true).await;
            assert!(
                !sim.truth().borrow().origin_set,
                "{flavour:?}: no origin at boot"
            );
            let never = watch::channel(false).1;
            let (watch, bridge, feeder) = bridge_with_mocap(&sim, &vehicle, never).await;
            for flight in 1..=2 {
                let (tx, mut rx) = mpsc::unbounded_channel();
                let summary =
                    fly_reporting(&vehicle, CIRCLE, Some(watch.clone()), None, Some(tx)).await;
                let summary =
                    summary.unwrap_or_else(|e| panic!("{flavour:?} flight {flight}: {e}"));
                assert_eq!(
                    summary.outcome,
                    Outcome::Completed,
                    "{flavour:?} {flight}: {summary}"
                );
                common::assert_landing_confirmed(&summary);
                let mut lines = Vec::new();
                while let Ok(l) = rx.try_recv() {
                    lines.push(l);
                }
                let origin = lines
                    .iter()
                    .find(|l| l.starts_with("global origin"))
                    .cloned();
                let origin = origin.unwrap_or_else(|| panic!("{flavour:?}: {lines:?}"));
                // PX4's accuracy is judged on a report sent after the poses were fused (the
                // first flight read a 0.5 m GNSS-grade report from before them).
                if flavour == Flavour::Px4 {
                    let sigma = lines
                        .iter()
                        .find_map(|l| l.strip_prefix("position estimate 1-sigma "))
                        .and_then(|rest| rest.split(' ').next()?.parse::<f64>().ok());
                    assert!(
                        sigma.is_some_and(|s| s < 0.05),
                        "flight {flight}: {lines:?}"
                    );
                }
                let by_us = origin.contains("set by this flight");
                assert_eq!(by_us, flight == 1, "{flavour:?} flight {flight}: {origin}");
                // Disarmed on the ground between the flights, with the time the sim needs.
                tokio::time::sleep(Duration::from_secs(3)).await;
            }
            assert!(sim.truth().borrow().origin_set);
            feeder.abort();
            bridge.task.abort();
        }
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn a_mocap_dropout_mid_flight_aborts_and_lands() {
    limited(async {
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let (sim, vehicle) = start(flavour, true).await;
            // the poses stop 2 s into the circle: when the hover before it (step 2) ends, however
            // long a loaded machine took to get there
            let (stop_tx, stop) = watch::channel(false);
            let (progress, mut flown) = mpsc::unbounded_channel::<SegmentFlown>();
            tokio::spawn(async move {
                while let Some(seg) = flown.recv().await {
                    if seg.step == 2 {
                        tokio::time::sleep(Duration::from_secs(2)).await;
                        let _ = stop_tx.send(true);
                        return;
                    }
                }
            });
            let (watch, bridge, _feeder) = bridge_with_mocap(&sim, &vehicle, stop).await;
            let summary = fly_with(&vehicle, Some(watch), Some(progress))
                .await
                .unwrap();
            let Outcome::Aborted(Abort::ExternalPoseLost { age, max }) = &summary.outcome else {
                panic!("{flavour:?}: {summary}");
            };
            assert!(age.is_some_and(|a| a >= *max), "{summary}");
            common::assert_landing_confirmed(&summary);
            // it lands and disarms
            sim.wait_for(Duration::from_secs(30), |t| !t.armed)
                .await
                .expect("the vehicle landed and disarmed");
            bridge.task.abort();
        }
    })
    .await;
}

/// A pilot who takes over a flight on the bridge flies on its poses too: the flight returns at
/// the hand-off, and `until_disarmed` (which `fly --mocap-udp` waits on before its bridge
/// stops) holds until the pilot has landed and the vehicle disarmed.
#[tokio::test(start_paused = true)]
async fn after_a_takeover_the_bridge_waits_for_the_pilots_landing() {
    limited(async {
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let (sim, vehicle) = start(flavour, true).await;
            let never = watch::channel(false).1;
            let (watch, bridge, feeder) = bridge_with_mocap(&sim, &vehicle, never).await;
            let pilot = async {
                // Into the circle: offboard, and 4 s of setpoints beyond the 2 s before it.
                let circling = |t: &SimTruth| {
                    t.mode == swarmsign::mav::FlightMode::Offboard && t.setpoints_received >= 120
                };
                sim.wait_for(Duration::from_secs(60), circling)
                    .await
                    .expect("in the circle");
                sim.pilot_set_mode(swarmsign::mav::FlightMode::Position)
                    .await;
            };
            let (summary, ()) = tokio::join!(fly_with(&vehicle, Some(watch), None), pilot);
            let summary = summary.unwrap();
            assert!(
                matches!(summary.outcome, Outcome::HandedOff(_)),
                "{summary}"
            );
            assert!(
                sim.truth().borrow().armed,
                "{flavour:?}: hovering under the pilot"
            );
            // Not disarmed while the pilot hovers ...
            assert!(!swarmsign::flight::until_disarmed(&vehicle, Duration::from_secs(5)).await);
            // ... and released once the pilot has landed.
            sim.pilot_set_mode(swarmsign::mav::FlightMode::Land).await;
            assert!(swarmsign::flight::until_disarmed(&vehicle, Duration::from_secs(60)).await);
            assert!(!sim.truth().borrow().armed);
            feeder.abort();
            bridge.task.abort();
        }
    })
    .await;
}

/// PX4 v1.16 reads ODOMETRY's `time_usec` on the sender's clock and carries it into its own with
/// the offset it learns from TIMESYNC, once 500 answers (50 s) have come, and then follows a
/// change of rate only slowly (src/sim/peer_clock.rs). In SITL its lockstep clock ran a quarter
/// slow of the wall clock for seconds on a loaded machine: the offset it had learnt from the
/// bridge's answers went stale, it stamped the poses up to a third of a second ahead, reset its
/// timesync, and EKF2 then dropped the poses stamped on arrival as older than the ones it held;
/// the vision flight aborted. A flight that lasts past the convergence point, through such a
/// spell, must keep every pose.
#[tokio::test(start_paused = true)]
async fn poses_stay_fused_when_px4s_clock_runs_slow_after_a_minute() {
    limited_for_long(async {
        let faults = sim::Faults {
            slow_clock: Some(sim::SlowClock {
                at_s: 60.0,
                for_s: 3.0,
                rate: 0.75,
            }),
            ..Default::default()
        };
        let (sim, vehicle) = start_with(Flavour::Px4, true, faults).await;
        let never = watch::channel(false).1;
        let (watch, bridge, feeder) = bridge_with_mocap(&sim, &vehicle, never).await;
        let long = CIRCLE.replace(
            "duration_s = 1\n[[step]]\ntype = \"kineme\"",
            "duration_s = 70\n[[step]]\ntype = \"kineme\"",
        );
        assert_ne!(long, CIRCLE);
        let summary = fly_reporting(&vehicle, &long, Some(watch), None, None)
            .await
            .unwrap();
        assert_eq!(summary.outcome, Outcome::Completed, "{summary}");
        assert!(summary.offboard_s > 70.0, "{summary}");
        assert_eq!(sim.truth().borrow().vision_rejected, 0);
        feeder.abort();
        bridge.task.abort();
    })
    .await;
}

/// A long test's own limit (sim time).
async fn limited_for_long<F: std::future::Future<Output = ()>>(f: F) {
    common::limited_for(Duration::from_secs(240), f).await
}

/// The poses stop once the vehicle has climbed, before offboard: the flight gives up, and lands
/// the vehicle it took off instead of leaving it in the air (PX4 v1.16 SITL was left hovering
/// until its own failsafe brought it down).
#[tokio::test(start_paused = true)]
async fn a_mocap_dropout_after_the_takeoff_lands_before_offboard() {
    limited(async {
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let (sim, vehicle) = start(flavour, true).await;
            let (stop_tx, stop) = watch::channel(false);
            let mut truth = sim.truth();
            tokio::spawn(async move {
                while truth.changed().await.is_ok() {
                    let t = truth.borrow().clone();
                    // Climbing through 0.8 m above the ground (at z = +0.2), of 1.0 m.
                    if t.armed && t.position_m.z < -0.6 {
                        let _ = stop_tx.send(true);
                        return;
                    }
                }
            });
            let (watch, bridge, _feeder) = bridge_with_mocap(&sim, &vehicle, stop).await;
            let e = fly_with(&vehicle, Some(watch), None).await.unwrap_err();
            let FlightError::AfterTakeoff { cause, action } = &e else {
                panic!("{flavour:?}: {e}");
            };
            assert!(cause.to_string().contains("mocap"), "{flavour:?}: {e}");
            assert!(
                action.name == "land" && action.confirmed(),
                "{flavour:?}: {e}"
            );
            assert!(e.is_refusal(), "exit 2, as an abort");
            sim.wait_for(Duration::from_secs(30), |t| !t.armed)
                .await
                .expect("the vehicle landed and disarmed");
            bridge.task.abort();
        }
    })
    .await;
}

/// Poses forwarded to an autopilot that does not fuse them (the mocap settings missing; on PX4
/// v1.16 also MOCAP odometry, or LOCAL_FRD without GNSS): its estimate never sits on them, and
/// the flight is refused before arming (it armed and flew on the GNSS-grade estimate).
#[tokio::test(start_paused = true)]
async fn poses_the_autopilot_does_not_fuse_refuse_the_flight_before_arming() {
    limited(async {
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let (sim, vehicle) = start(flavour, false).await;
            let never = watch::channel(false).1;
            let (watch, bridge, feeder) = bridge_with_mocap(&sim, &vehicle, never).await;
            let e = fly_with(&vehicle, Some(watch), None).await.unwrap_err();
            assert!(
                matches!(&e, FlightError::NoExternalPose(why) if why.contains("does not fuse")),
                "{flavour:?}: {e}"
            );
            assert!(!sim.truth().borrow().armed, "{flavour:?}: nothing armed");
            feeder.abort();
            bridge.task.abort();
        }
    })
    .await;
}

/// The EKF stops fusing the poses mid-kineme while the bridge goes on forwarding them (here its
/// vision setting is turned off): the estimate leaves the poses and the flight aborts and lands
/// (PX4 v1.16 SITL flew on 4 s of dead reckoning, watched only by the bridge's forwarding).
#[tokio::test(start_paused = true)]
async fn an_ekf_that_stops_fusing_mid_flight_aborts_it() {
    limited(async {
        for (flavour, setting) in [
            (Flavour::Px4, "EKF2_EV_CTRL"),
            (Flavour::ArduPilot, "VISO_TYPE"),
        ] {
            let (sim, vehicle) = start(flavour, true).await;
            let (progress, mut flown) = mpsc::unbounded_channel::<SegmentFlown>();
            let never = watch::channel(false).1;
            let (watch, bridge, feeder) = bridge_with_mocap(&sim, &vehicle, never).await;
            let flight = fly_with(&vehicle, Some(watch), Some(progress));
            let fault = async {
                while let Some(seg) = flown.recv().await {
                    if seg.step == 2 {
                        assert!(sim.set_param(setting, 0.0).await, "{setting} set");
                        return;
                    }
                }
            };
            let (summary, ()) = tokio::join!(flight, fault);
            let summary = summary.unwrap();
            assert!(
                matches!(
                    summary.outcome,
                    Outcome::Aborted(Abort::EstimateOffPoses { .. })
                ),
                "{flavour:?}: {summary}"
            );
            common::assert_landing_confirmed(&summary);
            feeder.abort();
            bridge.task.abort();
        }
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn without_poses_a_mocap_flight_is_refused_before_arming() {
    common::limited(async {
        let (sim, vehicle) = start(Flavour::Px4, true).await;
        let stopped = watch::channel(true).1;
        let (watch, bridge, feeder) = bridge_with_mocap(&sim, &vehicle, stopped).await;
        let e = fly_with(&vehicle, Some(watch), None).await.unwrap_err();
        assert!(matches!(e, FlightError::NoExternalPose(_)), "{e}");
        assert!(!sim.truth().borrow().armed);
        feeder.abort();
        bridge.task.abort();
    })
    .await;
}

#[test]
fn fly_with_a_silent_mocap_bridge_refuses_before_arming() {
    let dir = tempfile::tempdir().unwrap();
    let (code, stdout, stderr) = common::swarmsign(&[
        "fly",
        "--dry-run",
        "--mocap-udp",
        "127.0.0.1:0",
        "--log-dir",
        dir.path().to_str().unwrap(),
        "configs/scripts/one_square.toml",
    ]);
    // refused, not an error: exit 2 (the contract of `fly`, `send` and `check`)
    assert_eq!(code, 2, "{stdout}{stderr}");
    assert!(
        stdout.contains("mocap bridge: poses on udp 127.0.0.1:"),
        "{stdout}"
    );
    assert!(
        stderr.contains("refused before it started: no fresh mocap / vision pose"),
        "{stderr}"
    );
}
