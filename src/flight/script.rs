//! Flight scripts: what to fly, as typed TOML.
//!
//! ```toml
//! [flight]
//! name = "one square"
//! frame = "start"          # positions relative to the start point (NED axes), or "local_ned"
//! start = "takeoff"        # arm and take off, or "hover": start from a hover the pilot set up
//! end = "land"             # or "hold" (PX4 Hold / ArduPilot Loiter): hand back to the pilot
//! abort = "land"           # what a failed monitor does: "hold", "land" or "rtl"
//!
//! [[step]]
//! type = "takeoff"
//! alt_m = 1.2
//! [[step]]
//! type = "kineme"
//! shape = "square"
//! size_m = 0.6
//! normal = [0, 1, 0]
//! duration_s = 8
//! [[step]]
//! type = "message"         # a codebook message for a receiver (see flight::message)
//! word = "orbit"
//! level = 2
//! direction = "right"
//! receiver_bearing_deg = 180
//! receiver_range_m = 4
//! ```

use std::path::{Path, PathBuf};

use nalgebra::Point3;
use serde::Deserialize;

use super::message::MessageStep;
use crate::kineme::codebook::Codebook;
use crate::kineme::Shape;

/// Where script positions are measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    /// Relative to the vehicle's position when the script starts, with NED axes (robust to the
    /// EKF's ground z not being 0).
    #[default]
    Start,
    /// The autopilot's LOCAL_NED frame (the fence's frame).
    LocalNed,
}

/// How the flight begins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Start {
    /// Arm on the ground and take off (the first step must be `takeoff`).
    #[default]
    Takeoff,
    /// The vehicle is already armed and hovering (a pilot put it there).
    Hover,
}

/// How the flight ends, when every step flew.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum End {
    /// Land where it is.
    #[default]
    Land,
    /// Hold position (PX4 Hold, ArduPilot Loiter): the pilot takes it from there.
    Hold,
}

/// What a failed in-flight monitor or Ctrl-C does (a pilot taking over always gets hands-off).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AbortAction {
    /// Hold position.
    Hold,
    /// Land where it is (the safe default next to people: no transit).
    #[default]
    Land,
    /// Return to launch.
    Rtl,
}

/// The action's name as scripts write it.
impl std::fmt::Display for AbortAction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(match self {
            AbortAction::Hold => "hold",
            AbortAction::Land => "land",
            AbortAction::Rtl => "rtl",
        })
    }
}

/// What to do when the autopilot's parameters differ from the firmware file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ParamPolicy {
    /// Refuse to fly.
    #[default]
    Refuse,
    /// Warn and fly.
    Warn,
    /// Do not check.
    Skip,
}

/// Flight-wide settings.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlightSettings {
    /// Name for logs and reports.
    pub name: String,
    /// Frame of the step positions.
    #[serde(default)]
    pub frame: Frame,
    /// How the flight begins.
    #[serde(default)]
    pub start: Start,
    /// How it ends.
    #[serde(default)]
    pub end: End,
    /// What an abort does.
    #[serde(default)]
    pub abort: AbortAction,
    /// Geofence file, relative to the script (default: the embedded lab box).
    pub fence: Option<PathBuf>,
    /// Vehicle limits file, relative to the script (default: the embedded quadrotor).
    pub vehicle: Option<PathBuf>,
    /// Codebook of the message steps, relative to the script (default: the shipped one).
    pub codebook: Option<PathBuf>,
    /// Heading held while the companion flies (deg, clockwise from north; default 0, north): a
    /// receiver faces what it watches.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Largest distance between the setpoint and the vehicle before aborting (m).
    #[serde(default = "default_tracking_error")]
    pub tracking_error_max_m: f64,
    /// Battery floor (percent) below which the flight aborts.
    #[serde(default = "default_battery_min")]
    pub battery_min_pct: f64,
    /// Parameter check policy.
    #[serde(default)]
    pub params: ParamPolicy,
}

/// The tracking threshold of a script that sets none (m).
pub const DEFAULT_TRACKING_ERROR_MAX_M: f64 = 0.5;

fn default_tracking_error() -> f64 {
    DEFAULT_TRACKING_ERROR_MAX_M
}
fn default_battery_min() -> f64 {
    25.0
}

/// One step of a flight.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum StepSpec {
    /// Take off to this height above the start point (m); only as the first step.
    Takeoff {
        /// Height (m).
        alt_m: f64,
    },
    /// Fly a straight, rest-to-rest minimum-snap transit to a position (script frame, m).
    Goto {
        /// Target (m).
        pos_m: [f64; 3],
    },
    /// Hold the current position for a while.
    Hover {
        /// Duration (s).
        duration_s: f64,
    },
    /// Fly a kineme. Without `centre_m` it starts where the vehicle is.
    Kineme {
        /// Shape.
        shape: Shape,
        /// Size (m).
        size_m: f64,
        /// Plane normal (NED).
        normal: [f64; 3],
        /// In-plane rotation (deg).
        #[serde(default)]
        angle_deg: f64,
        /// Duration (s).
        duration_s: f64,
        /// Centre (script frame, m); a transit to the kineme's first waypoint is added.
        centre_m: Option<[f64; 3]>,
    },
    /// Fly a codebook message for a receiver: transit, preamble hover, kineme, hover.
    Message(MessageStep),
    /// Land (only as the last step; the same as `end = "land"`).
    Land,
}

/// A parsed, validated flight script.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlightScript {
    /// Flight-wide settings.
    pub flight: FlightSettings,
    /// The steps, in order.
    #[serde(rename = "step")]
    pub steps: Vec<StepSpec>,
    /// Directory that relative paths are resolved against.
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// The codebook of the message steps (`flight.codebook`, loaded).
    #[serde(skip, default = "Codebook::embedded")]
    pub codebook: Codebook,
}

/// Why a script was refused.
#[derive(Debug, thiserror::Error)]
pub enum ScriptError {
    /// Unreadable file.
    #[error("cannot read flight script {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Malformed TOML, unknown or missing key.
    #[error("flight script {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message (names the key).
        message: String,
    },
    /// A step or setting that cannot be flown.
    #[error("flight script {path}: {what}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        what: String,
    },
}

impl FlightScript {
    /// Loads and validates a script.
    pub fn load(path: &Path) -> Result<Self, ScriptError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScriptError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        Self::from_toml_str(&text, &path.display().to_string(), base)
    }

    /// Parses and validates a script from text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str, base_dir: PathBuf) -> Result<Self, ScriptError> {
        Self::with_codebook(text, origin, base_dir, Codebook::embedded())
    }

    /// As [`FlightScript::from_toml_str`], with the codebook its message steps use unless the
    /// script names one (`flight.codebook`).
    pub fn with_codebook(
        text: &str,
        origin: &str,
        base_dir: PathBuf,
        codebook: Codebook,
    ) -> Result<Self, ScriptError> {
        let mut script: FlightScript = toml::from_str(text).map_err(|e| ScriptError::Parse {
            path: origin.to_string(),
            message: e.to_string(),
        })?;
        script.base_dir = base_dir;
        script.codebook = codebook;
        if let Some(p) = &script.flight.codebook {
            script.codebook =
                Codebook::from_file(&script.resolve(p)).map_err(|e| ScriptError::Invalid {
                    path: origin.to_string(),
                    what: e.to_string(),
                })?;
        }
        script.validate().map_err(|what| ScriptError::Invalid {
            path: origin.to_string(),
            what,
        })?;
        Ok(script)
    }

    fn validate(&self) -> Result<(), String> {
        let f = &self.flight;
        if f.tracking_error_max_m.is_nan() || f.tracking_error_max_m <= 0.0 {
            return Err(format!(
                "flight.tracking_error_max_m must be positive, got {}",
                f.tracking_error_max_m
            ));
        }
        if !(0.0..100.0).contains(&f.battery_min_pct) {
            return Err(format!(
                "flight.battery_min_pct must be in [0, 100), got {}",
                f.battery_min_pct
            ));
        }
        if !f.yaw_deg.is_finite() {
            return Err(format!("flight.yaw_deg must be finite, got {}", f.yaw_deg));
        }
        if self.steps.is_empty() {
            return Err("a script needs at least one [[step]]".into());
        }
        let starts_with_takeoff = matches!(self.steps[0], StepSpec::Takeoff { .. });
        match (f.start, starts_with_takeoff) {
            (Start::Takeoff, false) => {
                return Err("start = \"takeoff\" needs a takeoff as step 1".into())
            }
            (Start::Hover, true) => {
                return Err("start = \"hover\" cannot begin with a takeoff step".into())
            }
            _ => {}
        }
        let last = self.steps.len() - 1;
        for (i, step) in self.steps.iter().enumerate() {
            let n = i + 1;
            let bad = |what: String| Err(format!("step {n}: {what}"));
            match step {
                StepSpec::Takeoff { alt_m } => {
                    if i != 0 {
                        return bad("takeoff can only be the first step".into());
                    }
                    if !(*alt_m > 0.2 && alt_m.is_finite()) {
                        return bad(format!("takeoff alt_m must be above 0.2 m, got {alt_m}"));
                    }
                }
                StepSpec::Hover { duration_s }
                    if !(*duration_s > 0.0 && duration_s.is_finite()) =>
                {
                    return bad(format!(
                        "hover duration_s must be positive, got {duration_s}"
                    ));
                }
                StepSpec::Goto { pos_m } if !pos_m.iter().all(|v| v.is_finite()) => {
                    return bad("goto pos_m must be finite".into());
                }
                StepSpec::Kineme {
                    shape,
                    size_m,
                    normal,
                    angle_deg,
                    duration_s,
                    ..
                } => {
                    crate::kineme::KinemeSpec::new(
                        *shape,
                        *size_m,
                        (*normal).into(),
                        angle_deg.to_radians(),
                        *duration_s,
                        Point3::origin(),
                    )
                    .map_err(|e| format!("step {n}: {e}"))?;
                }
                StepSpec::Message(m) => m
                    .validate(&self.codebook)
                    .map_err(|e| format!("step {n}: {e}"))?,
                StepSpec::Land if i != last => return bad("land can only be the last step".into()),
                _ => {}
            }
        }
        Ok(())
    }

    /// Resolves a path given in the script against the script's directory.
    pub fn resolve(&self, path: &Path) -> PathBuf {
        if path.is_absolute() {
            path.to_path_buf()
        } else {
            self.base_dir.join(path)
        }
    }

    /// Whether the flight ends on the ground.
    pub fn ends_landed(&self) -> bool {
        self.flight.end == End::Land || matches!(self.steps.last(), Some(StepSpec::Land))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[flight]
name = "t"
[[step]]
type = "takeoff"
alt_m = 1.2
[[step]]
type = "kineme"
shape = "square"
size_m = 0.6
normal = [0, 1, 0]
duration_s = 8
[[step]]
type = "hover"
duration_s = 2
"#;

    fn parse(text: &str) -> Result<FlightScript, ScriptError> {
        FlightScript::from_toml_str(text, "s.toml", PathBuf::from("."))
    }

    #[test]
    fn good_script_parses_with_defaults() {
        let s = parse(GOOD).unwrap();
        assert_eq!(s.steps.len(), 3);
        assert_eq!(s.flight.frame, Frame::Start);
        assert_eq!(s.flight.abort, AbortAction::Land);
        assert!(s.ends_landed());
    }

    #[test]
    fn mistakes_are_named() {
        let cases = [
            (
                GOOD.replace("alt_m = 1.2", "alt_m = 1.2\nspeed = 3"),
                "speed",
            ),
            (
                GOOD.replace("shape = \"square\"", "shape = \"hexagon\""),
                "hexagon",
            ),
            (GOOD.replace("size_m = 0.6", "size_m = -0.6"), "step 2"),
            (GOOD.replace("duration_s = 2", "duration_s = 0"), "step 3"),
            (
                GOOD.replace("[[step]]\ntype = \"takeoff\"\nalt_m = 1.2\n", ""),
                "takeoff",
            ),
            (
                format!(
                    "{GOOD}[[step]]\ntype = \"land\"\n[[step]]\ntype = \"hover\"\nduration_s = 1\n"
                ),
                "last step",
            ),
        ];
        for (text, needle) in cases {
            let e = parse(&text).unwrap_err().to_string();
            assert!(e.contains("s.toml") && e.contains(needle), "{needle}: {e}");
        }
    }

    #[test]
    fn message_steps_parse_with_either_receiver_and_name_their_mistakes() {
        let msg = |extra: &str| {
            format!("{GOOD}[[step]]\ntype = \"message\"\nword = \"orbit\"\nlevel = 2\ndirection = \"right\"\n{extra}")
        };
        let s = parse(&msg("receiver_m = [-4, 0, -1.3]\n")).unwrap();
        let StepSpec::Message(m) = &s.steps[3] else {
            panic!("a message step");
        };
        assert_eq!(m.hover_s, crate::flight::message::PREAMBLE_HOVER_S);
        parse(&msg("receiver_bearing_deg = 90\nreceiver_range_m = 3\n")).unwrap();
        let cases = [
            (msg(""), "the receiver's own"),
            (msg("receiver_range_m = 3\n"), "one of the two"),
            (
                msg("receiver_m = [-4, 0, 0]\nreceiver_bearing_deg = 90\n"),
                "one of the two",
            ),
            (msg("receiver_m = [-4, 0, 0]\ncolour = 1\n"), "colour"),
            (
                msg("receiver_m = [-4, 0, 0]\n").replace("orbit", "dance"),
                "dance",
            ),
            (
                msg("receiver_m = [-4, 0, 0]\n").replace("level = 2", "level = 7"),
                "level 7",
            ),
            (
                msg("receiver_m = [-4, 0, 0]\n").replace("\"right\"", "\"sideways\""),
                "sideways",
            ),
        ];
        for (text, needle) in cases {
            let e = parse(&text).unwrap_err().to_string();
            assert!(e.contains(needle), "{needle}: {e}");
        }
    }

    #[test]
    fn a_script_can_name_its_own_codebook() {
        let dir = tempfile::tempdir().unwrap();
        let book =
            include_str!("../../configs/codebook.toml").replace("\"orbit\"", "\"circle-round\"");
        std::fs::write(dir.path().join("book.toml"), book).unwrap();
        let text = GOOD.replace("name = \"t\"", "name = \"t\"\ncodebook = \"book.toml\"")
            + "[[step]]\ntype = \"message\"\nword = \"circle-round\"\nlevel = 0\ndirection = \"up\"\nreceiver_m = [-4, 0, 0]\n";
        let s = FlightScript::from_toml_str(&text, "s.toml", dir.path().to_path_buf()).unwrap();
        assert_eq!(s.codebook.shape_of("circle-round").unwrap(), Shape::Circle);
        // the shipped codebook does not know the word
        assert!(parse(&text.replace("codebook = \"book.toml\"\n", "")).is_err());
    }
}
