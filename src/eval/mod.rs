//! Evaluation of a decoder on a dataset folder, with the paper's metrics and baselines.
//!
//! [`run`]`(&mut decoder, data_dir, out_dir, &progress)` reads every shard of the folder (listed
//! by its `manifest.json`, or every `*.safetensors` file when there is none), runs the model on
//! every window and writes to `out_dir`:
//! - `report.json`: the whole [`EvalReport`];
//! - `report.md`: the tables: headline metrics (model, PCA on the whole window, PCA on the
//!   communicative part), per-class F1, confusion matrix, time offsets, heatmap links;
//! - `heatmap_{f1_classif,f1_seg,geodesic_mean,size_mae}.svg`: the paper's heatmaps,
//!   completeness Φ_r (rows) × size (columns), on communicative samples only, sample count in
//!   each cell.
//!
//! Metrics are those of [`metrics`] (the paper's definitions). The PCA baseline is [`pca`].
//!
//! **Time offsets** (the paper's last table): every communicative sample whose kineme lies fully in
//! its window (Φ_r = 1) gives a stream made of its kineme poses with hover (its first and last
//! kineme pose repeated) before and after; a window is cut centred on the kineme centre plus the
//! offset (a positive offset moves the window later, so the kineme appears earlier in it), for
//! offsets −9 … +9 s (default step 3 s). Labels follow the cut: a window with no kineme pose left
//! is class 0. At most `offset_samples` kinemes are used (default 500, the first ones in file
//! order).
//!
//! **Duration sweep** ([`sweep`]): centred complete kinemes of the codebook's sizes at 4 m, drawn
//! afresh at each kineme duration from 3 to 12 s; class accuracy, size MAE, median E_G per
//! duration (how short the codebook's kinemes may be).
//!
//! A shard that cannot be read, or whose window differs from the model's, is reported in
//! `failures` and skipped; the evaluation goes on (the caller sets the exit code).
//!
//! ```no_run
//! use swarmsign::decoder::{BackendChoice, Decoder};
//!
//! let mut decoder = Decoder::load("models/decoder.onnx".as_ref(), BackendChoice::Auto)?;
//! let bar = indicatif::ProgressBar::hidden();
//! let report = swarmsign::eval::run(&mut decoder, "data/test".as_ref(), "out/eval".as_ref(), &bar)?;
//! println!("F1 classif {:?}, {} failures", report.model.f1_classif, report.failures.len());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod metrics;
pub mod pca;
pub mod report;
pub mod sweep;

use std::path::{Path, PathBuf};

use indicatif::ProgressBar;
use nalgebra::Vector3;
use serde::Serialize;

use crate::dataset::shard::{read_shard, Manifest, ShardData, MANIFEST};
use crate::decoder::messages::argmax;
use crate::decoder::{Decoder, DecoderError, NUM_CLASSES, POSE_DIM};
use crate::kineme::CLASS_NAMES;
use metrics::{Metrics, NormalMetrics, Sample};

/// Why an evaluation could not run at all (per-shard problems are reported, not raised).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// The data folder cannot be listed or holds no shard.
    #[error("dataset {path}: {problem}")]
    Data {
        /// The folder.
        path: String,
        /// What is wrong.
        problem: String,
    },
    /// The dataset and the model disagree (window or rate).
    #[error("dataset {path} has {what} {data}, the model {model}")]
    Mismatch {
        /// The folder.
        path: String,
        /// "window" or "rate".
        what: &'static str,
        /// The dataset's value.
        data: String,
        /// The model's value.
        model: String,
    },
    /// Inference failed.
    #[error(transparent)]
    Decoder(#[from] DecoderError),
    /// The report could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
}

/// Evaluation settings.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalConfig {
    /// Windows per inference call. Default 16.
    pub batch: usize,
    /// Time offsets (s). Default −9, −6, −3, 0, 3, 6, 9.
    pub offsets_s: Vec<f64>,
    /// Most kinemes used for the offset table. Default 500.
    pub offset_samples: usize,
    /// Completeness bin edges of the heatmaps. Default 0, 0.2, …, 1.
    pub completeness_edges: Vec<f64>,
    /// Size bin edges of the heatmaps (m). Default 0, 0.2, …, 1.
    pub size_edges_m: Vec<f64>,
    /// Kineme sizes of the duration sweep (m). Default: the embedded codebook's levels.
    pub sweep_sizes_m: Vec<f64>,
    /// Windows per duration and size in the sweep; 0 = no sweep. Default 30.
    pub sweep_per_size: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            batch: 16,
            offsets_s: vec![-9.0, -6.0, -3.0, 0.0, 3.0, 6.0, 9.0],
            offset_samples: 500,
            completeness_edges: vec![0.0, 0.2, 0.4, 0.6, 0.8, 1.0],
            size_edges_m: vec![0.0, 0.2, 0.4, 0.6, 0.8, 1.0],
            sweep_sizes_m: crate::kineme::codebook::Codebook::embedded().levels_m,
            sweep_per_size: 30,
        }
    }
}

/// Per-class F1 row.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassF1 {
    /// Class id.
    pub class: u8,
    /// Class name.
    pub name: String,
    /// F1 as a fraction (`None`: class absent from labels and predictions).
    pub f1: Option<f64>,
    /// Samples with this true class.
    pub support: u64,
}

/// One heatmap: a metric per (completeness bin, size bin).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HeatmapData {
    /// Metric name.
    pub metric: String,
    /// Completeness bin edges (rows).
    pub completeness_edges: Vec<f64>,
    /// Size bin edges (columns, m).
    pub size_edges_m: Vec<f64>,
    /// `cells[row][col]`: (value, samples), `None` when empty.
    pub cells: Vec<Vec<Option<(f64, usize)>>>,
}

/// One row of the time-offset table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OffsetRow {
    /// Offset of the window centre from the kineme centre (s).
    pub offset_s: f64,
    /// The metrics on the shifted windows.
    pub metrics: Metrics,
}

/// Everything an evaluation found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    /// Model file.
    pub model_path: String,
    /// Backend that ran it.
    pub backend: String,
    /// Training config from the model metadata, if any.
    pub train_config: Option<String>,
    /// Data folder.
    pub data_dir: String,
    /// Shards read.
    pub shards: usize,
    /// Items that failed, with why.
    pub failures: Vec<String>,
    /// The model's headline metrics.
    pub model: Metrics,
    /// PCA normal baseline on the whole window (communicative samples).
    pub pca_whole: NormalMetrics,
    /// PCA normal baseline on the communicative part only.
    pub pca_communicative: NormalMetrics,
    /// Per-class F1 of the classification.
    pub per_class: Vec<ClassF1>,
    /// Confusion counts `[true][predicted]`.
    pub confusion: Vec<Vec<u64>>,
    /// The heatmaps (communicative samples).
    pub heatmaps: Vec<HeatmapData>,
    /// The time-offset table.
    pub offsets: Vec<OffsetRow>,
    /// The duration sweep (empty when not run).
    pub durations: Vec<sweep::DurationRow>,
    /// Files written.
    pub files: Vec<String>,
}

/// A sample's labels and context.
#[derive(Debug, Clone)]
struct Labelled {
    truth: Sample,
    completeness: f64,
}

/// Runs the model on `poses` in batches; one prediction per window.
pub fn predict(
    decoder: &mut Decoder,
    poses: &[f32],
    batch: usize,
) -> Result<Vec<Sample>, DecoderError> {
    let w = decoder.info().window;
    let per = w * POSE_DIM;
    let mut out = Vec::with_capacity(poses.len() / per);
    for chunk in poses.chunks(per * batch.max(1)) {
        let o = decoder.infer(chunk)?;
        for i in 0..o.batch {
            let seg = o
                .seg_logits(i)
                .chunks_exact(NUM_CLASSES)
                .map(|r| argmax(r) as u8)
                .collect();
            out.push(Sample {
                class: argmax(o.class_logits(i)) as u8,
                seg,
                size_m: f64::from(o.size[i]),
                normal: o.normal(i).map(f64::from),
            });
        }
    }
    Ok(out)
}

fn list_shards(data_dir: &Path) -> Result<(Vec<PathBuf>, Option<Manifest>), EvalError> {
    let bad = |problem: String| EvalError::Data {
        path: data_dir.display().to_string(),
        problem,
    };
    let manifest_path = data_dir.join(MANIFEST);
    if manifest_path.exists() {
        let m = Manifest::read(&manifest_path).map_err(|e| bad(e.to_string()))?;
        let files = m.shards.iter().map(|s| data_dir.join(&s.file)).collect();
        return Ok((files, Some(m)));
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(data_dir)
        .map_err(|e| bad(e.to_string()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(bad("no manifest.json and no *.safetensors file".into()));
    }
    Ok((files, None))
}

fn positions(poses: &[f32]) -> Vec<Vector3<f64>> {
    poses
        .chunks_exact(POSE_DIM)
        .map(|p| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
        .collect()
}

/// The kineme's pose indices `[first, last]` from the segmentation labels, if contiguous.
fn kineme_span(seg: &[u8], class: u8) -> Option<(usize, usize)> {
    let first = seg.iter().position(|&s| s == class)?;
    let last = seg.iter().rposition(|&s| s == class)?;
    seg[first..=last]
        .iter()
        .all(|&s| s == class)
        .then_some((first, last))
}

/// The offset windows of one kineme (see the module docs): poses and labels per offset.
pub fn offset_windows(
    kineme: &[f32],
    class: u8,
    size_m: f64,
    normal: [f64; 3],
    window: usize,
    rate_hz: f64,
    offsets_s: &[f64],
) -> Vec<(Vec<f32>, Sample)> {
    let k = kineme.len() / POSE_DIM;
    let max_off = offsets_s
        .iter()
        .map(|o| (o.abs() * rate_hz).ceil() as usize)
        .max()
        .unwrap_or(0);
    let pad = window / 2 + max_off + 1;
    let mut stream = Vec::with_capacity((2 * pad + k) * POSE_DIM);
    for _ in 0..pad {
        stream.extend_from_slice(&kineme[..POSE_DIM]);
    }
    stream.extend_from_slice(kineme);
    for _ in 0..pad {
        stream.extend_from_slice(&kineme[(k - 1) * POSE_DIM..]);
    }
    let centre2 = 2 * pad + k - 1; // twice the kineme centre index
    offsets_s
        .iter()
        .map(|o| {
            let shift = (o * rate_hz).round() as i64;
            let start = ((centre2 as i64 - window as i64 + 1) / 2 + shift) as usize;
            let poses = stream[start * POSE_DIM..(start + window) * POSE_DIM].to_vec();
            let seg: Vec<u8> = (start..start + window)
                .map(|i| if i >= pad && i < pad + k { class } else { 0 })
                .collect();
            let any = seg.iter().any(|&s| s != 0);
            let truth = Sample {
                class: if any { class } else { 0 },
                seg,
                size_m: if any { size_m } else { 0.0 },
                normal: if any { normal } else { [0.0; 3] },
            };
            (poses, truth)
        })
        .collect()
}

fn bin(edges: &[f64], v: f64) -> Option<usize> {
    let n = edges.len().checked_sub(1)?;
    if !(v >= edges[0] && v <= edges[n]) {
        return None;
    }
    Some((0..n).find(|&i| v < edges[i + 1]).unwrap_or(n - 1))
}

fn heatmaps(pred: &[Sample], lab: &[Labelled], cfg: &EvalConfig) -> Vec<HeatmapData> {
    let rows = cfg.completeness_edges.len().saturating_sub(1);
    let cols = cfg.size_edges_m.len().saturating_sub(1);
    let mut members = vec![vec![Vec::new(); cols]; rows];
    for (i, l) in lab.iter().enumerate() {
        if l.truth.class == 0 {
            continue;
        }
        if let (Some(r), Some(c)) = (
            bin(&cfg.completeness_edges, l.completeness),
            bin(&cfg.size_edges_m, l.truth.size_m),
        ) {
            members[r][c].push(i);
        }
    }
    let names = ["f1_classif", "f1_seg", "geodesic_mean_deg", "size_mae_m"];
    names
        .iter()
        .map(|&name| {
            let cells = members
                .iter()
                .map(|row| {
                    row.iter()
                        .map(|idx| {
                            if idx.is_empty() {
                                return None;
                            }
                            let p: Vec<Sample> = idx.iter().map(|&i| pred[i].clone()).collect();
                            let t: Vec<Sample> =
                                idx.iter().map(|&i| lab[i].truth.clone()).collect();
                            let m = metrics::compute(&p, &t);
                            let v = match name {
                                "f1_classif" => m.f1_classif.map(|f| f / 100.0),
                                "f1_seg" => m.f1_seg.map(|f| f / 100.0),
                                "geodesic_mean_deg" => m.normal.eg_mean_deg,
                                _ => m.size_mae_m,
                            };
                            v.map(|v| (v, idx.len()))
                        })
                        .collect()
                })
                .collect();
            HeatmapData {
                metric: name.to_string(),
                completeness_edges: cfg.completeness_edges.clone(),
                size_edges_m: cfg.size_edges_m.clone(),
                cells,
            }
        })
        .collect()
}

/// Evaluates with default settings; see the module docs.
pub fn run(
    decoder: &mut Decoder,
    data_dir: &Path,
    out_dir: &Path,
    progress: &ProgressBar,
) -> Result<EvalReport, EvalError> {
    run_with(decoder, data_dir, out_dir, progress, &EvalConfig::default())
}

/// Evaluates; see the module docs.
pub fn run_with(
    decoder: &mut Decoder,
    data_dir: &Path,
    out_dir: &Path,
    progress: &ProgressBar,
    cfg: &EvalConfig,
) -> Result<EvalReport, EvalError> {
    let window = decoder.info().window;
    let rate = decoder.info().rate_hz;
    let (files, manifest) = list_shards(data_dir)?;
    let mismatch = |what, data: String, model: String| EvalError::Mismatch {
        path: data_dir.display().to_string(),
        what,
        data,
        model,
    };
    if let Some(m) = &manifest {
        if m.window != window {
            return Err(mismatch("window", m.window.to_string(), window.to_string()));
        }
        if (m.rate_hz - rate).abs() > 1e-9 {
            return Err(mismatch(
                "rate",
                format!("{} Hz", m.rate_hz),
                format!("{rate} Hz"),
            ));
        }
        progress.set_length(m.samples);
    }
    let mut failures = Vec::new();
    let mut preds: Vec<Sample> = Vec::new();
    let mut labs: Vec<Labelled> = Vec::new();
    let (mut pca_whole, mut pca_comm) = (Vec::new(), Vec::new());
    let mut offset_sets: Vec<Vec<(Vec<f32>, Sample)>> = Vec::new();
    let mut shards = 0;
    for file in &files {
        let data: ShardData = match read_shard(file) {
            Ok((d, _)) => d,
            Err(e) => {
                failures.push(e.to_string());
                continue;
            }
        };
        if data.window != window {
            failures.push(format!(
                "{}: window {} differs from the model's {window}",
                file.display(),
                data.window
            ));
            continue;
        }
        if manifest.is_none() {
            progress.inc_length(data.n as u64);
        }
        shards += 1;
        let per = window * POSE_DIM;
        for chunk_start in (0..data.n).step_by(cfg.batch.max(1)) {
            let end = (chunk_start + cfg.batch.max(1)).min(data.n);
            let p = predict(
                decoder,
                &data.poses[chunk_start * per..end * per],
                cfg.batch,
            )?;
            preds.extend(p);
            progress.inc((end - chunk_start) as u64);
        }
        for i in 0..data.n {
            let poses = &data.poses[i * per..(i + 1) * per];
            let seg = data.seg[i * window..(i + 1) * window].to_vec();
            let class = data.class[i];
            let truth = Sample {
                class,
                seg,
                size_m: f64::from(data.size[i]),
                normal: [
                    f64::from(data.normal[3 * i]),
                    f64::from(data.normal[3 * i + 1]),
                    f64::from(data.normal[3 * i + 2]),
                ],
            };
            if class != 0 {
                let pos = positions(poses);
                pca_whole.push(pca_normal_or_zero(&pos, class, rate));
                let part: Vec<Vector3<f64>> = pos
                    .iter()
                    .zip(&truth.seg)
                    .filter(|(_, s)| **s == class)
                    .map(|(p, _)| *p)
                    .collect();
                pca_comm.push(pca_normal_or_zero(&part, class, rate));
                let full = f64::from(data.completeness[i]) >= 1.0 - 1e-6;
                if full && offset_sets.len() < cfg.offset_samples && !cfg.offsets_s.is_empty() {
                    if let Some((a, b)) = kineme_span(&truth.seg, class) {
                        offset_sets.push(offset_windows(
                            &poses[a * POSE_DIM..(b + 1) * POSE_DIM],
                            class,
                            truth.size_m,
                            truth.normal,
                            window,
                            rate,
                            &cfg.offsets_s,
                        ));
                    }
                }
            }
            labs.push(Labelled {
                truth,
                completeness: f64::from(data.completeness[i]),
            });
        }
    }
    if shards == 0 {
        return Err(EvalError::Data {
            path: data_dir.display().to_string(),
            problem: format!("no shard could be read: {}", failures.join("; ")),
        });
    }
    let truths: Vec<Sample> = labs.iter().map(|l| l.truth.clone()).collect();
    let model = metrics::compute(&preds, &truths);
    let tc: Vec<u8> = truths.iter().map(|s| s.class).collect();
    let pc: Vec<u8> = preds.iter().map(|s| s.class).collect();
    let confusion = metrics::confusion(&tc, &pc);
    let per_class = metrics::per_class_f1(&confusion)
        .into_iter()
        .enumerate()
        .map(|(c, f1)| ClassF1 {
            class: c as u8,
            name: CLASS_NAMES[c].to_string(),
            f1,
            support: confusion[c].iter().sum(),
        })
        .collect();
    let heat = heatmaps(&preds, &labs, cfg);
    // time offsets
    let mut offsets = Vec::new();
    for (j, &o) in cfg.offsets_s.iter().enumerate() {
        if offset_sets.is_empty() {
            break;
        }
        let mut poses = Vec::with_capacity(offset_sets.len() * window * POSE_DIM);
        let mut truth = Vec::with_capacity(offset_sets.len());
        for set in &offset_sets {
            poses.extend_from_slice(&set[j].0);
            truth.push(set[j].1.clone());
        }
        let pred = predict(decoder, &poses, cfg.batch)?;
        offsets.push(OffsetRow {
            offset_s: o,
            metrics: metrics::compute(&pred, &truth),
        });
    }
    let durations = if cfg.sweep_per_size > 0 {
        sweep::duration_sweep(decoder, &cfg.sweep_sizes_m, cfg.sweep_per_size, cfg.batch)?
    } else {
        Vec::new()
    };
    let mut report = EvalReport {
        model_path: decoder.path().to_string(),
        backend: decoder.backend().to_string(),
        train_config: decoder.info().train_config().map(str::to_string),
        data_dir: data_dir.display().to_string(),
        shards,
        failures,
        model,
        pca_whole: normal_of(&pca_whole, &truths),
        pca_communicative: normal_of(&pca_comm, &truths),
        per_class,
        confusion,
        heatmaps: heat,
        offsets,
        durations,
        files: Vec::new(),
    };
    report::write(&mut report, out_dir)?;
    progress.finish();
    Ok(report)
}

fn pca_normal_or_zero(pos: &[Vector3<f64>], class: u8, rate_hz: f64) -> [f64; 3] {
    // a degenerate spread gives no normal: counted as 90° by the geodesic error
    pca::pca_normal(pos, class, rate_hz).unwrap_or([0.0; 3])
}

fn normal_of(est: &[[f64; 3]], truths: &[Sample]) -> NormalMetrics {
    let comm: Vec<&Sample> = truths.iter().filter(|t| t.class != 0).collect();
    let errs: Vec<f64> = est
        .iter()
        .zip(comm)
        .map(|(e, t)| metrics::geodesic_deg(&t.normal, e))
        .collect();
    metrics::normal_stats(&errs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_windows_are_centred_and_shifted() {
        let k = 90; // 3 s kineme
        let kin: Vec<f32> = (0..k)
            .flat_map(|i| [i as f32, 0.0, 3.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
            .collect();
        let w = offset_windows(
            &kin,
            2,
            0.5,
            [0.0, 0.0, 1.0],
            360,
            30.0,
            &[-9.0, 0.0, 3.0, 9.0],
        );
        let span = |s: &Sample| kineme_span(&s.seg, 2);
        let (a, b) = span(&w[1].1).unwrap();
        assert_eq!(b - a + 1, k);
        assert!((a as i64 - (359 - b) as i64).abs() <= 1, "{a} {b}");
        let (a3, _) = span(&w[2].1).unwrap();
        assert_eq!(a as i64 - a3 as i64, 90); // +3 s: kineme 90 samples earlier
        assert_eq!(w[0].1.class, 0); // −9 s: a 3 s kineme is out of the window
        assert_eq!(w[1].0.len(), 360 * 9);
        assert_eq!(w[1].0[a * 9], 0.0);
    }

    #[test]
    fn bins_close_at_the_top() {
        let e = [0.0, 0.5, 1.0];
        assert_eq!(bin(&e, 0.0), Some(0));
        assert_eq!(bin(&e, 0.5), Some(1));
        assert_eq!(bin(&e, 1.0), Some(1));
        assert_eq!(bin(&e, 1.5), None);
    }
}
