//! A global origin and a home for an autopilot without GNSS, before a flight on the mocap / vision
//! bridge.
//!
//! Indoors neither firmware has a geodetic origin: PX4 v1.16 then has no global position, so Hold
//! (the mode it arms in after a landing) refuses arming ("Navigation error: No valid global
//! position estimate") and RTL has no home; ArduPilot refuses GUIDED until its EKF origin is set.
//! A client sets the origin with SET_GPS_GLOBAL_ORIGIN; both firmwares then set home by
//! themselves once the vehicle has a global position (PX4 Commander's HomePosition, ArduCopter's
//! `update_home_from_EKF`), and DO_SET_HOME is sent only when that did not happen.
//!
//! The origin is set only when the autopilot announces none (GPS_GLOBAL_ORIGIN, asked for with
//! REQUEST_MESSAGE): on PX4 a second origin with another altitude moves the local z by the
//! difference (EKF2's `setAltOrigin` keeps the global altitude), which put local z at 489 m in
//! SITL and made every altitude of the flight wrong.

use std::fmt;
use std::time::Duration;

use crate::fence::GeoOrigin;
use crate::mav::telemetry::VehicleState;
use crate::mav::vehicle::Vehicle;

/// GPS_GLOBAL_ORIGIN's message id.
const GPS_GLOBAL_ORIGIN_ID: u32 = 49;
/// HOME_POSITION's message id.
pub(crate) const HOME_POSITION_ID: u32 = 242;
/// How long an announcement (origin, home) is waited for after each request. PX4 sends
/// GPS_GLOBAL_ORIGIN on change from a 1 Hz stream, so a new origin shows within about a second.
const ANNOUNCE_WAIT: Duration = Duration::from_secs(2);
/// Origin sets before giving up: a lossy link may drop one (the message has no ack).
const ATTEMPTS: u32 = 3;

/// The origin a flight sets when the autopilot has none: PX4 SITL's default home (Zurich) at
/// altitude 0, a valid point for a vehicle that flies only in its local frame. Altitude 0 keeps
/// AMSL figures equal to heights above the origin.
pub const DEFAULT_ORIGIN: GeoOrigin = GeoOrigin {
    lat_deg: 47.397_742,
    lon_deg: 8.545_594,
    alt_m: 0.0,
};

/// What [`ensure_origin_and_home`] found or did.
#[derive(Debug, Clone, PartialEq)]
pub struct OriginReport {
    /// The autopilot's origin after the check.
    pub origin: GeoOrigin,
    /// True when this flight set it (the autopilot had none).
    pub origin_set_by_us: bool,
    /// True when this flight sent DO_SET_HOME (the autopilot set none by itself).
    pub home_set_by_us: bool,
}

impl fmt::Display for OriginReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let o = &self.origin;
        let how = if self.origin_set_by_us {
            "set by this flight (the autopilot had none: no GNSS)"
        } else {
            "the autopilot's own"
        };
        write!(
            f,
            "global origin {:.7}, {:.7}, {:.1} m: {how}; home {}",
            o.lat_deg,
            o.lon_deg,
            o.alt_m,
            if self.home_set_by_us {
                "set here by DO_SET_HOME"
            } else {
                "set by the autopilot"
            }
        )
    }
}

/// Makes sure the autopilot has a global origin and a home; sets `origin` when it has none.
/// The error says which of the two it would not take.
pub async fn ensure_origin_and_home(
    vehicle: &Vehicle,
    origin: &GeoOrigin,
) -> Result<OriginReport, String> {
    let has_origin = |s: &VehicleState| s.global_origin.is_some();
    let has_home = |s: &VehicleState| s.home_ned_m.is_some();
    let mut origin_set_by_us = false;
    if !announced(vehicle, GPS_GLOBAL_ORIGIN_ID, has_origin).await {
        origin_set_by_us = true;
        let mut taken = false;
        for _ in 0..ATTEMPTS {
            vehicle
                .set_global_origin(origin)
                .await
                .map_err(|e| format!("could not send SET_GPS_GLOBAL_ORIGIN: {e}"))?;
            if vehicle.wait_for(ANNOUNCE_WAIT, has_origin).await.is_some() {
                taken = true;
                break;
            }
        }
        if !taken {
            return Err(format!(
                "the autopilot has no global origin and did not take one: no GPS_GLOBAL_ORIGIN \
                 after {ATTEMPTS} SET_GPS_GLOBAL_ORIGIN{}",
                last_said(vehicle)
            ));
        }
    }
    let mut home_set_by_us = false;
    if !announced(vehicle, HOME_POSITION_ID, has_home).await {
        home_set_by_us = true;
        let sent = vehicle.set_home_here().await;
        if !announced(vehicle, HOME_POSITION_ID, has_home).await {
            let why = match sent {
                Ok(()) => "DO_SET_HOME was accepted, but no HOME_POSITION followed".to_string(),
                Err(e) => format!("DO_SET_HOME: {e}"),
            };
            return Err(format!(
                "the autopilot has no home position: {why}{}",
                last_said(vehicle)
            ));
        }
    }
    let origin = vehicle
        .state()
        .borrow()
        .global_origin
        .map(|o| o.value)
        .expect("the origin was announced above");
    Ok(OriginReport {
        origin,
        origin_set_by_us,
        home_set_by_us,
    })
}

/// Whether `known` holds, asking for message `id` once (the command retries on its own). A
/// refused request means "none": PX4 refuses to send an origin or a home it does not have.
async fn announced(vehicle: &Vehicle, id: u32, known: impl Fn(&VehicleState) -> bool) -> bool {
    if known(&vehicle.state().borrow()) {
        return true;
    }
    let wait = match vehicle.request_message(id).await {
        Err(e) if e.is_refusal() => Duration::from_millis(300),
        _ => ANNOUNCE_WAIT,
    };
    vehicle.wait_for(wait, |s| known(s)).await.is_some()
}

/// `; the autopilot last said "..."`, or nothing.
fn last_said(vehicle: &Vehicle) -> String {
    match vehicle.state().borrow().last_status_text() {
        Some(t) => format!("; the autopilot last said {t:?}"),
        None => String::new(),
    }
}
