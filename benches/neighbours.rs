//! Several transmitters at once (issue 28): what a receiver spends on N neighbours, against the
//! time it has (real time), on one core.
//!
//! - **decode**: the live decoder fed 30 Hz poses of N neighbours; its cost per second of
//!   stream, with the neighbours' windows batched into one inference (the listener) and, as the
//!   anchor, one decoder per neighbour (a window per inference);
//! - **camera**: 640x480 frames showing N transmitters, each carrying its own tag, read by the
//!   tag tracker (a window around each tag's last corners first); its cost per second of
//!   frames at 30 frames/s;
//! - **total**: both, as a share of one core: below 100 % keeps up with real time.
//!
//! Each figure is the median of 5 timed runs, all in this one process, one after the other.
//! The model is `SWARMSIGN_BENCH_MODEL`, else the shipped models/trajdecoder.onnx; the backend
//! is ONNX Runtime when `ORT_DYLIB_PATH` names it, else tract (tools/bench/neighbours_speed.sh
//! sets it from the .venv's wheel). Without `--bench` (as `cargo test --all-targets` runs it),
//! one short pass checks that every case runs.
//!
//! ```text
//! cargo bench --bench neighbours
//! ```

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use swarmsign::camera::film::{film, FilmSettings, Filmed};
use swarmsign::camera::{
    CameraModel, FrameReading, GrayImage, Renderer, TagBitmap, TagEstimator, TagMount, TagTracker,
};
use swarmsign::decoder::{BackendChoice, DecodeConfig, Decoder, PoseSample};
use swarmsign::receiver::live::LiveDecoder;
use swarmsign::receiver::LIVE_STRIDE_S;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const COUNTS: [usize; 4] = [1, 2, 4, 8];

fn model_path() -> PathBuf {
    std::env::var("SWARMSIGN_BENCH_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|_| Path::new(ROOT).join("models/trajdecoder.onnx"))
}

/// Transmitter `k` of 8 on a 4 x 2 grid 4 m ahead (camera frame), nose away, flying a 0.3 m
/// circle while it yaws a little: its poses at 30 Hz for `secs`.
fn transmitter(k: usize, secs: f64) -> Vec<PoseSample> {
    let away = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, //
        0.0, 0.0, -1.0, //
        1.0, 0.0, 0.0,
    ));
    let (x0, y0) = (-1.5 + (k % 4) as f64, if k < 4 { -0.55 } else { 0.55 });
    (0..=(secs * 30.0) as usize)
        .map(|i| {
            let t = i as f64 / 30.0;
            let a = 1.2 * t + k as f64;
            let yaw = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.3 * (0.5 * t).sin());
            let q = UnitQuaternion::from_rotation_matrix(&(yaw * away));
            PoseSample::new(
                t,
                [x0 + 0.15 * a.cos(), y0 + 0.15 * a.sin(), 4.0],
                [q.w, q.i, q.j, q.k],
            )
        })
        .collect()
}

/// The median of `runs` timings of `f` (s).
fn median_s(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn load() -> Decoder {
    let choice = match std::env::var("ORT_DYLIB_PATH") {
        Ok(p) if Path::new(&p).exists() => BackendChoice::OnnxRuntime(Some(p.into())),
        _ => BackendChoice::Tract,
    };
    Decoder::load(&model_path(), choice).unwrap_or_else(|e| panic!("{e}"))
}

/// Seconds of CPU per second of stream to decode `n` neighbours, batched and one decoder each.
fn decode_cost(n: usize, stream_s: f64, runs: usize) -> (f64, f64, u64, u64) {
    let warm = 12.5; // a full window before the timed part
    let total = warm + runs as f64 * stream_s;
    let streams: Vec<Vec<PoseSample>> = (0..n).map(|k| transmitter(k, total)).collect();
    let split = streams[0].partition_point(|s| s.t_s < warm);
    let chunk = (stream_s * 30.0) as usize;
    let cfg = || {
        let mut c = DecodeConfig::default();
        c.window.stride_s = LIVE_STRIDE_S;
        c
    };
    // batched: one live decoder for everybody, samples interleaved as a camera delivers them;
    // the anchor: a live decoder (and a model session) per neighbour
    let mut batched = LiveDecoder::new(load(), cfg());
    let mut one_each: Vec<LiveDecoder> = (0..n).map(|_| LiveDecoder::new(load(), cfg())).collect();
    for i in 0..split {
        for (k, s) in streams.iter().enumerate() {
            batched.push(k as u32, s[i]).unwrap();
            one_each[k].push(0, s[i]).unwrap();
        }
    }
    // each run goes on where the last one stopped
    let mut next = split;
    let b = median_s(runs, || {
        for i in next..next + chunk {
            for (k, s) in streams.iter().enumerate() {
                batched.push(k as u32, s[i]).unwrap();
            }
        }
        next += chunk;
    });
    let mut next = split;
    let o = median_s(runs, || {
        for i in next..next + chunk {
            for (k, s) in streams.iter().enumerate() {
                one_each[k].push(0, s[i]).unwrap();
            }
        }
        next += chunk;
    });
    (
        b / stream_s,
        o / stream_s,
        batched.windows(),
        batched.batches(),
    )
}

/// Seconds of CPU per second of 30 frames/s video to track `n` transmitters' tags.
fn camera_cost(n: usize, stream_s: f64, runs: usize) -> (f64, usize) {
    let camera = CameraModel::default_receiver();
    let mount = TagMount::default();
    let streams: Vec<Vec<PoseSample>> = (0..n).map(|k| transmitter(k, stream_s)).collect();
    let tags: Vec<TagBitmap> = (0..n)
        .map(|k| TagBitmap::tag36h11(k as u32).unwrap())
        .collect();
    let filmed: Vec<Filmed> = tags
        .iter()
        .zip(&streams)
        .map(|(tag, stream)| Filmed { tag, stream })
        .collect();
    let renderer = Renderer::new(camera.clone(), mount.size_m);
    let mut frames: Vec<(f64, GrayImage)> = Vec::new();
    film(
        &filmed,
        &renderer,
        &mount,
        &FilmSettings::default(),
        1,
        |t, f| {
            frames.push((t, f));
            Ok(())
        },
    )
    .unwrap();
    let mut found = 0;
    let per = median_s(runs, || {
        let mut e = TagEstimator::new(camera.clone(), mount.size_m, 1).unwrap();
        e.set_decimation(swarmsign::camera::estimate::DEFAULT_DECIMATION)
            .unwrap();
        let mut tracker = TagTracker::new(e, mount, &[]);
        found = 0;
        for (t, f) in &frames {
            if let FrameReading::Poses(p) = tracker.read(*t, Ok(f.clone())) {
                found += p.len();
            }
        }
    });
    let expected = n * frames.len();
    assert!(
        found * 100 >= expected * 99,
        "{n} transmitters: {found} of {expected} tag sightings"
    );
    (per / (frames.len() as f64 / 30.0), frames.len())
}

fn main() {
    let bench = std::env::args().any(|a| a == "--bench");
    let (stream_s, runs) = if bench { (5.0, 5) } else { (0.5, 1) };
    let d = load();
    println!(
        "neighbours bench: {} on {}, one thread; {} s of stream a run, median of {runs}",
        model_path().display(),
        d.backend(),
        stream_s
    );
    drop(d);
    println!(
        "\n{:>10} | {:>14} {:>14} {:>8} | {:>14} | {:>12}",
        "neighbours", "decode batched", "one each", "batched/", "camera 30 fps", "total"
    );
    println!(
        "{:>10} | {:>14} {:>14} {:>8} | {:>14} | {:>12}",
        "", "(% of a core)", "(% of a core)", "one each", "(% of a core)", "(% core)"
    );
    for n in COUNTS {
        let (batched, one_each, windows, batches) = decode_cost(n, stream_s, runs);
        let (camera, _frames) = camera_cost(n, stream_s, runs);
        println!(
            "{n:>10} | {:>14.2} {:>14.2} {:>8.2} | {:>14.2} | {:>12.2}   ({windows} windows in {batches} batches)",
            100.0 * batched,
            100.0 * one_each,
            batched / one_each,
            100.0 * camera,
            100.0 * (batched + camera),
        );
    }
    println!("\nbelow 100 % of a core keeps up with real time");
}
