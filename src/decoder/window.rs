//! From a timestamped pose stream to model windows.
//!
//! A receiver's pose estimator delivers poses at an irregular rate, with gaps (target lost),
//! duplicates, samples out of order, and NaN. The model wants 360 poses on a 30 Hz grid. Steps:
//!
//! 1. **Clean**: drop samples whose time, position or orientation is not finite, or whose
//!    quaternion has (near) zero norm; quaternions are normalised.
//! 2. **Order**: sort by time (stable). **Duplicates**: samples less than `duplicate_tol_s`
//!    (default 1 ms) apart count as one; the one received last (later in the input) wins, as the
//!    newest estimate of that instant.
//! 3. **Resample** on the grid `t_k = t_first + k / rate` up to the last sample: position by
//!    linear interpolation, orientation by slerp (shortest arc) between the two samples that
//!    bracket `t_k`.
//! 4. **Gap policy** ([`GapPolicy`]): where the bracketing samples are more than `max_gap_s`
//!    (default 0.5 s) apart, the grid points between them are *invalid*: nothing is invented over
//!    a real loss of track. A window is decoded only if all its grid points are valid, so after a
//!    gap decoding resumes once a full window of valid data has arrived. Short holes (up to
//!    `max_gap_s`) are bridged by the interpolation.
//! 5. **Slide**: a window of `window` grid points every `stride_s` (default 0.5 s), starting at
//!    the first grid point; windows with invalid points are skipped.
//!
//! Features per pose (DESIGN.md): position (3, observer frame, m), then R6D = the first two
//! columns of the rotation matrix, column-major `[r00, r10, r20, r01, r11, r21]`.
//!
//! Pose files ([`read_pose_file`]): CSV with columns `t,x,y,z,qw,qx,qy,qz` (a header line is
//! optional; `nan` is accepted) or JSON lines `{"t":..,"p":[x,y,z],"q":[w,x,y,z]}` (`null` for a
//! missing number). The format is chosen by the extension (`.csv`; `.jsonl`, `.ndjson`, `.json`)
//! or else by the first non-blank character.

use std::path::Path;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::Deserialize;

/// One observed pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    /// Time (s), any origin.
    pub t_s: f64,
    /// Position in the observer frame (x right, y down, z forward; m).
    pub position_m: [f64; 3],
    /// Orientation body → observer as a quaternion `[w, x, y, z]` (need not be normalised).
    pub quat_wxyz: [f64; 4],
}

impl PoseSample {
    /// A sample.
    pub fn new(t_s: f64, position_m: [f64; 3], quat_wxyz: [f64; 4]) -> Self {
        Self {
            t_s,
            position_m,
            quat_wxyz,
        }
    }
}

/// Why a pose file could not be read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReadError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A line is malformed.
    #[error("{path}:{line}: {problem}")]
    Parse {
        /// The file.
        path: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        problem: String,
    },
}

/// How gaps and duplicates are treated.
#[derive(Debug, Clone, PartialEq)]
pub struct GapPolicy {
    /// Largest hole between two samples that interpolation bridges (s). Default 0.5.
    pub max_gap_s: f64,
    /// Samples closer than this count as duplicates; the later one received wins (s). Default 0.001.
    pub duplicate_tol_s: f64,
}

impl Default for GapPolicy {
    fn default() -> Self {
        Self {
            max_gap_s: 0.5,
            duplicate_tol_s: 1e-3,
        }
    }
}

/// Sliding-window settings.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowConfig {
    /// Time between two decoded windows (s). Default 0.5.
    pub stride_s: f64,
    /// Gap and duplicate policy.
    pub gaps: GapPolicy,
}

impl Default for WindowConfig {
    fn default() -> Self {
        Self {
            stride_s: 0.5,
            gaps: GapPolicy::default(),
        }
    }
}

impl WindowConfig {
    /// The stride in grid samples (at least 1).
    pub fn stride_samples(&self, rate_hz: f64) -> usize {
        ((self.stride_s * rate_hz).round() as usize).max(1)
    }
}

/// What cleaning and resampling did.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct StreamStats {
    /// Samples given.
    pub input: usize,
    /// Dropped: non-finite time, position or orientation, or a zero quaternion.
    pub dropped_invalid: usize,
    /// Dropped as duplicates of a later-received sample.
    pub dropped_duplicate: usize,
    /// Samples that arrived earlier than one already received (reordered).
    pub out_of_order: usize,
    /// Holes longer than the gap policy's `max_gap_s`.
    pub gaps: usize,
    /// Grid points made.
    pub grid_points: usize,
    /// Grid points inside gaps (invalid).
    pub invalid_points: usize,
}

/// A resampled stream on a regular grid.
#[derive(Debug, Clone)]
pub struct Grid {
    /// Time of grid point 0 (s).
    pub t0_s: f64,
    /// Rate (Hz).
    pub rate_hz: f64,
    /// Features per grid point (9 each).
    pub features: Vec<[f32; 9]>,
    /// Validity per grid point.
    pub valid: Vec<bool>,
    /// What was done.
    pub stats: StreamStats,
}

impl Grid {
    /// Number of grid points.
    pub fn len(&self) -> usize {
        self.valid.len()
    }

    /// Whether there are no grid points.
    pub fn is_empty(&self) -> bool {
        self.valid.is_empty()
    }

    /// Time of grid point `k` (s).
    pub fn time(&self, k: usize) -> f64 {
        self.t0_s + k as f64 / self.rate_hz
    }

    /// Start indices of the windows to decode: every `stride` points, all points valid.
    pub fn window_starts(&self, window: usize, stride: usize) -> Vec<usize> {
        if self.len() < window {
            return Vec::new();
        }
        // prefix count of invalid points
        let mut bad = vec![0usize; self.len() + 1];
        for (k, v) in self.valid.iter().enumerate() {
            bad[k + 1] = bad[k] + usize::from(!v);
        }
        (0..=self.len() - window)
            .step_by(stride.max(1))
            .filter(|&s| bad[s + window] == bad[s])
            .collect()
    }

    /// Appends the features of the window starting at `start` to `out` (`window × 9` floats).
    pub fn window_features(&self, start: usize, window: usize, out: &mut Vec<f32>) {
        for f in &self.features[start..start + window] {
            out.extend_from_slice(f);
        }
    }
}

/// The 9 features of a pose: position then R6D `[r00, r10, r20, r01, r11, r21]`.
pub fn pose_features(position_m: &Vector3<f64>, q: &UnitQuaternion<f64>) -> [f32; 9] {
    let r = q.to_rotation_matrix();
    let m = r.matrix();
    [
        position_m.x as f32,
        position_m.y as f32,
        position_m.z as f32,
        m[(0, 0)] as f32,
        m[(1, 0)] as f32,
        m[(2, 0)] as f32,
        m[(0, 1)] as f32,
        m[(1, 1)] as f32,
        m[(2, 1)] as f32,
    ]
}

/// Cleans, orders and resamples a stream onto the `rate_hz` grid (see the module docs).
pub fn resample(samples: &[PoseSample], rate_hz: f64, policy: &GapPolicy) -> Grid {
    let mut stats = StreamStats {
        input: samples.len(),
        ..Default::default()
    };
    // 1. clean (keep the input index for the duplicate rule)
    let mut clean: Vec<(usize, f64, Vector3<f64>, UnitQuaternion<f64>)> =
        Vec::with_capacity(samples.len());
    let mut latest = f64::NEG_INFINITY;
    for (i, s) in samples.iter().enumerate() {
        let q = Quaternion::new(
            s.quat_wxyz[0],
            s.quat_wxyz[1],
            s.quat_wxyz[2],
            s.quat_wxyz[3],
        );
        let finite = s.t_s.is_finite()
            && s.position_m.iter().all(|v| v.is_finite())
            && s.quat_wxyz.iter().all(|v| v.is_finite());
        if !finite || q.norm() < 1e-9 {
            stats.dropped_invalid += 1;
            continue;
        }
        if s.t_s < latest {
            stats.out_of_order += 1;
        }
        latest = latest.max(s.t_s);
        clean.push((
            i,
            s.t_s,
            Vector3::from(s.position_m),
            UnitQuaternion::from_quaternion(q),
        ));
    }
    // 2. order, then duplicates: within a run of samples closer than the tolerance, keep the one
    // received last.
    clean.sort_by(|a, b| a.1.total_cmp(&b.1));
    let mut pts: Vec<(usize, f64, Vector3<f64>, UnitQuaternion<f64>)> = Vec::new();
    for s in clean {
        match pts.last_mut() {
            Some(last) if s.1 - last.1 < policy.duplicate_tol_s => {
                stats.dropped_duplicate += 1;
                if s.0 > last.0 {
                    *last = s;
                }
            }
            _ => pts.push(s),
        }
    }
    let empty = Grid {
        t0_s: pts.first().map_or(0.0, |p| p.1),
        rate_hz,
        features: Vec::new(),
        valid: Vec::new(),
        stats: stats.clone(),
    };
    if pts.len() < 2 {
        let mut g = empty;
        if let Some(p) = pts.first() {
            g.features.push(pose_features(&p.2, &p.3));
            g.valid.push(true);
            g.stats.grid_points = 1;
        }
        return g;
    }
    stats.gaps = pts
        .windows(2)
        .filter(|w| w[1].1 - w[0].1 > policy.max_gap_s)
        .count();
    // 3. resample
    let t0 = pts[0].1;
    let t_end = pts[pts.len() - 1].1;
    let n = ((t_end - t0) * rate_hz + 1e-9).floor() as usize + 1;
    let mut features = Vec::with_capacity(n);
    let mut valid = Vec::with_capacity(n);
    let mut j = 0usize; // pts[j].t <= t < pts[j+1].t
    for k in 0..n {
        let t = t0 + k as f64 / rate_hz;
        while j + 2 < pts.len() && pts[j + 1].1 <= t {
            j += 1;
        }
        let (a, b) = (&pts[j], &pts[j + 1]);
        let dt = b.1 - a.1;
        let u = ((t - a.1) / dt).clamp(0.0, 1.0);
        let p = a.2 + (b.2 - a.2) * u;
        let q =
            a.3.try_slerp(&b.3, u, 1e-9)
                .unwrap_or(if u < 0.5 { a.3 } else { b.3 });
        features.push(pose_features(&p, &q));
        // 4. gap policy: exact hits on a sample are always valid
        let on_sample = (t - a.1).abs() < 1e-9 || (t - b.1).abs() < 1e-9;
        valid.push(dt <= policy.max_gap_s || on_sample);
    }
    stats.grid_points = n;
    stats.invalid_points = valid.iter().filter(|v| !**v).count();
    Grid {
        t0_s: t0,
        rate_hz,
        features,
        valid,
        stats,
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonPose {
    /// The neighbour (transmitter) the pose is of, where a stream carries several.
    #[serde(default)]
    id: u32,
    t: Option<f64>,
    p: [Option<f64>; 3],
    q: [Option<f64>; 4],
}

/// The text format of a pose file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseFormat {
    /// `t,x,y,z,qw,qx,qy,qz`.
    Csv,
    /// `{"t":..,"p":[x,y,z],"q":[w,x,y,z]}` per line.
    JsonLines,
}

impl PoseFormat {
    /// By the extension (`.csv`; `.jsonl`, `.ndjson`, `.json`), else by the first non-blank
    /// character of the text.
    pub fn detect(path: &Path, text: &str) -> Self {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        match ext.as_str() {
            "csv" => PoseFormat::Csv,
            "jsonl" | "ndjson" | "json" => PoseFormat::JsonLines,
            _ if text.trim_start().starts_with('{') => PoseFormat::JsonLines,
            _ => PoseFormat::Csv,
        }
    }
}

/// Reads a pose file (CSV or JSON lines, see the module docs).
pub fn read_pose_file(path: &Path) -> Result<Vec<PoseSample>, ReadError> {
    let text = std::fs::read_to_string(path).map_err(|source| ReadError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let name = path.display().to_string();
    match PoseFormat::detect(path, &text) {
        PoseFormat::JsonLines => parse_json_lines(&text, &name),
        PoseFormat::Csv => parse_csv(&text, &name),
    }
}

/// CSV header of a pose file.
const CSV_HEADER: [&str; 8] = ["t", "x", "y", "z", "qw", "qx", "qy", "qz"];

/// One CSV line: `Ok(None)` for a blank line, a `#` comment or the header (accepted only as the
/// first line, `first`), else a sample or what is wrong with the line.
pub fn parse_csv_line(line: &str, first: bool) -> Result<Option<PoseSample>, String> {
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return Ok(None);
    }
    let cells: Vec<&str> = line.split(',').map(str::trim).collect();
    if first && cells.first().is_some_and(|c| c.eq_ignore_ascii_case("t")) {
        let ok = cells.len() == 8
            && cells
                .iter()
                .zip(CSV_HEADER)
                .all(|(c, w)| c.eq_ignore_ascii_case(w));
        return if ok {
            Ok(None)
        } else {
            Err(format!("header must be {}", CSV_HEADER.join(",")))
        };
    }
    if cells.len() != 8 {
        return Err(format!(
            "expected 8 columns t,x,y,z,qw,qx,qy,qz, got {}",
            cells.len()
        ));
    }
    let mut v = [0f64; 8];
    for (k, c) in cells.iter().enumerate() {
        v[k] = c
            .parse::<f64>()
            .map_err(|_| format!("column {}: `{c}` is not a number", k + 1))?;
    }
    Ok(Some(PoseSample::new(
        v[0],
        [v[1], v[2], v[3]],
        [v[4], v[5], v[6], v[7]],
    )))
}

/// One JSON line `{"t":..,"p":[x,y,z],"q":[w,x,y,z]}` (`null` reads as NaN), with the
/// neighbour it is of (`"id"`, 0 when absent): `Ok(None)` for a blank line.
pub fn parse_json_line(line: &str) -> Result<Option<(u32, PoseSample)>, String> {
    let line = line.trim();
    if line.is_empty() {
        return Ok(None);
    }
    let j: JsonPose = serde_json::from_str(line).map_err(|e| e.to_string())?;
    let f = |x: Option<f64>| x.unwrap_or(f64::NAN);
    Ok(Some((
        j.id,
        PoseSample::new(f(j.t), j.p.map(f), j.q.map(f)),
    )))
}

/// Parses a whole text with a line parser; the first bad line is the error.
fn parse_lines(
    text: &str,
    name: &str,
    mut parse: impl FnMut(&str, bool) -> Result<Option<PoseSample>, String>,
) -> Result<Vec<PoseSample>, ReadError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        match parse(line, out.is_empty()) {
            Ok(Some(s)) => out.push(s),
            Ok(None) => {}
            Err(problem) => {
                return Err(ReadError::Parse {
                    path: name.to_string(),
                    line: i + 1,
                    problem,
                })
            }
        }
    }
    Ok(out)
}

/// Parses CSV `t,x,y,z,qw,qx,qy,qz` (optional header; `#` comments; `nan` allowed).
pub fn parse_csv(text: &str, name: &str) -> Result<Vec<PoseSample>, ReadError> {
    parse_lines(text, name, parse_csv_line)
}

/// Parses JSON lines `{"t":..,"p":[x,y,z],"q":[w,x,y,z]}` (`null` reads as NaN).
pub fn parse_json_lines(text: &str, name: &str) -> Result<Vec<PoseSample>, ReadError> {
    // one stream is one transmitter: a file of several is refused, not mixed into one
    let mut id = None;
    parse_lines(text, name, |line, _| {
        let Some((n, s)) = parse_json_line(line)? else {
            return Ok(None);
        };
        match *id.get_or_insert(n) {
            first if first != n => Err(format!(
                "poses of neighbours {first} and {n}: decode one neighbour's poses at a time"
            )),
            _ => Ok(Some(s)),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ident() -> [f64; 4] {
        [1.0, 0.0, 0.0, 0.0]
    }

    #[test]
    fn regular_stream_is_reproduced() {
        let s: Vec<PoseSample> = (0..100)
            .map(|k| PoseSample::new(k as f64 / 30.0, [k as f64, 0.0, 3.0], ident()))
            .collect();
        let g = resample(&s, 30.0, &GapPolicy::default());
        assert_eq!(g.len(), 100);
        assert!(g.valid.iter().all(|v| *v));
        for (k, f) in g.features.iter().enumerate() {
            assert!((f[0] - k as f32).abs() < 1e-4);
            assert_eq!(&f[3..], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        }
    }

    #[test]
    fn r6d_is_the_first_two_columns() {
        // 90° about z: x -> y, y -> -x
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let f = pose_features(&Vector3::zeros(), &q);
        let want = [0.0, 1.0, 0.0, -1.0, 0.0, 0.0];
        for (a, b) in f[3..].iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{f:?}");
        }
    }
}
