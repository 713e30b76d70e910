//! Reference problems shared by the criterion benches and `swarmsign bench-minsnap` (which
//! `tools/bench/minsnap_compare.py` runs beside the Python package), so both time the same thing.

use std::time::Instant;

use nalgebra::{Point3, Vector3};
use serde::Serialize;

use crate::kineme::{KinemeSpec, Shape};
use crate::traj::minsnap;

/// One shape's min-snap problem: waypoints and segment times.
#[derive(Debug, Clone, Serialize)]
pub struct MinSnapCase {
    /// Shape name.
    pub shape: String,
    /// Waypoints (m).
    pub waypoints: Vec<[f64; 3]>,
    /// Segment times (s).
    pub segment_times: Vec<f64>,
}

/// The benchmark problems: every shape at 0.6 m over 8 s, in a vertical plane, with the paper's
/// proportional time allocation.
pub fn minsnap_cases() -> Vec<MinSnapCase> {
    Shape::ALL
        .into_iter()
        .map(|shape| {
            let spec = KinemeSpec::new(
                shape,
                0.6,
                Vector3::y(),
                0.0,
                8.0,
                Point3::new(0.0, 0.0, -1.25),
            )
            .expect("valid benchmark spec");
            let w = spec.waypoints();
            MinSnapCase {
                shape: shape.name().to_string(),
                segment_times: minsnap::proportional_times(&w, spec.duration_s),
                waypoints: w.iter().map(|p| p.coords.into()).collect(),
            }
        })
        .collect()
}

/// A case with its measured solve time and snap cost.
#[derive(Debug, Clone, Serialize)]
pub struct MinSnapTiming {
    /// The problem.
    #[serde(flatten)]
    pub case: MinSnapCase,
    /// Median wall time of one solve (s).
    pub rust_solve_s: f64,
    /// Snap cost of the solution.
    pub rust_snap_cost: f64,
}

/// Times every case: the median over `repeats` batches of the mean time per solve in a batch (a
/// batch lasts at least ~2 ms so the clock's resolution does not matter).
pub fn time_minsnap(repeats: usize) -> Vec<MinSnapTiming> {
    minsnap_cases()
        .into_iter()
        .map(|case| {
            let w: Vec<Point3<f64>> = case.waypoints.iter().map(|p| Point3::from(*p)).collect();
            let t = &case.segment_times;
            let traj = minsnap::solve(&w, t).expect("benchmark case solves");
            let probe = Instant::now();
            std::hint::black_box(minsnap::solve(&w, t).expect("solves"));
            let batch =
                ((2e-3 / probe.elapsed().as_secs_f64().max(1e-9)) as usize).clamp(1, 100_000);
            let mut per_solve: Vec<f64> = (0..repeats.max(1))
                .map(|_| {
                    let start = Instant::now();
                    for _ in 0..batch {
                        std::hint::black_box(
                            minsnap::solve(std::hint::black_box(&w), t).expect("solves"),
                        );
                    }
                    start.elapsed().as_secs_f64() / batch as f64
                })
                .collect();
            per_solve.sort_by(f64::total_cmp);
            MinSnapTiming {
                rust_solve_s: per_solve[per_solve.len() / 2],
                rust_snap_cost: traj.snap_cost(),
                case,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    /// A bench file that Cargo.toml does not declare with `harness = false` runs under libtest
    /// and prints "running 0 tests": `cargo bench` would then measure nothing.
    #[test]
    fn every_bench_file_is_declared_without_the_libtest_harness() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let manifest: toml::Table = std::fs::read_to_string(root.join("Cargo.toml"))
            .unwrap()
            .parse()
            .unwrap();
        let mut declared: Vec<String> = manifest["bench"]
            .as_array()
            .expect("[[bench]] entries")
            .iter()
            .map(|b| {
                let name = b["name"].as_str().unwrap().to_string();
                assert_eq!(
                    b.get("harness").and_then(|h| h.as_bool()),
                    Some(false),
                    "{name}"
                );
                name
            })
            .collect();
        let mut files: Vec<String> = std::fs::read_dir(root.join("benches"))
            .unwrap()
            .filter_map(|e| {
                let p = e.unwrap().path();
                (p.extension()? == "rs").then(|| p.file_stem().unwrap().to_string_lossy().into())
            })
            .collect();
        declared.sort();
        files.sort();
        assert_eq!(declared, files);
    }
}
