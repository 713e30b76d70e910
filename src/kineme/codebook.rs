//! The codebook: what a kineme means, and which kineme to fly for a message.
//!
//! A message has three parts, one per decoder head:
//! - a command **word**, carried by the shape (class);
//! - a **level**, carried by the size, quantised to the levels of `configs/codebook.toml`;
//! - a **direction**, carried by the plane normal, one of six in the observer frame (x right,
//!   y down, z forward): right (+x), left (−x), up (−y), down (+y), toward the observer (−z),
//!   away (+z).
//!
//! Encoding gives the [`KinemeSpec`] to fly (in the observer frame, centred where the caller says);
//! decoding takes the decoder's class, size and normal back to the message (nearest level,
//! nearest direction).
//!
//! The lemniscate and the Lissajous figure have no traversal sense (`kineme::shapes`): their
//! normal's sign cannot be observed, and the dataset labels fold it towards the camera. They carry
//! an axis only: encoding accepts right, up or toward for them, and decoding folds left→right,
//! down→up, away→toward.
//!
//! ```
//! use swarmsign::kineme::codebook::{Codebook, Direction};
//! use nalgebra::Point3;
//!
//! let book = Codebook::from_toml_str(include_str!("../../configs/codebook.toml"), "codebook.toml").unwrap();
//! let msg = book.message("orbit", 2, Direction::Up).unwrap();
//! let spec = book.encode(&msg, Point3::new(0.0, 0.0, 4.0)).unwrap();
//! let back = book.decode(spec.shape.class_id(), spec.size_m, spec.normal).unwrap();
//! assert_eq!(back, msg);
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use super::{KinemeError, KinemeSpec, Shape};

/// A plane normal direction in the observer frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// +x.
    Right,
    /// −x.
    Left,
    /// −y (y points down).
    Up,
    /// +y.
    Down,
    /// −z, towards the observer.
    Toward,
    /// +z, away from the observer.
    Away,
}

impl Direction {
    /// All six.
    pub const ALL: [Direction; 6] = [
        Direction::Right,
        Direction::Left,
        Direction::Up,
        Direction::Down,
        Direction::Toward,
        Direction::Away,
    ];

    /// The unit vector, observer frame.
    pub fn vector(self) -> Vector3<f64> {
        match self {
            Direction::Right => Vector3::x(),
            Direction::Left => -Vector3::x(),
            Direction::Up => -Vector3::y(),
            Direction::Down => Vector3::y(),
            Direction::Toward => -Vector3::z(),
            Direction::Away => Vector3::z(),
        }
    }

    /// The representative of the axis (right, up or toward), used for sign-free shapes.
    pub fn axis(self) -> Direction {
        match self {
            Direction::Right | Direction::Left => Direction::Right,
            Direction::Up | Direction::Down => Direction::Up,
            Direction::Toward | Direction::Away => Direction::Toward,
        }
    }

    /// The direction nearest to `v` (largest dot product).
    pub fn nearest(v: &Vector3<f64>) -> Direction {
        let mut best = Direction::Right;
        for d in Direction::ALL {
            if d.vector().dot(v) > best.vector().dot(v) {
                best = d;
            }
        }
        best
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Direction::Right => "right",
            Direction::Left => "left",
            Direction::Up => "up",
            Direction::Down => "down",
            Direction::Toward => "toward",
            Direction::Away => "away",
        }
    }
}

/// Parses a direction's lower-case name.
impl std::str::FromStr for Direction {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Direction::ALL
            .into_iter()
            .find(|d| d.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown direction `{s}`: expected one of right, left, up, down, toward, away"
                )
            })
    }
}

/// A message: word, level, direction.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CodebookMessage {
    /// The command word (one per shape).
    pub word: String,
    /// Size level index (0 = smallest).
    pub level: usize,
    /// Plane normal direction.
    pub direction: Direction,
}

/// Why a codebook or a message was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CodebookError {
    /// The file could not be read.
    #[error("codebook {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is malformed or inconsistent.
    #[error("codebook {path}: {problem}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong (names the key).
        problem: String,
    },
    /// The word is not in the codebook.
    #[error("unknown command word `{0}`")]
    UnknownWord(String),
    /// The level index is out of range.
    #[error("level {level} out of range (the codebook has {levels} levels)")]
    BadLevel {
        /// Asked.
        level: usize,
        /// Available.
        levels: usize,
    },
    /// A sign-free shape cannot carry this direction.
    #[error("{shape} has no traversal sense: it carries an axis only; use `{use_instead}` instead of `{direction}`")]
    SignFree {
        /// The shape.
        shape: Shape,
        /// Asked.
        direction: &'static str,
        /// The axis representative.
        use_instead: &'static str,
    },
    /// Class 0 (non-communicative) or out of range carries no message.
    #[error("class {0} carries no message")]
    NotAMessage(u8),
    /// The size or normal is not usable.
    #[error("cannot decode: {0}")]
    BadValue(String),
    /// The spec could not be built.
    #[error(transparent)]
    Kineme(#[from] KinemeError),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SizeSection {
    levels_m: Vec<f64>,
}

/// Where a receiver may be: the decoder's operating domain in distance (the paper's is 2 to 6 m).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RangeSection {
    min_m: f64,
    max_m: f64,
}

impl Default for RangeSection {
    fn default() -> Self {
        Self {
            min_m: 2.0,
            max_m: 6.0,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CodebookFile {
    duration_s: f64,
    words: BTreeMap<String, String>,
    size: SizeSection,
    #[serde(default)]
    range: RangeSection,
}

/// The codebook (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Codebook {
    /// Word per shape, in class-id order (index 0 = class 1).
    pub words: Vec<String>,
    /// Size levels (m), increasing.
    pub levels_m: Vec<f64>,
    /// Execution time of every kineme (s).
    pub duration_s: f64,
    /// Distances from the kineme's centre at which a receiver can read it (m): nearest, farthest.
    pub range_m: [f64; 2],
}

impl Codebook {
    /// Reads `configs/codebook.toml` (or another file).
    pub fn from_file(path: &Path) -> Result<Self, CodebookError> {
        let text = std::fs::read_to_string(path).map_err(|source| CodebookError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses a codebook; `name` is used in errors.
    pub fn from_toml_str(text: &str, name: &str) -> Result<Self, CodebookError> {
        let bad = |problem: String| CodebookError::Invalid {
            path: name.to_string(),
            problem,
        };
        let f: CodebookFile = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        let mut words = Vec::new();
        for shape in Shape::ALL {
            let w = f
                .words
                .get(shape.name())
                .ok_or_else(|| bad(format!("[words] has no entry for `{}`", shape.name())))?;
            if w.trim().is_empty() || words.contains(w) {
                return Err(bad(format!(
                    "[words] {} = {w:?}: words must be non-empty and distinct",
                    shape.name()
                )));
            }
            words.push(w.clone());
        }
        if let Some(k) = f.words.keys().find(|k| {
            k.parse::<Shape>()
                .map(|s| s.name() != k.as_str())
                .unwrap_or(true)
        }) {
            return Err(bad(format!("[words] `{k}` is not a shape name")));
        }
        let levels = f.size.levels_m;
        if levels.is_empty()
            || levels.iter().any(|l| !(l.is_finite() && *l > 0.0))
            || levels.windows(2).any(|w| w[1] <= w[0])
        {
            return Err(bad(format!(
                "[size] levels_m = {levels:?}: expected increasing positive sizes in metres"
            )));
        }
        if !(f.duration_s.is_finite() && f.duration_s > 0.0) {
            return Err(bad(format!(
                "duration_s = {}: expected a positive number of seconds",
                f.duration_s
            )));
        }
        let range = f.range;
        if !(range.min_m.is_finite() && range.min_m > 0.0 && range.max_m > range.min_m) {
            return Err(bad(format!(
                "[range] min_m = {}, max_m = {}: expected 0 < min_m < max_m (m)",
                range.min_m, range.max_m
            )));
        }
        Ok(Codebook {
            words,
            levels_m: levels,
            duration_s: f.duration_s,
            range_m: [range.min_m, range.max_m],
        })
    }

    /// The shipped codebook, `configs/codebook.toml`, built into the binary.
    pub fn embedded() -> Self {
        Self::from_toml_str(include_str!("../../configs/codebook.toml"), "codebook.toml")
            .expect("the shipped codebook is valid (tested)")
    }

    /// A checked message.
    pub fn message(
        &self,
        word: &str,
        level: usize,
        direction: Direction,
    ) -> Result<CodebookMessage, CodebookError> {
        let m = CodebookMessage {
            word: word.to_string(),
            level,
            direction,
        };
        self.check(&m)?;
        Ok(m)
    }

    /// The shape carrying a word.
    pub fn shape_of(&self, word: &str) -> Result<Shape, CodebookError> {
        self.words
            .iter()
            .position(|w| w == word)
            .map(|i| Shape::ALL[i])
            .ok_or_else(|| CodebookError::UnknownWord(word.to_string()))
    }

    fn check(&self, m: &CodebookMessage) -> Result<Shape, CodebookError> {
        let shape = self.shape_of(&m.word)?;
        if m.level >= self.levels_m.len() {
            return Err(CodebookError::BadLevel {
                level: m.level,
                levels: self.levels_m.len(),
            });
        }
        if !shape.traversal_fixes_normal_sign() && m.direction.axis() != m.direction {
            return Err(CodebookError::SignFree {
                shape,
                direction: m.direction.name(),
                use_instead: m.direction.axis().name(),
            });
        }
        Ok(shape)
    }

    /// Every message the codebook can carry.
    pub fn all_messages(&self) -> Vec<CodebookMessage> {
        let mut v = Vec::new();
        for (i, w) in self.words.iter().enumerate() {
            for level in 0..self.levels_m.len() {
                for d in Direction::ALL {
                    if Shape::ALL[i].traversal_fixes_normal_sign() || d.axis() == d {
                        v.push(CodebookMessage {
                            word: w.clone(),
                            level,
                            direction: d,
                        });
                    }
                }
            }
        }
        v
    }

    /// The kineme to fly for a message, centred at `centre` (observer frame, m); in-plane angle 0.
    pub fn encode(
        &self,
        m: &CodebookMessage,
        centre: Point3<f64>,
    ) -> Result<KinemeSpec, CodebookError> {
        let shape = self.check(m)?;
        Ok(KinemeSpec::new(
            shape,
            self.levels_m[m.level],
            m.direction.vector(),
            0.0,
            self.duration_s,
            centre,
        )?)
    }

    /// The message of a decoded kineme: class id, size (m) and normal (observer frame).
    pub fn decode(
        &self,
        class_id: u8,
        size_m: f64,
        normal: [f64; 3],
    ) -> Result<CodebookMessage, CodebookError> {
        let shape = Shape::from_class_id(class_id).ok_or(CodebookError::NotAMessage(class_id))?;
        if !size_m.is_finite() {
            return Err(CodebookError::BadValue(format!("size {size_m}")));
        }
        let n = Vector3::from(normal);
        if !(n.iter().all(|x| x.is_finite()) && n.norm() > 1e-9) {
            return Err(CodebookError::BadValue(format!("normal {normal:?}")));
        }
        let level = self
            .levels_m
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1 - size_m).abs().total_cmp(&(b.1 - size_m).abs()))
            .map(|(i, _)| i)
            .expect("at least one level");
        let mut direction = Direction::nearest(&n);
        if !shape.traversal_fixes_normal_sign() {
            direction = direction.axis();
        }
        Ok(CodebookMessage {
            word: self.words[shape.class_id() as usize - 1].clone(),
            level,
            direction,
        })
    }

    /// The message of a decoder [`Message`](crate::decoder::Message).
    pub fn decode_message(
        &self,
        m: &crate::decoder::Message,
    ) -> Result<CodebookMessage, CodebookError> {
        self.decode(m.class_id, f64::from(m.size_m), m.normal.map(f64::from))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn book() -> Codebook {
        Codebook::embedded()
    }

    #[test]
    fn every_message_round_trips() {
        let b = book();
        let all = b.all_messages();
        // 7 signed shapes × 6 directions + 2 sign-free × 3 axes, times the levels
        assert_eq!(all.len(), (7 * 6 + 2 * 3) * b.levels_m.len());
        for m in all {
            let spec = b.encode(&m, Point3::new(0.3, -0.2, 4.0)).unwrap();
            assert!((spec.duration_s - b.duration_s).abs() < 1e-12);
            let back = b
                .decode(spec.shape.class_id(), spec.size_m, spec.normal)
                .unwrap();
            assert_eq!(back, m);
        }
    }

    #[test]
    fn decoding_tolerates_decoder_error() {
        let b = book();
        let m = b.message("alert", 1, Direction::Away).unwrap();
        let spec = b.encode(&m, Point3::new(0.0, 0.0, 3.0)).unwrap();
        // 0.06 m size error and a 25° tilt of the normal still decode to the same message
        let tilt = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), 25f64.to_radians());
        let n = tilt * Vector3::from(spec.normal);
        let back = b
            .decode(spec.shape.class_id(), spec.size_m + 0.06, n.into())
            .unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn sign_free_shapes_carry_an_axis() {
        let b = book();
        let e = b.message("follow", 0, Direction::Left).unwrap_err();
        assert!(e.to_string().contains("use `right`"), "{e}");
        let back = b
            .decode(Shape::Lemniscate.class_id(), 0.6, [-1.0, 0.0, 0.0])
            .unwrap();
        assert_eq!(back.direction, Direction::Right);
        assert!(matches!(
            b.decode(0, 0.5, [0.0, 0.0, 1.0]),
            Err(CodebookError::NotAMessage(0))
        ));
    }

    #[test]
    fn bad_files_name_the_key() {
        let e = Codebook::from_toml_str(
            "duration_s = 8.0\n[words]\nsquare = \"a\"\n[size]\nlevels_m = [0.5]\n",
            "x",
        )
        .unwrap_err();
        assert!(e.to_string().contains("circle"), "{e}");
        let text = include_str!("../../configs/codebook.toml")
            .replace("[0.45, 0.6, 0.75, 0.9]", "[0.6, 0.45]");
        let e = Codebook::from_toml_str(&text, "x").unwrap_err();
        assert!(e.to_string().contains("levels_m"), "{e}");
    }
}
