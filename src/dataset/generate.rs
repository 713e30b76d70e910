//! Sample generation (one sample = one attempt loop, seeded from `(seed, index)` only) and the
//! parallel, sharded driver.

use std::f64::consts::{PI, TAU};
use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Point2, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, UnitSphere};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::{DatasetConfig, YawPolicy};
use super::flown;
use super::labels;
use super::motion::{uniform, walk, Stream};
use super::noise::{observe, Observed};
use super::orientation::{attitude, gravity_observer, r6d};
use super::shard::{self, Manifest, ShardData};
use super::DatasetError;
use crate::kineme::{KinemeSpec, Shape};
use crate::mav::Flavour;
use crate::traj::feasibility::is_feasible;
use crate::traj::minsnap;

/// Version of the generation procedure; bump it whenever the bytes for a given config change.
pub const GENERATOR_VERSION: &str = "1";

/// Features per pose: position (3) + R6D (6).
pub const POSE_DIM: usize = 9;

/// Outcomes of the attempts for one class.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassCounts {
    /// Samples accepted.
    pub accepted: u64,
    /// Attempts whose kineme broke a vehicle limit.
    pub kineme_infeasible: u64,
    /// Attempts whose random walk broke a vehicle limit.
    pub walk_infeasible: u64,
    /// Attempts under `noise.snr_min`.
    pub snr_low: u64,
    /// Attempts where the min-snap solve failed (degenerate waypoints).
    pub solver_error: u64,
    /// Attempts whose window came closer to the camera plane than `sampling.min_depth_m`.
    pub too_close: u64,
}

impl ClassCounts {
    /// Rejected attempts, all reasons.
    pub fn rejected(&self) -> u64 {
        self.kineme_infeasible
            + self.walk_infeasible
            + self.snr_low
            + self.solver_error
            + self.too_close
    }

    /// Share of attempts rejected (0 when there were none).
    pub fn rejection_rate(&self) -> f64 {
        let total = self.accepted + self.rejected();
        if total == 0 {
            0.0
        } else {
            self.rejected() as f64 / total as f64
        }
    }

    /// Adds another tally.
    pub fn add(&mut self, o: &ClassCounts) {
        self.accepted += o.accepted;
        self.kineme_infeasible += o.kineme_infeasible;
        self.walk_infeasible += o.walk_infeasible;
        self.snr_low += o.snr_low;
        self.solver_error += o.solver_error;
        self.too_close += o.too_close;
    }
}

/// Attempt outcomes per class id (0..=9).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RejectionStats {
    /// Indexed by class id.
    pub per_class: [ClassCounts; 10],
}

impl RejectionStats {
    /// Adds another tally.
    pub fn add(&mut self, o: &RejectionStats) {
        for (a, b) in self.per_class.iter_mut().zip(&o.per_class) {
            a.add(b);
        }
    }

    /// Sum over classes.
    pub fn total(&self) -> ClassCounts {
        let mut t = ClassCounts::default();
        for c in &self.per_class {
            t.add(c);
        }
        t
    }
}

/// One generated window and its labels (see [`super::labels`] for the rules).
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Sample index in the dataset.
    pub index: u64,
    /// Window class id.
    pub class: u8,
    /// Observed poses, `[L, 9]` row-major: position (3, observer frame, m) + R6D (6).
    pub poses: Vec<f32>,
    /// True (noise-free) positions, `[L, 3]` (for tests and plots; not stored in shards).
    pub true_positions: Vec<f32>,
    /// Per-sample segmentation ids, `[L]`.
    pub seg: Vec<u8>,
    /// Kineme size [m] (0 for class 0).
    pub size_m: f32,
    /// Kineme normal, observer frame (zero for class 0).
    pub normal: [f32; 3],
    /// Completeness Φ_r (0 for class 0).
    pub completeness: f32,
    /// SNR (NaN for class 0).
    pub snr: f32,
    /// Kineme duration T [s] (0 for class 0).
    pub t_exec_s: f32,
    /// How the attempts for this sample went.
    pub attempts: ClassCounts,
}

/// Gap between a live window's last sample and the kineme's last one, in samples (0.1 to 1.5 s
/// at 30 Hz): a live decoder reports within about a second of the kineme's end.
const LIVE_GAP_SAMPLES: (i64, i64) = (3, 45);

/// Samples per piece for the pre-screen.
const SCREEN_SAMPLES: usize = 12;

/// Cheap necessary condition for `traj::feasibility::is_feasible`: at a few sampled instants per
/// piece, each limit's quantity as the core bounds it when its intervals shrink to that instant
/// (speed |v|, thrust |a − g|, thrust floor and tilt through f·u, body rate |j × f| / (f·u)²).
/// Where one exceeds its limit, the core cannot certify that instant, so rejecting on it gives
/// the same verdict as [`is_feasible`], which then only runs (and proves the limits between
/// samples) on trajectories that pass. Profiling showed that without it nearly all the generator's time
/// went into proving trajectories infeasible.
fn sampled_violation(
    traj: &crate::traj::PiecewisePoly,
    limits: &crate::traj::feasibility::VehicleLimits,
) -> bool {
    let g = gravity_observer();
    let up = -g.normalize();
    let g_n = g.norm();
    let (f_lo, f_hi) = (limits.thrust_min_g * g_n, limits.thrust_max_g * g_n);
    let cos_tilt = limits.tilt_max_deg.to_radians().cos();
    let rate = limits.body_rate_max_deg_s.to_radians();
    let v_max = limits.speed_max_m_s;
    for piece in traj.pieces() {
        for k in 0..=SCREEN_SAMPLES {
            let tau = piece.duration * k as f64 / SCREEN_SAMPLES as f64;
            let v = piece.eval(tau, 1);
            let f = piece.eval(tau, 2) - g;
            let j = piece.eval(tau, 3);
            let fn_ = f.norm();
            // The core bounds |f| from below by its projection on the up axis, f·u, so a sample
            // with f·u < thrust_min can never be certified (it would bisect to its split budget
            // and say infeasible): reject it here, for the same verdict at a fraction of the cost.
            let f_up = f.dot(&up);
            if v.norm() > v_max || fn_ > f_hi || f_up < f_lo || f_up < cos_tilt * fn_ {
                return true;
            }
            // Body rate |j⊥| / |f| = |j × f| / |f|². The core bounds it by |j × f| / (f·u)², whose
            // pointwise limit exceeds the true rate by 1/cos²(tilt): where that limit is over the
            // bound, the core can never certify the instant and would spend its whole split
            // budget (~0.3 s) before saying infeasible. Rejecting on the limit (which implies the
            // true-rate test) gives the same verdict at once.
            if j.cross(&f).norm() > rate * f_up * f_up {
                return true;
            }
        }
    }
    false
}

/// The feasibility gate: the pre-screen, then the trajectory core's proof.
fn feasible(
    traj: &crate::traj::PiecewisePoly,
    limits: &crate::traj::feasibility::VehicleLimits,
) -> bool {
    !sampled_violation(traj, limits) && is_feasible(traj, limits, gravity_observer())
}

/// Why an attempt was thrown away.
enum Reject {
    KinemeInfeasible,
    WalkInfeasible,
    SnrLow,
    Solver,
    TooClose,
}

impl From<minsnap::MinSnapError> for Reject {
    fn from(_: minsnap::MinSnapError) -> Self {
        Reject::Solver
    }
}

/// Generates samples of one config. Cheap to share across threads.
#[derive(Debug, Clone)]
pub struct Generator {
    cfg: DatasetConfig,
    /// Canonical waypoints per shape, computed once (their normalisation is costly).
    canonical: Vec<Vec<Point2<f64>>>,
    /// Cumulative class weights, normalised.
    cdf: [f64; 10],
    window: usize,
}

impl Generator {
    /// A generator for a validated config.
    pub fn new(cfg: &DatasetConfig) -> Self {
        let canonical = Shape::ALL.iter().map(|s| s.waypoints()).collect();
        let total: f64 = cfg.classes.weights.iter().sum();
        let mut cdf = [0.0; 10];
        let mut acc = 0.0;
        for (c, w) in cdf.iter_mut().zip(&cfg.classes.weights) {
            acc += w / total;
            *c = acc;
        }
        Self {
            cfg: cfg.clone(),
            canonical,
            cdf,
            window: cfg.sampling.window_samples(),
        }
    }

    /// The config.
    pub fn config(&self) -> &DatasetConfig {
        &self.cfg
    }

    /// Samples per window.
    pub fn window(&self) -> usize {
        self.window
    }

    /// Sample `index`: draws from ChaCha8 seeded with the config's seed on stream `index`, so it
    /// depends on nothing else. The class is drawn once; every other draw is repeated until an
    /// attempt passes the feasibility and SNR gates, up to `dataset.max_attempts`.
    pub fn sample(&self, index: u64) -> Result<Sample, DatasetError> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.dataset.seed);
        rng.set_stream(index);
        let u: f64 = rng.random();
        let class = self.cdf.iter().position(|&c| u < c).unwrap_or_else(|| {
            // u < 1 = cdf[9] up to rounding; take the last class with positive weight.
            self.cfg
                .classes
                .weights
                .iter()
                .rposition(|&w| w > 0.0)
                .unwrap_or(0)
        }) as u8;
        let mut counts = ClassCounts::default();
        for _ in 0..self.cfg.dataset.max_attempts {
            match self.attempt(&mut rng, class, index) {
                Ok(mut s) => {
                    counts.accepted = 1;
                    s.attempts = counts;
                    return Ok(s);
                }
                Err(Reject::KinemeInfeasible) => counts.kineme_infeasible += 1,
                Err(Reject::WalkInfeasible) => counts.walk_infeasible += 1,
                Err(Reject::SnrLow) => counts.snr_low += 1,
                Err(Reject::Solver) => counts.solver_error += 1,
                Err(Reject::TooClose) => counts.too_close += 1,
            }
        }
        Err(DatasetError::Exhausted {
            index,
            class,
            attempts: self.cfg.dataset.max_attempts,
            counts,
        })
    }

    fn attempt(&self, rng: &mut ChaCha8Rng, class: u8, index: u64) -> Result<Sample, Reject> {
        let cfg = &self.cfg;
        let f = cfg.sampling.rate_hz;
        let n = self.window as i64;
        let (hover_before, hover_after) = match cfg.kineme.hover_max_s {
            Some(max) => {
                let r = [cfg.kineme.hover_s, max];
                (uniform(rng, r), uniform(rng, r))
            }
            None => (cfg.kineme.hover_s, cfg.kineme.hover_s),
        };
        let limits = &cfg.vehicle;
        let yaw = match cfg.orientation.yaw {
            YawPolicy::RandomConstant => rng.random_range(-PI..PI),
            YawPolicy::Fixed => cfg.orientation.yaw_deg.to_radians(),
        };
        let k = &cfg.kineme;
        let centre = Point3::new(
            uniform(rng, k.centre_x_m),
            uniform(rng, k.centre_y_m),
            uniform(rng, k.centre_z_m),
        );

        // The kineme (paper steps 1-3) and the window offset s (in samples, relative to its start).
        let (kineme, spec, kineme_samples, offset) =
            if let Some(shape) = Shape::from_class_id(class) {
                let size = uniform(rng, k.size_m);
                let kineme_samples = ((uniform(rng, k.t_exec_s) * f).round() as i64).max(2);
                let t_exec = kineme_samples as f64 / f;
                let normal: [f64; 3] = UnitSphere.sample(rng);
                let normal = labels::canonical_normal(shape, Vector3::from(normal), centre.coords);
                let angle = rng.random_range(0.0..TAU);
                let spec = KinemeSpec::new(shape, size, normal, angle, t_exec, centre)
                    .map_err(|_| Reject::Solver)?;
                let mut waypoints = spec.place(&self.canonical[class as usize - 1]);
                let sigma = k.controller_sigma_m + k.controller_sigma_rel * size;
                if sigma > 0.0 {
                    let noise = Normal::new(0.0, sigma).expect("σ is finite and positive");
                    for w in waypoints.iter_mut() {
                        for c in 0..3 {
                            w[c] += noise.sample(rng);
                        }
                    }
                }
                let times = minsnap::proportional_times(&waypoints, t_exec);
                let traj = minsnap::solve(&waypoints, &times)?;
                if !feasible(&traj, limits) {
                    return Err(Reject::KinemeInfeasible);
                }
                let n_min = ((cfg.sampling.min_completeness * kineme_samples as f64 - 1e-9).ceil()
                    as i64)
                    .max(2)
                    .min(kineme_samples);
                // Live windows: the kineme ends 3 to 45 samples (0.1 to 1.5 s) before the
                // window does, all of it inside.
                let live_gap_max = LIVE_GAP_SAMPLES.1.min(n - kineme_samples);
                let live = cfg.sampling.live_share > 0.0
                    && rng.random::<f64>() < cfg.sampling.live_share
                    && live_gap_max >= LIVE_GAP_SAMPLES.0;
                let offset = if live {
                    kineme_samples - n + rng.random_range(LIVE_GAP_SAMPLES.0..=live_gap_max)
                } else if rng.random::<f64>() < cfg.sampling.centred_share {
                    (kineme_samples - n).div_euclid(2)
                } else {
                    rng.random_range((n_min - n)..=(kineme_samples - n_min))
                };
                (Some(traj), Some(spec), kineme_samples, offset)
            } else {
                // Class 0: the window overlaps the two hovers by at least one sample.
                let lo = 1 - n - (hover_before * f).round() as i64;
                let hi = ((hover_after * f).round() as i64 - 1).max(lo);
                (None, None, 0, rng.random_range(lo..=hi))
            };
        let t_exec = kineme_samples as f64 / f;
        let (start, end) = match &kineme {
            Some(traj) => (
                Point3::from(traj.eval(0.0, 0)),
                Point3::from(traj.eval(t_exec, 0)),
            ),
            None => (centre, centre),
        };

        // Flown by an autopilot? (No draw at all unless the config asks, so that other configs
        // keep their bytes.) The vehicle then follows the stream from before the window.
        let flown_by = (k.flown_share > 0.0 && rng.random::<f64>() < k.flown_share).then(|| {
            if rng.random::<bool>() {
                Flavour::Px4
            } else {
                Flavour::ArduPilot
            }
        });
        let lead_in = if flown_by.is_some() {
            flown::LEAD_IN_S
        } else {
            0.0
        };
        // Random walks, only as long as the window needs (plus one sample of margin).
        let t_first = offset as f64 / f;
        let t_last = (offset + n - 1) as f64 / f;
        let need_before = -hover_before - (t_first - lead_in) + 1.0 / f;
        let walk_before = if need_before > 0.0 {
            let w = walk(rng, start, need_before, &cfg.walk, true)?;
            if !feasible(&w, limits) {
                return Err(Reject::WalkInfeasible);
            }
            Some(w)
        } else {
            None
        };
        let need_after = t_last - (t_exec + hover_after) + 1.0 / f;
        let walk_after = if need_after > 0.0 {
            let w = walk(rng, end, need_after, &cfg.walk, false)?;
            if !feasible(&w, limits) {
                return Err(Reject::WalkInfeasible);
            }
            Some(w)
        } else {
            None
        };
        let stream = Stream {
            walk_before,
            kineme,
            start,
            end,
            t_exec_s: t_exec,
            hover_before_s: hover_before,
            hover_after_s: hover_after,
            walk_after,
        };
        let flown =
            flown_by.map(|flavour| flown::fly(&stream, t_first, n as usize, f, flavour, rng));

        // Sample the window (step 4), orientation, labels.
        let mut truth = Vec::with_capacity(self.window);
        let mut seg = Vec::with_capacity(self.window);
        for i in 0..n {
            let j = offset + i;
            let st = match &flown {
                Some(path) => path[i as usize],
                None => stream.state(j as f64 / f),
            };
            if st.pos.z < cfg.sampling.min_depth_m {
                return Err(Reject::TooClose);
            }
            truth.push(Observed {
                pos: st.pos,
                rot: attitude(&st.acc, yaw),
            });
            seg.push(if (0..kineme_samples).contains(&j) {
                class
            } else {
                0
            });
        }
        let mut observed = Vec::with_capacity(self.window);
        observe(rng, &cfg.noise, &truth, &mut observed);

        let (size_m, normal, completeness, snr) = match &spec {
            Some(spec) => {
                let idx: Vec<usize> = (0..self.window).filter(|&i| seg[i] == class).collect();
                let t: Vec<Vector3<f64>> = idx.iter().map(|&i| truth[i].pos).collect();
                let o: Vec<Vector3<f64>> = idx.iter().map(|&i| observed[i].pos).collect();
                let snr = labels::snr(&t, &o);
                if snr < cfg.noise.snr_min {
                    return Err(Reject::SnrLow);
                }
                let nrm = spec.normal();
                (
                    spec.size_m as f32,
                    [nrm.x as f32, nrm.y as f32, nrm.z as f32],
                    labels::completeness(&seg, class, kineme_samples as usize) as f32,
                    snr as f32,
                )
            }
            None => (0.0, [0.0; 3], 0.0, f32::NAN),
        };
        let mut poses = Vec::with_capacity(self.window * POSE_DIM);
        let mut true_positions = Vec::with_capacity(self.window * 3);
        for (o, t) in observed.iter().zip(&truth) {
            poses.extend(o.pos.iter().map(|&v| v as f32));
            poses.extend(r6d(&o.rot).iter().map(|&v| v as f32));
            true_positions.extend(t.pos.iter().map(|&v| v as f32));
        }
        Ok(Sample {
            index,
            class,
            poses,
            true_positions,
            seg,
            size_m,
            normal,
            completeness,
            snr,
            t_exec_s: t_exec as f32,
            attempts: ClassCounts::default(),
        })
    }
}

/// Generates samples `range` in parallel (rayon's current pool); the first failure by index wins,
/// so the outcome does not depend on scheduling.
pub fn generate_samples(
    generator: &Generator,
    range: std::ops::Range<u64>,
    on_done: &(dyn Fn() + Sync),
) -> Result<Vec<Sample>, DatasetError> {
    let results: Vec<Result<Sample, DatasetError>> = range
        .into_par_iter()
        .map(|i| {
            let r = generator.sample(i);
            on_done();
            r
        })
        .collect();
    results.into_iter().collect()
}

/// What [`generate`] did.
#[derive(Debug, Clone)]
pub struct GenerateSummary {
    /// Samples generated by this call (its share).
    pub samples: usize,
    /// Shard files written.
    pub shards: Vec<PathBuf>,
    /// Attempt outcomes over the generated samples.
    pub rejections: RejectionStats,
    /// Wall time [s].
    pub elapsed_s: f64,
}

impl GenerateSummary {
    /// Throughput [samples/s].
    pub fn samples_per_s(&self) -> f64 {
        self.samples as f64 / self.elapsed_s.max(1e-9)
    }
}

/// The shard files that machine `k` of `n` owns: every `n`-th, starting at `k` (0-based).
pub fn owned_shards(shard_count: usize, part: Option<(usize, usize)>) -> Vec<usize> {
    match part {
        None => (0..shard_count).collect(),
        Some((k, n)) => (0..shard_count).filter(|j| j % n == k).collect(),
    }
}

/// Generates the dataset (or, with `shard = Some((k, n))`, the shard files `j` with `j % n == k`,
/// 0-based) into `out_dir`, plus `manifest.json`, which is the same for every share. Runs on
/// rayon's current thread pool; the bytes do not depend on its size.
pub fn generate(
    cfg: &DatasetConfig,
    out_dir: impl AsRef<Path>,
    shard: Option<(usize, usize)>,
    progress: bool,
) -> Result<GenerateSummary, DatasetError> {
    let out_dir = out_dir.as_ref();
    if let Some((k, n)) = shard {
        if n == 0 || k >= n {
            return Err(DatasetError::BadShard(format!(
                "--shard {k}/{n}: need 0 ≤ K < N (K is 0-based)"
            )));
        }
    }
    cfg.validate("config")?;
    let started = Instant::now();
    std::fs::create_dir_all(out_dir).map_err(|source| DatasetError::Io {
        path: out_dir.display().to_string(),
        source,
    })?;
    let manifest = Manifest::new(cfg);
    manifest.write(&out_dir.join(shard::MANIFEST))?;

    let generator = Generator::new(cfg);
    let owned = owned_shards(manifest.shards.len(), shard);
    let total: u64 = owned.iter().map(|&j| manifest.shards[j].samples).sum();
    let bar = if progress {
        let bar = indicatif::ProgressBar::new(total);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} samples ({per_sec}, eta {eta})",
            )
            .expect("valid template"),
        );
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut summary = GenerateSummary {
        samples: 0,
        shards: Vec::new(),
        rejections: RejectionStats::default(),
        elapsed_s: 0.0,
    };
    for j in owned {
        let entry = &manifest.shards[j];
        let range = entry.first..entry.first + entry.samples;
        let samples = generate_samples(&generator, range, &|| bar.inc(1))?;
        let data = ShardData::from_samples(&samples, generator.window());
        let mut stats = RejectionStats::default();
        for s in &samples {
            stats.per_class[s.class as usize].add(&s.attempts);
        }
        let path = out_dir.join(&entry.file);
        shard::write_shard(
            &path,
            &data,
            &shard::shard_metadata(cfg, &manifest, j, &stats),
        )?;
        summary.rejections.add(&stats);
        summary.samples += samples.len();
        summary.shards.push(path);
    }
    bar.finish_and_clear();
    summary.elapsed_s = started.elapsed().as_secs_f64();
    Ok(summary)
}
