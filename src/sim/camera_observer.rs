//! The camera observation model (`swarmsign demo --camera`): instead of the dataset's noise on
//! the true pose, each frame is rendered from the true poses ([`crate::camera::render`]: the
//! transmitter's tag on its airframe, motion blur over the exposure, sensor noise, exposure
//! drift, lens distortion) and read back by the receiver's own tag tracker
//! ([`crate::camera::TagTracker`]), so what reaches the decoder is what a camera receiver reports.
//!
//! Per frame at `t`: the exposure spans `t ± exposure/2`; the poses across it are interpolated
//! between the previous frame's true pose and this one's, so the blur lags by half a frame
//! period at most (the sim's truth is only known up to now). A frame is lost outright with the
//! observer's `loss_prob`; a frame without the tag in it gives nothing. Every draw (loss, sensor
//! noise) is keyed by the frame index, as in [`super::observer`].
//!
//! The detector holds C state that cannot move between threads, and the observer runs as a
//! task: the tracker lives on a thread of its own, and each frame is handed to it and waited
//! for, so the demo's lockstep clock still sees one frame finished before the next is taken.

use std::path::{Path, PathBuf};
use std::sync::mpsc;

use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;

use super::observer::{frame_rng, Estimate, ObserverConfig};
use crate::camera::film::FilmSettings;
use crate::camera::sequence::FrameWriter;
use crate::camera::{
    CameraModel, FrameReading, GrayImage, Renderer, Subject, TagBitmap, TagEstimator, TagMount,
    TagPose, TagTracker,
};
use crate::dataset::noise::Observed;
use crate::decoder::PoseSample;

/// What a camera observer films and how.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSettings {
    /// The receiver's camera.
    pub camera: CameraModel,
    /// The transmitter's tag and where it sits.
    pub mount: TagMount,
    /// The transmitter's tag id.
    pub tag_id: u32,
    /// The detector's image decimation.
    pub decimation: f32,
    /// Exposure, blur, noise and gain drift (its `fps` is the observer's rate).
    pub film: FilmSettings,
}

impl Default for CameraSettings {
    /// The default receiver camera (640x480, 60 deg), a 0.2 m tag id 0, the renderer's
    /// defaults.
    fn default() -> Self {
        Self {
            camera: CameraModel::default_receiver(),
            mount: TagMount::default(),
            tag_id: 0,
            decimation: crate::camera::estimate::DEFAULT_DECIMATION,
            film: FilmSettings::default(),
        }
    }
}

/// One frame for the tracker's thread: its capture time and pixels.
type Job = (f64, GrayImage);

/// A receiver's camera and tag tracker.
pub struct CameraObserver {
    cfg: ObserverConfig,
    settings: CameraSettings,
    renderer: Renderer,
    tag: TagBitmap,
    last_truth: Option<Observed>,
    gain_phase: f64,
    jobs: mpsc::Sender<Job>,
    readings: mpsc::Receiver<FrameReading>,
    /// Frames kept for `--record`.
    record: Option<FrameWriter>,
    record_dir: Option<PathBuf>,
}

impl CameraObserver {
    /// A camera observer with `cfg`'s rate, latency, losses and seed (its noise is the camera's
    /// own, not `cfg.noise`); frames are also written to `record` when given.
    pub fn new(
        cfg: ObserverConfig,
        settings: CameraSettings,
        record: Option<&Path>,
    ) -> Result<Self, String> {
        let mut estimator = TagEstimator::new(settings.camera.clone(), settings.mount.size_m, 1)?;
        estimator.set_decimation(settings.decimation)?;
        let tag = TagBitmap::tag36h11(settings.tag_id)?;
        // the estimator is checked here; the thread makes its own (its C state stays there)
        drop(estimator);
        let (jobs, job_rx) = mpsc::channel::<Job>();
        let (reading_tx, readings) = mpsc::channel();
        let (camera, mount, id, decimation) = (
            settings.camera.clone(),
            settings.mount,
            settings.tag_id,
            settings.decimation,
        );
        std::thread::Builder::new()
            .name("camera-tracker".into())
            .spawn(move || {
                let mut estimator =
                    TagEstimator::new(camera, mount.size_m, 1).expect("checked above");
                estimator.set_decimation(decimation).expect("checked above");
                let mut tracker = TagTracker::new(estimator, mount, &[id]);
                for (t, frame) in job_rx {
                    if reading_tx.send(tracker.read(t, Ok(frame))).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| format!("starting the camera's tracker thread: {e}"))?;
        let record_writer = match record {
            Some(dir) => Some(
                FrameWriter::create(dir)
                    .map_err(|e| format!("recording frames to {}: {e}", dir.display()))?,
            ),
            None => None,
        };
        let gain_phase = frame_rng(cfg.seed, u64::MAX).random::<f64>() * std::f64::consts::TAU;
        Ok(Self {
            renderer: Renderer::new(settings.camera.clone(), settings.mount.size_m),
            cfg,
            settings,
            tag,
            last_truth: None,
            gain_phase,
            jobs,
            readings,
            record: record_writer,
            record_dir: record.map(Path::to_path_buf),
        })
    }

    /// The tag poses across the exposure of a frame at `t_s` whose true pose is `truth`.
    fn exposed(&self, t_s: f64, truth: &Observed) -> Vec<TagPose> {
        let period = 1.0 / self.cfg.rate_hz;
        let prev = self.last_truth.as_ref().unwrap_or(truth);
        let q = |o: &Observed| UnitQuaternion::from_rotation_matrix(&o.rot);
        let (q0, q1) = (q(prev), q(truth));
        self.settings
            .film
            .exposure_instants(0.0)
            .map(|dt| {
                // dt is centred on the frame's time: -exposure/2 .. +exposure/2, but the
                // truth is known only up to now, so the exposure ends at the frame's time
                let back = (self.settings.film.exposure_s * 0.5 - dt) / period;
                let f = (1.0 - back).clamp(0.0, 1.0);
                let pos: Vector3<f64> = prev.pos.lerp(&truth.pos, f);
                let rot = q0.try_slerp(&q1, f, 1e-9).unwrap_or(q1);
                let body = PoseSample::new(t_s, pos.into(), [rot.w, rot.i, rot.j, rot.k]);
                self.settings.mount.tag_pose(&body)
            })
            .filter(|p| p.translation.z > 0.0)
            .collect()
    }
}

impl Estimate for CameraObserver {
    fn rate_hz(&self) -> f64 {
        self.cfg.rate_hz
    }

    fn latency_s(&self) -> f64 {
        self.cfg.latency_s
    }

    fn observe(&mut self, frame: u64, t_s: f64, truth: &Observed) -> Option<PoseSample> {
        let mut rng = frame_rng(self.cfg.seed, frame);
        let poses = self.exposed(t_s, truth);
        self.last_truth = Some(*truth);
        let mut render = self.settings.film.render.clone();
        render.gain = self.settings.film.gain_at(t_s, self.gain_phase);
        let subject = Subject {
            tag: &self.tag,
            poses: &poses,
        };
        let image = self
            .renderer
            .render_scene(&[subject], &render, rng.random());
        // the exposure's middle, half of it before now
        let captured_s = t_s - 0.5 * self.settings.film.exposure_s;
        if let Some(w) = &mut self.record {
            if let Err(e) = w.write(captured_s, &image) {
                let dir = self.record_dir.as_deref().unwrap_or(Path::new("?"));
                tracing::warn!(
                    "recording frames to {}: {e}; recording stopped",
                    dir.display()
                );
                self.record = None;
            }
        }
        if rng.random::<f64>() < self.cfg.loss_prob {
            return None;
        }
        self.jobs.send((captured_s, image)).ok()?;
        match self.readings.recv().ok()? {
            FrameReading::Poses(found) => found.into_iter().next().map(|s| s.sample),
            FrameReading::NoTag | FrameReading::Bad(_) => None,
        }
    }
}

impl Drop for CameraObserver {
    fn drop(&mut self) {
        if let Some(w) = self.record.take() {
            if let Err(e) = w.finish() {
                tracing::warn!("finishing the recorded frames: {e}");
            }
        }
    }
}
