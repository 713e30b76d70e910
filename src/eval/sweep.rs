//! The duration sweep: how fast a kineme may be flown and still be read.
//!
//! For each kineme duration T_exec of [`DURATIONS_S`], the generator draws centred, complete
//! kinemes (Φ_r = 1, the window centred on the kineme) of every codebook size, on the camera axis
//! [`RANGE_M`] away, with the dataset's default noise, walks and random plane normals; the model
//! reads each window. Per duration: class accuracy, size MAE and median geodesic error of the
//! head's normal. The codebook's kineme duration is only as short as this table allows.
//!
//! A kineme the vehicle cannot fly in T_exec (the dataset's feasibility gate) is not drawn:
//! such a message is stretched by the demo anyway. The draws are seeded, so two evaluations of
//! one model give the same table.

use serde::Serialize;

use super::metrics::{self, Sample};
use super::{predict, EvalError};
use crate::dataset::{DatasetConfig, Generator};
use crate::decoder::Decoder;

/// The kineme durations of the sweep (s).
pub const DURATIONS_S: [f64; 7] = [3.0, 4.0, 5.0, 6.0, 7.2, 9.0, 12.0];
/// Distance of the kinemes from the camera (m): the demo's default receiver.
pub const RANGE_M: f64 = 4.0;
/// Seed of the sweep's draws.
const SEED: u64 = 20261215;

/// One duration's results.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DurationRow {
    /// Kineme duration (s).
    pub t_exec_s: f64,
    /// Windows read.
    pub samples: usize,
    /// Windows whose class the model got right (%).
    pub class_accuracy_pct: f64,
    /// Mean absolute size error (m).
    pub size_mae_m: f64,
    /// Median geodesic error of the head's normal (degrees).
    pub eg_median_deg: Option<f64>,
    /// Draws the generator gave up on (no feasible kineme of that size in that time).
    pub not_drawn: usize,
}

/// The dataset config of one cell: centred complete kinemes of one duration and size, `RANGE_M`
/// ahead on the camera axis, every shape equally often, no class-0 window.
pub fn cell_config(
    t_exec_s: f64,
    size_m: f64,
    samples: usize,
    rate_hz: f64,
    window: usize,
) -> Result<DatasetConfig, EvalError> {
    let text = format!(
        "[dataset]\nname = \"duration sweep\"\nsamples = {samples}\nseed = {SEED}\n\
         shard_size = {samples}\nmax_attempts = 200\n\n\
         [sampling]\nrate_hz = {rate_hz}\nwindow_s = {window_s}\ncentred_share = 1.0\n\
         min_completeness = 1.0\n\n\
         [classes]\nweights = [0, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n\n\
         [kineme]\nsize_m = [{size_m}, {size_m}]\nt_exec_s = [{t_exec_s}, {t_exec_s}]\n\
         centre_x_m = [0.0, 0.0]\ncentre_y_m = [0.0, 0.0]\ncentre_z_m = [{RANGE_M}, {RANGE_M}]\n",
        window_s = window as f64 / rate_hz,
    );
    DatasetConfig::from_toml_str(&text, "duration sweep").map_err(|e| EvalError::Data {
        path: "duration sweep".into(),
        problem: e.to_string(),
    })
}

/// Runs the sweep: `per_size` windows for every duration and codebook size in `sizes_m`.
pub fn duration_sweep(
    decoder: &mut Decoder,
    sizes_m: &[f64],
    per_size: usize,
    batch: usize,
) -> Result<Vec<DurationRow>, EvalError> {
    let (rate, window) = (decoder.info().rate_hz, decoder.info().window);
    let mut rows = Vec::new();
    for &t in &DURATIONS_S {
        let (mut poses, mut truth, mut not_drawn) = (Vec::new(), Vec::new(), 0);
        for &size in sizes_m {
            let g = Generator::new(&cell_config(t, size, per_size, rate, window)?);
            for i in 0..per_size as u64 {
                match g.sample(i) {
                    Ok(s) => {
                        poses.extend_from_slice(&s.poses);
                        truth.push(Sample {
                            class: s.class,
                            seg: s.seg,
                            size_m: f64::from(s.size_m),
                            normal: s.normal.map(f64::from),
                        });
                    }
                    Err(_) => not_drawn += 1,
                }
            }
        }
        let pred = predict(decoder, &poses, batch)?;
        rows.push(row(t, &pred, &truth, not_drawn));
    }
    Ok(rows)
}

fn row(t_exec_s: f64, pred: &[Sample], truth: &[Sample], not_drawn: usize) -> DurationRow {
    let n = truth.len();
    let right = pred
        .iter()
        .zip(truth)
        .filter(|(p, t)| p.class == t.class)
        .count();
    let size_err: f64 = pred
        .iter()
        .zip(truth)
        .map(|(p, t)| (p.size_m - t.size_m).abs())
        .sum();
    let eg: Vec<f64> = pred
        .iter()
        .zip(truth)
        .map(|(p, t)| metrics::geodesic_deg(&t.normal, &p.normal))
        .collect();
    DurationRow {
        t_exec_s,
        samples: n,
        class_accuracy_pct: 100.0 * right as f64 / n.max(1) as f64,
        size_mae_m: size_err / n.max(1) as f64,
        eg_median_deg: metrics::normal_stats(&eg).eg_median_deg,
        not_drawn,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cell_draws_centred_complete_kinemes_of_its_duration_and_size() {
        // 8 s: every shape of 0.6 m is flyable (at 4 s the lemniscate is not)
        let cfg = cell_config(8.0, 0.6, 12, 30.0, 360).unwrap();
        let g = Generator::new(&cfg);
        for i in 0..12 {
            let s = g.sample(i).unwrap();
            assert_ne!(s.class, 0);
            assert!((s.t_exec_s - 8.0).abs() < 1e-6 && (s.size_m - 0.6).abs() < 1e-6);
            assert_eq!(s.completeness, 1.0);
            // centred: as many samples before the kineme as after it (to one)
            let first = s.seg.iter().position(|&c| c != 0).unwrap();
            let last = s.seg.iter().rposition(|&c| c != 0).unwrap();
            assert_eq!(last - first + 1, 240);
            assert!(
                (first as i64 - (359 - last) as i64).abs() <= 1,
                "{first} {last}"
            );
            // about 4 m ahead
            let z: f32 = s
                .poses
                .chunks(9)
                .skip(first)
                .take(240)
                .map(|p| p[2])
                .sum::<f32>()
                / 240.0;
            assert!((z - 4.0).abs() < 0.3, "depth {z}");
        }
    }

    #[test]
    fn rows_count_what_was_read() {
        let t = |class, size_m, normal| Sample {
            class,
            seg: vec![class; 4],
            size_m,
            normal,
        };
        let truth = [t(1, 0.6, [0.0, 0.0, 1.0]), t(2, 0.9, [1.0, 0.0, 0.0])];
        let pred = [t(1, 0.5, [0.0, 0.0, 1.0]), t(3, 0.9, [0.0, 1.0, 0.0])];
        let r = row(5.0, &pred, &truth, 3);
        assert_eq!((r.samples, r.not_drawn), (2, 3));
        assert_eq!(r.class_accuracy_pct, 50.0);
        assert!((r.size_mae_m - 0.05).abs() < 1e-12);
        assert!((r.eg_median_deg.unwrap() - 45.0).abs() < 1e-9);
    }
}
