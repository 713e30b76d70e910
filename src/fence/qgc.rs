//! Import of the `geoFence` section of a QGroundControl `.plan` file (JSON, `geoFence.version`
//! 2: `polygons` of `[lat, lon]` vertices and `circles` with `center` and `radius` (m), each
//! with an `inclusion` flag).
//!
//! Coordinates are projected onto the local tangent plane at the origin, equirectangular with
//! the WGS-84 radii of curvature there: north = Δφ·M(φ₀), east = Δλ·N(φ₀)·cos φ₀. The error grows
//! with the square of the distance: about 0.2 m at 1 km from the origin at 45° latitude, far
//! below the margin for the few-hundred-metre fences this crate flies in.

use std::path::Path;

use nalgebra::{Point2, Point3};
use serde::Deserialize;

use super::error::{FenceError, Problem};
use super::geometry::{AltBand, Region};
use super::{Geofence, DEFAULT_MARGIN_M};

/// WGS-84 semi-major axis (m).
const WGS84_A_M: f64 = 6_378_137.0;
/// WGS-84 first eccentricity squared.
const WGS84_E2: f64 = 6.694_379_990_141_316e-3;

/// The geodetic position of the `LOCAL_NED` origin (usually the home position).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoOrigin {
    /// Latitude (deg), WGS-84.
    pub lat_deg: f64,
    /// Longitude (deg), WGS-84.
    pub lon_deg: f64,
    /// Altitude above mean sea level (m).
    pub alt_m: f64,
}

impl GeoOrigin {
    /// `LOCAL_NED` position (m) of the point at `lat_deg`, `lon_deg` and `alt_m` above mean sea
    /// level (tangent-plane projection, see the module docs).
    pub fn to_ned(&self, lat_deg: f64, lon_deg: f64, alt_m: f64) -> Point3<f64> {
        let ne = self.ne_of(lat_deg, lon_deg);
        Point3::new(ne.x, ne.y, self.alt_m - alt_m)
    }

    /// (north, east) in metres of a latitude and longitude in degrees.
    fn ne_of(&self, lat_deg: f64, lon_deg: f64) -> Point2<f64> {
        let phi0 = self.lat_deg.to_radians();
        let w = 1.0 - WGS84_E2 * phi0.sin().powi(2);
        // Meridian and prime-vertical radii of curvature at the origin.
        let m = WGS84_A_M * (1.0 - WGS84_E2) / w.powf(1.5);
        let n = WGS84_A_M / w.sqrt();
        // Shortest way round, so fences across the antimeridian stay small.
        let dlon_deg = (lon_deg - self.lon_deg + 180.0).rem_euclid(360.0) - 180.0;
        Point2::new(
            (lat_deg - self.lat_deg).to_radians() * m,
            dlon_deg.to_radians() * n * phi0.cos(),
        )
    }
}

/// The parts of a `.plan` that the importer reads; QGroundControl writes more, which is ignored.
#[derive(Debug, Deserialize)]
struct PlanFile {
    #[serde(rename = "fileType")]
    file_type: String,
    #[serde(rename = "geoFence")]
    geo_fence: GeoFenceSection,
}

#[derive(Debug, Deserialize)]
struct GeoFenceSection {
    version: u32,
    #[serde(default)]
    polygons: Vec<PlanPolygon>,
    #[serde(default)]
    circles: Vec<PlanCircle>,
}

#[derive(Debug, Deserialize)]
struct PlanPolygon {
    inclusion: bool,
    /// Vertices as `[lat_deg, lon_deg]`.
    polygon: Vec<[f64; 2]>,
}

#[derive(Debug, Deserialize)]
struct PlanCircle {
    inclusion: bool,
    circle: PlanCircleGeometry,
}

#[derive(Debug, Deserialize)]
struct PlanCircleGeometry {
    /// `[lat_deg, lon_deg]`.
    center: [f64; 2],
    /// Radius (m).
    radius: f64,
}

/// Reads the `geoFence` of a QGroundControl `.plan` file as a fence around `origin`.
///
/// Plan fences are 2-D: inclusion zones get the altitude band `band` (altitude above the origin),
/// exclusion zones exclude every altitude, as in PX4. The margin is [`DEFAULT_MARGIN_M`]. Several
/// inclusion zones are intersected (see [`Geofence`]), stricter than PX4's union.
pub fn from_qgc_plan(
    path: &Path,
    origin: GeoOrigin,
    band: AltBand,
) -> Result<Geofence, FenceError> {
    let text = std::fs::read_to_string(path).map_err(|error| FenceError::Io {
        path: path.to_owned(),
        error,
    })?;
    parse_plan(&text, &path.display().to_string(), origin, band)
}

fn parse_plan(
    text: &str,
    source: &str,
    origin: GeoOrigin,
    band: AltBand,
) -> Result<Geofence, FenceError> {
    let plan: PlanFile = serde_json::from_str(text).map_err(|error| FenceError::Json {
        origin: source.to_owned(),
        error,
    })?;
    check_format(&plan, source)?;
    let invalid = |location: String, problem| FenceError::Invalid {
        origin: source.to_owned(),
        location,
        problem,
    };
    let zone_band = |inclusion: bool| if inclusion { band } else { AltBand::UNBOUNDED };
    let (mut inclusion, mut exclusion) = (Vec::new(), Vec::new());
    for (i, p) in plan.geo_fence.polygons.iter().enumerate() {
        let v: Vec<_> = p
            .polygon
            .iter()
            .map(|ll| origin.ne_of(ll[0], ll[1]))
            .collect();
        let region = Region::polygon(&v, zone_band(p.inclusion))
            .map_err(|e| invalid(format!("geoFence.polygons[{i}]"), e))?;
        push(&mut inclusion, &mut exclusion, p.inclusion, region);
    }
    for (i, c) in plan.geo_fence.circles.iter().enumerate() {
        let centre = origin.ne_of(c.circle.center[0], c.circle.center[1]);
        let region = Region::circle(centre, c.circle.radius, zone_band(c.inclusion))
            .map_err(|e| invalid(format!("geoFence.circles[{i}]"), e))?;
        push(&mut inclusion, &mut exclusion, c.inclusion, region);
    }
    Geofence::new(inclusion, exclusion, DEFAULT_MARGIN_M)
        .map_err(|p: Problem| invalid("geoFence".into(), p))
}

fn push(inclusion: &mut Vec<Region>, exclusion: &mut Vec<Region>, is_inclusion: bool, r: Region) {
    if is_inclusion {
        inclusion.push(r);
    } else {
        exclusion.push(r);
    }
}

/// Version 1 fences have a single `polygon` and no inclusion flags; refuse rather than guess.
fn check_format(plan: &PlanFile, source: &str) -> Result<(), FenceError> {
    let what = if plan.file_type != "Plan" {
        format!("fileType is {:?}, expected \"Plan\"", plan.file_type)
    } else if plan.geo_fence.version != 2 {
        format!(
            "geoFence version {} is not supported (expected 2)",
            plan.geo_fence.version
        )
    } else {
        return Ok(());
    };
    Err(FenceError::PlanFormat {
        origin: source.to_owned(),
        what,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Lengths of one degree from the WGS-84 tables (e.g. the "Latitude" and "Longitude"
    /// articles): at the equator 110 574 m of latitude and 111 320 m of longitude; at 45°
    /// 111 132 m and 78 847 m.
    #[test]
    fn degree_lengths_match_tables() {
        for (lat, per_lat, per_lon) in [(0.0, 110_574.0, 111_320.0), (45.0, 111_132.0, 78_847.0)] {
            let o = GeoOrigin {
                lat_deg: lat,
                lon_deg: 10.0,
                alt_m: 400.0,
            };
            let p = o.to_ned(lat + 0.01, 10.01, 390.0);
            assert!((p.x - 0.01 * per_lat).abs() < 0.1, "north {}", p.x);
            assert!((p.y - 0.01 * per_lon).abs() < 0.1, "east {}", p.y);
            assert!((p.z - 10.0).abs() < 1e-12);
        }
    }

    #[test]
    fn antimeridian_is_crossed_the_short_way() {
        let o = GeoOrigin {
            lat_deg: 0.0,
            lon_deg: 179.9995,
            alt_m: 0.0,
        };
        let p = o.to_ned(0.0, -179.9995, 0.0);
        assert!((p.y - 111.32).abs() < 0.05, "east {}", p.y);
    }

    #[test]
    fn refuses_other_files() {
        let band = AltBand::new(0.0, 10.0).unwrap();
        let o = GeoOrigin {
            lat_deg: 0.0,
            lon_deg: 0.0,
            alt_m: 0.0,
        };
        let mission = r#"{"fileType": "Mission", "geoFence": {"version": 2}}"#;
        assert!(matches!(
            parse_plan(mission, "m.plan", o, band),
            Err(FenceError::PlanFormat { .. })
        ));
        let empty =
            r#"{"fileType": "Plan", "geoFence": {"version": 2, "polygons": [], "circles": []}}"#;
        assert!(matches!(
            parse_plan(empty, "e.plan", o, band),
            Err(FenceError::Invalid {
                problem: Problem::NoInclusion,
                ..
            })
        ));
    }
}
