//! A connected autopilot: identity, the companion heartbeat, telemetry, commands, parameters and
//! setpoints, behind one handle.

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{watch, Mutex};
use tokio::task::JoinHandle;

use super::command::{command_long, CommandConfig, CommandError};
use super::dialect::{
    MavAutopilot, MavCmd, MavFrame, MavModeFlag, MavState, MavType, PositionTargetTypemask,
    HEARTBEAT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use super::link::{Link, LinkConfig, LinkError};
use super::params::{self, ParamClient, ParamError};
use super::telemetry::{AutopilotInfo, VehicleState};
use super::{adapter, arm_command, Autopilot, CommandSpec, Flavour, FlightMode, MavMessage, Step};
use crate::fence::GeoOrigin;

/// Telemetry rates to request with MAV_CMD_SET_MESSAGE_INTERVAL (Hz; 0 leaves the default).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TelemetryRates {
    /// LOCAL_POSITION_NED (default 30 Hz).
    pub local_position_hz: f32,
    /// ATTITUDE_QUATERNION (default 30 Hz).
    pub attitude_hz: f32,
    /// EXTENDED_SYS_STATE (default 2 Hz).
    pub extended_sys_state_hz: f32,
    /// SYS_STATUS, the battery (default 2 Hz).
    pub sys_status_hz: f32,
    /// ESTIMATOR_STATUS, the estimate's accuracy (default 1 Hz; PX4 only, ArduPilot has none).
    pub estimator_status_hz: f32,
}

impl TelemetryRates {
    /// Request no rate: the autopilot keeps the ones it has (a parameter tool must not change
    /// the vehicle's telemetry).
    pub fn unchanged() -> Self {
        Self {
            local_position_hz: 0.0,
            attitude_hz: 0.0,
            extended_sys_state_hz: 0.0,
            sys_status_hz: 0.0,
            estimator_status_hz: 0.0,
        }
    }
}

impl Default for TelemetryRates {
    fn default() -> Self {
        Self {
            local_position_hz: 30.0,
            attitude_hz: 30.0,
            extended_sys_state_hz: 2.0,
            sys_status_hz: 2.0,
            estimator_status_hz: 1.0,
        }
    }
}

/// A parameter that an action set for its own use, and the value to put back.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamChange {
    /// Parameter name.
    pub name: String,
    /// Its value before.
    pub was: f64,
    /// The value set for the action.
    pub set_to: f64,
}

impl std::fmt::Display for ParamChange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Parameters travel as f32: print them as the autopilot holds them (1.2, not 1.2000000476).
        write!(
            f,
            "{} set to {} (was {})",
            self.name, self.set_to as f32, self.was as f32
        )
    }
}

/// How to connect.
#[derive(Debug, Clone)]
pub struct VehicleConfig {
    /// The link. Its system id is replaced by the autopilot's unless `system_id` is set.
    pub link: LinkConfig,
    /// Our system id; `None` (default) takes the autopilot's.
    pub system_id: Option<u8>,
    /// How long to wait for the first autopilot heartbeat (default 10 s).
    pub connect_timeout: Duration,
    /// Link lost after this long without an autopilot heartbeat (default 3 s).
    pub link_lost_after: Duration,
    /// Telemetry rates to request.
    pub rates: TelemetryRates,
    /// Command retries and timeouts.
    pub command: CommandConfig,
    /// How long [`Vehicle::set_mode`] waits for a heartbeat showing the new mode after the ack
    /// (default 3 s; heartbeats come at 1 Hz). PX4 acks some requests it then ignores.
    pub mode_confirm_timeout: Duration,
}

impl VehicleConfig {
    /// Defaults around a link config.
    pub fn new(link: LinkConfig) -> Self {
        Self {
            link,
            system_id: None,
            connect_timeout: Duration::from_secs(10),
            link_lost_after: Duration::from_secs(3),
            rates: TelemetryRates::default(),
            command: CommandConfig::default(),
            mode_confirm_timeout: Duration::from_secs(3),
        }
    }
}

/// Errors of connecting and of the actions.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VehicleError {
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// No autopilot heartbeat within the connect timeout.
    #[error("no autopilot heartbeat within {0:?}")]
    NoHeartbeat(Duration),
    /// The autopilot is neither PX4 nor ArduPilot.
    #[error("unsupported autopilot {0:?}")]
    UnsupportedAutopilot(MavAutopilot),
    /// Our configured ids equal the autopilot's.
    #[error("our ids ({0}, {1}) are the autopilot's own")]
    IdClash(u8, u8),
    /// A command failed.
    #[error(transparent)]
    Command(#[from] CommandError),
    /// A parameter failed.
    #[error(transparent)]
    Param(#[from] ParamError),
    /// This firmware has no such mode.
    #[error("{0:?} has no mode {1:?}")]
    NoSuchMode(Flavour, FlightMode),
    /// The mode change was acked but no heartbeat showed it in time.
    #[error("mode {wanted:?} acked but not confirmed by a heartbeat (still {actual:?})")]
    ModeNotConfirmed {
        /// Requested mode.
        wanted: FlightMode,
        /// Mode in the last heartbeat.
        actual: Option<FlightMode>,
    },
}

/// A setpoint for SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED frame; all SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Position, LOCAL_NED, m.
    pub position_m: nalgebra::Point3<f64>,
    /// Velocity feed-forward, m/s.
    pub velocity_m_s: nalgebra::Vector3<f64>,
    /// Acceleration feed-forward, m/s^2.
    pub acceleration_m_s2: nalgebra::Vector3<f64>,
    /// Yaw, rad (ignored by the ArduPilot type mask).
    pub yaw_rad: f64,
}

/// The companion's handle on one autopilot. Cheap to clone? No: share it behind an `Arc`, or give
/// tasks the pieces they need ([`Vehicle::link`], [`Vehicle::state`]).
#[derive(Debug)]
pub struct Vehicle {
    link: Link,
    autopilot: Arc<dyn Autopilot>,
    target: (u8, u8),
    state: watch::Receiver<VehicleState>,
    command_cfg: CommandConfig,
    mode_confirm_timeout: Duration,
    /// One command at a time: MAVLink matches acks by command id only.
    command_gate: Mutex<()>,
    tasks: Vec<JoinHandle<()>>,
    boot: tokio::time::Instant,
}

impl Drop for Vehicle {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// Our HEARTBEAT: the companion, typed as a ground station (why: below), not an autopilot.
pub fn companion_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        // A ground station's type, as MAVSDK's default: PX4 v1.16 sends STATUSTEXT (the reason
        // an arm or a mode was refused) only on a link that hears MAV_TYPE_GCS
        // (streams/STATUSTEXT.hpp, `is_gcs_connected`); as an onboard controller swarmsign
        // got "temporarily rejected" and no reason in SITL.
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn is_autopilot_heartbeat(h: &HEARTBEAT_DATA) -> bool {
    !matches!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID)
        && !matches!(
            h.mavtype,
            MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER | MavType::MAV_TYPE_GIMBAL
        )
}

impl Vehicle {
    /// Open the link, wait for the autopilot, then start heartbeat and telemetry and request rates.
    /// Our heartbeats start before the autopilot is found so that a `udpout` link is heard
    /// (a `udpin` autopilot only answers peers that spoke first).
    pub async fn connect(cfg: VehicleConfig) -> Result<Self, VehicleError> {
        let link = Link::open(cfg.link.clone()).await?;
        let mut sub = link.subscribe();
        let hb_link = link.clone();
        let heartbeat = tokio::spawn(async move {
            let mut t = tokio::time::interval(Duration::from_secs(1));
            t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                t.tick().await;
                if hb_link.send(companion_heartbeat()).await.is_err() {
                    return;
                }
            }
        });
        let found = sub
            .recv_map(cfg.connect_timeout, |r| match &r.frame.msg {
                MavMessage::HEARTBEAT(h) if is_autopilot_heartbeat(h) => Some((
                    r.frame.header.system_id as u8,
                    r.frame.header.component_id,
                    h.autopilot,
                    h.mavtype,
                    (r.frame.msg.clone(), r.at),
                )),
                _ => None,
            })
            .await;
        let (sys, comp, kind, mavtype, first) = match found {
            Ok(f) => f,
            Err(LinkError::Timeout(_)) => {
                heartbeat.abort();
                return Err(VehicleError::NoHeartbeat(cfg.connect_timeout));
            }
            Err(e) => {
                heartbeat.abort();
                return Err(e.into());
            }
        };
        let Some(flavour) = Flavour::from_autopilot(kind) else {
            heartbeat.abort();
            return Err(VehicleError::UnsupportedAutopilot(kind));
        };
        let own_sys = cfg.system_id.unwrap_or(sys);
        let own_comp = cfg.link.component_id;
        if own_sys == sys && own_comp == comp {
            heartbeat.abort();
            return Err(VehicleError::IdClash(own_sys, own_comp));
        }
        link.set_identity(own_sys, own_comp);
        let autopilot = adapter(flavour);
        let info = AutopilotInfo {
            flavour,
            vehicle_type: mavtype,
            system_id: sys,
            component_id: comp,
        };
        // Start from the heartbeat that found the autopilot: mode, armed and last_heartbeat are
        // known at once, and link_lost starts false.
        let mut initial = VehicleState::new(info);
        super::telemetry::apply(&mut initial, autopilot.as_ref(), &first.0, first.1);
        let (tx, state) = watch::channel(initial);
        let telemetry = tokio::spawn(super::telemetry::run(
            link.subscribe(),
            autopilot.clone(),
            tx,
            cfg.link_lost_after,
        ));
        tracing::info!("connected to {flavour:?} system {sys} component {comp}; we are ({own_sys}, {own_comp})");
        let v = Self {
            link,
            autopilot,
            target: (sys, comp),
            state,
            command_cfg: cfg.command,
            mode_confirm_timeout: cfg.mode_confirm_timeout,
            command_gate: Mutex::new(()),
            tasks: vec![heartbeat, telemetry],
            boot: tokio::time::Instant::now(),
        };
        let r = cfg.rates;
        let px4 = v.autopilot.flavour() == Flavour::Px4;
        for (id, hz) in [
            (32u32, r.local_position_hz),   // LOCAL_POSITION_NED
            (31, r.attitude_hz),            // ATTITUDE_QUATERNION
            (245, r.extended_sys_state_hz), // EXTENDED_SYS_STATE
            (1, r.sys_status_hz),           // SYS_STATUS
            (230, if px4 { r.estimator_status_hz } else { 0.0 }), // ESTIMATOR_STATUS
        ] {
            // A refused or lost rate request is not fatal: the autopilot keeps its default rates,
            // and the flight monitors judge telemetry by its age, not by the rate asked for.
            if hz > 0.0 {
                if let Err(e) = v.set_message_interval(id, hz).await {
                    tracing::warn!("telemetry rate for message {id} not set: {e}");
                }
            }
        }
        Ok(v)
    }

    /// The link (send any message; subscribe to everything received).
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// The flavour adapter.
    pub fn autopilot(&self) -> &dyn Autopilot {
        self.autopilot.as_ref()
    }

    /// The autopilot's (system, component).
    pub fn target(&self) -> (u8, u8) {
        self.target
    }

    /// The latest vehicle state; `.changed().await` to follow it.
    pub fn state(&self) -> watch::Receiver<VehicleState> {
        self.state.clone()
    }

    /// Send a COMMAND_LONG and wait for its ack (retries and timeouts from the config).
    pub async fn command_long(&self, spec: CommandSpec) -> Result<(), CommandError> {
        let _one_at_a_time = self.command_gate.lock().await;
        command_long(&self.link, self.target, spec, &self.command_cfg).await
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL: stream message `id` at `hz` (param2 in microseconds).
    pub async fn set_message_interval(&self, id: u32, hz: f32) -> Result<(), CommandError> {
        let us = if hz > 0.0 { 1e6 / hz } else { -1.0 };
        self.command_long(CommandSpec::new(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [id as f32, us, 0.0, 0.0, 0.0, 0.0, 0.0],
        ))
        .await
    }

    /// A parameter client for the autopilot.
    pub fn params(&self) -> ParamClient {
        let mut client = ParamClient::new(
            self.link.clone(),
            self.target,
            self.autopilot.param_encoding(),
        );
        // The same retry budget as commands: whoever sized it for a lossy link meant both.
        client.attempts = self.command_cfg.attempts;
        client
    }

    /// Arm (pre-arm checks run on the autopilot; a refusal is [`CommandError::Denied`] or similar).
    pub async fn arm(&self) -> Result<(), CommandError> {
        self.command_long(arm_command(true, false)).await
    }

    /// Disarm (refused in the air unless `force`).
    pub async fn disarm(&self, force: bool) -> Result<(), CommandError> {
        self.command_long(arm_command(false, force)).await
    }

    /// Request a flight mode and confirm it from the autopilot's heartbeat: an ack only says the
    /// request was taken (PX4 acks an unknown mode and changes nothing).
    pub async fn set_mode(&self, mode: FlightMode) -> Result<(), VehicleError> {
        let spec = self
            .autopilot
            .set_mode_command(mode)
            .ok_or(VehicleError::NoSuchMode(self.autopilot.flavour(), mode))?;
        self.command_long(spec).await?;
        match self
            .wait_for(self.mode_confirm_timeout, |s| s.mode == Some(mode))
            .await
        {
            Some(_) => Ok(()),
            None => Err(VehicleError::ModeNotConfirmed {
                wanted: mode,
                actual: self.state.borrow().mode,
            }),
        }
    }

    /// OFFBOARD (PX4: DO_SET_MODE 1, 6) or GUIDED (ArduPilot: DO_SET_MODE 1, 4). PX4 refuses
    /// unless setpoints have streamed for about a second.
    pub async fn set_mode_offboard(&self) -> Result<(), VehicleError> {
        self.set_mode(FlightMode::Offboard).await
    }

    /// MAV_CMD_REQUEST_MESSAGE: send message `id` once (the answer arrives as telemetry).
    pub async fn request_message(&self, id: u32) -> Result<(), CommandError> {
        self.command_long(CommandSpec::new(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [id as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ))
        .await
    }

    /// SET_GPS_GLOBAL_ORIGIN: the geodetic point of the local origin, for an EKF without GNSS.
    /// No ack: the autopilot announces the origin it took as GPS_GLOBAL_ORIGIN
    /// ([`VehicleState::global_origin`]).
    // Deprecated for MAV_CMD_DO_SET_GLOBAL_ORIGIN (2025), which PX4 v1.16 and ArduPilot 4.5 do
    // not handle.
    #[allow(deprecated)]
    pub async fn set_global_origin(&self, origin: &GeoOrigin) -> Result<(), LinkError> {
        let msg = MavMessage::SET_GPS_GLOBAL_ORIGIN(super::dialect::SET_GPS_GLOBAL_ORIGIN_DATA {
            latitude: (origin.lat_deg * 1e7).round() as i32,
            longitude: (origin.lon_deg * 1e7).round() as i32,
            altitude: (origin.alt_m * 1e3).round() as i32,
            target_system: self.target.0,
            time_usec: self.boot.elapsed().as_micros() as u64,
        });
        self.link.send(msg).await
    }

    /// MAV_CMD_DO_SET_HOME with param1 = 1: home is where the vehicle is now.
    pub async fn set_home_here(&self) -> Result<(), CommandError> {
        self.command_long(CommandSpec::new(
            MavCmd::MAV_CMD_DO_SET_HOME,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ))
        .await
    }

    /// Hold position (PX4 AUTO.LOITER, ArduPilot LOITER).
    pub async fn hold(&self) -> Result<(), VehicleError> {
        self.set_mode(FlightMode::Hold).await
    }

    /// Land where it is (MAV_CMD_NAV_LAND on both).
    pub async fn land(&self) -> Result<(), CommandError> {
        let nan = f32::NAN;
        self.command_long(CommandSpec::new(
            MavCmd::MAV_CMD_NAV_LAND,
            [0.0, 0.0, 0.0, nan, nan, nan, nan],
        ))
        .await
    }

    /// Take off to `alt_m` above the ground, through the flavour's steps (armed first).
    ///
    /// Returns the parameters it changed for the takeoff (PX4: MIS_TAKEOFF_ALT), which the
    /// caller puts back with [`Vehicle::restore_params`] once the climb is over: the firmware
    /// reads them when the takeoff starts, and the pilot's own settings must not stay changed.
    /// If the takeoff command fails, they are put back before the error is returned.
    pub async fn takeoff(&self, alt_m: f32) -> Result<Vec<ParamChange>, VehicleError> {
        let mut changed = Vec::new();
        for step in self.autopilot.takeoff_steps(alt_m) {
            match step {
                Step::SetParam(name, v) => {
                    let client = self.params();
                    let was = client.read(&name).await?;
                    if params::same_value(was.value, v as f64) {
                        continue;
                    }
                    let set = client.set(&name, v as f64, Some(was.param_type)).await?;
                    changed.push(ParamChange {
                        name,
                        was: was.value,
                        set_to: set.value,
                    });
                }
                Step::Command(c) => {
                    if let Err(e) = self.command_long(c).await {
                        self.restore_params(&changed).await;
                        return Err(e.into());
                    }
                }
            }
        }
        Ok(changed)
    }

    /// Put back parameters that an action changed; returns each with whether it was restored
    /// (a failure is logged, and the next ones are still tried).
    pub async fn restore_params(&self, changed: &[ParamChange]) -> Vec<(ParamChange, bool)> {
        let client = self.params();
        let mut out = Vec::with_capacity(changed.len());
        for c in changed {
            let ok = match client.set(&c.name, c.was, None).await {
                Ok(_) => true,
                Err(e) => {
                    tracing::error!("could not restore {} to {}: {e}", c.name, c.was);
                    false
                }
            };
            out.push((c.clone(), ok));
        }
        out
    }

    /// Wait until the state satisfies `f`, at most `timeout`; returns the state that did.
    pub async fn wait_for(
        &self,
        timeout: Duration,
        mut f: impl FnMut(&VehicleState) -> bool,
    ) -> Option<VehicleState> {
        let mut rx = self.state.clone();
        tokio::time::timeout(timeout, async {
            loop {
                {
                    let s = rx.borrow_and_update();
                    if f(&s) {
                        return Some(s.clone());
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

    /// Send one SET_POSITION_TARGET_LOCAL_NED with the flavour's type mask (PX4 0x0800,
    /// ArduPilot 0x0C00), frame LOCAL_NED.
    pub async fn send_setpoint(&self, sp: &Setpoint) -> Result<(), LinkError> {
        self.link
            .send(setpoint_message(
                sp,
                self.autopilot.setpoint_type_mask(),
                self.target,
                self.boot.elapsed().as_millis() as u32,
            ))
            .await
    }
}

/// Build a SET_POSITION_TARGET_LOCAL_NED.
pub fn setpoint_message(
    sp: &Setpoint,
    type_mask: u16,
    target: (u8, u8),
    time_boot_ms: u32,
) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: sp.position_m.x as f32,
        y: sp.position_m.y as f32,
        z: sp.position_m.z as f32,
        vx: sp.velocity_m_s.x as f32,
        vy: sp.velocity_m_s.y as f32,
        vz: sp.velocity_m_s.z as f32,
        afx: sp.acceleration_m_s2.x as f32,
        afy: sp.acceleration_m_s2.y as f32,
        afz: sp.acceleration_m_s2.z as f32,
        yaw: sp.yaw_rad as f32,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_truncate(type_mask),
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}
