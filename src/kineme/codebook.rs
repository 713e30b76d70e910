//! The codebook: what a kineme means, and which kineme to fly for a message.
//!
//! A message has three parts, one per decoder head:
//! - a command **word**, carried by the shape (class);
//! - a **level**, carried by the size, quantised to the levels of `configs/codebook.toml`;
//! - a **direction**, carried by the plane normal, one of six named in the codebook's
//!   `direction_frame` ([`DirectionFrame`]): the receiver's camera (x right, y down, z forward:
//!   right, left, up, down, toward the receiver, away), or the shared world frame (north, south,
//!   east, west, up, down), which every receiver reads alike with its own camera attitude.
//!
//! Encoding gives the [`KinemeSpec`] to fly (as the receiver's camera sees it, centred where the
//! caller says); decoding takes the decoder's class, size and normal back to the message
//! (nearest level, nearest direction).
//!
//! The lemniscate and the Lissajous figure have no traversal sense (`kineme::shapes`): their
//! normal's sign cannot be observed, and the dataset labels fold it towards the camera. They carry
//! an axis only: encoding accepts right, up or toward (north, east or up) for them, and decoding
//! folds left→right, down→up, away→toward (south→north, west→east).
//!
//! ```
//! use swarmsign::kineme::codebook::{Codebook, Direction};
//! use nalgebra::{Point3, Rotation3};
//!
//! let book = Codebook::from_toml_str(include_str!("../../configs/codebook.toml"), "codebook.toml").unwrap();
//! let msg = book.message("orbit", 2, Direction::Up).unwrap();
//! let camera = Rotation3::identity(); // the receiver's camera attitude (camera -> NED)
//! let spec = book.encode(&msg, Point3::new(0.0, 0.0, 4.0), &camera).unwrap();
//! let back = book.decode(spec.shape.class_id(), spec.size_m, spec.normal, None).unwrap();
//! assert_eq!(back, msg);
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Point3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

pub use super::direction::{Direction, DirectionFrame};
use super::{KinemeError, KinemeSpec, Shape};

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
    /// The direction is not one of the codebook's frame.
    #[error("`{direction}` is not a {frame}-frame direction; this codebook's are {expected}")]
    WrongFrame {
        /// Asked.
        direction: &'static str,
        /// The codebook's frame.
        frame: &'static str,
        /// Its six directions.
        expected: String,
    },
    /// A world-frame direction was asked of a decoded normal without the camera's attitude.
    #[error("this codebook's directions are in the world frame: decoding needs the receiver's camera attitude (listen --vehicle or --attitude)")]
    NeedsAttitude,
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
    #[serde(default)]
    direction_frame: DirectionFrame,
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
    /// The frame the directions are named in.
    pub direction_frame: DirectionFrame,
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
            direction_frame: f.direction_frame,
        })
    }

    /// The shipped codebook, `configs/codebook.toml`, built into the binary.
    pub fn embedded() -> Self {
        Self::from_toml_str(include_str!("../../configs/codebook.toml"), "codebook.toml")
            .expect("the shipped codebook is valid (tested)")
    }

    /// The codebook at `path`, or the shipped one when none is given.
    pub fn from_file_or_embedded(path: Option<&Path>) -> Result<Self, CodebookError> {
        path.map_or_else(|| Ok(Self::embedded()), Self::from_file)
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
        let frame = self.direction_frame;
        if !frame.directions().contains(&m.direction) {
            return Err(CodebookError::WrongFrame {
                direction: m.direction.name(),
                frame: frame.name(),
                expected: frame.directions().map(Direction::name).join(", "),
            });
        }
        if !shape.traversal_fixes_normal_sign() && frame.axis(m.direction) != m.direction {
            return Err(CodebookError::SignFree {
                shape,
                direction: m.direction.name(),
                use_instead: frame.axis(m.direction).name(),
            });
        }
        Ok(shape)
    }

    /// Every message the codebook can carry.
    pub fn all_messages(&self) -> Vec<CodebookMessage> {
        let frame = self.direction_frame;
        let mut v = Vec::new();
        for (i, w) in self.words.iter().enumerate() {
            for level in 0..self.levels_m.len() {
                for d in frame.directions() {
                    if Shape::ALL[i].traversal_fixes_normal_sign() || frame.axis(d) == d {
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

    /// The plane normal of a message in NED, for a receiver whose camera has the attitude
    /// `camera_to_ned` (used by receiver-frame codebooks only).
    pub fn normal_ned(
        &self,
        m: &CodebookMessage,
        camera_to_ned: &Rotation3<f64>,
    ) -> Result<Vector3<f64>, CodebookError> {
        self.check(m)?;
        let frame = self.direction_frame;
        let v = frame.vector(m.direction).expect("checked");
        Ok(match frame {
            DirectionFrame::Receiver => camera_to_ned * v,
            DirectionFrame::World => v,
        })
    }

    /// The kineme to fly for a message as the receiver's camera sees it (observer frame, centred
    /// at `centre`, m; in-plane angle 0); `camera_to_ned` is the camera's attitude.
    pub fn encode(
        &self,
        m: &CodebookMessage,
        centre: Point3<f64>,
        camera_to_ned: &Rotation3<f64>,
    ) -> Result<KinemeSpec, CodebookError> {
        let shape = self.check(m)?;
        let normal = camera_to_ned.inverse() * self.normal_ned(m, camera_to_ned)?;
        Ok(KinemeSpec::new(
            shape,
            self.levels_m[m.level],
            normal,
            0.0,
            self.duration_s,
            centre,
        )?)
    }

    /// The smallest size (m) a kineme of this codebook is read at: one level spacing (the
    /// smallest) below its smallest level, but no more than a third of that level below it. A
    /// smaller motion is a vehicle's wander: in the 50-message demo on PX4's straying vehicles
    /// (seed 11) four of a receiver's six spurious readings, in the entry hovers, measured
    /// 0.16-0.27 m. The third bounds a codebook with levels far apart: a size is read to about
    /// 0.07 m (1-sigma) off PX4's stray whatever the level, and with levels 0.6 and 1.0 m a cut
    /// at 0.2 m let 92 spurious readings through in five seeds where 0.4 m let 26 (session 22,
    /// tools/train/campaign/codebook_levels_session22.md).
    pub fn smallest_kineme_m(&self) -> f64 {
        let first = self.levels_m[0];
        let spacing = self
            .levels_m
            .windows(2)
            .map(|w| w[1] - w[0])
            .fold(f64::INFINITY, f64::min);
        (first - spacing.min(first / 3.0)).max(0.0)
    }

    /// The message of a decoded kineme: class id, size (m) and normal (observer frame). A
    /// world-frame codebook needs the camera's attitude, `camera_to_ned`.
    pub fn decode(
        &self,
        class_id: u8,
        size_m: f64,
        normal: [f64; 3],
        camera_to_ned: Option<&Rotation3<f64>>,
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
        let frame = self.direction_frame;
        let n = match (frame, camera_to_ned) {
            (DirectionFrame::Receiver, _) => n,
            (DirectionFrame::World, Some(r)) => r * n,
            (DirectionFrame::World, None) => return Err(CodebookError::NeedsAttitude),
        };
        let mut direction = frame.nearest(&n);
        if !shape.traversal_fixes_normal_sign() {
            direction = frame.axis(direction);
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
        camera_to_ned: Option<&Rotation3<f64>>,
    ) -> Result<CodebookMessage, CodebookError> {
        self.decode(
            m.class_id,
            f64::from(m.size_m),
            m.normal.map(f64::from),
            camera_to_ned,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn book() -> Codebook {
        Codebook::embedded()
    }

    #[test]
    fn the_smallest_kineme_is_a_level_below_the_smallest_level() {
        assert!((book().smallest_kineme_m() - 0.30).abs() < 1e-9);
        // at most a third of the smallest level below it: levels far apart, or only one
        let mut far = book();
        far.levels_m = vec![0.6, 1.0];
        assert!((far.smallest_kineme_m() - 0.4).abs() < 1e-9);
        far.levels_m = vec![0.6];
        assert!((far.smallest_kineme_m() - 0.4).abs() < 1e-9);
    }

    /// The coarse codebook is the shipped one but for its two levels: the same words, kineme
    /// duration and range, so that only the levels differ between the two.
    #[test]
    fn the_coarse_codebook_differs_only_in_its_levels() {
        let coarse = Codebook::from_toml_str(
            include_str!("../../configs/codebook_coarse.toml"),
            "codebook_coarse.toml",
        )
        .unwrap();
        assert_eq!(coarse.levels_m, vec![0.6, 1.0]);
        assert!((coarse.smallest_kineme_m() - 0.4).abs() < 1e-9);
        let shipped = book();
        assert_eq!(
            coarse.all_messages().len() * 2,
            shipped.all_messages().len()
        );
        assert_eq!(coarse.duration_s, shipped.duration_s);
        assert_eq!(coarse.range_m, shipped.range_m);
        for m in coarse.all_messages() {
            assert!(shipped.shape_of(&m.word).is_ok(), "{}", m.word);
        }
    }

    #[test]
    fn every_message_round_trips() {
        let b = book();
        let all = b.all_messages();
        // 7 signed shapes × 6 directions + 2 sign-free × 3 axes, times the levels
        assert_eq!(all.len(), (7 * 6 + 2 * 3) * b.levels_m.len());
        for m in all {
            let spec = b
                .encode(&m, Point3::new(0.3, -0.2, 4.0), &Rotation3::identity())
                .unwrap();
            assert!((spec.duration_s - b.duration_s).abs() < 1e-12);
            let back = b
                .decode(spec.shape.class_id(), spec.size_m, spec.normal, None)
                .unwrap();
            assert_eq!(back, m);
        }
    }

    #[test]
    fn decoding_tolerates_decoder_error() {
        let b = book();
        let m = b.message("alert", 1, Direction::Away).unwrap();
        let spec = b
            .encode(&m, Point3::new(0.0, 0.0, 3.0), &Rotation3::identity())
            .unwrap();
        // 0.06 m size error and a 25° tilt of the normal still decode to the same message
        let tilt = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), 25f64.to_radians());
        let n = tilt * Vector3::from(spec.normal);
        let back = b
            .decode(spec.shape.class_id(), spec.size_m + 0.06, n.into(), None)
            .unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn sign_free_shapes_carry_an_axis() {
        let b = book();
        let e = b.message("follow", 0, Direction::Left).unwrap_err();
        assert!(e.to_string().contains("use `right`"), "{e}");
        let back = b
            .decode(Shape::Lemniscate.class_id(), 0.6, [-1.0, 0.0, 0.0], None)
            .unwrap();
        assert_eq!(back.direction, Direction::Right);
        assert!(matches!(
            b.decode(0, 0.5, [0.0, 0.0, 1.0], None),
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

    fn world_book() -> Codebook {
        let text = format!(
            "direction_frame = \"world\"\n{}",
            include_str!("../../configs/codebook.toml")
        );
        Codebook::from_toml_str(&text, "world.toml").unwrap()
    }

    #[test]
    fn world_directions_read_the_same_from_every_heading() {
        let b = world_book();
        let all = b.all_messages();
        assert_eq!(all.len(), (7 * 6 + 2 * 3) * b.levels_m.len());
        // receivers level at every 30° of heading, each decoding what its camera saw
        for yaw_deg in (0..360).step_by(30) {
            let body = nalgebra::UnitQuaternion::from_euler_angles(
                0.0,
                0.0,
                f64::from(yaw_deg).to_radians(),
            );
            let camera = crate::frames::ned_to_camera(&body).inverse();
            for m in &all {
                let spec = b.encode(m, Point3::new(0.0, 0.0, 4.0), &camera).unwrap();
                let back = b
                    .decode(
                        spec.shape.class_id(),
                        spec.size_m,
                        spec.normal,
                        Some(&camera),
                    )
                    .unwrap();
                assert_eq!(&back, m, "yaw {yaw_deg}");
            }
        }
        // without an attitude there is no world direction to name
        assert!(matches!(
            b.decode(1, 0.6, [1.0, 0.0, 0.0], None),
            Err(CodebookError::NeedsAttitude)
        ));
    }

    #[test]
    fn each_frame_refuses_the_others_directions() {
        let e = world_book()
            .message("orbit", 0, Direction::Right)
            .unwrap_err();
        assert!(
            e.to_string().contains("north, south, east, west, up, down"),
            "{e}"
        );
        let e = book().message("orbit", 0, Direction::North).unwrap_err();
        assert!(e.to_string().contains("receiver-frame"), "{e}");
        let e = world_book()
            .message("follow", 0, Direction::West)
            .unwrap_err();
        assert!(e.to_string().contains("use `east`"), "{e}");
    }
}
