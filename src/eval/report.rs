//! Writing an [`EvalReport`]: JSON (everything), Markdown (the paper's tables) and the heatmap
//! SVGs.

use std::fmt::Write;
use std::path::Path;

use super::metrics::{Metrics, NormalMetrics};
use super::{EvalError, EvalReport, HeatmapData};
use crate::kineme::CLASS_NAMES;
use crate::plot::{Heatmap, Svg};

fn io(path: &Path) -> impl Fn(std::io::Error) -> EvalError + '_ {
    move |source| EvalError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn num(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".to_string(), |v| format!("{v:.digits$}"))
}

fn pct(v: Option<f64>) -> String {
    v.map_or("–".to_string(), |v| format!("{v:.2}"))
}

fn normal_rows(n: &NormalMetrics) -> [String; 4] {
    [
        num(n.eg_mean_deg, 2),
        num(n.eg_median_deg, 2),
        pct(n.acc_10deg),
        pct(n.acc_30deg),
    ]
}

fn metric_rows(m: &Metrics) -> Vec<String> {
    let mut v = vec![
        pct(m.f1_classif),
        pct(m.f1_seg),
        num(m.size_mae_m, 4),
        num(m.size_mse_m2, 4),
    ];
    v.extend(normal_rows(&m.normal));
    v
}

const ROWS: [&str; 8] = [
    "F1 classif (%) ↑",
    "F1 seg (%) ↑",
    "Size MAE (m) ↓",
    "Size MSE (m²) ↓",
    "Mean E_G (°) ↓",
    "Median E_G (°) ↓",
    "Acc < 10° (%) ↑",
    "Acc < 30° (%) ↑",
];

/// The Markdown report.
pub fn markdown(r: &EvalReport) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Decoder evaluation\n");
    let _ = writeln!(s, "- model: `{}` ({})", r.model_path, r.backend);
    let _ = writeln!(
        s,
        "- data: `{}`, {} shard(s), {} samples, {} communicative",
        r.data_dir, r.shards, r.model.n, r.model.n_communicative
    );
    if !r.failures.is_empty() {
        let _ = writeln!(s, "- **{} failure(s)**:", r.failures.len());
        for f in &r.failures {
            let _ = writeln!(s, "  - {f}");
        }
    }
    let _ = writeln!(s, "\n## Headline metrics\n");
    let _ = writeln!(s, "Size and normal metrics on the communicative samples. PCA: the normal baseline of the paper (smallest-eigenvalue eigenvector of the positions' covariance).\n");
    let _ = writeln!(
        s,
        "| metric | model | PCA (whole window) | PCA (communicative part) |"
    );
    let _ = writeln!(s, "| --- | ---: | ---: | ---: |");
    let m = metric_rows(&r.model);
    let pw = normal_rows(&r.pca_whole);
    let pc = normal_rows(&r.pca_communicative);
    for (i, name) in ROWS.iter().enumerate() {
        let (a, b) = if i >= 4 {
            (pw[i - 4].clone(), pc[i - 4].clone())
        } else {
            ("X".to_string(), "X".to_string())
        };
        let _ = writeln!(s, "| {name} | {} | {a} | {b} |", m[i]);
    }
    let _ = writeln!(s, "\n## F1 per class\n");
    let _ = writeln!(s, "| class | F1 (%) | support |");
    let _ = writeln!(s, "| --- | ---: | ---: |");
    for c in &r.per_class {
        let _ = writeln!(
            s,
            "| {} | {} | {} |",
            c.name,
            pct(c.f1.map(|f| 100.0 * f)),
            c.support
        );
    }
    let _ = writeln!(
        s,
        "\n## Confusion matrix (rows: true, columns: predicted)\n"
    );
    let _ = write!(s, "| true \\ pred |");
    for n in CLASS_NAMES {
        let _ = write!(s, " {n} |");
    }
    let _ = write!(s, "\n| --- |");
    for _ in CLASS_NAMES {
        let _ = write!(s, " ---: |");
    }
    s.push('\n');
    for (i, row) in r.confusion.iter().enumerate() {
        let _ = write!(s, "| {} |", CLASS_NAMES[i]);
        for v in row {
            let _ = write!(s, " {v} |");
        }
        s.push('\n');
    }
    if !r.offsets.is_empty() {
        let _ = writeln!(s, "\n## Time offsets\n");
        let _ = writeln!(s, "Fully seen kinemes ({} of them) with hover before and after, the window centred on the kineme plus the offset (positive: window later).\n", r.offsets[0].metrics.n);
        let _ = write!(s, "| offset (s) |");
        for o in &r.offsets {
            let _ = write!(s, " {:+} |", o.offset_s);
        }
        let _ = write!(s, "\n| --- |");
        for _ in &r.offsets {
            let _ = write!(s, " ---: |");
        }
        s.push('\n');
        let rows: Vec<Vec<String>> = r.offsets.iter().map(|o| metric_rows(&o.metrics)).collect();
        for (i, name) in ROWS.iter().enumerate() {
            let _ = write!(s, "| {name} |");
            for row in &rows {
                let _ = write!(s, " {} |", row[i]);
            }
            s.push('\n');
        }
    }
    if !r.durations.is_empty() {
        durations_table(&mut s, &r.durations);
    }
    let _ = writeln!(
        s,
        "\n## Heatmaps (communicative samples; completeness × size)\n"
    );
    for h in &r.heatmaps {
        let _ = writeln!(s, "![{0}](heatmap_{0}.svg)", h.metric);
    }
    s
}

/// The duration sweep's table (see [`super::sweep`]).
fn durations_table(s: &mut String, rows: &[super::sweep::DurationRow]) {
    let _ = writeln!(
        s,
        "\n## Duration sweep\n\nCentred complete kinemes of the codebook's sizes, {} m ahead, by kineme duration T_exec.\n",
        super::sweep::RANGE_M
    );
    let _ = writeln!(
        s,
        "| T_exec (s) | windows | class accuracy % | size MAE (m) | median E_G (°) | not drawn |\n| ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    for d in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {:.1} | {:.3} | {} | {} |",
            d.t_exec_s,
            d.samples,
            d.class_accuracy_pct,
            d.size_mae_m,
            d.eg_median_deg.map_or("–".into(), |v| format!("{v:.1}")),
            d.not_drawn
        );
    }
}

/// The SVG of one heatmap.
pub fn heatmap_svg(h: &HeatmapData) -> String {
    let edges = |e: &[f64]| -> Vec<String> {
        e.windows(2)
            .map(|w| format!("{:.2}–{:.2}", w[0], w[1]))
            .collect()
    };
    let (title, range, higher) = match h.metric.as_str() {
        "f1_classif" => ("Classification (F1 ↑)", (0.0, 1.0), true),
        "f1_seg" => ("Segmentation (F1 ↑)", (0.0, 1.0), true),
        "geodesic_mean_deg" => (
            "Normal regression (mean E_G, degrees ↓)",
            (0.0, 45.0),
            false,
        ),
        _ => ("Size regression (MAE, m ↓)", (0.0, 0.2), false),
    };
    let map = Heatmap {
        title: title.to_string(),
        row_labels: edges(&h.completeness_edges),
        col_labels: edges(&h.size_edges_m),
        row_title: "completeness Φr".into(),
        col_title: "size (m)".into(),
        cells: h.cells.clone(),
        range,
        higher_is_better: higher,
    };
    let mut svg = Svg::new(520.0, 380.0);
    svg.heatmap((0.0, 0.0, 520.0, 380.0), &map);
    svg.finish()
}

/// Writes report.json, report.md and the heatmaps into `out_dir` (created if needed), and lists
/// them in `r.files`.
pub fn write(r: &mut EvalReport, out_dir: &Path) -> Result<(), EvalError> {
    std::fs::create_dir_all(out_dir).map_err(io(out_dir))?;
    let mut files = Vec::new();
    for h in &r.heatmaps {
        let p = out_dir.join(format!("heatmap_{}.svg", h.metric));
        std::fs::write(&p, heatmap_svg(h)).map_err(io(&p))?;
        files.push(p.display().to_string());
    }
    let md = out_dir.join("report.md");
    let json = out_dir.join("report.json");
    files.push(md.display().to_string());
    files.push(json.display().to_string());
    r.files = files;
    std::fs::write(&md, markdown(r)).map_err(io(&md))?;
    let mut text = serde_json::to_string_pretty(r).expect("serialisable");
    text.push('\n');
    std::fs::write(&json, text).map_err(io(&json))?;
    Ok(())
}
