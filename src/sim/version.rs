//! AUTOPILOT_VERSION as each firmware answers it (MAV_CMD_REQUEST_MESSAGE 148, or the older
//! MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES): ground stations and MAVSDK read the version, and the
//! parameter encoding from the capability bits.

use crate::mav::dialect::{self, MavProtocolCapability as Cap};
use crate::mav::{Flavour, MavMessage};

/// The firmware version the sim imitates: PX4 v1.16.0, ArduCopter 4.6.0 (release builds).
fn version(flavour: Flavour) -> (u32, u32, u32) {
    match flavour {
        Flavour::Px4 => (1, 16, 0),
        Flavour::ArduPilot => (4, 6, 0),
    }
}

/// `(major << 24) | (minor << 16) | (patch << 8) | type`, type 255 = FIRMWARE_VERSION_TYPE_OFFICIAL.
fn encoded(v: (u32, u32, u32)) -> u32 {
    (v.0 << 24) | (v.1 << 16) | (v.2 << 8) | 255
}

/// The AUTOPILOT_VERSION of a flavour; `uid` tells sims apart.
// PARAM_FLOAT is deprecated, but both firmwares still set it and old clients read it.
#[allow(deprecated)]
pub fn autopilot_version(flavour: Flavour, uid: u64) -> MavMessage {
    let common = Cap::MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | Cap::MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | Cap::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | Cap::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | Cap::MAV_PROTOCOL_CAPABILITY_MAVLINK2;
    let encoding = match flavour {
        Flavour::Px4 => Cap::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
        Flavour::ArduPilot => Cap::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
    };
    let v = encoded(version(flavour));
    MavMessage::AUTOPILOT_VERSION(dialect::AUTOPILOT_VERSION_DATA {
        capabilities: common | encoding,
        uid,
        flight_sw_version: v,
        middleware_sw_version: v,
        // Where the firmware puts its git hash.
        flight_custom_version: *b"swarmsim",
        ..Default::default()
    })
}
