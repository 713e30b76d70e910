//! Decoder runtime: backend parity against the training kit's fixtures (tract here, ONNX Runtime
//! in a child process, since `ort` holds one backend per process), model checks, windowing of
//! irregular streams, pose file readers, message extraction and the codebook on decoded messages.

mod common;

use std::path::Path;
use std::process::Command;

use nalgebra::{UnitQuaternion, Vector3};
use swarmsign::decoder::messages::{format_table, MessageTracker};
use swarmsign::decoder::window::{resample, Grid};
use swarmsign::decoder::{
    decode_stream, read_pose_file, BackendChoice, BackendError, DecodeConfig, Decoder,
    DecoderError, GapPolicy, MessageConfig, ModelError, Outputs, PoseSample, ReadError,
};
use swarmsign::kineme::codebook::{Codebook, Direction};

/// Runs the parity fixture through a decoder; returns the largest absolute difference per output.
fn parity(decoder: &mut Decoder) -> Vec<(&'static str, f64)> {
    parity_against(decoder, "parity_outputs.json")
}

/// As [`parity`], against the ONNX Runtime outputs of another fixture model.
fn parity_against(decoder: &mut Decoder, outputs: &str) -> Vec<(&'static str, f64)> {
    let inputs = common::read_json(&common::fixtures().join("parity_inputs.json"));
    let expected = common::read_json(&common::fixtures().join(outputs));
    let poses: Vec<f32> = common::numbers(&inputs, "poses")
        .into_iter()
        .map(|x| x as f32)
        .collect();
    let out = decoder.infer(&poses).expect("inference");
    assert_eq!(out.batch, poses.len() / (360 * 9));
    let got: [(&str, &Vec<f32>); 4] = [
        ("class_logits", &out.class_logits),
        ("seg_logits", &out.seg_logits),
        ("size", &out.size),
        ("normal", &out.normal),
    ];
    got.iter()
        .map(|(name, v)| {
            let want = common::numbers(&expected, name);
            assert_eq!(want.len(), v.len(), "{name}: length");
            let d = want
                .iter()
                .zip(v.iter())
                .map(|(a, b)| (a - f64::from(*b)).abs())
                .fold(0.0, f64::max);
            (*name, d)
        })
        .collect()
}

#[test]
fn tract_matches_the_fixture_outputs() {
    let mut d = Decoder::load(&common::tiny_model(), BackendChoice::Tract).expect("load");
    assert_eq!(d.backend().name(), "tract");
    assert_eq!(d.info().window, 360);
    assert_eq!(d.info().rate_hz, 30.0);
    for (name, diff) in parity(&mut d) {
        println!("tract parity {name}: max |diff| = {diff:.3e}");
        assert!(diff <= 1e-4, "{name}: {diff}");
    }
}

/// The LSTM decoder of the comparison table (issue 15), exported as its unrolled cell, runs on
/// tract with the Transformer's contract and matches ONNX Runtime's outputs.
#[test]
fn tract_runs_the_lstm_decoder_fixture() {
    let path = common::fixtures().join("tiny_lstm.onnx");
    let mut d = Decoder::load(&path, BackendChoice::Tract).expect("load");
    assert_eq!(d.info().window, 360);
    for (name, diff) in parity_against(&mut d, "lstm_parity_outputs.json") {
        println!("tract LSTM parity {name}: max |diff| = {diff:.3e}");
        assert!(diff <= 1e-4, "{name}: {diff}");
    }
}

/// The child half of the ONNX Runtime test: does nothing unless started by the parent below.
#[test]
fn ort_child_parity() {
    if std::env::var("SWARMSIGN_ORT_CHILD").is_err() {
        return;
    }
    let lib = std::env::var("ORT_DYLIB_PATH").expect("set by the parent");
    // Auto finds ONNX Runtime through ORT_DYLIB_PATH.
    let mut d = Decoder::load(&common::tiny_model(), BackendChoice::Auto).expect("load");
    assert_eq!(d.backend().name(), "onnxruntime", "{}", d.backend());
    assert!(d.backend().to_string().contains(&lib));
    for (name, diff) in parity(&mut d) {
        println!("onnxruntime parity {name}: max |diff| = {diff:.3e}");
        assert!(diff <= 1e-4, "{name}: {diff}");
    }
    let lstm = common::fixtures().join("tiny_lstm.onnx");
    let mut d = Decoder::load(&lstm, BackendChoice::Auto).expect("load the LSTM");
    for (name, diff) in parity_against(&mut d, "lstm_parity_outputs.json") {
        println!("onnxruntime LSTM parity {name}: max |diff| = {diff:.3e}");
        assert!(diff <= 1e-4, "{name}: {diff}");
    }
    // one backend per process: tract is now refused with a clear error
    let e = Decoder::load(&common::tiny_model(), BackendChoice::Tract).unwrap_err();
    assert!(
        matches!(e, DecoderError::Backend(BackendError::Conflict { .. })),
        "{e}"
    );
    println!("ORT-CHILD-OK {}", d.backend());
}

#[test]
fn onnxruntime_matches_the_fixture_outputs() {
    let Some(lib) = common::onnxruntime_dylib() else {
        println!("skipping the ONNX Runtime backend: no libonnxruntime.so (ORT_DYLIB_PATH unset and none under .venv/lib/python*/site-packages/onnxruntime/capi)");
        return;
    };
    let out = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "ort_child_parity",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("SWARMSIGN_ORT_CHILD", "1")
        .env("ORT_DYLIB_PATH", &lib)
        .output()
        .expect("spawn the child test");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "child failed");
    assert!(stdout.contains("ORT-CHILD-OK"), "the child did not run");
}

#[test]
fn explicit_onnxruntime_path_that_does_not_exist_is_refused() {
    // Fails while resolving the library, before any backend is set for this process.
    let e = swarmsign::decoder::backend::ensure_backend(&BackendChoice::OnnxRuntime(Some(
        "/nonexistent/libonnxruntime.so".into(),
    )));
    if swarmsign::decoder::active_backend().is_none() {
        let e = e.unwrap_err();
        assert!(e.to_string().contains("no such file"), "{e}");
    }
}

fn load_err(path: &Path) -> ModelError {
    match Decoder::load(path, BackendChoice::Tract) {
        Err(DecoderError::Model(e)) => e,
        Err(e) => panic!("{}: expected a model error, got {e}", path.display()),
        Ok(_) => panic!("{}: accepted", path.display()),
    }
}

#[test]
fn model_checks_give_clear_errors() {
    let v = common::decoder_fixtures().join("variants");
    let tmp = tempfile::tempdir().unwrap();

    let e = load_err(&tmp.path().join("missing.onnx"));
    assert!(matches!(e, ModelError::Io { .. }), "{e}");
    assert!(e.to_string().contains("missing.onnx"), "{e}");

    let junk = tmp.path().join("junk.onnx");
    std::fs::write(&junk, "this is not a protobuf, just text\n").unwrap();
    let e = load_err(&junk);
    assert!(matches!(e, ModelError::NotOnnx { .. }), "{e}");

    let e = load_err(&v.join("wrong_input_name.onnx"));
    assert!(
        matches!(&e, ModelError::MissingTensor { name: "poses", found, .. } if found == &["x"]),
        "{e}"
    );
    let e = load_err(&v.join("wrong_input_features.onnx"));
    assert!(
        matches!(&e, ModelError::BadTensor { name, .. } if name == "poses"),
        "{e}"
    );
    assert!(e.to_string().contains("[?, ?, 9]"), "{e}");
    let e = load_err(&v.join("wrong_output_classes.onnx"));
    assert!(
        matches!(&e, ModelError::BadTensor { name, .. } if name == "class_logits"),
        "{e}"
    );
    let e = load_err(&v.join("missing_normal_output.onnx"));
    assert!(
        matches!(
            &e,
            ModelError::MissingTensor {
                kind: "output",
                name: "normal",
                ..
            }
        ),
        "{e}"
    );
    let e = load_err(&v.join("no_metadata.onnx"));
    assert!(
        matches!(
            e,
            ModelError::MissingMetadata {
                key: "class_names",
                ..
            }
        ),
        "{e}"
    );
    let e = load_err(&v.join("rate_25.onnx"));
    assert!(
        matches!(e, ModelError::Mismatch { what: "rate", .. }),
        "{e}"
    );
    assert!(e.to_string().contains("25 Hz"), "{e}");
    let e = load_err(&v.join("window_mismatch.onnx"));
    assert!(
        matches!(
            e,
            ModelError::Mismatch {
                what: "metadata window",
                ..
            }
        ),
        "{e}"
    );
    let e = load_err(&v.join("bad_class_names.onnx"));
    assert!(
        matches!(
            e,
            ModelError::BadMetadata {
                key: "class_names",
                ..
            }
        ),
        "{e}"
    );
    // a relaxed expectation accepts the 25 Hz model's metadata
    let relaxed = swarmsign::decoder::ModelExpectations {
        window: Some(360),
        rate_hz: None,
    };
    let info = swarmsign::decoder::model::inspect(&v.join("rate_25.onnx"), &relaxed).unwrap();
    assert_eq!(info.rate_hz, 25.0);
}

// --------------------------------------------------------------------------------------------
// Windowing

fn truth_position(t: f64) -> Vector3<f64> {
    Vector3::new(0.5 * (0.7 * t).sin(), 0.3 * (0.4 * t).cos(), 3.0 + 0.05 * t)
}

fn truth_rotation(t: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(0.2 * (0.5 * t).sin(), 0.1 * t, 0.3 * t)
}

fn sample(t: f64) -> PoseSample {
    let q = truth_rotation(t);
    let p = truth_position(t);
    PoseSample::new(t, p.into(), [q.w, q.i, q.j, q.k])
}

/// An irregular ~50 Hz stream from 100 s to 125 s with jitter, a 2 s gap, duplicates,
/// out-of-order samples, NaN samples and an unnormalised quaternion.
fn messy_stream() -> Vec<PoseSample> {
    let mut s = Vec::new();
    let mut t = 100.0;
    let mut k = 0u32;
    while t < 125.0 {
        if !(108.0..110.0).contains(&t) {
            let mut x = sample(t);
            if k.is_multiple_of(7) {
                for q in &mut x.quat_wxyz {
                    *q *= 3.0; // not normalised
                }
            }
            s.push(x);
            if k.is_multiple_of(11) {
                s.push(sample(t + 0.0002)); // duplicate of the same instant
            }
            if k.is_multiple_of(13) {
                s.push(PoseSample::new(
                    t + 0.001,
                    [f64::NAN, 0.0, 0.0],
                    [1.0, 0.0, 0.0, 0.0],
                ));
            }
        }
        k += 1;
        // irregular: 12 .. 28 ms
        t += 0.012 + 0.016 * ((k as f64 * 0.618).fract());
    }
    // out of order: swap neighbours now and then
    for i in (5..s.len() - 1).step_by(17) {
        s.swap(i, i + 1);
    }
    s
}

#[test]
fn messy_streams_resample_onto_the_grid() {
    let stream = messy_stream();
    let g: Grid = resample(&stream, 30.0, &GapPolicy::default());
    let st = &g.stats;
    assert!(st.dropped_invalid > 10, "{st:?}");
    assert!(st.dropped_duplicate > 10, "{st:?}");
    assert!(st.out_of_order > 10, "{st:?}");
    assert_eq!(st.gaps, 1, "{st:?}");
    assert!((g.t0_s - 100.0).abs() < 1e-3); // a duplicate 0.2 ms later replaced the first sample
                                            // the 2 s gap leaves about 2 s of invalid grid points
    assert!((55..=62).contains(&st.invalid_points), "{st:?}");
    let mut max_pos = 0f64;
    let mut max_rot = 0f64;
    for k in 0..g.len() {
        let t = g.time(k);
        let inside_gap = (108.0..110.0).contains(&t);
        if inside_gap {
            continue;
        }
        let near_gap = (107.9..110.1).contains(&t);
        assert!(g.valid[k] || near_gap, "t = {t}");
        if !g.valid[k] {
            continue;
        }
        let f = g.features[k];
        let p = truth_position(t);
        max_pos = max_pos.max((Vector3::new(f[0] as f64, f[1] as f64, f[2] as f64) - p).norm());
        let r = truth_rotation(t).to_rotation_matrix();
        let m = r.matrix();
        let want = [
            m[(0, 0)],
            m[(1, 0)],
            m[(2, 0)],
            m[(0, 1)],
            m[(1, 1)],
            m[(2, 1)],
        ];
        for (a, b) in f[3..].iter().zip(want) {
            max_rot = max_rot.max((f64::from(*a) - b).abs());
        }
    }
    // linear interpolation / slerp over ≤ 28 ms of smooth motion
    assert!(max_pos < 1e-3, "position error {max_pos}");
    assert!(max_rot < 1e-3, "R6D error {max_rot}");
    // windows: every 15 grid points, none touching the gap
    let starts = g.window_starts(360, 15);
    assert!(!starts.is_empty());
    for &s in &starts {
        assert_eq!(s % 15, 0);
        assert!(g.valid[s..s + 360].iter().all(|v| *v));
    }
    // 25 s of stream with a gap at 8-10 s: only windows after the gap fit 12 s of valid data
    assert!(
        starts.iter().all(|&s| g.time(s) >= 110.0 - 1e-9),
        "{starts:?}"
    );
}

#[test]
fn gap_policy_bridges_short_holes() {
    let s: Vec<PoseSample> = (0..300)
        .map(|k| k as f64 / 25.0)
        .filter(|t| !(3.0..3.4).contains(t))
        .map(sample)
        .collect();
    let g = resample(&s, 30.0, &GapPolicy::default());
    assert_eq!(g.stats.gaps, 0);
    assert!(g.valid.iter().all(|v| *v));
    let strict = GapPolicy {
        max_gap_s: 0.2,
        ..GapPolicy::default()
    };
    let g = resample(&s, 30.0, &strict);
    assert_eq!(g.stats.gaps, 1);
    assert!(g.stats.invalid_points >= 10);
}

#[test]
fn pose_files_are_read_with_line_numbers_in_errors() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("poses.csv");
    std::fs::write(
        &csv,
        "t,x,y,z,qw,qx,qy,qz\n0.0,0.1,0.2,3.0,1,0,0,0\n# comment\n0.033,nan,0.2,3.0,1,0,0,0\n",
    )
    .unwrap();
    let s = read_pose_file(&csv).unwrap();
    assert_eq!(s.len(), 2);
    assert_eq!(s[0].position_m, [0.1, 0.2, 3.0]);
    assert!(s[1].position_m[0].is_nan());

    let jsonl = dir.path().join("poses.jsonl");
    std::fs::write(
        &jsonl,
        "{\"t\":0.5,\"p\":[1,2,3],\"q\":[1,0,0,0]}\n\n{\"t\":0.6,\"p\":[1,null,3],\"q\":[0,1,0,0]}\n",
    )
    .unwrap();
    let s = read_pose_file(&jsonl).unwrap();
    assert_eq!(s.len(), 2);
    assert_eq!(s[1].quat_wxyz, [0.0, 1.0, 0.0, 0.0]);
    assert!(s[1].position_m[1].is_nan());

    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "0.0,1,2,3,1,0,0,0\n0.1,1,2,3,1,0,0\n").unwrap();
    let e = read_pose_file(&bad).unwrap_err();
    assert!(matches!(e, ReadError::Parse { line: 2, .. }), "{e}");
    let bad = dir.path().join("bad.jsonl");
    std::fs::write(&bad, "{\"t\":0.5,\"p\":[1,2],\"q\":[1,0,0,0]}\n").unwrap();
    let e = read_pose_file(&bad).unwrap_err();
    assert!(matches!(e, ReadError::Parse { line: 1, .. }), "{e}");
    let e = read_pose_file(&dir.path().join("none.csv")).unwrap_err();
    assert!(matches!(e, ReadError::Io { .. }), "{e}");
}

// --------------------------------------------------------------------------------------------
// Messages

/// Outputs of one window in which the kineme (class 4) covers stream times [ka, kb].
fn window_outputs(window_start_s: f64, ka: f64, kb: f64, p_class: f32) -> Outputs {
    let mut seg = vec![0f32; 360 * 10];
    for i in 0..360 {
        let t = window_start_s + i as f64 / 30.0;
        let c = if t >= ka - 1e-9 && t <= kb + 1e-9 {
            4
        } else {
            0
        };
        seg[i * 10 + c] = 5.0;
    }
    // class logits giving probability p_class to class 4 (the rest shared by the other nine)
    let mut cl = vec![0f32; 10];
    cl[4] = (p_class / ((1.0 - p_class) / 9.0)).ln();
    Outputs {
        batch: 1,
        window: 360,
        class_logits: cl,
        seg_logits: seg,
        size: vec![0.62],
        normal: vec![0.0, -1.0, 0.0],
    }
}

#[test]
fn a_kineme_is_reported_once_when_complete() {
    // kineme from 20.0 s to 28.0 s; windows every 0.5 s from 5 s to 35 s
    let mut tr = MessageTracker::new(MessageConfig::default(), 30.0);
    let mut reported = Vec::new();
    for k in 0..=60 {
        let w0 = 5.0 + 0.5 * k as f64;
        let out = window_outputs(w0, 20.0, 28.0, 0.9);
        if let Some(m) = tr.push(w0, &out, 0, None) {
            reported.push(m);
        }
    }
    assert_eq!(reported.len(), 1, "{reported:?}");
    let m = &reported[0];
    // the first window that sees non-kineme poses after 28 s: it starts at 16.5 s (ends 28.47 s)
    assert!((m.window_start_s - 16.5).abs() < 1e-9, "{m:?}");
    assert!(
        (m.start_s - 20.0).abs() < 0.04 && (m.end_s - 28.0).abs() < 0.04,
        "{m:?}"
    );
    assert_eq!(m.class_name, "spiral");
    assert!((m.probability - 0.9).abs() < 1e-4);
    assert_eq!(m.size_m, 0.62);
    assert_eq!(tr.take_new().len(), 1);
    assert!(tr.take_new().is_empty());

    // the codebook reads the message: spiral = "search", 0.62 m = level 1, normal -y = up
    let book = Codebook::from_file(&common::root().join("configs/codebook.toml")).unwrap();
    let msg = book.decode_message(m, None).unwrap();
    assert_eq!(
        (msg.word.as_str(), msg.level, msg.direction),
        ("search", 1, Direction::Up)
    );
    let table = format_table(&reported);
    assert!(
        table.contains("spiral") && table.contains("20.00"),
        "{table}"
    );
    let json: serde_json::Value = serde_json::from_str(&m.to_json_line()).unwrap();
    assert_eq!(json["class_id"], 4);
}

#[test]
fn a_sighting_that_ended_early_gives_way_to_the_whole_kineme() {
    // kineme from 20 s to 28 s, sightings held 0.5 s. The window ending at 25.47 s loses it at
    // 25.07 s (a sure, complete, premature sighting, due at 25.57 s); the next ones see it run
    // into their last poses; from the window that ends at 28.47 s on, it is seen whole, less
    // surely.
    let held = MessageConfig {
        hold_s: 0.5,
        ..MessageConfig::default()
    };
    let mut tr = MessageTracker::new(held.clone(), 30.0);
    let mut reported = Vec::new();
    for k in 0..=40 {
        let w0 = 10.0 + 0.5 * k as f64;
        let out = if w0 == 13.5 {
            window_outputs(w0, 20.0, 25.07, 0.95)
        } else {
            window_outputs(w0, 20.0, 28.0, 0.8)
        };
        if let Some(m) = tr.push(w0, &out, 0, None) {
            reported.push((w0, m));
        }
    }
    assert_eq!(reported.len(), 1, "{reported:?}");
    let (at, m) = &reported[0];
    assert!((m.end_s - 28.0).abs() < 0.04, "{m:?}");
    assert!((m.probability - 0.8).abs() < 1e-4);
    // reported hold_s (0.5 s) after the whole kineme's end: by the window ending at 28.97 s
    assert_eq!(*at, 17.0);

    // the premature sighting alone (nothing follows) is reported at its hold, not lost
    let mut tr = MessageTracker::new(held, 30.0);
    assert!(tr
        .push(13.5, &window_outputs(13.5, 20.0, 25.07, 0.95), 0, None)
        .is_none());
    let m = tr
        .push(14.0, &window_outputs(14.0, 0.0, 0.0, 0.95), 0, None)
        .expect("due at 25.57 s");
    assert!((m.end_s - 25.07).abs() < 0.04, "{m:?}");
}

#[test]
fn low_confidence_and_two_kinemes() {
    let cfg = MessageConfig {
        min_probability: 0.8,
        ..MessageConfig::default()
    };
    let mut tr = MessageTracker::new(cfg, 30.0);
    // two kinemes: [10, 14] s at p = 0.9, [30, 35] s at p = 0.6 (under the threshold)
    for k in 0..=80 {
        let w0 = 0.5 * k as f64;
        let out = if w0 < 18.0 {
            window_outputs(w0, 10.0, 14.0, 0.9)
        } else {
            window_outputs(w0, 30.0, 35.0, 0.6)
        };
        tr.push(w0, &out, 0, None);
    }
    let all = tr.into_messages();
    assert_eq!(all.len(), 1, "{all:?}");
    assert!((all[0].start_s - 10.0).abs() < 0.04);
}

#[test]
fn decode_stream_runs_the_sliding_window() {
    let mut d = Decoder::load(&common::tiny_model(), BackendChoice::Tract).expect("load");
    // 30 s at 30 Hz with a 1 s gap at 14-15 s
    let s: Vec<PoseSample> = (0..900)
        .map(|k| k as f64 / 30.0)
        .filter(|t| !(14.0..15.0).contains(t))
        .map(sample)
        .collect();
    let cfg = DecodeConfig::default();
    let out = decode_stream(&mut d, &s, &cfg).unwrap();
    assert_eq!(out.stats.gaps, 1);
    let g = resample(&s, 30.0, &cfg.window.gaps);
    let expected = g.window_starts(360, 15).len();
    assert_eq!(out.windows, expected);
    // windows 0..=2 s fit before the gap (start ≤ 14 − 12), and those from 15 s on after it
    assert!(expected >= 5, "{expected}");
    // messages (if any, the model is untrained) are complete and sorted
    for m in &out.messages {
        assert!(m.end_s > m.start_s && (1..=9).contains(&m.class_id));
    }
    assert!(out.messages.windows(2).all(|w| w[0].end_s <= w[1].end_s));
}

/// `decode` reads a recorded stream as `listen --replay` does: the same settings from the
/// codebook (a segment of at least 80 % of its duration, its smallest kineme) and each kineme
/// named. Before, it decoded with the library defaults, and on this stream read the star from a
/// 3.8 s segment as 0.41 m and down, where the listener read "alert 1 up".
#[test]
fn decode_reads_a_stream_as_the_listener_does() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).display().to_string();
    let run = common::swarmsign_ok;
    common::fly_two_messages_ideally(&p("flight"));
    run(&[
        "observe",
        "--truth",
        &p("flight/sim_truth.csv"),
        "--receiver=-4,0,-1.3",
        "--noiseless",
        "--out",
        &p("poses.csv"),
    ]);
    let read = |stdout: String| -> Vec<(String, i64, String, f64)> {
        stdout
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .map(|v| {
                let m = &v["meaning"];
                (
                    m["word"].as_str().unwrap_or("").to_string(),
                    m["level"].as_i64().unwrap_or(-1),
                    m["direction"].as_str().unwrap_or("").to_string(),
                    v["start_s"].as_f64().unwrap(),
                )
            })
            .collect()
    };
    let decoded = read(run(&[
        "decode",
        "--input",
        &p("poses.csv"),
        "--json",
        "--tract",
    ]));
    let listened = read(run(&["listen", "--replay", &p("poses.csv"), "--tract"]));
    let words: Vec<_> = decoded
        .iter()
        .map(|(w, l, d, _)| (w.as_str(), *l, d.as_str()))
        .collect();
    assert_eq!(
        words,
        [("orbit", 2, "right"), ("alert", 1, "up")],
        "{decoded:?}"
    );
    assert_eq!(decoded.len(), listened.len(), "{listened:?}");
    for (d, l) in decoded.iter().zip(&listened) {
        assert_eq!(d.0, l.0);
        assert!(
            (d.3 - l.3).abs() < 0.3,
            "segments start together: {d:?} {l:?}"
        );
    }
    let table = run(&["decode", "--input", &p("poses.csv"), "--tract"]);
    assert!(
        table.contains("orbit 2 right") && table.contains("alert 1 up"),
        "{table}"
    );
}
