//! The two-drone loop on loopback: the observation model sees the kineme the transmitter flies
//! (plane, sense and size in the receiver's camera frame), and `swarmsign demo` decodes messages
//! end to end with the shipped model.

mod common;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use nalgebra::{Matrix3, Vector3};
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

use swarmsign::dataset::config::NoiseSection;
use swarmsign::decoder::{BackendChoice, PoseSample};
use swarmsign::demo::{self, DemoConfig, Planned};
use swarmsign::fence;
use swarmsign::flight::route::SegmentKind;
use swarmsign::flight::script::FlightScript;
use swarmsign::flight::{fly, FlyOptions, Outcome};
use swarmsign::kineme::codebook::{Codebook, Direction, DirectionFrame};
use swarmsign::mav::Flavour;
use swarmsign::receiver::ego::EgoMotion;
use swarmsign::sim::camera_observer::CameraSettings;
use swarmsign::sim::observer::{self, Observer, ObserverConfig, WorldVehicle};
use swarmsign::sim::SimConfig;
use swarmsign::traj::feasibility::VehicleLimits;

/// An observer without noise or losses.
fn perfect_observer() -> ObserverConfig {
    ObserverConfig {
        latency_s: 0.0,
        loss_prob: 0.0,
        noise: NoiseSection::noiseless(),
        ..ObserverConfig::default()
    }
}

#[tokio::test(start_paused = true)]
async fn the_camera_sees_the_kineme_the_codebook_asked_for() {
    common::limited_for(Duration::from_secs(90), async {
        let book = Codebook::embedded();
        let limits = VehicleLimits::default_quad();
        // "orbit" (circle), level 1 (0.6 m), turning toward the camera: normal -z, camera frame
        let message = book.message("orbit", 1, Direction::Toward).unwrap();
        let duration_s = demo::flyable_duration(&book, &message, &limits, Flavour::Px4).unwrap();
        let plan = [Planned {
            message,
            duration_s,
        }];
        let script = FlightScript::from_toml_str(
            &demo::transmitter_script(&plan, 1.0, 1.5, DirectionFrame::Receiver),
            "t",
            ".".into(),
        )
        .unwrap();

        let (tx_sim, tx) = common::sim_and_vehicle(SimConfig::new(Flavour::Px4)).await;
        // the receiver waits on the ground 4 m south, looking north
        let rx_sim = swarmsign::sim::spawn(SimConfig::new(Flavour::Px4))
            .await
            .unwrap();
        let seen = Arc::new(Mutex::new(Vec::<PoseSample>::new()));
        let sink = seen.clone();
        let epoch = Instant::now();
        let obs = observer::spawn(
            WorldVehicle {
                truth: tx_sim.truth(),
                origin_m: Vector3::zeros(),
            },
            WorldVehicle {
                truth: rx_sim.truth(),
                origin_m: Vector3::new(-4.0, 0.0, 0.0),
            },
            Observer::new(perfect_observer()),
            epoch,
            move |s| {
                sink.lock().unwrap().push(s);
                true
            },
        );
        let (progress_tx, mut progress) = mpsc::unbounded_channel();
        let (_stop, interrupt) = watch::channel(false);
        let opts = FlyOptions {
            interrupt,
            takeoff_timeout: Duration::from_secs(20),
            progress: Some(progress_tx),
            preflight: None,
            mocap: None,
            csv_log: None,
            size_for_autopilot: true,
        };
        let summary = fly(Arc::new(tx), &script, &limits, &fence::lab(), opts)
            .await
            .expect("flies");
        assert!(matches!(summary.outcome, Outcome::Completed), "{summary}");
        obs.abort();
        let mut kineme = None;
        while let Ok(seg) = progress.try_recv() {
            if matches!(seg.kind, SegmentKind::Kineme(_)) {
                kineme = Some((
                    (seg.started - epoch).as_secs_f64(),
                    (seg.ended - epoch).as_secs_f64(),
                ));
            }
        }
        let (t0, t1) = kineme.expect("the kineme was flown");
        assert!(
            (t1 - t0 - duration_s).abs() < 0.3,
            "{t0}..{t1} for {duration_s} s"
        );

        let all = seen.lock().unwrap().clone();
        // The 30 Hz frame grid, in order. A loaded machine skips camera ticks (as a real camera
        // drops frames), so the count is only bounded below; the observer's own losses are off.
        let span = all.last().unwrap().t_s - all[0].t_s;
        for w in all.windows(2) {
            let frames = (w[1].t_s - w[0].t_s) * 30.0;
            assert!(
                frames > 0.5 && (frames - frames.round()).abs() < 0.03,
                "{} then {}: off the 30 Hz grid",
                w[0].t_s,
                w[1].t_s
            );
        }
        assert!(
            all.len() as f64 > 0.5 * span * 30.0,
            "{} in {span} s",
            all.len()
        );
        let pts: Vec<Vector3<f64>> = all
            .iter()
            .filter(|s| s.t_s >= t0 + 0.3 && s.t_s <= t1)
            .map(|s| Vector3::from(s.position_m))
            .collect();
        let c = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        // about 4 m ahead, at the receiver's axis (it sits on the ground: the kineme is above)
        assert!(
            (c.z - 4.0).abs() < 0.3 && c.x.abs() < 0.3 && c.y < -0.8,
            "centre {c}"
        );
        // plane: the smallest principal axis; sense: the swept area vector
        let cov = pts
            .iter()
            .fold(Matrix3::zeros(), |m, p| m + (p - c) * (p - c).transpose());
        let eig = cov.symmetric_eigen();
        let k = eig.eigenvalues.imin();
        let normal = eig.eigenvectors.column(k).into_owned();
        let want = DirectionFrame::Receiver.vector(Direction::Toward).unwrap();
        assert!(normal.dot(&want).abs() > 0.97, "plane normal {normal}");
        let area: Vector3<f64> = pts.windows(2).map(|w| (w[0] - c).cross(&(w[1] - c))).sum();
        assert!(area.normalize().dot(&want) > 0.95, "swept area {area}");
        // size: the largest distance between two points, against the 0.6 m level
        let mut size: f64 = 0.0;
        for a in &pts {
            for b in &pts {
                size = size.max((a - b).norm());
            }
        }
        assert!((size - 0.6).abs() < 0.1, "observed size {size}");
        drop(rx_sim);
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn demo_decodes_messages_end_to_end() {
    common::limited_for(Duration::from_secs(150), async {
        let mut cfg = DemoConfig::new(common::root().join("models/trajdecoder.onnx"));
        cfg.messages = 3;
        cfg.backend = BackendChoice::Tract;
        // The pipeline on kinemes flown as planned: a vehicle that strays as PX4 did costs the
        // shipped model its size levels (issue 27; `swarmsign demo` reads about 45 % exactly).
        cfg.ideal_vehicle = true;
        let mut sent_live = 0;
        let result = demo::run(&cfg, watch::channel(false).1, |ev| {
            if let demo::Live::Sent(..) = ev {
                sent_live += 1;
            }
        })
        .await
        .expect("the demo runs");
        print!("{}", demo::format_summary(&result));
        assert_eq!(result.flight, "completed");
        assert_eq!((result.sent.len(), sent_live), (3, 3));
        let rx = &result.receivers[0];
        // loopback, one receiver: no bad input, ~29 poses/s (2 % lost) for the whole flight
        assert_eq!(rx.input.skipped_total(), 0, "{}", rx.input);
        let flight_s = result.sent.last().unwrap().end_s;
        assert!(
            rx.input.accepted as f64 > 25.0 * flight_s,
            "{} poses in {flight_s} s",
            rx.input.accepted
        );
        // what was decoded: every kineme found where it was flown, and at least two of the three
        // read exactly (word, level, direction), each soon after the kineme's end. The shipped
        // model reads 98 % of kinemes exactly at this range (the 50-message run in
        // models/trajdecoder.md); the third is slack for a loaded test machine.
        assert_eq!(rx.decoded(), 3, "{:?}", rx.outcomes);
        assert!(rx.correct() >= 2, "{:?}", rx.outcomes);
        for o in &rx.outcomes {
            let lat = o.latency_s.unwrap();
            assert!(lat < 1.5, "latency {lat} s: {o:?}");
        }
    })
    .await;
}

/// Issue 28: the demo read from pixels. Each frame of the receiver's camera is rendered from the
/// true poses (tag on the airframe, blur, noise, exposure drift) and its tag tracked, and the
/// frames are kept with --record: what the listener decoded is what a camera receiver would.
#[test]
fn the_demo_decodes_from_rendered_camera_frames() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = DemoConfig::new(common::root().join("models/trajdecoder.onnx"));
    cfg.messages = 2;
    cfg.seed = 3;
    cfg.backend = BackendChoice::Tract;
    cfg.ideal_vehicle = true;
    cfg.record = Some(dir.path().to_path_buf());
    cfg.camera = Some(CameraSettings::default());
    let (result, _) = lockstep(&cfg);
    print!("{}", demo::format_summary(&result));
    assert_eq!(result.flight, "completed");
    let rx = &result.receivers[0];
    let flight_s = result.sent.last().unwrap().end_s;
    // 30 frames/s, 2 % lost: every frame kept shows the tag (4 m, in view all along)
    assert!(
        rx.input.accepted as f64 > 0.95 * 30.0 * flight_s,
        "{} poses in {flight_s:.0} s",
        rx.input.accepted
    );
    let frames = std::fs::read_to_string(dir.path().join("rx0_frames/frames.csv"))
        .expect("the frames are recorded")
        .lines()
        .count()
        - 1;
    assert!(
        frames as f64 > 29.0 * flight_s && frames as u64 > rx.input.accepted,
        "{frames} frames recorded, {} poses read",
        rx.input.accepted
    );
    // both kinemes found where they were flown, at least one read exactly
    assert_eq!(rx.decoded(), 2, "{:?}", rx.outcomes);
    assert!(rx.correct() >= 1, "{:?}", rx.outcomes);
}

/// A receiver on a straying vehicle (PX4's, as v1.16 SIH strayed) tilts and wanders while it
/// watches, and its camera with it. Its listener takes that motion out with its own drone's
/// attitude and position ([`swarmsign::receiver::ego`]); with the camera's raw view the same
/// four messages (seed 11) read none exactly, and not all are found.
#[test]
fn a_straying_receiver_reads_with_its_own_motion_taken_out() {
    let mut cfg = DemoConfig::new(common::root().join("models/trajdecoder.onnx"));
    cfg.messages = 4;
    cfg.seed = 11;
    cfg.backend = BackendChoice::Tract;
    let (steady, _) = lockstep(&cfg);
    cfg.ego_motion = EgoMotion::Off;
    let (raw, _) = lockstep(&cfg);
    let (steady, raw) = (&steady.receivers[0], &raw.receivers[0]);
    print!("stabilised {:?}\nraw {:?}\n", steady.outcomes, raw.outcomes);
    assert_eq!(steady.input.skipped_total(), 0, "{}", steady.input);
    assert_eq!(steady.decoded(), 4, "{:?}", steady.outcomes);
    assert!(steady.correct() >= 2, "{:?}", steady.outcomes);
    assert!(raw.correct() < steady.correct(), "raw {:?}", raw.outcomes);
}

/// One demo on its own lockstep runtime (a current-thread runtime with a paused clock, as
/// `swarmsign demo` runs it), serialised as summary.json is.
fn lockstep_demo(seed: u64) -> (demo::DemoResult, String) {
    let mut cfg = DemoConfig::new(common::root().join("models/trajdecoder.onnx"));
    cfg.messages = 2;
    cfg.seed = seed;
    cfg.backend = BackendChoice::Tract;
    lockstep(&cfg)
}

fn lockstep(cfg: &DemoConfig) -> (demo::DemoResult, String) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .expect("a runtime");
    let result = rt
        .block_on(demo::run(cfg, watch::channel(false).1, |_| {}))
        .expect("the demo runs");
    let json = serde_json::to_string_pretty(&result).expect("serialisable");
    (result, json)
}

/// Issue 16 item 8: a seeded demo gives the same summary on every run. Two runs go side by side
/// on two threads, so they compete for the cores and are scheduled differently.
#[test]
fn a_seeded_lockstep_demo_gives_the_same_summary_every_run() {
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    for _ in 0..2 {
        let done_tx = done_tx.clone();
        std::thread::spawn(move || {
            let _ = done_tx.send(lockstep_demo(7));
        });
    }
    // Wall clock, not the paused one: a hung run fails the test instead of hanging it.
    let mut runs: Vec<(demo::DemoResult, String)> = (0..2)
        .map(|_| {
            done_rx
                .recv_timeout(Duration::from_secs(900))
                .expect("a lockstep demo finished (or panicked: see its output)")
        })
        .collect();
    let (second, first) = (runs.pop().unwrap(), runs.pop().unwrap());
    assert_eq!(first.1, second.1, "two runs of seed 7 differ");
    // what was compared is a real flight with readings, not two empty results
    let r = &first.0;
    assert_eq!(r.flight, "completed");
    assert_eq!(r.sent.len(), 2);
    assert!(
        r.receivers[0].input.accepted > 300,
        "{}",
        r.receivers[0].input
    );
    assert!(
        r.receivers[0].decoded() >= 1,
        "{:?}",
        r.receivers[0].outcomes
    );
}

/// Issue 14 item 2: with world-frame directions, receivers around the transmitter at three
/// headings, each facing it, read the same horizontal directions (seed 1 draws "land L3 east"
/// and "goto L0 west"), each turning its camera's view into NED with its own drone's attitude
/// from its autopilot's telemetry.
#[test]
fn world_directions_read_alike_from_receivers_facing_three_ways() {
    let mut cfg = DemoConfig::new(common::root().join("models/trajdecoder.onnx"));
    cfg.messages = 2;
    cfg.seed = 1;
    cfg.backend = BackendChoice::Tract;
    cfg.ranges_m = vec![3.0, 4.0, 5.0];
    cfg.codebook.direction_frame = DirectionFrame::World;
    // The geometry of world directions, on kinemes flown as planned.
    cfg.ideal_vehicle = true;
    let (r, _) = lockstep(&cfg);
    assert_eq!(r.flight, "completed");
    let sent: Vec<Direction> = r.sent.iter().map(|s| s.message.direction).collect();
    assert_eq!(sent, [Direction::East, Direction::West], "the draw changed");
    let headings: Vec<f64> = r
        .receivers
        .iter()
        .map(|x| x.placement.heading_deg)
        .collect();
    assert_eq!(headings, [0.0, 120.0, 240.0]);
    for rx in &r.receivers {
        assert_eq!(rx.directions_right(&r.sent), 2, "{:?}", rx);
    }
}
