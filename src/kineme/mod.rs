//! The kineme alphabet: canonical shapes, the kineme spec, and its placement in 3-D.
//!
//! A spec is frame-agnostic: its normal and centre are in whatever frame the caller works in
//! (LOCAL_NED for flight, the observer's camera frame for the dataset). Placement is the paper's
//! step 2: scale by the size, rotate the canonical +z onto the normal, rotate in the plane by the
//! in-plane angle, translate to the centre.

pub mod codebook;
pub mod direction;
mod shapes;

pub use shapes::{diameter, Shape, UnknownShape, CLASS_NAMES};

use nalgebra::{Point3, Rotation3, Unit, Vector3};
use serde::{Deserialize, Serialize};

/// Why a kineme spec was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KinemeError {
    /// Size not a positive finite number.
    #[error("kineme size must be a positive number of metres, got {0}")]
    BadSize(f64),
    /// Duration not a positive finite number.
    #[error("kineme duration must be a positive number of seconds, got {0}")]
    BadDuration(f64),
    /// Normal of zero length or not finite.
    #[error("kineme normal must be a non-zero finite vector, got [{}, {}, {}]", .0[0], .0[1], .0[2])]
    BadNormal([f64; 3]),
    /// Angle or centre not finite.
    #[error("kineme {0} must be finite")]
    NotFinite(&'static str),
}

/// What to fly: shape, size, plane and timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KinemeSpec {
    /// The shape.
    pub shape: Shape,
    /// Largest distance between two points of the path (m).
    pub size_m: f64,
    /// Unit normal of the kineme's plane (right-hand rule of the traversal).
    pub normal: [f64; 3],
    /// Rotation about the normal after alignment (rad).
    #[serde(default)]
    pub angle_rad: f64,
    /// Execution time T_exec (s).
    pub duration_s: f64,
    /// Centre of the shape's bounding box (m).
    pub centre_m: [f64; 3],
}

impl KinemeSpec {
    /// A validated spec; the normal is normalised.
    pub fn new(
        shape: Shape,
        size_m: f64,
        normal: Vector3<f64>,
        angle_rad: f64,
        duration_s: f64,
        centre: Point3<f64>,
    ) -> Result<Self, KinemeError> {
        let spec = KinemeSpec {
            shape,
            size_m,
            normal: normal.into(),
            angle_rad,
            duration_s,
            centre_m: centre.coords.into(),
        };
        spec.validated()
    }

    /// Checks every field and returns the spec with a unit normal.
    pub fn validated(mut self) -> Result<Self, KinemeError> {
        if !(self.size_m.is_finite() && self.size_m > 0.0) {
            return Err(KinemeError::BadSize(self.size_m));
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return Err(KinemeError::BadDuration(self.duration_s));
        }
        if !self.angle_rad.is_finite() {
            return Err(KinemeError::NotFinite("angle"));
        }
        if !self.centre_m.iter().all(|c| c.is_finite()) {
            return Err(KinemeError::NotFinite("centre"));
        }
        let n = Vector3::from(self.normal);
        let len = n.norm();
        if !(len.is_finite() && len > 1e-9) {
            return Err(KinemeError::BadNormal(self.normal));
        }
        self.normal = (n / len).into();
        Ok(self)
    }

    /// Unit normal.
    pub fn normal(&self) -> Unit<Vector3<f64>> {
        Unit::new_normalize(Vector3::from(self.normal))
    }

    /// Centre point.
    pub fn centre(&self) -> Point3<f64> {
        Point3::from(Vector3::from(self.centre_m))
    }

    /// The rotation from the canonical frame (shape in z = 0, traversal normal +z) to the
    /// kineme's plane, including the in-plane angle.
    pub fn rotation(&self) -> Rotation3<f64> {
        let n = self.normal();
        // Shortest arc from +z; when the normal is -z that arc is not unique: turn about x.
        let align = Rotation3::rotation_between(&Vector3::z(), &n).unwrap_or_else(|| {
            Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        Rotation3::from_axis_angle(&n, self.angle_rad) * align
    }

    /// Places canonical 2-D points in 3-D.
    pub fn place(&self, points: &[nalgebra::Point2<f64>]) -> Vec<Point3<f64>> {
        let r = self.rotation();
        let c = self.centre();
        points
            .iter()
            .map(|p| c + r * Vector3::new(p.x, p.y, 0.0) * self.size_m)
            .collect()
    }

    /// The kineme's waypoints in 3-D.
    pub fn waypoints(&self) -> Vec<Point3<f64>> {
        self.place(&self.shape.waypoints())
    }

    /// The geometric path in 3-D, densely sampled.
    pub fn path(&self) -> Vec<Point3<f64>> {
        self.place(&self.shape.path())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn diameter3(points: &[Point3<f64>]) -> f64 {
        let mut best: f64 = 0.0;
        for (i, a) in points.iter().enumerate() {
            for b in &points[i + 1..] {
                best = best.max((a - b).norm());
            }
        }
        best
    }

    /// Right-hand normal of a traversal: the direction of Σ p_i × p_{i+1} about the centroid.
    fn traversal_normal(points: &[Point3<f64>]) -> Vector3<f64> {
        let c = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / points.len() as f64;
        points
            .windows(2)
            .map(|w| (w[0].coords - c).cross(&(w[1].coords - c)))
            .fold(Vector3::zeros(), |a, v| a + v)
    }

    fn shape_strategy() -> impl Strategy<Value = Shape> {
        (0usize..9).prop_map(|i| Shape::ALL[i])
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn placement_is_planar_sized_and_oriented(
            shape in shape_strategy(),
            size in 0.01f64..2.0,
            nx in -1.0f64..1.0, ny in -1.0f64..1.0, nz in -1.0f64..1.0,
            angle in -3.2f64..3.2,
            cx in -5.0f64..5.0, cy in -5.0f64..5.0, cz in -5.0f64..5.0,
        ) {
            let n = Vector3::new(nx, ny, nz);
            prop_assume!(n.norm() > 0.1);
            let spec = KinemeSpec::new(shape, size, n, angle, 5.0, Point3::new(cx, cy, cz)).unwrap();
            let path = spec.path();
            let unit_n = spec.normal().into_inner();
            for p in &path {
                prop_assert!((p - spec.centre()).dot(&unit_n).abs() < 1e-9 * (1.0 + size));
            }
            // Placement is a similarity: distances scale by the size exactly.
            let canonical = shape.waypoints();
            let placed = spec.waypoints();
            let d = diameter3(&placed);
            prop_assert!((d - size * diameter(&canonical)).abs() < 1e-9 * size, "diameter {} vs {}", d, size);
            if shape.traversal_fixes_normal_sign() {
                let tn = traversal_normal(&path);
                prop_assert!(tn.normalize().dot(&unit_n) > 0.999);
            }
        }
    }

    #[test]
    fn exact_size_after_placement() {
        let spec =
            KinemeSpec::new(Shape::Square, 0.8, Vector3::y(), 0.3, 6.0, Point3::origin()).unwrap();
        let corners = spec.waypoints();
        assert!((diameter3(&corners) - 0.8).abs() < 1e-12);
    }

    #[test]
    fn antiparallel_normal_is_handled() {
        let spec = KinemeSpec::new(
            Shape::Circle,
            1.0,
            -Vector3::z(),
            0.0,
            6.0,
            Point3::origin(),
        )
        .unwrap();
        let tn = traversal_normal(&spec.path());
        assert!(tn.normalize().dot(&-Vector3::z()) > 0.999);
    }

    #[test]
    fn bad_specs_are_refused() {
        let ok =
            |s, d, n: Vector3<f64>| KinemeSpec::new(Shape::Star, s, n, 0.0, d, Point3::origin());
        assert_eq!(ok(-1.0, 5.0, Vector3::z()), Err(KinemeError::BadSize(-1.0)));
        assert_eq!(
            ok(1.0, 0.0, Vector3::z()),
            Err(KinemeError::BadDuration(0.0))
        );
        assert!(matches!(
            ok(1.0, 5.0, Vector3::zeros()),
            Err(KinemeError::BadNormal(_))
        ));
        assert!(matches!(
            ok(f64::NAN, 5.0, Vector3::z()),
            Err(KinemeError::BadSize(_))
        ));
    }

    #[test]
    fn spec_toml_rejects_unknown_keys() {
        let good = "shape = \"heart\"\nsize_m = 0.5\nnormal = [0, 1, 0]\nduration_s = 6\ncentre_m = [0, 0, -1]\n";
        let spec: KinemeSpec = toml::from_str(good).unwrap();
        assert_eq!(spec.shape, Shape::Heart);
        let bad = format!("{good}colour = \"red\"\n");
        let err = toml::from_str::<KinemeSpec>(&bad).unwrap_err().to_string();
        assert!(err.contains("colour"), "{err}");
    }
}
