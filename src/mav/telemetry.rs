//! The vehicle state other tasks read: decoded from the autopilot's messages by one task and
//! published on a `tokio::sync::watch` channel. Values not yet received are `None`.

use std::sync::Arc;
use std::time::Duration;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use tokio::sync::watch;
use tokio::time::Instant;

use super::dialect::{
    GpsFixType, MavLandedState, MavModeFlag, MavState, MavSysStatusSensor, MavType,
};
use super::link::Subscription;
use super::{Autopilot, Flavour, FlightMode, MavMessage};
use crate::fence::GeoOrigin;

/// A value and when it arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped<T> {
    /// The value.
    pub value: T,
    /// Arrival time (link reader).
    pub at: Instant,
    /// The autopilot's time_boot_ms, where the message has one.
    pub time_boot_ms: Option<u32>,
}

/// LOCAL_POSITION_NED: position and velocity in the autopilot's local NED frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionNed {
    /// Position, LOCAL_NED, metres. On the ground z is near but not exactly 0.
    pub position_m: Point3<f64>,
    /// Velocity, LOCAL_NED, m/s.
    pub velocity_m_s: Vector3<f64>,
}

/// ATTITUDE_QUATERNION: body to NED rotation and body rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Attitude {
    /// Rotation from body (FRD) to local NED.
    pub q: UnitQuaternion<f64>,
    /// Body rates (roll, pitch, yaw), rad/s.
    pub rates_rad_s: Vector3<f64>,
}

/// SYS_STATUS battery fields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Battery {
    /// Voltage, V (`None` when the autopilot sends UINT16_MAX).
    pub voltage_v: Option<f64>,
    /// Current, A (`None` when -1).
    pub current_a: Option<f64>,
    /// Remaining charge, percent (`None` when -1).
    pub remaining_pct: Option<f64>,
}

/// The autopilot's own figure for how well it knows its position: 1-sigma, metres, relative to
/// its local origin. PX4 sends it in ESTIMATOR_STATUS; any firmware that streams ODOMETRY with a
/// pose covariance gives it there. ArduPilot's EKF_STATUS_REPORT holds only normalised
/// innovation ratios, which are not a distance, so it is not read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimateAccuracy {
    /// Horizontal position, 1-sigma, m.
    pub horizontal_m: f64,
    /// Vertical position, 1-sigma, m.
    pub vertical_m: f64,
    /// The message it came from.
    pub source: &'static str,
}

impl EstimateAccuracy {
    /// The coarser of the two (the vertical one where it is known): a kineme in a vertical plane
    /// needs both.
    pub fn worst_m(&self) -> f64 {
        if self.vertical_m.is_finite() {
            self.horizontal_m.max(self.vertical_m)
        } else {
            self.horizontal_m
        }
    }
}

/// LANDED state (EXTENDED_SYS_STATE).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Landed {
    /// Unknown.
    Undefined,
    /// On the ground.
    OnGround,
    /// Flying.
    InAir,
    /// Taking off.
    Takeoff,
    /// Landing.
    Landing,
}

/// Who the autopilot is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutopilotInfo {
    /// Firmware family.
    pub flavour: Flavour,
    /// Vehicle type from its heartbeat.
    pub vehicle_type: MavType,
    /// Its system id.
    pub system_id: u8,
    /// Its component id.
    pub component_id: u8,
}

/// Everything known about the vehicle, as last reported.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleState {
    /// The autopilot.
    pub autopilot: AutopilotInfo,
    /// Armed (HEARTBEAT base_mode SAFETY_ARMED).
    pub armed: Option<bool>,
    /// Flight mode decoded per flavour.
    pub mode: Option<FlightMode>,
    /// Raw HEARTBEAT.custom_mode.
    pub custom_mode: Option<u32>,
    /// HEARTBEAT.system_status.
    pub system_status: Option<MavState>,
    /// Last LOCAL_POSITION_NED.
    pub position: Option<Stamped<PositionNed>>,
    /// Last ATTITUDE_QUATERNION or ATTITUDE.
    pub attitude: Option<Stamped<Attitude>>,
    /// Last landed state.
    pub landed: Option<Landed>,
    /// Last battery report.
    pub battery: Option<Stamped<Battery>>,
    /// Whether the autopilot's pre-arm checks pass (SYS_STATUS health bit PREARM_CHECK, which
    /// MAVSDK reads as `is_armable`); `None` until a SYS_STATUS that reports it came.
    pub prearm_ok: Option<bool>,
    /// Last position-accuracy report of the autopilot's estimator.
    pub estimate_accuracy: Option<Stamped<EstimateAccuracy>>,
    /// Last GNSS receiver accuracy (GPS_RAW_INT h_acc / v_acc, with a 3D fix): the estimate's,
    /// where the EKF's position source is that receiver (ArduPilot reports none of its own).
    pub gnss_accuracy: Option<Stamped<EstimateAccuracy>>,
    /// The geodetic point of the local origin (GPS_GLOBAL_ORIGIN): `None` until the autopilot
    /// has announced one. Without GNSS neither firmware has one until a client sets it.
    pub global_origin: Option<Stamped<GeoOrigin>>,
    /// The home position in the local frame (HOME_POSITION x, y, z).
    pub home_ned_m: Option<Stamped<Point3<f64>>>,
    /// Last autopilot HEARTBEAT.
    pub last_heartbeat: Option<Instant>,
    /// No autopilot heartbeat for longer than the link-lost timeout (3 s by default).
    pub link_lost: bool,
    /// The last [`RECENT_STATUS_TEXTS`] STATUSTEXTs with when they came: the reasons around a
    /// refused command ([`VehicleState::status_texts_since`]).
    pub recent_status_texts: std::collections::VecDeque<(Instant, String)>,
}

/// How many STATUSTEXTs [`VehicleState::recent_status_texts`] keeps.
pub const RECENT_STATUS_TEXTS: usize = 16;

impl VehicleState {
    /// A state knowing only the autopilot.
    pub fn new(autopilot: AutopilotInfo) -> Self {
        Self {
            autopilot,
            armed: None,
            mode: None,
            custom_mode: None,
            system_status: None,
            position: None,
            attitude: None,
            landed: None,
            battery: None,
            prearm_ok: None,
            estimate_accuracy: None,
            gnss_accuracy: None,
            global_origin: None,
            home_ned_m: None,
            last_heartbeat: None,
            link_lost: false,
            recent_status_texts: Default::default(),
        }
    }

    /// The last STATUSTEXT from the autopilot (e.g. "PreArm: ...").
    pub fn last_status_text(&self) -> Option<&str> {
        self.recent_status_texts.back().map(|(_, t)| t.as_str())
    }

    /// What the autopilot said (its STATUSTEXTs) from `since` on, oldest first.
    pub fn status_texts_since(&self, since: Instant) -> Vec<String> {
        self.recent_status_texts
            .iter()
            .filter(|(at, _)| *at >= since)
            .map(|(_, t)| t.clone())
            .collect()
    }

    /// True in OFFBOARD (PX4) or GUIDED (ArduPilot).
    pub fn is_companion_control(&self) -> bool {
        self.mode.is_some_and(FlightMode::is_companion_control)
    }
}

/// Apply one autopilot message to the state. Returns true if anything changed.
pub fn apply(s: &mut VehicleState, ap: &dyn Autopilot, msg: &MavMessage, at: Instant) -> bool {
    match msg {
        MavMessage::HEARTBEAT(h) => {
            s.armed = Some(
                h.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            );
            if h.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
            {
                s.mode = Some(ap.decode_mode(h.custom_mode));
            }
            s.custom_mode = Some(h.custom_mode);
            s.system_status = Some(h.system_status);
            s.last_heartbeat = Some(at);
            s.link_lost = false;
        }
        MavMessage::LOCAL_POSITION_NED(p) => {
            s.position = Some(Stamped {
                value: PositionNed {
                    position_m: Point3::new(p.x as f64, p.y as f64, p.z as f64),
                    velocity_m_s: Vector3::new(p.vx as f64, p.vy as f64, p.vz as f64),
                },
                at,
                time_boot_ms: Some(p.time_boot_ms),
            })
        }
        MavMessage::ATTITUDE_QUATERNION(a) => {
            let q = nalgebra::Quaternion::new(a.q1 as f64, a.q2 as f64, a.q3 as f64, a.q4 as f64);
            let rates = [a.rollspeed, a.pitchspeed, a.yawspeed];
            s.attitude = Some(attitude(
                UnitQuaternion::from_quaternion(q),
                rates,
                at,
                a.time_boot_ms,
            ));
        }
        // ArduPilot streams ATTITUDE by default, not ATTITUDE_QUATERNION.
        MavMessage::ATTITUDE(a) => {
            let q = UnitQuaternion::from_euler_angles(a.roll as f64, a.pitch as f64, a.yaw as f64);
            let rates = [a.rollspeed, a.pitchspeed, a.yawspeed];
            s.attitude = Some(attitude(q, rates, at, a.time_boot_ms));
        }
        MavMessage::EXTENDED_SYS_STATE(e) => {
            s.landed = Some(match e.landed_state {
                MavLandedState::MAV_LANDED_STATE_ON_GROUND => Landed::OnGround,
                MavLandedState::MAV_LANDED_STATE_IN_AIR => Landed::InAir,
                MavLandedState::MAV_LANDED_STATE_TAKEOFF => Landed::Takeoff,
                MavLandedState::MAV_LANDED_STATE_LANDING => Landed::Landing,
                _ => Landed::Undefined,
            })
        }
        MavMessage::SYS_STATUS(b) => {
            // PX4 sets the bit in health only; ArduPilot also marks it present.
            let prearm = MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
            let reported = s.autopilot.flavour == Flavour::Px4
                || b.onboard_control_sensors_present.contains(prearm);
            s.prearm_ok = reported.then(|| b.onboard_control_sensors_health.contains(prearm));
            s.battery = Some(Stamped {
                value: Battery {
                    voltage_v: (b.voltage_battery != u16::MAX)
                        .then(|| b.voltage_battery as f64 / 1000.0),
                    current_a: (b.current_battery >= 0).then(|| b.current_battery as f64 / 100.0),
                    remaining_pct: (b.battery_remaining >= 0).then_some(b.battery_remaining as f64),
                },
                at,
                time_boot_ms: None,
            })
        }
        MavMessage::GPS_RAW_INT(g) => {
            // h_acc / v_acc in mm; 0 and u32::MAX mean unknown.
            let known = |mm: u32| (mm != 0 && mm != u32::MAX).then(|| mm as f64 / 1000.0);
            let fix = g.fix_type as u8 >= GpsFixType::GPS_FIX_TYPE_3D_FIX as u8;
            let Some(h) = known(g.h_acc).filter(|_| fix) else {
                return false;
            };
            s.gnss_accuracy = Some(Stamped {
                value: EstimateAccuracy {
                    horizontal_m: h,
                    vertical_m: known(g.v_acc).unwrap_or(f64::NAN),
                    source: "GPS_RAW_INT",
                },
                at,
                time_boot_ms: None,
            });
        }
        MavMessage::ESTIMATOR_STATUS(e) => {
            let (h, v) = (e.pos_horiz_accuracy as f64, e.pos_vert_accuracy as f64);
            if !(h.is_finite() && h > 0.0) {
                return false;
            }
            s.estimate_accuracy = Some(Stamped {
                value: EstimateAccuracy {
                    horizontal_m: h,
                    vertical_m: if v.is_finite() { v } else { f64::NAN },
                    source: "ESTIMATOR_STATUS",
                },
                at,
                time_boot_ms: None,
            });
        }
        MavMessage::ODOMETRY(o) => {
            // Upper triangle of the 6x6 pose covariance, row-major: xx at 0, yy at 6, zz at 11.
            let c = &o.pose_covariance;
            let (xx, yy, zz) = (c[0] as f64, c[6] as f64, c[11] as f64);
            if !(xx.is_finite() && yy.is_finite() && xx >= 0.0 && yy >= 0.0) {
                return false;
            }
            s.estimate_accuracy = Some(Stamped {
                value: EstimateAccuracy {
                    horizontal_m: xx.max(yy).sqrt(),
                    vertical_m: zz.max(0.0).sqrt(),
                    source: "ODOMETRY",
                },
                at,
                time_boot_ms: None,
            });
        }
        MavMessage::GPS_GLOBAL_ORIGIN(o) => {
            s.global_origin = Some(Stamped {
                value: GeoOrigin {
                    lat_deg: o.latitude as f64 * 1e-7,
                    lon_deg: o.longitude as f64 * 1e-7,
                    alt_m: o.altitude as f64 * 1e-3,
                },
                at,
                time_boot_ms: None,
            });
        }
        MavMessage::HOME_POSITION(h) => {
            s.home_ned_m = Some(Stamped {
                value: Point3::new(h.x as f64, h.y as f64, h.z as f64),
                at,
                time_boot_ms: None,
            });
        }
        MavMessage::STATUSTEXT(t) => {
            let text = super::params::id_to_string(&t.text[..]);
            if s.recent_status_texts.len() == RECENT_STATUS_TEXTS {
                s.recent_status_texts.pop_front();
            }
            s.recent_status_texts.push_back((at, text));
        }
        _ => return false,
    }
    true
}

/// The telemetry task: follow the autopilot's messages and the link-lost timer.
pub(crate) async fn run(
    mut sub: Subscription,
    ap: Arc<dyn Autopilot>,
    tx: watch::Sender<VehicleState>,
    link_lost_after: Duration,
) {
    let (sys, comp) = {
        let s = tx.borrow();
        (s.autopilot.system_id as u32, s.autopilot.component_id)
    };
    loop {
        match sub.recv(Duration::from_millis(100)).await {
            Ok(r) => {
                if r.frame.header.system_id != sys || r.frame.header.component_id != comp {
                    continue;
                }
                tx.send_if_modified(|s| apply(s, ap.as_ref(), &r.frame.msg, r.at));
            }
            Err(super::link::LinkError::Timeout(_)) => {}
            Err(_) => return,
        }
        tx.send_if_modified(|s| {
            let lost = s
                .last_heartbeat
                .is_none_or(|t| t.elapsed() > link_lost_after);
            let changed = lost != s.link_lost;
            s.link_lost = lost;
            changed
        });
    }
}
/// An attitude report, stamped.
fn attitude(
    q: UnitQuaternion<f64>,
    rates_rad_s: [f32; 3],
    at: Instant,
    time_boot_ms: u32,
) -> Stamped<Attitude> {
    Stamped {
        value: Attitude {
            q,
            rates_rad_s: Vector3::from(rates_rad_s.map(f64::from)),
        },
        at,
        time_boot_ms: Some(time_boot_ms),
    }
}
