//! ArduCopter 4.5 as the simulated autopilot plays it: modes that need the EKF origin, BRAKE,
//! GUIDED's takeoff, target timeout and nose steering, the GCS failsafe, FENCE_* and ANGLE_MAX,
//! and EKF3's first-origin-only rule.

use super::{Firmware, SetpointIn, SimAutopilot};
use crate::mav::dialect::{self, MavAutopilot, MavResult, MavSeverity};
use crate::mav::{FlightMode, MavMessage};
use crate::sim::dynamics::{Stray, Target, VehicleModel, G};
use crate::sim::geo::{self, GeoOrigin};
use crate::sim::params::ParamTable;
use crate::sim::shaping::ShapingLimits;

/// How ArduCopter 4.5.7 SITL strayed from the sim's linear model with the shipped parameters:
/// truth against setpoint, per axis, once the best lag and gain are taken out
/// (tools/sitl/response.py on SITL run 5, docs/sitl/): 0.008-0.017 m north and east, 0.016-0.025
/// m down, correlated over about 0.3 s, on GNSS and on the vision bridge alike.
const STRAY: Stray = Stray {
    horizontal_m: 0.015,
    vertical_m: 0.02,
    tau_s: 0.3,
};

/// How much later 4.5.7 SITL followed readback.toml than the sim's shaped vehicle did (vision
/// bridge, shipped parameters; tools/sitl/response.py, session 18): 0.09 / 0.09 / 0.06 s north /
/// east / down against 0.03 / 0.06 / 0.01 s, with the same gains (1.00 against 1.01-1.02) and
/// residuals (0.016 / 0.028 / 0.017 m against 0.013 / 0.027 / 0.012 m).
const LAG_S: f64 = 0.04;

/// GUIDED's target shaping ([`crate::sim::shaping`]), as `pva_control_start` and
/// `AC_PosControl::set_max_speed_accel_xy` / `_z` set it. Horizontal: WPNAV_SPEED, WPNAV_ACCEL,
/// and PSC_JERK_XY no larger than half the root of the acceleration times the attitude
/// controller's largest angular acceleration (ATC_ACCEL_R_MAX / ATC_ACCEL_P_MAX, default
/// 1100 deg/s^2) as a lateral jerk: with the shipped WPNAV_ACCEL 500, 15.3 m/s^3 of the shipped
/// PSC_JERK_XY 20. Vertical: WPNAV_SPEED_UP / _DN, WPNAV_ACCEL_Z and PSC_JERK_Z (the accel
/// filter's cap on it lies far above at the 20 Hz default).
fn shaping(params: &ParamTable) -> ShapingLimits {
    let accel_max = params.get_or("WPNAV_ACCEL", 250.0) / 100.0;
    let angular_accel = params
        .get_or("ATC_ACCEL_R_MAX", 110_000.0)
        .min(params.get_or("ATC_ACCEL_P_MAX", 110_000.0))
        / 100.0;
    let snap_max = angular_accel.to_radians() * G;
    let mut jerk_max = params.get_or("PSC_JERK_XY", 5.0);
    if snap_max > 0.0 {
        jerk_max = jerk_max.min(0.5 * (accel_max * snap_max).sqrt());
    }
    ShapingLimits {
        vel_max: params.get_or("WPNAV_SPEED", 1000.0) / 100.0,
        accel_max,
        jerk_max,
        vel_up_max: params.get_or("WPNAV_SPEED_UP", 250.0) / 100.0,
        vel_down_max: params.get_or("WPNAV_SPEED_DN", 150.0) / 100.0,
        accel_z_max: params.get_or("WPNAV_ACCEL_Z", 100.0) / 100.0,
        jerk_z_max: params.get_or("PSC_JERK_Z", 5.0),
    }
}

/// ArduCopter's rules.
pub(super) struct ArduCopter;

/// ArduCopter's BRAKE mode (MAVSDK's `hold()` and `offboard.stop()` ask for it).
pub(in crate::sim) const BRAKE: u32 = 17;

impl Firmware for ArduCopter {
    fn boot_mode(&self) -> FlightMode {
        FlightMode::Manual
    }

    fn own_streams(&self) -> &'static [(u32, f64)] {
        &[]
    }

    /// Streams by default, as a GCS port (SR0_*) does for the MAVSDK and pymavlink clients the
    /// interop tests fly. A companion's serial port may stream nothing until asked: in 4.5.7
    /// SITL the companion's port (SR1_* 0) carried only what swarmsign asked for, and no
    /// GPS_RAW_INT, which a flight therefore asks for. REQUEST_DATA_STREAM, with which such
    /// clients set the SRn_* rates, is not modelled.
    fn streams_unasked(&self) -> bool {
        true
    }

    fn refusal(&self) -> MavResult {
        MavResult::MAV_RESULT_FAILED
    }

    fn mav_autopilot(&self) -> MavAutopilot {
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
    }

    fn commanded_mode(&self, c: &dialect::COMMAND_LONG_DATA) -> u32 {
        c.param2 as u32
    }

    fn battery_low_pct(&self, _params: &ParamTable) -> f64 {
        15.0
    }

    fn pre_arm_failure(&self, ap: &SimAutopilot) -> Option<String> {
        match ap.mode {
            FlightMode::Other(BRAKE) => Some("PreArm: Mode BRAKE not armable".into()),
            _ if ap.gcs_failsafe => Some("PreArm: GCS failsafe on".into()),
            FlightMode::Offboard if !ap.origin_set => Some("PreArm: EKF origin not set".into()),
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
            // BRAKE stops and holds; like GUIDED it needs a position estimate.
            FlightMode::Other(BRAKE) if ap.origin_set => None,
            FlightMode::Other(_) => Some(self.refusal()),
            FlightMode::Offboard | FlightMode::Hold if !ap.origin_set => {
                let name = if mode == FlightMode::Hold {
                    "LOITER"
                } else {
                    "GUIDED"
                };
                ap.event(
                    out,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    format!("Mode change to {name} failed: requires position"),
                );
                Some(self.refusal())
            }
            _ => None,
        }
    }

    /// GUIDED starts by holding where it is until a target arrives.
    fn entered(&self, ap: &mut SimAutopilot, previous: FlightMode) {
        if ap.mode == FlightMode::Offboard && previous != FlightMode::Offboard {
            ap.setpoint = None;
        }
    }

    /// NAV_TAKEOFF only in GUIDED, armed; param7 is the height above home.
    fn takeoff_height(
        &self,
        ap: &mut SimAutopilot,
        param7: f32,
        out: &mut Vec<MavMessage>,
    ) -> Result<f64, MavResult> {
        if ap.mode != FlightMode::Offboard {
            ap.event(
                out,
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Takeoff denied: not in GUIDED".into(),
            );
            return Err(self.refusal());
        }
        Ok(param7 as f64)
    }

    fn takes_off_disarmed(&self) -> bool {
        false
    }

    /// MAVSDK's goto: GUIDED flies there (from another mode only with param2 bit 0, "change
    /// mode"), and the new target replaces the companion's.
    fn reposition(
        &self,
        ap: &mut SimAutopilot,
        c: &dialect::COMMAND_INT_DATA,
    ) -> Result<(), MavResult> {
        if ap.mode != FlightMode::Offboard && (c.param2 as u32) & 1 == 0 {
            return Err(self.refusal());
        }
        ap.enter_mode(FlightMode::Offboard);
        ap.setpoint = None;
        Ok(())
    }

    fn land_speed(&self, params: &ParamTable) -> f64 {
        params.get_or("LAND_SPEED", 50.0) / 100.0
    }

    fn auto_disarm_s(&self, params: &ParamTable) -> (f64, f64) {
        (params.get_or("DISARM_DELAY", 10.0), 2.0)
    }

    fn failsafes(&self, ap: &mut SimAutopilot, out: &mut Vec<MavMessage>) {
        guided_timeout(ap, out);
        gcs_failsafe(ap, out);
    }

    /// FENCE_ENABLE / FENCE_TYPE (1 altitude, 2 circle) / FENCE_RADIUS / FENCE_ALT_MAX, then
    /// FENCE_ACTION.
    fn fence_action(
        &self,
        params: &ParamTable,
        hor: f64,
        up: f64,
    ) -> Option<(Option<FlightMode>, bool)> {
        let on = params.get_or("FENCE_ENABLE", 0.0) > 0.5;
        let ty = params.get_or("FENCE_TYPE", 7.0) as i64;
        let r = params.get_or("FENCE_RADIUS", 300.0);
        let alt = params.get_or("FENCE_ALT_MAX", 100.0);
        let breach = on && ((ty & 2 != 0 && hor > r) || (ty & 1 != 0 && up > alt));
        breach
            .then_some(match params.get_or("FENCE_ACTION", 1.0) as i64 {
                0 => None,
                2 => Some(FlightMode::Land),
                4 => Some(FlightMode::Hold),
                _ => Some(FlightMode::ReturnToLaunch),
            })
            .map(|m| (m, false))
    }

    /// PSC_* gains, ANGLE_MAX and GUIDED's target shaping ([`shaping`]): with the vertical
    /// defaults (WPNAV_ACCEL_Z 100 cm/s^2, PSC_JERK_Z 5 m/s^3) 4.5.7 SITL overshot an orbit's
    /// circle by 0.46 m, with 300 and 20 by 0.18 m. The same limits bound the vertical command
    /// of the targets not shaped here (takeoff, landing).
    fn limits(&self, params: &ParamTable, mut model: VehicleModel) -> VehicleModel {
        model.acc_vert_max = params.get_or("WPNAV_ACCEL_Z", 100.0) / 100.0;
        model.jerk_vert_max = params.get_or("PSC_JERK_Z", 5.0);
        model.shaping = Some(shaping(params));
        model.target_delay_s = [LAG_S; 2];
        model.kp_pos = params.get_or("PSC_POSXY_P", model.kp_pos);
        model.kp_vel = params.get_or("PSC_VELXY_P", model.kp_vel);
        model.kp_pos_z = params.get_or("PSC_POSZ_P", model.kp_pos_z);
        model.kp_vel_z = params.get_or("PSC_VELZ_P", model.kp_vel_z);
        model.tilt_max_rad = (params.get_or("ANGLE_MAX", 3000.0) / 100.0).to_radians();
        model.stray = STRAY;
        model
    }

    /// Told to ignore the setpoint's yaw, GUIDED steers the nose itself (WP_YAW_BEHAVIOR's
    /// default: look at the next waypoint), here along the target's horizontal velocity once it
    /// moves faster than 0.1 m/s. In 4.5.7 SITL the heading swung from -6 to 89 deg during a
    /// message script.
    fn offboard_target(&self, sp: &SetpointIn) -> Target {
        let t = sp.target;
        if t.yaw.is_some() {
            return t;
        }
        let v = t.velocity.xy();
        Target {
            yaw: (v.norm() > 0.1).then(|| v.y.atan2(v.x)),
            ..t
        }
    }

    /// EKF3's setOrigin refuses a second origin (AP_NavEKF3_Control.cpp); GCS_MAVLink answers
    /// with the origin it holds either way.
    #[allow(deprecated)]
    fn set_origin(
        &self,
        ap: &mut SimAutopilot,
        o: &dialect::SET_GPS_GLOBAL_ORIGIN_DATA,
        out: &mut Vec<MavMessage>,
    ) {
        if !ap.origin_set {
            ap.origin_set = true;
            ap.geo = GeoOrigin {
                lat_deg: o.latitude as f64 / 1e7,
                lon_deg: o.longitude as f64 / 1e7,
                alt_amsl_m: o.altitude as f64 / 1000.0,
            };
            ap.event(
                out,
                MavSeverity::MAV_SEVERITY_INFO,
                "EKF3 IMU0 origin set".into(),
            );
        }
        out.push(geo::gps_global_origin(&ap.announced_origin(), o.time_usec));
    }

    /// The GCS failsafe's timer: any HEARTBEAT from system SYSID_MYGCS, whatever its
    /// component and type (GCS_Common.cpp handle_heartbeat, 4.5.7).
    fn heartbeat_from(&self, ap: &mut SimAutopilot, from: (u8, u8), out: &mut Vec<MavMessage>) {
        if from.0 as f64 != ap.params.get_or("SYSID_MYGCS", 255.0) {
            return;
        }
        ap.gcs_seen_at = Some(ap.now);
        if ap.gcs_failsafe {
            ap.gcs_failsafe = false;
            ap.event(
                out,
                MavSeverity::MAV_SEVERITY_INFO,
                "GCS Failsafe Cleared".into(),
            );
        }
    }

    fn answers_ping(&self) -> bool {
        false
    }

    fn asks_timesync(&self) -> bool {
        false
    }

    /// Its jitter correction (`correct_offboard_timestamp_usec_to_ms`) follows any steady clock:
    /// in effect the arrival.
    fn odometry_stamp_s(&self, _ap: &SimAutopilot, _time_usec: u64, _boot_s: f64) -> Option<f64> {
        None
    }

    /// To every link.
    fn sends_statustext(&self, _ap: &SimAutopilot) -> bool {
        true
    }

    fn prearm_bit_present(&self) -> bool {
        true
    }
}

/// GUIDED: no target for GUID_TIMEOUT -> stop and hold position (stays GUIDED).
fn guided_timeout(ap: &mut SimAutopilot, out: &mut Vec<MavMessage>) {
    if ap.mode != FlightMode::Offboard || ap.guided_timed_out {
        return;
    }
    let Some(sp) = ap.setpoint else { return };
    if ap.now - sp.at > ap.params.get_or("GUID_TIMEOUT", 3.0) {
        ap.guided_timed_out = true;
        ap.hold_point = ap.quad.p;
        ap.event(
            out,
            MavSeverity::MAV_SEVERITY_WARNING,
            "Guided: target timeout, holding".into(),
        );
    }
}

/// ArduCopter 4.5.7's GCS failsafe (events.cpp failsafe_gcs_check / failsafe_gcs_on_event):
/// with FS_GCS_ENABLE set, once a heartbeat from SYSID_MYGCS has been seen, FS_GCS_TIMEOUT
/// seconds (default 5) without one trigger it: disarmed, only announced; landed, disarm;
/// flying (GUIDED included: no option exempts it), 1 RTL, 5 Land (the others, all ending in RTL
/// or Land, taken here as Land).
fn gcs_failsafe(ap: &mut SimAutopilot, out: &mut Vec<MavMessage>) {
    let action = ap.params.get_or("FS_GCS_ENABLE", 0.0);
    let Some(seen) = ap.gcs_seen_at else { return };
    if action == 0.0 || ap.gcs_failsafe {
        return;
    }
    if ap.now - seen <= ap.params.get_or("FS_GCS_TIMEOUT", 5.0) {
        return;
    }
    ap.gcs_failsafe = true;
    ap.event(
        out,
        MavSeverity::MAV_SEVERITY_WARNING,
        "GCS Failsafe".into(),
    );
    if !ap.armed {
        return;
    }
    if ap.quad.on_ground {
        ap.disarm(out, "Disarmed: GCS failsafe on the ground");
    } else if action == 1.0 {
        ap.enter_mode(FlightMode::ReturnToLaunch);
    } else {
        ap.enter_mode(FlightMode::Land);
    }
}
