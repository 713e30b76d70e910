//! The receiver's own motion, taken out of what its camera sees.
//!
//! A hovering receiver is not still. Its controller tilts it a degree or two to hold it, and it
//! strays centimetres from its setpoint (PX4 v1.16 SIH: 0.04-0.11 m per axis, docs/sitl/). The
//! camera turns and moves with it: at 4 m each degree of tilt moves the transmitter 7 cm in the
//! image, slowly, in the band the kinemes occupy, and the decoder reads it as part of the
//! kineme (mostly as a larger size level). The receiver's own autopilot knows its attitude, and
//! its position as well as its estimator does, so each pose the camera gives is turned into NED
//! with the receiver's attitude at the capture, less the receiver's displacement, and given to
//! the decoder in a *reference* camera frame: the mount on a level body at a held heading and
//! position. The reference follows the receiver only when it really moves (its heading
//! [`REANCHOR_YAW_DEG`] or its position [`REANCHOR_M`] away), not while it wobbles.
//!
//! In the 50-message demo on PX4's straying vehicles (seed 11), the receivers read 14.7 % of the
//! messages exactly with the camera's raw view, and 60.7 % with their truth taken out exactly
//! (an oracle: level camera, receiver at its setpoint).

use std::collections::VecDeque;
use std::time::Duration;

use nalgebra::{Quaternion, Rotation3, UnitQuaternion, Vector3};
use tokio::sync::watch;
use tokio::time::Instant;

use super::attitude::CameraMount;
use crate::decoder::PoseSample;
use crate::mav::telemetry::{Stamped, VehicleState};

/// What of the receiver's own motion is taken out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EgoMotion {
    /// Nothing: the decoder sees the camera's view as it is.
    Off,
    /// The attitude only: for a receiver whose position estimate wanders more than the receiver
    /// (poor GNSS).
    Attitude,
    /// Attitude and position.
    #[default]
    Full,
}

impl std::str::FromStr for EgoMotion {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "off" => Ok(EgoMotion::Off),
            "attitude" => Ok(EgoMotion::Attitude),
            "full" => Ok(EgoMotion::Full),
            _ => Err(format!("{s:?}: expected off, attitude or full")),
        }
    }
}

/// A heading this far from the reference's (deg) makes a new reference: the receiver turned.
pub const REANCHOR_YAW_DEG: f64 = 10.0;
/// A position this far from the reference's (m) makes a new reference: the receiver moved.
pub const REANCHOR_M: f64 = 1.0;
/// The receiver's telemetry is used up to this long (s) before or after it came: a pose
/// captured further from every report of the receiver's attitude or position is skipped.
pub const MAX_GAP_S: f64 = 0.25;
/// Telemetry kept for the look-up at capture time (s).
const HISTORY_S: f64 = 2.0;

/// The frame the decoder is given: camera → NED and the camera's place (NED, m).
#[derive(Debug, Clone, Copy)]
struct Reference {
    yaw: f64,
    position: Vector3<f64>,
    camera_to_ned: Rotation3<f64>,
}

/// Takes the receiver's motion out of each pose, from the receiver's own telemetry.
#[derive(Debug)]
pub struct Stabiliser {
    state: watch::Receiver<VehicleState>,
    mount: CameraMount,
    mode: EgoMotion,
    latency: Duration,
    attitudes: VecDeque<(Instant, UnitQuaternion<f64>)>,
    positions: VecDeque<(Instant, Vector3<f64>)>,
    reference: Option<Reference>,
}

impl Stabiliser {
    /// A stabiliser reading the receiver's `state`, its camera mounted as `mount`, whose poses
    /// reach the listener `latency_s` after their capture. `None` for [`EgoMotion::Off`].
    pub fn new(
        state: watch::Receiver<VehicleState>,
        mount: CameraMount,
        mode: EgoMotion,
        latency_s: f64,
    ) -> Option<Self> {
        (mode != EgoMotion::Off).then(|| Self {
            state,
            mount,
            mode,
            latency: Duration::from_secs_f64(latency_s.max(0.0)),
            attitudes: VecDeque::new(),
            positions: VecDeque::new(),
            reference: None,
        })
    }

    /// Keeps the newest telemetry; called at every event, so that the look-up at a capture
    /// time finds the reports around it.
    pub fn observe_telemetry(&mut self) {
        let s = self.state.borrow();
        keep(&mut self.attitudes, s.attitude.as_ref(), |a| a.q);
        if self.mode == EgoMotion::Full {
            keep(&mut self.positions, s.position.as_ref(), |p| {
                p.position_m.coords
            });
        }
    }

    /// `sample`, arrived `now`, in the reference frame; why not, when the receiver's own
    /// attitude or position at its capture is not known.
    pub fn stabilise(&mut self, sample: &PoseSample, now: Instant) -> Result<PoseSample, String> {
        let captured = now.checked_sub(self.latency).unwrap_or(now);
        let q = at(&self.attitudes, captured, |a, b, k| a.slerp(b, k))
            .ok_or_else(|| self.missing("attitude", &self.attitudes, captured))?;
        let position = match self.mode {
            EgoMotion::Full => at(&self.positions, captured, |a, b, k| a.lerp(b, k))
                .ok_or_else(|| self.missing("position", &self.positions, captured))?,
            _ => Vector3::zeros(),
        };
        let camera_to_ned = self.mount.camera_to_ned(&q);
        let r = self.reference_for(yaw_of(&q), position);
        let p = Vector3::from(sample.position_m);
        let world = camera_to_ned * p + position;
        let p_ref = r.camera_to_ned.inverse() * (world - r.position);
        let [w, x, y, z] = sample.quat_wxyz;
        let body = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let q_ref =
            UnitQuaternion::from_rotation_matrix(&(r.camera_to_ned.inverse() * camera_to_ned))
                * body;
        Ok(PoseSample::new(
            sample.t_s,
            [p_ref.x, p_ref.y, p_ref.z],
            [q_ref.w, q_ref.i, q_ref.j, q_ref.k],
        ))
    }

    /// The reference camera → NED: the frame the decoded normals are in.
    pub fn camera_to_ned(&self) -> Option<Rotation3<f64>> {
        self.reference.map(|r| r.camera_to_ned)
    }

    fn reference_for(&mut self, yaw: f64, position: Vector3<f64>) -> Reference {
        let turned = |r: &Reference| {
            let d = (yaw - r.yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            d.abs() > REANCHOR_YAW_DEG.to_radians()
        };
        let moved = |r: &Reference| (position - r.position).norm() > REANCHOR_M;
        match self.reference {
            Some(r) if !turned(&r) && !moved(&r) => r,
            _ => {
                let level = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
                let r = Reference {
                    yaw,
                    position,
                    camera_to_ned: self.mount.camera_to_ned(&level),
                };
                if self.reference.is_some() {
                    tracing::info!(
                        "the receiver moved: a new reference frame at heading {:.0} deg",
                        yaw.to_degrees()
                    );
                }
                self.reference = Some(r);
                r
            }
        }
    }

    fn missing<T>(&self, what: &str, h: &VecDeque<(Instant, T)>, captured: Instant) -> String {
        match h.back() {
            None => format!("the receiver's own {what} has not come from its autopilot"),
            Some((t, _)) => format!(
                "the receiver's own {what} is {:.2} s from the pose's capture (at most {MAX_GAP_S} s)",
                signed_gap_s(*t, captured).abs()
            ),
        }
    }
}

/// Appends the report `r` (if new) to `h` and drops what is older than [`HISTORY_S`].
fn keep<R, T>(h: &mut VecDeque<(Instant, T)>, r: Option<&Stamped<R>>, value: impl Fn(&R) -> T) {
    let Some(r) = r else { return };
    if h.back().is_some_and(|(t, _)| *t >= r.at) {
        return;
    }
    h.push_back((r.at, value(&r.value)));
    while h
        .front()
        .is_some_and(|(t, _)| signed_gap_s(*t, r.at) > HISTORY_S)
    {
        h.pop_front();
    }
}

/// `b - a` in seconds, either sign.
fn signed_gap_s(a: Instant, b: Instant) -> f64 {
    if b >= a {
        (b - a).as_secs_f64()
    } else {
        -(a - b).as_secs_f64()
    }
}

/// The value at `t`, interpolated between the reports around it, or the nearest report within
/// [`MAX_GAP_S`] of it.
fn at<T: Copy>(
    h: &VecDeque<(Instant, T)>,
    t: Instant,
    mix: impl Fn(&T, &T, f64) -> T,
) -> Option<T> {
    let after = h.iter().position(|(ti, _)| *ti > t);
    let (a, b) = match after {
        Some(0) => (None, h.front()),
        Some(i) => (h.get(i - 1), h.get(i)),
        None => (h.back(), None),
    };
    match (a, b) {
        (Some((ta, va)), Some((tb, vb))) => {
            let k = signed_gap_s(*ta, t) / signed_gap_s(*ta, *tb);
            Some(mix(va, vb, k))
        }
        (Some((ti, v)), None) | (None, Some((ti, v))) => {
            (signed_gap_s(*ti, t).abs() <= MAX_GAP_S).then_some(*v)
        }
        (None, None) => None,
    }
}

fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().2
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::{flu_to_frd, ned_to_camera};
    use crate::mav::dialect::MavType;
    use crate::mav::telemetry::{Attitude, AutopilotInfo, PositionNed};
    use crate::mav::Flavour;
    use nalgebra::Point3;

    fn telemetry() -> (watch::Sender<VehicleState>, watch::Receiver<VehicleState>) {
        watch::channel(VehicleState::new(AutopilotInfo {
            flavour: Flavour::Px4,
            vehicle_type: MavType::MAV_TYPE_QUADROTOR,
            system_id: 1,
            component_id: 1,
        }))
    }

    /// What the receiver's camera sees of a transmitter at `tx` (NED) when the receiver is at
    /// `rx` with attitude `q`; the transmitter's body level, facing north.
    fn seen(tx: Vector3<f64>, rx: Vector3<f64>, q: &UnitQuaternion<f64>) -> PoseSample {
        let r = ned_to_camera(q);
        let p = r * (tx - rx);
        let rot = UnitQuaternion::from_rotation_matrix(&(r * flu_to_frd()));
        PoseSample::new(0.0, [p.x, p.y, p.z], [rot.w, rot.i, rot.j, rot.k])
    }

    fn report(
        state: &watch::Sender<VehicleState>,
        at: Instant,
        rx: Vector3<f64>,
        q: UnitQuaternion<f64>,
    ) {
        state.send_modify(|s| {
            s.attitude = Some(Stamped {
                value: Attitude {
                    q,
                    rates_rad_s: Vector3::zeros(),
                },
                at,
                time_boot_ms: None,
            });
            s.position = Some(Stamped {
                value: PositionNed {
                    position_m: Point3::from(rx),
                    velocity_m_s: Vector3::zeros(),
                },
                at,
                time_boot_ms: None,
            });
        });
    }

    /// The receiver's stray, as a function of time: tilt up to 3 deg and 0.1 m of wander,
    /// heading 90 deg (east) wobbling 2 deg.
    fn wobble(t: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let rx = Vector3::new(
            0.1 * (0.7 * t).sin(),
            0.08 * (1.1 * t).cos(),
            -2.0 + 0.05 * t.sin(),
        );
        let q = UnitQuaternion::from_euler_angles(
            3f64.to_radians() * (1.3 * t).sin(),
            -2.5f64.to_radians() * (0.9 * t).cos(),
            90f64.to_radians() + 2f64.to_radians() * (0.5 * t).sin(),
        );
        (rx, q)
    }

    #[tokio::test(start_paused = true)]
    async fn a_wobbling_receiver_sees_a_still_transmitter_still() {
        let (tx_state, rx_state) = telemetry();
        let latency = 0.05;
        let mut s = Stabiliser::new(rx_state, CameraMount::default(), EgoMotion::Full, latency)
            .expect("on");
        let transmitter = Vector3::new(0.3, 4.0, -2.2); // 4 m east, ahead of the camera
        let t0 = Instant::now();
        let (mut raw, mut fixed) = (Vec::new(), Vec::new());
        for k in 0..300 {
            let t = k as f64 / 30.0;
            let (rx, q) = wobble(t);
            report(&tx_state, t0 + Duration::from_secs_f64(t), rx, q);
            s.observe_telemetry();
            let sample = seen(transmitter, rx, &q);
            // the pose arrives after the camera's latency; the receiver has moved on meanwhile
            tokio::time::sleep_until(t0 + Duration::from_secs_f64(t + latency)).await;
            let (rx_now, q_now) = wobble(t + latency);
            report(&tx_state, Instant::now(), rx_now, q_now);
            s.observe_telemetry();
            raw.push(Vector3::from(sample.position_m));
            fixed.push(Vector3::from(
                s.stabilise(&sample, Instant::now()).unwrap().position_m,
            ));
        }
        let spread = |v: &[Vector3<f64>]| {
            let mean = v.iter().sum::<Vector3<f64>>() / v.len() as f64;
            v.iter().map(|p| (p - mean).norm()).fold(0.0, f64::max)
        };
        // tilt and wander move the raw view by decimetres; the reference frame holds it still
        // but for the interpolation between 30 Hz reports
        assert!(spread(&raw) > 0.2, "raw spread {:.3} m", spread(&raw));
        assert!(
            spread(&fixed) < 0.01,
            "stabilised spread {:.4} m",
            spread(&fixed)
        );
        // the reference is level, at the heading the receiver had first: ahead is east
        let r = s.camera_to_ned().unwrap();
        let ahead = r * Vector3::z();
        assert!(
            (ahead - Vector3::y()).norm() < 0.04,
            "camera z in NED: {ahead:?}"
        );
        assert!((r * Vector3::y()).z > 0.999, "camera y is down");
    }

    #[tokio::test(start_paused = true)]
    async fn attitude_only_leaves_the_receivers_displacement_in() {
        let (tx_state, rx_state) = telemetry();
        let mut s =
            Stabiliser::new(rx_state, CameraMount::default(), EgoMotion::Attitude, 0.0).unwrap();
        let q = UnitQuaternion::from_euler_angles(0.05, 0.0, 0.0);
        let transmitter = Vector3::new(4.0, 0.0, -2.0);
        let mut seen_x = Vec::new();
        for dy in [0.0, 0.1] {
            let rx = Vector3::new(0.0, dy, -2.0);
            report(&tx_state, Instant::now(), rx, q);
            s.observe_telemetry();
            let out = s
                .stabilise(&seen(transmitter, rx, &q), Instant::now())
                .unwrap();
            seen_x.push(out.position_m[0]);
            tokio::time::sleep(Duration::from_millis(30)).await;
        }
        // the receiver moved 0.1 m east (camera right): the transmitter seems 0.1 m left
        assert!((seen_x[1] - seen_x[0] + 0.1).abs() < 1e-6, "{seen_x:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn a_pose_without_the_receivers_attitude_at_its_capture_is_refused() {
        let (tx_state, rx_state) = telemetry();
        let mut s =
            Stabiliser::new(rx_state, CameraMount::default(), EgoMotion::Full, 0.05).unwrap();
        let sample = PoseSample::new(0.0, [0.0, 0.0, 4.0], [1.0, 0.0, 0.0, 0.0]);
        s.observe_telemetry();
        let why = s.stabilise(&sample, Instant::now()).unwrap_err();
        assert!(why.contains("has not come"), "{why}");
        report(
            &tx_state,
            Instant::now(),
            Vector3::zeros(),
            UnitQuaternion::identity(),
        );
        s.observe_telemetry();
        tokio::time::sleep(Duration::from_secs(1)).await;
        let why = s.stabilise(&sample, Instant::now()).unwrap_err();
        assert!(why.contains("attitude is 0.95 s"), "{why}");
    }

    #[tokio::test(start_paused = true)]
    async fn the_reference_follows_a_receiver_that_turns() {
        let (tx_state, rx_state) = telemetry();
        let mut s =
            Stabiliser::new(rx_state, CameraMount::default(), EgoMotion::Full, 0.0).unwrap();
        let sample = PoseSample::new(0.0, [0.0, 0.0, 4.0], [1.0, 0.0, 0.0, 0.0]);
        for yaw_deg in [0.0, 5.0, 30.0] {
            let q = UnitQuaternion::from_euler_angles(0.0, 0.0, f64::to_radians(yaw_deg));
            report(&tx_state, Instant::now(), Vector3::zeros(), q);
            s.observe_telemetry();
            s.stabilise(&sample, Instant::now()).unwrap();
            tokio::time::sleep(Duration::from_millis(30)).await;
        }
        // 5 deg is wobble, 30 deg a turn: the reference now looks 30 deg east of north
        let ahead = s.camera_to_ned().unwrap() * Vector3::z();
        assert!(
            (ahead.y.atan2(ahead.x).to_degrees() - 30.0).abs() < 1e-6,
            "{ahead:?}"
        );
    }

    #[test]
    fn modes_parse_by_name() {
        assert_eq!("full".parse::<EgoMotion>(), Ok(EgoMotion::Full));
        assert_eq!("attitude".parse::<EgoMotion>(), Ok(EgoMotion::Attitude));
        assert_eq!("off".parse::<EgoMotion>(), Ok(EgoMotion::Off));
        assert!("on".parse::<EgoMotion>().is_err());
    }
}
