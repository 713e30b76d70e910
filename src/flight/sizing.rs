//! Kinemes sized for how the autopilot flies them.
//!
//! A receiver reads a kineme's size from the path it sees, against the shape's plan
//! ([`crate::decoder::size`]). An autopilot does not fly the plan: ArduPilot 4.5.7 SITL flew
//! readback.toml's 0.45 m Lissajous figure 1.32 x 1.49 its planned extent, its rose 1.15 x 1.07
//! (docs/sitl/README.md, session 17); PX4 v1.16 SIH its star 1.45 x 1.11 and its Lissajous
//! figure 1.12 x 1.13 (session 18). The codebook's levels are 0.15 m apart, so a 0.9 m kineme is
//! misread once it flies 8 % off.
//!
//! So the transmitter plans each kineme at the size whose flight by its autopilot's response
//! ([`response_of`]: the simulated autopilot's vehicle model, fed 20 Hz setpoints as the
//! streamer sends them, from rest as after the entry hover) reads as the plan at the
//! size it means, both measured as the receiver measures them ([`sized_for`]).
//!
//! The model is only as good as its fit to the firmware. On ArduPilot 4.5.7 SITL, readback.toml's
//! nine messages read back 7 of 9 exact as asked; sized for the sim before it shaped GUIDED's
//! target as the firmware does, 8 of 9 in five flights of six (the 0.45 m Lissajous figure read
//! 0.52-0.57 m against its level's 0.525 m edge); with the shaping (crate::sim::shaping), 9 of 9
//! in two flights of two, the Lissajous figure read 0.43-0.45 m (docs/sitl/README.md, session
//! 18). On PX4 v1.16 SIH the sizing neither helps nor hurts (as asked 9 of 18 exact in two
//! flights, sized 8 of 18): PX4 misreads words there, repeatably, by distortions of sharp kinemes
//! the sim's PX4 does not copy.

use nalgebra::{Point3, Vector3};

use crate::decoder::size::{sample, segment_size};
use crate::flight::stream::PERIOD;
use crate::kineme::KinemeSpec;
use crate::mav::Flavour;
use crate::sim::autopilot::{shipped_params, vehicle_model};
use crate::sim::dynamics::{Quad, Target, VehicleModel};
use crate::sim::params::ParamTable;
use crate::traj::{plan_kineme, PiecewisePoly};

/// Pose rate the sizes are read at (Hz): the receivers' 30 Hz.
const RATE_HZ: f64 = 30.0;
/// The hover the receiver measures on either side of a kineme's segment (samples: the
/// decoder's default `edge_margin_s`, 0.3 s).
const PAD: usize = 9;
/// Physics steps per setpoint.
const STEPS_PER_SETPOINT: usize = 5;
/// Most root-finding steps.
const ROOT_STEPS: usize = 8;
/// The size is found once it reads within this share of the size meant.
const TOLERANCE: f64 = 0.003;
/// The largest correction either way (a share of the meant size): a response that needs more
/// is a model that does not fit this kineme, and the kineme is planned at the clamp.
pub const MAX_CORRECTION: f64 = 0.3;

/// The response kinemes are sized for on `flavour`: its vehicle model with the shipped
/// parameters, without the stray. The stray (a slow random walk off the setpoints, PX4's
/// 0.085 m over 1 s) moves the size the receiver's fit reads by +0.01 to +0.06 m on average
/// (crate::decoder::size), a random error more than a bias; read as a width it widened every
/// path, but sizing for that mean, tried then, shrank the demo's 0.6 m star to 0.48 m, too
/// small for the shipped model to read edge-on.
pub fn response_of(flavour: Flavour) -> VehicleModel {
    response_with(flavour, &[])
}

/// [`response_of`] a vehicle whose parameters differ from the shipped files in `differing`
/// (name, the vehicle's value): the tuning it will really fly with.
pub fn response_with(flavour: Flavour, differing: &[(String, f64)]) -> VehicleModel {
    let mut params = ParamTable::defaults(flavour);
    for (name, value) in shipped_params(flavour).iter().chain(differing) {
        params.set(name, *value);
    }
    VehicleModel {
        stray: Default::default(),
        ..vehicle_model(flavour, &params)
    }
}

/// The 1-sigma of `flavour`'s vehicle's stray along its worst axis (m): the offset a flown kineme
/// carries on top of the modelled response (the simulated autopilot's figures, measured in each
/// firmware's SITL: PX4 0.085 m horizontally, ArduPilot 0.02 m vertically).
pub fn stray_sigma_m(flavour: Flavour) -> f64 {
    let stray = vehicle_model(flavour, &ParamTable::defaults(flavour)).stray;
    stray.horizontal_m.max(stray.vertical_m)
}

/// A kineme planned at another size than it means.
#[derive(Debug, Clone, PartialEq)]
pub struct Sized {
    /// The spec to plan and fly.
    pub spec: KinemeSpec,
    /// The size it means (m): what the receiver should read.
    pub meant_m: f64,
    /// The size the response flies `spec` at, as the receiver reads it (m): the meant size
    /// unless the response needs more than [`MAX_CORRECTION`] (`None`: not measured).
    pub flown_m: Option<f64>,
}

/// `spec`, its size scaled so that `model` flies it at the size `spec`'s plan reads, within
/// [`MAX_CORRECTION`]. A spec that cannot be planned or measured is returned as it is.
///
/// The size flown grows with the size planned, but not in proportion where the firmware's
/// shaping bites (ArduPilot's Lissajous figure), so the size is found by regula falsi (the
/// Illinois variant) between the two clamps.
pub fn sized_for(spec: &KinemeSpec, model: &VehicleModel) -> Sized {
    let meant_m = spec.size_m;
    let as_planned = Sized {
        spec: spec.clone(),
        meant_m,
        flown_m: None,
    };
    let Some(reference) = Reference::of(spec) else {
        return as_planned;
    };
    // the size read, less the size meant, when planned at `size` (m)
    let excess = |size: f64| {
        let planned = resized(spec, size)?;
        Some((reference.flown_size(&planned, model)? - meant_m, planned))
    };
    let at = |(excess, spec): (f64, KinemeSpec)| Sized {
        spec,
        meant_m,
        flown_m: Some(meant_m + excess),
    };
    let (mut low, mut high) = (
        meant_m * (1.0 - MAX_CORRECTION),
        meant_m * (1.0 + MAX_CORRECTION),
    );
    let (Some(mut f_low), Some(mut f_high)) = (excess(low), excess(high)) else {
        return as_planned;
    };
    if f_low.0 >= 0.0 {
        return at(f_low);
    }
    if f_high.0 <= 0.0 {
        return at(f_high);
    }
    let mut kept_side = 0i8;
    for _ in 0..ROOT_STEPS {
        let size = high - f_high.0 * (high - low) / (f_high.0 - f_low.0);
        let Some(f) = excess(size) else {
            return as_planned;
        };
        if f.0.abs() < TOLERANCE * meant_m {
            return at(f);
        }
        if f.0 > 0.0 {
            (high, f_high) = (size, f);
            if kept_side == -1 {
                f_low.0 /= 2.0;
            }
            kept_side = -1;
        } else {
            (low, f_low) = (size, f);
            if kept_side == 1 {
                f_high.0 /= 2.0;
            }
            kept_side = 1;
        }
    }
    // the nearer of the two ends, measured again (the Illinois halving leaves the kept end's
    // excess scaled)
    let size = if f_low.0.abs() < f_high.0.abs() {
        low
    } else {
        high
    };
    excess(size).map_or(as_planned, at)
}

/// The size at which `model` flies `planned`, a plan of `meant` at another size, as a receiver
/// reads it ([`Reference::flown_size`]).
pub fn flown_size(meant: &KinemeSpec, planned: &KinemeSpec, model: &VehicleModel) -> Option<f64> {
    Reference::of(meant)?.flown_size(planned, model)
}

/// What a flight's size is read against: the plan of the kineme meant, read as the receiver
/// reads a segment ([`segment_size`]). Both reads take the kineme and the receiver's pad of
/// hover either side: the vehicle's lag carries the kineme's end into the hover after it, where
/// the receiver sees it too.
struct Reference {
    /// The size meant (m).
    size_m: f64,
    /// Samples measured, at [`RATE_HZ`].
    samples: usize,
    /// The size read off the meant kineme's plan (the meant size, to the fit's precision).
    read_m: f64,
    /// The shape's class id.
    class: u8,
}

impl Reference {
    fn of(meant: &KinemeSpec) -> Option<Self> {
        let samples = (meant.duration_s * RATE_HZ).round() as usize + PAD;
        let plan = sample(&plan_kineme(meant).ok()?, samples, RATE_HZ);
        let class = meant.shape.class_id();
        Some(Self {
            size_m: meant.size_m,
            samples,
            read_m: read(&after_rest(plan), class)?,
            class,
        })
    }

    /// The meant size scaled by the size `model` flies `planned` at over the plan's.
    fn flown_size(&self, planned: &KinemeSpec, model: &VehicleModel) -> Option<f64> {
        let flown = fly(&plan_kineme(planned).ok()?, self.samples, model);
        Some(self.size_m * read(&after_rest(flown), self.class)? / self.read_m)
    }
}

/// `spec` at another size (`None`: not a valid size).
pub fn resized(spec: &KinemeSpec, size_m: f64) -> Option<KinemeSpec> {
    KinemeSpec::new(
        spec.shape,
        size_m,
        Vector3::from(spec.normal),
        spec.angle_rad,
        spec.duration_s,
        Point3::from(spec.centre_m),
    )
    .ok()
}

/// `path` after [`PAD`] samples of rest at its start.
fn after_rest(path: Vec<Vector3<f64>>) -> Vec<Vector3<f64>> {
    let first = path.first().copied().unwrap_or_default();
    std::iter::repeat_n(first, PAD).chain(path).collect()
}

/// The size a receiver reads off `path`: [`PAD`] samples of rest, the kineme, [`PAD`] more.
fn read(path: &[Vector3<f64>], class: u8) -> Option<f64> {
    segment_size(path, PAD, class, RATE_HZ)
}

/// How long a trajectory's end is still followed (s): the hover after a kineme, through which
/// the vehicle's overshoot settles.
const SETTLE_S: f64 = 1.5;

/// The largest distance (m) between `model`'s flight of `traj` from rest and the setpoint of
/// the moment, over the trajectory and [`SETTLE_S`] after it: the tracking error the flight's
/// monitor would see on an exact estimate, the stray left out. On ArduCopter 4.5.7 SITL
/// docs/sitl/scripts/level3.toml's 0.9 m spiral came 0.494 m off its setpoints and its
/// Lissajous figure 0.486 m, where the simulated ArduPilot's response is 0.51 and 0.45 m
/// (docs/sitl/README.md, session 20).
pub fn response_error_m(traj: &PiecewisePoly, model: &VehicleModel) -> f64 {
    let samples = ((traj.duration() + SETTLE_S) * RATE_HZ).ceil() as usize;
    fly(traj, samples, model)
        .iter()
        .enumerate()
        .map(|(k, p)| (p - traj.eval(k as f64 / RATE_HZ, 0)).norm())
        .fold(0.0, f64::max)
}

/// The least stretch of `traj` in time (1.1, 1.2, ... up to 2) whose response stays within
/// `budget_m` of its setpoints ([`response_error_m`]), `None` if none does.
pub fn stretch_to_follow(traj: &PiecewisePoly, model: &VehicleModel, budget_m: f64) -> Option<f64> {
    (1..=10)
        .map(|k| 1.0 + 0.1 * k as f64)
        .find(|&k| response_error_m(&traj.time_stretched(k), model) <= budget_m)
}

/// Positions (NED) of `model` flying `traj` from rest at its start, `samples` of them at
/// [`RATE_HZ`], fed the setpoints the streamer would send (its stray, if any, left out).
pub fn fly(traj: &PiecewisePoly, samples: usize, model: &VehicleModel) -> Vec<Vector3<f64>> {
    let dt = PERIOD.as_secs_f64() / STEPS_PER_SETPOINT as f64;
    let mut quad = Quad::new(f64::INFINITY); // no ground in the way
    quad.p = Point3::from(traj.eval(0.0, 0));
    quad.on_ground = false;
    let mut path = Vec::with_capacity(samples);
    let mut t = 0.0_f64;
    while path.len() < samples {
        let ts = t.min(traj.duration());
        let target = Target {
            position: Some(Point3::from(traj.eval(ts, 0))),
            velocity: traj.eval(ts, 1),
            acceleration: traj.eval(ts, 2),
            yaw: Some(0.0),
            ..Target::default()
        };
        for _ in 0..STEPS_PER_SETPOINT {
            quad.step(model, &target, dt, true, Vector3::zeros());
            t += dt;
            while path.len() < samples && path.len() as f64 / RATE_HZ <= t {
                path.push(quad.p.coords);
            }
        }
    }
    path
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kineme::Shape;

    fn spec(shape: Shape, size: f64, normal: Vector3<f64>) -> KinemeSpec {
        KinemeSpec::new(shape, size, normal, 0.0, 8.0, Point3::new(0.0, 0.0, -1.5)).unwrap()
    }

    /// The size a receiver reads off `model`'s flight of `spec`.
    fn read(spec: &KinemeSpec, model: &VehicleModel) -> f64 {
        let traj = plan_kineme(spec).unwrap();
        let samples = (spec.duration_s * RATE_HZ) as usize + PAD;
        super::read(
            &after_rest(fly(&traj, samples, model)),
            spec.shape.class_id(),
        )
        .unwrap()
    }

    /// Every shape, sized, reads within 1.5 % of the size meant, and `flown_m` says what it
    /// reads. (Read as a width, ArduPilot's horizontal Lissajous figure was beyond the clamp:
    /// its GUIDED shaping flies it ever wider the larger it is planned, its plan asking 29 m/s^3
    /// of jerk at 0.45 m against 15.3 allowed; the fit of the plan reads it within reach.)
    #[test]
    fn each_firmware_flies_a_kineme_sized_for_it_at_the_meant_size() {
        let mut beyond = Vec::new();
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let model = response_of(flavour);
            for shape in Shape::ALL {
                for normal in [Vector3::z(), Vector3::x()] {
                    let meant = spec(shape, 0.6, normal);
                    let sized = sized_for(&meant, &model);
                    let (unsized_read, sized_read) =
                        (read(&meant, &model), read(&sized.spec, &model));
                    let what = format!(
                        "{flavour:?} {shape} {normal:?}: sized to {:.3} m, read {sized_read:.3} \
                         (as planned {unsized_read:.3}), flown_m {:?}",
                        sized.spec.size_m, sized.flown_m
                    );
                    let flown = sized.flown_m.expect("measured");
                    assert!((flown - sized_read).abs() < 0.01, "{what}");
                    assert_eq!(sized.meant_m, 0.6);
                    let clamped = (sized.spec.size_m / 0.6 - 1.0).abs() > MAX_CORRECTION - 1e-6;
                    if clamped {
                        beyond.push((flavour, shape, normal));
                    } else {
                        assert!((sized_read - 0.6).abs() < 0.015, "{what}");
                    }
                }
            }
        }
        assert_eq!(beyond, [], "kinemes the sizing cannot reach");
    }

    #[test]
    fn without_sizing_the_firmware_misreads_some_levels() {
        // why it is done: flown as planned, some shape reads more than 8.3 % off on each
        // firmware, which puts a 0.9 m kineme past the 0.825 m level boundary
        for flavour in [Flavour::Px4, Flavour::ArduPilot] {
            let model = response_of(flavour);
            let worst = Shape::ALL
                .iter()
                .flat_map(|&shape| {
                    [Vector3::z(), Vector3::x()]
                        .map(|n| (read(&spec(shape, 0.6, n), &model) / 0.6 - 1.0).abs())
                })
                .fold(0.0, f64::max);
            assert!(
                worst > 0.075 / 0.9,
                "{flavour:?}: worst size error {worst:.3}"
            );
        }
    }

    #[test]
    fn an_ideal_vehicle_needs_no_sizing() {
        let ideal = VehicleModel {
            tau_s: 1e-3,
            delay_s: 0.0,
            drag: 0.0,
            kp_pos: 8.0,
            kp_vel: 20.0,
            kp_pos_z: 8.0,
            kp_vel_z: 20.0,
            ..VehicleModel::default()
        };
        let meant = spec(Shape::Star, 0.75, Vector3::y());
        let sized = sized_for(&meant, &ideal);
        assert!(
            (sized.spec.size_m - 0.75).abs() < 0.01,
            "{}",
            sized.spec.size_m
        );
    }

    #[test]
    fn a_correction_is_never_more_than_the_clamp() {
        // a vehicle far too sluggish for an 8 s kineme flies it at a fraction of its size
        let sluggish = VehicleModel {
            kp_pos: 0.2,
            kp_vel: 0.5,
            kp_pos_z: 0.2,
            kp_vel_z: 0.5,
            feed_forward: 0.0,
            ..VehicleModel::default()
        };
        let meant = spec(Shape::Circle, 0.6, Vector3::z());
        let sized = sized_for(&meant, &sluggish);
        assert!(
            (sized.spec.size_m - 0.6 * (1.0 + MAX_CORRECTION)).abs() < 1e-9,
            "{}",
            sized.spec.size_m
        );
    }
}
