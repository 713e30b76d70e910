//! Message steps: a codebook message flown for a receiver at a known place.
//!
//! ```toml
//! [[step]]
//! type = "message"
//! word = "orbit"            # the codebook's command word (the shape)
//! level = 2                 # size level index, 0 = smallest
//! direction = "right"       # in the receiver's camera: right, left, up, down, toward, away
//! receiver_m = [-4, 0, -1.3]  # where the receiver is (script frame, NED, m), or:
//! # receiver_bearing_deg = 180  # its compass bearing seen from the kineme's centre
//! # receiver_range_m = 4        # and its distance, at the centre's height
//! # centre_m = [0, 0, -1.3]     # the kineme's centre (default: where the vehicle is)
//! # hover_s = 4                 # preamble hover at the entry point
//! # after_hover_s = 1.5         # hover after the kineme
//! # duration_s = 8              # kineme duration (default: the codebook's)
//! ```
//!
//! [`expand`] turns the step into the protocol every receiver expects: a transit to the kineme's
//! entry point, a hover there, the kineme, a short hover. The preamble hover keeps the transit
//! out of the windows the receiver decides on (those end about a second after the kineme and
//! start 12 s earlier); the closing hover lets them see the kineme end in stillness.
//!
//! In a receiver-frame codebook (the default) the receiver's camera is taken as level and facing
//! the kineme's centre, so the direction's plane normal follows from the two positions alone:
//! "right" is the receiver's right, "toward" points at it. In a world-frame codebook the
//! direction is north, south, east, west, up or down whoever watches (a broadcast), and the
//! receiver may be left out; when it is given, its range is still checked.

use nalgebra::{Point3, UnitQuaternion, Vector3};
use serde::Deserialize;

use crate::frames::ned_to_camera;
use crate::kineme::codebook::{Codebook, CodebookMessage, Direction, DirectionFrame};
use crate::kineme::KinemeSpec;

/// Default preamble hover at the kineme's entry point (s).
pub const PREAMBLE_HOVER_S: f64 = 4.0;
/// Default hover after the kineme (s).
pub const AFTER_HOVER_S: f64 = 1.5;

fn default_preamble() -> f64 {
    PREAMBLE_HOVER_S
}
fn default_after() -> f64 {
    AFTER_HOVER_S
}

/// A `type = "message"` step as written (see the module docs).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MessageStep {
    /// Command word.
    pub word: String,
    /// Size level index.
    pub level: usize,
    /// Direction in the receiver's camera.
    pub direction: Direction,
    /// Receiver position (script frame, m).
    pub receiver_m: Option<[f64; 3]>,
    /// Receiver's compass bearing from the kineme's centre (deg, clockwise from north).
    pub receiver_bearing_deg: Option<f64>,
    /// Receiver's distance from the kineme's centre (m), with `receiver_bearing_deg`.
    pub receiver_range_m: Option<f64>,
    /// Kineme centre (script frame, m); default: where the vehicle is when the step begins.
    pub centre_m: Option<[f64; 3]>,
    /// Preamble hover at the entry point (s).
    #[serde(default = "default_preamble")]
    pub hover_s: f64,
    /// Hover after the kineme (s).
    #[serde(default = "default_after")]
    pub after_hover_s: f64,
    /// Kineme duration (s); default: the codebook's.
    pub duration_s: Option<f64>,
}

/// Where the receiver is, as the step gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReceiverAt {
    /// A position in the script frame (m).
    Position([f64; 3]),
    /// Compass bearing (deg) and distance (m) from the kineme's centre, at its height.
    Bearing {
        /// Clockwise from north (deg).
        bearing_deg: f64,
        /// Distance (m).
        range_m: f64,
    },
}

impl MessageStep {
    /// A message step for `m`, with the protocol's default hovers and the codebook's duration.
    pub fn new(m: &CodebookMessage, receiver: ReceiverAt) -> Self {
        let (receiver_m, receiver_bearing_deg, receiver_range_m) = match receiver {
            ReceiverAt::Position(p) => (Some(p), None, None),
            ReceiverAt::Bearing {
                bearing_deg,
                range_m,
            } => (None, Some(bearing_deg), Some(range_m)),
        };
        Self {
            word: m.word.clone(),
            level: m.level,
            direction: m.direction,
            receiver_m,
            receiver_bearing_deg,
            receiver_range_m,
            centre_m: None,
            hover_s: PREAMBLE_HOVER_S,
            after_hover_s: AFTER_HOVER_S,
            duration_s: None,
        }
    }

    /// The receiver as given (`None`: not given); an error names what is wrong or doubled.
    pub fn receiver(&self) -> Result<Option<ReceiverAt>, String> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        match (
            self.receiver_m,
            self.receiver_bearing_deg,
            self.receiver_range_m,
        ) {
            (None, None, None) => Ok(None),
            (Some(p), None, None) if finite(&p) => Ok(Some(ReceiverAt::Position(p))),
            (Some(p), None, None) => Err(format!("receiver_m must be finite, got {p:?}")),
            (None, Some(b), Some(r)) if b.is_finite() && r.is_finite() && r > 0.0 => {
                Ok(Some(ReceiverAt::Bearing {
                    bearing_deg: b,
                    range_m: r,
                }))
            }
            (None, Some(b), Some(r)) => Err(format!(
                "receiver_bearing_deg {b} and receiver_range_m {r}: expected a finite bearing and a positive range"
            )),
            _ => Err("give the receiver as receiver_m = [n, e, d], or as receiver_bearing_deg \
                 with receiver_range_m (one of the two)"
                .into()),
        }
    }

    /// The codebook message, checked.
    pub fn message(&self, book: &Codebook) -> Result<CodebookMessage, String> {
        book.message(&self.word, self.level, self.direction)
            .map_err(|e| e.to_string())
    }

    /// Checks everything that does not depend on where the flight starts.
    pub fn validate(&self, book: &Codebook) -> Result<(), String> {
        self.message(book)?;
        if self.receiver()?.is_none() && book.direction_frame == DirectionFrame::Receiver {
            return Err(
                "give the receiver as receiver_m = [n, e, d], or as receiver_bearing_deg \
                 with receiver_range_m: this codebook's directions are the receiver's own"
                    .into(),
            );
        }
        if !(self.hover_s > 0.0 && self.hover_s.is_finite()) {
            return Err(format!("hover_s must be positive, got {}", self.hover_s));
        }
        if !(self.after_hover_s >= 0.0 && self.after_hover_s.is_finite()) {
            return Err(format!(
                "after_hover_s must be 0 or more, got {}",
                self.after_hover_s
            ));
        }
        if let Some(d) = self.duration_s {
            if !(d > 0.0 && d.is_finite()) {
                return Err(format!("duration_s must be positive, got {d}"));
            }
        }
        if let Some(c) = self.centre_m {
            if !c.iter().all(|x| x.is_finite()) {
                return Err(format!("centre_m must be finite, got {c:?}"));
            }
        }
        Ok(())
    }
}

/// A message step worked out for one flight: the kineme to fly and why it may not be flown.
#[derive(Debug, Clone)]
pub struct Expansion {
    /// What is said.
    pub message: CodebookMessage,
    /// The kineme, LOCAL_NED.
    pub spec: KinemeSpec,
    /// The receiver, when the step names one.
    pub receiver: Option<ReceiverPlace>,
    /// Reasons to refuse the step (receiver out of range, no level view of the kineme).
    pub refusals: Vec<String>,
}

/// Where a message's receiver is, worked out.
#[derive(Debug, Clone, Copy)]
pub struct ReceiverPlace {
    /// Position (LOCAL_NED, m).
    pub ned_m: Point3<f64>,
    /// Distance from the kineme's centre (m).
    pub range_m: f64,
    /// Compass bearing seen from the centre (deg, 0 to 360).
    pub bearing_deg: f64,
}

/// Works out a validated message step whose kineme is centred at `centre` (LOCAL_NED); script
/// positions are offset by `origin` (the script frame's origin in LOCAL_NED).
pub fn expand(
    step: &MessageStep,
    book: &Codebook,
    centre: Point3<f64>,
    origin: Vector3<f64>,
) -> Result<Expansion, String> {
    let message = step.message(book)?;
    let receiver_ned = step.receiver()?.map(|at| match at {
        ReceiverAt::Position(p) => Point3::from(Vector3::from(p) + origin),
        ReceiverAt::Bearing {
            bearing_deg,
            range_m,
        } => {
            let (s, c) = bearing_deg.to_radians().sin_cos();
            centre + Vector3::new(c, s, 0.0) * range_m
        }
    });
    let mut refusals = Vec::new();
    let mut camera_to_ned = nalgebra::Rotation3::identity();
    let receiver = receiver_ned.map(|ned_m| {
        let offset = ned_m - centre;
        let range_m = offset.norm();
        refusals.extend(range_refusal(range_m, book.range_m));
        let horizontal = offset.xy().norm();
        // A level camera facing the centre: its yaw points from the receiver to the centre.
        if horizontal < 0.1 && book.direction_frame == DirectionFrame::Receiver {
            refusals.push(format!(
                "the receiver is {horizontal:.2} m from the vertical through the kineme's centre: \
                 a level camera cannot face it"
            ));
        }
        let yaw = (-offset.y).atan2(-offset.x);
        camera_to_ned = ned_to_camera(&UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)).inverse();
        ReceiverPlace {
            ned_m,
            range_m,
            bearing_deg: offset.y.atan2(offset.x).to_degrees().rem_euclid(360.0),
        }
    });
    let normal = book
        .normal_ned(&message, &camera_to_ned)
        .map_err(|e| e.to_string())?;
    let shape = book.shape_of(&message.word).map_err(|e| e.to_string())?;
    let spec = KinemeSpec::new(
        shape,
        book.levels_m[message.level],
        normal,
        0.0,
        step.duration_s.unwrap_or(book.duration_s),
        centre,
    )
    .map_err(|e| e.to_string())?;
    Ok(Expansion {
        message,
        spec,
        receiver,
        refusals,
    })
}

/// Why a receiver `range_m` from the kineme's centre cannot read it, if it cannot.
fn range_refusal(range_m: f64, [near, far]: [f64; 2]) -> Option<String> {
    if range_m > far {
        Some(format!(
            "the receiver is {range_m:.2} m from the kineme's centre, beyond the codebook's \
             operating range of {far:.1} m by {:.2} m",
            range_m - far
        ))
    } else if range_m < near {
        Some(format!(
            "the receiver is {range_m:.2} m from the kineme's centre, {:.2} m closer than the \
             codebook's nearest {near:.1} m",
            near - range_m
        ))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(direction: Direction, receiver: ReceiverAt) -> MessageStep {
        let book = Codebook::embedded();
        MessageStep::new(&book.message("orbit", 2, direction).unwrap(), receiver)
    }

    fn normal_for(direction: Direction, receiver: ReceiverAt) -> Vector3<f64> {
        let e = expand(
            &step(direction, receiver),
            &Codebook::embedded(),
            Point3::new(0.0, 0.0, -1.3),
            Vector3::new(0.0, 0.0, 0.0),
        )
        .unwrap();
        assert!(e.refusals.is_empty(), "{:?}", e.refusals);
        Vector3::from(e.spec.normal)
    }

    #[test]
    fn directions_follow_the_receivers_view() {
        let near = |a: Vector3<f64>, b: [f64; 3]| (a - Vector3::from(b)).norm() < 1e-9;
        // South of the centre, looking north: right is east, toward is south.
        let south = ReceiverAt::Position([-4.0, 0.0, -1.3]);
        assert!(near(normal_for(Direction::Right, south), [0.0, 1.0, 0.0]));
        assert!(near(normal_for(Direction::Toward, south), [-1.0, 0.0, 0.0]));
        assert!(near(normal_for(Direction::Up, south), [0.0, 0.0, -1.0]));
        // East of it, looking west: right is north, toward is east.
        let east = ReceiverAt::Bearing {
            bearing_deg: 90.0,
            range_m: 3.0,
        };
        assert!(near(normal_for(Direction::Right, east), [1.0, 0.0, 0.0]));
        assert!(near(normal_for(Direction::Toward, east), [0.0, 1.0, 0.0]));
        // A receiver lower than the kineme still has a level camera: up stays up.
        let low = ReceiverAt::Position([0.0, -4.0, 0.0]);
        assert!(near(normal_for(Direction::Up, low), [0.0, 0.0, -1.0]));
        assert!(near(normal_for(Direction::Right, low), [-1.0, 0.0, 0.0]));
    }

    #[test]
    fn both_ways_of_giving_the_receiver_agree() {
        let book = Codebook::embedded();
        let centre = Point3::new(1.0, 2.0, -1.5);
        let by_bearing = expand(
            &step(
                Direction::Left,
                ReceiverAt::Bearing {
                    bearing_deg: 225.0,
                    range_m: 5.0,
                },
            ),
            &book,
            centre,
            Vector3::zeros(),
        )
        .unwrap();
        let p = by_bearing.receiver.unwrap().ned_m;
        // The same place given in a script frame offset by `origin`.
        let origin = Vector3::new(0.5, -0.5, 0.2);
        let by_position = expand(
            &step(
                Direction::Left,
                ReceiverAt::Position((p.coords - origin).into()),
            ),
            &book,
            centre,
            origin,
        )
        .unwrap();
        assert!((by_bearing.receiver.unwrap().range_m - 5.0).abs() < 1e-9);
        assert!((by_position.receiver.unwrap().bearing_deg - 225.0).abs() < 1e-9);
        let (a, b) = (
            Vector3::from(by_bearing.spec.normal),
            Vector3::from(by_position.spec.normal),
        );
        assert!((a - b).norm() < 1e-9);
    }

    #[test]
    fn receivers_outside_the_operating_range_are_refused_by_how_much() {
        let book = Codebook::embedded();
        let far = expand(
            &step(Direction::Right, ReceiverAt::Position([-7.5, 0.0, -1.3])),
            &book,
            Point3::new(0.0, 0.0, -1.3),
            Vector3::zeros(),
        )
        .unwrap();
        assert_eq!(far.refusals.len(), 1);
        assert!(far.refusals[0].contains("beyond") && far.refusals[0].contains("by 1.50 m"));
        let above = expand(
            &step(Direction::Right, ReceiverAt::Position([0.0, 0.0, -4.0])),
            &book,
            Point3::new(0.0, 0.0, -1.3),
            Vector3::zeros(),
        )
        .unwrap();
        assert!(above.refusals.iter().any(|r| r.contains("cannot face it")));
    }

    #[test]
    fn mistakes_in_the_step_are_named() {
        let book = Codebook::embedded();
        let mut s = step(Direction::Right, ReceiverAt::Position([-4.0, 0.0, -1.3]));
        s.receiver_range_m = Some(4.0);
        assert!(s.validate(&book).unwrap_err().contains("one of the two"));
        s.receiver_m = None;
        assert!(s.validate(&book).unwrap_err().contains("one of the two"));
        s.receiver_range_m = None;
        assert!(s
            .validate(&book)
            .unwrap_err()
            .contains("the receiver's own"));
        s.receiver_range_m = Some(4.0);
        s.receiver_bearing_deg = Some(10.0);
        assert!(s.validate(&book).is_ok());
        s.word = "dance".into();
        assert!(s.validate(&book).unwrap_err().contains("dance"));
        s.word = "follow".into();
        s.direction = Direction::Left;
        assert!(s.validate(&book).unwrap_err().contains("use `right`"));
        s.direction = Direction::Right;
        s.level = 9;
        assert!(s.validate(&book).unwrap_err().contains("level 9"));
        s.level = 0;
        s.hover_s = 0.0;
        assert!(s.validate(&book).unwrap_err().contains("hover_s"));
    }

    #[test]
    fn world_directions_need_no_receiver_and_ignore_its_heading() {
        let text = format!(
            "direction_frame = \"world\"\n{}",
            include_str!("../../configs/codebook.toml")
        );
        let book = Codebook::from_toml_str(&text, "world.toml").unwrap();
        let m = book.message("orbit", 1, Direction::East).unwrap();
        let centre = Point3::new(0.0, 0.0, -1.3);
        let broadcast = MessageStep::new(&m, ReceiverAt::Position([0.0; 3]));
        let broadcast = MessageStep {
            receiver_m: None,
            ..broadcast
        };
        broadcast.validate(&book).unwrap();
        let e = expand(&broadcast, &book, centre, Vector3::zeros()).unwrap();
        assert!(e.receiver.is_none() && e.refusals.is_empty());
        assert!((Vector3::from(e.spec.normal) - Vector3::y()).norm() < 1e-12);
        // a receiver to the west, facing east, changes nothing but is range-checked
        let west = MessageStep::new(
            &m,
            ReceiverAt::Bearing {
                bearing_deg: 270.0,
                range_m: 6.5,
            },
        );
        let e = expand(&west, &book, centre, Vector3::zeros()).unwrap();
        assert!((Vector3::from(e.spec.normal) - Vector3::y()).norm() < 1e-12);
        assert!(e.refusals[0].contains("by 0.50 m"), "{:?}", e.refusals);
    }
}
