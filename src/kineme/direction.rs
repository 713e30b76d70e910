//! Message directions: a kineme's plane normal, named in one of two frames.
//!
//! - **receiver** (the default): the receiver's camera, x right, y down, z forward: right, left,
//!   up, down, toward (the receiver), away. The transmitter must know where the receiver is, and
//!   the message means that only to that receiver.
//! - **world**: the swarm's shared local NED frame: north, south, east, west, up, down. Every
//!   receiver reads the same direction, wherever it is and whichever way it faces: it turns the
//!   decoded camera-frame normal into NED with its own camera attitude (broadcast).
//!
//! Up and down name the same thing in both frames, since cameras are mounted level.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// A plane normal direction (see the module docs for the frames).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// Receiver frame +x.
    Right,
    /// Receiver frame −x.
    Left,
    /// Receiver frame −y (y points down), world −z (NED).
    Up,
    /// Receiver frame +y, world +z.
    Down,
    /// Receiver frame −z, towards the receiver.
    Toward,
    /// Receiver frame +z, away from the receiver.
    Away,
    /// World +x.
    North,
    /// World −x.
    South,
    /// World +y.
    East,
    /// World −y.
    West,
}

impl Direction {
    /// Every direction of both frames, in the order of their code (`receiver::sinks`).
    pub const ALL: [Direction; 10] = [
        Direction::Right,
        Direction::Left,
        Direction::Up,
        Direction::Down,
        Direction::Toward,
        Direction::Away,
        Direction::North,
        Direction::South,
        Direction::East,
        Direction::West,
    ];

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Direction::Right => "right",
            Direction::Left => "left",
            Direction::Up => "up",
            Direction::Down => "down",
            Direction::Toward => "toward",
            Direction::Away => "away",
            Direction::North => "north",
            Direction::South => "south",
            Direction::East => "east",
            Direction::West => "west",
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
                    "unknown direction `{s}`: expected one of right, left, up, down, toward, away \
                     (receiver frame) or north, south, east, west, up, down (world frame)"
                )
            })
    }
}

/// The frame a codebook names its directions in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DirectionFrame {
    /// The receiver's camera.
    #[default]
    Receiver,
    /// Local NED.
    World,
}

impl DirectionFrame {
    /// The six directions of the frame.
    pub fn directions(self) -> [Direction; 6] {
        use Direction::*;
        match self {
            DirectionFrame::Receiver => [Right, Left, Up, Down, Toward, Away],
            DirectionFrame::World => [North, South, East, West, Up, Down],
        }
    }

    /// The unit vector of `d` on the frame's axes (camera for the receiver frame, NED for the
    /// world frame); `None` when `d` is not one of the frame's.
    pub fn vector(self, d: Direction) -> Option<Vector3<f64>> {
        use Direction::*;
        let v = match (self, d) {
            (DirectionFrame::Receiver, Right) => Vector3::x(),
            (DirectionFrame::Receiver, Left) => -Vector3::x(),
            (DirectionFrame::Receiver, Up) => -Vector3::y(),
            (DirectionFrame::Receiver, Down) => Vector3::y(),
            (DirectionFrame::Receiver, Toward) => -Vector3::z(),
            (DirectionFrame::Receiver, Away) => Vector3::z(),
            (DirectionFrame::World, North) => Vector3::x(),
            (DirectionFrame::World, South) => -Vector3::x(),
            (DirectionFrame::World, East) => Vector3::y(),
            (DirectionFrame::World, West) => -Vector3::y(),
            (DirectionFrame::World, Up) => -Vector3::z(),
            (DirectionFrame::World, Down) => Vector3::z(),
            _ => return None,
        };
        Some(v)
    }

    /// The representative of `d`'s axis (right, up, toward; north, east, up), the only
    /// directions sign-free shapes carry.
    pub fn axis(self, d: Direction) -> Direction {
        let [first, ..] = self.directions();
        self.directions()
            .chunks(2)
            .find(|pair| pair.contains(&d))
            .map_or(first, |pair| pair[0])
    }

    /// The frame's direction nearest to `v` (largest dot product; `v` on the frame's axes).
    pub fn nearest(self, v: &Vector3<f64>) -> Direction {
        let score = |d: Direction| self.vector(d).expect("the frame's own").dot(v);
        self.directions()
            .into_iter()
            .reduce(|best, d| if score(d) > score(best) { d } else { best })
            .expect("six directions")
    }

    /// Lower-case name, as codebook files write it.
    pub fn name(self) -> &'static str {
        match self {
            DirectionFrame::Receiver => "receiver",
            DirectionFrame::World => "world",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_frame_has_three_axes_of_opposite_pairs() {
        for frame in [DirectionFrame::Receiver, DirectionFrame::World] {
            let dirs = frame.directions();
            for pair in dirs.chunks(2) {
                let (a, b) = (
                    frame.vector(pair[0]).unwrap(),
                    frame.vector(pair[1]).unwrap(),
                );
                assert!((a + b).norm() < 1e-12, "{pair:?}");
                assert_eq!(frame.axis(pair[1]), pair[0]);
                assert_eq!(
                    frame.nearest(&(a * 0.9 + Vector3::new(0.1, 0.1, 0.1))),
                    pair[0]
                );
            }
            for d in dirs {
                assert_eq!(d.name().parse::<Direction>().unwrap(), d);
            }
        }
        assert!(DirectionFrame::Receiver.vector(Direction::North).is_none());
        assert!(DirectionFrame::World.vector(Direction::Toward).is_none());
        assert!("sideways"
            .parse::<Direction>()
            .unwrap_err()
            .contains("north"));
    }
}
