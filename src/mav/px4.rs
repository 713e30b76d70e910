//! PX4 adapter. custom_mode layout (PX4 `px4_custom_mode.h`): main mode in bits 16-23, sub mode in
//! bits 24-31. Main modes: 1 MANUAL, 2 ALTCTL, 3 POSCTL, 4 AUTO, 5 ACRO, 6 OFFBOARD, 7 STABILIZED;
//! AUTO sub modes: 2 TAKEOFF, 3 LOITER, 4 MISSION, 5 RTL, 6 LAND.

use super::dialect::MavCmd;
use super::{do_set_mode, Autopilot, CommandSpec, Flavour, FlightMode, ParamEncoding, Step};

/// PX4 main modes.
const MANUAL: u32 = 1;
const ALTCTL: u32 = 2;
const POSCTL: u32 = 3;
const AUTO: u32 = 4;
const OFFBOARD: u32 = 6;
/// PX4 AUTO sub modes.
const TAKEOFF: u32 = 2;
const LOITER: u32 = 3;
const MISSION: u32 = 4;
const RTL: u32 = 5;
const LAND: u32 = 6;

/// Pack main and sub mode into custom_mode.
pub fn custom_mode(main: u32, sub: u32) -> u32 {
    (main << 16) | (sub << 24)
}

/// The PX4 adapter.
#[derive(Debug, Clone, Copy, Default)]
pub struct Px4;

fn main_sub(mode: FlightMode) -> Option<(u32, u32)> {
    Some(match mode {
        FlightMode::Manual => (MANUAL, 0),
        FlightMode::Altitude => (ALTCTL, 0),
        FlightMode::Position => (POSCTL, 0),
        FlightMode::Offboard => (OFFBOARD, 0),
        FlightMode::Hold => (AUTO, LOITER),
        FlightMode::Takeoff => (AUTO, TAKEOFF),
        FlightMode::Land => (AUTO, LAND),
        FlightMode::ReturnToLaunch => (AUTO, RTL),
        FlightMode::Mission => (AUTO, MISSION),
        FlightMode::Other(m) => ((m >> 16) & 0xFF, m >> 24),
    })
}

impl Autopilot for Px4 {
    fn flavour(&self) -> Flavour {
        Flavour::Px4
    }

    fn decode_mode(&self, custom_mode: u32) -> FlightMode {
        let main = (custom_mode >> 16) & 0xFF;
        let sub = (custom_mode >> 24) & 0xFF;
        match (main, sub) {
            (MANUAL, _) => FlightMode::Manual,
            (ALTCTL, _) => FlightMode::Altitude,
            (POSCTL, _) => FlightMode::Position,
            (OFFBOARD, _) => FlightMode::Offboard,
            (AUTO, TAKEOFF) => FlightMode::Takeoff,
            (AUTO, LOITER) => FlightMode::Hold,
            (AUTO, MISSION) => FlightMode::Mission,
            (AUTO, RTL) => FlightMode::ReturnToLaunch,
            (AUTO, LAND) => FlightMode::Land,
            _ => FlightMode::Other(custom_mode),
        }
    }

    fn encode_mode(&self, mode: FlightMode) -> Option<u32> {
        main_sub(mode).map(|(m, s)| custom_mode(m, s))
    }

    fn set_mode_command(&self, mode: FlightMode) -> Option<CommandSpec> {
        main_sub(mode).map(|(m, s)| do_set_mode(m as f32, s as f32))
    }

    /// PX4's NAV_TAKEOFF altitude (param7) is AMSL, which the companion may not know indoors; so
    /// set MIS_TAKEOFF_ALT (relative to home) and send NAV_TAKEOFF with NaN altitude, which PX4
    /// reads as "use MIS_TAKEOFF_ALT". PX4 then climbs and switches to AUTO.LOITER.
    fn takeoff_steps(&self, alt_m: f32) -> Vec<Step> {
        let nan = f32::NAN;
        vec![
            Step::SetParam("MIS_TAKEOFF_ALT".into(), alt_m),
            Step::Command(CommandSpec::new(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [nan, 0.0, 0.0, nan, nan, nan, nan],
            )),
        ]
    }

    /// 0x0800: position, velocity, acceleration and yaw used; yaw rate ignored.
    fn setpoint_type_mask(&self) -> u16 {
        0x0800
    }

    fn param_encoding(&self) -> ParamEncoding {
        ParamEncoding::Bytewise
    }

    /// A companion flight arms in Hold (or Position, where a pilot with a manual control input
    /// left it); OFFBOARD follows once setpoints stream. Every other mode is left for Hold first:
    /// Land and Return refuse arming, Mission needs a mission, Takeoff would climb at once, and
    /// OFFBOARD, where v1.16 goes back to on disarming after a companion's landing
    /// (UserModeIntention::onDisarm), refuses arming without a setpoint stream.
    fn pre_arm_mode(&self, current: Option<FlightMode>) -> Option<FlightMode> {
        (!matches!(current, Some(FlightMode::Hold | FlightMode::Position)))
            .then_some(FlightMode::Hold)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offboard_is_main_mode_6_in_bits_16_to_23() {
        assert_eq!(Px4.encode_mode(FlightMode::Offboard), Some(6 << 16));
        assert_eq!(Px4.decode_mode(6 << 16), FlightMode::Offboard);
        let c = Px4.set_mode_command(FlightMode::Offboard).unwrap();
        assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!((c.params[0], c.params[1]), (1.0, 6.0));
        // AUTO.LOITER = main 4, sub 3.
        assert_eq!(
            Px4.encode_mode(FlightMode::Hold),
            Some((4 << 16) | (3 << 24))
        );
        for m in [
            FlightMode::Manual,
            FlightMode::Altitude,
            FlightMode::Position,
            FlightMode::Hold,
            FlightMode::Takeoff,
            FlightMode::Land,
            FlightMode::ReturnToLaunch,
            FlightMode::Mission,
        ] {
            assert_eq!(Px4.decode_mode(Px4.encode_mode(m).unwrap()), m);
        }
        assert_eq!(Px4.decode_mode(9 << 16), FlightMode::Other(9 << 16));
    }

    #[test]
    fn arms_in_hold_unless_a_pilot_left_it_in_hold_or_position() {
        for m in [FlightMode::Hold, FlightMode::Position] {
            assert_eq!(Px4.pre_arm_mode(Some(m)), None);
        }
        for m in [FlightMode::Offboard, FlightMode::Land, FlightMode::Takeoff] {
            assert_eq!(Px4.pre_arm_mode(Some(m)), Some(FlightMode::Hold));
        }
    }
}
