//! The paper's metrics ("Evaluation Metrics"), as pure functions.
//!
//! - F1 (classification and segmentation): macro average of the per-class
//!   `F1_c = 2·TP_c / (2·TP_c + FP_c + FN_c)` over the classes that occur in the labels or the
//!   predictions (a class seen in neither is left out, as scikit-learn and torchmetrics do).
//!   Segmentation F1 pools every pose of every sample given.
//! - Size: mean absolute and mean squared error (m, m²) on the communicative samples (true
//!   class ≠ 0).
//! - Normal: geodesic error `E_G(N, N̂) = arccos(N · N̂)` (the prediction normalised first, the
//!   label used as stored, the dot product clamped to [−1, 1]) in degrees on the communicative samples: mean, median (the mean of
//!   the two middle values for an even count), and the fractions under 10° and 30° (strictly less).
//!
//! Units as in the paper's tables and the training kit (`tools/train/metrics.py`, whose
//! `fixtures/metrics_case.json` this module reproduces to 1e-6): F1 and accuracies in percent,
//! sizes in m and m², angles in degrees. A metric with nothing to average over is `None` (`null`
//! in JSON; NaN in the Python kit). `score` is the paper's early-stopping sum
//! `¼ (F1_classif + F1_seg + max(1 − MAE/5, 0) + max(1 − E_G/20°, 0))` with F1 as fractions.

use serde::Serialize;

use crate::decoder::NUM_CLASSES;

/// One prediction or one label: class, per-pose classes, size, normal.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Class id.
    pub class: u8,
    /// Per-pose class ids.
    pub seg: Vec<u8>,
    /// Size (m).
    pub size_m: f64,
    /// Normal (observer frame).
    pub normal: [f64; 3],
}

/// The headline metrics of a set of samples.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Metrics {
    /// Samples.
    pub n: usize,
    /// Samples with a true class ≠ 0.
    pub n_communicative: usize,
    /// Macro F1 of the classification (%).
    pub f1_classif: Option<f64>,
    /// Macro F1 of the segmentation, all poses (%).
    pub f1_seg: Option<f64>,
    /// Classification accuracy (%).
    pub accuracy_classif: Option<f64>,
    /// Size MAE (m), communicative samples.
    pub size_mae_m: Option<f64>,
    /// Size MSE (m²), communicative samples.
    pub size_mse_m2: Option<f64>,
    /// Normal errors, communicative samples.
    #[serde(flatten)]
    pub normal: NormalMetrics,
    /// The paper's early-stopping score (fraction).
    pub score: Option<f64>,
}

/// Geodesic-error statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct NormalMetrics {
    /// Mean E_G (degrees).
    pub eg_mean_deg: Option<f64>,
    /// Median E_G (degrees).
    pub eg_median_deg: Option<f64>,
    /// Share with E_G < 10° (%).
    pub acc_10deg: Option<f64>,
    /// Share with E_G < 30° (%).
    pub acc_30deg: Option<f64>,
}

/// The paper's early-stopping score; F1 as fractions, MAE in m, mean E_G in degrees; a missing
/// size or normal term counts 0.
pub fn score(
    f1_classif: f64,
    f1_seg: f64,
    size_mae_m: Option<f64>,
    eg_mean_deg: Option<f64>,
) -> f64 {
    let size = size_mae_m.map_or(0.0, |m| (1.0 - m / 5.0).max(0.0));
    let normal = eg_mean_deg.map_or(0.0, |e| (1.0 - e / 20.0).max(0.0));
    0.25 * (f1_classif + f1_seg + size + normal)
}

/// Confusion counts `[true][predicted]` over `NUM_CLASSES` classes.
pub fn confusion(truth: &[u8], pred: &[u8]) -> Vec<Vec<u64>> {
    let mut m = vec![vec![0u64; NUM_CLASSES]; NUM_CLASSES];
    for (&t, &p) in truth.iter().zip(pred) {
        m[t as usize][p as usize] += 1;
    }
    m
}

/// Per-class F1 from a confusion matrix; `None` for a class absent from labels and predictions.
pub fn per_class_f1(conf: &[Vec<u64>]) -> Vec<Option<f64>> {
    let n = conf.len();
    (0..n)
        .map(|c| {
            let tp = conf[c][c] as f64;
            let fn_: f64 = (0..n).filter(|&j| j != c).map(|j| conf[c][j] as f64).sum();
            let fp: f64 = (0..n).filter(|&i| i != c).map(|i| conf[i][c] as f64).sum();
            let d = 2.0 * tp + fp + fn_;
            (d > 0.0).then(|| 2.0 * tp / d)
        })
        .collect()
}

/// Macro F1 (fraction) over the classes present in `truth` or `pred`.
pub fn macro_f1(truth: &[u8], pred: &[u8]) -> Option<f64> {
    let f: Vec<f64> = per_class_f1(&confusion(truth, pred))
        .into_iter()
        .flatten()
        .collect();
    (!f.is_empty()).then(|| f.iter().sum::<f64>() / f.len() as f64)
}

/// Geodesic error in degrees between a true unit normal (used as stored, as the training kit
/// does) and a prediction (normalised here).
pub fn geodesic_deg(truth: &[f64; 3], pred: &[f64; 3]) -> f64 {
    let np = (pred[0] * pred[0] + pred[1] * pred[1] + pred[2] * pred[2]).sqrt();
    if !(np > 0.0 && np.is_finite()) {
        return 90.0; // an undefined (zero or NaN) prediction counts as 90°: orthogonal, no information
    }
    let d = (truth[0] * pred[0] + truth[1] * pred[1] + truth[2] * pred[2]) / np;
    d.clamp(-1.0, 1.0).acos().to_degrees()
}

/// Statistics of geodesic errors (degrees).
pub fn normal_stats(errors_deg: &[f64]) -> NormalMetrics {
    let n = errors_deg.len();
    if n == 0 {
        return NormalMetrics::default();
    }
    let mut s = errors_deg.to_vec();
    s.sort_by(f64::total_cmp);
    let median = if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    };
    let pct = |lim: f64| 100.0 * s.iter().filter(|e| **e < lim).count() as f64 / n as f64;
    NormalMetrics {
        eg_mean_deg: Some(s.iter().sum::<f64>() / n as f64),
        eg_median_deg: Some(median),
        acc_10deg: Some(pct(10.0)),
        acc_30deg: Some(pct(30.0)),
    }
}

/// All headline metrics of predictions against labels (same order, same lengths).
pub fn compute(pred: &[Sample], truth: &[Sample]) -> Metrics {
    assert_eq!(pred.len(), truth.len(), "one prediction per label");
    let tc: Vec<u8> = truth.iter().map(|s| s.class).collect();
    let pc: Vec<u8> = pred.iter().map(|s| s.class).collect();
    let ts: Vec<u8> = truth.iter().flat_map(|s| s.seg.iter().copied()).collect();
    let ps: Vec<u8> = pred.iter().flat_map(|s| s.seg.iter().copied()).collect();
    let comm: Vec<usize> = (0..truth.len()).filter(|&i| truth[i].class != 0).collect();
    let (mut ae, mut se) = (0.0, 0.0);
    for &i in &comm {
        let e = pred[i].size_m - truth[i].size_m;
        ae += e.abs();
        se += e * e;
    }
    let nc = comm.len() as f64;
    let errs: Vec<f64> = comm
        .iter()
        .map(|&i| geodesic_deg(&truth[i].normal, &pred[i].normal))
        .collect();
    let f1c = macro_f1(&tc, &pc);
    let f1s = if ts.len() == ps.len() {
        macro_f1(&ts, &ps)
    } else {
        None
    };
    let size_mae_m = (!comm.is_empty()).then(|| ae / nc);
    let normal = normal_stats(&errs);
    let correct = tc.iter().zip(&pc).filter(|(a, b)| a == b).count();
    Metrics {
        n: truth.len(),
        n_communicative: comm.len(),
        f1_classif: f1c.map(|f| 100.0 * f),
        f1_seg: f1s.map(|f| 100.0 * f),
        accuracy_classif: (!tc.is_empty()).then(|| 100.0 * correct as f64 / tc.len() as f64),
        size_mae_m,
        size_mse_m2: (!comm.is_empty()).then(|| se / nc),
        score: match (f1c, f1s) {
            (Some(a), Some(b)) => Some(score(a, b, size_mae_m, normal.eg_mean_deg)),
            _ => None,
        },
        normal,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_checked_f1() {
        // truth 0 0 1 1 2, pred 0 1 1 1 0:
        // class 0: tp 1, fp 1, fn 1 -> 0.5; class 1: tp 2, fp 1, fn 0 -> 0.8; class 2: tp 0, fn 1 -> 0
        let f = macro_f1(&[0, 0, 1, 1, 2], &[0, 1, 1, 1, 0]).unwrap();
        assert!((f - (0.5 + 0.8 + 0.0) / 3.0).abs() < 1e-12);
        assert_eq!(macro_f1(&[], &[]), None);
    }

    #[test]
    fn geodesic_and_stats() {
        assert!(geodesic_deg(&[0.0, 0.0, 1.0], &[0.0, 0.0, 5.0]).abs() < 1e-6);
        assert!((geodesic_deg(&[1.0, 0.0, 0.0], &[0.0, 2.0, 0.0]) - 90.0).abs() < 1e-12);
        assert!((geodesic_deg(&[1.0, 0.0, 0.0], &[-1.0, 0.0, 0.0]) - 180.0).abs() < 1e-12);
        let s = normal_stats(&[5.0, 20.0, 40.0, 9.0]);
        assert_eq!(s.eg_median_deg, Some(14.5));
        assert_eq!(s.acc_10deg, Some(50.0));
        assert_eq!(s.acc_30deg, Some(75.0));
        assert_eq!(s.eg_mean_deg, Some(18.5));
    }
}
