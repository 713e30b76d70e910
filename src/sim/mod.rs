//! A simulated PX4 or ArduPilot autopilot that speaks MAVLink over UDP, for flights, faults and
//! tests without hardware.
//!
//! ```no_run
//! # async fn demo() -> Result<(), Box<dyn std::error::Error>> {
//! use swarmsign::mav::{link::LinkConfig, vehicle::{Vehicle, VehicleConfig}, Flavour};
//! use swarmsign::sim::{self, SimConfig};
//! let sim = sim::spawn(SimConfig::new(Flavour::Px4)).await?; // udpin on 127.0.0.1, ephemeral port
//! let v = Vehicle::connect(VehicleConfig::new(LinkConfig::new(sim.companion_address()))).await?;
//! v.arm().await?;
//! sim.pilot_set_mode(swarmsign::mav::FlightMode::Position).await; // a "pilot" takes over
//! println!("{:?}", sim.truth().borrow().position_m); // the true state, for assertions
//! # Ok(()) }
//! ```
//!
//! # What it models
//! - HEARTBEAT at 1 Hz with the firmware's custom_mode encoding (the adapters in `mav::px4` and
//!   `mav::ardupilot`, so PX4 OFFBOARD is main mode 6 in bits 16-23 and ArduCopter GUIDED is 4),
//!   `MAV_TYPE_QUADROTOR`, armed flag in base_mode.
//! - COMMAND_LONG with COMMAND_ACK: arm/disarm with pre-arm checks (battery, mode, the deny-arm
//!   fault; disarm refused in the air unless forced), DO_SET_MODE (PX4 OFFBOARD refused unless the
//!   newest setpoint is younger than COM_OF_LOSS_T, PX4's offboard check, so one setpoint is
//!   enough; GUIDED and ArduCopter BRAKE refused until the EKF origin is set when configured so),
//!   NAV_TAKEOFF (PX4: MIS_TAKEOFF_ALT or param7 AMSL, then AUTO.LOITER; ArduPilot: only in
//!   GUIDED, param7 above home), NAV_LAND, NAV_RETURN_TO_LAUNCH (both firmwares descend inside
//!   RTL), DO_CHANGE_SPEED, SET_MESSAGE_INTERVAL, REQUEST_MESSAGE (any stream, AUTOPILOT_VERSION,
//!   ArduPilot's GPS_GLOBAL_ORIGIN), REQUEST_AUTOPILOT_CAPABILITIES; COMMAND_INT DO_REPOSITION
//!   (MAVSDK's goto) and DO_CHANGE_SPEED; anything else is UNSUPPORTED. PX4 answers PING. Refusals come with a STATUSTEXT and the firmware's result code:
//!   PX4 TEMPORARILY_REJECTED, ArduPilot FAILED. PX4 acks an unknown custom mode as ACCEPTED and
//!   changes nothing, and takes a NAV_TAKEOFF while disarmed (it climbs once armed), as the real
//!   Commander does.
//! - UDP peers: a `udpin` PX4 sim keeps the first peer that spoke, an ArduPilot sim answers the
//!   last one ([`SimConfig::udp_peer`] overrides); a `udpout` sim speaks first, like PX4 SITL
//!   sending to a companion on 14540.
//! - The parameter protocol (read by name or index, list, set with the firmware's int encoding:
//!   PX4 bytewise, ArduPilot C cast); unknown names get no answer, as on the real firmware.
//! - Failsafes: PX4 offboard loss after COM_OF_LOSS_T then COM_OBL_RC_ACT; ArduPilot GUIDED
//!   target timeout after GUID_TIMEOUT (holds position, stays in GUIDED); geofence (PX4 GF_ACTION
//!   with GF_MAX_HOR_DIST / GF_MAX_VER_DIST; ArduPilot FENCE_ENABLE/TYPE/ACTION/RADIUS/ALT_MAX);
//!   auto-disarm after landing and when armed without taking off.
//! - A quadrotor ([`dynamics`]) tracking position / velocity / acceleration setpoints with PX4-like
//!   gains and limits, 20 ms dead time, a 0.1 s attitude lag, drag, ground contact at a ground
//!   height that is not 0 (as real EKFs report), Gaussian sensor noise on the telemetry only.
//! - Telemetry: LOCAL_POSITION_NED and ATTITUDE_QUATERNION at 30 Hz by default (up to the 100 Hz
//!   physics rate on request), ATTITUDE, SYS_STATUS (battery; sensor bits with PREARM_CHECK in
//!   health while arming would pass) and EXTENDED_SYS_STATE at 1 Hz; GLOBAL_POSITION_INT (5 Hz),
//!   GPS_RAW_INT (1 Hz) and HOME_POSITION (0.5 Hz) around a geodetic origin
//!   ([`SimConfig::geo_origin`], [`geo`]; ArduPilot only once its EKF origin is set);
//!   PX4 also ESTIMATOR_STATUS at 1 Hz with the estimate's accuracy
//!   ([`SimConfig::estimate_wander_m`]: mocap-grade by default, GNSS-grade on request).
//! - External vision ([`vision`]): ODOMETRY from a mocap / VIO bridge becomes the position
//!   estimate when the parameters say so, and dead-reckons off when it stops; TIMESYNC is
//!   answered with the boot clock.
//! - Faults ([`Faults`]): packet loss and added latency each way, a pilot mode switch, a denied
//!   arm, a heartbeat stop, a battery drop at a given time; at run time through [`SimHandle`] also
//!   a push (external acceleration, e.g. a gust) for a duration.
//! - MAVLink 2 signing on its link, like the companion's (`Signing::Required`).
//!
//! # What it does not model
//! Attitude and rate control loops, motor saturation and thrust curves, wind fields beyond the
//! push, the EKF (no resets, no innovation checks; the estimate's wander is only in what it
//! reports), GPS outages, RC input and RC-loss failsafes, GCS-loss and low-battery failsafes,
//! missions, the parameters outside its small table, MAVLink routing to other components,
//! COMMAND_INT beyond DO_REPOSITION and DO_CHANGE_SPEED, BODY_NED / offset frames, yaw-rate
//! setpoints, and exact firmware timing of acks and STATUSTEXT wording.

pub mod autopilot;
pub mod camera_observer;
pub mod dynamics;
pub mod geo;
pub mod observer;
pub mod params;
pub mod peer_clock;
pub mod record;
pub mod shaping;
pub mod version;
pub mod vision;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use tokio::sync::{mpsc, oneshot, watch};
use tokio::task::JoinHandle;

use crate::mav::link::{
    Impairment, Link, LinkAddress, LinkConfig, LinkError, LinkStats, Signing, UdpPeer,
};
use crate::mav::telemetry::Landed;
use crate::mav::{Flavour, FlightMode, MavMessage};
use autopilot::{SetpointIn, SimAutopilot};
use dynamics::VehicleModel;

/// Faults, in sim time (seconds since start).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Loss and latency on the sim's link, each way.
    pub link: Impairment,
    /// At this time, a "pilot" switches to this mode.
    pub pilot_mode_switch: Option<(f64, FlightMode)>,
    /// Pre-arm checks fail.
    pub deny_arm: bool,
    /// Heartbeats stop at this time (other telemetry continues).
    pub heartbeat_stop_at: Option<f64>,
    /// At this time the battery drops to this percentage.
    pub battery_drop: Option<(f64, f64)>,
    /// A spell of the firmware's boot clock running slow of real time.
    pub slow_clock: Option<SlowClock>,
}

/// The firmware's boot clock running slow: from `at_s`, for `for_s` of real time, it advances
/// `rate` s per s. PX4 SITL's lockstep clock ran about a quarter slow of the wall clock for
/// seconds at a time on a loaded machine, faster than PX4's timesync follows
/// ([`peer_clock`]). Only the clock slows here: the vehicle flies on in real time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlowClock {
    /// Start (s, sim time).
    pub at_s: f64,
    /// How long (s).
    pub for_s: f64,
    /// Boot-clock seconds per real second.
    pub rate: f64,
}

impl SlowClock {
    /// The boot-clock time lost by `now_s` (s).
    pub fn lost_s(&self, now_s: f64) -> f64 {
        (1.0 - self.rate) * (now_s - self.at_s).clamp(0.0, self.for_s)
    }
}

/// Everything a sim needs.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Firmware to imitate.
    pub flavour: Flavour,
    /// Where to listen (default `udpin:127.0.0.1:0`: loopback, ephemeral port).
    pub listen: LinkAddress,
    /// Our system id (default 1; component is always 1).
    pub system_id: u8,
    /// Signing on the sim's link.
    pub signing: Signing,
    /// Record the sim's link to a `.tlog`.
    pub tlog: Option<PathBuf>,
    /// Faults.
    pub faults: Faults,
    /// Vehicle model.
    pub model: VehicleModel,
    /// Physics rate, Hz (default 100).
    pub physics_hz: f64,
    /// NED z of the ground (default 0.2 m: real EKFs rarely report exactly 0 on the ground).
    pub ground_z_m: f64,
    /// ArduPilot: whether the EKF origin is already set (default true, as with GPS). False makes
    /// GUIDED wait for SET_GPS_GLOBAL_ORIGIN, as indoors.
    pub origin_set: bool,
    /// Parameter overrides at start (name, value).
    pub params: Vec<(String, f64)>,
    /// Noise seed.
    pub seed: u64,
    /// Whom a `udpin` sim answers; `None` (default) is the flavour's habit: PX4 keeps the first
    /// peer, ArduPilot follows the last sender.
    pub udp_peer: Option<UdpPeer>,
    /// How far the position estimate wanders from the truth, 1-sigma, m (default 0: a mocap-grade
    /// estimate, white noise of 1 cm only). About 0.5 is a GNSS-grade EKF: a slow random walk
    /// (correlation time 5 s) in the reported position, and PX4's ESTIMATOR_STATUS says so.
    pub estimate_wander_m: f64,
    /// The geodetic point of the local origin (default PX4 SITL's home, 488 m AMSL).
    pub geo_origin: geo::GeoOrigin,
    /// An ideal vehicle: none of the firmware's measured stray from its setpoints
    /// ([`dynamics::Stray`]; default false, the vehicle strays as the firmware's SITL did).
    pub ideal_vehicle: bool,
}

impl SimConfig {
    /// Defaults for a flavour.
    pub fn new(flavour: Flavour) -> Self {
        Self {
            flavour,
            listen: LinkAddress::UdpIn("127.0.0.1:0".into()),
            system_id: 1,
            signing: Signing::Off,
            tlog: None,
            faults: Faults::default(),
            model: VehicleModel::default(),
            physics_hz: 100.0,
            ground_z_m: 0.2,
            origin_set: true,
            params: Vec::new(),
            seed: 1,
            udp_peer: None,
            estimate_wander_m: 0.0,
            geo_origin: geo::GeoOrigin::default(),
            ideal_vehicle: false,
        }
    }
}

/// The sim's true state (no noise), for tests and plots.
#[derive(Debug, Clone, PartialEq)]
pub struct SimTruth {
    /// Sim time, s.
    pub time_s: f64,
    /// Position, LOCAL_NED, m.
    pub position_m: Point3<f64>,
    /// Velocity, m/s.
    pub velocity_m_s: Vector3<f64>,
    /// Thrust acceleration, m/s^2.
    pub acceleration_m_s2: Vector3<f64>,
    /// Attitude, body FRD to NED.
    pub attitude: UnitQuaternion<f64>,
    /// Armed.
    pub armed: bool,
    /// Mode.
    pub mode: FlightMode,
    /// Landed state.
    pub landed: Landed,
    /// Battery, percent.
    pub battery_pct: f64,
    /// Setpoints received so far.
    pub setpoints_received: u64,
    /// The last setpoint.
    pub last_setpoint: Option<SetpointIn>,
    /// ArduPilot EKF origin set.
    pub origin_set: bool,
    /// Every event the sim announced (the STATUSTEXTs), in order.
    pub events: std::sync::Arc<Vec<String>>,
    /// External-vision poses ignored for their frame or timestamp ([`vision::Vision::rejected`]).
    pub vision_rejected: u64,
}

/// Errors starting a sim.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The link could not be opened.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The sim needs a socket address: udpin, udpout (it speaks first, like PX4 SITL) or tcpin.
    #[error("the sim uses udpin:, udpout: or tcpin:, not {0}")]
    NotListening(String),
}

enum Control {
    Mode(FlightMode),
    Heartbeat(bool),
    Battery(f64),
    DenyArm(bool),
    Push(Vector3<f64>, f64),
    SetParam(String, f64, oneshot::Sender<bool>),
    GetParam(String, oneshot::Sender<Option<f64>>),
}

/// A running sim. Dropping it stops the sim.
#[derive(Debug)]
pub struct SimHandle {
    addr: SocketAddr,
    kind: LinkAddress,
    link: Link,
    ctrl: mpsc::Sender<(Control, oneshot::Sender<()>)>,
    truth: watch::Receiver<SimTruth>,
    task: JoinHandle<()>,
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl std::fmt::Debug for Control {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Control")
    }
}

impl SimHandle {
    /// Stops the simulated autopilot at once, as a killed process: it sends and answers nothing
    /// more.
    pub fn kill(&self) {
        self.task.abort();
    }

    /// The address the sim listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The address a companion uses to reach the sim: `udpout:` to a udpin sim, `tcpout:` to a
    /// tcpin sim, and `udpin:` on the port a udpout sim sends to.
    pub fn companion_address(&self) -> LinkAddress {
        match &self.kind {
            LinkAddress::TcpIn(_) => LinkAddress::TcpOut(self.addr.to_string()),
            LinkAddress::UdpOut(to) => LinkAddress::UdpIn(to.clone()),
            _ => LinkAddress::UdpOut(self.addr.to_string()),
        }
    }

    /// The true state, updated every physics step.
    pub fn truth(&self) -> watch::Receiver<SimTruth> {
        self.truth.clone()
    }

    /// The sim link's counters (garbage, CRC errors, bad signatures seen by the sim).
    pub fn link_stats(&self) -> LinkStats {
        self.link.stats()
    }

    /// The sim's link (send raw frames as the autopilot, e.g. in tests).
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Hand a control to the sim task and wait until it has been applied, so that whatever the
    /// caller does next (a command over the link, say) sees it.
    async fn control(&self, c: Control) {
        let (done, applied) = oneshot::channel();
        if self.ctrl.send((c, done)).await.is_ok() {
            let _ = applied.await;
        }
    }

    /// A pilot switches the mode (RC mode switch).
    pub async fn pilot_set_mode(&self, mode: FlightMode) {
        self.control(Control::Mode(mode)).await
    }

    /// Stop (false) or resume (true) heartbeats.
    pub async fn set_heartbeat(&self, on: bool) {
        self.control(Control::Heartbeat(on)).await
    }

    /// Set the battery to a percentage now.
    pub async fn set_battery_pct(&self, pct: f64) {
        self.control(Control::Battery(pct)).await
    }

    /// Make pre-arm checks fail (true) or pass.
    pub async fn set_deny_arm(&self, deny: bool) {
        self.control(Control::DenyArm(deny)).await
    }

    /// Push the vehicle with an extra acceleration (NED, m/s^2) for a while (a gust).
    pub async fn push(&self, accel_m_s2: Vector3<f64>, duration: Duration) {
        self.control(Control::Push(accel_m_s2, duration.as_secs_f64()))
            .await
    }

    /// Set a parameter directly (as a GCS would); false if it does not exist.
    pub async fn set_param(&self, name: &str, value: f64) -> bool {
        let (tx, rx) = oneshot::channel();
        self.control(Control::SetParam(name.into(), value, tx))
            .await;
        rx.await.unwrap_or(false)
    }

    /// Read a parameter directly.
    pub async fn param(&self, name: &str) -> Option<f64> {
        let (tx, rx) = oneshot::channel();
        self.control(Control::GetParam(name.into(), tx)).await;
        rx.await.ok().flatten()
    }

    /// Wait until the truth satisfies `f`, at most `timeout`.
    pub async fn wait_for(
        &self,
        timeout: Duration,
        mut f: impl FnMut(&SimTruth) -> bool,
    ) -> Option<SimTruth> {
        let mut rx = self.truth.clone();
        tokio::time::timeout(timeout, async {
            loop {
                {
                    let t = rx.borrow_and_update();
                    if f(&t) {
                        return Some(t.clone());
                    }
                }
                if rx.changed().await.is_err() {
                    return None;
                }
            }
        })
        .await
        .ok()
        .flatten()
    }

    /// Run until the sim task ends (it does not on its own; for the CLI).
    pub async fn join(mut self) {
        let t = std::mem::replace(&mut self.task, tokio::spawn(async {}));
        let _ = t.await;
    }
}

/// The longest stall the sim replays (s): beyond it (a paused process, a suspended VM) the
/// time is dropped rather than flown in one burst.
const MAX_CATCH_UP_S: f64 = 1.0;

/// Advances the sim by the real time `behind_s` it owes, in steps of at most 5 `dt` (for the
/// dynamics' stability), and keeps the remainder under half a step for the next tick. A late
/// tick on a loaded machine is made up instead of lost, so the sim's boot clock keeps real
/// time as a firmware's does: a bridge's TIMESYNC offset, once measured, stays true.
fn catch_up(ap: &mut SimAutopilot, behind_s: &mut f64, dt: f64) -> Vec<MavMessage> {
    if *behind_s > MAX_CATCH_UP_S {
        tracing::warn!(
            "sim: stalled for {:.2} s; {:.2} s of it dropped",
            *behind_s,
            *behind_s - MAX_CATCH_UP_S
        );
        *behind_s = MAX_CATCH_UP_S;
    }
    let mut out = Vec::new();
    while *behind_s >= dt * 0.5 {
        let step = behind_s.min(dt * 5.0);
        out.extend(ap.tick(step));
        *behind_s -= step;
    }
    out
}

/// Start a sim in this tokio runtime.
pub async fn spawn(cfg: SimConfig) -> Result<SimHandle, SimError> {
    if !matches!(
        cfg.listen,
        LinkAddress::UdpIn(_) | LinkAddress::UdpOut(_) | LinkAddress::TcpIn(_)
    ) {
        return Err(SimError::NotListening(cfg.listen.to_string()));
    }
    let mut lc = LinkConfig::new(cfg.listen.clone());
    lc.system_id = cfg.system_id;
    lc.component_id = crate::mav::AUTOPILOT_COMPONENT_ID;
    lc.signing = cfg.signing.clone();
    lc.tlog = cfg.tlog.clone();
    lc.impairment = cfg.faults.link;
    lc.udp_peer = cfg.udp_peer.unwrap_or(match cfg.flavour {
        Flavour::Px4 => UdpPeer::First,
        Flavour::ArduPilot => UdpPeer::Last,
    });
    let link = Link::open(lc).await?;
    let addr = link
        .local_addr()
        .ok_or_else(|| SimError::NotListening(cfg.listen.to_string()))?;
    let mut ap = SimAutopilot::new(&cfg);
    let (truth_tx, truth) = watch::channel(ap.truth());
    let (ctrl, mut ctrl_rx) = mpsc::channel::<(Control, oneshot::Sender<()>)>(32);
    let io = link.clone();
    let dt = 1.0 / cfg.physics_hz.max(1.0);
    let task = tokio::spawn(async move {
        let mut sub = io.subscribe();
        let mut tick = tokio::time::interval(Duration::from_secs_f64(dt));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut last = tokio::time::Instant::now();
        let mut behind_s = 0.0;
        let mut ctrl_open = true;
        loop {
            // biased: a fixed branch order, so that a seeded lockstep run is repeatable
            let out = tokio::select! {
                biased;
                r = sub.recv(Duration::from_secs(3600)) => match r {
                    Ok(r) => ap.handle((r.frame.header.system_id as u8, r.frame.header.component_id), &r.frame.msg),
                    Err(LinkError::Timeout(_)) => continue,
                    Err(_) => return,
                },
                c = ctrl_rx.recv(), if ctrl_open => {
                    let Some((c, done)) = c else {
                        ctrl_open = false; // handle gone: keep flying, stop listening
                        continue;
                    };
                    match c {
                        Control::Mode(m) => ap.enter_mode(m),
                        Control::Heartbeat(on) => {
                            ap.faults.heartbeat_stop_at = if on { None } else { Some(ap.now) };
                        }
                        Control::Battery(p) => ap.battery_pct = p,
                        Control::DenyArm(d) => ap.faults.deny_arm = d,
                        Control::Push(a, d) => ap.external = (a, ap.now + d),
                        Control::SetParam(n, v, tx) => { let _ = tx.send(ap.params.set(&n, v)); }
                        Control::GetParam(n, tx) => { let _ = tx.send(ap.params.get(&n)); }
                    }
                    let _ = done.send(());
                    let _ = truth_tx.send(ap.truth());
                    Vec::new()
                }
                _ = tick.tick() => {
                    let now = tokio::time::Instant::now();
                    behind_s += (now - last).as_secs_f64();
                    last = now;
                    let out = catch_up(&mut ap, &mut behind_s, dt);
                    let _ = truth_tx.send(ap.truth());
                    out
                }
            };
            for m in out {
                if io.send(m).await.is_err() {
                    return;
                }
            }
        }
    });
    Ok(SimHandle {
        addr,
        kind: cfg.listen.clone(),
        link,
        ctrl,
        truth,
        task,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_late_tick_is_made_up_and_a_long_stall_dropped() {
        let mut ap = SimAutopilot::new(&SimConfig::new(Flavour::Px4));
        let dt = 0.01;
        // 0.2 s late: made up in steps of 5 dt, the remainder kept for the next tick
        let mut behind = 0.203;
        catch_up(&mut ap, &mut behind, dt);
        assert!(
            (ap.now - 0.2).abs() < 1e-9 && (behind - 0.003).abs() < 1e-9,
            "{} {behind}",
            ap.now
        );
        // a 3 s stall: 1 s of it replayed
        behind += 3.0;
        catch_up(&mut ap, &mut behind, dt);
        assert!(
            (ap.now - 1.2).abs() < 1e-9 && behind < dt * 0.5,
            "{} {behind}",
            ap.now
        );
    }
}
