//! Where the sim is on the Earth: a geodetic origin for its local NED frame, and the global
//! messages that ground stations and MAVSDK wait for (GLOBAL_POSITION_INT, GPS_RAW_INT,
//! HOME_POSITION, GPS_GLOBAL_ORIGIN). The sim flies a few hundred metres at most, so a flat
//! Earth tangent at the origin is exact to well under a millimetre there.

use nalgebra::{Point3, Vector3};

use crate::mav::dialect::{self, GpsFixType};
use crate::mav::MavMessage;

/// Mean Earth radius, m (the flat-Earth scale at the origin).
const EARTH_RADIUS_M: f64 = 6_371_000.0;

/// The geodetic point of the local frame's origin (NED z = 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoOrigin {
    /// Latitude, degrees (WGS84).
    pub lat_deg: f64,
    /// Longitude, degrees (WGS84).
    pub lon_deg: f64,
    /// Altitude above mean sea level, m.
    pub alt_amsl_m: f64,
}

impl Default for GeoOrigin {
    /// PX4 SITL's default home (Zurich, 488 m AMSL), so logs look like SITL's.
    fn default() -> Self {
        Self {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_amsl_m: 488.0,
        }
    }
}

impl GeoOrigin {
    /// Latitude and longitude (degrees) and altitude AMSL (m) of a local NED point.
    pub fn to_global(&self, p: &Point3<f64>) -> (f64, f64, f64) {
        let lat = self.lat_deg + (p.x / EARTH_RADIUS_M).to_degrees();
        let lon =
            self.lon_deg + (p.y / (EARTH_RADIUS_M * self.lat_deg.to_radians().cos())).to_degrees();
        (lat, lon, self.alt_amsl_m - p.z)
    }

    /// The local NED point of a latitude, longitude (degrees) and altitude AMSL (m).
    pub fn to_local(&self, lat_deg: f64, lon_deg: f64, alt_amsl_m: f64) -> Point3<f64> {
        let x = (lat_deg - self.lat_deg).to_radians() * EARTH_RADIUS_M;
        let y = (lon_deg - self.lon_deg).to_radians()
            * EARTH_RADIUS_M
            * self.lat_deg.to_radians().cos();
        Point3::new(x, y, self.alt_amsl_m - alt_amsl_m)
    }
}

fn deg_e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

/// GLOBAL_POSITION_INT of a vehicle at `p` moving at `v` (NED) with heading `yaw_rad`;
/// `home_z` is the home's NED z (relative_alt is above home).
pub fn global_position_int(
    origin: &GeoOrigin,
    p: &Point3<f64>,
    v: &Vector3<f64>,
    yaw_rad: f64,
    home_z: f64,
    time_boot_ms: u32,
) -> MavMessage {
    let (lat, lon, alt) = origin.to_global(p);
    MavMessage::GLOBAL_POSITION_INT(dialect::GLOBAL_POSITION_INT_DATA {
        time_boot_ms,
        lat: deg_e7(lat),
        lon: deg_e7(lon),
        alt: (alt * 1000.0).round() as i32,
        relative_alt: ((home_z - p.z) * 1000.0).round() as i32,
        vx: (v.x * 100.0).round() as i16,
        vy: (v.y * 100.0).round() as i16,
        vz: (v.z * 100.0).round() as i16,
        hdg: (yaw_rad.to_degrees().rem_euclid(360.0) * 100.0).round() as u16 % 36000,
    })
}

/// GPS_RAW_INT of a 3-D fix at `p` with `sats` satellites and `h_acc_m` horizontal accuracy.
pub fn gps_raw_int(
    origin: &GeoOrigin,
    p: &Point3<f64>,
    v: &Vector3<f64>,
    h_acc_m: f64,
    time_usec: u64,
) -> MavMessage {
    let (lat, lon, alt) = origin.to_global(p);
    let speed = v.xy().norm();
    MavMessage::GPS_RAW_INT(dialect::GPS_RAW_INT_DATA {
        time_usec,
        fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
        lat: deg_e7(lat),
        lon: deg_e7(lon),
        alt: (alt * 1000.0).round() as i32,
        eph: 80,
        epv: 120,
        vel: (speed * 100.0).round() as u16,
        cog: (v.y.atan2(v.x).to_degrees().rem_euclid(360.0) * 100.0).round() as u16 % 36000,
        satellites_visible: 12,
        h_acc: (h_acc_m * 1000.0).round() as u32,
        v_acc: (h_acc_m * 1500.0).round() as u32,
        ..Default::default()
    })
}

/// HOME_POSITION of the point `home` (in the frame of `origin`), reported at the local point
/// `local` (the same unless the autopilot's local frame has moved).
pub fn home_position(
    origin: &GeoOrigin,
    home: &Point3<f64>,
    local: &Point3<f64>,
    time_usec: u64,
) -> MavMessage {
    let (lat, lon, alt) = origin.to_global(home);
    MavMessage::HOME_POSITION(dialect::HOME_POSITION_DATA {
        latitude: deg_e7(lat),
        longitude: deg_e7(lon),
        altitude: (alt * 1000.0).round() as i32,
        x: local.x as f32,
        y: local.y as f32,
        z: local.z as f32,
        q: [1.0, 0.0, 0.0, 0.0],
        time_usec,
        ..Default::default()
    })
}

/// GPS_GLOBAL_ORIGIN: the origin itself (ArduPilot's answer to SET_GPS_GLOBAL_ORIGIN).
pub fn gps_global_origin(origin: &GeoOrigin, time_usec: u64) -> MavMessage {
    MavMessage::GPS_GLOBAL_ORIGIN(dialect::GPS_GLOBAL_ORIGIN_DATA {
        latitude: deg_e7(origin.lat_deg),
        longitude: deg_e7(origin.lon_deg),
        altitude: (origin.alt_amsl_m * 1000.0).round() as i32,
        time_usec,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_and_global_round_trip_and_a_metre_north_is_a_metre() {
        let o = GeoOrigin::default();
        let p = Point3::new(12.5, -30.0, -4.0);
        let (lat, lon, alt) = o.to_global(&p);
        assert!((alt - 492.0).abs() < 1e-9);
        assert!((o.to_local(lat, lon, alt) - p).norm() < 1e-6);
        let (lat1, _, _) = o.to_global(&Point3::new(1.0, 0.0, 0.0));
        // One metre north is 1/111.2 km of latitude.
        assert!(((lat1 - o.lat_deg) * 111_194.9 - 1.0).abs() < 1e-3);
    }
}
