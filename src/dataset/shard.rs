//! Shard files (safetensors) and the manifest.
//!
//! The writer is hand-written so that identical content gives identical bytes: the header is JSON
//! with sorted keys (tensors and `__metadata__`), padded with spaces to a multiple of 8 bytes; the
//! data holds the f32 tensors first, then the u8 ones, so every f32 tensor is 4-byte aligned for
//! zero-copy readers. Reading goes through the `safetensors` crate, which also checks the writer.
//!
//! Tensors (DESIGN.md, plus `t_exec_s`): `poses` f32 [n, L, 9] (position, observer frame, m; then
//! R6D = `[r00, r10, r20, r01, r11, r21]`, the first two columns of the body(FLU) → observer
//! rotation), `class` u8 [n], `seg` u8 [n, L], `size` f32 [n] (m), `normal` f32 [n, 3],
//! `completeness` f32 [n], `snr` f32 [n] (NaN for class 0), `t_exec_s` f32 [n] (s, 0 for class 0).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::config::DatasetConfig;
use super::generate::{RejectionStats, Sample, GENERATOR_VERSION, POSE_DIM};
use super::DatasetError;

/// File name of the manifest in a dataset folder.
pub const MANIFEST: &str = "manifest.json";

/// Value of the `format` metadata key.
pub const FORMAT: &str = "swarmsign-dataset";

/// Documentation of the `poses` layout, stored in the metadata.
pub const POSES_LAYOUT: &str = "poses[n, L, 9] = position x, y, z (observer frame: x right, y down, z depth; m), \
then R6D = r00, r10, r20, r01, r11, r21 (first two columns, column-major, of the rotation body FLU -> observer)";

/// The column-oriented content of a shard.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ShardData {
    /// Samples in the shard.
    pub n: usize,
    /// Window length L.
    pub window: usize,
    /// `[n, L, 9]`.
    pub poses: Vec<f32>,
    /// `[n]`.
    pub class: Vec<u8>,
    /// `[n, L]`.
    pub seg: Vec<u8>,
    /// `[n]`.
    pub size: Vec<f32>,
    /// `[n, 3]`.
    pub normal: Vec<f32>,
    /// `[n]`.
    pub completeness: Vec<f32>,
    /// `[n]`.
    pub snr: Vec<f32>,
    /// `[n]`.
    pub t_exec_s: Vec<f32>,
}

impl ShardData {
    /// Gathers samples (in order) into columns.
    pub fn from_samples(samples: &[Sample], window: usize) -> Self {
        let mut d = ShardData {
            n: samples.len(),
            window,
            ..Default::default()
        };
        for s in samples {
            d.poses.extend_from_slice(&s.poses);
            d.class.push(s.class);
            d.seg.extend_from_slice(&s.seg);
            d.size.push(s.size_m);
            d.normal.extend_from_slice(&s.normal);
            d.completeness.push(s.completeness);
            d.snr.push(s.snr);
            d.t_exec_s.push(s.t_exec_s);
        }
        d
    }
}

#[derive(Serialize)]
struct TensorInfo {
    dtype: &'static str,
    shape: Vec<usize>,
    data_offsets: [usize; 2],
}

enum Column<'a> {
    F32(&'a [f32]),
    U8(&'a [u8]),
}

/// Writes a shard; identical inputs give identical bytes. Writes to a temporary name, then renames.
pub fn write_shard(
    path: &Path,
    data: &ShardData,
    metadata: &BTreeMap<String, String>,
) -> Result<(), DatasetError> {
    let (n, l) = (data.n, data.window);
    // f32 first, then u8 (alignment); each group in name order.
    let columns: [(&str, Vec<usize>, Column); 8] = [
        ("completeness", vec![n], Column::F32(&data.completeness)),
        ("normal", vec![n, 3], Column::F32(&data.normal)),
        ("poses", vec![n, l, POSE_DIM], Column::F32(&data.poses)),
        ("size", vec![n], Column::F32(&data.size)),
        ("snr", vec![n], Column::F32(&data.snr)),
        ("t_exec_s", vec![n], Column::F32(&data.t_exec_s)),
        ("class", vec![n], Column::U8(&data.class)),
        ("seg", vec![n, l], Column::U8(&data.seg)),
    ];
    let mut header: BTreeMap<String, serde_json::Value> = BTreeMap::new();
    let mut offset = 0usize;
    for (name, shape, col) in &columns {
        let (dtype, bytes, len) = match col {
            Column::F32(v) => ("F32", 4 * v.len(), v.len()),
            Column::U8(v) => ("U8", v.len(), v.len()),
        };
        assert_eq!(
            len,
            shape.iter().product::<usize>(),
            "column {name} has the wrong length"
        );
        let info = TensorInfo {
            dtype,
            shape: shape.clone(),
            data_offsets: [offset, offset + bytes],
        };
        header.insert(
            name.to_string(),
            serde_json::to_value(info).expect("serialisable"),
        );
        offset += bytes;
    }
    header.insert(
        "__metadata__".into(),
        serde_json::to_value(metadata).expect("serialisable"),
    );
    let mut json = serde_json::to_string(&header).expect("serialisable");
    while !json.len().is_multiple_of(8) {
        json.push(' ');
    }
    let io_err = |source| DatasetError::Io {
        path: path.display().to_string(),
        source,
    };
    let tmp = path.with_extension("safetensors.partial");
    let file = std::fs::File::create(&tmp).map_err(io_err)?;
    let mut w = std::io::BufWriter::with_capacity(1 << 20, file);
    w.write_all(&(json.len() as u64).to_le_bytes())
        .map_err(io_err)?;
    w.write_all(json.as_bytes()).map_err(io_err)?;
    let mut buf = Vec::with_capacity(1 << 16);
    for (_, _, col) in &columns {
        match col {
            Column::F32(v) => {
                for chunk in v.chunks(1 << 14) {
                    buf.clear();
                    for x in chunk {
                        buf.extend_from_slice(&x.to_le_bytes());
                    }
                    w.write_all(&buf).map_err(io_err)?;
                }
            }
            Column::U8(v) => w.write_all(v).map_err(io_err)?,
        }
    }
    w.flush().map_err(io_err)?;
    drop(w);
    std::fs::rename(&tmp, path).map_err(io_err)
}

/// Reads a shard back (through the `safetensors` crate) with its metadata.
pub fn read_shard(path: &Path) -> Result<(ShardData, BTreeMap<String, String>), DatasetError> {
    let bad = |problem: String| DatasetError::Format {
        path: path.display().to_string(),
        problem,
    };
    let bytes = std::fs::read(path).map_err(|source| DatasetError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let metadata: BTreeMap<String, String> = meta
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let f32s = |name: &str| -> Result<(Vec<f32>, Vec<usize>), DatasetError> {
        let t = st.tensor(name).map_err(|e| bad(format!("{name}: {e}")))?;
        if t.dtype() != safetensors::Dtype::F32 {
            return Err(bad(format!("{name}: expected F32, got {:?}", t.dtype())));
        }
        let v = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok((v, t.shape().to_vec()))
    };
    let u8s = |name: &str| -> Result<(Vec<u8>, Vec<usize>), DatasetError> {
        let t = st.tensor(name).map_err(|e| bad(format!("{name}: {e}")))?;
        if t.dtype() != safetensors::Dtype::U8 {
            return Err(bad(format!("{name}: expected U8, got {:?}", t.dtype())));
        }
        Ok((t.data().to_vec(), t.shape().to_vec()))
    };
    let (poses, shape) = f32s("poses")?;
    if shape.len() != 3 || shape[2] != POSE_DIM {
        return Err(bad(format!(
            "poses: expected [n, L, {POSE_DIM}], got {shape:?}"
        )));
    }
    let (n, window) = (shape[0], shape[1]);
    let data = ShardData {
        n,
        window,
        poses,
        class: u8s("class")?.0,
        seg: u8s("seg")?.0,
        size: f32s("size")?.0,
        normal: f32s("normal")?.0,
        completeness: f32s("completeness")?.0,
        snr: f32s("snr")?.0,
        t_exec_s: f32s("t_exec_s")?.0,
    };
    if data.class.len() != n || data.seg.len() != n * window || data.normal.len() != 3 * n {
        return Err(bad("tensor shapes disagree with poses".into()));
    }
    Ok((data, metadata))
}

/// One shard file in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardEntry {
    /// File name, relative to the dataset folder.
    pub file: String,
    /// Index of its first sample.
    pub first: u64,
    /// Samples in it.
    pub samples: u64,
}

/// `manifest.json`: what the full dataset is. Every share (`--shard K/N`) writes the same one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// [`GENERATOR_VERSION`].
    pub generator_version: String,
    /// The crate version that wrote it.
    pub crate_version: String,
    /// Dataset name.
    pub name: String,
    /// Master seed.
    pub seed: u64,
    /// Samples in the whole dataset.
    pub samples: u64,
    /// Pose rate [Hz].
    pub rate_hz: f64,
    /// Window length L [samples].
    pub window: usize,
    /// Layout of `poses`.
    pub poses_layout: String,
    /// Class names by id.
    pub class_names: Vec<String>,
    /// The full config.
    pub config: DatasetConfig,
    /// The shard files, in sample order.
    pub shards: Vec<ShardEntry>,
}

impl Manifest {
    /// The manifest of a config.
    pub fn new(cfg: &DatasetConfig) -> Self {
        let count = cfg.shard_count();
        let size = cfg.dataset.shard_size as u64;
        let total = cfg.dataset.samples as u64;
        let shards = (0..count)
            .map(|j| {
                let first = j as u64 * size;
                ShardEntry {
                    file: format!("shard-{j:05}-of-{count:05}.safetensors"),
                    first,
                    samples: size.min(total - first),
                }
            })
            .collect();
        Manifest {
            format: FORMAT.into(),
            generator_version: GENERATOR_VERSION.into(),
            crate_version: env!("CARGO_PKG_VERSION").into(),
            name: cfg.dataset.name.clone(),
            seed: cfg.dataset.seed,
            samples: total,
            rate_hz: cfg.sampling.rate_hz,
            window: cfg.sampling.window_samples(),
            poses_layout: POSES_LAYOUT.into(),
            class_names: crate::kineme::CLASS_NAMES
                .iter()
                .map(|s| s.to_string())
                .collect(),
            config: cfg.clone(),
            shards,
        }
    }

    /// Writes it as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<(), DatasetError> {
        let mut text = serde_json::to_string_pretty(self).expect("serialisable");
        text.push('\n');
        std::fs::write(path, text).map_err(|source| DatasetError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Reads one.
    pub fn read(path: &Path) -> Result<Self, DatasetError> {
        let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Io {
            path: path.display().to_string(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|e| DatasetError::Format {
            path: path.display().to_string(),
            problem: e.to_string(),
        })
    }
}

/// The metadata of shard `j`: format, versions, config, seed, its place, its rejection tally.
pub fn shard_metadata(
    cfg: &DatasetConfig,
    manifest: &Manifest,
    j: usize,
    stats: &RejectionStats,
) -> BTreeMap<String, String> {
    let e = &manifest.shards[j];
    let mut m = BTreeMap::new();
    m.insert("format".into(), FORMAT.into());
    m.insert("generator_version".into(), GENERATOR_VERSION.into());
    m.insert("crate_version".into(), env!("CARGO_PKG_VERSION").into());
    m.insert(
        "config".into(),
        serde_json::to_string(cfg).expect("serialisable"),
    );
    m.insert("seed".into(), cfg.dataset.seed.to_string());
    m.insert("shard".into(), j.to_string());
    m.insert("shard_count".into(), manifest.shards.len().to_string());
    m.insert("first_sample".into(), e.first.to_string());
    m.insert("samples".into(), e.samples.to_string());
    m.insert("rate_hz".into(), cfg.sampling.rate_hz.to_string());
    m.insert("window".into(), manifest.window.to_string());
    m.insert("poses_layout".into(), POSES_LAYOUT.into());
    m.insert(
        "rejections".into(),
        serde_json::to_string(stats).expect("serialisable"),
    );
    m
}
