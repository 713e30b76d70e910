//! The camera observation model: what a receiver's camera-based pose estimator reports of a
//! transmitter that it watches.
//!
//! Per frame, at the estimator's rate (30 Hz):
//! 1. the true poses of both vehicles (their sims' truth, each offset by where its local NED
//!    origin sits in a shared world frame) give the transmitter's pose relative to the receiver's
//!    camera. The camera looks along the receiver's body x axis (forward, level mount), so the
//!    camera frame is x right, y down, z forward;
//! 2. the dataset's noise model ([`crate::dataset::noise`]) perturbs it, exactly as in training:
//!    depth-dependent anisotropic position noise, orientation noise, outliers, and the tracker's
//!    repeated pose on a failed detection;
//! 3. a frame is lost outright with probability `loss_prob` (nothing is delivered);
//! 4. the estimate is delivered `latency_s` after its capture, stamped with the capture time.
//!
//! The noise and the loss of frame k are drawn from a generator keyed by (seed, k), not from one
//! stream in arrival order: a frame the scheduler skips (a late tick at real-time pace) changes
//! nothing about the frames after it.
//!
//! Times are seconds since a shared `epoch` instant, so that the demo can compare them with the
//! flight's own timing.

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::{Instant, MissedTickBehavior};

use super::SimTruth;
use crate::dataset::config::NoiseSection;
use crate::dataset::noise::{observe_frame, Observed};
use crate::decoder::PoseSample;
use crate::frames::{flu_to_frd, ned_to_camera};

/// Settings of one observer.
#[derive(Debug, Clone, PartialEq)]
pub struct ObserverConfig {
    /// Estimator rate (Hz). Default 30.
    pub rate_hz: f64,
    /// Capture-to-delivery delay (s). Default 0.05.
    pub latency_s: f64,
    /// Probability that a frame is not delivered at all. Default 0.02.
    pub loss_prob: f64,
    /// The estimator's noise (default: the dataset's defaults, those the shipped model saw).
    pub noise: NoiseSection,
    /// Noise seed.
    pub seed: u64,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            rate_hz: 30.0,
            latency_s: 0.05,
            loss_prob: 0.02,
            noise: NoiseSection::default(),
            seed: 1,
        }
    }
}

/// A vehicle's pose in the world frame: its sim truth plus where its local origin sits.
#[derive(Debug, Clone)]
pub struct WorldVehicle {
    /// The sim's truth.
    pub truth: watch::Receiver<SimTruth>,
    /// Its local NED origin in the world frame (NED, m).
    pub origin_m: Vector3<f64>,
}

impl WorldVehicle {
    fn pose(&self) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let t = self.truth.borrow();
        (t.position_m.coords + self.origin_m, t.attitude)
    }
}

/// The true pose of `transmitter` in the camera frame of `receiver` (orientation: its body FLU →
/// camera, the decoder's convention).
pub fn relative_pose(transmitter: &WorldVehicle, receiver: &WorldVehicle) -> Observed {
    let (p_t, q_t) = transmitter.pose();
    let (p_r, q_r) = receiver.pose();
    pose_in_camera(&p_t, &q_t, &p_r, &q_r)
}

/// A transmitter at `p_t` with attitude `q_t` (body FRD to NED) in the camera frame of a
/// receiver at `p_r` with attitude `q_r` (positions NED, m).
fn pose_in_camera(
    p_t: &Vector3<f64>,
    q_t: &UnitQuaternion<f64>,
    p_r: &Vector3<f64>,
    q_r: &UnitQuaternion<f64>,
) -> Observed {
    let r = ned_to_camera(q_r);
    Observed {
        pos: r * (p_t - p_r),
        // the decoder's orientation is body FLU -> camera, as in the dataset
        rot: r * q_t.to_rotation_matrix() * flu_to_frd(),
    }
}

/// A receiver watching a recorded true path ([`super::record::Sample`]s), offline: level at
/// `position`, its camera (body x) turned towards `facing` (NED, m). Frames come at the
/// observer's rate from the path's first sample to its last, the pose between samples
/// interpolated, each through the noise and losses a live observer draws; times are the path's
/// (s on its clock). So a path flown anywhere (a SITL's ground truth, a mocap recording) is read
/// as the demo's receivers read the simulated one.
pub fn observe_recorded(
    path: &[super::record::Sample],
    position: &Vector3<f64>,
    facing: &Vector3<f64>,
    cfg: ObserverConfig,
) -> Vec<PoseSample> {
    let Some(((t0, ..), (t1, ..))) = path.first().zip(path.last()) else {
        return Vec::new();
    };
    let to = facing - position;
    let q_r = UnitQuaternion::from_euler_angles(0.0, 0.0, to.y.atan2(to.x));
    let (t0_s, t1_s) = (*t0 as f64 * 1e-6, *t1 as f64 * 1e-6);
    let period = 1.0 / cfg.rate_hz;
    let mut observer = Observer::new(cfg);
    let mut next = 1;
    let mut out = Vec::new();
    for frame in 0.. {
        let t = t0_s + frame as f64 * period;
        if t > t1_s {
            break;
        }
        while next < path.len() - 1 && (path[next].0 as f64 * 1e-6) < t {
            next += 1;
        }
        let (a, b) = (&path[next.saturating_sub(1)], &path[next]);
        let (ta, tb) = (a.0 as f64 * 1e-6, b.0 as f64 * 1e-6);
        let k = if tb > ta {
            ((t - ta) / (tb - ta)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let p_t = a.1.coords.lerp(&b.1.coords, k);
        let q_t = a.2.slerp(&b.2, k);
        let truth = pose_in_camera(&p_t, &q_t, position, &q_r);
        out.extend(observer.observe(frame, t, &truth));
    }
    out
}

/// One observer's noise state.
#[derive(Debug)]
pub struct Observer {
    cfg: ObserverConfig,
    last: Option<Observed>,
}

/// The random source of frame `frame`: ChaCha keyed by the seed and the frame index, so that
/// every frame's draws are fixed whatever happened to the frames before it.
pub(crate) fn frame_rng(seed: u64, frame: u64) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&frame.to_le_bytes());
    ChaCha8Rng::from_seed(key)
}

impl Observer {
    /// A seeded observer.
    pub fn new(cfg: ObserverConfig) -> Self {
        Self { cfg, last: None }
    }

    /// The estimate of frame `frame` (the k-th frame period of the observer's clock), captured at
    /// `t_s`, of a true relative pose; `None` for a lost frame.
    pub fn observe(&mut self, frame: u64, t_s: f64, truth: &Observed) -> Option<PoseSample> {
        let mut rng = frame_rng(self.cfg.seed, frame);
        let o = observe_frame(&mut rng, &self.cfg.noise, truth, self.last.as_ref());
        self.last = Some(o);
        if rng.random::<f64>() < self.cfg.loss_prob {
            return None;
        }
        let q = UnitQuaternion::from_rotation_matrix(&o.rot);
        Some(PoseSample::new(
            t_s,
            [o.pos.x, o.pos.y, o.pos.z],
            [q.w, q.i, q.j, q.k],
        ))
    }
}

/// What a receiver's pose estimator makes of each frame: the dataset's noise model
/// ([`Observer`]) or a camera that renders the transmitter and reads its tag back
/// ([`super::camera_observer::CameraObserver`]).
pub trait Estimate: Send + 'static {
    /// Frames per second.
    fn rate_hz(&self) -> f64;
    /// Capture-to-delivery delay (s).
    fn latency_s(&self) -> f64;
    /// The estimate of frame `frame`, captured at `t_s`, of a true relative pose; `None` for a
    /// frame lost or without the transmitter.
    fn observe(&mut self, frame: u64, t_s: f64, truth: &Observed) -> Option<PoseSample>;
}

impl Estimate for Observer {
    fn rate_hz(&self) -> f64 {
        self.cfg.rate_hz
    }

    fn latency_s(&self) -> f64 {
        self.cfg.latency_s
    }

    fn observe(&mut self, frame: u64, t_s: f64, truth: &Observed) -> Option<PoseSample> {
        Observer::observe(self, frame, t_s, truth)
    }
}

/// Runs an observer: every frame, `estimator` observes `transmitter` from `receiver`, and
/// `deliver` gets the estimate after the latency. Ends when `deliver` returns false or a sim
/// stops.
pub fn spawn(
    transmitter: WorldVehicle,
    receiver: WorldVehicle,
    mut estimator: impl Estimate,
    epoch: Instant,
    mut deliver: impl FnMut(PoseSample) -> bool + Send + 'static,
) -> JoinHandle<()> {
    tokio::spawn(async move {
        let rate_hz = estimator.rate_hz();
        let period = std::time::Duration::from_secs_f64(1.0 / rate_hz);
        let latency = std::time::Duration::from_secs_f64(estimator.latency_s().max(0.0));
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(MissedTickBehavior::Skip);
        let mut first: Option<Instant> = None;
        // Estimates in flight: (delivery time, sample), in capture order.
        let mut pending: std::collections::VecDeque<(Instant, PoseSample)> = Default::default();
        loop {
            let now = tick.tick().await;
            if transmitter.truth.has_changed().is_err() || receiver.truth.has_changed().is_err() {
                return;
            }
            let truth = relative_pose(&transmitter, &receiver);
            // Skipped ticks keep the grid: the index counts periods, not ticks seen.
            let start = *first.get_or_insert(now);
            let frame = ((now - start).as_secs_f64() * rate_hz).round() as u64;
            if let Some(s) = estimator.observe(frame, (now - epoch).as_secs_f64(), &truth) {
                pending.push_back((now + latency, s));
            }
            while pending.front().is_some_and(|(due, _)| *due <= now) {
                let (_, s) = pending.pop_front().expect("front exists");
                if !deliver(s) {
                    return;
                }
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Rotation3};

    #[test]
    fn a_recorded_path_is_seen_from_the_receivers_camera() {
        // A transmitter 4 m north of the receiver, level, sliding 1 m east in 2 s (10 Hz
        // samples); the receiver faces it, so east is its camera's right (x).
        let path: Vec<crate::sim::record::Sample> = (0..=20)
            .map(|k| {
                let t = k as f64 * 0.1;
                let p = Point3::new(4.0, 0.5 * t, -1.0);
                (1_000_000 + k * 100_000, p, UnitQuaternion::identity())
            })
            .collect();
        let cfg = ObserverConfig {
            loss_prob: 0.0,
            noise: NoiseSection::noiseless(),
            ..ObserverConfig::default()
        };
        let receiver = Vector3::new(0.0, 0.0, -1.0);
        let seen = observe_recorded(&path, &receiver, &Vector3::new(4.0, 0.0, -1.0), cfg);
        assert_eq!(seen.len(), 61, "30 Hz over 2 s, both ends");
        let (first, last) = (&seen[0], &seen[60]);
        assert!((first.t_s - 1.0).abs() < 1e-9 && (last.t_s - 3.0).abs() < 1e-9);
        for (s, east) in [(first, 0.0), (&seen[30], 0.5), (last, 1.0)] {
            let [x, y, z] = s.position_m;
            assert!(
                (x - east).abs() < 1e-9 && y.abs() < 1e-9 && (z - 4.0).abs() < 1e-9,
                "{s:?}"
            );
        }
        // A level transmitter seen from a level camera: its body up (FLU z) is the camera's -y.
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            first.quat_wxyz[0],
            first.quat_wxyz[1],
            first.quat_wxyz[2],
            first.quat_wxyz[3],
        ));
        assert!((q * Vector3::z() - (-Vector3::y())).norm() < 1e-9);
        // Facing east instead, the same transmitter stands to the receiver's left.
        let cfg = ObserverConfig {
            loss_prob: 0.0,
            noise: NoiseSection::noiseless(),
            ..ObserverConfig::default()
        };
        let aside = observe_recorded(&path, &receiver, &Vector3::new(0.0, 4.0, -1.0), cfg);
        assert!(
            (aside[0].position_m[0] + 4.0).abs() < 1e-9,
            "{:?}",
            aside[0]
        );
    }

    #[test]
    fn noise_grows_with_range_and_losses_are_counted() {
        let cfg = ObserverConfig {
            loss_prob: 0.1,
            ..ObserverConfig::default()
        };
        let spread = |depth: f64| {
            let mut o = Observer::new(cfg.clone());
            let truth = Observed {
                pos: Vector3::new(0.0, 0.0, depth),
                rot: Rotation3::identity(),
            };
            let got: Vec<PoseSample> = (0..3000)
                .filter_map(|k| o.observe(k, k as f64 / 30.0, &truth))
                .collect();
            let n = got.len() as f64;
            let var = got
                .iter()
                .map(|s| (s.position_m[2] - depth).powi(2))
                .sum::<f64>()
                / n;
            (n, var.sqrt())
        };
        let (n2, s2) = spread(2.0);
        let (_, s6) = spread(6.0);
        // about 10 % lost
        assert!((2500.0..2900.0).contains(&n2), "{n2}");
        // depth σ = 0.005 + 0.015 d (outliers add a little): ~0.035 m at 2 m, ~0.095 m at 6 m
        assert!((0.025..0.05).contains(&s2), "{s2}");
        assert!((0.08..0.13).contains(&s6), "{s6}");
    }

    #[test]
    fn a_frame_draws_the_same_noise_whatever_frames_came_before() {
        let mut cfg = ObserverConfig {
            loss_prob: 0.2,
            ..ObserverConfig::default()
        };
        // a dropout repeats the previous estimate, which a skipped frame changes: off here
        cfg.noise.dropout_prob = 0.0;
        let truth = Observed {
            pos: Vector3::new(0.3, -0.2, 4.0),
            rot: Rotation3::identity(),
        };
        let run = |skip: &dyn Fn(u64) -> bool| {
            let mut o = Observer::new(cfg.clone());
            (0..200u64)
                .filter(|k| !skip(*k))
                .map(|k| (k, o.observe(k, k as f64 / 30.0, &truth)))
                .collect::<Vec<_>>()
        };
        let all = run(&|_| false);
        let skipping = run(&|k| (50..60).contains(&k) || k % 7 == 3);
        for (k, got) in &skipping {
            assert_eq!(got, &all[*k as usize].1, "frame {k}");
        }
        // and frames differ from each other: the key is the frame, not a constant
        let distinct: std::collections::BTreeSet<String> = all
            .iter()
            .flat_map(|(_, s)| s.map(|s| format!("{:?}", s.position_m)))
            .collect();
        assert!(distinct.len() > 100, "{}", distinct.len());
        // about 20 % lost, the same frames in both runs
        let lost = all.iter().filter(|(_, s)| s.is_none()).count();
        assert!((20..60).contains(&lost), "{lost}");
    }
}
