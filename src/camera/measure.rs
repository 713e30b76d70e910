//! The tag pose estimator, measured on rendered frames: detection rate and pose error by
//! range, the frames per second it reads, and its noise fitted as the dataset's `[noise]` model
//! (σ = a + b·d, across and along the line of sight, and in rotation), so that a decoder can be
//! trained on the noise of the estimator it will see.
//!
//! Each frame puts the tag at the range asked for, at a random place in the field of view
//! (inside 80 % of it), turned up to `max_yaw_deg` about the vertical and 10 deg about the other
//! axes (a transmitter flying a kineme seen from a receiver behind it), moving at up to
//! `speed_max_m_s` during the exposure.

use std::time::Instant;

use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::estimate::TagEstimator;
use super::film::FilmSettings;
use super::intrinsics::CameraModel;
use super::render::Renderer;
use super::tag::{TagBitmap, TagPose};

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasureConfig {
    /// Ranges (m): the tag centre's distance from the camera.
    pub ranges_m: Vec<f64>,
    /// Frames rendered at each range.
    pub frames_per_range: usize,
    /// Largest turn of the tag away from facing the camera, about the vertical (deg).
    pub max_yaw_deg: f64,
    /// Largest speed of the tag during an exposure (m/s).
    pub speed_max_m_s: f64,
    /// The tag's size (m).
    pub tag_size_m: f64,
    /// Exposure, blur, noise, gain.
    pub film: FilmSettings,
    /// The detector's image decimation.
    pub decimation: f32,
    /// The detector that finds the corners.
    pub detector: super::estimate::Detector,
    /// Seconds of the tracked sequence filmed at each range (0: none).
    pub track_s: f64,
    /// Frames pass through JPEG at this quality before detection, as an MJPEG camera sends
    /// them (their decoding counted in the frames per second); `None`: uncompressed.
    pub jpeg_quality: Option<u8>,
    /// Seed of the poses and the sensor noise.
    pub seed: u64,
}

impl Default for MeasureConfig {
    /// Issue 28's target: 2 to 6 m, a 0.2 m tag, 30 frames/s at 8 ms exposure.
    fn default() -> Self {
        Self {
            ranges_m: vec![2.0, 3.0, 4.0, 5.0, 6.0],
            frames_per_range: 200,
            max_yaw_deg: 40.0,
            speed_max_m_s: 1.0,
            tag_size_m: 0.2,
            film: FilmSettings::default(),
            decimation: super::estimate::DEFAULT_DECIMATION,
            detector: super::estimate::Detector::default(),
            track_s: 5.0,
            jpeg_quality: None,
            seed: 1,
        }
    }
}

/// The figures at one range.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RangeRow {
    /// Range (m).
    pub range_m: f64,
    /// Frames rendered.
    pub frames: usize,
    /// Frames where the tag was found with its right id.
    pub detected: usize,
    /// Frames where a tag of another id was reported (a misread).
    pub wrong_id: usize,
    /// Position error (m), median and 95th percentile.
    pub position_err_m: [f64; 2],
    /// Angle between the true and the estimated tag normal (deg), median and 95th percentile.
    pub normal_err_deg: [f64; 2],
    /// RMS error across the line of sight, per axis (m).
    pub lateral_rms_m: f64,
    /// RMS error along the line of sight (m).
    pub depth_rms_m: f64,
    /// RMS rotation error (deg).
    pub rotation_rms_deg: f64,
}

impl RangeRow {
    /// Share of frames detected (%).
    pub fn detected_pct(&self) -> f64 {
        100.0 * self.detected as f64 / self.frames.max(1) as f64
    }
}

/// A tracked sequence at one range.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrackRow {
    /// Range (m).
    pub range_m: f64,
    /// Frames filmed.
    pub frames: usize,
    /// Frames the tracker reported a pose for.
    pub tracked: usize,
    /// Frames per second of the tracker (one thread, rendering not counted).
    pub frames_per_s: f64,
}

/// A whole measurement.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Measurement {
    /// One row per range, frames drawn independently.
    pub rows: Vec<RangeRow>,
    /// Frames per second of a whole-frame search and pose (one thread, rendering not counted).
    pub frames_per_s: f64,
    /// One row per range: a transmitter filmed for `track_s` as it flies a 0.6 m circle, read
    /// by the tracker (which searches near the last corners first).
    pub tracking: Vec<TrackRow>,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

/// A random tag pose at `range` inside the camera's view, and its velocity.
fn draw_pose(
    rng: &mut ChaCha8Rng,
    camera: &CameraModel,
    range: f64,
    cfg: &MeasureConfig,
) -> (TagPose, Vector3<f64>) {
    let half_u = 0.8 * (f64::from(camera.width) / 2.0) / camera.fx;
    let half_v = 0.8 * (f64::from(camera.height) / 2.0) / camera.fy;
    let dir = Vector3::new(
        rng.random_range(-half_u..half_u),
        rng.random_range(-half_v..half_v),
        1.0,
    )
    .normalize();
    let small = 10f64.to_radians();
    let turn = Rotation3::from_euler_angles(
        rng.random_range(-small..small),
        rng.random_range(-cfg.max_yaw_deg..=cfg.max_yaw_deg)
            .to_radians(),
        rng.random_range(-small..small),
    );
    let heading = Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    );
    let speed = rng.random_range(0.0..=cfg.speed_max_m_s);
    let velocity = if heading.norm() > 1e-9 {
        heading.normalize() * speed
    } else {
        Vector3::zeros()
    };
    (
        TagPose {
            rotation: turn,
            translation: dir * range,
        },
        velocity,
    )
}

/// Measures the estimator on `camera` (see the module docs); `progress` is called per frame.
pub fn measure(
    camera: &CameraModel,
    cfg: &MeasureConfig,
    mut progress: impl FnMut(),
) -> Result<Measurement, String> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut estimator = TagEstimator::new(camera.clone(), cfg.tag_size_m, 1)?;
    estimator.set_decimation(cfg.decimation)?;
    estimator.use_detector(cfg.detector)?;
    let renderer = Renderer::new(camera.clone(), cfg.tag_size_m);
    let mut detect_s = 0.0;
    let mut frames = 0usize;
    let mut rows = Vec::new();
    for &range in &cfg.ranges_m {
        let (mut pos, mut normal, mut lateral, mut depth, mut rot) =
            (vec![], vec![], vec![], vec![], vec![]);
        let mut wrong_id = 0;
        for _ in 0..cfg.frames_per_range {
            let id = rng.random_range(0..super::tag::TAG36H11_IDS);
            let tag = TagBitmap::tag36h11(id)?;
            let (truth, velocity) = draw_pose(&mut rng, camera, range, cfg);
            let poses: Vec<TagPose> = cfg
                .film
                .exposure_instants(0.0)
                .map(|dt| TagPose {
                    translation: truth.translation + velocity * dt,
                    ..truth
                })
                .collect();
            let mut settings = cfg.film.render.clone();
            let [lo, hi] = cfg.film.gain_range;
            settings.gain = rng.random_range(lo..=hi);
            let frame = renderer.render(&tag, &poses, &settings, rng.random());
            let sent = as_sent(frame, cfg.jpeg_quality)?;
            let t0 = Instant::now();
            let frame = sent.received()?;
            let found = estimator.detect(&frame).map_err(|e| e.to_string())?;
            detect_s += t0.elapsed().as_secs_f64();
            frames += 1;
            progress();
            wrong_id += found.iter().filter(|d| d.id != id).count();
            let Some(d) = found.iter().find(|d| d.id == id) else {
                continue;
            };
            let err = d.pose.translation - truth.translation;
            let los = truth.translation.normalize();
            let along = err.dot(&los);
            pos.push(err.norm());
            depth.push(along);
            lateral.push(((err - los * along).norm_squared() / 2.0).sqrt());
            let n_true = truth.rotation * Vector3::z();
            let n_est = d.pose.rotation * Vector3::z();
            normal.push(n_true.angle(&n_est).to_degrees());
            rot.push(
                (d.pose.rotation.inverse() * truth.rotation)
                    .angle()
                    .to_degrees(),
            );
        }
        let detected = pos.len();
        pos.sort_by(f64::total_cmp);
        normal.sort_by(f64::total_cmp);
        rows.push(RangeRow {
            range_m: range,
            frames: cfg.frames_per_range,
            detected,
            wrong_id,
            position_err_m: [quantile(&pos, 0.5), quantile(&pos, 0.95)],
            normal_err_deg: [quantile(&normal, 0.5), quantile(&normal, 0.95)],
            lateral_rms_m: rms(&lateral),
            depth_rms_m: rms(&depth),
            rotation_rms_deg: rms(&rot),
        });
    }
    let tracking = cfg
        .ranges_m
        .iter()
        .filter(|_| cfg.track_s > 0.0)
        .map(|&r| track(camera, cfg, r, &mut progress))
        .collect::<Result<_, _>>()?;
    Ok(Measurement {
        rows,
        frames_per_s: frames as f64 / detect_s.max(1e-9),
        tracking,
    })
}

/// A transmitter `range` ahead, nose away, flying a 0.6 m circle across the view in 4 s while
/// yawing 20 deg: filmed and tracked.
fn track(
    camera: &CameraModel,
    cfg: &MeasureConfig,
    range: f64,
    progress: &mut impl FnMut(),
) -> Result<TrackRow, String> {
    use super::film::{film, Filmed};
    use super::tag::TagMount;
    use super::track::{FrameReading, TagTracker};
    use crate::decoder::PoseSample;
    let away = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
        0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0,
    ));
    let stream: Vec<PoseSample> = (0..=(cfg.track_s * 100.0) as usize)
        .map(|k| {
            let t = k as f64 / 100.0;
            let a = t * std::f64::consts::TAU / 4.0;
            let yaw = Rotation3::from_axis_angle(&Vector3::y_axis(), 20f64.to_radians() * a.sin());
            let q = nalgebra::UnitQuaternion::from_rotation_matrix(&(yaw * away));
            PoseSample::new(
                t,
                [0.3 * a.cos(), 0.3 * a.sin(), range],
                [q.w, q.i, q.j, q.k],
            )
        })
        .collect();
    let mount = TagMount {
        size_m: cfg.tag_size_m,
        ..TagMount::default()
    };
    let renderer = Renderer::new(camera.clone(), cfg.tag_size_m);
    let tag = TagBitmap::tag36h11(1)?;
    let mut estimator = TagEstimator::new(camera.clone(), cfg.tag_size_m, 1)?;
    estimator.set_decimation(cfg.decimation)?;
    estimator.use_detector(cfg.detector)?;
    let mut tracker = TagTracker::new(estimator, mount, &[1]);
    let (mut frames, mut tracked, mut spent) = (0, 0, 0.0);
    film(
        &[Filmed {
            tag: &tag,
            stream: &stream,
        }],
        &renderer,
        &mount,
        &cfg.film,
        cfg.seed ^ range.to_bits(),
        |t, frame| {
            let sent = as_sent(frame, cfg.jpeg_quality).map_err(std::io::Error::other)?;
            let t0 = Instant::now();
            let reading = tracker.read(t, sent.received());
            spent += t0.elapsed().as_secs_f64();
            frames += 1;
            tracked += usize::from(matches!(reading, FrameReading::Poses(_)));
            progress();
            Ok(())
        },
    )
    .map_err(|e| e.to_string())?;
    Ok(TrackRow {
        range_m: range,
        frames,
        tracked,
        frames_per_s: frames as f64 / spent.max(1e-9),
    })
}

/// A frame as the camera sends it: raw, or compressed to JPEG.
enum Sent {
    Raw(super::GrayImage),
    Jpeg(Vec<u8>),
}

fn as_sent(frame: super::GrayImage, jpeg_quality: Option<u8>) -> Result<Sent, String> {
    Ok(match jpeg_quality {
        None => Sent::Raw(frame),
        Some(q) => Sent::Jpeg(super::jpeg::encode_grey(&frame, q)?),
    })
}

impl Sent {
    /// The frame the receiver reads (decoded where the camera compressed it).
    fn received(self) -> Result<super::GrayImage, String> {
        match self {
            Sent::Raw(frame) => Ok(frame),
            Sent::Jpeg(bytes) => super::jpeg::decode_grey(&bytes),
        }
    }
}

/// Least-squares `a + b·x` through the points, with `a` and `b` kept non-negative.
fn fit_affine(points: &[(f64, f64)]) -> (f64, f64) {
    let n = points.len() as f64;
    if points.len() < 2 {
        return (points.first().map_or(0.0, |p| p.1), 0.0);
    }
    let (mx, my) = (
        points.iter().map(|p| p.0).sum::<f64>() / n,
        points.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let b = if sxx > 0.0 { (sxy / sxx).max(0.0) } else { 0.0 };
    let a = my - b * mx;
    if a >= 0.0 {
        (a, b)
    } else {
        // through the origin instead
        let b0 = points.iter().map(|p| p.0 * p.1).sum::<f64>()
            / points.iter().map(|p| p.0 * p.0).sum::<f64>();
        (0.0, b0.max(0.0))
    }
}

impl Measurement {
    /// The measured noise as the dataset's `[noise]` keys (a TOML fragment to paste into a
    /// dataset config): σ = a + b·d fitted to each range's RMS, from the rows with detections.
    /// Dropouts are the frames not detected, over all ranges.
    pub fn noise_toml(&self) -> String {
        let seen: Vec<&RangeRow> = self.rows.iter().filter(|r| r.detected > 0).collect();
        let fit = |f: &dyn Fn(&RangeRow) -> f64| {
            fit_affine(&seen.iter().map(|r| (r.range_m, f(r))).collect::<Vec<_>>())
        };
        let (la, lb) = fit(&|r| r.lateral_rms_m);
        let (da, db) = fit(&|r| r.depth_rms_m);
        let (ra, rb) = fit(&|r| r.rotation_rms_deg);
        let frames: usize = self.rows.iter().map(|r| r.frames).sum();
        let detected: usize = self.rows.iter().map(|r| r.detected).sum();
        format!(
            "# The tag pose estimator's noise, measured on rendered frames (swarmsign camera measure):\n\
             # sigma = a + b * d, fitted to the RMS error at {} ranges.\n\
             lateral_sigma_m = {la:.5}\nlateral_sigma_per_m = {lb:.5}\n\
             depth_sigma_m = {da:.5}\ndepth_sigma_per_m = {db:.5}\n\
             rotation_sigma_deg = {ra:.3}\nrotation_sigma_per_m_deg = {rb:.3}\n\
             dropout_prob = {:.4}\n",
            seen.len(),
            1.0 - detected as f64 / frames.max(1) as f64
        )
    }

    /// A Markdown table of the tracked sequences.
    pub fn tracking_table(&self) -> String {
        let mut s = String::from("| range (m) | frames | tracked (%) | frames/s (1 thread) |\n| ---: | ---: | ---: | ---: |\n");
        for r in &self.tracking {
            s += &format!(
                "| {:.1} | {} | {:.1} | {:.0} |\n",
                r.range_m,
                r.frames,
                100.0 * r.tracked as f64 / r.frames.max(1) as f64,
                r.frames_per_s
            );
        }
        s
    }

    /// A Markdown table of the rows.
    pub fn table(&self) -> String {
        let mut s = String::from(
            "| range (m) | frames | detected (%) | wrong id | position err median / p95 (m) | normal err median / p95 (deg) | lateral / depth RMS (m) | rotation RMS (deg) |\n\
             | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n",
        );
        for r in &self.rows {
            s += &format!(
                "| {:.1} | {} | {:.1} | {} | {:.4} / {:.4} | {:.2} / {:.2} | {:.4} / {:.4} | {:.2} |\n",
                r.range_m,
                r.frames,
                r.detected_pct(),
                r.wrong_id,
                r.position_err_m[0],
                r.position_err_m[1],
                r.normal_err_deg[0],
                r.normal_err_deg[1],
                r.lateral_rms_m,
                r.depth_rms_m,
                r.rotation_rms_deg
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_measurement_finds_tags_and_fits_growing_noise() {
        let cfg = MeasureConfig {
            ranges_m: vec![2.0, 5.0],
            frames_per_range: 6,
            ..Default::default()
        };
        let mut n = 0;
        let m = measure(
            &CameraModel::default_receiver(),
            &MeasureConfig {
                track_s: 1.0,
                ..cfg
            },
            || n += 1,
        )
        .unwrap();
        assert_eq!(
            n,
            12 + 2 * 31,
            "independent frames, then 1 s tracked at each range"
        );
        assert!(
            m.tracking.iter().all(|r| r.tracked >= 30),
            "{:?}",
            m.tracking
        );
        assert_eq!(m.tracking_table().lines().count(), 4);
        assert_eq!(m.rows.len(), 2);
        for r in &m.rows {
            assert!(r.detected >= 5, "{r:?}");
            assert_eq!(r.wrong_id, 0);
            assert!(r.position_err_m[0] < 0.02 * r.range_m, "{r:?}");
        }
        assert!(
            m.rows[1].depth_rms_m > m.rows[0].depth_rms_m,
            "farther is noisier: {:?}",
            m.rows
        );
        let toml_text = format!("[noise]\n{}", m.noise_toml());
        let parsed: toml::Table = toml::from_str(&toml_text).unwrap();
        assert!(parsed["noise"]["depth_sigma_per_m"].as_float().unwrap() > 0.0);
        assert!(m.table().lines().count() == 4);
    }

    /// The same frames through JPEG: a camera's quality costs little, a ruinous one costs the
    /// tag at range (so the compression is really in the path).
    #[test]
    fn jpeg_frames_cost_what_their_quality_says() {
        let at = |jpeg_quality| {
            let cfg = MeasureConfig {
                ranges_m: vec![5.0],
                frames_per_range: 8,
                track_s: 0.5,
                jpeg_quality,
                ..Default::default()
            };
            measure(&CameraModel::default_receiver(), &cfg, || {}).unwrap()
        };
        let (raw, good, ruined) = (at(None), at(Some(90)), at(Some(2)));
        assert!(
            good.rows[0].detected + 1 >= raw.rows[0].detected,
            "{good:?}"
        );
        assert!(good.rows[0].position_err_m[0] < 0.1, "{good:?}");
        assert!(good.tracking[0].tracked >= 14, "{good:?}");
        assert!(
            ruined.rows[0].detected < good.rows[0].detected
                || ruined.rows[0].position_err_m[0] > 2.0 * good.rows[0].position_err_m[0],
            "quality 2 should cost the tag at 5 m: {ruined:?}"
        );
    }

    #[test]
    fn affine_fit_recovers_a_line_and_stays_non_negative() {
        let (a, b) = fit_affine(&[(2.0, 0.011), (4.0, 0.019), (6.0, 0.027)]);
        assert!((a - 0.003).abs() < 1e-9 && (b - 0.004).abs() < 1e-9);
        let (a, b) = fit_affine(&[(2.0, 0.01), (6.0, 0.001)]);
        assert!(a >= 0.0 && b == 0.0);
    }
}
