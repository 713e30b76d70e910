//! The receiver-side decoder: an ONNX model (the multi-task Transformer of the training kit) run
//! by ONNX Runtime or tract, fed with 12 s pose windows cut from a timestamped pose stream, and
//! turned into kineme messages.
//!
//! Pieces:
//! - [`backend`]: which inference engine runs the model (ONNX Runtime dylib or tract; one per
//!   process);
//! - [`model`]: the model checks (contract of DESIGN.md, metadata, window and rate);
//! - [`window`]: pose samples, file readers, resampling an irregular stream onto the 30 Hz grid,
//!   the gap policy and the sliding windows;
//! - [`messages`]: from per-window outputs to messages, reported once.
//!
//! Entry points for the CLI:
//! - [`Decoder::load`]`(path, BackendChoice)` → a checked model in a session;
//! - [`read_pose_file`]`(path)` → pose samples from CSV (`t,x,y,z,qw,qx,qy,qz`) or JSON lines
//!   (`{"t":..,"p":[x,y,z],"q":[w,x,y,z]}`);
//! - [`decode_stream`]`(&mut decoder, &samples, &DecodeConfig)` → [`Message`]s, printed with
//!   [`messages::format_table`] or [`Message::to_json_line`].
//!
//! ```no_run
//! use swarmsign::decoder::{decode_stream, read_pose_file, BackendChoice, DecodeConfig, Decoder};
//!
//! let mut decoder = Decoder::load("models/decoder.onnx".as_ref(), BackendChoice::Auto)?;
//! let samples = read_pose_file("flight.csv".as_ref())?;
//! let decoded = decode_stream(&mut decoder, &samples, &DecodeConfig::default())?;
//! for m in &decoded.messages {
//!     println!("{}", m.to_json_line());
//! }
//! # Ok::<(), swarmsign::decoder::DecoderError>(())
//! ```
//!
//! Units and frames: positions in the observer (camera) frame, x right, y down, z forward, in
//! metres; orientations as unit quaternions (w, x, y, z) of the rotation body → observer; times in
//! seconds.

pub mod backend;
pub mod messages;
pub mod model;
pub mod size;
pub mod window;

use std::path::Path;

use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::TensorRef;

pub use backend::{active_backend, BackendChoice, BackendError, BackendKind};
pub use messages::{Message, MessageConfig, MessageTracker, NormalSource, SizeSource};
pub use model::{ModelError, ModelExpectations, ModelInfo, NUM_CLASSES, POSE_DIM};
pub use window::{read_pose_file, GapPolicy, PoseSample, ReadError, StreamStats, WindowConfig};

/// Why decoding failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DecoderError {
    /// The model file was refused.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// No backend could be set up.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// The backend could not create a session for the model.
    #[error("model {path}: the {backend} backend cannot load it: {message}")]
    Session {
        /// The model file.
        path: String,
        /// The backend.
        backend: String,
        /// What it said.
        message: String,
    },
    /// Inference failed.
    #[error("inference ({backend}): {message}")]
    Run {
        /// The backend.
        backend: String,
        /// What it said.
        message: String,
    },
    /// A pose file could not be read.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// The input batch has the wrong length.
    #[error("input has {len} floats, not a multiple of window × 9 = {per}")]
    BadInput {
        /// Floats given.
        len: usize,
        /// Floats per window.
        per: usize,
    },
}

/// Session settings.
#[derive(Debug, Clone, PartialEq)]
pub struct DecoderConfig {
    /// Threads inside one inference (ONNX Runtime's intra-op pool; tract runs on one). Default 1:
    /// the receiver shares its cores with the flight loop.
    pub intra_threads: usize,
    /// What the model must declare (default: 360 samples at 30 Hz).
    pub expect: ModelExpectations,
}

impl Default for DecoderConfig {
    fn default() -> Self {
        Self {
            intra_threads: 1,
            expect: ModelExpectations::default(),
        }
    }
}

/// The raw outputs of one inference on `batch` windows, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    /// Windows in the batch.
    pub batch: usize,
    /// Window length (samples).
    pub window: usize,
    /// `[batch, 10]`.
    pub class_logits: Vec<f32>,
    /// `[batch, window, 10]`.
    pub seg_logits: Vec<f32>,
    /// `[batch]` (m).
    pub size: Vec<f32>,
    /// `[batch, 3]` (unit, observer frame).
    pub normal: Vec<f32>,
}

impl Outputs {
    /// The class logits of window `i`.
    pub fn class_logits(&self, i: usize) -> &[f32] {
        &self.class_logits[i * NUM_CLASSES..(i + 1) * NUM_CLASSES]
    }

    /// The segmentation logits of window `i`, `[window, 10]`.
    pub fn seg_logits(&self, i: usize) -> &[f32] {
        let n = self.window * NUM_CLASSES;
        &self.seg_logits[i * n..(i + 1) * n]
    }

    /// The normal of window `i`.
    pub fn normal(&self, i: usize) -> [f32; 3] {
        [
            self.normal[3 * i],
            self.normal[3 * i + 1],
            self.normal[3 * i + 2],
        ]
    }
}

/// A checked model in an inference session.
pub struct Decoder {
    session: Session,
    info: ModelInfo,
    backend: BackendKind,
    path: String,
}

impl std::fmt::Debug for Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Decoder")
            .field("path", &self.path)
            .field("backend", &self.backend)
            .field("info", &self.info)
            .finish()
    }
}

impl Decoder {
    /// Checks the model and opens a session with default settings (one thread).
    pub fn load(path: &Path, backend: BackendChoice) -> Result<Decoder, DecoderError> {
        Self::load_with(path, backend, &DecoderConfig::default())
    }

    /// Checks the model and opens a session.
    pub fn load_with(
        path: &Path,
        backend: BackendChoice,
        cfg: &DecoderConfig,
    ) -> Result<Decoder, DecoderError> {
        let info = model::inspect(path, &cfg.expect)?;
        let (kind, env) = backend::ensure_backend(&backend)?;
        let session_err = |message: String| DecoderError::Session {
            path: path.display().to_string(),
            backend: kind.name().to_string(),
            message,
        };
        let session = Session::builder(&env)
            .map_err(|e| session_err(e.to_string()))?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|e| session_err(e.to_string()))?
            .with_intra_threads(cfg.intra_threads.max(1))
            .map_err(|e| session_err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| session_err(e.to_string()))?
            .commit_from_file(path)
            .map_err(|e| session_err(e.to_string()))?;
        tracing::info!(
            "decoder {} on {kind}: window {} at {} Hz",
            path.display(),
            info.window,
            info.rate_hz
        );
        Ok(Decoder {
            session,
            info,
            backend: kind,
            path: path.display().to_string(),
        })
    }

    /// What the model's metadata says.
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// The backend running it.
    pub fn backend(&self) -> &BackendKind {
        &self.backend
    }

    /// The model file.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Runs the model on `poses`, `[batch, window, 9]` row-major (batch = len / (window · 9)).
    pub fn infer(&mut self, poses: &[f32]) -> Result<Outputs, DecoderError> {
        let w = self.info.window;
        let per = w * POSE_DIM;
        if poses.is_empty() || !poses.len().is_multiple_of(per) {
            return Err(DecoderError::BadInput {
                len: poses.len(),
                per,
            });
        }
        let batch = poses.len() / per;
        let backend = self.backend.name().to_string();
        let run_err = |message: String| DecoderError::Run {
            backend: backend.clone(),
            message,
        };
        let input = TensorRef::from_array_view(([batch, w, POSE_DIM], poses))
            .map_err(|e| run_err(e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs!["poses" => input])
            .map_err(|e| run_err(e.to_string()))?;
        let take = |name: &str, len: usize| -> Result<Vec<f32>, DecoderError> {
            let v = outputs
                .get(name)
                .ok_or_else(|| run_err(format!("no output `{name}`")))?;
            let (_, data) = v
                .try_extract_tensor::<f32>()
                .map_err(|e| run_err(format!("{name}: {e}")))?;
            if data.len() != len {
                return Err(run_err(format!(
                    "{name}: {} values, expected {len}",
                    data.len()
                )));
            }
            Ok(data.to_vec())
        };
        Ok(Outputs {
            batch,
            window: w,
            class_logits: take("class_logits", batch * NUM_CLASSES)?,
            seg_logits: take("seg_logits", batch * w * NUM_CLASSES)?,
            size: take("size", batch)?,
            normal: take("normal", batch * 3)?,
        })
    }
}

/// Settings of [`decode_stream`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DecodeConfig {
    /// Resampling, gap policy and sliding windows.
    pub window: WindowConfig,
    /// Message extraction.
    pub messages: MessageConfig,
    /// Windows per inference call (default 8 via [`DecodeConfig::batch`]; 0 counts as 1).
    pub batch: usize,
}

impl DecodeConfig {
    /// Windows per inference call.
    pub fn batch(&self) -> usize {
        if self.batch == 0 {
            8
        } else {
            self.batch
        }
    }
}

/// What [`decode_stream`] produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    /// The messages, in order of end time.
    pub messages: Vec<Message>,
    /// Windows decoded.
    pub windows: usize,
    /// What the resampler did with the stream.
    pub stats: StreamStats,
}

/// Decodes a recorded pose stream: resample (gap policy), slide a window every stride, infer in
/// batches, extract messages (each reported once).
pub fn decode_stream(
    decoder: &mut Decoder,
    samples: &[PoseSample],
    cfg: &DecodeConfig,
) -> Result<Decoded, DecoderError> {
    let rate = decoder.info().rate_hz;
    let window = decoder.info().window;
    let grid = window::resample(samples, rate, &cfg.window.gaps);
    let starts = grid.window_starts(window, cfg.window.stride_samples(rate));
    let mut tracker = MessageTracker::new(cfg.messages.clone(), rate);
    let per = window * POSE_DIM;
    let mut buf = Vec::with_capacity(cfg.batch() * per);
    for chunk in starts.chunks(cfg.batch()) {
        buf.clear();
        for &s in chunk {
            grid.window_features(s, window, &mut buf);
        }
        let out = decoder.infer(&buf)?;
        for (i, &s) in chunk.iter().enumerate() {
            tracker.push(grid.time(s), &out, i, Some(&buf[i * per..(i + 1) * per]));
        }
    }
    Ok(Decoded {
        messages: tracker.into_messages(),
        windows: starts.len(),
        stats: grid.stats.clone(),
    })
}
