//! PX4 v1.16 as the simulated autopilot plays it: Commander's mode and arming rules, the
//! takeoff in AUTO.TAKEOFF, offboard loss, GF_* fence, MPC_* limits, and EKF2's origin.

use super::{Firmware, SimAutopilot};
use crate::mav::dialect::{self, MavAutopilot, MavResult, MavSeverity};
use crate::mav::{FlightMode, MavMessage};
use crate::sim::dynamics::{Stray, VehicleModel};
use crate::sim::geo::{self, GeoOrigin};
use crate::sim::params::ParamTable;

/// PX4's rules.
pub(super) struct Px4;

/// How late PX4 follows a setpoint stream, times MPC_XY_P (s x 1/s). PX4 v1.16 SIH on a vision
/// estimate followed a 20 Hz position + velocity + acceleration stream (a 0.75 m vertical circle
/// in 8 s) 0.33 s late with the default gains (MPC_XY_P 0.95) and 0.18 s late with MPC_XY_P 1.8,
/// MPC_Z_P 1.5, MPC_XY_VEL_P_ACC 3.0 (issue 26, truth from the ULog), at the circle's size both
/// times (0.745 and 0.76 m), where the sim's full feed-forward follows within 0.01 s. The sim
/// acts on each target this long over MPC_XY_P late. (It used to pass 0.7 of the feed-forward,
/// which lags as much but shrinks sharp kinemes: the readback flight's star to 0.68 of PX4's.)
const LAG_TIMES_GAIN: f64 = 0.31;
/// How late PX4 acts on the vertical part of a target, s. In v1.16 SIH (vision bridge, shipped
/// MPC_Z_P 1.5) the down axis followed readback.toml 0.12 s late and messages.toml 0.11 s
/// (tools/sitl/response.py, sessions 18 and run 5), where the sim's own vertical loop lags
/// 0.05 s; measured at the shipped gains only.
const VERTICAL_LAG_S: f64 = 0.07;

/// How far PX4 v1.16 SIH strayed from its setpoints on the vision bridge with the shipped
/// parameters (EKF2_EVP_NOISE 0.01). Run 5 (tools/sitl/response.py, residual once the best lag
/// and gain are out): 0.03 m north, 0.075-0.086 m east, 0.04 m down, correlated over about 1 s.
/// Session 19, two readback.toml flights (docs/sitl/): in hovers the truth strayed 0.037-0.041 m
/// north, 0.097-0.11 m east and 0.046-0.051 m down (1-sigma about the mean), inside the kinemes
/// 0.041 m along the plane's axes (median over axes and kinemes of the residual after each
/// axis's best lag and gain, correlated over 0.54-0.57 s). The sim's vehicle filters this offset
/// of its target and strays less than it is told: at 0.06 / 0.04 m it strayed 0.049 m in hovers
/// horizontally (the quadratic mean of north and east), 0.036 m down and 0.028 m in-plane over
/// the same script; at these figures 0.069, 0.048 and 0.037 m, against the firmware's
/// 0.073-0.083, 0.046-0.051 and 0.041 m, and a dry run of readback.toml reads back 3 of 9 exact
/// (the firmware's flights 5 of 9; the sim's 7 of 9 before). North and east are taken alike
/// (SIH's east is the odd one out: its EKF2's east velocity was 0.10 m/s RMS off the truth,
/// north 0.04; a real airframe has no reason to prefer an axis).
const STRAY: Stray = Stray {
    horizontal_m: 0.085,
    vertical_m: 0.055,
    tau_s: 1.0,
};

/// After a first global origin, EKF2's position checks fail for a while: in v1.16 SITL an arm
/// 3 s after it was refused ("Preflight Fail: horizontal position unstable") and one 30 s after
/// it was taken. The sim takes this long (within those bounds; not measured closer).
const ORIGIN_SETTLE_S: f64 = 5.0;

/// ESTIMATOR_STATUS at 1 Hz: PX4's accuracy report (ArduPilot has no such message).
const OWN_STREAMS: [(u32, f64); 1] = [(230, 1.0)];

impl Firmware for Px4 {
    fn boot_mode(&self) -> FlightMode {
        FlightMode::Position
    }

    fn own_streams(&self) -> &'static [(u32, f64)] {
        &OWN_STREAMS
    }

    /// The onboard link's mode (`mavlink start -m onboard`) streams its set at once.
    fn streams_unasked(&self) -> bool {
        true
    }

    fn refusal(&self) -> MavResult {
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    }

    fn mav_autopilot(&self) -> MavAutopilot {
        MavAutopilot::MAV_AUTOPILOT_PX4
    }

    fn commanded_mode(&self, c: &dialect::COMMAND_LONG_DATA) -> u32 {
        crate::mav::px4::custom_mode(c.param2 as u32, c.param3 as u32)
    }

    fn battery_low_pct(&self, params: &ParamTable) -> f64 {
        params.get_or("BAT_LOW_THR", 0.15) * 100.0
    }

    fn pre_arm_failure(&self, ap: &SimAutopilot) -> Option<String> {
        match ap.mode {
            FlightMode::Offboard if !ap.setpoint_stream_ok(0.0) => {
                Some("PreArm: offboard without setpoints".into())
            }
            // Hold (AUTO_LOITER) requires a global position (v1.16 mode_requirements.cpp).
            FlightMode::Hold if !ap.has_global_position() => {
                Some("Navigation error: No valid global position estimate".into())
            }
            _ if ap
                .origin_set_at
                .is_some_and(|t| ap.now - t < ORIGIN_SETTLE_S) =>
            {
                Some("Preflight Fail: horizontal position unstable".into())
            }
            _ if ap.vision.north_unaligned(&ap.params, ap.flavour(), ap.now) => {
                Some("PreArm: no global position (vision yaw not aligned to north)".into())
            }
            _ => None,
        }
    }

    fn check_mode(
        &self,
        ap: &mut SimAutopilot,
        mode: FlightMode,
        out: &mut Vec<MavMessage>,
    ) -> Option<MavResult> {
        match mode {
            // PX4 acks an unknown custom mode as accepted and changes nothing (the mode must be
            // confirmed from the heartbeat).
            FlightMode::Other(_) => Some(MavResult::MAV_RESULT_ACCEPTED),
            // The offboard check: the newest setpoint is younger than COM_OF_LOSS_T (one
            // setpoint is enough, as MAVSDK sends before offboard.start()).
            FlightMode::Offboard if !ap.setpoint_recent() => {
                ap.event(
                    out,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Switching to Offboard is currently not available".into(),
                );
                Some(self.refusal())
            }
            // Hold, RTL and missions need a global position.
            FlightMode::Hold | FlightMode::ReturnToLaunch | FlightMode::Mission
                if !ap.has_global_position() =>
            {
                ap.event(
                    out,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    format!("Switching to {mode} is currently not available: no global position"),
                );
                Some(self.refusal())
            }
            FlightMode::Takeoff => Some(ap.request_takeoff(f32::NAN, out)),
            _ => None,
        }
    }

    /// Commander remembers a client's mode for after disarming unless it prevents arming
    /// (Land, Return): UserModeIntention in v1.16.
    fn mode_requested(&self, ap: &mut SimAutopilot, mode: FlightMode) {
        if !matches!(mode, FlightMode::Land | FlightMode::ReturnToLaunch) {
            ap.mode_after_disarm = mode;
        }
    }

    /// NAV_TAKEOFF is taken while disarmed too (it selects AUTO.TAKEOFF and climbs once armed);
    /// param7 is AMSL, NaN for MIS_TAKEOFF_ALT.
    fn takeoff_height(
        &self,
        ap: &mut SimAutopilot,
        param7: f32,
        _out: &mut Vec<MavMessage>,
    ) -> Result<f64, MavResult> {
        if param7.is_finite() {
            Ok(param7 as f64 - ap.geo.to_global(&ap.home).2)
        } else {
            Ok(ap.params.get_or("MIS_TAKEOFF_ALT", 2.5))
        }
    }

    fn takes_off_disarmed(&self) -> bool {
        true
    }

    fn takeoff_started(&self, ap: &mut SimAutopilot) {
        self.mode_requested(ap, FlightMode::Takeoff);
        ap.enter_mode(FlightMode::Takeoff);
    }

    /// At the takeoff height PX4 holds in AUTO.LOITER.
    fn takeoff_done(&self, ap: &mut SimAutopilot) {
        ap.mode = FlightMode::Hold;
    }

    /// MAVSDK's goto: PX4 flies there in Hold.
    fn reposition(
        &self,
        ap: &mut SimAutopilot,
        _c: &dialect::COMMAND_INT_DATA,
    ) -> Result<(), MavResult> {
        ap.enter_mode(FlightMode::Hold);
        Ok(())
    }

    /// UserModeIntention::onDisarm: back to the last mode a client asked for that does not
    /// prevent arming; after a companion's landing, OFFBOARD.
    fn disarmed(&self, ap: &mut SimAutopilot) {
        if ap.mode != ap.mode_after_disarm {
            ap.enter_mode(ap.mode_after_disarm);
        }
    }

    fn land_speed(&self, params: &ParamTable) -> f64 {
        params.get_or("MPC_LAND_SPEED", 0.7)
    }

    fn auto_disarm_s(&self, params: &ParamTable) -> (f64, f64) {
        (
            params.get_or("COM_DISARM_PRFLT", 10.0),
            params.get_or("COM_DISARM_LAND", 2.0),
        )
    }

    /// Offboard loss: no setpoint for COM_OF_LOSS_T, then COM_OBL_RC_ACT.
    fn failsafes(&self, ap: &mut SimAutopilot, out: &mut Vec<MavMessage>) {
        if ap.mode != FlightMode::Offboard {
            return;
        }
        let age = ap.setpoint.map_or(f64::INFINITY, |s| ap.now - s.at);
        if age <= ap.params.get_or("COM_OF_LOSS_T", 1.0) {
            return;
        }
        let next = match ap.params.get_or("COM_OBL_RC_ACT", 0.0) as i64 {
            1 => FlightMode::Altitude,
            2 => FlightMode::Manual,
            3 => FlightMode::ReturnToLaunch,
            4 => FlightMode::Land,
            5 => FlightMode::Hold,
            _ => FlightMode::Position,
        };
        ap.enter_mode(next);
        ap.event(
            out,
            MavSeverity::MAV_SEVERITY_CRITICAL,
            format!("Failsafe: offboard lost, {next}"),
        );
    }

    /// GF_ACTION on a breach of GF_MAX_HOR_DIST / GF_MAX_VER_DIST (4 = terminate).
    fn fence_action(
        &self,
        params: &ParamTable,
        hor: f64,
        up: f64,
    ) -> Option<(Option<FlightMode>, bool)> {
        let a = params.get_or("GF_ACTION", 1.0) as i64;
        let h = params.get_or("GF_MAX_HOR_DIST", 0.0);
        let v = params.get_or("GF_MAX_VER_DIST", 0.0);
        let breach = (h > 0.0 && hor > h) || (v > 0.0 && up > v);
        breach
            .then_some(match a {
                2 => Some(FlightMode::Hold),
                3 => Some(FlightMode::ReturnToLaunch),
                5 => Some(FlightMode::Land),
                4 => Some(FlightMode::Manual), // terminate: handled by the caller
                _ => None,
            })
            .map(|m| (m, a == 4))
    }

    /// MPC_* gains and limits, and the lag [`LAG_TIMES_GAIN`].
    fn limits(&self, params: &ParamTable, mut model: VehicleModel) -> VehicleModel {
        model.kp_pos = params.get_or("MPC_XY_P", model.kp_pos);
        model.kp_vel = params.get_or("MPC_XY_VEL_P_ACC", model.kp_vel);
        model.kp_pos_z = params.get_or("MPC_Z_P", model.kp_pos_z);
        model.kp_vel_z = params.get_or("MPC_Z_VEL_P_ACC", model.kp_vel_z);
        model.target_delay_s = [LAG_TIMES_GAIN / model.kp_pos, VERTICAL_LAG_S];
        model.stray = STRAY;
        model.vel_hor_max = params.get_or("MPC_XY_VEL_MAX", model.vel_hor_max);
        model.vel_up_max = params.get_or("MPC_Z_VEL_MAX_UP", model.vel_up_max);
        model.vel_down_max = params.get_or("MPC_Z_VEL_MAX_DN", model.vel_down_max);
        model.acc_hor_max = params.get_or("MPC_ACC_HOR_MAX", model.acc_hor_max);
        model.tilt_max_rad = params.get_or("MPC_TILTMAX_AIR", 45.0).to_radians();
        model
    }

    /// EKF2 takes every origin. With vision as the height reference (EKF2_HGT_REF 3) the
    /// origin's altitude moves the local z: in v1.16 SITL an origin at 489 m AMSL put local z at
    /// about +489 m, so the sim shifts what it reports by the origin's altitude (a flight sets
    /// altitude 0, and checks the estimate against the poses after setting it). PX4 logs the
    /// new origin to its console only, and announces it as GPS_GLOBAL_ORIGIN.
    #[allow(deprecated)]
    fn set_origin(
        &self,
        ap: &mut SimAutopilot,
        o: &dialect::SET_GPS_GLOBAL_ORIGIN_DATA,
        out: &mut Vec<MavMessage>,
    ) {
        if !ap.origin_set {
            ap.origin_set_at = Some(ap.now);
        }
        ap.origin_set = true;
        let alt_amsl_m = o.altitude as f64 / 1000.0;
        if ap.params.get_or("EKF2_HGT_REF", 1.0) == 3.0 {
            ap.frame_shift_z_m = alt_amsl_m;
        }
        // `geo` is the origin of the sim's own (true) frame.
        ap.geo = GeoOrigin {
            lat_deg: o.latitude as f64 / 1e7,
            lon_deg: o.longitude as f64 / 1e7,
            alt_amsl_m: alt_amsl_m - ap.frame_shift_z_m,
        };
        out.push(geo::gps_global_origin(&ap.announced_origin(), o.time_usec));
    }

    fn answers_ping(&self) -> bool {
        true
    }

    fn asks_timesync(&self) -> bool {
        true
    }

    /// Timesync::sync_stamp: the stamp on the peer's clock, carried by the learnt offset once
    /// it converged; the arrival before.
    fn odometry_stamp_s(&self, ap: &SimAutopilot, time_usec: u64, boot_s: f64) -> Option<f64> {
        Some(ap.peer_clock.local_s(time_usec, boot_s))
    }

    /// Only to a link that hears a ground station: v1.16's STATUSTEXT stream sends nothing
    /// unless `is_gcs_connected()` (a MAV_TYPE_GCS heartbeat within the last seconds), so a
    /// client that calls itself an onboard controller never reads why an arm was denied (seen in
    /// SITL: "Arming denied: Resolve system health failures first" reached the GCS port only).
    fn sends_statustext(&self, ap: &SimAutopilot) -> bool {
        ap.gcs_heard()
    }

    fn prearm_bit_present(&self) -> bool {
        false
    }
}
