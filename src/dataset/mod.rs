//! The procedural dataset generator (the paper's "Creation of the synthetic dataset").
//!
//! Each sample is a 12 s window (360 poses at 30 Hz) cut from a motion stream: bounded random walk
//! → 0.5 s hover → kineme → 0.5 s hover → random walk, all rest-to-rest minimum-snap pieces in the
//! observer frame (camera: x right, y down, z depth). Every piece passes the trajectory core's
//! feasibility check with observer-frame gravity, the pose stream gets the orientation from
//! differential flatness and the observation noise of a monocular RGB pose estimator, and
//! samples under the SNR floor are regenerated. Output: safetensors shards plus a manifest
//! (DESIGN.md, "Dataset shards").
//!
//! Determinism: sample `i` draws only from ChaCha8 seeded with `(seed, stream i)`, so the bytes do
//! not depend on the thread count or on how the shards are spread over machines.
//!
//! ```
//! use swarmsign::dataset::{DatasetConfig, Generator};
//!
//! let cfg = DatasetConfig::from_toml_str("[dataset]\nname = \"doc\"\nsamples = 4\nseed = 7\n", "doc").unwrap();
//! let generator = Generator::new(&cfg);
//! let s = generator.sample(3).unwrap();
//! assert_eq!(s.poses.len(), 360 * 9);
//! assert_eq!(s, generator.sample(3).unwrap());
//! ```

pub mod config;
mod flown;
pub mod generate;
pub mod inspect;
pub mod labels;
mod motion;
pub mod noise;
pub mod orientation;
pub mod shard;

pub use config::DatasetConfig;
pub use generate::{generate, ClassCounts, GenerateSummary, Generator, RejectionStats, Sample};
pub use inspect::{inspect, InspectReport};

/// Why dataset generation or inspection failed.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The config is malformed or has unknown keys.
    #[error("dataset config {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What the parser said (names the key and the line).
        message: String,
    },
    /// The config cannot produce samples.
    #[error("dataset config {path}: {key} {problem}")]
    Invalid {
        /// The file.
        path: String,
        /// The key, dotted (`noise.snr_min`).
        key: String,
        /// Why.
        problem: String,
    },
    /// A sample hit the attempt cap.
    #[error(
        "sample {index} (class {class}) was rejected {attempts} times (dataset.max_attempts): \
         {} kineme infeasible, {} walk infeasible, {} under noise.snr_min, {} closer than \
         sampling.min_depth_m, {} solver errors; widen the ranges, lower noise.snr_min or relax \
         the vehicle limits",
        counts.kineme_infeasible, counts.walk_infeasible, counts.snr_low, counts.too_close, counts.solver_error
    )]
    Exhausted {
        /// Sample index.
        index: u64,
        /// Its class.
        class: u8,
        /// The cap.
        attempts: u32,
        /// What happened to the attempts.
        counts: ClassCounts,
    },
    /// A bad `--shard K/N`.
    #[error("{0}")]
    BadShard(String),
    /// A shard or manifest is not what this generator writes.
    #[error("{path}: {problem}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        problem: String,
    },
}
