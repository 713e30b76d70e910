//! Fence regions and their exact signed distances, in `LOCAL_NED` metres (x north, y east, z down).
//!
//! Every region is a box or a vertical prism (a polygon or a circle in north/east times an altitude
//! band). Signed distances are exact Euclidean distances to the boundary, positive inside, so they
//! are 1-Lipschitz and, for convex regions, concave: the trajectory certificate relies on both.

use nalgebra::{Point2, Point3, Vector2, Vector3};

use super::error::Problem;

/// An altitude interval (m); altitude is `-z` (up from the `LOCAL_NED` origin).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AltBand {
    min_alt_m: f64,
    max_alt_m: f64,
}

impl AltBand {
    /// Every altitude: the band of exclusion zones that name none (QGC and PX4 fences are 2-D).
    pub const UNBOUNDED: AltBand = AltBand {
        min_alt_m: f64::NEG_INFINITY,
        max_alt_m: f64::INFINITY,
    };

    /// The band `min_alt_m..max_alt_m` (m); either end may be infinite, and `min < max`.
    pub fn new(min_alt_m: f64, max_alt_m: f64) -> Result<Self, Problem> {
        if min_alt_m.is_nan() || max_alt_m.is_nan() || min_alt_m >= max_alt_m {
            return Err(Problem::EmptyInterval {
                what: "altitude band",
                min: min_alt_m,
                max: max_alt_m,
            });
        }
        Ok(Self {
            min_alt_m,
            max_alt_m,
        })
    }

    /// Lowest allowed altitude (m).
    pub fn min_alt_m(&self) -> f64 {
        self.min_alt_m
    }

    /// Highest allowed altitude (m).
    pub fn max_alt_m(&self) -> f64 {
        self.max_alt_m
    }

    /// Whether both ends are finite.
    pub fn is_bounded(&self) -> bool {
        self.min_alt_m.is_finite() && self.max_alt_m.is_finite()
    }

    /// The band `up_m` higher (infinite ends stay).
    fn raised(&self, up_m: f64) -> Self {
        Self {
            min_alt_m: self.min_alt_m + up_m,
            max_alt_m: self.max_alt_m + up_m,
        }
    }

    /// Signed distance (m) of altitude `alt_m` to the band's ends, positive inside.
    fn signed_distance(&self, alt_m: f64) -> f64 {
        (alt_m - self.min_alt_m).min(self.max_alt_m - alt_m)
    }
}

/// The geometry of a [`Region`], as validated by its constructor.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// Axis-aligned box between two `LOCAL_NED` corners (m).
    Box {
        /// Corner with the smallest north, east and down.
        min_ned_m: Point3<f64>,
        /// Corner with the largest north, east and down.
        max_ned_m: Point3<f64>,
    },
    /// Vertical prism over a simple polygon.
    Polygon {
        /// Vertices (north, east) in metres, without a closing repeat, ordered so that the
        /// shoelace area in (north, east) is positive (clockwise seen from above).
        vertices_ne_m: Vec<Point2<f64>>,
        /// Altitude band of the prism.
        band: AltBand,
    },
    /// Vertical cylinder.
    Circle {
        /// Centre (north, east) in metres.
        centre_ne_m: Point2<f64>,
        /// Radius (m), > 0.
        radius_m: f64,
        /// Altitude band of the cylinder.
        band: AltBand,
    },
}

/// One fence region (used as an inclusion or an exclusion zone by [`super::Geofence`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    shape: Shape,
    convex: bool,
}

impl Region {
    /// Axis-aligned box; `min_ned_m < max_ned_m` on every axis.
    pub fn aabb(min_ned_m: Point3<f64>, max_ned_m: Point3<f64>) -> Result<Self, Problem> {
        for (axis, what) in ["box north", "box east", "box down"]
            .into_iter()
            .enumerate()
        {
            let (min, max) = (min_ned_m[axis], max_ned_m[axis]);
            if !(min.is_finite() && max.is_finite()) {
                return Err(Problem::NotFinite);
            }
            if min >= max {
                return Err(Problem::EmptyInterval { what, min, max });
            }
        }
        Ok(Self {
            shape: Shape::Box {
                min_ned_m,
                max_ned_m,
            },
            convex: true,
        })
    }

    /// Vertical prism over a simple polygon (convex or not) given by its (north, east) vertices
    /// in metres, in either order. A closing vertex equal to the first is dropped.
    pub fn polygon(vertices_ne_m: &[Point2<f64>], band: AltBand) -> Result<Self, Problem> {
        let vertices = simple_polygon(vertices_ne_m)?;
        let convex = is_convex(&vertices);
        Ok(Self {
            shape: Shape::Polygon {
                vertices_ne_m: vertices,
                band,
            },
            convex,
        })
    }

    /// Vertical cylinder of `radius_m` > 0 around `centre_ne_m` (north, east), in metres.
    pub fn circle(centre_ne_m: Point2<f64>, radius_m: f64, band: AltBand) -> Result<Self, Problem> {
        if !(centre_ne_m.x.is_finite() && centre_ne_m.y.is_finite()) {
            return Err(Problem::NotFinite);
        }
        if !(radius_m > 0.0 && radius_m.is_finite()) {
            return Err(Problem::BadRadius(radius_m));
        }
        Ok(Self {
            shape: Shape::Circle {
                centre_ne_m,
                radius_m,
                band,
            },
            convex: true,
        })
    }

    /// The region moved `down_m` along `LOCAL_NED` z (negative: up).
    pub fn lowered(&self, down_m: f64) -> Self {
        let dz = nalgebra::Vector3::z() * down_m;
        let shape = match &self.shape {
            Shape::Box {
                min_ned_m,
                max_ned_m,
            } => Shape::Box {
                min_ned_m: min_ned_m + dz,
                max_ned_m: max_ned_m + dz,
            },
            Shape::Polygon {
                vertices_ne_m,
                band,
            } => Shape::Polygon {
                vertices_ne_m: vertices_ne_m.clone(),
                band: band.raised(-down_m),
            },
            Shape::Circle {
                centre_ne_m,
                radius_m,
                band,
            } => Shape::Circle {
                centre_ne_m: *centre_ne_m,
                radius_m: *radius_m,
                band: band.raised(-down_m),
            },
        };
        Self {
            shape,
            convex: self.convex,
        }
    }

    /// The validated geometry.
    pub fn shape(&self) -> &Shape {
        &self.shape
    }

    /// Whether the region is convex (boxes, circles, convex polygons).
    pub fn is_convex(&self) -> bool {
        self.convex
    }

    /// Whether the region is bounded in every direction (an inclusion zone must be).
    pub fn is_bounded(&self) -> bool {
        match &self.shape {
            Shape::Box { .. } => true,
            Shape::Polygon { band, .. } | Shape::Circle { band, .. } => band.is_bounded(),
        }
    }

    /// Exact signed Euclidean distance (m) from `p` (`LOCAL_NED`) to the region's boundary,
    /// positive inside.
    pub fn signed_distance(&self, p: &Point3<f64>) -> f64 {
        let ne = Point2::new(p.x, p.y);
        match &self.shape {
            Shape::Box {
                min_ned_m,
                max_ned_m,
            } => box_signed_distance(p, min_ned_m, max_ned_m),
            Shape::Polygon {
                vertices_ne_m,
                band,
            } => prism_signed_distance(
                polygon_signed_distance(vertices_ne_m, &ne),
                band.signed_distance(-p.z),
            ),
            Shape::Circle {
                centre_ne_m,
                radius_m,
                band,
            } => prism_signed_distance(
                radius_m - (ne - centre_ne_m).norm(),
                band.signed_distance(-p.z),
            ),
        }
    }

    /// The region shrunk by `margin_m` as constraints `a·p <= b`, for polyhedral convex regions
    /// (boxes and convex polygons); `None` for circles and non-convex polygons.
    pub(crate) fn shrunk_halfspaces(&self, margin_m: f64) -> Option<Vec<(Vector3<f64>, f64)>> {
        match &self.shape {
            Shape::Box {
                min_ned_m,
                max_ned_m,
            } => Some(box_halfspaces(min_ned_m, max_ned_m, margin_m)),
            Shape::Polygon {
                vertices_ne_m,
                band,
            } if self.convex => Some(prism_halfspaces(vertices_ne_m, band, margin_m)),
            _ => None,
        }
    }
}

/// Exact signed distance of a box, positive inside.
fn box_signed_distance(p: &Point3<f64>, min: &Point3<f64>, max: &Point3<f64>) -> f64 {
    let centre = nalgebra::center(min, max);
    let half = (max - min) / 2.0;
    // Per axis, how far `p` lies beyond the face (negative: inside the slab).
    let q = (p - centre).abs() - half;
    let outside = q.map(|v| v.max(0.0)).norm();
    let inside = q.max().min(0.0);
    -(outside + inside)
}

/// Exact signed distance of a product `A × I` from the signed distances to `A` and to `I`:
/// inside it is the nearer face; outside the two gaps add in quadrature.
fn prism_signed_distance(d_plane: f64, d_alt: f64) -> f64 {
    if d_plane < 0.0 && d_alt < 0.0 {
        -d_plane.hypot(d_alt)
    } else {
        d_plane.min(d_alt)
    }
}

/// The edges `(v_i, v_{i+1})` of a closed polygon.
fn edges(v: &[Point2<f64>]) -> impl Iterator<Item = (&Point2<f64>, &Point2<f64>)> {
    v.iter().zip(v.iter().cycle().skip(1))
}

/// Signed distance to a simple polygon: distance to the nearest edge, signed by the crossing
/// number (even-odd rule, exact for simple polygons).
fn polygon_signed_distance(v: &[Point2<f64>], q: &Point2<f64>) -> f64 {
    let mut dist = f64::INFINITY;
    let mut inside = false;
    for (a, b) in edges(v) {
        dist = dist.min(segment_distance(q, a, b));
        // Does the ray from q towards +north cross this edge?
        if (a.y > q.y) != (b.y > q.y) {
            let north_at = a.x + (q.y - a.y) * (b.x - a.x) / (b.y - a.y);
            if q.x < north_at {
                inside = !inside;
            }
        }
    }
    if inside {
        dist
    } else {
        -dist
    }
}

fn segment_distance(q: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>) -> f64 {
    let ab = b - a;
    let t = ((q - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
    (q - (a + ab * t)).norm()
}

fn cross(u: &Vector2<f64>, v: &Vector2<f64>) -> f64 {
    u.x * v.y - u.y * v.x
}

/// Twice the shoelace area in (north, east).
fn doubled_area(v: &[Point2<f64>]) -> f64 {
    edges(v).map(|(a, b)| cross(&a.coords, &b.coords)).sum()
}

/// Validates a simple polygon and returns it with positive orientation.
fn simple_polygon(input: &[Point2<f64>]) -> Result<Vec<Point2<f64>>, Problem> {
    if input.iter().any(|p| !(p.x.is_finite() && p.y.is_finite())) {
        return Err(Problem::NotFinite);
    }
    let mut v = input.to_vec();
    // Some tools (GeoJSON, some QGC exports) close the ring by repeating the first vertex.
    if v.len() > 1 && v.first() == v.last() {
        v.pop();
    }
    if v.len() < 3 {
        return Err(Problem::TooFewVertices(v.len()));
    }
    if let Some(i) = (0..v.len()).find(|&i| v[i] == v[(i + 1) % v.len()]) {
        return Err(Problem::RepeatedVertex((i + 1) % v.len()));
    }
    if let Some((i, j)) = first_intersection(&v) {
        return Err(Problem::SelfIntersecting(i, j));
    }
    if doubled_area(&v) < 0.0 {
        v.reverse();
    }
    Ok(v)
}

/// First pair of edges (by index, edge i runs from vertex i to i+1) that touch where they should
/// not: adjacent edges that fold back onto each other, or non-adjacent edges that meet at all.
fn first_intersection(v: &[Point2<f64>]) -> Option<(usize, usize)> {
    let n = v.len();
    let edge = |i: usize| (&v[i], &v[(i + 1) % n]);
    for i in 0..n {
        let (a, b) = edge(i);
        let (_, c) = edge((i + 1) % n);
        let (u, w) = (b - a, c - b);
        if cross(&u, &w) == 0.0 && u.dot(&w) < 0.0 {
            return Some((i, (i + 1) % n));
        }
        for j in i + 2..n {
            if i == 0 && j == n - 1 {
                continue; // adjacent through vertex 0
            }
            let (c, d) = edge(j);
            if segments_touch(a, b, c, d) {
                return Some((i, j));
            }
        }
    }
    None
}

fn orient(a: &Point2<f64>, b: &Point2<f64>, c: &Point2<f64>) -> f64 {
    cross(&(b - a), &(c - a))
}

/// Whether segments `ab` and `cd` share a point (crossing, touching or overlapping).
fn segments_touch(a: &Point2<f64>, b: &Point2<f64>, c: &Point2<f64>, d: &Point2<f64>) -> bool {
    let opposite = |s: f64, t: f64| (s > 0.0 && t < 0.0) || (s < 0.0 && t > 0.0);
    let (o1, o2) = (orient(a, b, c), orient(a, b, d));
    let (o3, o4) = (orient(c, d, a), orient(c, d, b));
    if opposite(o1, o2) && opposite(o3, o4) {
        return true;
    }
    (o1 == 0.0 && within_box(a, b, c))
        || (o2 == 0.0 && within_box(a, b, d))
        || (o3 == 0.0 && within_box(c, d, a))
        || (o4 == 0.0 && within_box(c, d, b))
}

/// Whether `p` (known collinear with `ab`) lies in the segment's bounding box.
fn within_box(a: &Point2<f64>, b: &Point2<f64>, p: &Point2<f64>) -> bool {
    p.x >= a.x.min(b.x) && p.x <= a.x.max(b.x) && p.y >= a.y.min(b.y) && p.y <= a.y.max(b.y)
}

/// Convex iff every turn has the orientation's sign (collinear vertices allowed).
fn is_convex(v: &[Point2<f64>]) -> bool {
    let n = v.len();
    (0..n).all(|i| orient(&v[i], &v[(i + 1) % n], &v[(i + 2) % n]) >= 0.0)
}

fn box_halfspaces(min: &Point3<f64>, max: &Point3<f64>, margin_m: f64) -> Vec<(Vector3<f64>, f64)> {
    (0..3)
        .flat_map(|axis| {
            let e = Vector3::ith(axis, 1.0);
            [(e, max[axis] - margin_m), (-e, -(min[axis] + margin_m))]
        })
        .collect()
}

/// Edge halfplanes moved inward by the margin, plus the band's floor and ceiling. For a convex
/// polygon this is exactly the set with clearance >= margin (the inner parallel body).
fn prism_halfspaces(v: &[Point2<f64>], band: &AltBand, margin_m: f64) -> Vec<(Vector3<f64>, f64)> {
    let mut out: Vec<_> = edges(v)
        .map(|(a, b)| {
            let d = (b - a).normalize();
            // Outward normal for positive orientation.
            let n = Vector3::new(d.y, -d.x, 0.0);
            (n, n.x * a.x + n.y * a.y - margin_m)
        })
        .collect();
    // altitude <= max - margin  <=>  -z <= max - margin;
    // altitude >= min + margin  <=>   z <= -(min + margin).
    out.push((-Vector3::z(), band.max_alt_m - margin_m));
    out.push((Vector3::z(), -(band.min_alt_m + margin_m)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn band() -> AltBand {
        AltBand::new(0.0, 10.0).unwrap()
    }

    fn pts(v: &[[f64; 2]]) -> Vec<Point2<f64>> {
        v.iter().map(|p| Point2::new(p[0], p[1])).collect()
    }

    /// L-shape: the 4 x 4 square minus its north-east 2 x 2 quadrant.
    fn l_shape() -> Region {
        let v = pts(&[
            [0.0, 0.0],
            [4.0, 0.0],
            [4.0, 2.0],
            [2.0, 2.0],
            [2.0, 4.0],
            [0.0, 4.0],
        ]);
        Region::polygon(&v, band()).unwrap()
    }

    #[test]
    fn box_distance_by_hand() {
        let b = Region::aabb(Point3::new(-2.0, -2.0, -2.5), Point3::new(2.0, 2.0, 0.0)).unwrap();
        // Centre of the 4 x 4 x 2.5 box: the nearest faces are floor and ceiling, 1.25 m away.
        assert!((b.signed_distance(&Point3::new(0.0, 0.0, -1.25)) - 1.25).abs() < 1e-12);
        assert!((b.signed_distance(&Point3::new(1.5, 0.0, -1.25)) - 0.5).abs() < 1e-12);
        // 3 m north, 1 m above the ceiling: outside by hypot(1, 1).
        let d = b.signed_distance(&Point3::new(3.0, 0.0, -3.5));
        assert!((d + 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn circle_distance_by_hand() {
        let c = Region::circle(Point2::new(1.0, 1.0), 2.0, band()).unwrap();
        assert!((c.signed_distance(&Point3::new(1.0, 1.0, -5.0)) - 2.0).abs() < 1e-12);
        assert!((c.signed_distance(&Point3::new(4.0, 1.0, -5.0)) + 1.0).abs() < 1e-12);
        // Inside the disc, 0.5 m above the 10 m ceiling.
        assert!((c.signed_distance(&Point3::new(1.0, 1.0, -10.5)) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn non_convex_polygon_distance() {
        let l = l_shape();
        assert!(!l.is_convex());
        let at = |n, e| l.signed_distance(&Point3::new(n, e, -5.0));
        assert!((at(1.0, 1.0) - 1.0).abs() < 1e-12);
        // In the missing quadrant, 1 m from both inner edges.
        assert!((at(3.0, 3.0) + 1.0).abs() < 1e-12);
        assert!((at(3.0, 2.5) + 0.5).abs() < 1e-12);
        // Inside, nearest to the re-entrant corner (2, 2).
        assert!((at(1.5, 1.5) - 0.5f64.sqrt()).abs() < 1e-12);
        assert!((at(3.0, 1.0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn orientation_is_normalised() {
        let cw = pts(&[[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]);
        let ccw: Vec<_> = cw.iter().rev().copied().collect();
        for v in [cw, ccw] {
            let r = Region::polygon(&v, band()).unwrap();
            assert!(r.is_convex());
            assert!((r.signed_distance(&Point3::new(0.5, 0.5, -5.0)) - 0.5).abs() < 1e-12);
        }
    }

    #[test]
    fn invalid_polygons_are_rejected() {
        let bowtie = pts(&[[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]);
        assert_eq!(
            Region::polygon(&bowtie, band()),
            Err(Problem::SelfIntersecting(0, 2))
        );
        let two = pts(&[[0.0, 0.0], [1.0, 1.0], [0.0, 0.0]]);
        assert_eq!(
            Region::polygon(&two, band()),
            Err(Problem::TooFewVertices(2))
        );
        let repeated = pts(&[[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]);
        assert_eq!(
            Region::polygon(&repeated, band()),
            Err(Problem::RepeatedVertex(2))
        );
        let spike = pts(&[[0.0, 0.0], [2.0, 0.0], [1.0, 0.0], [0.0, 1.0]]);
        assert!(matches!(
            Region::polygon(&spike, band()),
            Err(Problem::SelfIntersecting(..))
        ));
        let closed = pts(&[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]);
        assert!(Region::polygon(&closed, band()).is_ok());
    }

    #[test]
    fn invalid_bands_boxes_and_circles_are_rejected() {
        assert!(AltBand::new(2.0, 2.0).is_err());
        assert!(AltBand::new(f64::NAN, 2.0).is_err());
        let corner = Point3::new(0.0, 0.0, 0.0);
        assert!(matches!(
            Region::aabb(corner, Point3::new(1.0, 1.0, -1.0)),
            Err(Problem::EmptyInterval {
                what: "box down",
                ..
            })
        ));
        assert_eq!(
            Region::circle(Point2::origin(), -1.0, band()),
            Err(Problem::BadRadius(-1.0))
        );
    }

    #[test]
    fn convex_polygon_halfspaces_match_distance() {
        let v = pts(&[[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]]);
        let tri = Region::polygon(&v, band()).unwrap();
        let hs = tri.shrunk_halfspaces(0.0).unwrap();
        assert_eq!(hs.len(), 5);
        let p = Point3::new(0.5, 0.7, -3.0);
        let slack = hs
            .iter()
            .map(|(a, b)| b - a.dot(&p.coords))
            .fold(f64::INFINITY, f64::min);
        assert!((slack - tri.signed_distance(&p)).abs() < 1e-12);
        assert!(l_shape().shrunk_halfspaces(0.0).is_none());
    }
}
