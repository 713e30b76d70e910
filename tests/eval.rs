//! Evaluation: the metrics reproduce the training kit's `metrics_case.json` (1e-6), and a full
//! evaluation of the tiny model on a freshly generated dataset writes a complete report, reporting
//! a broken shard and going on.

mod common;

use indicatif::ProgressBar;
use swarmsign::decoder::{BackendChoice, Decoder};
use swarmsign::eval::metrics::{self, Sample};
use swarmsign::eval::{run_with, EvalConfig};

fn close(name: &str, got: Option<f64>, want: &serde_json::Value, tol: f64) {
    match want.as_f64() {
        Some(w) if w.is_finite() => {
            let g = got.unwrap_or_else(|| panic!("{name}: None, expected {w}"));
            assert!((g - w).abs() <= tol, "{name}: got {g}, expected {w}");
        }
        _ => assert!(got.is_none(), "{name}: got {got:?}, expected none"),
    }
}

#[test]
fn metrics_reproduce_the_training_kit_case() {
    let case = common::read_json(&common::fixtures().join("metrics_case.json"));
    let tol = case["tolerance"].as_f64().unwrap_or(1e-6);
    assert!(tol <= 1e-6);
    let samples = |side: &str| -> Vec<Sample> {
        let class = common::numbers(&case, &format!("class_{side}"));
        let size = common::numbers(&case, &format!("size_{side}"));
        let normal = common::numbers(&case, &format!("normal_{side}"));
        let seg_rows = case[format!("seg_{side}")].as_array().unwrap();
        class
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let mut seg = Vec::new();
                common::flatten(&seg_rows[i], &mut seg);
                Sample {
                    class: *c as u8,
                    seg: seg.into_iter().map(|s| s as u8).collect(),
                    size_m: size[i],
                    normal: [normal[3 * i], normal[3 * i + 1], normal[3 * i + 2]],
                }
            })
            .collect()
    };
    let truth = samples("true");
    let pred = samples("pred");
    let m = metrics::compute(&pred, &truth);
    let e = &case["expected"];
    assert_eq!(m.n as u64, e["n"].as_u64().unwrap());
    assert_eq!(
        m.n_communicative as u64,
        e["n_communicative"].as_u64().unwrap()
    );
    close("f1_classif", m.f1_classif, &e["f1_classif"], tol);
    close("f1_seg", m.f1_seg, &e["f1_seg"], tol);
    close(
        "accuracy_classif",
        m.accuracy_classif,
        &e["accuracy_classif"],
        tol,
    );
    close("size_mae_m", m.size_mae_m, &e["size_mae_m"], tol);
    close("size_mse_m2", m.size_mse_m2, &e["size_mse_m2"], tol);
    close("eg_mean_deg", m.normal.eg_mean_deg, &e["eg_mean_deg"], tol);
    close(
        "eg_median_deg",
        m.normal.eg_median_deg,
        &e["eg_median_deg"],
        tol,
    );
    close("acc_10deg", m.normal.acc_10deg, &e["acc_10deg"], tol);
    close("acc_30deg", m.normal.acc_30deg, &e["acc_30deg"], tol);
    close("score", m.score, &e["score"], tol);
    // per-class F1 (%), null for a class in neither labels nor predictions
    let tc: Vec<u8> = truth.iter().map(|s| s.class).collect();
    let pc: Vec<u8> = pred.iter().map(|s| s.class).collect();
    let per = metrics::per_class_f1(&metrics::confusion(&tc, &pc));
    let want = e["f1_per_class"].as_array().unwrap();
    assert!(
        want.iter().any(|w| w.is_null()),
        "the case covers an absent class"
    );
    for (c, (g, w)) in per.iter().zip(want).enumerate() {
        close(&format!("f1 class {c}"), g.map(|f| 100.0 * f), w, tol);
    }
}

const DATASET: &str = r#"
[dataset]
name = "eval-test"
samples = 40
seed = 5
shard_size = 20
"#;

#[test]
fn full_evaluation_writes_the_report_and_survives_a_bad_shard() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let cfg = swarmsign::dataset::DatasetConfig::from_toml_str(DATASET, "eval-test").unwrap();
    swarmsign::dataset::generate(&cfg, &data, None, false).expect("generate");

    let mut d = Decoder::load(&common::tiny_model(), BackendChoice::Tract).expect("load");
    let ecfg = EvalConfig {
        offsets_s: vec![-6.0, 0.0, 6.0],
        offset_samples: 6,
        sweep_per_size: 2,
        ..EvalConfig::default()
    };
    let out = tmp.path().join("report");
    let bar = ProgressBar::hidden();
    let r = run_with(&mut d, &data, &out, &bar, &ecfg).expect("eval");
    assert!(r.failures.is_empty(), "{:?}", r.failures);
    assert_eq!(r.shards, 2);
    assert_eq!(r.model.n, 40);
    assert_eq!(bar.position(), 40);
    assert!(r.model.n_communicative > 0);
    for v in [r.model.f1_classif, r.model.f1_seg, r.model.normal.acc_30deg] {
        let v = v.unwrap();
        assert!((0.0..=100.0).contains(&v), "{v}");
    }
    assert!(r.model.size_mae_m.unwrap() >= 0.0);
    // the PCA baseline on the communicative part knows the plane well on clean-ish kinemes
    let pca_c = r.pca_communicative.eg_mean_deg.unwrap();
    let pca_w = r.pca_whole.eg_mean_deg.unwrap();
    assert!(
        pca_c < 60.0 && pca_c <= pca_w + 1e-9,
        "PCA comm {pca_c}, whole {pca_w}"
    );
    // confusion matrix counts every sample; per-class supports agree
    let total: u64 = r.confusion.iter().flatten().sum();
    assert_eq!(total, 40);
    assert_eq!(r.per_class.iter().map(|c| c.support).sum::<u64>(), 40);
    // heatmaps: four metrics, communicative samples only
    assert_eq!(r.heatmaps.len(), 4);
    let cells: usize = r.heatmaps[0]
        .cells
        .iter()
        .flatten()
        .flatten()
        .map(|c| c.1)
        .sum();
    assert_eq!(cells, r.model.n_communicative);
    // offsets table
    assert_eq!(r.offsets.len(), 3);
    assert!(r
        .offsets
        .iter()
        .all(|o| o.metrics.n == r.offsets[0].metrics.n));
    assert!(r.offsets[0].metrics.n > 0);
    // duration sweep: every duration, two windows per codebook size (drawn or given up on)
    let sizes = EvalConfig::default().sweep_sizes_m.len();
    let durations: Vec<f64> = r.durations.iter().map(|d| d.t_exec_s).collect();
    assert_eq!(durations, swarmsign::eval::sweep::DURATIONS_S.to_vec());
    for d in &r.durations {
        assert_eq!(d.samples + d.not_drawn, 2 * sizes, "{d:?}");
        assert!(
            (0.0..=100.0).contains(&d.class_accuracy_pct) && d.size_mae_m >= 0.0,
            "{d:?}"
        );
    }
    // files
    for name in [
        "report.md",
        "report.json",
        "heatmap_f1_classif.svg",
        "heatmap_size_mae_m.svg",
    ] {
        assert!(out.join(name).exists(), "{name}");
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for s in [
        "F1 classif",
        "PCA (communicative part)",
        "Time offsets",
        "Confusion",
        "lemniscate",
        "Duration sweep",
    ] {
        assert!(md.contains(s), "report.md lacks {s}");
    }
    let json = common::read_json(&out.join("report.json"));
    assert!(json["model"]["eg_mean_deg"].is_number());
    let svg = std::fs::read_to_string(out.join("heatmap_f1_seg.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    assert!(svg.contains("n="), "sample counts in the cells");

    // a broken shard is reported and skipped (no manifest: every *.safetensors file is read)
    let data2 = tmp.path().join("data2");
    std::fs::create_dir(&data2).unwrap();
    let first = std::fs::read_dir(&data)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .unwrap();
    std::fs::copy(&first, data2.join("a.safetensors")).unwrap();
    std::fs::write(data2.join("b.safetensors"), b"not a shard").unwrap();
    let no_offsets = EvalConfig {
        offsets_s: vec![],
        sweep_per_size: 0,
        ..EvalConfig::default()
    };
    let r = run_with(
        &mut d,
        &data2,
        &tmp.path().join("r2"),
        &ProgressBar::hidden(),
        &no_offsets,
    )
    .unwrap();
    assert_eq!(r.shards, 1);
    assert!(r.durations.is_empty(), "no sweep asked for");
    assert_eq!(r.model.n, 20);
    assert_eq!(r.failures.len(), 1);
    assert!(r.failures[0].contains("b.safetensors"), "{:?}", r.failures);
}
