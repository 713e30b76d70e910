//! The camera receiver (issue 28): frames rendered from a known pose stream, written to a real
//! folder, read back by `listen`'s frame source: the poses it reports are the transmitter's, and
//! frames that cannot be used are counted by kind, never a crash.

mod common;

use std::time::Duration;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use swarmsign::camera::film::{film, pose_at, FilmSettings};
use swarmsign::camera::sequence::{FrameWriter, INDEX};
use swarmsign::camera::{CameraModel, GrayImage, Renderer, TagBitmap, TagMount};
use swarmsign::decoder::PoseSample;
use swarmsign::receiver::input::BadInput;
use swarmsign::receiver::sources::{self, Source, SourceEvent};
use tokio::sync::mpsc;
use tokio::time::Instant;

/// A transmitter 4 m ahead, nose away from the camera, flying a 0.3 m circle in the camera's
/// x-y plane while it yaws a little: 30 Hz for `secs`.
fn circling(secs: f64) -> Vec<PoseSample> {
    let away = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, //
        0.0, 0.0, -1.0, //
        1.0, 0.0, 0.0,
    ));
    (0..=(secs * 30.0) as usize)
        .map(|k| {
            let t = 10.0 + k as f64 / 30.0;
            let a = t * 1.2;
            let yaw = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.3 * (0.5 * t).sin());
            let q = UnitQuaternion::from_rotation_matrix(&(yaw * away));
            PoseSample::new(t, [0.15 * a.cos(), 0.15 * a.sin() - 0.2, 4.0], [q.w, q.i, q.j, q.k])
        })
        .collect()
}

async fn events(source: Source) -> Vec<SourceEvent> {
    let (tx, mut rx) = mpsc::channel(4096);
    let running = sources::start(&source, tx, Instant::now()).await.expect("source starts");
    let mut out = Vec::new();
    while let Some(ev) = tokio::time::timeout(Duration::from_secs(120), rx.recv()).await.expect("frames keep coming") {
        let end = ev == SourceEvent::End;
        out.push(ev);
        if end {
            break;
        }
    }
    running.task.abort();
    out
}

#[tokio::test]
async fn frames_become_the_transmitters_poses_and_bad_frames_are_counted() {
    common::limited(async {
        let dir = tempfile::tempdir().unwrap();
        let frames = dir.path().join("frames");
        let camera = CameraModel::default_receiver();
        let mount = TagMount::default();
        let stream = circling(2.0);
        let renderer = Renderer::new(camera.clone(), TagBitmap::tag36h11(5).unwrap(), mount.size_m);
        let mut w = FrameWriter::create(&frames).unwrap();
        let n = film(&stream, &renderer, &mount, &FilmSettings::default(), 3, |t, f| w.write(t, &f)).unwrap();
        assert_eq!(n, 61);
        // four frames no estimator can use: an empty sky, a corrupt file, a missing one, a
        // frame of another size
        w.write(12.1, &renderer.render(&[], &Default::default(), 1)).unwrap();
        w.write(12.2, &GrayImage::filled(320, 240, 100)).unwrap();
        w.finish().unwrap();
        std::fs::write(frames.join("corrupt.pgm"), b"P5\n640 480\n255\n\x00\x01").unwrap();
        let mut index = std::fs::read_to_string(frames.join(INDEX)).unwrap();
        index += "corrupt.pgm,12.3\nmissing.pgm,12.4\n";
        std::fs::write(frames.join(INDEX), index).unwrap();

        let evs = events(Source::Frames {
            dir: frames,
            camera,
            mount,
            tag_id: None,
            decimation: swarmsign::camera::estimate::DEFAULT_DECIMATION,
            realtime: false,
        })
        .await;
        let poses: Vec<&PoseSample> = evs
            .iter()
            .filter_map(|e| match e {
                SourceEvent::Pose { sample, .. } => Some(sample),
                _ => None,
            })
            .collect();
        assert_eq!(poses.len(), 61, "every rendered frame of the transmitter is read");
        let (mut sq, mut turns) = (0.0, Vec::new());
        for p in &poses {
            let truth = pose_at(&stream, p.t_s).unwrap();
            let d: f64 = (0..3).map(|k| (p.position_m[k] - truth.position_m[k]).powi(2)).sum();
            sq += d;
            let q = |s: &PoseSample| {
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(s.quat_wxyz[0], s.quat_wxyz[1], s.quat_wxyz[2], s.quat_wxyz[3]))
            };
            turns.push(q(p).angle_to(&q(&truth)).to_degrees());
        }
        let rms = (sq / poses.len() as f64).sqrt();
        assert!(rms < 0.03, "position RMS {rms:.4} m at 4 m");
        // a 0.2 m tag at 4 m is 28 px wide: its attitude is the noisy part (the dataset's noise
        // model says 4 deg 1-sigma there), with a few frames off by 10-16 deg
        let turn_rms = (turns.iter().map(|x| x * x).sum::<f64>() / turns.len() as f64).sqrt();
        assert!(turn_rms < 6.0, "attitude RMS {turn_rms:.1} deg");
        assert!(turns.iter().filter(|t| **t > 10.0).count() <= 6, "{turns:?}");
        let bad = |kind: BadInput| evs.iter().filter(|e| matches!(e, SourceEvent::Bad(k, _) if *k == kind)).count();
        assert_eq!(bad(BadInput::NoTag), 1, "the empty sky");
        assert_eq!(bad(BadInput::BadFrame), 3, "another size, corrupt, missing: {evs:?}");
        assert_eq!(evs.last(), Some(&SourceEvent::End));
    })
    .await;
}

#[tokio::test]
async fn a_bad_calibration_or_folder_is_refused_before_any_frame() {
    let dir = tempfile::tempdir().unwrap();
    let mut camera = CameraModel::default_receiver();
    let source = |dir: &std::path::Path, camera: CameraModel| Source::Frames {
        dir: dir.to_path_buf(),
        camera,
        mount: TagMount::default(),
        tag_id: None,
        decimation: 1.0,
        realtime: false,
    };
    let (tx, _rx) = mpsc::channel(16);
    let e = sources::start(&source(dir.path(), camera.clone()), tx.clone(), Instant::now()).await.unwrap_err();
    assert!(e.to_string().contains("frames.csv"), "{e}");
    FrameWriter::create(dir.path()).unwrap().finish().unwrap();
    camera.fx = -1.0;
    let e = sources::start(&source(dir.path(), camera), tx, Instant::now()).await.unwrap_err();
    assert!(e.to_string().contains("focal"), "{e}");
}

/// The whole receiver from pixels, through the CLI as a user runs it: a dry-run flight of the
/// shipped two-message script, its true path observed noiselessly from the receiver 4 m south,
/// filmed into frames, and `listen --frames` decoding them with the shipped model.
#[test]
fn a_flown_script_is_read_back_from_rendered_frames() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).display().to_string();
    let run = |args: &[&str]| {
        let (code, stdout, stderr) = common::swarmsign(args);
        assert_eq!(code, 0, "{args:?}\n{stdout}\n{stderr}");
        stdout
    };
    run(&["fly", "configs/scripts/messages.toml", "--dry-run", "--log-dir", &p("flight")]);
    run(&["observe", "--truth", &p("flight/sim_truth.csv"), "--receiver=-4,0,-1.3", "--noiseless", "--out", &p("poses.csv")]);
    let rendered = run(&["camera", "render", "--poses", &p("poses.csv"), "--out", &p("frames"), "--tag-id", "11"]);
    assert!(rendered.contains("tag36h11 id 11"), "{rendered}");
    let (code, stdout, stderr) = common::swarmsign(&["listen", "--frames", &p("frames"), "--tract"]);
    assert_eq!(code, 0, "{stderr}");
    let words: Vec<(String, i64, String)> = stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .map(|v| {
            let m = &v["meaning"];
            (m["word"].as_str().unwrap_or("").to_string(), m["level"].as_i64().unwrap_or(-1), m["direction"].as_str().unwrap_or("").to_string())
        })
        .collect();
    assert_eq!(
        words,
        [("orbit".to_string(), 2, "right".to_string()), ("alert".to_string(), 1, "up".to_string())],
        "{stdout}\n{stderr}"
    );
    assert!(!stderr.contains("no tag"), "every frame shows the tag: {stderr}");
}
