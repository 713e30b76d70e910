//! The mocap / vision bridge: external poses in, ODOMETRY to the autopilot out, so that its EKF
//! flies on motion capture or VIO instead of GNSS (kinemes of 0.45 to 0.9 m need a few
//! centimetres; a GNSS-grade estimate wanders half a metre).
//!
//! - **In**: UDP JSON lines `{"t", "p", "q"}` ([`pose`]) in a named frame (NED, or ROS ENU/FLU).
//! - **Out**: one ODOMETRY per pose, at the source's rate, in the frames the autopilot fuses
//!   ([`odometry_frame`], learnt from its HEARTBEAT; poses wait until one came): PX4
//!   MAV_FRAME_LOCAL_NED (with LOCAL_FRD, v1.16's EKF2 fuses the vision yaw without aligning it
//!   to north, so there is no global position and Hold refuses arming), ArduPilot
//!   MAV_FRAME_LOCAL_FRD (its receiver takes no other); `child_frame_id` MAV_FRAME_BODY_FRD,
//!   position and attitude, the velocity (the source's, or the slope of its last positions,
//!   [`velocity`]; turned into the body frame, as both firmwares read it with that child frame),
//!   the covariances from [`MocapConfig`],
//!   `estimator_type` VISION (PX4 routes MOCAP to `vehicle_mocap_odometry`, which EKF2 never
//!   reads; ArduPilot ignores the field), and `reset_counter`
//!   raised on every jump (a mocap re-acquiring the body, a VIO relocalising) so the EKF resets
//!   instead of rejecting the new pose as an outlier.
//! - **Time**: `time_usec` is when the pose was taken, on the bridge's own clock (the computer's
//!   monotonic clock, [`timesync::monotonic_ns`], the same in every process). ArduPilot's
//!   jitter correction takes any steady clock. PX4 v1.16 would convert it with the offset it
//!   learns from TIMESYNC answers (`Timesync::sync_stamp`, once 500 have come), but the bridge
//!   does not answer PX4's requests, so PX4 stamps each pose on its arrival
//!   ([`answers_timesync`] says why; EKF2_EV_DELAY takes the source's latency off). A stamp
//!   already on the autopilot's clock got the offset twice: PX4 SITL's poses jumped 22 s into
//!   the future 50 s after connecting, and EKF2 dropped them. Run the bridge on a PX4 MAVLink
//!   instance of its own: another client there that answers TIMESYNC (MAVROS does) makes PX4
//!   read the bridge's stamps on that client's clock. The bridge's own TIMESYNC requests measure
//!   the offset for its status line ([`timesync`]).
//! - **Health**: [`BridgeStatus`] says when the last pose was forwarded; `fly --mocap-udp`
//!   aborts the flight when it is older than [`MocapConfig::stale_after`].

pub mod pose;
pub mod timesync;
pub mod velocity;

use std::net::SocketAddr;
use std::time::Duration;

use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::Instant;

use crate::mav::dialect::{MavEstimatorType, MavFrame, ODOMETRY_DATA};
use crate::mav::link::Link;
use crate::mav::vehicle::companion_heartbeat;
use crate::mav::{Flavour, MavMessage};
use pose::{NedPose, PoseFrame};
use timesync::TimeSync;

/// Bridge settings.
#[derive(Debug, Clone, PartialEq)]
pub struct MocapConfig {
    /// The frame the source writes in.
    pub frame: PoseFrame,
    /// Position 1-sigma reported to the EKF (m).
    pub position_sigma_m: f64,
    /// Attitude 1-sigma reported to the EKF (rad).
    pub attitude_sigma_rad: f64,
    /// Velocity 1-sigma reported to the EKF with a pose that carries one (m/s).
    pub velocity_sigma_m_s: f64,
    /// A step larger than this between two poses counts as a reset (m).
    pub jump_m: f64,
    /// A turn larger than this between two poses counts as a reset (rad).
    pub jump_rad: f64,
    /// The source's own latency: a pose was taken this long before it arrived.
    pub latency: Duration,
    /// A flight flown on the bridge aborts when no pose came for this long.
    pub stale_after: Duration,
}

impl Default for MocapConfig {
    /// A lab mocap: 5 mm, 0.5° and (where it sends velocities) 0.05 m/s 1-sigma, resets on 0.3 m or 20° steps, 5 ms latency, stale
    /// after 0.3 s (a 100 Hz mocap that missed 30 frames has lost the body).
    fn default() -> Self {
        Self {
            frame: PoseFrame::Ned,
            position_sigma_m: 0.005,
            attitude_sigma_rad: 0.5f64.to_radians(),
            velocity_sigma_m_s: 0.05,
            jump_m: 0.3,
            jump_rad: 20f64.to_radians(),
            latency: Duration::from_millis(5),
            stale_after: Duration::from_millis(300),
        }
    }
}

/// What the bridge has done so far.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BridgeStatus {
    /// When the last pose was forwarded.
    pub last_forwarded: Option<Instant>,
    /// Poses forwarded as ODOMETRY.
    pub forwarded: u64,
    /// Lines that were not poses, or came out of order.
    pub rejected: u64,
    /// Poses dropped while waiting for the autopilot's first HEARTBEAT (which says what it
    /// fuses).
    pub waited: u64,
    /// The firmware the ODOMETRY is written for, once its HEARTBEAT came.
    pub firmware: Option<Flavour>,
    /// The position of the last pose forwarded (NED, m): once the autopilot fuses the poses,
    /// its estimate is this (both firmwares reset their position to the first fused pose and
    /// then fuse without a bias, as long as the camera offsets are 0).
    pub last_pose_m: Option<nalgebra::Point3<f64>>,
    /// The reset counter sent (jumps seen, wrapping at 256).
    pub reset_counter: u8,
    /// The autopilot's clock minus ours (ns), once synced.
    pub offset_ns: Option<i64>,
}

/// A running bridge.
pub struct Bridge {
    /// Where it takes poses.
    pub local_addr: SocketAddr,
    /// Its progress and health.
    pub status: watch::Receiver<BridgeStatus>,
    /// The task (abort it to stop the bridge).
    pub task: JoinHandle<()>,
}

/// The earth-fixed frame each firmware fuses an external pose in (see the module docs).
pub fn odometry_frame(firmware: Flavour) -> MavFrame {
    match firmware {
        Flavour::Px4 => MavFrame::MAV_FRAME_LOCAL_NED,
        Flavour::ArduPilot => MavFrame::MAV_FRAME_LOCAL_FRD,
    }
}

/// Whether the bridge answers the autopilot's TIMESYNC requests. Not PX4's: v1.16 stamps a
/// pose on its arrival until 500 answers have come, and after that carries the bridge's stamp
/// with an offset it follows only slowly (a time constant of about 30 s). In SITL its lockstep
/// clock ran a quarter slow for seconds on a loaded machine; the offset went stale, the poses
/// reached EKF2 up to a third of a second ahead, and it dropped those that came after them. On
/// arrival the stamp is never more than the link's delay late, which EKF2_EV_DELAY
/// (firmware_params/px4_mocap.params) takes off. ArduPilot times poses by their own stamps' steady
/// clock whether answered or not; its requests are answered for its logs.
fn answers_timesync(firmware: Option<Flavour>) -> bool {
    firmware == Some(Flavour::ArduPilot)
}

/// The ODOMETRY of a pose taken at `time_usec` on the autopilot's clock, for `firmware`.
pub fn odometry(
    p: &NedPose,
    time_usec: u64,
    reset_counter: u8,
    cfg: &MocapConfig,
    firmware: Flavour,
) -> ODOMETRY_DATA {
    let mut pose_covariance = [0.0f32; 21];
    let (pv, av) = (
        cfg.position_sigma_m.powi(2) as f32,
        cfg.attitude_sigma_rad.powi(2) as f32,
    );
    // the diagonal of the upper-right triangle, row-major: x, y, z, roll, pitch, yaw
    for (i, v) in [(0, pv), (6, pv), (11, pv), (15, av), (18, av), (20, av)] {
        pose_covariance[i] = v;
    }
    // The velocity in the body frame (child_frame_id BODY_FRD: both firmwares read it so), or
    // NaN where the source sent none.
    let mut velocity_covariance = [0.0f32; 21];
    let body_v = p
        .velocity_m_s
        .map(|v| p.attitude.inverse_transform_vector(&v));
    let [vx, vy, vz] = match body_v {
        Some(v) => {
            let vv = cfg.velocity_sigma_m_s.powi(2) as f32;
            for i in [0, 6, 11] {
                velocity_covariance[i] = vv;
            }
            [v.x as f32, v.y as f32, v.z as f32]
        }
        None => {
            velocity_covariance[0] = f32::NAN;
            [f32::NAN; 3]
        }
    };
    let q = p.attitude.quaternion();
    ODOMETRY_DATA {
        time_usec,
        x: p.position_m.x as f32,
        y: p.position_m.y as f32,
        z: p.position_m.z as f32,
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        vx,
        vy,
        vz,
        rollspeed: f32::NAN,
        pitchspeed: f32::NAN,
        yawspeed: f32::NAN,
        pose_covariance,
        velocity_covariance,
        frame_id: odometry_frame(firmware),
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION,
        quality: 100,
    }
}

/// Whether `next` jumped away from `prev` (a reset of the source).
fn jumped(prev: &NedPose, next: &NedPose, cfg: &MocapConfig) -> bool {
    (next.position_m - prev.position_m).norm() > cfg.jump_m
        || prev.attitude.angle_to(&next.attitude) > cfg.jump_rad
}

/// Starts a bridge taking poses on UDP `bind` and sending ODOMETRY (and TIMESYNC, and a
/// companion HEARTBEAT at 1 Hz) on `link`.
pub async fn spawn(link: Link, bind: &str, cfg: MocapConfig) -> std::io::Result<Bridge> {
    let sock = UdpSocket::bind(bind).await?;
    let local_addr = sock.local_addr()?;
    let (status_tx, status) = watch::channel(BridgeStatus::default());
    let task = tokio::spawn(run(link, sock, cfg, status_tx));
    Ok(Bridge {
        local_addr,
        status,
        task,
    })
}

async fn run(link: Link, sock: UdpSocket, cfg: MocapConfig, status: watch::Sender<BridgeStatus>) {
    // The computer's monotonic clock (timesync::monotonic_ns), moved on by tokio's so that a paused
    // runtime (the tests' simulated time) moves it as it moves the simulated autopilot's.
    let (epoch, start_ns) = (Instant::now(), timesync::monotonic_ns());
    let clock_ns = || start_ns + epoch.elapsed().as_nanos() as i64;
    let mut frames = link.subscribe();
    let mut sync = TimeSync::default();
    let mut ticker = tokio::time::interval(Duration::from_secs(1));
    let mut buf = vec![0u8; 4096];
    let mut prev: Option<NedPose> = None;
    let mut slope = velocity::Differentiator::default();
    let mut firmware: Option<Flavour> = None;
    loop {
        tokio::select! {
            biased;
            _ = ticker.tick() => {
                let _ = link.send(companion_heartbeat()).await;
                let req = TimeSync::request(clock_ns(), (0, 0));
                let _ = link.send(MavMessage::TIMESYNC(req)).await;
            }
            r = frames.recv(Duration::from_secs(3600)) => match r {
                Ok(rx) => match &rx.frame.msg {
                    MavMessage::TIMESYNC(m) => {
                        let answer = sync.handle(m, clock_ns());
                        if let Some(answer) = answer.filter(|_| answers_timesync(firmware)) {
                            let _ = link.send(MavMessage::TIMESYNC(answer)).await;
                        }
                        status.send_modify(|s| s.offset_ns = sync.offset_ns(clock_ns()));
                    }
                    MavMessage::HEARTBEAT(h) if firmware.is_none() => {
                        firmware = Flavour::from_autopilot(h.autopilot);
                        status.send_modify(|s| s.firmware = firmware);
                    }
                    _ => {}
                },
                Err(crate::mav::link::LinkError::Closed) => break,
                Err(_) => {}
            },
            r = sock.recv_from(&mut buf) => {
                let Ok((n, _)) = r else { continue };
                let arrived_ns = clock_ns();
                let text = String::from_utf8_lossy(&buf[..n]);
                for line in text.lines().filter(|l| !l.trim().is_empty()) {
                    let pose = match pose::parse_line(line) {
                        Ok(raw) => cfg.frame.to_ned(&raw),
                        Err(why) => {
                            tracing::debug!("mocap: {why}");
                            status.send_modify(|s| s.rejected += 1);
                            continue;
                        }
                    };
                    if prev.is_some_and(|p| pose.t_s <= p.t_s) {
                        status.send_modify(|s| s.rejected += 1);
                        continue;
                    }
                    let Some(firmware) = firmware else {
                        status.send_modify(|s| s.waited += 1);
                        continue;
                    };
                    let time_ns = arrived_ns - cfg.latency.as_nanos() as i64;
                    let mut resets = status.borrow().reset_counter;
                    if prev.is_some_and(|p| jumped(&p, &pose, &cfg)) {
                        resets = resets.wrapping_add(1);
                        slope.reset();
                    }
                    let derived = slope.push(pose.t_s, pose.position_m);
                    let pose = NedPose {
                        velocity_m_s: pose.velocity_m_s.or(derived),
                        ..pose
                    };
                    let msg = odometry(&pose, (time_ns.max(0) / 1000) as u64, resets, &cfg, firmware);
                    if link.send(MavMessage::ODOMETRY(msg)).await.is_err() {
                        return;
                    }
                    prev = Some(pose);
                    status.send_modify(|s| {
                        s.last_pose_m = Some(pose.position_m);
                        s.forwarded += 1;
                        s.reset_counter = resets;
                        s.last_forwarded = Some(Instant::now());
                    });
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion};

    fn pose(t: f64, x: f64, yaw_deg: f64) -> NedPose {
        NedPose {
            t_s: t,
            position_m: Point3::new(x, 0.0, -1.0),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians()),
            velocity_m_s: None,
        }
    }

    #[test]
    fn odometry_carries_the_pose_the_frames_and_the_covariance() {
        let cfg = MocapConfig::default();
        let m = odometry(&pose(1.0, 0.5, 90.0), 123_456, 3, &cfg, Flavour::ArduPilot);
        assert_eq!((m.x, m.y, m.z), (0.5, 0.0, -1.0));
        assert!((m.q[0] - 0.5f32.sqrt()).abs() < 1e-6 && (m.q[3] - 0.5f32.sqrt()).abs() < 1e-6);
        assert_eq!(m.frame_id, MavFrame::MAV_FRAME_LOCAL_FRD);
        assert_eq!(m.child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
        // what each firmware fuses: PX4 VISION in LOCAL_NED (MOCAP goes nowhere in EKF2)
        assert_eq!(
            m.estimator_type,
            MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION
        );
        let px4 = odometry(&pose(1.0, 0.5, 90.0), 123_456, 3, &cfg, Flavour::Px4);
        assert_eq!(px4.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!((m.time_usec, m.reset_counter), (123_456, 3));
        assert!((m.pose_covariance[0] - 2.5e-5).abs() < 1e-9);
        assert_eq!(m.pose_covariance[1], 0.0);
        assert!(m.vx.is_nan() && m.velocity_covariance[0].is_nan());
        // a velocity north, seen from a body facing east: to its left
        let moving = NedPose {
            velocity_m_s: Some(nalgebra::Vector3::new(0.4, 0.0, 0.1)),
            ..pose(1.0, 0.5, 90.0)
        };
        let m = odometry(&moving, 1, 0, &cfg, Flavour::Px4);
        assert!(
            (m.vx.abs() + (m.vy + 0.4).abs() + (m.vz - 0.1).abs()) < 1e-6,
            "{m:?}"
        );
        assert!((m.velocity_covariance[0] - 0.0025).abs() < 1e-9);
        assert!((m.velocity_covariance[11] - 0.0025).abs() < 1e-9);
        assert_eq!(m.velocity_covariance[1], 0.0);
    }

    #[test]
    fn steps_and_turns_beyond_the_thresholds_are_resets() {
        let cfg = MocapConfig::default();
        assert!(!jumped(&pose(0.0, 0.0, 0.0), &pose(0.01, 0.02, 1.0), &cfg));
        assert!(jumped(&pose(0.0, 0.0, 0.0), &pose(0.01, 0.5, 0.0), &cfg));
        assert!(jumped(&pose(0.0, 0.0, 0.0), &pose(0.01, 0.0, 30.0), &cfg));
    }
}
