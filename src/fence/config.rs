//! The TOML fence file (`configs/fences/*.toml`), parsed with serde and checked into a
//! [`Geofence`].
//!
//! ```toml
//! margin_m = 0.3                      # optional, default 0.3
//! altitudes = "above_ground"          # optional: heights from the take-off ground, or "local"
//! [[inclusion]]                       # the vehicle stays inside every inclusion zone
//! type = "box"
//! min_ned_m = [-2.0, -2.0, -2.5]
//! max_ned_m = [2.0, 2.0, 0.0]
//! [[exclusion]]                       # ... and outside every exclusion zone
//! type = "circle"
//! centre_ne_m = [1.0, 1.0]
//! radius_m = 0.5
//! max_alt_m = 1.0                     # optional for exclusions: a missing end is open
//! ```

use nalgebra::{Point2, Point3};
use serde::Deserialize;

use super::error::{FenceError, Problem};
use super::geometry::{AltBand, Region};
use super::{Altitudes, Geofence, DEFAULT_MARGIN_M};

/// The whole file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FenceFile {
    /// Distance (m) kept from every boundary by default; 0.3 when absent.
    #[serde(default = "default_margin")]
    margin_m: f64,
    /// What heights are measured from: "above_ground" (default) or "local".
    #[serde(default)]
    altitudes: Altitudes,
    /// Zones the vehicle must stay inside, all of them (each needs a finite altitude band).
    #[serde(default)]
    inclusion: Vec<ZoneSpec>,
    /// Zones the vehicle must stay out of.
    #[serde(default)]
    exclusion: Vec<ZoneSpec>,
}

fn default_margin() -> f64 {
    DEFAULT_MARGIN_M
}

/// One `[[inclusion]]` or `[[exclusion]]` table, told apart by its `type` key.
#[derive(Debug, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
enum ZoneSpec {
    /// Axis-aligned box between two `LOCAL_NED` corners (m).
    Box {
        min_ned_m: [f64; 3],
        max_ned_m: [f64; 3],
    },
    /// Polygon with (north, east) vertices and an altitude band, in metres.
    Polygon {
        vertices_ne_m: Vec<[f64; 2]>,
        min_alt_m: Option<f64>,
        max_alt_m: Option<f64>,
    },
    /// Circle with (north, east) centre, radius and altitude band, in metres.
    Circle {
        centre_ne_m: [f64; 2],
        radius_m: f64,
        min_alt_m: Option<f64>,
        max_alt_m: Option<f64>,
    },
}

impl ZoneSpec {
    fn kind(&self) -> &'static str {
        match self {
            ZoneSpec::Box { .. } => "box",
            ZoneSpec::Polygon { .. } => "polygon",
            ZoneSpec::Circle { .. } => "circle",
        }
    }

    fn to_region(&self) -> Result<Region, Problem> {
        match self {
            ZoneSpec::Box {
                min_ned_m,
                max_ned_m,
            } => Region::aabb(Point3::from(*min_ned_m), Point3::from(*max_ned_m)),
            ZoneSpec::Polygon {
                vertices_ne_m,
                min_alt_m,
                max_alt_m,
            } => {
                let v: Vec<_> = vertices_ne_m.iter().map(|p| Point2::from(*p)).collect();
                Region::polygon(&v, band(*min_alt_m, *max_alt_m)?)
            }
            ZoneSpec::Circle {
                centre_ne_m,
                radius_m,
                min_alt_m,
                max_alt_m,
            } => Region::circle(
                Point2::from(*centre_ne_m),
                *radius_m,
                band(*min_alt_m, *max_alt_m)?,
            ),
        }
    }
}

/// A missing end of the band is open; [`Geofence::new`] refuses that for inclusion zones.
fn band(min_alt_m: Option<f64>, max_alt_m: Option<f64>) -> Result<AltBand, Problem> {
    AltBand::new(
        min_alt_m.unwrap_or(f64::NEG_INFINITY),
        max_alt_m.unwrap_or(f64::INFINITY),
    )
}

/// Parses and validates a fence file's text; `origin` names it in errors.
pub(super) fn parse(text: &str, origin: &str) -> Result<Geofence, FenceError> {
    let file: FenceFile = toml::from_str(text).map_err(|error| FenceError::Toml {
        origin: origin.to_owned(),
        error,
    })?;
    let invalid = |location: String, problem| FenceError::Invalid {
        origin: origin.to_owned(),
        location,
        problem,
    };
    let regions = |list: &[ZoneSpec], name: &str| -> Result<Vec<Region>, FenceError> {
        list.iter()
            .enumerate()
            .map(|(i, z)| {
                z.to_region()
                    .map_err(|p| invalid(format!("{name}[{i}] ({})", z.kind()), p))
            })
            .collect()
    };
    let inclusion = regions(&file.inclusion, "inclusion")?;
    let exclusion = regions(&file.exclusion, "exclusion")?;
    Geofence::new(inclusion, exclusion, file.margin_m)
        .map(|f| f.with_altitudes(file.altitudes))
        .map_err(|p| invalid("fence".into(), p))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn problem(text: &str) -> Problem {
        match parse(text, "test.toml") {
            Err(FenceError::Invalid { problem, .. }) => problem,
            other => panic!("expected an invalid fence, got {other:?}"),
        }
    }

    #[test]
    fn defaults_and_optional_band() {
        let fence = parse(
            r#"
            [[inclusion]]
            type = "polygon"
            vertices_ne_m = [[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]]
            min_alt_m = 0.0
            max_alt_m = 3.0
            [[exclusion]]
            type = "circle"
            centre_ne_m = [1.0, 1.0]
            radius_m = 0.5
            "#,
            "test.toml",
        )
        .unwrap();
        assert_eq!(fence.margin_m(), DEFAULT_MARGIN_M);
        assert_eq!(fence.exclusion().len(), 1);
        assert!(!fence.exclusion()[0].is_bounded());
    }

    #[test]
    fn inclusion_needs_a_band() {
        let text = r#"
            [[inclusion]]
            type = "circle"
            centre_ne_m = [0.0, 0.0]
            radius_m = 3.0
            max_alt_m = 3.0
        "#;
        assert_eq!(problem(text), Problem::UnboundedInclusion(0));
    }

    #[test]
    fn errors_name_the_entry() {
        let text = r#"
            [[inclusion]]
            type = "box"
            min_ned_m = [-1.0, -1.0, -1.0]
            max_ned_m = [1.0, 1.0, 0.0]
            [[inclusion]]
            type = "polygon"
            vertices_ne_m = [[0.0, 0.0], [1.0, 0.0]]
            min_alt_m = 0.0
            max_alt_m = 1.0
        "#;
        let msg = parse(text, "test.toml").unwrap_err().to_string();
        assert!(
            msg.starts_with("test.toml: inclusion[1] (polygon): "),
            "{msg}"
        );
        assert!(msg.contains("at least 3 vertices"), "{msg}");
    }
}
