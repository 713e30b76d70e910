//! Errors of fence loading and construction.

use std::path::PathBuf;

/// What is wrong with a fence definition, independent of where it came from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Problem {
    /// A polygon has fewer than 3 distinct vertices.
    #[error("a polygon needs at least 3 vertices, got {0}")]
    TooFewVertices(usize),
    /// A polygon vertex equals the one before it.
    #[error("vertex {0} repeats the vertex before it")]
    RepeatedVertex(usize),
    /// Two polygon edges (edge i runs from vertex i to i+1) cross, touch or fold back.
    #[error("edges {0} and {1} intersect: the polygon is not simple")]
    SelfIntersecting(usize, usize),
    /// An interval (box side, altitude band) whose min is not below its max.
    #[error("{what}: min {min} must be below max {max}")]
    EmptyInterval {
        /// Which interval.
        what: &'static str,
        /// Its lower end.
        min: f64,
        /// Its upper end.
        max: f64,
    },
    /// A circle radius that is not a positive finite number (m).
    #[error("radius_m = {0} must be positive and finite")]
    BadRadius(f64),
    /// A coordinate is NaN or infinite.
    #[error("a coordinate is not finite")]
    NotFinite,
    /// An inclusion zone with an open altitude band (index in the inclusion list).
    #[error("inclusion zone {0} needs a finite altitude band (min_alt_m and max_alt_m)")]
    UnboundedInclusion(usize),
    /// A margin that is negative or not finite (m).
    #[error("margin_m = {0} must be finite and >= 0")]
    BadMargin(f64),
    /// No inclusion zone, so nothing bounds the flight.
    #[error("no inclusion zone: a fence must bound the flight")]
    NoInclusion,
}

/// Why a fence file could not be turned into a [`super::Geofence`]. Every variant names its
/// origin: the file path, or `<string>` for [`super::Geofence::from_toml_str`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FenceError {
    /// The file could not be read.
    #[error("{}: cannot read: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
    /// The TOML does not parse or does not fit the schema (the message names the key and line).
    #[error("{origin}: {error}")]
    Toml {
        /// File path or `<string>`.
        origin: String,
        /// The parser's error, with line, column and key.
        error: toml::de::Error,
    },
    /// The `.plan` is not JSON or lacks a field QGroundControl writes.
    #[error("{origin}: not a QGroundControl plan: {error}")]
    Json {
        /// File path.
        origin: String,
        /// The parser's error, with line and column.
        error: serde_json::Error,
    },
    /// The `.plan` parses but is not a version this importer understands.
    #[error("{origin}: {what}")]
    PlanFormat {
        /// File path.
        origin: String,
        /// What was found and what was expected.
        what: String,
    },
    /// The file parses but describes an invalid fence.
    #[error("{origin}: {location}: {problem}")]
    Invalid {
        /// File path or `<string>`.
        origin: String,
        /// Which entry, e.g. `inclusion[1] (polygon)` or `geoFence.circles[0]`.
        location: String,
        /// What is wrong with it.
        problem: Problem,
    },
}
