//! Integration tests of the geofence: shipped configs, hand-checked trajectories, TOML and QGC
//! import errors, and property tests of the trajectory certificate.

use std::f64::consts::FRAC_PI_2;
use std::path::{Path, PathBuf};

use nalgebra::{Point2, Point3, Vector3};
use proptest::prelude::*;
use swarmsign::fence::{
    self, AltBand, FenceError, FenceVerdict, GeoOrigin, Geofence, Problem, Region, LEAF_S,
};
use swarmsign::traj::poly::{Piece, PiecewisePoly, NCOEF};

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn lab() -> Geofence {
    fence::load(&repo("configs/fences/lab.toml")).unwrap()
}

fn field() -> Geofence {
    fence::load(&repo("configs/fences/field.toml")).unwrap()
}

/// `p(τ) = start + velocity τ` for `τ ∈ [0, duration]`.
fn line(start: [f64; 3], velocity: [f64; 3], duration: f64) -> Piece {
    let mut coeffs = [[0.0; NCOEF]; 3];
    for axis in 0..3 {
        coeffs[axis][0] = start[axis];
        coeffs[axis][1] = velocity[axis];
    }
    Piece { duration, coeffs }
}

/// Degree-8 Taylor expansion of a quarter of the horizontal circle of `radius` (1 rad/s) that
/// starts at angle `theta0`, at altitude `alt`.
fn quarter_circle(radius: f64, theta0: f64, alt: f64) -> Piece {
    let mut coeffs = [[0.0; NCOEF]; 3];
    let [north, east, down] = &mut coeffs;
    let mut factorial = 1.0;
    for (k, (n, e)) in north.iter_mut().zip(east.iter_mut()).enumerate() {
        if k > 0 {
            factorial *= k as f64;
        }
        // The k-th derivative of cos and sin is a phase shift by k π/2.
        let phase = theta0 + k as f64 * FRAC_PI_2;
        *n = radius * phase.cos() / factorial;
        *e = radius * phase.sin() / factorial;
    }
    down[0] = -alt;
    Piece {
        duration: FRAC_PI_2,
        coeffs,
    }
}

fn circle_traj(radius: f64, alt: f64) -> PiecewisePoly {
    PiecewisePoly::new(
        (0..4)
            .map(|i| quarter_circle(radius, i as f64 * FRAC_PI_2, alt))
            .collect(),
    )
}

fn breach_of(v: FenceVerdict) -> (f64, Point3<f64>, f64, f64) {
    match v {
        FenceVerdict::Breach {
            at_s,
            point,
            by_m,
            worst_by_m,
        } => (at_s, point, by_m, worst_by_m),
        other => panic!("expected a breach, got {other:?}"),
    }
}

fn inside_of(v: FenceVerdict) -> (f64, f64, f64) {
    match v {
        FenceVerdict::Inside {
            min_clearance_m,
            at_s,
            certified_min_m,
        } => (min_clearance_m, at_s, certified_min_m),
        other => panic!("expected inside, got {other:?}"),
    }
}

#[test]
fn lab_box_points_by_hand() {
    let f = lab();
    assert_eq!(f.margin_m(), 0.3);
    let at = |n, e, d| f.clearance(&Point3::new(n, e, d));
    assert!((at(0.0, 0.0, -1.25) - 1.25).abs() < 1e-12);
    assert!((at(1.8, -1.0, -1.0) - 0.2).abs() < 1e-12);
    assert!((at(0.0, 0.0, -2.4) - 0.1).abs() < 1e-12);
    assert!((at(2.5, 0.0, -1.0) + 0.5).abs() < 1e-12);
    assert!(f.contains(&Point3::new(1.7, 0.0, -1.0), 0.3));
    assert!(!f.contains(&Point3::new(1.8, 0.0, -1.0), 0.3));
    assert!(f.contains(&Point3::new(1.8, 0.0, -1.0), 0.0));
}

#[test]
fn every_example_config_loads() {
    let mut n = 0;
    for entry in std::fs::read_dir(repo("configs/fences")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            fence::load(&path).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 2);
}

#[test]
fn field_points_by_hand() {
    let f = field();
    assert!(!f.inclusion()[0].is_convex());
    let at = |n, e, alt: f64| f.clearance(&Point3::new(n, e, -alt));
    // In the notch (north of 20 m, east of 10 m): outside.
    assert!((at(30.0, 15.0, 10.0) + 5.0).abs() < 1e-12);
    // Next to the tree trunk (radius 4 m): 1 m off it; above its 15 m top, 3 m clear.
    assert!((at(-10.0, 20.0, 10.0) - 1.0).abs() < 1e-12);
    assert!((at(-10.0, 25.0, 18.0) - 3.0).abs() < 1e-12);
    // Beside the shed's roof edge (east -20 m, 4 m high): 1 m east and 1 m above it.
    assert!((at(40.0, -19.0, 5.0) - 2f64.sqrt()).abs() < 1e-12);
    assert!(f.halfspaces(2.0).is_none());
}

#[test]
fn lab_halfspaces_are_the_shrunk_box() {
    let hs = lab().halfspaces(0.3).unwrap();
    assert_eq!(hs.len(), 6);
    let corner = Point3::new(1.7, -1.7, -2.2);
    for (a, b) in &hs {
        assert!(a.dot(&corner.coords) <= b + 1e-12);
    }
    let limits: Vec<f64> = hs.iter().map(|(_, b)| *b).collect();
    let want = [1.7, 1.7, 1.7, 1.7, -0.3, 2.2];
    for (got, want) in limits.iter().zip(want) {
        assert!((got - want).abs() < 1e-12, "{limits:?}");
    }
}

/// Two pieces; the second leaves the box northwards at 1.3 m/s and crosses the shrunk wall
/// (x = 1.7 m) at t = 1 + 0.7/1.3 s, between the 20 Hz samples at 1.50 s and 1.55 s.
#[test]
fn straight_exit_is_caught_at_the_crossing() {
    let traj = PiecewisePoly::new(vec![
        line([0.0, 0.0, -1.25], [1.0, 0.5, 0.0], 1.0),
        line([1.0, 0.5, -1.25], [1.3, 0.0, 0.0], 1.0),
    ]);
    let f = lab();
    assert!(f.contains(&Point3::from(traj.eval(1.50, 0)), 0.3));
    assert!(!f.contains(&Point3::from(traj.eval(1.55, 0)), 0.3));
    let (at_s, point, by_m, worst_by_m) = breach_of(f.check_trajectory(&traj, 0.3));
    let crossing = 1.0 + 0.7 / 1.3;
    assert!(at_s >= crossing && at_s - crossing <= LEAF_S, "at {at_s}");
    assert!((point.x - 1.7).abs() < 1.3 * LEAF_S, "{point}");
    assert!(by_m > 0.0 && by_m < 1.3 * LEAF_S);
    // The end point is 2.3 m north: 0.3 m outside the box, 0.6 m past the shrunk wall.
    assert!((worst_by_m - 0.6).abs() < 1e-9);
}

/// A 40 ms bulge 2 mm past the shrunk wall, centred between the 20 Hz samples at 0.50 and
/// 0.55 s: every 20 Hz sample is inside, the certificate still finds it.
#[test]
fn excursion_between_20hz_samples_is_caught() {
    let (peak_s, a) = (0.525, 5.0);
    let mut coeffs = [[0.0; NCOEF]; 3];
    // x(τ) = 1.702 - a (τ - peak)², constant east and altitude.
    coeffs[0][0] = 1.702 - a * peak_s * peak_s;
    coeffs[0][1] = 2.0 * a * peak_s;
    coeffs[0][2] = -a;
    coeffs[2][0] = -1.0;
    let traj = PiecewisePoly::new(vec![Piece {
        duration: 1.0,
        coeffs,
    }]);
    let f = lab();
    for k in 0..=20 {
        assert!(f.contains(&Point3::from(traj.eval(k as f64 * 0.05, 0)), 0.3));
    }
    let (at_s, _, by_m, worst_by_m) = breach_of(f.check_trajectory(&traj, 0.3));
    let first_out = peak_s - (0.002 / a).sqrt();
    assert!(at_s >= first_out && at_s - first_out <= LEAF_S, "at {at_s}");
    assert!(by_m > 0.0 && worst_by_m >= by_m && worst_by_m <= 0.002 + 1e-12);
}

#[test]
fn circle_inside_the_lab_is_proved() {
    // Radius 1.5 m at 1.25 m altitude: 0.5 m from each wall at the extremes.
    let traj = circle_traj(1.5, 1.25);
    let (min_m, _, certified_m) = inside_of(lab().check_trajectory(&traj, 0.3));
    assert!((min_m - 0.5).abs() < 1e-3, "sampled min {min_m}");
    assert!(
        certified_m >= 0.3 && certified_m <= min_m,
        "certified {certified_m}"
    );
}

#[test]
fn circle_too_close_to_the_wall_breaches() {
    // Radius 1.8 m round (-0.19, 0): east reaches 1.8 m, 0.2 m from the east wall, and the
    // south end comes within 0.01 m of the south wall at t = π.
    let traj = circle_traj(1.8, 1.25).translated(Vector3::new(-0.19, 0.0, 0.0));
    let f = lab();
    assert!(f.check_trajectory(&traj, 0.0).is_inside());
    let (at_s, _, _, worst_by_m) = breach_of(f.check_trajectory(&traj, 0.3));
    // y = 1.8 sin t crosses the shrunk wall y = 1.7 at t = asin(1.7/1.8).
    let crossing = (1.7f64 / 1.8).asin();
    assert!(
        (at_s - crossing).abs() <= LEAF_S + 1e-3,
        "at {at_s} vs {crossing}"
    );
    assert!((worst_by_m - 0.29).abs() < 1e-3, "worst {worst_by_m}");
}

#[test]
fn circle_in_the_non_convex_field_is_proved() {
    // Radius 15 m at 10 m altitude around home: nearest boundary is the notch's re-entrant
    // corner (20, 10), hypot(20, 10) - 15 m away.
    let traj = circle_traj(15.0, 10.0).time_stretched(4.0);
    let (min_m, _, certified_m) = inside_of(field().check_trajectory(&traj, 2.0));
    let want = 20f64.hypot(10.0) - 15.0;
    assert!((min_m - want).abs() < 0.01, "sampled min {min_m} vs {want}");
    assert!(certified_m >= 2.0 && certified_m <= min_m);
}

#[test]
fn tree_is_avoided_only_from_above() {
    let f = field();
    // East at 2 m/s, 10 m altitude, straight at the tree (centre (-10, 25), radius 4 m): closer
    // than the 2 m margin once east > 19 m, at t = 4.5 s.
    let level = PiecewisePoly::new(vec![line([-10.0, 10.0, -10.0], [0.0, 2.0, 0.0], 10.0)]);
    let (at_s, _, _, worst_by_m) = breach_of(f.check_trajectory(&level, 2.0));
    assert!(at_s >= 4.5 && at_s - 4.5 <= LEAF_S, "at {at_s}");
    // Worst at the trunk's centre line: 4 m inside its edge, plus the margin.
    assert!((worst_by_m - 6.0).abs() < 1e-9);
    // The same line at 18 m altitude passes 3 m over the 15 m tree top.
    let over = level.translated(Vector3::new(0.0, 0.0, -8.0));
    let (min_m, _, certified_m) = inside_of(f.check_trajectory(&over, 2.0));
    assert!((min_m - 3.0).abs() < 1e-9);
    assert!(certified_m >= 2.0);
}

/// A parabola whose apex touches the shrunk wall exactly at a non-dyadic time: no sample is
/// outside and no interval around the apex can be proved.
#[test]
fn grazing_the_margin_is_unproven() {
    let apex_s = 0.3;
    let mut coeffs = [[0.0; NCOEF]; 3];
    // x(τ) = 1.7 - (τ - apex)².
    coeffs[0][0] = 1.7 - apex_s * apex_s;
    coeffs[0][1] = 2.0 * apex_s;
    coeffs[0][2] = -1.0;
    coeffs[2][0] = -1.0;
    let traj = PiecewisePoly::new(vec![Piece {
        duration: 1.0,
        coeffs,
    }]);
    match lab().check_trajectory(&traj, 0.3) {
        FenceVerdict::Unproven {
            at_s,
            lower_bound_m,
        } => {
            assert!((at_s - apex_s).abs() <= LEAF_S, "at {at_s}");
            assert!(lower_bound_m < 0.3 && lower_bound_m > 0.3 - 1e-5);
        }
        other => panic!("expected unproven, got {other:?}"),
    }
}

fn write_toml(dir: &tempfile::TempDir, body: &str) -> PathBuf {
    let path = dir.path().join("fence.toml");
    std::fs::write(&path, body).unwrap();
    path
}

/// The error message of loading `body` from a file, which must name that file.
fn load_error(body: &str) -> (FenceError, String) {
    let dir = tempfile::tempdir().unwrap();
    let path = write_toml(&dir, body);
    let err = fence::load(&path).unwrap_err();
    let msg = err.to_string();
    assert!(msg.starts_with(&path.display().to_string()), "{msg}");
    (err, msg)
}

const BOX: &str =
    "[[inclusion]]\ntype = \"box\"\nmin_ned_m = [-2.0, -2.0, -2.5]\nmax_ned_m = [2.0, 2.0, 0.0]\n";

#[test]
fn toml_unknown_keys_are_named() {
    let (_, msg) = load_error(&format!("margin = 0.3\n{BOX}"));
    assert!(msg.contains("unknown field `margin`"), "{msg}");
    let (_, msg) = load_error(&BOX.replace("max_ned_m", "max_m"));
    assert!(msg.contains("max_m"), "{msg}");
    let (_, msg) = load_error(&BOX.replace("\"box\"", "\"sphere\""));
    assert!(msg.contains("sphere"), "{msg}");
}

fn invalid_problem(body: &str) -> (String, Problem, String) {
    match load_error(body) {
        (
            FenceError::Invalid {
                location, problem, ..
            },
            msg,
        ) => (location, problem, msg),
        (other, _) => panic!("expected an invalid fence, got {other:?}"),
    }
}

#[test]
fn toml_invalid_fences_are_explained() {
    let (location, problem, _) = invalid_problem(
        r#"
        [[inclusion]]
        type = "polygon"
        vertices_ne_m = [[0.0, 0.0], [1.0, 1.0]]
        min_alt_m = 0.0
        max_alt_m = 2.0
        "#,
    );
    assert_eq!(location, "inclusion[0] (polygon)");
    assert_eq!(problem, Problem::TooFewVertices(2));

    let bowtie = r#"
        [[exclusion]]
        type = "polygon"
        vertices_ne_m = [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]
        "#;
    let (location, problem, msg) = invalid_problem(&format!("{BOX}{bowtie}"));
    assert_eq!(location, "exclusion[0] (polygon)");
    assert_eq!(problem, Problem::SelfIntersecting(0, 2));
    assert!(msg.contains("not simple"), "{msg}");

    let (_, problem, msg) = invalid_problem(&BOX.replace("0.0]\n", "-3.0]\n"));
    assert!(matches!(
        problem,
        Problem::EmptyInterval {
            what: "box down",
            ..
        }
    ));
    assert!(msg.contains("min -2.5 must be below max -3"), "{msg}");

    let (location, problem, _) = invalid_problem(&format!("margin_m = -0.1\n{BOX}"));
    assert_eq!(
        (location.as_str(), problem),
        ("fence", Problem::BadMargin(-0.1))
    );

    let (_, problem, _) = invalid_problem("margin_m = 0.3\n");
    assert_eq!(problem, Problem::NoInclusion);

    let band = r#"
        [[inclusion]]
        type = "circle"
        centre_ne_m = [0.0, 0.0]
        radius_m = 2.0
        min_alt_m = 3.0
        max_alt_m = 1.0
        "#;
    let (_, problem, _) = invalid_problem(band);
    assert!(matches!(
        problem,
        Problem::EmptyInterval {
            what: "altitude band",
            ..
        }
    ));
}

#[test]
fn missing_file_is_named() {
    let err = fence::load(Path::new("/nonexistent/fence.toml")).unwrap_err();
    assert!(matches!(err, FenceError::Io { .. }));
    assert!(err
        .to_string()
        .starts_with("/nonexistent/fence.toml: cannot read"));
}

fn field_origin() -> GeoOrigin {
    GeoOrigin {
        lat_deg: 45.0,
        lon_deg: 7.0,
        alt_m: 300.0,
    }
}

/// `tests/data/field.plan` was written by hand with the WGS-84 table lengths at 45° (111 132 m
/// per degree of latitude, 78 847 m per degree of longitude): an inclusion square of ±100 m, an
/// inclusion circle of 150 m round the origin, an exclusion circle of 10 m at (50, -30) and an
/// exclusion triangle (-60, 40), (-40, 40), (-60, 60).
#[test]
fn qgc_plan_round_trip() {
    let band = AltBand::new(0.0, 30.0).unwrap();
    let f = fence::from_qgc_plan(&repo("tests/data/field.plan"), field_origin(), band).unwrap();
    assert_eq!((f.inclusion().len(), f.exclusion().len()), (2, 2));
    let square = f
        .inclusion()
        .iter()
        .find_map(|r| match r.shape() {
            fence::Shape::Polygon { vertices_ne_m, .. } => Some(vertices_ne_m.clone()),
            _ => None,
        })
        .unwrap();
    assert!(square
        .iter()
        .any(|v| (v - Point2::new(100.0, 100.0)).norm() < 0.5));
    assert!(square
        .iter()
        .any(|v| (v - Point2::new(-100.0, 100.0)).norm() < 0.5));
    let at = |n, e, alt: f64| f.clearance(&Point3::new(n, e, -alt));
    assert!((at(0.0, 0.0, 10.0) - 10.0).abs() < 1e-9);
    assert!((at(99.0, 0.0, 15.0) - 1.0).abs() < 0.5);
    // Centre of the exclusion circle, and inside the triangle near its right-angle corner.
    assert!((at(50.0, -30.0, 15.0) + 10.0).abs() < 0.5);
    assert!((at(-59.0, 41.0, 15.0) + 1.0).abs() < 0.5);
    // Exclusions are 2-D: no flying over them.
    assert!(at(50.0, -30.0, 29.0) < 0.0);
}

#[test]
fn qgc_plan_errors() {
    let band = AltBand::new(0.0, 30.0).unwrap();
    let path = repo("tests/data/fence_v1.plan");
    let err = fence::from_qgc_plan(&path, field_origin(), band).unwrap_err();
    assert!(matches!(err, FenceError::PlanFormat { .. }), "{err}");
    assert!(err.to_string().contains("version 1"), "{err}");
    let toml = repo("configs/fences/lab.toml");
    let err = fence::from_qgc_plan(&toml, field_origin(), band).unwrap_err();
    assert!(matches!(err, FenceError::Json { .. }), "{err}");
    assert!(err.to_string().starts_with(&toml.display().to_string()));
}

/// The L-shaped 4 x 4 m area (north-east quadrant cut out) with a pillar: non-convex, with an
/// exclusion, so the certificate uses its ball bounds.
fn l_with_pillar() -> Geofence {
    let band = AltBand::new(0.0, 3.0).unwrap();
    let l: Vec<_> = [
        [0.0, 0.0],
        [4.0, 0.0],
        [4.0, 2.0],
        [2.0, 2.0],
        [2.0, 4.0],
        [0.0, 4.0],
    ]
    .iter()
    .map(|p| Point2::new(p[0], p[1]))
    .collect();
    let pillar = Region::circle(Point2::new(1.0, 1.0), 0.2, AltBand::UNBOUNDED).unwrap();
    Geofence::new(vec![Region::polygon(&l, band).unwrap()], vec![pillar], 0.3).unwrap()
}

/// A random degree-8 piece starting at `start`, coefficient k scaled by 1/k!.
fn piece_strategy(start: [f64; 3]) -> impl Strategy<Value = Piece> {
    (
        prop::array::uniform3(prop::array::uniform8(-2.0..2.0f64)),
        0.2..1.0f64,
    )
        .prop_map(move |(rest, duration)| {
            let mut coeffs = [[0.0; NCOEF]; 3];
            for axis in 0..3 {
                coeffs[axis][0] = start[axis];
                let mut factorial = 1.0;
                for k in 1..NCOEF {
                    factorial *= k as f64;
                    coeffs[axis][k] = rest[axis][k - 1] / factorial;
                }
            }
            Piece { duration, coeffs }
        })
}

fn assert_verdict_is_sound(f: &Geofence, traj: &PiecewisePoly, margin: f64) {
    let dense = |t: f64| f.clearance(&Point3::from(traj.eval(t, 0)));
    let n = (traj.duration() / 1e-4) as usize;
    let times = (0..=n).map(|k| k as f64 * 1e-4);
    match f.check_trajectory(traj, margin) {
        FenceVerdict::Inside {
            certified_min_m, ..
        } => {
            assert!(certified_min_m >= margin);
            for t in times {
                assert!(dense(t) >= certified_min_m - 1e-9, "t {t}: {}", dense(t));
            }
        }
        FenceVerdict::Breach { at_s, point, .. } => {
            assert!((Point3::from(traj.eval(at_s, 0)) - point).norm() < 1e-9);
            assert!(f.clearance(&point) < margin);
            // Nothing earlier breaches by more than what fits in an unsettled leaf.
            for t in times.take_while(|&t| t < at_s - LEAF_S) {
                assert!(dense(t) >= margin - 1e-6, "earlier breach at {t}");
            }
        }
        FenceVerdict::Unproven { .. } => {}
    }
}

proptest! {
    #[test]
    fn certificate_is_sound_in_the_lab(piece in piece_strategy([0.5, -0.3, -1.2])) {
        assert_verdict_is_sound(&lab(), &PiecewisePoly::new(vec![piece]), 0.3);
    }

    #[test]
    fn certificate_is_sound_around_the_pillar(piece in piece_strategy([1.0, 0.5, -1.5])) {
        assert_verdict_is_sound(&l_with_pillar(), &PiecewisePoly::new(vec![piece]), 0.3);
    }

    #[test]
    fn halfspaces_agree_with_contains(n in -2.5..2.5f64, e in -2.5..2.5f64, d in -3.0..0.5f64) {
        let f = lab();
        let p = Point3::new(n, e, d);
        let by_halfspaces = f.halfspaces(0.3).unwrap().iter().all(|(a, b)| a.dot(&p.coords) <= *b);
        prop_assert_eq!(by_halfspaces, f.contains(&p, 0.3));
    }

    #[test]
    fn clearance_is_one_lipschitz(
        p in prop::array::uniform3(-1.0..5.0f64),
        q in prop::array::uniform3(-1.0..5.0f64),
    ) {
        let f = l_with_pillar();
        let (p, q) = (Point3::from(p), Point3::from(q));
        prop_assert!((f.clearance(&p) - f.clearance(&q)).abs() <= (p - q).norm() + 1e-12);
    }
}
