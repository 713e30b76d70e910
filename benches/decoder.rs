//! Decoder inference speed: latency of one window (batch 1, one thread) and batched throughput,
//! for both backends.
//!
//! `ort` holds one backend per process, so this bench runs tract in its own process and then
//! re-runs itself for ONNX Runtime (`SWARMSIGN_BENCH_BACKEND=onnxruntime`), when a
//! `libonnxruntime.so` is found (`ORT_DYLIB_PATH`, else the pip wheel under `.venv`).
//!
//! The model is `SWARMSIGN_BENCH_MODEL` (e.g. the default-size export that
//! `tools/bench/decoder_speed.py` writes), else the training kit's tiny fixture model.
//!
//! ```text
//! cargo bench --bench decoder
//! SWARMSIGN_BENCH_MODEL=target/bench/decoder_default.onnx cargo bench --bench decoder
//! ```

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput};
use swarmsign::decoder::{BackendChoice, Decoder, DecoderConfig};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn model_path() -> PathBuf {
    std::env::var("SWARMSIGN_BENCH_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|_| Path::new(ROOT).join("tools/train/fixtures/tiny_model.onnx"))
}

fn onnxruntime_dylib() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("ORT_DYLIB_PATH") {
        if Path::new(&p).exists() {
            return Some(p.into());
        }
    }
    let lib = Path::new(ROOT).join(".venv/lib");
    for py in std::fs::read_dir(lib).ok()?.flatten() {
        let capi = py.path().join("site-packages/onnxruntime/capi");
        for e in std::fs::read_dir(capi).into_iter().flatten().flatten() {
            let name = e.file_name();
            if name.to_string_lossy().starts_with("libonnxruntime.so") {
                return Some(e.path());
            }
        }
    }
    None
}

/// Plausible windows: a slow drift with a loop, identity orientation.
fn windows(n: usize) -> Vec<f32> {
    let mut v = Vec::with_capacity(n * 360 * 9);
    for w in 0..n {
        for i in 0..360 {
            let t = i as f32 / 30.0;
            let a = 0.8 * t + w as f32;
            v.extend_from_slice(&[
                0.4 * a.cos() + 0.02 * t,
                0.3 * a.sin(),
                3.0 + 0.01 * t,
                1.0,
                0.0,
                0.0,
                0.0,
                1.0,
                0.0,
            ]);
        }
    }
    v
}

fn bench(c: &mut Criterion, choice: BackendChoice) {
    let model = model_path();
    let mut d = Decoder::load_with(&model, choice, &DecoderConfig::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let name = d.backend().name();
    eprintln!("decoder bench: {} on {}", model.display(), d.backend());
    let mut g = c.benchmark_group(format!("decoder/{name}"));
    g.measurement_time(Duration::from_secs(5));
    for batch in [1usize, 16] {
        let x = windows(batch);
        g.throughput(Throughput::Elements(batch as u64));
        g.bench_with_input(BenchmarkId::new("batch", batch), &x, |b, x| {
            b.iter(|| d.infer(std::hint::black_box(x)).unwrap())
        });
    }
    g.finish();
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    match std::env::var("SWARMSIGN_BENCH_BACKEND").as_deref() {
        Ok("onnxruntime") => bench(&mut c, BackendChoice::OnnxRuntime(None)),
        Ok(other) if other != "tract" => panic!("SWARMSIGN_BENCH_BACKEND={other}?"),
        _ => {
            bench(&mut c, BackendChoice::Tract);
            c.final_summary();
            match onnxruntime_dylib() {
                Some(lib) => {
                    let status = Command::new(std::env::current_exe().unwrap())
                        .args(std::env::args().skip(1))
                        .env("SWARMSIGN_BENCH_BACKEND", "onnxruntime")
                        .env("ORT_DYLIB_PATH", lib)
                        .status()
                        .expect("re-run for ONNX Runtime");
                    assert!(status.success());
                }
                None => eprintln!("no libonnxruntime.so found: ONNX Runtime not benchmarked"),
            }
            return;
        }
    }
    c.final_summary();
}
