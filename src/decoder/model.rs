//! Model checks: read the ONNX file once, before any backend sees it, and refuse a model that does
//! not honour the decoder contract (DESIGN.md, "Decoder contract") with an error that says what is
//! wrong.
//!
//! The check is backend-independent: it parses the ONNX protobuf itself (a minimal reader for the
//! few `ModelProto` fields it needs), because the tract backend exposes no model metadata.
//!
//! Contract checked:
//! - input `poses`, f32, shape `[batch, window, 9]` (batch may be symbolic);
//! - outputs `class_logits` `[batch, 10]`, `seg_logits` `[batch, window, 10]`, `size` `[batch]`,
//!   `normal` `[batch, 3]`, all f32 (a symbolic dimension is accepted anywhere);
//! - metadata keys (optionally prefixed `swarmsign.`): `class_names` (a JSON list, or a
//!   comma-separated list, equal to [`CLASS_NAMES`]), `rate_hz` (or `rate`), `window` (or
//!   `window_samples`); optional `training_config` (or `train_config`), `dataset_config` and others;
//! - the metadata window equals the input's window dimension, and window and rate equal the
//!   expected ones ([`ModelExpectations`], by default the dataset's 360 samples at 30 Hz).

use std::collections::BTreeMap;
use std::path::Path;

use crate::kineme::CLASS_NAMES;

/// Features per pose: position (3) + R6D (6).
pub const POSE_DIM: usize = 9;
/// Number of classes (0 = non-communicative, 1..=9 the shapes).
pub const NUM_CLASSES: usize = 10;
/// Window length of the contract (samples).
pub const WINDOW: usize = 360;
/// Pose rate of the contract (Hz).
pub const RATE_HZ: f64 = 30.0;

/// Why a model file was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// The file is missing or unreadable.
    #[error("model {path}: cannot read: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The bytes are not an ONNX model.
    #[error("model {path}: not an ONNX model ({problem})")]
    NotOnnx {
        /// The file.
        path: String,
        /// What the parser met.
        problem: String,
    },
    /// A required input or output is absent.
    #[error("model {path}: no {kind} named `{name}` (the model has {found:?})")]
    MissingTensor {
        /// The file.
        path: String,
        /// "input" or "output".
        kind: &'static str,
        /// The name the contract needs.
        name: &'static str,
        /// The names the model has.
        found: Vec<String>,
    },
    /// An input or output has the wrong element type or shape.
    #[error("model {path}: `{name}` is {found}, expected {expected}")]
    BadTensor {
        /// The file.
        path: String,
        /// Tensor name.
        name: String,
        /// What the contract needs.
        expected: String,
        /// What the model declares.
        found: String,
    },
    /// A required metadata key is absent.
    #[error("model {path}: metadata key `{key}` missing (keys present: {present:?}); export the model with the swarmsign metadata")]
    MissingMetadata {
        /// The file.
        path: String,
        /// The key.
        key: &'static str,
        /// Keys the model has.
        present: Vec<String>,
    },
    /// A metadata value cannot be parsed or disagrees with the contract.
    #[error("model {path}: metadata `{key}` = {value:?}: {problem}")]
    BadMetadata {
        /// The file.
        path: String,
        /// The key.
        key: &'static str,
        /// Its value.
        value: String,
        /// What is wrong.
        problem: String,
    },
    /// Window or rate differs from what the decoder expects.
    #[error("model {path}: {what} is {found}, but {expected} is expected ({why})")]
    Mismatch {
        /// The file.
        path: String,
        /// "window" or "rate".
        what: &'static str,
        /// The model's value.
        found: String,
        /// The expected value.
        expected: String,
        /// Where the expectation comes from.
        why: &'static str,
    },
}

/// What the caller expects of a model: `None` accepts any value.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelExpectations {
    /// Window length in samples (default 360, the dataset's 12 s at 30 Hz).
    pub window: Option<usize>,
    /// Pose rate in Hz (default 30).
    pub rate_hz: Option<f64>,
}

impl Default for ModelExpectations {
    fn default() -> Self {
        Self {
            window: Some(WINDOW),
            rate_hz: Some(RATE_HZ),
        }
    }
}

/// A model that passed the checks, with what its metadata says.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    /// Window length (samples).
    pub window: usize,
    /// Pose rate (Hz).
    pub rate_hz: f64,
    /// Class names by id.
    pub class_names: Vec<String>,
    /// `producer_name` of the ONNX file.
    pub producer: String,
    /// Default-domain opset.
    pub opset: Option<i64>,
    /// All metadata key/value pairs, as stored.
    pub metadata: BTreeMap<String, String>,
}

impl ModelInfo {
    /// A metadata value by key, with or without the `swarmsign.` prefix.
    pub fn meta(&self, key: &str) -> Option<&str> {
        self.metadata
            .get(key)
            .or_else(|| self.metadata.get(&format!("swarmsign.{key}")))
            .map(String::as_str)
    }

    /// The training config stored in the metadata (`training_config` or `train_config`), if any.
    pub fn train_config(&self) -> Option<&str> {
        self.meta("training_config")
            .or_else(|| self.meta("train_config"))
    }

    /// The dataset config stored in the metadata, if any.
    pub fn dataset_config(&self) -> Option<&str> {
        self.meta("dataset_config")
    }
}

/// Reads and checks a model file against the contract.
pub fn inspect(path: &Path, expect: &ModelExpectations) -> Result<ModelInfo, ModelError> {
    let bytes = std::fs::read(path).map_err(|source| ModelError::Io {
        path: path.display().to_string(),
        source,
    })?;
    inspect_bytes(&bytes, &path.display().to_string(), expect)
}

/// Checks model bytes against the contract; `name` is used in errors.
pub fn inspect_bytes(
    bytes: &[u8],
    name: &str,
    expect: &ModelExpectations,
) -> Result<ModelInfo, ModelError> {
    let check = Contract {
        path: name.to_string(),
    };
    let proto = parse_model(bytes).map_err(|problem| ModelError::NotOnnx {
        path: check.path.clone(),
        problem,
    })?;
    let input_window = check.tensors(&proto)?;
    let metadata: BTreeMap<String, String> = proto.metadata.into_iter().collect();
    let class_names = check.class_names(&metadata)?;
    let (rate_hz, window) = check.timing(&metadata)?;
    check.expectations(window, rate_hz, input_window, expect)?;
    Ok(ModelInfo {
        window,
        rate_hz,
        class_names,
        producer: proto.producer,
        opset: proto.opset,
        metadata,
    })
}

/// The contract's checks of one model file, each naming the file in its error.
struct Contract {
    path: String,
}

impl Contract {
    /// The `poses` input and the four outputs, with their element types and fixed dimensions;
    /// returns the input's window dimension when it is fixed.
    fn tensors(&self, proto: &ModelProto) -> Result<Option<usize>, ModelError> {
        // Initialisers may be listed among old-IR inputs: they are not looked at.
        let poses = self.find(&proto.inputs, "input", "poses")?;
        self.shape(poses, &[None, None, Some(POSE_DIM)])?;
        let input_window = match poses.dims.as_deref() {
            Some([_, Dim::Value(w), _]) if *w > 0 => Some(*w as usize),
            _ => None,
        };
        let outputs: [(&'static str, &[Option<usize>]); 4] = [
            ("class_logits", &[None, Some(NUM_CLASSES)]),
            ("seg_logits", &[None, input_window, Some(NUM_CLASSES)]),
            ("size", &[None]),
            ("normal", &[None, Some(3)]),
        ];
        for (name, dims) in outputs {
            self.shape(self.find(&proto.outputs, "output", name)?, dims)?;
        }
        Ok(input_window)
    }

    fn find<'a>(
        &self,
        list: &'a [ValueInfo],
        kind: &'static str,
        want: &'static str,
    ) -> Result<&'a ValueInfo, ModelError> {
        list.iter()
            .find(|v| v.name == want)
            .ok_or_else(|| ModelError::MissingTensor {
                path: self.path.clone(),
                kind,
                name: want,
                found: list.iter().map(|v| v.name.clone()).collect(),
            })
    }

    /// f32 with `expected` dimensions (`None`: any); a tensor without a shape passes.
    fn shape(&self, v: &ValueInfo, expected: &[Option<usize>]) -> Result<(), ModelError> {
        let bad = || ModelError::BadTensor {
            path: self.path.clone(),
            name: v.name.clone(),
            expected: format!("f32 {}", fmt_dims(expected)),
            found: v.describe(),
        };
        if v.elem_type != Some(ELEM_FLOAT) {
            return Err(bad());
        }
        let Some(dims) = &v.dims else { return Ok(()) };
        let fits = dims.len() == expected.len()
            && dims.iter().zip(expected).all(|(d, e)| match (d, e) {
                (Dim::Value(d), Some(e)) => *d == *e as i64,
                _ => true,
            });
        if fits {
            Ok(())
        } else {
            Err(bad())
        }
    }

    /// A metadata value by key or alias, bare or with the `swarmsign.` prefix.
    fn meta(
        &self,
        metadata: &BTreeMap<String, String>,
        key: &'static str,
        aliases: &[&str],
    ) -> Result<String, ModelError> {
        std::iter::once(key)
            .chain(aliases.iter().copied())
            .flat_map(|k| [k.to_string(), format!("swarmsign.{k}")])
            .find_map(|k| metadata.get(&k).cloned())
            .ok_or_else(|| ModelError::MissingMetadata {
                path: self.path.clone(),
                key,
                present: metadata.keys().cloned().collect(),
            })
    }

    fn bad_meta(&self, key: &'static str, value: &str, problem: String) -> ModelError {
        ModelError::BadMetadata {
            path: self.path.clone(),
            key,
            value: value.to_string(),
            problem,
        }
    }

    /// The class names, which must be the fixed ids (a JSON list or a comma list).
    fn class_names(&self, metadata: &BTreeMap<String, String>) -> Result<Vec<String>, ModelError> {
        let raw = self.meta(metadata, "class_names", &[])?;
        let names: Vec<String> = match serde_json::from_str::<Vec<String>>(&raw) {
            Ok(v) => v,
            Err(_) => raw.split(',').map(|s| s.trim().to_string()).collect(),
        };
        if names != CLASS_NAMES {
            return Err(self.bad_meta(
                "class_names",
                &raw,
                format!("class ids are fixed: expected {CLASS_NAMES:?}"),
            ));
        }
        Ok(names)
    }

    /// The pose rate (Hz) and the window (samples) the metadata declares.
    fn timing(&self, metadata: &BTreeMap<String, String>) -> Result<(f64, usize), ModelError> {
        let rate_raw = self.meta(metadata, "rate_hz", &["rate"])?;
        let rate_hz: f64 = rate_raw
            .trim()
            .parse()
            .ok()
            .filter(|r: &f64| r.is_finite() && *r > 0.0)
            .ok_or_else(|| self.bad_meta("rate_hz", &rate_raw, "not a positive number".into()))?;
        let window_raw = self.meta(metadata, "window", &["window_samples"])?;
        let window: usize = window_raw
            .trim()
            .parse()
            .ok()
            .filter(|w| *w > 0)
            .ok_or_else(|| self.bad_meta("window", &window_raw, "not a positive integer".into()))?;
        Ok((rate_hz, window))
    }

    /// The declared window agrees with the input's, and both with what the caller expects.
    fn expectations(
        &self,
        window: usize,
        rate_hz: f64,
        input_window: Option<usize>,
        expect: &ModelExpectations,
    ) -> Result<(), ModelError> {
        let mismatch = |what, found: String, expected: String, why| ModelError::Mismatch {
            path: self.path.clone(),
            what,
            found,
            expected,
            why,
        };
        if let Some(w) = input_window.filter(|w| *w != window) {
            return Err(mismatch(
                "metadata window",
                window.to_string(),
                w.to_string(),
                "the `poses` input's window dimension",
            ));
        }
        if let Some(w) = expect.window.filter(|w| *w != window) {
            return Err(mismatch(
                "window",
                window.to_string(),
                w.to_string(),
                "the decoder's expected window",
            ));
        }
        if let Some(r) = expect.rate_hz {
            if (r - rate_hz).abs() > 1e-9 * r.max(1.0) {
                return Err(mismatch(
                    "rate",
                    format!("{rate_hz} Hz"),
                    format!("{r} Hz"),
                    "the decoder's expected pose rate",
                ));
            }
        }
        Ok(())
    }
}

fn fmt_dims(d: &[Option<usize>]) -> String {
    let parts: Vec<String> = d
        .iter()
        .map(|x| x.map_or("?".to_string(), |v| v.to_string()))
        .collect();
    format!("[{}]", parts.join(", "))
}

// ---------------------------------------------------------------------------------------------
// A minimal protobuf reader for the ModelProto fields used above (onnx/onnx.proto3):
// ModelProto { producer_name = 2; graph = 7; opset_import = 8; metadata_props = 14; }
// GraphProto { input = 11; output = 12; }  ValueInfoProto { name = 1; type = 2; }
// TypeProto { tensor_type = 1 } Tensor { elem_type = 1; shape = 2 } TensorShapeProto { dim = 1 }
// Dimension { dim_value = 1; dim_param = 2 }  StringStringEntryProto { key = 1; value = 2 }
// OperatorSetIdProto { domain = 1; version = 2 }

const ELEM_FLOAT: i64 = 1;

#[derive(Debug, Clone, PartialEq)]
enum Dim {
    Value(i64),
    Param(String),
    Unknown,
}

#[derive(Debug, Clone, Default)]
struct ValueInfo {
    name: String,
    elem_type: Option<i64>,
    dims: Option<Vec<Dim>>,
}

impl ValueInfo {
    fn describe(&self) -> String {
        let ty = match self.elem_type {
            Some(ELEM_FLOAT) => "f32".to_string(),
            Some(t) => format!("element type {t}"),
            None => "untyped".to_string(),
        };
        match &self.dims {
            None => format!("{ty} of unknown rank"),
            Some(d) => {
                let parts: Vec<String> = d
                    .iter()
                    .map(|x| match x {
                        Dim::Value(v) => v.to_string(),
                        Dim::Param(p) => p.clone(),
                        Dim::Unknown => "?".into(),
                    })
                    .collect();
                format!("{ty} [{}]", parts.join(", "))
            }
        }
    }
}

#[derive(Debug, Default)]
struct ModelProto {
    producer: String,
    opset: Option<i64>,
    inputs: Vec<ValueInfo>,
    outputs: Vec<ValueInfo>,
    metadata: Vec<(String, String)>,
}

enum Field<'a> {
    Varint(u64),
    Bytes(&'a [u8]),
    Other,
}

struct Reader<'a> {
    buf: &'a [u8],
}

impl<'a> Reader<'a> {
    fn varint(&mut self) -> Result<u64, String> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let (&b, rest) = self.buf.split_first().ok_or("truncated varint")?;
            self.buf = rest;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err("varint too long".into())
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        if n > self.buf.len() {
            return Err(format!(
                "field of {n} bytes overruns the message ({} left)",
                self.buf.len()
            ));
        }
        let (a, b) = self.buf.split_at(n);
        self.buf = b;
        Ok(a)
    }

    fn next(&mut self) -> Result<Option<(u64, Field<'a>)>, String> {
        if self.buf.is_empty() {
            return Ok(None);
        }
        let key = self.varint()?;
        let (num, wire) = (key >> 3, key & 7);
        if num == 0 {
            return Err("field number 0".into());
        }
        let f = match wire {
            0 => Field::Varint(self.varint()?),
            1 => {
                self.take(8)?;
                Field::Other
            }
            2 => {
                let n = self.varint()? as usize;
                Field::Bytes(self.take(n)?)
            }
            5 => {
                self.take(4)?;
                Field::Other
            }
            w => return Err(format!("unsupported wire type {w}")),
        };
        Ok(Some((num, f)))
    }
}

fn each<'a>(
    buf: &'a [u8],
    mut f: impl FnMut(u64, Field<'a>) -> Result<(), String>,
) -> Result<(), String> {
    let mut r = Reader { buf };
    while let Some((n, v)) = r.next()? {
        f(n, v)?;
    }
    Ok(())
}

fn string(b: &[u8]) -> Result<String, String> {
    String::from_utf8(b.to_vec()).map_err(|_| "invalid UTF-8 string".to_string())
}

fn parse_value_info(buf: &[u8]) -> Result<ValueInfo, String> {
    let mut v = ValueInfo::default();
    each(buf, |n, f| {
        match (n, f) {
            (1, Field::Bytes(b)) => v.name = string(b)?,
            (2, Field::Bytes(ty)) => each(ty, |n, f| {
                if let (1, Field::Bytes(tensor)) = (n, f) {
                    each(tensor, |n, f| {
                        match (n, f) {
                            (1, Field::Varint(t)) => v.elem_type = Some(t as i64),
                            (2, Field::Bytes(shape)) => {
                                let mut dims = Vec::new();
                                each(shape, |n, f| {
                                    if let (1, Field::Bytes(dim)) = (n, f) {
                                        let mut d = Dim::Unknown;
                                        each(dim, |n, f| {
                                            match (n, f) {
                                                (1, Field::Varint(x)) => d = Dim::Value(x as i64),
                                                (2, Field::Bytes(p)) => d = Dim::Param(string(p)?),
                                                _ => {}
                                            }
                                            Ok(())
                                        })?;
                                        dims.push(d);
                                    }
                                    Ok(())
                                })?;
                                v.dims = Some(dims);
                            }
                            _ => {}
                        }
                        Ok(())
                    })?;
                }
                Ok(())
            })?,
            _ => {}
        }
        Ok(())
    })?;
    Ok(v)
}

fn parse_model(bytes: &[u8]) -> Result<ModelProto, String> {
    if bytes.is_empty() {
        return Err("empty file".into());
    }
    let mut m = ModelProto::default();
    let mut ir_version = None;
    let mut graph_seen = false;
    each(bytes, |n, f| {
        match (n, f) {
            (1, Field::Varint(v)) => ir_version = Some(v),
            (2, Field::Bytes(b)) => m.producer = string(b)?,
            (7, Field::Bytes(g)) => {
                graph_seen = true;
                each(g, |n, f| {
                    match (n, f) {
                        (11, Field::Bytes(b)) => m.inputs.push(parse_value_info(b)?),
                        (12, Field::Bytes(b)) => m.outputs.push(parse_value_info(b)?),
                        _ => {}
                    }
                    Ok(())
                })?;
            }
            (8, Field::Bytes(b)) => {
                let (mut domain, mut version) = (String::new(), None);
                each(b, |n, f| {
                    match (n, f) {
                        (1, Field::Bytes(d)) => domain = string(d)?,
                        (2, Field::Varint(v)) => version = Some(v as i64),
                        _ => {}
                    }
                    Ok(())
                })?;
                if domain.is_empty() || domain == "ai.onnx" {
                    m.opset = version;
                }
            }
            (14, Field::Bytes(b)) => {
                let (mut k, mut v) = (String::new(), String::new());
                each(b, |n, f| {
                    match (n, f) {
                        (1, Field::Bytes(x)) => k = string(x)?,
                        (2, Field::Bytes(x)) => v = string(x)?,
                        _ => {}
                    }
                    Ok(())
                })?;
                m.metadata.push((k, v));
            }
            _ => {}
        }
        Ok(())
    })?;
    if ir_version.is_none() {
        return Err("no ir_version field".into());
    }
    if !graph_seen {
        return Err("no graph".into());
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn garbage_is_not_onnx() {
        let e =
            inspect_bytes(b"hello, world", "x.onnx", &ModelExpectations::default()).unwrap_err();
        assert!(matches!(e, ModelError::NotOnnx { .. }), "{e}");
        let e = inspect_bytes(b"", "x.onnx", &ModelExpectations::default()).unwrap_err();
        assert!(e.to_string().contains("empty"), "{e}");
    }

    #[test]
    fn varints_round_trip() {
        let mut r = Reader {
            buf: &[0xac, 0x02, 0x01],
        };
        assert_eq!(r.varint().unwrap(), 300);
        assert_eq!(r.varint().unwrap(), 1);
        assert!(r.varint().is_err());
    }
}
