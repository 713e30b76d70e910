//! The simulated autopilot against the firmware's SITL on the same setpoints.
//!
//! tests/data/sitl/ holds the nine kinemes of readback.toml as swarmsign streamed them, flown as
//! asked on the vision bridge with the shipped parameters, and the simulator's ground truth, cut
//! by tools/sitl/response_fixture.py (docs/sitl/README.md): ArduCopter 4.5.7 SITL (session 17)
//! and PX4 v1.16 SIH (session 18). The sim's vehicle, with the shipped parameters and without
//! its stray, is fed the same setpoints at the times they were sent; the extents of what it flies
//! along the kineme plane's two axes must be the firmware's, since the transmitter sizes kinemes
//! by them (crate::flight::sizing) and the receiver reads them.

use nalgebra::{Matrix3, Point3, Vector3};

use crate::mav::Flavour;
use crate::sim::autopilot::shipped_vehicle_model;
use crate::sim::dynamics::{Quad, Target, VehicleModel};

const ARDUPILOT: &str = include_str!("../../../tests/data/sitl/ardupilot-4.5.7-kinemes.csv");
const PX4: &str = include_str!("../../../tests/data/sitl/px4-v1.16-kinemes.csv");
/// The extents are taken over the kineme and this much after it (s): the setpoints' and, for the
/// vehicle that lags them, a little more.
const AFTER_SETPOINTS_S: f64 = 0.5;
const AFTER_PATH_S: f64 = 0.8;
const DT: f64 = 0.01;

struct Kineme {
    label: String,
    duration_s: f64,
    /// (t, target) as sent.
    setpoints: Vec<(f64, Target)>,
    /// (t, position) of the firmware's vehicle.
    truth: Vec<(f64, Point3<f64>)>,
}

fn kinemes(fixture: &str) -> Vec<Kineme> {
    let mut out: Vec<Kineme> = Vec::new();
    for line in fixture.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| f[i].parse::<f64>().expect("a number");
        if out.last().is_none_or(|k| k.label != f[0]) {
            let duration_s = f[0].rsplit(' ').next().and_then(|d| d.parse().ok());
            out.push(Kineme {
                label: f[0].to_string(),
                duration_s: duration_s.expect("the label ends in the duration"),
                setpoints: Vec::new(),
                truth: Vec::new(),
            });
        }
        let k = out.last_mut().expect("pushed");
        let p = Point3::new(num(3), num(4), num(5));
        match f[1] {
            "setpoint" => k.setpoints.push((
                num(2),
                Target {
                    position: Some(p),
                    velocity: Vector3::new(num(6), num(7), num(8)),
                    acceleration: Vector3::new(num(9), num(10), num(11)),
                    ..Target::default()
                },
            )),
            _ => k.truth.push((num(2), p)),
        }
    }
    out
}

/// `model` fed the kineme's setpoints at their times, from a hover where the firmware's vehicle
/// was: (t, position) every step.
fn replay(k: &Kineme, model: &VehicleModel) -> Vec<(f64, Point3<f64>)> {
    let mut quad = Quad::new(f64::INFINITY);
    quad.p = k.truth[0].1;
    quad.on_ground = false;
    let (t0, t1) = (k.setpoints[0].0, k.truth.last().expect("truth").0);
    let mut next = 0;
    let mut t = t0;
    let mut path = Vec::new();
    while t <= t1 {
        while next + 1 < k.setpoints.len() && k.setpoints[next + 1].0 <= t {
            next += 1;
        }
        quad.step(model, &k.setpoints[next].1, DT, true, Vector3::zeros());
        t += DT;
        path.push((t, quad.p));
    }
    path
}

/// The kineme plane's two axes: the setpoints' two principal directions.
fn plane_axes(points: &[Point3<f64>]) -> [Vector3<f64>; 2] {
    let c = points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / points.len() as f64;
    let cov = points
        .iter()
        .map(|p| (p.coords - c) * (p.coords - c).transpose())
        .sum::<Matrix3<f64>>();
    let eig = cov.symmetric_eigen();
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    [
        eig.eigenvectors.column(order[0]).into(),
        eig.eigenvectors.column(order[1]).into(),
    ]
}

fn extents(path: &[(f64, Point3<f64>)], until: f64, axes: &[Vector3<f64>; 2]) -> [f64; 2] {
    axes.map(|a| {
        let along = path
            .iter()
            .filter(|(t, _)| (0.0..=until).contains(t))
            .map(|(_, p)| p.coords.dot(&a));
        let (lo, hi) = along.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(x), hi.max(x))
        });
        hi - lo
    })
}

/// One kineme's extents along the plan's two axes.
struct Row {
    label: String,
    /// The plane's normal is vertical: both axes are shaped by the horizontal shaping.
    horizontal: bool,
    /// The firmware's over the plan's.
    firmware: [f64; 2],
    /// The sim's over the firmware's.
    sim: [f64; 2],
}

fn compare(fixture: &str, model: &VehicleModel) -> Vec<Row> {
    kinemes(fixture)
        .iter()
        .map(|k| {
            let plan: Vec<(f64, Point3<f64>)> = k
                .setpoints
                .iter()
                .map(|(t, s)| (*t, s.position.expect("a position")))
                .collect();
            let axes = plane_axes(&plan.iter().map(|(_, p)| *p).collect::<Vec<_>>());
            let planned = extents(&plan, k.duration_s + AFTER_SETPOINTS_S, &axes);
            let flown = extents(&k.truth, k.duration_s + AFTER_PATH_S, &axes);
            let sim = extents(&replay(k, model), k.duration_s + AFTER_PATH_S, &axes);
            let normal = axes[0].cross(&axes[1]);
            Row {
                label: k.label.clone(),
                horizontal: normal.z.abs() > 0.9,
                firmware: [0, 1].map(|i| flown[i] / planned[i]),
                sim: [0, 1].map(|i| sim[i] / flown[i]),
            }
        })
        .collect()
}

/// The rows as a table, for a failure's message.
fn table(rows: &[Row]) -> String {
    rows.iter()
        .map(|r| {
            format!(
                "{:>20}: firmware/plan {:.3} x {:.3}, sim/firmware {:.3} x {:.3}\n",
                r.label, r.firmware[0], r.firmware[1], r.sim[0], r.sim[1]
            )
        })
        .collect()
}

/// `flavour`'s sim against its fixture: every extent within `tolerance` (the horizontal kinemes',
/// the others') of the firmware's, and their mean log ratio within `mean_tolerance`.
fn assert_fits(flavour: Flavour, fixture: &str, tolerance: [f64; 2], mean_tolerance: f64) {
    let model = VehicleModel {
        stray: Default::default(),
        ..shipped_vehicle_model(flavour)
    };
    let rows = compare(fixture, &model);
    let table = table(&rows);
    println!("{flavour:?}\n{table}");
    for r in &rows {
        let tolerance = if r.horizontal {
            tolerance[0]
        } else {
            tolerance[1]
        };
        for ratio in r.sim {
            assert!(
                (ratio - 1.0).abs() <= tolerance,
                "{flavour:?} {}: the sim's extent is {ratio:.3} of the firmware's\n{table}",
                r.label
            );
        }
    }
    let mean = rows.iter().flat_map(|r| r.sim).map(f64::ln).sum::<f64>() / (2 * rows.len()) as f64;
    assert!(
        mean.abs() < mean_tolerance,
        "{flavour:?}: mean log ratio {mean:.3}\n{table}"
    );
}

/// Before the sim shaped GUIDED's target, it flew the Lissajous figure at 0.89 x 0.81 of the
/// firmware's extent (the same setpoints); after, 1.09 x 1.02. The sim's vertical response still
/// swings wider than 4.5.7's on some vertical kinemes (the lemniscate's height: 1.16).
#[test]
fn the_sim_flies_kinemes_as_large_as_ardupilot_did() {
    assert_fits(Flavour::ArduPilot, ARDUPILOT, [0.10, 0.18], 0.06);
}

/// PX4 v1.16 SIH flew the nine kinemes at 0.73-1.45 of their planned extents (1.01 on average):
/// its wander (the sim's stray, off here) moves a 0.6 m kineme's extent by a fifth either way,
/// most along east (the rose's east extent: 0.73 of the plan). So only the mean and the sharp
/// horizontal kinemes can be held to the sim: when the sim passed 0.7 of the feed-forward, it
/// flew the star at 0.68 of PX4's extent and the Lissajous figure at 0.78; lagging the target
/// instead, 0.81-1.00 and 0.98-1.05.
#[test]
fn the_sim_flies_kinemes_as_large_as_px4_did() {
    assert_fits(Flavour::Px4, PX4, [0.20, 0.55], 0.08);
}
