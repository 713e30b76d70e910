//! Helpers shared by the decoder and eval tests: where the fixtures and ONNX Runtime are.

use std::path::{Path, PathBuf};

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The training kit's fixtures (tiny model, parity and metrics cases).
pub fn fixtures() -> PathBuf {
    root().join("tools/train/fixtures")
}

/// The decoder's own fixtures (contract-violating model variants).
pub fn decoder_fixtures() -> PathBuf {
    root().join("tests/fixtures/decoder")
}

/// The tiny model.
pub fn tiny_model() -> PathBuf {
    fixtures().join("tiny_model.onnx")
}

/// The ONNX Runtime library: `ORT_DYLIB_PATH`, else the pip wheel's copy in `.venv`.
pub fn onnxruntime_dylib() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("ORT_DYLIB_PATH") {
        if !p.is_empty() && Path::new(&p).exists() {
            return Some(PathBuf::from(p));
        }
    }
    let lib = root().join(".venv/lib");
    for py in std::fs::read_dir(&lib).ok()?.flatten() {
        let capi = py.path().join("site-packages/onnxruntime/capi");
        let Ok(entries) = std::fs::read_dir(&capi) else {
            continue;
        };
        let mut found: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("libonnxruntime.so"))
            })
            .collect();
        found.sort();
        if let Some(p) = found.into_iter().next() {
            return Some(p);
        }
    }
    None
}

/// All numbers of a JSON value (nested arrays flattened, in order).
pub fn flatten(v: &serde_json::Value, out: &mut Vec<f64>) {
    match v {
        serde_json::Value::Array(a) => a.iter().for_each(|x| flatten(x, out)),
        serde_json::Value::Number(n) => out.push(n.as_f64().expect("finite")),
        serde_json::Value::Null => out.push(f64::NAN),
        other => panic!("not a number: {other}"),
    }
}

/// Reads a JSON file.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A key of a JSON object, flattened to numbers.
pub fn numbers(v: &serde_json::Value, key: &str) -> Vec<f64> {
    let mut out = Vec::new();
    flatten(
        v.get(key).unwrap_or_else(|| panic!("no key {key}")),
        &mut out,
    );
    out
}
