//! Exact minimum-snap solve per shape (the cases of `swarmsign bench-minsnap`).
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Point3;
use swarmsign::bench::minsnap_cases;
use swarmsign::traj::minsnap;

fn solve_per_shape(c: &mut Criterion) {
    let mut group = c.benchmark_group("minsnap");
    for case in minsnap_cases() {
        let w: Vec<Point3<f64>> = case.waypoints.iter().map(|p| Point3::from(*p)).collect();
        let t = case.segment_times.clone();
        group.bench_function(&case.shape, |b| {
            b.iter(|| minsnap::solve(std::hint::black_box(&w), &t).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, solve_per_shape);
criterion_main!(benches);
