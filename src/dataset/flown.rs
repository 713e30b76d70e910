//! Streams as an autopilot flies them (issue 27): the planned stream, sent as 20 Hz position +
//! velocity + acceleration setpoints the way the flight code streams them, followed by the
//! simulated autopilot's vehicle model of PX4 v1.16 or ArduPilot 4.5.7 with the shipped
//! parameters: their gains and limits, their lag and their stray from the setpoints as measured
//! in SITL (src/sim/dynamics.rs, docs/sitl/). What the receiver sees is the vehicle's path, not
//! the plan; the labels stay the plan's (the message the transmitter meant).
//!
//! The observer frame (x right, y down, z depth) is taken as a level camera looking north, so
//! the vehicle model's NED is (z, x, y) of it.

use nalgebra::{Point3, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;

use super::motion::{Stream, StreamState};
use crate::mav::Flavour;
use crate::sim::autopilot::shipped_vehicle_model;
use crate::sim::dynamics::{Quad, Target};

/// The companion's setpoint rate (Hz), as `fly` streams.
const SETPOINT_HZ: f64 = 20.0;
/// Physics steps per dataset sample.
const STEPS_PER_SAMPLE: usize = 10;
/// How long the vehicle follows the stream before the window starts (s): its lag and stray
/// settle first.
pub(crate) const LEAD_IN_S: f64 = 3.0;

fn to_ned(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.z, v.x, v.y)
}

fn from_ned(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.y, v.z, v.x)
}

/// `n` samples at `rate_hz` from `t_first` (s, the stream's clock) of the path a `flavour`
/// vehicle flies when streamed `stream`; position and acceleration in the observer frame.
pub(crate) fn fly<R: Rng>(
    stream: &Stream,
    t_first: f64,
    n: usize,
    rate_hz: f64,
    flavour: Flavour,
    rng: &mut R,
) -> Vec<StreamState> {
    let model = shipped_vehicle_model(flavour);
    let dt = 1.0 / (rate_hz * STEPS_PER_SAMPLE as f64);
    let t0 = t_first - LEAD_IN_S;
    let start = stream.state(t0);
    let mut quad = Quad::new(f64::INFINITY); // no ground in the way
    quad.p = Point3::from(to_ned(&start.pos));
    quad.v = to_ned(&start.vel);
    quad.on_ground = false;
    let lead_in_steps = (LEAD_IN_S / dt).round() as usize;
    let total = lead_in_steps + n * STEPS_PER_SAMPLE;
    let mut target = Target::default();
    let mut next_setpoint = t0;
    let mut out = Vec::with_capacity(n);
    for k in 0..total {
        let t = t0 + k as f64 * dt;
        if t >= next_setpoint - 1e-9 {
            let sp = stream.state(t);
            target = Target {
                position: Some(Point3::from(to_ned(&sp.pos))),
                velocity: to_ned(&sp.vel),
                acceleration: to_ned(&sp.acc),
                yaw: Some(0.0),
                vz_override: None,
            };
            next_setpoint += 1.0 / SETPOINT_HZ;
        }
        if k >= lead_in_steps && (k - lead_in_steps).is_multiple_of(STEPS_PER_SAMPLE) {
            out.push(StreamState {
                pos: from_ned(&quad.p.coords),
                vel: from_ned(&quad.v),
                acc: from_ned(&quad.a),
            });
        }
        let kick = Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
        quad.stray_m = model.stray.step(quad.stray_m, dt, kick);
        quad.step(&model, &target, dt, true, Vector3::zeros());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kineme::{KinemeSpec, Shape};
    use crate::traj::minsnap;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// A 0.75 m circle in 8 s, 4 m in front of the camera, facing it, with 2 s hovers.
    fn circle_stream() -> Stream {
        let centre = Point3::new(0.0, 0.0, 4.0);
        let spec = KinemeSpec::new(Shape::Circle, 0.75, Vector3::z(), 0.0, 8.0, centre).unwrap();
        let waypoints = spec.place(&Shape::Circle.waypoints());
        let times = minsnap::proportional_times(&waypoints, 8.0);
        let kineme = minsnap::solve(&waypoints, &times).unwrap();
        let (start, end) = (
            Point3::from(kineme.eval(0.0, 0)),
            Point3::from(kineme.eval(8.0, 0)),
        );
        Stream {
            walk_before: None,
            kineme: Some(kineme),
            start,
            end,
            t_exec_s: 8.0,
            hover_before_s: 2.0,
            hover_after_s: 2.0,
            walk_after: None,
        }
    }

    /// The path's lag behind the plan (s, the shift of least RMS) and the RMS there (m).
    fn lag_and_rms(stream: &Stream, flown: &[StreamState], t_first: f64) -> (f64, f64) {
        let rms_at = |shift: f64| {
            let sum: f64 = flown
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    (s.pos - stream.state(t_first + i as f64 / 30.0 - shift).pos).norm_squared()
                })
                .sum();
            (sum / flown.len() as f64).sqrt()
        };
        let lag = (0..=60)
            .map(|k| k as f64 * 0.01)
            .min_by(|a, b| rms_at(*a).total_cmp(&rms_at(*b)))
            .unwrap();
        (lag, rms_at(lag))
    }

    #[test]
    fn each_firmware_flies_the_plan_late_and_off_by_what_sitl_showed() {
        let stream = circle_stream();
        let t_first = -1.0;
        let n = 330; // 11 s at 30 Hz: the hover, the circle, the hover
        for (flavour, lag_range, rms_range) in [
            // SITL run 5 with the shipped parameters: PX4 0.11-0.20 s, 0.092-0.099 m RMS off
            // the plan once lag and gain are taken out; ArduPilot 0.01-0.09 s, 0.022-0.034 m.
            (Flavour::Px4, (0.08, 0.30), (0.05, 0.15)),
            (Flavour::ArduPilot, (0.0, 0.14), (0.01, 0.05)),
        ] {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let flown = fly(&stream, t_first, n, 30.0, flavour, &mut rng);
            assert_eq!(flown.len(), n);
            let (lag, rms) = lag_and_rms(&stream, &flown, t_first);
            assert!(
                (lag_range.0..=lag_range.1).contains(&lag),
                "{flavour:?}: lag {lag:.2} s"
            );
            assert!(
                (rms_range.0..=rms_range.1).contains(&rms),
                "{flavour:?}: RMS at the lag {rms:.3} m"
            );
            // the same draws give the same path
            let again = fly(
                &stream,
                t_first,
                n,
                30.0,
                flavour,
                &mut ChaCha8Rng::seed_from_u64(3),
            );
            assert!(flown.iter().zip(&again).all(|(a, b)| a.pos == b.pos));
        }
    }
}
