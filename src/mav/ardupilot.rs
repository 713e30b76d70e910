//! ArduPilot Copter adapter. custom_mode is the Copter mode number (ArduCopter `mode.h`):
//! 0 STABILIZE, 2 ALT_HOLD, 3 AUTO, 4 GUIDED, 5 LOITER, 6 RTL, 9 LAND, 16 POSHOLD, 17 BRAKE.

use super::dialect::MavCmd;
use super::{do_set_mode, Autopilot, CommandSpec, Flavour, FlightMode, ParamEncoding, Step};

const STABILIZE: u32 = 0;
const ALT_HOLD: u32 = 2;
const AUTO: u32 = 3;
const GUIDED: u32 = 4;
const LOITER: u32 = 5;
const RTL: u32 = 6;
const LAND: u32 = 9;
const POSHOLD: u32 = 16;

/// The ArduPilot (Copter) adapter.
#[derive(Debug, Clone, Copy, Default)]
pub struct ArduPilot;

fn number(mode: FlightMode) -> Option<u32> {
    Some(match mode {
        FlightMode::Manual => STABILIZE,
        FlightMode::Altitude => ALT_HOLD,
        FlightMode::Position => POSHOLD,
        FlightMode::Offboard => GUIDED,
        FlightMode::Hold => LOITER,
        FlightMode::Land => LAND,
        FlightMode::ReturnToLaunch => RTL,
        FlightMode::Mission => AUTO,
        // Copter takes off inside GUIDED (or AUTO); there is no takeoff mode.
        FlightMode::Takeoff => return None,
        FlightMode::Other(m) => m,
    })
}

impl Autopilot for ArduPilot {
    fn flavour(&self) -> Flavour {
        Flavour::ArduPilot
    }

    fn decode_mode(&self, custom_mode: u32) -> FlightMode {
        match custom_mode {
            STABILIZE => FlightMode::Manual,
            ALT_HOLD => FlightMode::Altitude,
            POSHOLD => FlightMode::Position,
            GUIDED => FlightMode::Offboard,
            LOITER => FlightMode::Hold,
            LAND => FlightMode::Land,
            RTL => FlightMode::ReturnToLaunch,
            AUTO => FlightMode::Mission,
            m => FlightMode::Other(m),
        }
    }

    fn encode_mode(&self, mode: FlightMode) -> Option<u32> {
        number(mode)
    }

    fn set_mode_command(&self, mode: FlightMode) -> Option<CommandSpec> {
        number(mode).map(|m| do_set_mode(m as f32, 0.0))
    }

    /// Copter takes off in GUIDED: switch to GUIDED (the caller arms first or after, both work),
    /// then NAV_TAKEOFF with param7 = altitude above home in metres.
    fn takeoff_steps(&self, alt_m: f32) -> Vec<Step> {
        vec![
            Step::Command(do_set_mode(GUIDED as f32, 0.0)),
            Step::Command(CommandSpec::new(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [0.0, 0.0, 0.0, f32::NAN, 0.0, 0.0, alt_m],
            )),
        ]
    }

    /// 0x0800: position, velocity, acceleration and yaw used; yaw rate ignored. With yaw ignored
    /// too (0x0C00) Copter steers the nose itself (WP_YAW_BEHAVIOR): in 4.5.7 SITL the heading
    /// swung from -6 to 89 deg during a message script, and a kineme is flown at a held heading.
    fn setpoint_type_mask(&self) -> u16 {
        0x0800
    }

    fn param_encoding(&self) -> ParamEncoding {
        ParamEncoding::CCast
    }

    /// Copter arms in GUIDED for a companion flight (and needs it for NAV_TAKEOFF); its own
    /// landing leaves it in LAND, which is not armable.
    fn pre_arm_mode(&self, current: Option<FlightMode>) -> Option<FlightMode> {
        (current != Some(FlightMode::Offboard)).then_some(FlightMode::Offboard)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn guided_is_4() {
        assert_eq!(ArduPilot.encode_mode(FlightMode::Offboard), Some(4));
        assert_eq!(ArduPilot.decode_mode(4), FlightMode::Offboard);
        assert_eq!(ArduPilot.decode_mode(9), FlightMode::Land);
        assert_eq!(ArduPilot.decode_mode(17), FlightMode::Other(17));
        let c = ArduPilot.set_mode_command(FlightMode::Offboard).unwrap();
        assert_eq!((c.params[0], c.params[1]), (1.0, 4.0));
        assert!(ArduPilot.encode_mode(FlightMode::Takeoff).is_none());
    }

    #[test]
    fn arms_in_guided_after_a_landing_and_sends_the_yaw() {
        assert_eq!(
            ArduPilot.pre_arm_mode(Some(FlightMode::Land)),
            Some(FlightMode::Offboard)
        );
        assert_eq!(ArduPilot.pre_arm_mode(Some(FlightMode::Offboard)), None);
        assert_eq!(ArduPilot.setpoint_type_mask() & 0x0400, 0, "yaw used");
    }
}
