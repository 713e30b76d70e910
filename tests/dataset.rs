//! Dataset generator: config files, determinism across threads and sharding, label consistency,
//! noise statistics, rejection handling, and the shard that the Python loader test reads.

use std::path::{Path, PathBuf};

use swarmsign::dataset::generate::generate_samples;
use swarmsign::dataset::shard::{read_shard, Manifest, MANIFEST};
use swarmsign::dataset::{generate, DatasetConfig, DatasetError, Generator};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tiny() -> DatasetConfig {
    DatasetConfig::load(root().join("configs/dataset/tiny.toml")).unwrap()
}

fn with_threads<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
        .install(f)
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn shipped_configs_load_and_test_is_train_scaled_down() {
    let train = DatasetConfig::load(root().join("configs/dataset/train.toml")).unwrap();
    let test = DatasetConfig::load(root().join("configs/dataset/test.toml")).unwrap();
    assert_eq!(train.dataset.samples, 100_000);
    assert_eq!(test.dataset.samples, 10_000);
    assert_ne!(train.dataset.seed, test.dataset.seed);
    // Everything else is the same.
    let mut t2 = test.clone();
    t2.dataset = train.dataset.clone();
    assert_eq!(t2, train);
    assert_eq!(train.kineme.size_m, [0.01, 1.0]);
    assert_eq!(train.kineme.t_exec_s, [3.0, 12.0]);
    assert_eq!(
        [
            train.kineme.centre_x_m,
            train.kineme.centre_y_m,
            train.kineme.centre_z_m
        ],
        [[-5.0, 5.0], [-5.0, 5.0], [0.5, 6.0]]
    );
    assert_eq!(train.noise.snr_min, 0.1);
    assert_eq!(train.sampling.window_samples(), 360);
}

#[test]
fn domain_configs_are_the_train_set_restricted_to_the_operating_domain() {
    let train = DatasetConfig::load(root().join("configs/dataset/train.toml")).unwrap();
    let domain = DatasetConfig::load(root().join("configs/dataset/domain.toml")).unwrap();
    let test = DatasetConfig::load(root().join("configs/dataset/domain_test.toml")).unwrap();
    assert_ne!(domain.dataset.seed, test.dataset.seed);
    assert_ne!(domain.dataset.seed, train.dataset.seed);
    // the codebook's sizes (0.45-0.9 m) and the demo's durations (8-11 s) lie inside
    assert_eq!(domain.kineme.size_m, [0.4, 1.0]);
    assert_eq!(domain.kineme.t_exec_s, [7.2, 11.0]);
    assert_eq!(domain.sampling.min_completeness, 0.6);
    // noise, walk, vehicle and everything else are the train set's: the demo's observer uses it
    let mut d2 = domain.clone();
    d2.dataset = train.dataset.clone();
    d2.kineme = train.kineme.clone();
    d2.sampling.min_completeness = train.sampling.min_completeness;
    assert_eq!(d2, train);
    let mut t2 = test.clone();
    t2.dataset = domain.dataset.clone();
    assert_eq!(t2, domain);
}

#[test]
fn live_configs_add_long_hovers_and_live_windows_to_the_domain() {
    let domain = DatasetConfig::load(root().join("configs/dataset/domain.toml")).unwrap();
    let live = DatasetConfig::load(root().join("configs/dataset/live.toml")).unwrap();
    let test = DatasetConfig::load(root().join("configs/dataset/live_test.toml")).unwrap();
    assert_ne!(live.dataset.seed, test.dataset.seed);
    let mut t2 = test.clone();
    t2.dataset = live.dataset.clone();
    assert_eq!(t2, live);
    let mut l2 = live.clone();
    l2.dataset = domain.dataset.clone();
    l2.kineme.hover_max_s = None;
    l2.sampling.live_share = 0.0;
    l2.sampling.centred_share = domain.sampling.centred_share;
    assert_eq!(l2, domain);
    // configs without the new keys serialise as before (their shards keep their bytes)
    let json = serde_json::to_string(&domain).unwrap();
    assert!(
        !json.contains("hover_max_s") && !json.contains("live_share"),
        "{json}"
    );

    let mut cfg = live.clone();
    cfg.dataset.samples = 300;
    let g = Generator::new(&cfg);
    let (f, n) = (cfg.sampling.rate_hz, cfg.sampling.window_samples());
    let (mut live_windows, mut kineme_windows, mut long_rest) = (0, 0, 0);
    for i in 0..cfg.dataset.samples as u64 {
        let s = g.sample(i).unwrap();
        let true_pos =
            |k: usize| nalgebra::Vector3::from_column_slice(&s.true_positions[3 * k..3 * k + 3]);
        // the longest stretch at rest (true position still to 1 mm over a frame)
        let (mut run, mut best) = (0usize, 0usize);
        for k in 1..n {
            run = if (true_pos(k) - true_pos(k - 1)).norm() < 1e-3 {
                run + 1
            } else {
                0
            };
            best = best.max(run);
        }
        if best as f64 / f > 2.0 {
            long_rest += 1;
        }
        if s.class == 0 {
            continue;
        }
        kineme_windows += 1;
        let last = s.seg.iter().rposition(|&c| c == s.class).unwrap();
        let first = s.seg.iter().position(|&c| c == s.class).unwrap();
        let gap = n - 1 - last;
        if first > 0 && (3..=45).contains(&gap) {
            live_windows += 1;
        }
    }
    // 40 % of kineme windows are drawn live; uniform offsets add a few more
    let share = live_windows as f64 / kineme_windows as f64;
    assert!((0.35..0.6).contains(&share), "live share {share}");
    // hovers of 0.5 to 4.5 s a side: many windows hold more than 2 s at rest
    assert!(long_rest > 60, "{long_rest} of 300 windows rest over 2 s");
    let g0 = Generator::new(&domain);
    let long0 = (0..300u64)
        .filter(|&i| {
            let s = g0.sample(i).unwrap();
            let p = |k: usize| {
                nalgebra::Vector3::from_column_slice(&s.true_positions[3 * k..3 * k + 3])
            };
            (1..n).filter(|&k| (p(k) - p(k - 1)).norm() < 1e-3).count() as f64 / f > 2.0
        })
        .count();
    assert!(
        long0 < long_rest / 2,
        "domain.toml: {long0} windows with over 2 s at rest"
    );
}

#[test]
fn same_bytes_for_any_thread_count_and_sharding() {
    let mut cfg = tiny();
    cfg.dataset.samples = 150;
    cfg.dataset.shard_size = 40;
    let base = tempfile::tempdir().unwrap();
    let (a, b) = (base.path().join("a"), base.path().join("b"));
    with_threads(1, || generate(&cfg, &a, None, false)).unwrap();
    // Three shares on two threads, in a scrambled order: the union is the same set.
    for k in [2, 0, 1] {
        let s = with_threads(2, || generate(&cfg, &b, Some((k, 3)), false)).unwrap();
        assert!(!s.shards.is_empty());
    }
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa.len(), 4 + 1, "4 shards and the manifest");
    assert_eq!(
        fa.iter().map(|f| &f.0).collect::<Vec<_>>(),
        fb.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    for ((name, x), (_, y)) in fa.iter().zip(&fb) {
        assert!(x == y, "{name} differs");
    }
    // A different seed gives different data.
    cfg.dataset.seed += 1;
    let g = Generator::new(&cfg);
    let g0 = Generator::new(&tiny());
    assert_ne!(g.sample(0).unwrap().poses, g0.sample(0).unwrap().poses);
}

#[test]
fn bad_shard_spec_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    assert!(matches!(
        generate(&tiny(), dir.path(), Some((3, 3)), false),
        Err(DatasetError::BadShard(_))
    ));
    assert!(matches!(
        generate(&tiny(), dir.path(), Some((0, 0)), false),
        Err(DatasetError::BadShard(_))
    ));
}

/// Writes the tiny set to `target/test-shards/tiny` (read by tools/train/tests/test_loader.py) and
/// checks every label against every other.
#[test]
fn labels_are_consistent_and_shards_read_back() {
    let cfg = tiny();
    let out = root().join("target/test-shards/tiny");
    let _ = std::fs::remove_dir_all(&out);
    let summary = generate(&cfg, &out, None, false).unwrap();
    assert_eq!(summary.samples, 300);
    assert_eq!(summary.rejections.total().accepted, 300);
    let manifest = Manifest::read(&out.join(MANIFEST)).unwrap();
    assert_eq!(manifest.shards.len(), 5);
    assert_eq!(manifest.config, cfg);
    let f = cfg.sampling.rate_hz;
    let (mut kineme_windows, mut class_counts) = (0, [0usize; 10]);
    let mut partial = 0;
    for entry in &manifest.shards {
        let (d, meta) = read_shard(&out.join(&entry.file)).unwrap();
        assert_eq!(d.n as u64, entry.samples);
        assert_eq!(d.window, 360);
        assert_eq!(meta["first_sample"], entry.first.to_string());
        assert_eq!(meta["format"], "swarmsign-dataset");
        let cfg_back: DatasetConfig = serde_json::from_str(&meta["config"]).unwrap();
        assert_eq!(cfg_back, cfg);
        for i in 0..d.n {
            let class = d.class[i];
            class_counts[class as usize] += 1;
            let seg = &d.seg[i * 360..(i + 1) * 360];
            let n = [d.normal[3 * i], d.normal[3 * i + 1], d.normal[3 * i + 2]];
            if class == 0 {
                assert!(
                    seg.iter().all(|&s| s == 0),
                    "class-0 window with kineme samples"
                );
                assert_eq!(
                    (d.size[i], d.completeness[i], d.t_exec_s[i]),
                    (0.0, 0.0, 0.0)
                );
                assert_eq!(n, [0.0; 3]);
                assert!(d.snr[i].is_nan());
                continue;
            }
            kineme_windows += 1;
            assert!(
                seg.iter().all(|&s| s == 0 || s == class),
                "foreign label in sample {i}"
            );
            // Kineme samples are one contiguous run.
            let idx: Vec<usize> = (0..360).filter(|&k| seg[k] == class).collect();
            assert!(idx.len() >= 2);
            assert_eq!(
                idx.last().unwrap() - idx[0] + 1,
                idx.len(),
                "kineme run not contiguous"
            );
            let k_samples = (d.t_exec_s[i] as f64 * f).round();
            let phi = idx.len() as f64 / k_samples;
            assert!(
                (phi - d.completeness[i] as f64).abs() < 1e-6,
                "Φ_r {phi} vs {}",
                d.completeness[i]
            );
            assert!(d.completeness[i] > 0.0 && d.completeness[i] <= 1.0);
            if d.completeness[i] < 1.0 {
                partial += 1;
                // A partial kineme touches the window's edge.
                assert!(idx[0] == 0 || *idx.last().unwrap() == 359);
            }
            assert!((3.0..=12.0).contains(&d.t_exec_s[i]));
            assert!((0.01..=1.0).contains(&d.size[i]));
            assert!(d.snr[i] >= 0.1 && d.snr[i] <= 1.2, "snr {}", d.snr[i]);
            let norm = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            assert!((norm - 1.0).abs() < 1e-5);
            // Poses: R6D columns orthonormal.
            for t in [0, 180, 359] {
                let p = &d.poses[(i * 360 + t) * 9..(i * 360 + t + 1) * 9];
                let dot = p[3] * p[6] + p[4] * p[7] + p[5] * p[8];
                let n1 = p[3] * p[3] + p[4] * p[4] + p[5] * p[5];
                assert!(dot.abs() < 1e-5 && (n1 - 1.0).abs() < 1e-5);
                assert!(p[2] > 0.0, "in front of the camera");
            }
        }
    }
    assert!(
        kineme_windows > 200 && class_counts[0] > 10,
        "{class_counts:?}"
    );
    assert!(
        class_counts.iter().all(|&c| c > 10),
        "roughly uniform classes: {class_counts:?}"
    );
    assert!(
        partial > 50 && partial < kineme_windows,
        "Φ_r covers (0, 1]: {partial} partial"
    );
}

fn quiet_noise(cfg: &mut DatasetConfig) {
    cfg.noise.dropout_prob = 0.0;
    cfg.noise.outlier_prob = 0.0;
}

#[test]
fn position_noise_matches_the_model_and_is_larger_along_depth() {
    let mut cfg = tiny();
    quiet_noise(&mut cfg);
    let g = Generator::new(&cfg);
    let samples = generate_samples(&g, 0..60, &|| ()).unwrap();
    let n = &cfg.noise;
    let (mut zd, mut zl, mut count) = (0.0f64, 0.0f64, 0usize);
    let (mut raw_d, mut raw_l) = (0.0f64, 0.0f64);
    for s in &samples {
        for t in 0..360 {
            let p = &s.poses[t * 9..t * 9 + 3];
            let q = &s.true_positions[t * 3..t * 3 + 3];
            let (tx, ty, tz) = (q[0] as f64, q[1] as f64, q[2] as f64);
            let d = (tx * tx + ty * ty + tz * tz).sqrt();
            let u = [tx / d, ty / d, tz / d];
            let e = [p[0] as f64 - tx, p[1] as f64 - ty, p[2] as f64 - tz];
            let along = e[0] * u[0] + e[1] * u[1] + e[2] * u[2];
            let across2 = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) - along * along;
            let s_dep = n.depth_sigma_m + n.depth_sigma_per_m * d;
            let s_lat = n.lateral_sigma_m + n.lateral_sigma_per_m * d;
            zd += (along / s_dep).powi(2);
            zl += across2 / (s_lat * s_lat) / 2.0;
            raw_d += along * along;
            raw_l += across2 / 2.0;
            count += 1;
        }
    }
    let (vd, vl) = (zd / count as f64, zl / count as f64);
    // 21,600 frames: the normalised variances are 1 within a few per cent.
    assert!((vd - 1.0).abs() < 0.05, "depth variance ratio {vd}");
    assert!((vl - 1.0).abs() < 0.05, "lateral variance ratio {vl}");
    assert!(
        raw_d > 4.0 * raw_l,
        "depth noise must dominate: {raw_d} vs {raw_l}"
    );
}

#[test]
fn dropouts_repeat_the_last_pose_at_their_rate() {
    let mut cfg = tiny();
    quiet_noise(&mut cfg);
    cfg.noise.dropout_prob = 0.2;
    let g = Generator::new(&cfg);
    let samples = generate_samples(&g, 0..30, &|| ()).unwrap();
    let (mut repeats, mut frames) = (0usize, 0usize);
    for s in &samples {
        for t in 1..360 {
            frames += 1;
            if s.poses[t * 9..(t + 1) * 9] == s.poses[(t - 1) * 9..t * 9] {
                repeats += 1;
            }
        }
    }
    let rate = repeats as f64 / frames as f64;
    assert!((rate - 0.2).abs() < 0.02, "dropout rate {rate}");
}

#[test]
fn impossible_limits_hit_the_cap_and_report_why() {
    let mut cfg = tiny();
    cfg.dataset.max_attempts = 5;
    cfg.classes.weights = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0];
    cfg.kineme.t_exec_s = [3.0, 3.0];
    cfg.kineme.size_m = [1.0, 1.0];
    cfg.vehicle.tilt_max_deg = 0.5;
    let err = Generator::new(&cfg).sample(0).unwrap_err();
    match &err {
        DatasetError::Exhausted {
            attempts,
            counts,
            class,
            ..
        } => {
            assert_eq!((*attempts, *class), (5, 5));
            assert_eq!(counts.kineme_infeasible, 5);
        }
        other => panic!("expected Exhausted, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains("max_attempts") && msg.contains("5 kineme infeasible"),
        "{msg}"
    );
}

#[test]
fn impossible_config_files_are_refused_naming_the_key() {
    let text = std::fs::read_to_string(root().join("configs/dataset/tiny.toml")).unwrap();
    let cases = [
        ("[kineme]\nsize_m = [0.5, 0.1]\n", "kineme.size_m"),
        ("[noise]\nsnr_min = 2.0\n", "noise.snr_min"),
        ("[sampling]\nwindow_s = 6.0\n", "kineme.t_exec_s"),
        ("[kineme]\nflown_share = 1.5\n", "kineme.flown_share"),
    ];
    for (extra, key) in cases {
        let err = DatasetConfig::from_toml_str(&format!("{text}{extra}"), "tiny.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains(key), "{err}");
    }
    let err = DatasetConfig::from_toml_str(&format!("{text}[walk]\nspeed = 1\n"), "tiny.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("speed"), "{err}");
}

/// Issue 27 item 1: kinemes as an autopilot flies them. A sample draws its kineme and its
/// window before it draws whether it is flown, so sample i of a config with `flown_share = 1`
/// holds the same kineme as sample i without, flown: off the plan by the firmware's lag and
/// stray (centimetres to a decimetre; src/dataset/flown.rs checks the lag), with the plan's
/// labels. A share of 0 leaves a
/// config's samples and its serialised form as they were.
#[test]
fn flown_kinemes_stray_from_the_plan_and_keep_its_labels() {
    let mut planned_cfg = tiny();
    quiet_noise(&mut planned_cfg);
    let mut flown_cfg = planned_cfg.clone();
    flown_cfg.kineme.flown_share = 1.0;
    let (planned, flown) = (Generator::new(&planned_cfg), Generator::new(&flown_cfg));
    let mut compared = 0;
    let mut rms_sum = 0.0;
    for i in 0..40 {
        let (a, b) = (planned.sample(i).unwrap(), flown.sample(i).unwrap());
        let again = flown.sample(i).unwrap(); // (a class-0 sample's NaN SNR is never equal)
        assert!(
            (&b.poses, &b.true_positions) == (&again.poses, &again.true_positions),
            "sample {i} is not repeatable"
        );
        // Retried samples drew another kineme: only first attempts are the same kineme.
        if a.class == 0 || a.attempts.rejected() > 0 || b.attempts.rejected() > 0 {
            continue;
        }
        assert_eq!(
            (a.class, &a.seg, a.size_m, a.normal),
            (b.class, &b.seg, b.size_m, b.normal)
        );
        let inside: Vec<usize> = (0..360).filter(|&t| a.seg[t] == a.class).collect();
        let at = |s: &swarmsign::dataset::Sample, t: usize| {
            let p = &s.true_positions[t * 3..t * 3 + 3];
            nalgebra::Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
        };
        let off: f64 = inside
            .iter()
            .map(|&t| (at(&a, t) - at(&b, t)).norm_squared())
            .sum();
        let rms = (off / inside.len() as f64).sqrt();
        assert!(rms < 0.4, "sample {i}: flown {rms:.3} m RMS off the plan");
        // the flown path is continuous: no jump at the window's start or anywhere
        for t in 1..360 {
            let step = (at(&b, t) - at(&b, t - 1)).norm();
            assert!(step < 0.2, "sample {i}: a {step:.3} m jump at sample {t}");
        }
        rms_sum += rms;
        compared += 1;
    }
    assert!(compared >= 10, "only {compared} samples compared");
    let mean = rms_sum / compared as f64;
    assert!(mean > 0.01, "flown kinemes are the plan: {mean:.4} m");
    // A share of 0 is not written, so configs without it serialise as before.
    let text = toml::to_string(&planned_cfg).unwrap();
    assert!(!text.contains("flown_share"), "{text}");
}

/// Throughput: `cargo test --release --test dataset -- --ignored --nocapture speed`.
#[test]
#[ignore]
fn speed() {
    let cfg = DatasetConfig::load(root().join("configs/dataset/train.toml")).unwrap();
    let n: u64 = std::env::var("SWARMSIGN_BENCH_SAMPLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5000);
    let g = Generator::new(&cfg);
    let t = std::time::Instant::now();
    let samples = generate_samples(&g, 0..n, &|| ()).unwrap();
    let dt = t.elapsed().as_secs_f64();
    let mut stats = swarmsign::dataset::RejectionStats::default();
    for s in &samples {
        stats.per_class[s.class as usize].add(&s.attempts);
    }
    println!(
        "samples/s: {:.0} ({n} samples in {dt:.2} s on {} threads); rejection rate {:.3}",
        n as f64 / dt,
        rayon::current_num_threads(),
        stats.total().rejection_rate()
    );
    for (c, k) in stats.per_class.iter().enumerate() {
        println!("  class {c}: {k:?}");
    }
}

/// The full train set and its inspect summary:
/// `SWARMSIGN_TRAIN_OUT=data/train cargo test --release --test dataset -- --ignored --nocapture train_set`.
#[test]
#[ignore]
fn train_set() {
    let cfg = DatasetConfig::load(root().join("configs/dataset/train.toml")).unwrap();
    let out = std::env::var("SWARMSIGN_TRAIN_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root().join("data/train"));
    let s = generate(&cfg, &out, None, true).unwrap();
    println!(
        "generated {} samples in {:.1} s: {:.0} samples/s on {} threads",
        s.samples,
        s.elapsed_s,
        s.samples_per_s(),
        rayon::current_num_threads()
    );
    let report = swarmsign::dataset::inspect(&out).unwrap();
    report.write_svg(out.join("samples.svg")).unwrap();
    println!("{report}");
}

/// The campaign's live part: train.toml's kinemes, with flight-script transits (straight legs
/// from rest, some vertical), long hovers and live windows.
#[test]
fn live_wide_is_the_train_range_seen_as_a_live_receiver_sees_it() {
    let train = DatasetConfig::load(root().join("configs/dataset/train.toml")).unwrap();
    let wide = DatasetConfig::load(root().join("configs/dataset/live_wide.toml")).unwrap();
    let mut w2 = wide.clone();
    w2.dataset = train.dataset.clone();
    w2.classes = train.classes.clone();
    w2.sampling.live_share = 0.0;
    w2.kineme.hover_max_s = None;
    w2.walk.transit_share = 0.0;
    assert_eq!(w2, train, "only the live keys differ");

    let mut cfg = wide.clone();
    cfg.dataset.samples = 200;
    let g = Generator::new(&cfg);
    let n = cfg.sampling.window_samples();
    let (mut vertical_runs, mut none) = (0, 0);
    for i in 0..cfg.dataset.samples as u64 {
        let s = g.sample(i).unwrap();
        none += usize::from(s.class == 0);
        let p =
            |k: usize| nalgebra::Vector3::from_column_slice(&s.true_positions[3 * k..3 * k + 3]);
        // a vertical leg: 1 s or more moving in y (down in the camera) with x and z still
        let mut run = 0;
        for k in 1..n {
            let d = p(k) - p(k - 1);
            let vertical = d.y.abs() > 1e-3 && d.x.abs() < 1e-9 && d.z.abs() < 1e-9;
            run = if vertical { run + 1 } else { 0 };
            if run == 30 {
                vertical_runs += 1;
            }
        }
    }
    // "none" drawn 3 in 12
    assert!(
        (25..80).contains(&none),
        "{none} of 200 windows without a kineme"
    );
    assert!(
        vertical_runs > 10,
        "{vertical_runs} vertical legs of 1 s or more"
    );
}
