//! The nine canonical shapes, as 2-D waypoint lists in the plane z = 0, normalised to unit size.
//!
//! Every shape is traversed so that, where its traversal fixes a rotation sense, that sense is
//! counter-clockwise seen from +z: the right-hand normal of the traversal is then +z, which
//! placement rotates onto the spec's normal. The lemniscate and the Lissajous figure sweep as much
//! area clockwise as counter-clockwise, so their traversal fixes no sign: for them the normal's sign
//! is a convention (the spec's normal is taken as given), and a decoder can only recover the plane.

use std::f64::consts::{PI, TAU};
use std::fmt;
use std::str::FromStr;

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

/// A kineme shape. The discriminant is the class id, fixed forever (0 is non-communicative).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[repr(u8)]
pub enum Shape {
    /// Square, 4 corners.
    Square = 1,
    /// Circle.
    Circle = 2,
    /// Equilateral triangle.
    Triangle = 3,
    /// Archimedean spiral, two turns outward.
    Spiral = 4,
    /// Five-pointed star outline.
    Star = 5,
    /// Heart.
    Heart = 6,
    /// Lemniscate of Bernoulli (figure eight).
    Lemniscate = 7,
    /// Lissajous figure, frequency ratio 3:2.
    Lissajous = 8,
    /// Four-petal rose, r = cos 2θ.
    Rose = 9,
}

/// Class names indexed by class id (0 = non-communicative).
pub const CLASS_NAMES: [&str; 10] = [
    "none",
    "square",
    "circle",
    "triangle",
    "spiral",
    "star",
    "heart",
    "lemniscate",
    "lissajous",
    "rose",
];

impl Shape {
    /// All shapes in class-id order.
    pub const ALL: [Shape; 9] = [
        Shape::Square,
        Shape::Circle,
        Shape::Triangle,
        Shape::Spiral,
        Shape::Star,
        Shape::Heart,
        Shape::Lemniscate,
        Shape::Lissajous,
        Shape::Rose,
    ];

    /// The class id (1..=9).
    pub fn class_id(self) -> u8 {
        self as u8
    }

    /// The shape of a class id, `None` for 0 or out of range.
    pub fn from_class_id(id: u8) -> Option<Shape> {
        Shape::ALL.get((id as usize).checked_sub(1)?).copied()
    }

    /// Lower-case name, as in configs and on the command line.
    pub fn name(self) -> &'static str {
        CLASS_NAMES[self.class_id() as usize]
    }

    /// Whether the traversal fixes the sign of the plane normal (see the module docs).
    pub fn traversal_fixes_normal_sign(self) -> bool {
        !matches!(self, Shape::Lemniscate | Shape::Lissajous)
    }

    /// The shape's waypoints, unit size, centred on the origin of its bounding box.
    pub fn waypoints(self) -> Vec<Point2<f64>> {
        normalise(self.raw_waypoints(), &self.dense_path())
    }

    /// The geometric path sampled densely, in the same normalisation as [`Shape::waypoints`].
    pub fn path(self) -> Vec<Point2<f64>> {
        let dense = self.dense_path();
        normalise(dense.clone(), &dense)
    }

    /// Waypoints before normalisation. Curves are sampled densely enough that the min-snap path
    /// stays close to the curve, sparsely enough that it does not stop-and-go.
    fn raw_waypoints(self) -> Vec<Point2<f64>> {
        match self {
            Shape::Square => polygon(4, PI / 4.0),
            Shape::Triangle => polygon(3, PI / 2.0),
            Shape::Star => star_outline(),
            _ => resample_by_arc_length(&sample_closed_or_open(self, 2001), self.waypoint_count()),
        }
    }

    fn waypoint_count(self) -> usize {
        match self {
            Shape::Circle => 16,
            Shape::Spiral => 17,
            Shape::Heart => 17,
            Shape::Lemniscate => 17,
            Shape::Lissajous => 25,
            Shape::Rose => 25,
            _ => unreachable!("polygons list their vertices"),
        }
    }

    /// The exact geometric path, sampled finely (for size normalisation and tests).
    fn dense_path(self) -> Vec<Point2<f64>> {
        match self {
            Shape::Square | Shape::Triangle | Shape::Star => {
                // Polygons: their vertices realise the largest distance, so the outline suffices.
                densify(&self.raw_waypoints(), 50)
            }
            _ => sample_closed_or_open(self, 2001),
        }
    }

    /// A point of the parametric curve at u ∈ [0, 1].
    fn curve(self, u: f64) -> Point2<f64> {
        let t = TAU * u;
        match self {
            Shape::Circle => Point2::new(t.cos(), t.sin()),
            Shape::Spiral => {
                // Two turns, radius growing linearly from 0.1 (a spiral from r = 0 would start with
                // an infinitely tight turn).
                let r = 0.1 + 0.9 * u;
                let a = 2.0 * t;
                Point2::new(r * a.cos(), r * a.sin())
            }
            Shape::Heart => {
                // Classic heart curve, traversed counter-clockwise (hence the minus on x).
                let x = 16.0 * t.sin().powi(3);
                let y = 13.0 * t.cos()
                    - 5.0 * (2.0 * t).cos()
                    - 2.0 * (3.0 * t).cos()
                    - (4.0 * t).cos();
                Point2::new(-x, y)
            }
            Shape::Lemniscate => {
                let d = 1.0 + t.sin().powi(2);
                Point2::new(t.cos() / d, t.sin() * t.cos() / d)
            }
            Shape::Lissajous => Point2::new((3.0 * t).sin(), (2.0 * t).sin()),
            Shape::Rose => {
                let r = (2.0 * t).cos();
                Point2::new(r * t.cos(), r * t.sin())
            }
            Shape::Square | Shape::Triangle | Shape::Star => unreachable!("polygons have no curve"),
        }
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Error for a shape name that is not in the alphabet.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown shape '{0}': expected one of square, circle, triangle, spiral, star, heart, lemniscate, lissajous, rose")]
pub struct UnknownShape(pub String);

impl FromStr for Shape {
    type Err = UnknownShape;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let lower = s.trim().to_ascii_lowercase();
        Shape::ALL
            .into_iter()
            .find(|shape| shape.name() == lower)
            .ok_or_else(|| UnknownShape(s.to_string()))
    }
}

/// Closed regular polygon, counter-clockwise, first vertex at angle `phase`, repeated at the end.
fn polygon(n: usize, phase: f64) -> Vec<Point2<f64>> {
    (0..=n)
        .map(|i| {
            let a = phase + TAU * i as f64 / n as f64;
            Point2::new(a.cos(), a.sin())
        })
        .collect()
}

/// Five-pointed star outline (outer and inner vertices alternating), closed, counter-clockwise.
fn star_outline() -> Vec<Point2<f64>> {
    // Inner radius of a regular pentagram's outline: cos(72°) / cos(36°).
    let inner = (2.0 * PI / 5.0).cos() / (PI / 5.0).cos();
    (0..=10)
        .map(|i| {
            let a = PI / 2.0 + PI * i as f64 / 5.0;
            let r = if i % 2 == 0 { 1.0 } else { inner };
            Point2::new(r * a.cos(), r * a.sin())
        })
        .collect()
}

fn sample_closed_or_open(shape: Shape, n: usize) -> Vec<Point2<f64>> {
    (0..n)
        .map(|i| shape.curve(i as f64 / (n - 1) as f64))
        .collect()
}

/// `n` points of a dense polyline, equally spaced along its length, keeping both ends. Equal
/// spacing gives the proportional time allocation equal segment times, which keeps the min-snap
/// path from ringing between unevenly spaced waypoints.
fn resample_by_arc_length(dense: &[Point2<f64>], n: usize) -> Vec<Point2<f64>> {
    let mut cumulative = Vec::with_capacity(dense.len());
    let mut total = 0.0;
    cumulative.push(0.0);
    for w in dense.windows(2) {
        total += (w[1] - w[0]).norm();
        cumulative.push(total);
    }
    let mut j = 0;
    (0..n)
        .map(|i| {
            let target = total * i as f64 / (n - 1) as f64;
            while j + 2 < cumulative.len() && cumulative[j + 1] < target {
                j += 1;
            }
            let span = (cumulative[j + 1] - cumulative[j]).max(1e-15);
            let f = ((target - cumulative[j]) / span).clamp(0.0, 1.0);
            dense[j] + (dense[j + 1] - dense[j]) * f
        })
        .collect()
}

/// Inserts `per_edge - 1` points on every edge of a polyline.
fn densify(points: &[Point2<f64>], per_edge: usize) -> Vec<Point2<f64>> {
    let mut out = Vec::with_capacity(points.len() * per_edge);
    for w in points.windows(2) {
        for k in 0..per_edge {
            out.push(w[0] + (w[1] - w[0]) * (k as f64 / per_edge as f64));
        }
    }
    out.push(*points.last().expect("non-empty"));
    out
}

/// Largest distance between two points of a set.
pub fn diameter(points: &[Point2<f64>]) -> f64 {
    let mut best: f64 = 0.0;
    for (i, a) in points.iter().enumerate() {
        for b in &points[i + 1..] {
            best = best.max((a - b).norm_squared());
        }
    }
    best.sqrt()
}

/// Scales and shifts `points` so that `reference` (the dense path) has unit diameter and its
/// bounding box is centred on the origin.
fn normalise(points: Vec<Point2<f64>>, reference: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let (lo, hi) = reference.iter().fold(
        (
            Point2::new(f64::INFINITY, f64::INFINITY),
            Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(p), hi.sup(p)),
    );
    let centre = nalgebra::center(&lo, &hi);
    let scale = 1.0 / diameter(reference);
    points
        .into_iter()
        .map(|p| Point2::from((p - centre) * scale))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn signed_area(points: &[Point2<f64>]) -> f64 {
        points
            .windows(2)
            .map(|w| w[0].x * w[1].y - w[1].x * w[0].y)
            .sum::<f64>()
            / 2.0
    }

    #[test]
    fn names_round_trip_and_ids_are_fixed() {
        for (i, shape) in Shape::ALL.into_iter().enumerate() {
            assert_eq!(shape.class_id() as usize, i + 1);
            assert_eq!(shape.name().parse::<Shape>().unwrap(), shape);
            assert_eq!(Shape::from_class_id(shape.class_id()), Some(shape));
        }
        assert_eq!(Shape::from_class_id(0), None);
        assert!("hexagon".parse::<Shape>().is_err());
        assert_eq!(" Star ".parse::<Shape>().unwrap(), Shape::Star);
    }

    #[test]
    fn every_shape_has_unit_size() {
        for shape in Shape::ALL {
            let d = diameter(&shape.path());
            assert!((d - 1.0).abs() < 1e-12, "{shape}: {d}");
            // Waypoints are points of the path, so they cannot be farther apart.
            assert!(diameter(&shape.waypoints()) <= 1.0 + 1e-12, "{shape}");
        }
    }

    #[test]
    fn traversal_sense_is_counter_clockwise_where_it_is_fixed() {
        for shape in Shape::ALL {
            let area = signed_area(&shape.path());
            if shape.traversal_fixes_normal_sign() {
                assert!(area > 0.05, "{shape}: signed area {area}");
            } else {
                assert!(area.abs() < 1e-3, "{shape}: signed area {area}");
            }
        }
    }

    #[test]
    fn no_repeated_consecutive_waypoints() {
        for shape in Shape::ALL {
            for w in shape.waypoints().windows(2) {
                assert!((w[1] - w[0]).norm() > 1e-3, "{shape}");
            }
        }
    }
}
