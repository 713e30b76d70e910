//! The simulated autopilot's state machine: modes, arming and pre-arm checks, takeoff, land,
//! hold, offboard / guided setpoints with their loss failsafes, geofence, parameters, message
//! intervals, and the telemetry it streams. Pure logic over sim time in seconds: the I/O loop in
//! `sim::mod` feeds it frames and ticks and sends what it returns. What PX4 and ArduPilot do
//! differently is in [`px4`] and [`ardupilot`], behind the [`Firmware`] trait.

mod ardupilot;
#[cfg(test)]
mod fidelity;
mod px4;

use std::collections::BTreeMap;
use std::sync::Arc;

use nalgebra::{Point3, Vector3};

use super::dynamics::{Quad, Target, VehicleModel};
use super::geo::{self, GeoOrigin};
use super::params::ParamTable;
use super::version::autopilot_version;
use super::{Faults, SimConfig, SimTruth};
use crate::mav::dialect::{
    self, MavAutopilot, MavCmd, MavLandedState, MavModeFlag, MavParamType, MavResult, MavSeverity,
    MavState, MavSysStatusSensor, MavType, MavVtolState,
};
use crate::mav::params::{decode_value, encode_value};
use crate::mav::telemetry::Landed;
use crate::mav::{adapter, Autopilot, Flavour, FlightMode, MavMessage};

/// Message ids the sim can stream, with their default rates (Hz).
pub const STREAMS: [(u32, f64); 8] = [
    (1, 1.0),   // SYS_STATUS
    (245, 1.0), // EXTENDED_SYS_STATE
    (32, 30.0), // LOCAL_POSITION_NED
    (31, 30.0), // ATTITUDE_QUATERNION
    (30, 10.0), // ATTITUDE
    (33, 5.0),  // GLOBAL_POSITION_INT
    (24, 1.0),  // GPS_RAW_INT
    (242, 0.5), // HOME_POSITION
];
/// White noise on the reported position, 1-sigma, m (a mocap-grade estimate).
const POSITION_NOISE_M: f64 = 0.01;
/// Correlation time of the estimate's wander, s (a GNSS-aided EKF drifts over seconds).
const WANDER_TAU_S: f64 = 5.0;

/// What the two firmwares do differently, one implementation each: [`px4`] (PX4 v1.16) and
/// [`ardupilot`] (ArduCopter 4.5). The state machine in this file asks at each such point; the
/// state the rules need lives in [`SimAutopilot`].
trait Firmware: Sync {
    /// The mode at boot.
    fn boot_mode(&self) -> FlightMode;
    /// Streams beside [`STREAMS`], with their default rates (Hz).
    fn own_streams(&self) -> &'static [(u32, f64)];
    /// Whether the streams go out before anyone asks (else only at SET_MESSAGE_INTERVAL).
    fn streams_unasked(&self) -> bool;
    /// The result of a refused command.
    fn refusal(&self) -> MavResult;
    /// HEARTBEAT.autopilot.
    fn mav_autopilot(&self) -> MavAutopilot;
    /// The custom mode a DO_SET_MODE asks for.
    fn commanded_mode(&self, c: &dialect::COMMAND_LONG_DATA) -> u32;
    /// Below this battery percentage arming is refused.
    fn battery_low_pct(&self, params: &ParamTable) -> f64;
    /// The firmware's own reason not to arm now (after the common checks).
    fn pre_arm_failure(&self, ap: &SimAutopilot) -> Option<String>;
    /// A client's mode request, the firmware's checks: `Some(result)` answers it.
    fn check_mode(
        &self,
        ap: &mut SimAutopilot,
        mode: FlightMode,
        out: &mut Vec<MavMessage>,
    ) -> Option<MavResult>;
    /// A client's mode request was taken.
    fn mode_requested(&self, _ap: &mut SimAutopilot, _mode: FlightMode) {}
    /// The entry action of a mode, once `ap.mode` is set.
    fn entered(&self, _ap: &mut SimAutopilot, _previous: FlightMode) {}
    /// NAV_TAKEOFF's height above home (m), or the refusal.
    fn takeoff_height(
        &self,
        ap: &mut SimAutopilot,
        param7: f32,
        out: &mut Vec<MavMessage>,
    ) -> Result<f64, MavResult>;
    /// Whether NAV_TAKEOFF is taken while disarmed.
    fn takes_off_disarmed(&self) -> bool;
    /// A takeoff was accepted.
    fn takeoff_started(&self, _ap: &mut SimAutopilot) {}
    /// The takeoff reached its height.
    fn takeoff_done(&self, _ap: &mut SimAutopilot) {}
    /// DO_REPOSITION's mode change (the target is set by the caller).
    fn reposition(
        &self,
        ap: &mut SimAutopilot,
        c: &dialect::COMMAND_INT_DATA,
    ) -> Result<(), MavResult>;
    /// The vehicle was disarmed.
    fn disarmed(&self, _ap: &mut SimAutopilot) {}
    /// The landing descent, m/s.
    fn land_speed(&self, params: &ParamTable) -> f64;
    /// Seconds armed on the ground before disarming by itself: (never took off, landed).
    fn auto_disarm_s(&self, params: &ParamTable) -> (f64, f64);
    /// The firmware's own reactions to a silent companion, each cycle.
    fn failsafes(&self, ap: &mut SimAutopilot, out: &mut Vec<MavMessage>);
    /// Its geofence at (horizontal, up) metres from home: `Some((mode, terminate))` on a breach.
    fn fence_action(
        &self,
        params: &ParamTable,
        hor: f64,
        up: f64,
    ) -> Option<(Option<FlightMode>, bool)>;
    /// The vehicle model with the firmware's limit parameters.
    fn limits(&self, params: &ParamTable, model: VehicleModel) -> VehicleModel;
    /// What the controller tracks for a companion setpoint.
    fn offboard_target(&self, sp: &SetpointIn) -> Target {
        sp.target
    }
    /// SET_GPS_GLOBAL_ORIGIN.
    #[allow(deprecated)]
    fn set_origin(
        &self,
        ap: &mut SimAutopilot,
        o: &dialect::SET_GPS_GLOBAL_ORIGIN_DATA,
        out: &mut Vec<MavMessage>,
    );
    /// A HEARTBEAT from another system.
    fn heartbeat_from(&self, _ap: &mut SimAutopilot, _from: (u8, u8), _out: &mut Vec<MavMessage>) {}
    /// Whether it answers a PING request.
    fn answers_ping(&self) -> bool;
    /// Whether it sends TIMESYNC requests to learn its peer's clock.
    fn asks_timesync(&self) -> bool;
    /// An ODOMETRY's time on the boot clock as the firmware reads its `time_usec` (`None`: it
    /// times the message by its arrival), at boot time `boot_s`.
    fn odometry_stamp_s(&self, ap: &SimAutopilot, time_usec: u64, boot_s: f64) -> Option<f64>;
    /// Whether its STATUSTEXTs go out on the link now.
    fn sends_statustext(&self, ap: &SimAutopilot) -> bool;
    /// Whether SYS_STATUS carries PREARM_CHECK in present and enabled too (not only health).
    fn prearm_bit_present(&self) -> bool;
}

/// The rules of a flavour.
fn firmware(flavour: Flavour) -> &'static dyn Firmware {
    match flavour {
        Flavour::Px4 => &px4::Px4,
        Flavour::ArduPilot => &ardupilot::ArduCopter,
    }
}

/// How a flavour's vehicle flies with `params` set: its controller gains and limits, its lag
/// and its stray from the setpoints (what the simulated autopilot flies with).
pub fn vehicle_model(flavour: Flavour, params: &ParamTable) -> VehicleModel {
    firmware(flavour).limits(params, VehicleModel::default())
}

/// The shipped firmware file's parameters of `flavour` (firmware_params/), as
/// [`crate::sim::SimConfig::params`] takes them: a vehicle set up for swarmsign.
pub fn shipped_params(flavour: Flavour) -> Vec<(String, f64)> {
    crate::flight::firmware_params(flavour)
        .into_iter()
        .map(|e| (e.name, e.value))
        .collect()
}

/// How a flavour's vehicle flies with the shipped parameters over its defaults, as the SITL
/// runs applied them.
pub fn shipped_vehicle_model(flavour: Flavour) -> VehicleModel {
    let mut params = ParamTable::defaults(flavour);
    for (name, value) in shipped_params(flavour) {
        params.set(&name, value);
    }
    vehicle_model(flavour, &params)
}

/// The streams a flavour sends, with their default rates (Hz).
fn streams(flavour: Flavour) -> impl Iterator<Item = (u32, f64)> {
    STREAMS
        .into_iter()
        .chain(firmware(flavour).own_streams().iter().copied())
}
/// How long the autopilot has been up when the sim starts (s): its boot clock is not the
/// companion's (PX4 SITL's was 22 s ahead of swarmsign's bridge), so a stamp on the wrong clock
/// shows.
const BOOTED_BEFORE_S: f64 = 20.0;
/// Setpoints must keep coming at least this often to count as a stream (PX4: > 2 Hz).
const STREAM_GAP_S: f64 = 0.5;

/// A deterministic Gaussian source (Box-Muller over fastrand).
#[derive(Debug, Clone)]
pub struct Noise {
    rng: fastrand::Rng,
}

impl Noise {
    /// Seeded.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: fastrand::Rng::with_seed(seed),
        }
    }
    /// N(0, sigma^2).
    pub fn gauss(&mut self, sigma: f64) -> f64 {
        let u1 = self.rng.f64().max(1e-12);
        let u2 = self.rng.f64();
        sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
    fn vec3(&mut self, sigma: f64) -> Vector3<f64> {
        Vector3::new(self.gauss(sigma), self.gauss(sigma), self.gauss(sigma))
    }
}

/// What the companion last commanded through SET_POSITION_TARGET_LOCAL_NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetpointIn {
    /// Target built from the fields the type mask enables.
    pub target: Target,
    /// Raw type mask.
    pub type_mask: u16,
    /// Sim time of arrival, s.
    pub at: f64,
}

/// The simulated autopilot.
#[derive(Debug)]
pub struct SimAutopilot {
    /// Flavour adapter (the same encodings the companion uses).
    pub ap: Arc<dyn Autopilot>,
    /// Our ids.
    pub system_id: u8,
    /// Parameters.
    pub params: ParamTable,
    /// Vehicle model.
    pub model: VehicleModel,
    /// True vehicle state.
    pub quad: Quad,
    /// Current mode.
    pub mode: FlightMode,
    /// Armed.
    pub armed: bool,
    /// Faults in force.
    pub faults: Faults,
    /// Sim time now, s.
    pub now: f64,
    /// EKF origin set (ArduPilot GUIDED and PX4 Hold need it).
    pub origin_set: bool,
    /// How far the reported local z sits from the truth's frame (m): PX4 on vision height moves
    /// it by the altitude of an origin it is given ([`SimAutopilot::set_origin`]).
    frame_shift_z_m: f64,
    /// When the last heartbeat of type MAV_TYPE_GCS came (PX4 sends STATUSTEXT only then).
    gcs_heartbeat_at: Option<f64>,
    /// When a client set the first global origin (PX4's position checks settle after it).
    origin_set_at: Option<f64>,
    /// The peer's clock, learnt from TIMESYNC (PX4).
    peer_clock: super::peer_clock::PeerClock,
    /// PX4: the mode it returns to on disarming (the last a client asked for that allows
    /// arming).
    mode_after_disarm: FlightMode,
    /// Battery remaining, percent.
    pub battery_pct: f64,
    /// Extra acceleration (gust) and until when.
    pub external: (Vector3<f64>, f64),
    home: Point3<f64>,
    hold_point: Point3<f64>,
    takeoff_z: Option<f64>,
    setpoint: Option<SetpointIn>,
    stream_start: Option<f64>,
    setpoints_received: u64,
    guided_timed_out: bool,
    /// ArduPilot: when a HEARTBEAT last came from system SYSID_MYGCS, and whether the GCS
    /// failsafe has fired since.
    gcs_seen_at: Option<f64>,
    gcs_failsafe: bool,
    landed_since: Option<f64>,
    armed_at: Option<f64>,
    took_off: bool,
    fence_breached: bool,
    // Ordered maps: the streams go out in the same order every run (a seeded run is repeatable).
    intervals: BTreeMap<u32, f64>,
    next_due: BTreeMap<u32, f64>,
    next_heartbeat: f64,
    noise: Noise,
    /// Draws of the vehicle's stray (a stream of its own: the other noise is unchanged by it).
    stray_noise: Noise,
    ideal_vehicle: bool,
    wander_std_m: f64,
    /// The estimate's current offset from the truth (a Gauss-Markov process).
    wander_m: Vector3<f64>,
    /// External vision (mocap / VIO ODOMETRY) and what it makes of the estimate.
    vision: super::vision::Vision,
    /// The estimate's 1-sigma while vision decides it (m).
    vision_sigma_m: Option<f64>,
    geo: GeoOrigin,
    /// DO_CHANGE_SPEED's horizontal speed for the automatic modes, m/s.
    auto_speed_m_s: Option<f64>,
    /// RTL has reached home and descends (the mode stays RTL, as on both firmwares).
    rtl_descending: bool,
    events: Arc<Vec<String>>,
    boot_ms_offset: f64,
}

fn ack(cmd: MavCmd, result: MavResult, to: (u8, u8)) -> MavMessage {
    MavMessage::COMMAND_ACK(dialect::COMMAND_ACK_DATA {
        command: cmd,
        result,
        progress: 0,
        result_param2: 0,
        target_system: to.0,
        target_component: to.1,
    })
}

impl SimAutopilot {
    /// A vehicle on the ground, disarmed, in the flavour's default mode.
    pub fn new(cfg: &SimConfig) -> Self {
        let ap = adapter(cfg.flavour);
        let mut params = ParamTable::defaults(cfg.flavour);
        for (k, v) in &cfg.params {
            params.set(k, *v);
        }
        // Without GNSS aiding neither EKF has a geodetic origin until a client sets one.
        let origin_set = cfg.origin_set && super::vision::gnss_aiding(&params, cfg.flavour);
        let quad = Quad::new(cfg.ground_z_m);
        let home = quad.p;
        let mode = firmware(cfg.flavour).boot_mode();
        let intervals = streams(cfg.flavour)
            .filter(|_| firmware(cfg.flavour).streams_unasked())
            .map(|(id, hz)| (id, 1.0 / hz))
            .collect();
        Self {
            ap,
            system_id: cfg.system_id,
            params,
            model: cfg.model,
            quad,
            mode,
            armed: false,
            faults: cfg.faults.clone(),
            now: 0.0,
            origin_set,
            frame_shift_z_m: 0.0,
            gcs_heartbeat_at: None,
            origin_set_at: None,
            peer_clock: Default::default(),
            mode_after_disarm: mode,
            battery_pct: 100.0,
            external: (Vector3::zeros(), 0.0),
            home,
            hold_point: home,
            takeoff_z: None,
            setpoint: None,
            stream_start: None,
            setpoints_received: 0,
            guided_timed_out: false,
            gcs_seen_at: None,
            gcs_failsafe: false,
            landed_since: Some(0.0),
            armed_at: None,
            took_off: false,
            fence_breached: false,
            intervals,
            next_due: BTreeMap::new(),
            next_heartbeat: 0.0,
            noise: Noise::new(cfg.seed),
            stray_noise: Noise::new(cfg.seed ^ 0x5354_5241),
            ideal_vehicle: cfg.ideal_vehicle,
            wander_std_m: cfg.estimate_wander_m,
            // A GNSS-grade EKF is already off the truth when it boots: start the wander in its
            // stationary spread (a seeded draw of its own, so the sim's noise stream is unchanged).
            wander_m: Noise::new(cfg.seed ^ 0x5741_4e44).vec3(cfg.estimate_wander_m),
            vision: Default::default(),
            vision_sigma_m: None,
            geo: cfg.geo_origin,
            auto_speed_m_s: None,
            rtl_descending: false,
            events: Arc::new(Vec::new()),
            boot_ms_offset: BOOTED_BEFORE_S,
        }
    }

    fn flavour(&self) -> Flavour {
        self.ap.flavour()
    }

    /// This flavour's rules (a `'static` reference, so that they can take `self` mutably).
    fn fw(&self) -> &'static dyn Firmware {
        firmware(self.flavour())
    }

    fn event(&mut self, out: &mut Vec<MavMessage>, sev: MavSeverity, text: String) {
        tracing::info!("sim: {text}");
        if self.fw().sends_statustext(self) {
            out.push(crate::mav::statustext(sev, &text));
        }
        Arc::make_mut(&mut self.events).push(text);
    }

    /// Whether a ground station's heartbeat (MAV_TYPE_GCS) came within the last 3 s.
    fn gcs_heard(&self) -> bool {
        self.gcs_heartbeat_at.is_some_and(|t| self.now - t <= 3.0)
    }

    /// Switch mode (no checks), with the entry actions of the new mode.
    pub fn enter_mode(&mut self, mode: FlightMode) {
        let previous = self.mode;
        if mode != previous {
            tracing::debug!("sim: mode {previous:?} -> {mode:?}");
        }
        self.mode = mode;
        self.hold_point = self.quad.p;
        self.guided_timed_out = false;
        self.rtl_descending = false;
        self.fw().entered(self, previous);
        // Any change of mode cancels a takeoff in progress; re-selecting the same mode does not
        // (an ArduPilot GUIDED takeoff goes on if GUIDED is requested again).
        if mode != previous && mode != FlightMode::Takeoff {
            self.takeoff_z = None;
        }
    }

    fn setpoint_recent(&self) -> bool {
        let limit = self.params.get_or("COM_OF_LOSS_T", 1.0);
        self.setpoint.is_some_and(|sp| self.now - sp.at <= limit)
    }

    fn setpoint_stream_ok(&self, for_s: f64) -> bool {
        match (self.stream_start, &self.setpoint) {
            (Some(start), Some(sp)) => {
                self.now - sp.at <= STREAM_GAP_S && self.now - start >= for_s
            }
            _ => false,
        }
    }

    /// The landed state as the firmware reports it.
    pub fn landed(&self) -> Landed {
        if self.armed && self.takeoff_z.is_some() {
            Landed::Takeoff
        } else if self.quad.on_ground {
            Landed::OnGround
        } else if self.mode == FlightMode::Land || self.rtl_descending {
            Landed::Landing
        } else {
            Landed::InAir
        }
    }

    /// The result a refused command gets: PX4 answers TEMPORARILY_REJECTED (Commander.cpp), ArduPilot
    /// FAILED (GCS_Common.cpp `_set_mode_common`, arming and takeoff handlers).
    fn refusal(&self) -> MavResult {
        self.fw().refusal()
    }

    fn pre_arm_failure(&self) -> Option<String> {
        if self.faults.deny_arm {
            return Some("PreArm: simulated check failure".into());
        }
        let low = self.fw().battery_low_pct(&self.params);
        if self.battery_pct < low {
            return Some(format!(
                "PreArm: battery {:.0}% below {low:.0}%",
                self.battery_pct
            ));
        }
        match self.mode {
            FlightMode::Land | FlightMode::ReturnToLaunch | FlightMode::Mission => {
                Some(format!("PreArm: mode {} not armable", self.mode))
            }
            _ => self.fw().pre_arm_failure(self),
        }
    }

    // REQUEST_AUTOPILOT_CAPABILITIES is deprecated, but MAVSDK still sends it as a fallback.
    #[allow(deprecated)]
    fn handle_command(
        &mut self,
        c: &dialect::COMMAND_LONG_DATA,
        out: &mut Vec<MavMessage>,
    ) -> MavResult {
        use MavResult::*;
        match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let force = (c.param2 - 21196.0).abs() < 0.5;
                if c.param1 > 0.5 {
                    if self.armed {
                        return MAV_RESULT_ACCEPTED;
                    }
                    if let Some(why) = self.pre_arm_failure() {
                        if !force {
                            self.event(out, MavSeverity::MAV_SEVERITY_CRITICAL, why);
                            return self.refusal();
                        }
                    }
                    self.armed = true;
                    self.armed_at = Some(self.now);
                    self.took_off = false;
                    self.hold_point = self.quad.p;
                    self.event(out, MavSeverity::MAV_SEVERITY_INFO, "Armed".into());
                    MAV_RESULT_ACCEPTED
                } else {
                    if !self.armed {
                        return MAV_RESULT_ACCEPTED;
                    }
                    if !self.quad.on_ground && !force {
                        self.event(
                            out,
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            "Disarming denied: not landed".into(),
                        );
                        return self.refusal();
                    }
                    self.disarm(out, "Disarmed by command");
                    MAV_RESULT_ACCEPTED
                }
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                if (c.param1 as u32) & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as u32
                    == 0
                {
                    return MAV_RESULT_UNSUPPORTED;
                }
                let mode = self.ap.decode_mode(self.fw().commanded_mode(c));
                self.request_mode(mode, out)
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.request_takeoff(c.param7, out),
            MavCmd::MAV_CMD_NAV_LAND => {
                if !self.armed {
                    return self.refusal();
                }
                self.enter_mode(FlightMode::Land);
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                if !self.armed {
                    return self.refusal();
                }
                self.enter_mode(FlightMode::ReturnToLaunch);
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = c.param1 as u32;
                let Some((_, default_hz)) = streams(self.flavour()).find(|(i, _)| *i == id) else {
                    return MAV_RESULT_DENIED;
                };
                let us = c.param2;
                if us < -0.5 {
                    self.intervals.remove(&id);
                } else if us.abs() < 0.5 {
                    self.intervals.insert(id, 1.0 / default_hz);
                } else {
                    self.intervals.insert(id, (us as f64 / 1e6).max(0.005));
                }
                self.next_due.remove(&id);
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_CHANGE_SPEED => self.change_speed(c.param1, c.param2),
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                out.push(self.version());
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = c.param1 as u32;
                match self.requested_message(id) {
                    Some(m) => {
                        out.push(m);
                        MAV_RESULT_ACCEPTED
                    }
                    None => MAV_RESULT_DENIED,
                }
            }
            // MAV_CMD_DO_SET_GLOBAL_ORIGIN, SET_GPS_GLOBAL_ORIGIN's successor, is handled by
            // neither PX4 v1.16 nor ArduPilot 4.5: it falls to UNSUPPORTED below.
            MavCmd::MAV_CMD_DO_SET_HOME if c.param1 > 0.5 => {
                if !self.has_global_position() {
                    return self.refusal();
                }
                self.home = self.quad.p;
                MAV_RESULT_ACCEPTED
            }
            _ => MAV_RESULT_UNSUPPORTED,
        }
    }

    /// DO_CHANGE_SPEED: type 0 / 1 (air / ground speed) sets the automatic modes' horizontal
    /// speed; -1 keeps it; other types (climb / descent) are not modelled.
    fn change_speed(&mut self, speed_type: f32, m_s: f32) -> MavResult {
        if !(speed_type.round() == 0.0 || speed_type.round() == 1.0) {
            return MavResult::MAV_RESULT_UNSUPPORTED;
        }
        if m_s > 0.0 {
            self.auto_speed_m_s = Some(m_s as f64);
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// DO_REPOSITION (COMMAND_INT, as MAVSDK's goto_location sends it): fly to a global point.
    /// PX4 holds there in AUTO.LOITER; ArduPilot flies there in GUIDED (param2 bit 0 asks for the
    /// mode change).
    // The *_INT frames are deprecated synonyms that older clients still send.
    #[allow(deprecated)]
    fn reposition(&mut self, c: &dialect::COMMAND_INT_DATA) -> MavResult {
        use dialect::MavFrame::*;
        if !self.armed || self.quad.on_ground {
            return self.refusal();
        }
        let (lat, lon) = (c.x as f64 / 1e7, c.y as f64 / 1e7);
        let home_amsl = self.geo.to_global(&self.home).2;
        let alt_amsl = match c.frame {
            MAV_FRAME_GLOBAL | MAV_FRAME_GLOBAL_INT => c.z as f64,
            MAV_FRAME_GLOBAL_RELATIVE_ALT | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => {
                home_amsl + c.z as f64
            }
            _ => return MavResult::MAV_RESULT_UNSUPPORTED,
        };
        let target = self.geo.to_local(lat, lon, alt_amsl);
        if c.param1 > 0.0 {
            self.auto_speed_m_s = Some(c.param1 as f64);
        }
        if let Err(refused) = self.fw().reposition(self, c) {
            return refused;
        }
        self.hold_point = target;
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn version(&self) -> MavMessage {
        autopilot_version(
            self.flavour(),
            0x5357_0000_0000_0000 | self.system_id as u64,
        )
    }

    /// What MAV_CMD_REQUEST_MESSAGE answers: any stream, the heartbeat, AUTOPILOT_VERSION, and
    /// GPS_GLOBAL_ORIGIN once the origin is set (refused before, as both firmwares do).
    fn requested_message(&mut self, id: u32) -> Option<MavMessage> {
        match id {
            0 => Some(self.heartbeat()),
            148 => Some(self.version()),
            49 if self.origin_set => Some(geo::gps_global_origin(
                &self.announced_origin(),
                self.time_boot_ms() as u64 * 1000,
            )),
            _ => self.stream_message(id),
        }
    }

    /// A mode change by command (preconditions checked).
    fn request_mode(&mut self, mode: FlightMode, out: &mut Vec<MavMessage>) -> MavResult {
        if let Some(answer) = self.fw().check_mode(self, mode, out) {
            return answer;
        }
        // A mission needs an armed vehicle (and a mission, which the sim does not model).
        if mode == FlightMode::Mission && !self.armed {
            return self.refusal();
        }
        self.fw().mode_requested(self, mode);
        self.enter_mode(mode);
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn request_takeoff(&mut self, param7: f32, out: &mut Vec<MavMessage>) -> MavResult {
        let armed_ok = self.armed || self.fw().takes_off_disarmed();
        if !armed_ok || !self.quad.on_ground {
            self.event(
                out,
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Takeoff denied: disarmed or already flying".into(),
            );
            return self.refusal();
        }
        let alt = match self.fw().takeoff_height(self, param7, out) {
            Ok(alt) if alt > 0.0 => alt,
            Ok(_) => return self.refusal(), // NaN or not above home
            Err(refused) => return refused,
        };
        let z = self.home.z - alt;
        self.fw().takeoff_started(self);
        self.takeoff_z = Some(z);
        self.hold_point = Point3::new(self.quad.p.x, self.quad.p.y, z);
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn disarm(&mut self, out: &mut Vec<MavMessage>, why: &str) {
        self.armed = false;
        self.armed_at = None;
        self.takeoff_z = None;
        self.event(out, MavSeverity::MAV_SEVERITY_INFO, why.to_owned());
        self.fw().disarmed(self);
    }

    fn handle_setpoint(&mut self, s: &dialect::SET_POSITION_TARGET_LOCAL_NED_DATA) {
        if s.coordinate_frame != dialect::MavFrame::MAV_FRAME_LOCAL_NED {
            return; // the sim (like the companion) uses LOCAL_NED only
        }
        let m = s.type_mask.bits();
        // Setpoints are in the reported frame, which a PX4 re-origin may have moved.
        let pos = (m & 0b111 == 0)
            .then(|| Point3::new(s.x as f64, s.y as f64, s.z as f64 - self.frame_shift_z_m));
        let vel = if m & 0b111000 == 0 {
            Vector3::new(s.vx as f64, s.vy as f64, s.vz as f64)
        } else {
            Vector3::zeros()
        };
        let acc = if m & 0b111000000 == 0 {
            Vector3::new(s.afx as f64, s.afy as f64, s.afz as f64)
        } else {
            Vector3::zeros()
        };
        let yaw = (m & 0x0400 == 0).then_some(s.yaw as f64);
        let fresh = self
            .setpoint
            .is_some_and(|sp| self.now - sp.at <= STREAM_GAP_S);
        if !fresh || self.stream_start.is_none() {
            self.stream_start = Some(self.now);
        }
        self.setpoints_received += 1;
        self.guided_timed_out = false;
        self.setpoint = Some(SetpointIn {
            target: Target {
                position: pos,
                velocity: vel,
                acceleration: acc,
                yaw,
                vz_override: None,
            },
            type_mask: m,
            at: self.now,
        });
    }

    /// The origin the autopilot announces: the sim's own, plus PX4's frame shift.
    fn announced_origin(&self) -> GeoOrigin {
        GeoOrigin {
            alt_amsl_m: self.geo.alt_amsl_m + self.frame_shift_z_m,
            ..self.geo
        }
    }

    fn param_value(&self, i: usize) -> Option<MavMessage> {
        let p = self.params.by_index(i)?;
        let mut id = [0u8; 16];
        id[..p.name.len()].copy_from_slice(p.name.as_bytes());
        Some(MavMessage::PARAM_VALUE(dialect::PARAM_VALUE_DATA {
            param_value: encode_value(p.value, p.param_type, self.ap.param_encoding()),
            param_count: self.params.len() as u16,
            param_index: i as u16,
            param_id: id.into(),
            param_type: p.param_type,
        }))
    }

    /// Handle one incoming message from (system, component); returns the replies.
    // SET_MODE and SET_GPS_GLOBAL_ORIGIN are deprecated but still sent by GCSs and scripts.
    #[allow(deprecated)]
    pub fn handle(&mut self, from: (u8, u8), msg: &MavMessage) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let for_us = |t: u8| t == 0 || t == self.system_id;
        match msg {
            MavMessage::COMMAND_LONG(c) if for_us(c.target_system) => {
                let r = self.handle_command(c, &mut out);
                out.insert(0, ack(c.command, r, from));
            }
            MavMessage::COMMAND_INT(c) if for_us(c.target_system) => {
                let r = match c.command {
                    MavCmd::MAV_CMD_DO_REPOSITION => self.reposition(c),
                    MavCmd::MAV_CMD_DO_CHANGE_SPEED => self.change_speed(c.param1, c.param2),
                    _ => MavResult::MAV_RESULT_UNSUPPORTED,
                };
                out.insert(0, ack(c.command, r, from));
            }
            // PX4 answers a PING request (target 0/0) addressed back to its sender; ArduPilot
            // ignores PING.
            MavMessage::PING(p) if p.target_system == 0 && self.fw().answers_ping() => {
                out.push(MavMessage::PING(dialect::PING_DATA {
                    time_usec: p.time_usec,
                    seq: p.seq,
                    target_system: from.0,
                    target_component: from.1,
                }));
            }
            MavMessage::SET_MODE(m) if for_us(m.target_system) => {
                let mode = self.ap.decode_mode(m.custom_mode);
                self.request_mode(mode, &mut out);
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) if for_us(s.target_system) => {
                self.handle_setpoint(s);
            }
            MavMessage::HEARTBEAT(h) => {
                if h.mavtype == MavType::MAV_TYPE_GCS {
                    self.gcs_heartbeat_at = Some(self.now);
                }
                self.fw().heartbeat_from(self, from, &mut out);
            }
            MavMessage::ODOMETRY(o) => {
                let boot_s = self.boot_s();
                let stamp_s = self.fw().odometry_stamp_s(self, o.time_usec, boot_s);
                let arrival = super::vision::Arrival {
                    now_s: self.now,
                    boot_s,
                    stamp_s,
                    velocity_m_s: self.quad.v,
                };
                self.vision
                    .accept(o, &arrival, &self.params, self.flavour());
            }
            // Both firmwares answer a TIMESYNC request with their boot clock (ns).
            MavMessage::TIMESYNC(t) if t.tc1 == 0 && for_us(t.target_system) => {
                out.push(MavMessage::TIMESYNC(dialect::TIMESYNC_DATA {
                    tc1: (self.boot_s() * 1e9) as i64,
                    ts1: t.ts1,
                    target_system: from.0,
                    target_component: from.1,
                }));
            }
            // An answer to our own request (PX4 learns its peer's clock from them).
            MavMessage::TIMESYNC(t) if t.tc1 != 0 => {
                let boot_s = self.boot_s();
                self.peer_clock.answer(t, boot_s);
            }
            MavMessage::SET_GPS_GLOBAL_ORIGIN(o) if for_us(o.target_system) => {
                self.fw().set_origin(self, o, &mut out);
            }
            MavMessage::PARAM_REQUEST_READ(r) if for_us(r.target_system) => {
                let idx = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                } else {
                    let name = crate::mav::params::id_to_string(&r.param_id[..]);
                    self.params.find(&name).map(|(i, _)| i)
                };
                out.extend(idx.and_then(|i| self.param_value(i)));
            }
            MavMessage::PARAM_REQUEST_LIST(r) if for_us(r.target_system) => {
                out.extend((0..self.params.len()).filter_map(|i| self.param_value(i)));
            }
            MavMessage::PARAM_SET(s) if for_us(s.target_system) => {
                let name = crate::mav::params::id_to_string(&s.param_id[..]);
                if let Some((i, p)) = self.params.find(&name) {
                    let t = p.param_type;
                    // Decode with the parameter's own type, as the firmware does.
                    let v = decode_value(s.param_value, t, self.ap.param_encoding());
                    self.params.set(&name, v);
                    out.extend(self.param_value(i));
                }
            }
            _ => {}
        }
        out
    }

    fn heartbeat(&self) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        if matches!(
            self.mode,
            FlightMode::Offboard
                | FlightMode::Hold
                | FlightMode::Takeoff
                | FlightMode::Land
                | FlightMode::ReturnToLaunch
                | FlightMode::Mission
        ) {
            base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
                | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        } else {
            base |= MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        }
        MavMessage::HEARTBEAT(dialect::HEARTBEAT_DATA {
            custom_mode: self.ap.encode_mode(self.mode).unwrap_or(0),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: self.fw().mav_autopilot(),
            base_mode: base,
            system_status: if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }

    /// The firmware's boot clock (s): it had been up [`BOOTED_BEFORE_S`] when the sim started,
    /// and keeps real time but for a slow spell ([`super::SlowClock`]).
    pub(super) fn boot_s(&self) -> f64 {
        let lost = self.faults.slow_clock.map_or(0.0, |c| c.lost_s(self.now));
        self.now + self.boot_ms_offset - lost
    }

    fn time_boot_ms(&self) -> u32 {
        (self.boot_s() * 1000.0) as u32
    }

    fn stream_message(&mut self, id: u32) -> Option<MavMessage> {
        let t = self.time_boot_ms();
        Some(match id {
            1 => {
                let volts = 14.0 + 2.8 * self.battery_pct / 100.0; // 4S LiPo, 3.5 .. 4.2 V/cell
                let (sensors, health) = self.sensor_bits();
                MavMessage::SYS_STATUS(dialect::SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: health,
                    load: 300,
                    voltage_battery: (volts * 1000.0) as u16,
                    current_battery: if self.armed { 1200 } else { 50 },
                    battery_remaining: self.battery_pct.round() as i8,
                    ..Default::default()
                })
            }
            245 => MavMessage::EXTENDED_SYS_STATE(dialect::EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: match self.landed() {
                    Landed::OnGround => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                    Landed::InAir => MavLandedState::MAV_LANDED_STATE_IN_AIR,
                    Landed::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                    Landed::Landing => MavLandedState::MAV_LANDED_STATE_LANDING,
                    Landed::Undefined => MavLandedState::MAV_LANDED_STATE_UNDEFINED,
                },
            }),
            32 => {
                let mut p = self.quad.p.coords + self.wander_m + self.noise.vec3(POSITION_NOISE_M);
                p.z += self.frame_shift_z_m;
                let v = self.quad.v + self.noise.vec3(0.02);
                MavMessage::LOCAL_POSITION_NED(dialect::LOCAL_POSITION_NED_DATA {
                    time_boot_ms: t,
                    x: p.x as f32,
                    y: p.y as f32,
                    z: p.z as f32,
                    vx: v.x as f32,
                    vy: v.y as f32,
                    vz: v.z as f32,
                })
            }
            31 => {
                let n = self.noise.vec3(0.002);
                let q = self.quad.q * nalgebra::UnitQuaternion::from_scaled_axis(n);
                let r = self.quad.rates;
                MavMessage::ATTITUDE_QUATERNION(dialect::ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: t,
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: r.x as f32,
                    pitchspeed: r.y as f32,
                    yawspeed: r.z as f32,
                    ..Default::default()
                })
            }
            33 if self.has_global_position() => geo::global_position_int(
                &self.geo,
                &self.quad.p,
                &self.quad.v,
                self.quad.q.euler_angles().2,
                self.home.z,
                t,
            ),
            24 if self.has_global_position() => geo::gps_raw_int(
                &self.geo,
                &self.quad.p,
                &self.quad.v,
                (POSITION_NOISE_M.powi(2) + self.wander_std_m.powi(2)).sqrt(),
                t as u64 * 1000,
            ),
            242 if self.has_global_position() => {
                let local = self.home + Vector3::z() * self.frame_shift_z_m;
                geo::home_position(&self.geo, &self.home, &local, t as u64 * 1000)
            }
            230 if self.fw().own_streams().iter().any(|(id, _)| *id == 230) => {
                let sigma = self
                    .vision_sigma_m
                    .unwrap_or((POSITION_NOISE_M.powi(2) + self.wander_std_m.powi(2)).sqrt())
                    as f32;
                MavMessage::ESTIMATOR_STATUS(dialect::ESTIMATOR_STATUS_DATA {
                    time_usec: t as u64 * 1000,
                    pos_horiz_accuracy: sigma,
                    pos_vert_accuracy: sigma,
                    ..Default::default()
                })
            }
            30 => {
                let (roll, pitch, yaw) = self.quad.q.euler_angles();
                let r = self.quad.rates;
                MavMessage::ATTITUDE(dialect::ATTITUDE_DATA {
                    time_boot_ms: t,
                    roll: roll as f32,
                    pitch: pitch as f32,
                    yaw: yaw as f32,
                    rollspeed: r.x as f32,
                    pitchspeed: r.y as f32,
                    yawspeed: r.z as f32,
                })
            }
            _ => return None,
        })
    }

    /// A global position exists once the EKF has an origin: at boot with GNSS aiding, otherwise
    /// after SET_GPS_GLOBAL_ORIGIN. Home follows at once, as both firmwares set it by themselves
    /// once there is a global position (PX4 Commander, ArduCopter `update_home_from_EKF`).
    fn has_global_position(&self) -> bool {
        self.origin_set
    }

    /// SYS_STATUS sensor bits: (present = enabled, health). Health carries PREARM_CHECK while
    /// arming would pass, which MAVSDK reads as `is_armable`; PX4 sets it in health only,
    /// ArduPilot in all three fields.
    fn sensor_bits(&self) -> (MavSysStatusSensor, MavSysStatusSensor) {
        use MavSysStatusSensor as S;
        let mut present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S::MAV_SYS_STATUS_SENSOR_3D_MAG
            | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | S::MAV_SYS_STATUS_AHRS
            | S::MAV_SYS_STATUS_SENSOR_BATTERY;
        if self.has_global_position() {
            present |= S::MAV_SYS_STATUS_SENSOR_GPS;
        }
        let armable = self.armed || self.pre_arm_failure().is_none();
        if self.fw().prearm_bit_present() {
            present |= S::MAV_SYS_STATUS_PREARM_CHECK;
        }
        let mut health = present;
        health.set(S::MAV_SYS_STATUS_PREARM_CHECK, armable);
        (present, health)
    }

    /// The target of the current mode.
    fn target(&mut self) -> Target {
        let hold = Target {
            position: Some(self.hold_point),
            ..Default::default()
        };
        match self.mode {
            FlightMode::Offboard => {
                if let Some(z) = self.takeoff_z {
                    // ArduPilot GUIDED takeoff: climb at the takeoff speed to the target height.
                    let mut t = hold;
                    t.position = Some(Point3::new(self.hold_point.x, self.hold_point.y, z));
                    return t;
                }
                match (&self.setpoint, self.guided_timed_out) {
                    (Some(sp), false) => self.fw().offboard_target(sp),
                    _ => hold,
                }
            }
            FlightMode::Takeoff => {
                let mut t = hold;
                t.vz_override = Some(
                    -self
                        .params
                        .get_or("MPC_TKO_SPEED", 1.5)
                        .min((self.quad.p.z - self.takeoff_z.unwrap_or(self.quad.p.z)).max(0.2)),
                );
                t.position = Some(Point3::new(
                    self.hold_point.x,
                    self.hold_point.y,
                    self.quad.p.z,
                ));
                t
            }
            FlightMode::Land => Target {
                position: Some(Point3::new(
                    self.hold_point.x,
                    self.hold_point.y,
                    self.quad.p.z,
                )),
                vz_override: Some(self.land_speed()),
                ..Default::default()
            },
            // Over home the descent stays in RTL (both firmwares land inside the mode).
            FlightMode::ReturnToLaunch if self.rtl_descending => Target {
                position: Some(Point3::new(self.home.x, self.home.y, self.quad.p.z)),
                vz_override: Some(self.land_speed()),
                ..Default::default()
            },
            FlightMode::ReturnToLaunch => Target {
                position: Some(Point3::new(
                    self.home.x,
                    self.home.y,
                    self.quad.p.z.min(self.home.z - 1.0),
                )),
                ..Default::default()
            },
            _ => hold,
        }
    }

    fn land_speed(&self) -> f64 {
        self.fw().land_speed(&self.params)
    }

    /// The firmware's own reactions, in the order it runs them each cycle.
    fn failsafes(&mut self, out: &mut Vec<MavMessage>) {
        self.fw().failsafes(self, out);
        self.geofence(out);
        self.takeoff_progress(out);
        self.landing_and_auto_disarm(out);
        // RTL: over home, descend (still in RTL).
        if self.mode == FlightMode::ReturnToLaunch
            && !self.rtl_descending
            && (self.quad.p - self.home).xy().norm() < 0.3
            && self.quad.v.norm() < 0.3
        {
            self.rtl_descending = true;
        }
    }

    /// The firmware's own geofence (PX4 GF_*, ArduPilot FENCE_*): one event per breach.
    fn geofence(&mut self, out: &mut Vec<MavMessage>) {
        if self.armed && !self.quad.on_ground {
            let d = self.quad.p - self.home;
            let hor = d.xy().norm();
            let up = -d.z;
            let action = self.fw().fence_action(&self.params, hor, up);
            match action {
                Some((mode, terminate)) if !self.fence_breached => {
                    self.fence_breached = true;
                    self.event(
                        out,
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Geofence breached".into(),
                    );
                    if terminate {
                        self.disarm(out, "Flight termination");
                    } else if let Some(m) = mode {
                        self.enter_mode(m);
                    }
                }
                None => self.fence_breached = false,
                _ => {}
            }
        }
    }

    /// The autopilot's takeoff: done at the target height (PX4 then holds in AUTO.LOITER).
    fn takeoff_progress(&mut self, out: &mut Vec<MavMessage>) {
        if let Some(z) = self.takeoff_z {
            if (self.quad.p.z - z).abs() < 0.15 && self.armed {
                self.takeoff_z = None;
                self.took_off = true;
                self.hold_point = Point3::new(self.quad.p.x, self.quad.p.y, z);
                self.fw().takeoff_done(self);
                self.event(
                    out,
                    MavSeverity::MAV_SEVERITY_INFO,
                    "Takeoff complete".into(),
                );
            }
        }
    }

    /// Auto-disarm after landing, and when armed on the ground without taking off.
    fn landing_and_auto_disarm(&mut self, out: &mut Vec<MavMessage>) {
        let now = self.now;
        if self.quad.on_ground && self.armed {
            if !self.took_off && self.takeoff_z.is_none() && self.quad.p.z >= self.home.z - 1e-6 {
                // Armed on the ground without taking off: PX4 COM_DISARM_PRFLT / ArduPilot DISARM_DELAY.
                let limit = self.fw().auto_disarm_s(&self.params).0;
                let since = self.armed_at.unwrap_or(now);
                let moving_up = self.mode == FlightMode::Offboard
                    && self.setpoint.is_some_and(|s| {
                        s.target.position.is_some_and(|p| p.z < self.home.z - 0.1)
                    });
                if limit > 0.0 && now - since > limit && !moving_up {
                    self.disarm(out, "Disarmed: no takeoff");
                }
            } else if self.took_off {
                let since = *self.landed_since.get_or_insert(now);
                let limit = self.fw().auto_disarm_s(&self.params).1;
                if now - since > limit {
                    // ArduPilot stays in LAND, which is not armable; PX4 changes mode in disarm.
                    self.disarm(out, "Landed, disarmed");
                    self.took_off = false;
                }
            }
        } else if !self.quad.on_ground {
            self.landed_since = None;
            self.took_off = true;
        }
    }

    fn apply_faults(&mut self, out: &mut Vec<MavMessage>) {
        let now = self.now;
        if let Some((at, mode)) = self.faults.pilot_mode_switch {
            if now >= at {
                self.faults.pilot_mode_switch = None;
                self.enter_mode(mode);
                self.event(
                    out,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    format!("Pilot took over: {mode}"),
                );
            }
        }
        if let Some((at, pct)) = self.faults.battery_drop {
            if now >= at {
                self.faults.battery_drop = None;
                self.battery_pct = pct;
                self.event(
                    out,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    format!("Battery dropped to {pct:.0}%"),
                );
            }
        }
    }

    /// Advance by `dt` and return the messages due (telemetry, events).
    pub fn tick(&mut self, dt: f64) -> Vec<MavMessage> {
        let mut out = Vec::new();
        self.now += dt;
        self.apply_faults(&mut out);
        self.failsafes(&mut out);
        self.physics(dt);
        self.telemetry_due(&mut out);
        out
    }

    /// The vehicle flies `dt` towards the mode's target, with the firmware's speed and tilt
    /// limits, and the battery drains.
    fn physics(&mut self, dt: f64) {
        let target = self.target();
        let ext = if self.now < self.external.1 {
            self.external.0
        } else {
            Vector3::zeros()
        };
        let mut model = self.fw().limits(&self.params, self.model);
        // DO_CHANGE_SPEED applies to the automatic modes, not to the companion's setpoints.
        if let Some(v) = self
            .auto_speed_m_s
            .filter(|_| self.mode != FlightMode::Offboard)
        {
            model.vel_hor_max = model.vel_hor_max.min(v);
        }
        if self.ideal_vehicle {
            model.stray = Default::default();
        }
        let thrust = self.armed && !(self.quad.on_ground && self.target_keeps_on_ground(&target));
        self.quad.estimate_error = self.wander_m;
        if !self.quad.on_ground {
            let kick = self.stray_noise.vec3(1.0);
            self.quad.stray_m = model.stray.step(self.quad.stray_m, dt, kick);
        }
        self.quad.step(
            &model,
            &target,
            dt,
            thrust || (self.armed && !self.quad.on_ground),
            ext,
        );
        if self.armed {
            // About 20 minutes of hover on a full pack.
            self.battery_pct = (self.battery_pct - dt * 100.0 / 1200.0).max(0.0);
        }
        let flavour = self.flavour();
        let noise = &mut self.noise;
        let estimate = self.vision.step(
            &self.params,
            flavour,
            &self.quad.p.coords,
            self.now,
            dt,
            || noise.vec3(1.0),
        );
        self.vision_sigma_m = match estimate {
            super::vision::Estimate::External { error_m, sigma_m } => {
                self.wander_m = error_m;
                Some(sigma_m)
            }
            super::vision::Estimate::Own => None,
        };
        if self.vision_sigma_m.is_none() && self.wander_std_m > 0.0 {
            // First-order Gauss-Markov: stationary 1-sigma wander_std_m, correlation WANDER_TAU_S.
            let a = dt / WANDER_TAU_S;
            let kick = self.noise.vec3(self.wander_std_m * (2.0 * a).sqrt());
            self.wander_m = self.wander_m * (1.0 - a) + kick;
        }
    }

    /// The heartbeat (1 Hz), TIMESYNC requests where the firmware sends them, and the streams
    /// whose interval has come round.
    fn telemetry_due(&mut self, out: &mut Vec<MavMessage>) {
        if self.fw().asks_timesync() {
            let boot_s = self.boot_s();
            out.extend(
                self.peer_clock
                    .request_due(boot_s)
                    .map(MavMessage::TIMESYNC),
            );
        }
        // Heartbeat at 1 Hz unless the fault stops it.
        let hb_stopped = self.faults.heartbeat_stop_at.is_some_and(|t| self.now >= t);
        if self.now >= self.next_heartbeat {
            self.next_heartbeat = self.now + 1.0;
            if !hb_stopped {
                out.push(self.heartbeat());
            }
        }
        let ids: Vec<(u32, f64)> = self.intervals.iter().map(|(k, v)| (*k, *v)).collect();
        for (id, period) in ids {
            let due = *self.next_due.get(&id).unwrap_or(&self.now);
            if self.now + 1e-9 >= due {
                self.next_due
                    .insert(id, due.max(self.now - period) + period);
                if let Some(m) = self.stream_message(id) {
                    out.push(m);
                }
            }
        }
    }

    fn target_keeps_on_ground(&self, t: &Target) -> bool {
        if t.vz_override.is_some_and(|v| v < 0.0) {
            return false;
        }
        match t.position {
            Some(p) => {
                p.z >= self.quad.ground_z - 0.05
                    && t.velocity.z >= -0.05
                    && t.acceleration.z >= -0.05
            }
            None => t.velocity.z >= -0.05 && t.acceleration.z >= -0.05,
        }
    }

    /// The true state for tests.
    pub fn truth(&self) -> SimTruth {
        SimTruth {
            time_s: self.now,
            position_m: self.quad.p,
            velocity_m_s: self.quad.v,
            acceleration_m_s2: self.quad.a,
            attitude: self.quad.q,
            armed: self.armed,
            mode: self.mode,
            landed: self.landed(),
            battery_pct: self.battery_pct,
            setpoints_received: self.setpoints_received,
            last_setpoint: self.setpoint,
            origin_set: self.origin_set,
            events: self.events.clone(),
            vision_rejected: self.vision.rejected,
        }
    }

    /// Parameter type by name (for the handle's direct set).
    pub fn param_type(&self, name: &str) -> Option<MavParamType> {
        self.params.find(name).map(|(_, p)| p.param_type)
    }
}

#[cfg(test)]
mod tests {
    //! The firmware behaviours that third-party clients (MAVSDK, QGroundControl) rely on, driven
    //! in-process: no sockets, the sim clock stepped by hand.
    use super::*;

    const GCS: (u8, u8) = (245, 190);

    fn sim(flavour: Flavour) -> SimAutopilot {
        SimAutopilot::new(&SimConfig::new(flavour))
    }

    fn run(ap: &mut SimAutopilot, seconds: f64) -> Vec<MavMessage> {
        (0..(seconds * 100.0).round() as usize)
            .flat_map(|_| ap.tick(0.01))
            .collect()
    }

    fn command(
        ap: &mut SimAutopilot,
        command: MavCmd,
        p: [f32; 7],
    ) -> (MavResult, Vec<MavMessage>) {
        let c = crate::mav::CommandSpec::new(command, p).command_long((1, 1), 0);
        let mut out = ap.handle(GCS, &c);
        let MavMessage::COMMAND_ACK(a) = out.remove(0) else {
            panic!("the ack comes first")
        };
        (a.result, out)
    }

    fn setpoint(ap: &mut SimAutopilot, x: f32, y: f32, z: f32) {
        ap.handle(
            GCS,
            &MavMessage::SET_POSITION_TARGET_LOCAL_NED(
                dialect::SET_POSITION_TARGET_LOCAL_NED_DATA {
                    x,
                    y,
                    z,
                    coordinate_frame: dialect::MavFrame::MAV_FRAME_LOCAL_NED,
                    type_mask: dialect::PositionTargetTypemask::from_bits_truncate(0x0DF8),
                    target_system: 1,
                    target_component: 1,
                    ..Default::default()
                },
            ),
        );
    }

    /// How the vehicle follows a reference `plan(t)` = (position offset from where it hovers,
    /// velocity, acceleration) streamed at 20 Hz for `seconds` (PX4's type mask 0x0800): the
    /// largest distance from the plan after the first `settle_s`, and the time shift of the plan
    /// that best fits the true path (s).
    fn follow(
        flavour: Flavour,
        params: &[(impl AsRef<str>, f64)],
        plan: impl Fn(f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>),
        seconds: f64,
        settle_s: f64,
        ideal_vehicle: bool,
    ) -> Followed {
        let mut ap = airborne(flavour);
        ap.ideal_vehicle = ideal_vehicle;
        for (name, value) in params {
            ap.params.set(name.as_ref(), *value);
        }
        let origin = ap.quad.p;
        let at = |t: f64| {
            let (p, v, a) = plan(t);
            (origin + p, v, a)
        };
        let mut truth = Vec::new();
        for i in 0..(seconds * 100.0) as usize {
            let t = i as f64 * 0.01;
            if i % 5 == 0 {
                let (p, v, a) = at(t);
                let sp = crate::mav::vehicle::Setpoint {
                    position_m: p,
                    velocity_m_s: v,
                    acceleration_m_s2: a,
                    yaw_rad: 0.0,
                };
                ap.handle(
                    GCS,
                    &crate::mav::vehicle::setpoint_message(&sp, 0x0800, (1, 1), 0),
                );
                if i == 20 && flavour == Flavour::Px4 {
                    ap.request_mode(FlightMode::Offboard, &mut Vec::new());
                }
            }
            ap.tick(0.01);
            truth.push((t, ap.quad.p));
        }
        assert_eq!(ap.mode, FlightMode::Offboard);
        let settled = &truth[(settle_s * 100.0) as usize..];
        let worst = settled
            .iter()
            .map(|(t, p)| (p - at(*t).0).norm())
            .fold(0.0, f64::max);
        let rms_at = |shift: f64| {
            let e: Vec<f64> = settled
                .iter()
                .map(|(t, p)| (p - at(t - shift).0).norm_squared())
                .collect();
            (e.iter().sum::<f64>() / e.len() as f64).sqrt()
        };
        let lag = (0..=100)
            .map(|k| k as f64 * 0.01)
            .min_by(|a, b| rms_at(*a).total_cmp(&rms_at(*b)))
            .expect("shifts");
        Followed {
            worst_m: worst,
            lag_s: lag,
            rms_at_lag_m: rms_at(lag),
        }
    }

    /// How the vehicle followed a plan: its worst distance from the setpoint, the time shift of
    /// least RMS, and the RMS at that shift.
    struct Followed {
        worst_m: f64,
        lag_s: f64,
        rms_at_lag_m: f64,
    }

    /// A 0.75 m vertical circle in 8 s, streamed for two laps: the script PX4 v1.16 SIH was
    /// measured on. The lag of the vehicle's path.
    fn circle(
        flavour: Flavour,
        params: &[(impl AsRef<str>, f64)],
        ideal_vehicle: bool,
    ) -> Followed {
        let (r, w) = (0.375, std::f64::consts::TAU / 8.0);
        let plan = |t: f64| {
            let (c, s) = ((w * t).cos(), (w * t).sin());
            (
                Vector3::new(r * (c - 1.0), 0.0, r * s),
                Vector3::new(-r * w * s, 0.0, r * w * c),
                Vector3::new(-r * w * w * c, 0.0, -r * w * w * s),
            )
        };
        follow(flavour, params, plan, 24.0, 8.0, ideal_vehicle)
    }

    /// With the shipped parameters, the firmware strayed from the setpoints by this much RMS
    /// (3D) once its lag and gain per axis were taken out (tools/sitl/response.py, SITL run 5,
    /// docs/sitl/): PX4 v1.16 SIH on the vision bridge 0.092-0.099 m (one_square, messages,
    /// send), ArduCopter 4.5.7 0.022-0.034 m (the same three on GNSS, messages on vision). The
    /// sim, following a circle, must stray within a factor of 1.5 of the middle of each, and
    /// does so by its stray: an ideal vehicle follows far closer.
    #[test]
    fn the_vehicle_strays_from_a_moving_setpoint_as_the_firmware_did() {
        for (flavour, measured) in [(Flavour::Px4, 0.095), (Flavour::ArduPilot, 0.026)] {
            let params = shipped_params(flavour);
            let real = circle(flavour, &params, false).rms_at_lag_m;
            let ideal = circle(flavour, &params, true).rms_at_lag_m;
            assert!(
                real >= measured / 1.5 && real <= measured * 1.5,
                "{flavour:?}: RMS at the lag {real:.3} m, the firmware {measured} m"
            );
            assert!(
                ideal < real / 2.0,
                "{flavour:?}: ideal vehicle {ideal:.3} m, {real:.3} m"
            );
        }
    }

    /// PX4 v1.16 SIH held readback.toml's hovers 0.116 m RMS (3D) off its setpoints on the
    /// vision bridge with the shipped parameters (session 19, docs/sitl/: 0.037 m north, 0.097 m
    /// east, 0.051 m down, about the mean); the sim's hover must stray within a quarter of it.
    /// (It strayed 0.081 m while its stray was set to the firmware's figures, which its
    /// controller then filtered: src/sim/autopilot/px4.rs.)
    #[test]
    fn px4_strays_in_a_hover_as_v1_16_sih_did() {
        let measured = 0.116;
        let hover = |_t: f64| (Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
        let params = shipped_params(Flavour::Px4);
        let held = follow(Flavour::Px4, &params, hover, 300.0, 10.0, false).rms_at_lag_m;
        assert!(
            (held - measured).abs() <= measured / 4.0,
            "the sim's hover strays {held:.3} m RMS, PX4 {measured} m"
        );
    }

    /// ArduCopter 4.5.7 SITL flew the orbit message's circle (0.75 m, 8 s, vertical) 0.46 m off
    /// at worst with GUIDED's vertical defaults (WPNAV_ACCEL_Z 100 cm/s^2, PSC_JERK_Z 5 m/s^3),
    /// 0.18 m with ardupilot_guided.parm's 300 and 20. The sim's worst must show the same order.
    #[test]
    fn ardupilot_vertical_limits_cost_an_orbit_its_shape() {
        let spec = crate::kineme::KinemeSpec::new(
            crate::kineme::Shape::Circle,
            0.75,
            Vector3::y(),
            0.0,
            8.0,
            Point3::origin(),
        )
        .unwrap();
        let traj = crate::traj::plan_kineme(&spec).unwrap();
        let start = traj.eval(0.0, 0);
        let plan = |t: f64| {
            let t = t.clamp(0.0, traj.duration());
            (traj.eval(t, 0) - start, traj.eval(t, 1), traj.eval(t, 2))
        };
        let worst = |params: &[(&str, f64)]| {
            follow(Flavour::ArduPilot, params, plan, 10.0, 0.0, false).worst_m
        };
        let defaults = worst(&[("WPNAV_ACCEL_Z", 100.0), ("PSC_JERK_Z", 5.0)]);
        let shipped = worst(&[("WPNAV_ACCEL_Z", 300.0), ("PSC_JERK_Z", 20.0)]);
        eprintln!("worst: defaults {defaults:.3} m, shipped {shipped:.3} m");
        assert!(
            defaults > 2.0 * shipped,
            "defaults {defaults:.3} m, shipped {shipped:.3} m"
        );
    }

    /// PX4 v1.16 SIH on the vision bridge (EKF2_EVP_NOISE 0.01) followed messages.toml and
    /// one_square.toml 0.18-0.28 s late with the default gains (SITL run 6) and 0.11-0.20 s late
    /// with swarmsign's (firmware_params/px4_offboard.params, run 5); the sim must lag within a
    /// factor of 1.5 of the middle of each (it followed within 0.01 s before).
    #[test]
    fn px4_lags_a_moving_setpoint_as_v1_16_sih_did() {
        let defaults: Vec<(String, f64)> = Vec::new();
        for (params, measured_s) in [(defaults, 0.23), (shipped_params(Flavour::Px4), 0.16)] {
            // without the stray, whose slow 0.085 m wander moves the best shift of a 16 s
            // window by tenths of a second (the firmware's figures come from whole flights)
            let lag = circle(Flavour::Px4, &params, true).lag_s;
            assert!(
                lag >= measured_s / 1.5 && lag <= measured_s * 1.5,
                "{params:?}: lag {lag:.2} s, PX4 {measured_s} s"
            );
        }
    }

    fn airborne(flavour: Flavour) -> SimAutopilot {
        let mut ap = sim(flavour);
        if flavour == Flavour::ArduPilot {
            ap.enter_mode(FlightMode::Offboard);
        }
        assert_eq!(
            command(
                &mut ap,
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0., 0., 0., 0., 0., 0.]
            )
            .0,
            MavResult::MAV_RESULT_ACCEPTED
        );
        let nan = f32::NAN;
        let p7 = if flavour == Flavour::Px4 { nan } else { 2.5 };
        assert_eq!(
            command(
                &mut ap,
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [0., 0., 0., nan, nan, nan, p7]
            )
            .0,
            MavResult::MAV_RESULT_ACCEPTED
        );
        run(&mut ap, 6.0);
        assert!(!ap.quad.on_ground && ap.takeoff_z.is_none(), "took off");
        ap
    }

    #[test]
    fn px4_accepts_offboard_after_one_recent_setpoint_and_refuses_a_stale_one() {
        let mut ap = airborne(Flavour::Px4);
        let p = ap.quad.p;
        setpoint(&mut ap, p.x as f32, p.y as f32, p.z as f32);
        run(&mut ap, 1.5); // older than COM_OF_LOSS_T (1 s)
        let offboard = [1.0, 6.0, 0., 0., 0., 0., 0.];
        let (r, _) = command(&mut ap, MavCmd::MAV_CMD_DO_SET_MODE, offboard);
        assert_eq!(r, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        setpoint(&mut ap, p.x as f32, p.y as f32, p.z as f32);
        let (r, _) = command(&mut ap, MavCmd::MAV_CMD_DO_SET_MODE, offboard);
        assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(ap.mode, FlightMode::Offboard);
    }

    #[test]
    fn version_home_and_global_position_answer_requests_on_both_flavours() {
        for (flavour, major) in [(Flavour::Px4, 1), (Flavour::ArduPilot, 4)] {
            let mut ap = sim(flavour);
            let (r, out) = command(
                &mut ap,
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [148., 0., 0., 0., 0., 0., 0.],
            );
            assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
            let Some(MavMessage::AUTOPILOT_VERSION(v)) = out.first() else {
                panic!("{out:?}")
            };
            assert_eq!(v.flight_sw_version >> 24, major);
            let (r, out) = command(
                &mut ap,
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [242., 0., 0., 0., 0., 0., 0.],
            );
            assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
            let Some(MavMessage::HOME_POSITION(h)) = out.first() else {
                panic!("{out:?}")
            };
            // Home is on the ground, 0.2 m below the local origin at 488 m AMSL.
            assert_eq!(h.altitude, 487_800);
            assert_eq!(h.latitude, 473_977_420);
            let streamed = run(&mut ap, 1.0);
            let sys = streamed.iter().find_map(|m| match m {
                MavMessage::SYS_STATUS(s) => Some(s.clone()),
                _ => None,
            });
            let sys = sys.expect("SYS_STATUS at 1 Hz");
            let gps = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS;
            assert!(sys
                .onboard_control_sensors_health
                .contains(gps | MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK));
            assert!(streamed
                .iter()
                .any(|m| matches!(m, MavMessage::GLOBAL_POSITION_INT(_))));
        }
    }

    #[test]
    fn a_denied_arm_clears_the_armable_bit() {
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.faults.deny_arm = true;
        let ap = SimAutopilot::new(&cfg);
        let (_, health) = ap.sensor_bits();
        assert!(!health.contains(MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK));
    }

    #[test]
    fn rtl_descends_inside_rtl_on_both_flavours() {
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let mut ap = airborne(flavour);
            let (r, _) = command(&mut ap, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.; 7]);
            assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
            run(&mut ap, 2.0);
            assert_eq!(
                (ap.mode, ap.landed()),
                (FlightMode::ReturnToLaunch, Landed::Landing)
            );
            run(&mut ap, 10.0);
            assert!(
                ap.quad.on_ground && !ap.armed,
                "{flavour:?}: landed and disarmed"
            );
        }
    }

    #[test]
    fn arducopter_brake_holds_but_is_not_armable_and_the_first_origin_is_kept() {
        let mut ap = sim(Flavour::ArduPilot);
        let brake = [1.0, ardupilot::BRAKE as f32, 0., 0., 0., 0., 0.];
        assert_eq!(
            command(&mut ap, MavCmd::MAV_CMD_DO_SET_MODE, brake).0,
            MavResult::MAV_RESULT_ACCEPTED
        );
        let (r, _) = command(
            &mut ap,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        );
        assert_eq!(r, MavResult::MAV_RESULT_FAILED);
        #[allow(deprecated)]
        let origin = |latitude: i32| {
            MavMessage::SET_GPS_GLOBAL_ORIGIN(dialect::SET_GPS_GLOBAL_ORIGIN_DATA {
                latitude,
                longitude: -1_000_000,
                altitude: 30_000,
                target_system: 1,
                time_usec: 7,
            })
        };
        let announced = |out: &[MavMessage]| {
            out.iter().find_map(|m| match m {
                MavMessage::GPS_GLOBAL_ORIGIN(o) => Some(o.latitude),
                _ => None,
            })
        };
        // With GNSS the EKF has its origin: EKF3's setOrigin refuses another one.
        assert_ne!(
            announced(&ap.handle(GCS, &origin(515_000_000))),
            Some(515_000_000)
        );
        let mut cfg = SimConfig::new(Flavour::ArduPilot);
        cfg.origin_set = false;
        let mut ap = SimAutopilot::new(&cfg);
        assert_eq!(
            announced(&ap.handle(GCS, &origin(515_000_000))),
            Some(515_000_000)
        );
        assert_eq!(announced(&ap.handle(GCS, &origin(10))), Some(515_000_000));
    }

    /// PX4 v1.16 without GNSS (EKF2_GPS_CTRL 0, vision height): no origin, so no global
    /// position, no home, no Hold and no arming in it, until SET_GPS_GLOBAL_ORIGIN; the origin's
    /// altitude then moves the local z, as it did in SITL.
    #[test]
    fn px4_without_gnss_needs_an_origin_and_its_altitude_moves_local_z() {
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.params = vec![("EKF2_GPS_CTRL".into(), 0.0), ("EKF2_HGT_REF".into(), 3.0)];
        let mut ap = SimAutopilot::new(&cfg);
        ap.handle(GCS, &crate::mav::vehicle::companion_heartbeat());
        let request = |ap: &mut SimAutopilot, id: u32| {
            command(
                ap,
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [id as f32, 0., 0., 0., 0., 0., 0.],
            )
            .0
        };
        assert_eq!(request(&mut ap, 49), MavResult::MAV_RESULT_DENIED);
        assert_eq!(request(&mut ap, 242), MavResult::MAV_RESULT_DENIED);
        let hold = [1.0, 4.0, 3.0, 0., 0., 0., 0.]; // AUTO.LOITER
        let (r, said) = command(&mut ap, MavCmd::MAV_CMD_DO_SET_MODE, hold);
        assert_eq!(r, MavResult::MAV_RESULT_TEMPORARILY_REJECTED, "{said:?}");
        // In Hold already (after a landing, say), arming is refused with PX4's reason.
        ap.enter_mode(FlightMode::Hold);
        let arm = [1.0, 0., 0., 0., 0., 0., 0.];
        let (r, said) = command(&mut ap, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm);
        assert_eq!(r, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        assert!(
            said.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(t)
                if crate::mav::params::id_to_string(&t.text[..]).contains("No valid global position"))),
            "{said:?}"
        );
        let z_before = local_z(&run(&mut ap, 0.2));
        #[allow(deprecated)]
        let origin = |alt_mm: i32| {
            MavMessage::SET_GPS_GLOBAL_ORIGIN(dialect::SET_GPS_GLOBAL_ORIGIN_DATA {
                latitude: 473_977_420,
                longitude: 85_455_940,
                altitude: alt_mm,
                target_system: 1,
                time_usec: 0,
            })
        };
        let out = ap.handle(GCS, &origin(0));
        assert!(out
            .iter()
            .any(|m| matches!(m, MavMessage::GPS_GLOBAL_ORIGIN(o) if o.altitude == 0)));
        assert_eq!(request(&mut ap, 49), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(request(&mut ap, 242), MavResult::MAV_RESULT_ACCEPTED);
        assert!(
            (local_z(&run(&mut ap, 0.2)) - z_before).abs() < 0.05,
            "altitude 0 keeps z"
        );
        // EKF2's position checks settle first.
        let (r, said) = command(&mut ap, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm);
        assert_eq!(r, MavResult::MAV_RESULT_TEMPORARILY_REJECTED, "{said:?}");
        run(&mut ap, 5.0);
        let (r, said) = command(&mut ap, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm);
        assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED, "{said:?}");
        // An origin at 489 m AMSL puts local z near +489 m.
        ap.handle(GCS, &origin(489_000));
        assert!((local_z(&run(&mut ap, 0.2)) - z_before - 489.0).abs() < 0.05);
    }

    /// PX4 sends STATUSTEXT only to a link that hears a ground station (MAV_TYPE_GCS), as
    /// v1.16's stream does; ArduPilot to any.
    #[test]
    fn px4_tells_its_reasons_only_to_a_ground_station() {
        let arm = [1.0, 0., 0., 0., 0., 0., 0.];
        let texts = |out: &[MavMessage]| {
            out.iter()
                .filter(|m| matches!(m, MavMessage::STATUSTEXT(_)))
                .count()
        };
        let onboard = MavMessage::HEARTBEAT(dialect::HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..Default::default()
        });
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let mut cfg = SimConfig::new(flavour);
            cfg.faults.deny_arm = true;
            let mut ap = SimAutopilot::new(&cfg);
            ap.handle(GCS, &onboard);
            let (_, said) = command(&mut ap, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm);
            assert_eq!(
                texts(&said),
                usize::from(flavour == Flavour::ArduPilot),
                "{flavour:?}"
            );
            ap.handle(GCS, &crate::mav::vehicle::companion_heartbeat());
            let (_, said) = command(&mut ap, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm);
            assert_eq!(texts(&said), 1, "{flavour:?} with a GCS heartbeat");
        }
    }

    /// The newest LOCAL_POSITION_NED's z in `out`.
    fn local_z(out: &[MavMessage]) -> f64 {
        out.iter()
            .rev()
            .find_map(|m| match m {
                MavMessage::LOCAL_POSITION_NED(p) => Some(p.z as f64),
                _ => None,
            })
            .expect("a LOCAL_POSITION_NED")
    }

    #[test]
    fn reposition_flies_to_a_global_point() {
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let mut ap = airborne(flavour);
            let (lat, lon, _) = ap.geo.to_global(&Point3::new(4.0, -2.0, 0.0));
            let home_amsl = ap.geo.to_global(&ap.home).2;
            let c = dialect::COMMAND_INT_DATA {
                param2: 1.0, // change mode
                x: (lat * 1e7).round() as i32,
                y: (lon * 1e7).round() as i32,
                z: (home_amsl + 3.0) as f32,
                command: MavCmd::MAV_CMD_DO_REPOSITION,
                frame: dialect::MavFrame::MAV_FRAME_GLOBAL,
                target_system: 1,
                target_component: 1,
                ..Default::default()
            };
            let out = ap.handle(GCS, &MavMessage::COMMAND_INT(c));
            assert!(
                matches!(&out[0], MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED)
            );
            run(&mut ap, 8.0);
            let want = Point3::new(4.0, -2.0, ap.home.z - 3.0);
            assert!(
                (ap.quad.p - want).norm() < 0.2,
                "{flavour:?}: {}",
                ap.quad.p
            );
        }
    }
}
