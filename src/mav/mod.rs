//! MAVLink link layer: links, identity and heartbeats, telemetry, commands, parameters, tlogs,
//! signing, and one adapter per autopilot flavour.
//!
//! # Pieces (one job per file)
//! - [`link`]: address forms (`udpin:`, `udpout:`, `tcpout:`, `tcpin:`, `serial:DEVICE:BAUD`, and
//!   the MAVSDK `://` spellings), one reader and one writer task per link, [`link::Link`] (async
//!   [`link::Link::send`] of a [`MavMessage`]; [`link::Link::subscribe`] gives a
//!   [`link::Subscription`] whose every receive takes a timeout), counters of everything skipped
//!   ([`link::LinkStats`]), optional loss / latency ([`link::Impairment`]).
//! - [`frame`]: MAVLink 1/2 framing, counting garbage, CRC failures, unknown ids and bad signatures;
//!   [`signing`]: MAVLink 2 signatures with replay protection; [`tlog`]: `.tlog` files.
//! - [`vehicle`]: [`vehicle::Vehicle::connect`] waits for the autopilot's HEARTBEAT, detects the
//!   flavour and vehicle type, takes the autopilot's system id with component 191 (never the
//!   autopilot's own pair), starts the 1 Hz `MAV_TYPE_ONBOARD_CONTROLLER` heartbeat and the
//!   telemetry task, and requests LOCAL_POSITION_NED, ATTITUDE_QUATERNION, EXTENDED_SYS_STATE and
//!   SYS_STATUS at the configured rates (MAV_CMD_SET_MESSAGE_INTERVAL).
//! - [`telemetry`]: the typed, timestamped [`telemetry::VehicleState`] on a `tokio::sync::watch`
//!   channel: position and velocity (LOCAL_NED), attitude quaternion and rates, armed, mode decoded
//!   per flavour ([`FlightMode`], `is_companion_control()` for OFFBOARD / GUIDED), landed state,
//!   battery, last heartbeat, `link_lost` after 3 s without one, last STATUSTEXT.
//! - [`command`]: COMMAND_LONG with retries, IN_PROGRESS handling and typed outcomes
//!   ([`command::CommandError`]: `Denied`, `TemporarilyRejected` (PX4's refusal), `Failed`
//!   (ArduPilot's refusal), `Unsupported`, `TimedOut`, ...; `is_refusal()` groups the answered ones).
//! - [`params`]: PARAM_REQUEST_READ / PARAM_SET / PARAM_VALUE with verification, both integer
//!   encodings, the QGC and Mission Planner file formats, `check` and `apply`.
//! - [`Autopilot`]: what differs between PX4 ([`px4::Px4`]) and ArduPilot
//!   ([`ardupilot::ArduPilot`]): custom_mode encoding, DO_SET_MODE parameters, takeoff steps,
//!   setpoint type mask (PX4 0x0800, ArduPilot 0x0C00), parameter encoding. The simulator encodes
//!   its heartbeats with the same adapters, and unit tests pin each to the firmware's numbers.
//!
//! # For the flight code
//! Hold the [`vehicle::Vehicle`] (in an `Arc` if several tasks command it); give the streamer
//! `vehicle.link().clone()` plus [`vehicle::setpoint_message`] (or call
//! [`vehicle::Vehicle::send_setpoint`]), and the monitors `vehicle.state()` (a `watch::Receiver`).
//! [`vehicle::Vehicle::set_mode`] (and `set_mode_offboard`, `hold`) waits for the heartbeat to show
//! the new mode, because an ack alone does not prove it (PX4 acks unknown modes); PX4 refuses
//! OFFBOARD until setpoints have streamed for about a second, so start the streamer first.
//! Commands run one at a time per vehicle (acks are matched by command id).
//!
//! # Example
//! ```no_run
//! # async fn demo() -> Result<(), Box<dyn std::error::Error>> {
//! use swarmsign::mav::{link::LinkConfig, vehicle::{Vehicle, VehicleConfig}};
//! let cfg = VehicleConfig::new(LinkConfig::new("udpin:0.0.0.0:14540".parse()?));
//! let v = Vehicle::connect(cfg).await?;
//! v.arm().await?;
//! v.takeoff(2.0).await?;
//! let state = v.state().borrow().clone();
//! println!("{:?} {:?}", state.mode, state.position);
//! # Ok(()) }
//! ```

pub mod ardupilot;
pub mod command;
pub mod frame;
pub mod impair;
pub mod link;
pub mod params;
pub mod px4;
pub mod signing;
pub mod telemetry;
pub mod tlog;
pub mod vehicle;

/// Every message of the dialect.
pub use dialect::MavMessage;
/// The dialect in use: ArduPilotMega, which includes common.
pub use mavlink::dialects::ardupilotmega as dialect;

use dialect::{MavCmd, MavModeFlag};

/// A STATUSTEXT of at most 50 bytes (longer text is cut; MAVLink 2 chunking is not used).
pub fn statustext(severity: dialect::MavSeverity, text: &str) -> MavMessage {
    let mut t = [0u8; 50];
    let b = text.as_bytes();
    let n = b.len().min(50);
    t[..n].copy_from_slice(&b[..n]);
    MavMessage::STATUSTEXT(dialect::STATUSTEXT_DATA {
        severity,
        text: t.into(),
        id: 0,
        chunk_seq: 0,
    })
}

/// MAV_COMP_ID_ONBOARD_COMPUTER: our component id.
pub const COMPANION_COMPONENT_ID: u8 = 191;
/// MAV_COMP_ID_AUTOPILOT1: the autopilot's usual component id.
pub const AUTOPILOT_COMPONENT_ID: u8 = 1;

/// Which firmware family the autopilot runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Flavour {
    /// PX4 (MAV_AUTOPILOT_PX4).
    Px4,
    /// ArduPilot (MAV_AUTOPILOT_ARDUPILOTMEGA), Copter.
    ArduPilot,
}

impl Flavour {
    /// The flavour a HEARTBEAT's `autopilot` names, if it is one we fly.
    pub fn from_autopilot(a: dialect::MavAutopilot) -> Option<Self> {
        match a {
            dialect::MavAutopilot::MAV_AUTOPILOT_PX4 => Some(Flavour::Px4),
            dialect::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Flavour::ArduPilot),
            _ => None,
        }
    }
}

impl std::str::FromStr for Flavour {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "px4" => Ok(Self::Px4),
            "ardupilot" | "apm" | "arducopter" => Ok(Self::ArduPilot),
            _ => Err(format!("unknown flavour {s:?}: expected px4 or ardupilot")),
        }
    }
}

impl std::fmt::Display for Flavour {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(match self {
            Flavour::Px4 => "PX4",
            Flavour::ArduPilot => "ArduPilot",
        })
    }
}

/// A flight mode, named across flavours. Each adapter maps these to and from its custom_mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FlightMode {
    /// Manual / ArduCopter STABILIZE.
    Manual,
    /// Altitude hold (PX4 ALTCTL, ArduCopter ALT_HOLD).
    Altitude,
    /// Pilot position control (PX4 POSCTL, ArduCopter POSHOLD).
    Position,
    /// Companion control: PX4 OFFBOARD or ArduCopter GUIDED.
    Offboard,
    /// Hold position automatically (PX4 AUTO.LOITER, ArduCopter LOITER).
    Hold,
    /// Automatic takeoff (PX4 AUTO.TAKEOFF; ArduCopter takes off inside GUIDED).
    Takeoff,
    /// Automatic landing (PX4 AUTO.LAND, ArduCopter LAND).
    Land,
    /// Return to launch (PX4 AUTO.RTL, ArduCopter RTL).
    ReturnToLaunch,
    /// Mission (PX4 AUTO.MISSION, ArduCopter AUTO).
    Mission,
    /// Any other mode, with its raw custom_mode.
    Other(u32),
}

impl FlightMode {
    /// True in the mode where the companion's setpoints fly the vehicle (OFFBOARD / GUIDED).
    pub fn is_companion_control(self) -> bool {
        self == FlightMode::Offboard
    }
}

impl std::str::FromStr for FlightMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s.to_ascii_lowercase().as_str() {
            "manual" | "stabilize" => Self::Manual,
            "altitude" | "altctl" | "alt_hold" => Self::Altitude,
            "position" | "posctl" | "poshold" => Self::Position,
            "offboard" | "guided" => Self::Offboard,
            "hold" | "loiter" => Self::Hold,
            "takeoff" => Self::Takeoff,
            "land" => Self::Land,
            "rtl" | "return" => Self::ReturnToLaunch,
            "mission" | "auto" => Self::Mission,
            _ => return Err(format!("unknown mode {s:?}: manual, altitude, position, offboard, hold, land, rtl, mission")),
        })
    }
}

/// The mode's name as `--pilot-mode` and the logs write it (`other(N)` with the raw custom_mode).
impl std::fmt::Display for FlightMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = match self {
            Self::Manual => "manual",
            Self::Altitude => "altitude",
            Self::Position => "position",
            Self::Offboard => "offboard",
            Self::Hold => "hold",
            Self::Takeoff => "takeoff",
            Self::Land => "land",
            Self::ReturnToLaunch => "rtl",
            Self::Mission => "mission",
            Self::Other(raw) => return f.pad(&format!("other({raw})")),
        };
        f.pad(name)
    }
}

/// A COMMAND_LONG to send: command id and its seven parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandSpec {
    /// The command.
    pub command: MavCmd,
    /// param1 .. param7.
    pub params: [f32; 7],
}

impl CommandSpec {
    /// A command with all parameters zero except those given.
    pub fn new(command: MavCmd, params: [f32; 7]) -> Self {
        Self { command, params }
    }

    /// The COMMAND_LONG that sends it to (system, component); `confirmation` counts retries.
    pub fn command_long(&self, target: (u8, u8), confirmation: u8) -> MavMessage {
        let p = self.params;
        MavMessage::COMMAND_LONG(dialect::COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command: self.command,
            target_system: target.0,
            target_component: target.1,
            confirmation,
        })
    }
}

/// One step of a multi-step action (such as takeoff).
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// Set and verify a parameter.
    SetParam(String, f32),
    /// Send a command and require it accepted.
    Command(CommandSpec),
}

/// How a firmware packs integer parameters into PARAM_VALUE's float field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamEncoding {
    /// The integer's bytes are reinterpreted as the float's (PX4, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
    Bytewise,
    /// The integer is converted to float (ArduPilot, PARAM_ENCODE_C_CAST).
    CCast,
}

/// What differs between autopilot firmwares, as pure encodings (no I/O): the [`vehicle::Vehicle`]
/// executes them, the simulator uses them to speak like the firmware.
pub trait Autopilot: Send + Sync + std::fmt::Debug {
    /// The flavour.
    fn flavour(&self) -> Flavour;
    /// Decode HEARTBEAT.custom_mode (valid when base_mode has CUSTOM_MODE_ENABLED).
    fn decode_mode(&self, custom_mode: u32) -> FlightMode;
    /// Encode a mode as HEARTBEAT.custom_mode; `None` if this firmware has no such mode.
    fn encode_mode(&self, mode: FlightMode) -> Option<u32>;
    /// The MAV_CMD_DO_SET_MODE that selects `mode`.
    fn set_mode_command(&self, mode: FlightMode) -> Option<CommandSpec>;
    /// The steps that take off to `alt_m` metres above the ground, starting armed on the ground.
    fn takeoff_steps(&self, alt_m: f32) -> Vec<Step>;
    /// SET_POSITION_TARGET_LOCAL_NED type_mask for position + velocity + acceleration (+ yaw where
    /// the firmware accepts it).
    fn setpoint_type_mask(&self) -> u16;
    /// How integer parameters travel.
    fn param_encoding(&self) -> ParamEncoding;
    /// The mode to enter before arming for a companion flight, when the vehicle is in `current`;
    /// `None` when it can arm where it is. A landing leaves both firmwares in a mode that
    /// refuses arming (ArduPilot: "Arm: LAND mode not armable").
    fn pre_arm_mode(&self, current: Option<FlightMode>) -> Option<FlightMode>;
}

/// The adapter for a flavour.
pub fn adapter(flavour: Flavour) -> std::sync::Arc<dyn Autopilot> {
    match flavour {
        Flavour::Px4 => std::sync::Arc::new(px4::Px4),
        Flavour::ArduPilot => std::sync::Arc::new(ardupilot::ArduPilot),
    }
}

/// MAV_CMD_COMPONENT_ARM_DISARM (param1 1 arm / 0 disarm; param2 21196 forces).
pub fn arm_command(arm: bool, force: bool) -> CommandSpec {
    let p1 = if arm { 1.0 } else { 0.0 };
    let p2 = if force { 21196.0 } else { 0.0 };
    CommandSpec::new(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [p1, p2, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// MAV_CMD_DO_SET_MODE with a custom mode: param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1),
/// param2 = custom main mode, param3 = custom sub mode.
pub fn do_set_mode(main: f32, sub: f32) -> CommandSpec {
    CommandSpec::new(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
            main,
            sub,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    )
}
