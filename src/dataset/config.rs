//! The dataset configuration (`configs/dataset/*.toml`): typed, unknown keys rejected, validated up
//! front so that an impossible config is refused with the key and the reason instead of looping.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::DatasetError;
use crate::traj::feasibility::VehicleLimits;

/// A closed interval `[lo, hi]`, written `[lo, hi]` in TOML. `lo == hi` is allowed (a constant).
pub type Range = [f64; 2];

/// Everything that defines a dataset. With the same config, sample `i` is the same bytes on any
/// machine, thread count and sharding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetConfig {
    /// Size, seed and file layout.
    pub dataset: DatasetSection,
    /// Sampling of the observed pose stream.
    #[serde(default)]
    pub sampling: SamplingSection,
    /// Class distribution.
    #[serde(default)]
    pub classes: ClassesSection,
    /// Kineme draws (the paper's train set table).
    #[serde(default)]
    pub kineme: KinemeSection,
    /// The non-communicative random walk.
    #[serde(default)]
    pub walk: WalkSection,
    /// Orientation along the path.
    #[serde(default)]
    pub orientation: OrientationSection,
    /// Observation noise (monocular RGB pose estimator) and the SNR gate.
    #[serde(default)]
    pub noise: NoiseSection,
    /// Vehicle limits for the feasibility gate; the embedded default quadrotor when absent.
    #[serde(default = "VehicleLimits::default_quad")]
    pub vehicle: VehicleLimits,
}

/// `[dataset]`: how many samples, which seed, how they are stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSection {
    /// Human-readable name, stored in the metadata.
    pub name: String,
    /// Number of samples (windows).
    pub samples: usize,
    /// Master seed; sample `i` draws from ChaCha8 seeded with `seed`, stream `i`.
    pub seed: u64,
    /// Samples per shard file (default 10,000; the last shard may be shorter).
    #[serde(default = "default_shard_size")]
    pub shard_size: usize,
    /// Attempts per sample before generation gives up and reports the rejection statistics
    /// (default 1,000).
    #[serde(default = "default_max_attempts")]
    pub max_attempts: u32,
}

fn default_shard_size() -> usize {
    10_000
}
fn default_max_attempts() -> u32 {
    1_000
}

/// Serde: leave a zero share out, so configs without it serialise (and shard) as before.
fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// The transit keys' defaults, left out when serialising: configs without transits serialise
/// (and their shards keep their bytes) as before the keys existed.
const TRANSIT_HOVER_S: Range = [0.0, 3.0];
const VERTICAL_SHARE: f64 = 0.25;

fn is_default_transit_hover(r: &Range) -> bool {
    *r == TRANSIT_HOVER_S
}

fn is_default_vertical_share(x: &f64) -> bool {
    *x == VERTICAL_SHARE
}

/// `[sampling]`: the observed stream and the window cut from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplingSection {
    /// Pose estimator rate F [Hz] (default 30).
    pub rate_hz: f64,
    /// Window length [s] (default 12; 360 samples at 30 Hz). `rate_hz * window_s` must be an integer.
    pub window_s: f64,
    /// Smallest completeness Φ_r of a kineme window (default 0: at least two kineme samples).
    pub min_completeness: f64,
    /// Share of kineme windows centred on the kineme (default 0.2); the rest have a uniform offset.
    pub centred_share: f64,
    /// Share of kineme windows that end 0.1 to 1.5 s after the kineme (default 0): the windows a
    /// live decoder decides on, since it reports within a second of the kineme's end. Drawn
    /// before `centred_share`; kinemes too long for such a window get a uniform offset.
    #[serde(skip_serializing_if = "is_zero")]
    pub live_share: f64,
    /// Smallest depth z of a true window position [m] (default 0.2): a window that goes closer
    /// to the camera plane, or behind it (a 1 m kineme centred at 0.5 m can), is regenerated.
    pub min_depth_m: f64,
}

impl Default for SamplingSection {
    fn default() -> Self {
        Self {
            rate_hz: 30.0,
            window_s: 12.0,
            min_completeness: 0.0,
            centred_share: 0.2,
            live_share: 0.0,
            min_depth_m: 0.2,
        }
    }
}

impl SamplingSection {
    /// Samples per window (L = F · T_window).
    pub fn window_samples(&self) -> usize {
        (self.rate_hz * self.window_s).round() as usize
    }
}

/// `[classes]`: the class distribution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassesSection {
    /// Relative weight of each class id 0..=9 (default all 1: uniform).
    pub weights: [f64; 10],
}

impl Default for ClassesSection {
    fn default() -> Self {
        Self { weights: [1.0; 10] }
    }
}

/// `[kineme]`: the draws of the paper's table "Train set configuration".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KinemeSection {
    /// Size (largest distance between two points of the path) [m], uniform (default [0.01, 1]).
    pub size_m: Range,
    /// Execution time T_exec [s], uniform (default [3, 12]); rounded to the sample grid.
    pub t_exec_s: Range,
    /// Centre x in the observer frame (right) [m], uniform (default [-5, 5]).
    pub centre_x_m: Range,
    /// Centre y in the observer frame (down) [m], uniform (default [-5, 5]).
    pub centre_y_m: Range,
    /// Centre z in the observer frame (depth) [m], uniform (default [0.5, 6]).
    pub centre_z_m: Range,
    /// Hover before and after the kineme [s] (default 0.5).
    pub hover_s: f64,
    /// When set, each side's hover is drawn uniformly from [hover_s, hover_max_s] (a flight
    /// script hovers seconds between messages; the paper's streams hover 0.5 s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hover_max_s: Option<f64>,
    /// Controller noise: σ of the Gaussian added to each waypoint coordinate before optimisation,
    /// absolute part [m] (default 0).
    pub controller_sigma_m: f64,
    /// Controller noise, part proportional to the kineme size (default 0.02: 2 % of the size).
    pub controller_sigma_rel: f64,
    /// Share of samples whose stream is flown by a simulated autopilot, PX4 v1.16 or ArduPilot
    /// 4.5.7 alike, with the shipped parameters: its lag and its stray from the setpoints, as
    /// measured in SITL (default 0: the stream as planned). The labels stay the plan's.
    #[serde(skip_serializing_if = "is_zero")]
    pub flown_share: f64,
}

impl Default for KinemeSection {
    fn default() -> Self {
        Self {
            size_m: [0.01, 1.0],
            t_exec_s: [3.0, 12.0],
            centre_x_m: [-5.0, 5.0],
            centre_y_m: [-5.0, 5.0],
            centre_z_m: [0.5, 6.0],
            hover_s: 0.5,
            hover_max_s: None,
            controller_sigma_m: 0.0,
            controller_sigma_rel: 0.02,
            flown_share: 0.0,
        }
    }
}

/// `[walk]`: the bounded random walk (non-communicative motion), observer frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WalkSection {
    /// Bounds of the walk's waypoints, x [m] (default [-6, 6]).
    pub bounds_x_m: Range,
    /// Bounds of the walk's waypoints, y [m] (default [-6, 6]).
    pub bounds_y_m: Range,
    /// Bounds of the walk's waypoints, z = depth [m] (default [0.3, 7]).
    pub bounds_z_m: Range,
    /// Length of one step between waypoints [m], uniform (default [0.2, 1.5]).
    pub step_m: Range,
    /// Mean speed over one step [m/s], uniform (default [0.2, 1.2]); sets the segment time.
    pub speed_m_s: Range,
    /// Acceleration budget [m/s²] (default 2): a step of length L takes at least
    /// `sqrt(7.5 L / acc)`, the time at which a rest-to-rest minimum-snap move peaks at `acc`, so
    /// that short fast steps do not make nearly every walk infeasible.
    pub acc_m_s2: f64,
    /// Share of walks flown as a flight script flies them (default 0: the paper's smooth walk
    /// only): straight legs from rest to rest, each followed by a hover, as goto and hover steps
    /// are; the non-communicative motion a live receiver sees between messages.
    #[serde(skip_serializing_if = "is_zero")]
    pub transit_share: f64,
    /// Hover after each transit leg [s], uniform (default [0, 3]).
    #[serde(skip_serializing_if = "is_default_transit_hover")]
    pub transit_hover_s: Range,
    /// Share of transit legs that are vertical (default 0.25): take-offs, landings and altitude
    /// changes, straight up or down in the world (the observer's camera is level).
    #[serde(skip_serializing_if = "is_default_vertical_share")]
    pub vertical_share: f64,
}

impl Default for WalkSection {
    fn default() -> Self {
        Self {
            bounds_x_m: [-6.0, 6.0],
            bounds_y_m: [-6.0, 6.0],
            bounds_z_m: [0.3, 7.0],
            step_m: [0.2, 1.5],
            speed_m_s: [0.2, 1.2],
            acc_m_s2: 2.0,
            transit_share: 0.0,
            transit_hover_s: TRANSIT_HOVER_S,
            vertical_share: VERTICAL_SHARE,
        }
    }
}

/// How the heading is chosen along the path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum YawPolicy {
    /// One yaw per sample, uniform in [-180°, 180°), held constant (kinemes hold yaw).
    RandomConstant,
    /// `yaw_deg` for every sample.
    Fixed,
}

/// `[orientation]`: the yaw policy (roll and pitch follow from differential flatness).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OrientationSection {
    /// Yaw policy (default `random_constant`).
    pub yaw: YawPolicy,
    /// Yaw for `fixed` [deg]; 0 = body x pointing at the camera plane (−z).
    pub yaw_deg: f64,
}

impl Default for OrientationSection {
    fn default() -> Self {
        Self {
            yaw: YawPolicy::RandomConstant,
            yaw_deg: 0.0,
        }
    }
}

/// `[noise]`: a monocular RGB pose estimator. Position noise is Gaussian, white, with
/// σ = a + b · d (d the distance to the camera) along the line of sight (depth) and across it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseSection {
    /// Across the line of sight, σ at zero distance [m] (default 0.002).
    pub lateral_sigma_m: f64,
    /// Across the line of sight, σ growth per metre of distance [m/m] (default 0.004).
    pub lateral_sigma_per_m: f64,
    /// Along the line of sight, σ at zero distance [m] (default 0.005).
    pub depth_sigma_m: f64,
    /// Along the line of sight, σ growth per metre of distance [m/m] (default 0.015).
    pub depth_sigma_per_m: f64,
    /// Orientation noise, σ of each axis-angle component at zero distance [deg] (default 2).
    pub rotation_sigma_deg: f64,
    /// Orientation noise growth per metre [deg/m] (default 0.5).
    pub rotation_sigma_per_m_deg: f64,
    /// Probability that a frame is dropped; the estimator then repeats its last pose (default 0.01).
    pub dropout_prob: f64,
    /// Probability that a frame is an outlier (default 0.002).
    pub outlier_prob: f64,
    /// σ of an outlier's extra position error per metre of distance [m/m] (default 0.05).
    pub outlier_sigma_per_m: f64,
    /// Smallest accepted SNR (default 0.1, the paper's); samples below are regenerated.
    pub snr_min: f64,
}

impl Default for NoiseSection {
    fn default() -> Self {
        Self {
            lateral_sigma_m: 0.002,
            lateral_sigma_per_m: 0.004,
            depth_sigma_m: 0.005,
            depth_sigma_per_m: 0.015,
            rotation_sigma_deg: 2.0,
            rotation_sigma_per_m_deg: 0.5,
            dropout_prob: 0.01,
            outlier_prob: 0.002,
            outlier_sigma_per_m: 0.05,
            snr_min: 0.1,
        }
    }
}

impl NoiseSection {
    /// A perfect estimator: no noise, no dropouts, no outliers (tests and noise-free references).
    pub fn noiseless() -> Self {
        Self {
            lateral_sigma_m: 0.0,
            lateral_sigma_per_m: 0.0,
            depth_sigma_m: 0.0,
            depth_sigma_per_m: 0.0,
            rotation_sigma_deg: 0.0,
            rotation_sigma_per_m_deg: 0.0,
            dropout_prob: 0.0,
            outlier_prob: 0.0,
            ..Self::default()
        }
    }
}

impl DatasetConfig {
    /// Loads and validates a config file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates TOML; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, DatasetError> {
        let config: DatasetConfig = toml::from_str(text).map_err(|e| DatasetError::Parse {
            path: origin.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        config.validate(origin)?;
        Ok(config)
    }

    /// Checks that the config can produce samples; the error names the key and the reason.
    pub fn validate(&self, origin: &str) -> Result<(), DatasetError> {
        let bad = |key: &str, problem: String| {
            Err(DatasetError::Invalid {
                path: origin.to_string(),
                key: key.to_string(),
                problem,
            })
        };
        let d = &self.dataset;
        if d.samples == 0 {
            return bad("dataset.samples", "must be at least 1".into());
        }
        if d.shard_size == 0 {
            return bad("dataset.shard_size", "must be at least 1".into());
        }
        if d.max_attempts == 0 {
            return bad("dataset.max_attempts", "must be at least 1".into());
        }
        let s = &self.sampling;
        if !(s.rate_hz.is_finite() && s.rate_hz > 0.0) {
            return bad(
                "sampling.rate_hz",
                format!("must be positive, got {}", s.rate_hz),
            );
        }
        if !(s.window_s.is_finite() && s.window_s > 0.0) {
            return bad(
                "sampling.window_s",
                format!("must be positive, got {}", s.window_s),
            );
        }
        let l = s.rate_hz * s.window_s;
        if (l - l.round()).abs() > 1e-6 || l.round() < 2.0 {
            return bad(
                "sampling.window_s",
                format!("rate_hz * window_s must be a whole number of samples (≥ 2), got {l}"),
            );
        }
        if !(0.0..=1.0).contains(&s.min_completeness) {
            return bad(
                "sampling.min_completeness",
                format!("must be in [0, 1], got {}", s.min_completeness),
            );
        }
        if !(0.0..=1.0).contains(&s.live_share) {
            return bad(
                "sampling.live_share",
                format!("must be in [0, 1], got {}", s.live_share),
            );
        }
        if !(0.0..=1.0).contains(&s.centred_share) {
            return bad(
                "sampling.centred_share",
                format!("must be in [0, 1], got {}", s.centred_share),
            );
        }
        if !(s.min_depth_m.is_finite()
            && s.min_depth_m >= 0.0
            && s.min_depth_m < self.kineme.centre_z_m[1])
        {
            return bad(
                "sampling.min_depth_m",
                format!(
                    "must be in [0, kineme.centre_z_m upper bound), got {}",
                    s.min_depth_m
                ),
            );
        }
        let w = &self.classes.weights;
        if w.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
            return bad(
                "classes.weights",
                "every weight must be a non-negative number".into(),
            );
        }
        if w.iter().sum::<f64>() <= 0.0 {
            return bad(
                "classes.weights",
                "at least one weight must be positive".into(),
            );
        }
        let k = &self.kineme;
        let range = |key: &str, r: Range, min_lo: f64, open: bool| -> Result<(), DatasetError> {
            if !(r[0].is_finite() && r[1].is_finite()) {
                return bad(
                    key,
                    format!("bounds must be finite, got [{}, {}]", r[0], r[1]),
                );
            }
            if r[0] > r[1] {
                return bad(
                    key,
                    format!(
                        "empty range [{}, {}]: the lower bound exceeds the upper",
                        r[0], r[1]
                    ),
                );
            }
            if (open && r[0] <= min_lo) || (!open && r[0] < min_lo) {
                let rel = if open { ">" } else { "≥" };
                return bad(
                    key,
                    format!("lower bound must be {rel} {min_lo}, got {}", r[0]),
                );
            }
            Ok(())
        };
        let any = f64::NEG_INFINITY;
        range("kineme.size_m", k.size_m, 0.0, true)?;
        range("kineme.t_exec_s", k.t_exec_s, 0.0, true)?;
        range("kineme.centre_x_m", k.centre_x_m, any, false)?;
        range("kineme.centre_y_m", k.centre_y_m, any, false)?;
        range("kineme.centre_z_m", k.centre_z_m, 0.0, true)?;
        if k.t_exec_s[0] * s.rate_hz < 2.0 {
            return bad(
                "kineme.t_exec_s",
                "the shortest kineme must span at least 2 samples".into(),
            );
        }
        if k.t_exec_s[1] > s.window_s + 1e-9 {
            return bad(
                "kineme.t_exec_s",
                format!(
                    "the longest kineme ({} s) does not fit in the window (sampling.window_s = {} s)",
                    k.t_exec_s[1], s.window_s
                ),
            );
        }
        if !(k.hover_s.is_finite() && k.hover_s >= 0.0) {
            return bad("kineme.hover_s", format!("must be ≥ 0, got {}", k.hover_s));
        }
        if let Some(m) = k.hover_max_s {
            if !(m.is_finite() && m >= k.hover_s) {
                return bad(
                    "kineme.hover_max_s",
                    format!("must be ≥ kineme.hover_s ({}), got {m}", k.hover_s),
                );
            }
        }
        for (key, v) in [
            ("kineme.controller_sigma_m", k.controller_sigma_m),
            ("kineme.controller_sigma_rel", k.controller_sigma_rel),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(key, format!("must be ≥ 0, got {v}"));
            }
        }
        if !(0.0..=1.0).contains(&k.flown_share) {
            return bad(
                "kineme.flown_share",
                format!("must be in [0, 1], got {}", k.flown_share),
            );
        }
        let wk = &self.walk;
        range("walk.bounds_x_m", wk.bounds_x_m, any, false)?;
        range("walk.bounds_y_m", wk.bounds_y_m, any, false)?;
        range("walk.bounds_z_m", wk.bounds_z_m, 0.0, true)?;
        range("walk.step_m", wk.step_m, 0.0, true)?;
        range("walk.speed_m_s", wk.speed_m_s, 0.0, true)?;
        if !(wk.acc_m_s2.is_finite() && wk.acc_m_s2 > 0.0) {
            return bad(
                "walk.acc_m_s2",
                format!("must be positive, got {}", wk.acc_m_s2),
            );
        }
        range("walk.transit_hover_s", wk.transit_hover_s, 0.0, false)?;
        for (key, v) in [
            ("walk.transit_share", wk.transit_share),
            ("walk.vertical_share", wk.vertical_share),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(key, format!("must be in [0, 1], got {v}"));
            }
        }
        // Walks start at the kineme's ends, so the kineme centres must lie inside the walk bounds.
        for (key, c, b) in [
            ("walk.bounds_x_m", k.centre_x_m, wk.bounds_x_m),
            ("walk.bounds_y_m", k.centre_y_m, wk.bounds_y_m),
            ("walk.bounds_z_m", k.centre_z_m, wk.bounds_z_m),
        ] {
            if c[0] < b[0] || c[1] > b[1] {
                return bad(
                    key,
                    format!(
                        "must contain the kineme centre range [{}, {}], got [{}, {}]",
                        c[0], c[1], b[0], b[1]
                    ),
                );
            }
        }
        if wk.speed_m_s[1] > self.vehicle.speed_max_m_s {
            return bad(
                "walk.speed_m_s",
                format!(
                    "mean walk speed {} m/s exceeds the vehicle's speed_max_m_s {} m/s: every walk would be rejected",
                    wk.speed_m_s[1], self.vehicle.speed_max_m_s
                ),
            );
        }
        let o = &self.orientation;
        if !o.yaw_deg.is_finite() {
            return bad("orientation.yaw_deg", "must be finite".into());
        }
        let n = &self.noise;
        for (key, v) in [
            ("noise.lateral_sigma_m", n.lateral_sigma_m),
            ("noise.lateral_sigma_per_m", n.lateral_sigma_per_m),
            ("noise.depth_sigma_m", n.depth_sigma_m),
            ("noise.depth_sigma_per_m", n.depth_sigma_per_m),
            ("noise.rotation_sigma_deg", n.rotation_sigma_deg),
            ("noise.rotation_sigma_per_m_deg", n.rotation_sigma_per_m_deg),
            ("noise.outlier_sigma_per_m", n.outlier_sigma_per_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(key, format!("must be ≥ 0, got {v}"));
            }
        }
        for (key, v) in [
            ("noise.dropout_prob", n.dropout_prob),
            ("noise.outlier_prob", n.outlier_prob),
        ] {
            if !(0.0..1.0).contains(&v) {
                return bad(key, format!("must be in [0, 1), got {v}"));
            }
        }
        if !(n.snr_min.is_finite() && n.snr_min >= 0.0) {
            return bad("noise.snr_min", format!("must be ≥ 0, got {}", n.snr_min));
        }
        // The observed kineme is the true one plus noise, so its size is (almost surely) larger:
        // SNR ≤ 1, with equality only without noise.
        if n.snr_min > 1.0 {
            return bad(
                "noise.snr_min",
                format!(
                    "no sample can reach it: SNR = true size / observed size is at most 1, got {}",
                    n.snr_min
                ),
            );
        }
        // Round-trip the vehicle limits through their own validation.
        let text = toml::to_string(&self.vehicle).map_err(|e| DatasetError::Invalid {
            path: origin.to_string(),
            key: "vehicle".into(),
            problem: e.to_string(),
        })?;
        VehicleLimits::from_toml_str(&text, &format!("{origin} [vehicle]")).map_err(|e| {
            DatasetError::Invalid {
                path: origin.to_string(),
                key: "vehicle".into(),
                problem: e.to_string(),
            }
        })?;
        Ok(())
    }

    /// Number of shard files.
    pub fn shard_count(&self) -> usize {
        self.dataset.samples.div_ceil(self.dataset.shard_size)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[dataset]\nname = \"t\"\nsamples = 10\nseed = 1\n";

    fn invalid_key(text: &str) -> String {
        match DatasetConfig::from_toml_str(text, "t.toml") {
            Err(DatasetError::Invalid { key, .. }) => key,
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    #[test]
    fn defaults_are_the_papers_table() {
        let c = DatasetConfig::from_toml_str(MINIMAL, "t.toml").unwrap();
        assert_eq!(c.kineme.size_m, [0.01, 1.0]);
        assert_eq!(c.kineme.t_exec_s, [3.0, 12.0]);
        assert_eq!(c.kineme.centre_z_m, [0.5, 6.0]);
        assert_eq!(c.noise.snr_min, 0.1);
        assert_eq!(c.sampling.window_samples(), 360);
    }

    #[test]
    fn unknown_keys_are_rejected_with_their_name() {
        let err = DatasetConfig::from_toml_str(
            &format!("{MINIMAL}[noise]\nsnr_minimum = 0.2\n"),
            "t.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("snr_minimum") && err.contains("t.toml"),
            "{err}"
        );
    }

    #[test]
    fn impossible_configs_name_the_key() {
        assert_eq!(
            invalid_key(&format!("{MINIMAL}[kineme]\nsize_m = [1.0, 0.5]\n")),
            "kineme.size_m"
        );
        assert_eq!(
            invalid_key(&format!("{MINIMAL}[noise]\nsnr_min = 1.5\n")),
            "noise.snr_min"
        );
        assert_eq!(
            invalid_key(&format!("{MINIMAL}[sampling]\nwindow_s = 10.0\n")),
            "kineme.t_exec_s"
        );
        assert_eq!(
            invalid_key(&format!("{MINIMAL}[kineme]\ncentre_z_m = [-1.0, 2.0]\n")),
            "kineme.centre_z_m"
        );
        assert_eq!(
            invalid_key(&format!(
                "{MINIMAL}[classes]\nweights = [0,0,0,0,0,0,0,0,0,0]\n"
            )),
            "classes.weights"
        );
        assert_eq!(
            invalid_key(&MINIMAL.replace("samples = 10", "samples = 0")),
            "dataset.samples"
        );
    }
}
