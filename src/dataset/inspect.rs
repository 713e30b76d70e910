//! `swarmsign dataset inspect DIR`: class histogram, size histogram per class, rejection rates,
//! completeness and SNR distributions, and an SVG of a few samples.

use std::fmt;
use std::path::{Path, PathBuf};

use super::generate::RejectionStats;
use super::shard::{read_shard, Manifest, MANIFEST};
use super::DatasetError;
use crate::kineme::CLASS_NAMES;

/// Bins of every histogram.
pub const BINS: usize = 10;

/// Samples kept for the SVG.
const SVG_SAMPLES: usize = 6;

/// A few samples for the plot: observed positions and labels.
#[derive(Debug, Clone)]
pub struct PlotSample {
    /// Sample index.
    pub index: u64,
    /// Window class.
    pub class: u8,
    /// Observed positions `[L]` (observer frame).
    pub positions: Vec<[f32; 3]>,
    /// Segmentation labels `[L]`.
    pub seg: Vec<u8>,
}

/// What [`inspect`] found.
#[derive(Debug, Clone)]
pub struct InspectReport {
    /// The folder.
    pub dir: PathBuf,
    /// The manifest.
    pub manifest: Manifest,
    /// Shard files present (of those listed).
    pub shards_present: usize,
    /// Samples read.
    pub samples: usize,
    /// Samples per class id.
    pub class_counts: [usize; 10],
    /// Upper edge of the size histogram [m] (the config's upper size bound).
    pub size_max_m: f64,
    /// Size histogram per class id (class 0 empty), `BINS` bins over `[0, size_max_m]`.
    pub size_hist: [[usize; BINS]; 10],
    /// Mean size per class [m].
    pub size_mean: [f64; 10],
    /// Completeness histogram of kineme windows, bins `((k-1)/10, k/10]`.
    pub completeness_hist: [usize; BINS],
    /// Kineme windows with Φ_r = 1.
    pub complete: usize,
    /// SNR histogram of kineme windows, `BINS` bins over `[0, 1]` (the last holds ≥ 1).
    pub snr_hist: [usize; BINS],
    /// SNR quartiles (25, 50, 75 %) of kineme windows.
    pub snr_quartiles: [f64; 3],
    /// Attempt outcomes summed over the shards read.
    pub rejections: RejectionStats,
    /// A few samples for the SVG.
    pub plot: Vec<PlotSample>,
}

/// Reads every shard present in `dir` (a partial, `--shard`ed folder is summarised as far as it
/// goes) and summarises it.
pub fn inspect(dir: impl AsRef<Path>) -> Result<InspectReport, DatasetError> {
    let dir = dir.as_ref();
    let manifest = Manifest::read(&dir.join(MANIFEST))?;
    let size_max_m = manifest.config.kineme.size_m[1];
    let mut r = InspectReport {
        dir: dir.to_path_buf(),
        manifest: manifest.clone(),
        shards_present: 0,
        samples: 0,
        class_counts: [0; 10],
        size_max_m,
        size_hist: [[0; BINS]; 10],
        size_mean: [0.0; 10],
        completeness_hist: [0; BINS],
        complete: 0,
        snr_hist: [0; BINS],
        snr_quartiles: [f64::NAN; 3],
        rejections: RejectionStats::default(),
        plot: Vec::new(),
    };
    let mut snrs = Vec::new();
    let mut plotted = [false; 10];
    for entry in &manifest.shards {
        let path = dir.join(&entry.file);
        if !path.exists() {
            continue;
        }
        let (d, meta) = read_shard(&path)?;
        r.shards_present += 1;
        if let Some(text) = meta.get("rejections") {
            let stats: RejectionStats =
                serde_json::from_str(text).map_err(|e| DatasetError::Format {
                    path: path.display().to_string(),
                    problem: format!("rejections: {e}"),
                })?;
            r.rejections.add(&stats);
        }
        for i in 0..d.n {
            let c = d.class[i] as usize;
            r.samples += 1;
            r.class_counts[c] += 1;
            if c > 0 {
                let s = d.size[i] as f64;
                let b = ((s / size_max_m * BINS as f64) as usize).min(BINS - 1);
                r.size_hist[c][b] += 1;
                r.size_mean[c] += s;
                let phi = d.completeness[i] as f64;
                let b = ((phi * BINS as f64).ceil() as usize).clamp(1, BINS) - 1;
                r.completeness_hist[b] += 1;
                if phi >= 1.0 {
                    r.complete += 1;
                }
                let snr = d.snr[i] as f64;
                r.snr_hist[((snr * BINS as f64) as usize).min(BINS - 1)] += 1;
                snrs.push(snr);
            }
            // One sample per class, the first classes seen, for the plot.
            if r.plot.len() < SVG_SAMPLES && !plotted[c] {
                plotted[c] = true;
                let l = d.window;
                let poses = &d.poses[i * l * 9..(i + 1) * l * 9];
                r.plot.push(PlotSample {
                    index: entry.first + i as u64,
                    class: c as u8,
                    positions: poses.chunks_exact(9).map(|p| [p[0], p[1], p[2]]).collect(),
                    seg: d.seg[i * l..(i + 1) * l].to_vec(),
                });
            }
        }
    }
    for c in 1..10 {
        if r.class_counts[c] > 0 {
            r.size_mean[c] /= r.class_counts[c] as f64;
        }
    }
    if !snrs.is_empty() {
        snrs.sort_by(f64::total_cmp);
        let q = |p: f64| snrs[((snrs.len() - 1) as f64 * p).round() as usize];
        r.snr_quartiles = [q(0.25), q(0.5), q(0.75)];
    }
    Ok(r)
}

fn bar(count: usize, max: usize, width: usize) -> String {
    let n = if max == 0 {
        0
    } else {
        (count * width).div_ceil(max)
    };
    "#".repeat(n)
}

impl fmt::Display for InspectReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let m = &self.manifest;
        writeln!(
            f,
            "dataset '{}' in {}: {} samples read of {} ({} of {} shards), seed {}, generator v{}",
            m.name,
            self.dir.display(),
            self.samples,
            m.samples,
            self.shards_present,
            m.shards.len(),
            m.seed,
            m.generator_version
        )?;
        writeln!(f, "\nclass histogram, mean size, rejection rate (kineme infeasible / walk infeasible / SNR low / too close):")?;
        let max = self.class_counts.iter().copied().max().unwrap_or(0);
        for (c, name) in CLASS_NAMES.iter().enumerate() {
            let k = &self.rejections.per_class[c];
            let attempts = (k.accepted + k.rejected()).max(1) as f64;
            writeln!(
                f,
                "  {c} {:<10} {:>7} {:<30} size {:>5.3} m  rejected {:>5.1} % ({:.1} / {:.1} / {:.1} / {:.1})",
                name,
                self.class_counts[c],
                bar(self.class_counts[c], max, 30),
                self.size_mean[c],
                100.0 * k.rejection_rate(),
                100.0 * k.kineme_infeasible as f64 / attempts,
                100.0 * k.walk_infeasible as f64 / attempts,
                100.0 * k.snr_low as f64 / attempts,
                100.0 * k.too_close as f64 / attempts,
            )?;
        }
        let t = self.rejections.total();
        writeln!(
            f,
            "  all attempts: {} accepted, {} rejected ({:.1} %)",
            t.accepted,
            t.rejected(),
            100.0 * t.rejection_rate()
        )?;
        writeln!(
            f,
            "\nsize histogram per class (counts in {BINS} bins over [0, {}] m; feasibility skews it):",
            self.size_max_m
        )?;
        for (hist, name) in self.size_hist.iter().zip(CLASS_NAMES).skip(1) {
            let cells: Vec<String> = hist.iter().map(|n| format!("{n:>6}")).collect();
            writeln!(f, "  {name:<10} {}", cells.join(""))?;
        }
        let kineme_windows: usize = self.class_counts[1..].iter().sum();
        writeln!(
            f,
            "\ncompleteness Φ_r of the {kineme_windows} kineme windows ({} complete, Φ_r = 1):",
            self.complete
        )?;
        let max = self.completeness_hist.iter().copied().max().unwrap_or(0);
        for (b, n) in self.completeness_hist.iter().enumerate() {
            writeln!(
                f,
                "  ({:.1}, {:.1}] {:>7} {}",
                b as f64 / 10.0,
                (b + 1) as f64 / 10.0,
                n,
                bar(*n, max, 40)
            )?;
        }
        writeln!(
            f,
            "\nSNR of the kineme windows (quartiles {:.3} / {:.3} / {:.3}; floor {}):",
            self.snr_quartiles[0],
            self.snr_quartiles[1],
            self.snr_quartiles[2],
            m.config.noise.snr_min
        )?;
        let max = self.snr_hist.iter().copied().max().unwrap_or(0);
        for (b, n) in self.snr_hist.iter().enumerate() {
            writeln!(
                f,
                "  [{:.1}, {:.1}) {:>7} {}",
                b as f64 / 10.0,
                (b + 1) as f64 / 10.0,
                n,
                bar(*n, max, 40)
            )?;
        }
        Ok(())
    }
}

/// Segment colours by class id (0 grey).
const COLOURS: [&str; 10] = [
    "#9e9e9e", "#e41a1c", "#377eb8", "#4daf4a", "#984ea3", "#ff7f00", "#f781bf", "#a65628",
    "#17becf", "#bcbd22",
];

impl InspectReport {
    /// An SVG of the plotted samples: each observed 3-D path in an oblique projection
    /// (x right, depth z receding up-right, y down), coloured by segment label.
    pub fn svg(&self) -> String {
        let (cell_w, cell_h, cols) = (360.0, 300.0, 3usize);
        let rows = self.plot.len().div_ceil(cols).max(1);
        let (w, h) = (cell_w * cols as f64, cell_h * rows as f64 + 30.0);
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
        );
        // Legend.
        for (c, name) in CLASS_NAMES.iter().enumerate() {
            let x = 10.0 + c as f64 * 105.0;
            s += &format!(
                "<rect x=\"{x}\" y=\"8\" width=\"12\" height=\"12\" fill=\"{}\"/><text x=\"{}\" y=\"18\">{c} {name}</text>\n",
                COLOURS[c],
                x + 16.0
            );
        }
        for (k, p) in self.plot.iter().enumerate() {
            let (ox, oy) = (
                (k % cols) as f64 * cell_w,
                30.0 + (k / cols) as f64 * cell_h,
            );
            // Oblique projection: u = x + 0.5 z cos 30°, v = y − 0.5 z sin 30° (screen y down).
            let proj: Vec<(f64, f64)> = p
                .positions
                .iter()
                .map(|q| {
                    let (x, y, z) = (q[0] as f64, q[1] as f64, q[2] as f64);
                    (x + 0.433 * z, y - 0.25 * z)
                })
                .collect();
            let (mut lo, mut hi) = (
                (f64::INFINITY, f64::INFINITY),
                (f64::NEG_INFINITY, f64::NEG_INFINITY),
            );
            for &(u, v) in &proj {
                lo = (lo.0.min(u), lo.1.min(v));
                hi = (hi.0.max(u), hi.1.max(v));
            }
            let span = (hi.0 - lo.0).max(hi.1 - lo.1).max(1e-6);
            let scale = (cell_w.min(cell_h) - 60.0) / span;
            let to_px = |(u, v): (f64, f64)| {
                (
                    ox + 30.0 + (u - lo.0) * scale,
                    oy + 30.0 + (v - lo.1) * scale,
                )
            };
            s += &format!(
                "<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"#ddd\"/>\n<text x=\"{}\" y=\"{}\">sample {} — class {} ({}), span {:.2} m</text>\n",
                ox + 2.0,
                oy + 2.0,
                cell_w - 4.0,
                cell_h - 4.0,
                ox + 8.0,
                oy + 18.0,
                p.index,
                p.class,
                CLASS_NAMES[p.class as usize],
                span
            );
            // One polyline per run of equal labels.
            let mut start = 0;
            while start < proj.len() {
                let label = p.seg[start];
                let mut end = start;
                while end + 1 < proj.len() && p.seg[end + 1] == label {
                    end += 1;
                }
                let last = (end + 1).min(proj.len() - 1);
                let pts: Vec<String> = proj[start..=last]
                    .iter()
                    .map(|&q| {
                        let (x, y) = to_px(q);
                        format!("{x:.1},{y:.1}")
                    })
                    .collect();
                s += &format!(
                    "<polyline fill=\"none\" stroke=\"{}\" stroke-width=\"{}\" points=\"{}\"/>\n",
                    COLOURS[label as usize],
                    if label == 0 { 1.0 } else { 2.0 },
                    pts.join(" ")
                );
                start = end + 1;
            }
        }
        s += "</svg>\n";
        s
    }

    /// Writes [`InspectReport::svg`] to `path`.
    pub fn write_svg(&self, path: impl AsRef<Path>) -> Result<(), DatasetError> {
        let path = path.as_ref();
        std::fs::write(path, self.svg()).map_err(|source| DatasetError::Io {
            path: path.display().to_string(),
            source,
        })
    }
}
