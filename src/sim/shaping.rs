//! ArduCopter's kinematic shaping of its position target.
//!
//! GUIDED does not hand a companion's setpoint to the position controller as it is. Each 400 Hz
//! loop `AC_PosControl::input_pos_vel_accel_xy` and `_z` (ArduCopter 4.5) move an internal
//! target (position, velocity, acceleration) towards the commanded one along a jerk-limited
//! path: the position error asks a velocity through a square-root controller, the velocity error
//! an acceleration through another, and the acceleration moves towards that at most `jerk_max`
//! per second (AP_Math/control.cpp `shape_pos_vel_accel_xy`, `shape_pos_vel_accel`). Between
//! setpoints the command itself is carried forward along its own velocity and acceleration. A
//! kineme whose plan asks more jerk than that falls behind and then overshoots the corner: 4.5.7
//! SITL flew readback.toml's 0.45 m Lissajous figure (29 m/s^3 asked against 15 m/s^3 allowed)
//! 1.32 x 1.49 its planned extent.
//!
//! Frame: LOCAL_NED, SI units.

use nalgebra::{Vector2, Vector3};

/// ArduCopter runs its position controller at 400 Hz; the shaping is stepped at that rate
/// whatever the sim's physics step.
const LOOP_S: f64 = 1.0 / 400.0;
/// Of the acceleration limit, at least this share is kept for the part across the velocity
/// (ArduPilot's `CORNER_ACCELERATION_RATIO`, 1/sqrt 2: corners without overshoot).
const CORNER_SHARE: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// The shaping's limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapingLimits {
    /// Largest horizontal correction velocity, m/s (WPNAV_SPEED).
    pub vel_max: f64,
    /// Largest horizontal acceleration, m/s^2 (WPNAV_ACCEL).
    pub accel_max: f64,
    /// Largest horizontal jerk, m/s^3: PSC_JERK_XY, no more than the attitude controller's
    /// angular acceleration allows (`AC_PosControl::set_max_speed_accel_xy`).
    pub jerk_max: f64,
    /// Largest climb and descent of the vertical correction, m/s (WPNAV_SPEED_UP, _DN).
    pub vel_up_max: f64,
    /// See `vel_up_max`.
    pub vel_down_max: f64,
    /// Largest vertical acceleration either way, m/s^2 (WPNAV_ACCEL_Z).
    pub accel_z_max: f64,
    /// Largest vertical jerk, m/s^3 (PSC_JERK_Z).
    pub jerk_z_max: f64,
}

/// Position, velocity and acceleration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Kinematic {
    /// Position, m.
    pub p: Vector3<f64>,
    /// Velocity, m/s.
    pub v: Vector3<f64>,
    /// Acceleration, m/s^2.
    pub a: Vector3<f64>,
}

impl Kinematic {
    /// `dt` later, at constant acceleration.
    fn advanced(self, dt: f64) -> Self {
        Self {
            p: self.p + self.v * dt + self.a * (0.5 * dt * dt),
            v: self.v + self.a * dt,
            a: self.a,
        }
    }
}

/// The internal target and the command it follows.
#[derive(Debug, Clone, PartialEq)]
pub struct Shaper {
    /// The command as the latest setpoint gave it, carried forward since.
    command: Kinematic,
    /// The latest setpoint as received: a different one replaces the command.
    received: Kinematic,
    /// What the position controller tracks.
    target: Kinematic,
}

impl Shaper {
    /// Shaping that starts where the vehicle is (as GUIDED's `init_xy_controller` and
    /// `init_z_controller`), towards `command`.
    pub fn new(vehicle: Kinematic, command: Kinematic) -> Self {
        Self {
            command,
            received: command,
            target: vehicle,
        }
    }

    /// Advance by `dt` towards `command` and return the shaped target: a setpoint that differs
    /// from the last one replaces the command; the same one again is the command carried
    /// forward.
    pub fn step(&mut self, limits: &ShapingLimits, command: Kinematic, dt: f64) -> Kinematic {
        if command != self.received {
            self.received = command;
            self.command = command;
        }
        let loops = (dt / LOOP_S).round().max(1.0) as usize;
        let h = dt / loops as f64;
        for _ in 0..loops {
            self.target = self.target.advanced(h);
            let horizontal = horizontal_accel(limits, &self.command, &self.target, h);
            let vertical = vertical_accel(limits, &self.command, &self.target, h);
            self.target.a = Vector3::new(horizontal.x, horizontal.y, vertical);
            self.command = self.command.advanced(h);
        }
        self.target
    }
}

/// The target's next horizontal acceleration (`shape_pos_vel_accel_xy`, `shape_vel_accel_xy`).
fn horizontal_accel(
    l: &ShapingLimits,
    command: &Kinematic,
    target: &Kinematic,
    dt: f64,
) -> Vector2<f64> {
    // position error -> velocity: gain half jerk over acceleration, braking at half the limit
    let kp_vel = 0.5 * l.jerk_max / l.accel_max;
    let error = (command.p - target.p).xy();
    let vel = limit_length(
        sqrt_controller(error, kp_vel, 0.5 * l.accel_max, dt),
        l.vel_max,
    ) + command.v.xy();
    // velocity error -> acceleration, the part across the velocity kept first
    let kp_accel = l.jerk_max / l.accel_max;
    let accel = sqrt_controller(vel - target.v.xy(), kp_accel, l.jerk_max, dt);
    let accel = corner_limited(accel, vel, l.accel_max) + command.a.xy();
    let a = target.a.xy();
    a + limit_length(accel - a, l.jerk_max * dt)
}

/// The target's next vertical acceleration (NED: down positive; `shape_pos_vel_accel`,
/// `shape_vel_accel`, with the acceleration limit the same either way).
fn vertical_accel(l: &ShapingLimits, command: &Kinematic, target: &Kinematic, dt: f64) -> f64 {
    let kp_vel = 0.5 * l.jerk_z_max / l.accel_z_max;
    let error = Vector2::new(command.p.z - target.p.z, 0.0);
    let vel = sqrt_controller(error, kp_vel, 0.5 * l.accel_z_max, dt).x;
    let vel = vel.clamp(-l.vel_up_max, l.vel_down_max) + command.v.z;
    let kp_accel = l.jerk_z_max / l.accel_z_max;
    let error = Vector2::new(vel - target.v.z, 0.0);
    let accel = sqrt_controller(error, kp_accel, l.jerk_z_max, dt).x;
    let accel = accel.clamp(-l.accel_z_max, l.accel_z_max) + command.a.z;
    let step = l.jerk_z_max * dt;
    target.a.z + (accel - target.a.z).clamp(-step, step)
}

/// `accel` at most `max` long; with a velocity to follow, at least [`CORNER_SHARE`] of `max`
/// stays for the part across it.
fn corner_limited(accel: Vector2<f64>, vel: Vector2<f64>, max: f64) -> Vector2<f64> {
    let Some(along_unit) = vel.try_normalize(1e-9) else {
        return limit_length(accel, max);
    };
    let along = along_unit.dot(&accel);
    let across = accel - along_unit * along;
    if along * along <= across.norm_squared() {
        return limit_length(accel, max);
    }
    let across = limit_length(across, CORNER_SHARE * max);
    let along_max = (max * max - across.norm_squared()).max(0.0).sqrt();
    across + along_unit * along.clamp(-along_max, along_max)
}

fn limit_length(v: Vector2<f64>, max: f64) -> Vector2<f64> {
    let n = v.norm();
    if n > max && n > 0.0 {
        v * (max / n)
    } else {
        v
    }
}

/// A proportional correction of `error` that turns into a square root past the distance where
/// its derivative would exceed `second_order_max`, no larger than the error over `dt`
/// (AP_Math's `sqrt_controller`).
fn sqrt_controller(error: Vector2<f64>, p: f64, second_order_max: f64, dt: f64) -> Vector2<f64> {
    let e = error.norm();
    if e <= 0.0 {
        return Vector2::zeros();
    }
    let linear = second_order_max / (p * p);
    let rate = if e > linear {
        (2.0 * second_order_max * (e - linear / 2.0)).sqrt()
    } else {
        e * p
    };
    error * (rate.min(e / dt) / e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kineme::{KinemeSpec, Shape};
    use crate::traj::plan_kineme;
    use nalgebra::Point3;

    const LIMITS: ShapingLimits = ShapingLimits {
        vel_max: 10.0,
        accel_max: 5.0,
        jerk_max: 15.0,
        vel_up_max: 2.5,
        vel_down_max: 1.5,
        accel_z_max: 3.0,
        jerk_z_max: 20.0,
    };

    fn still(p: Vector3<f64>) -> Kinematic {
        Kinematic {
            p,
            ..Default::default()
        }
    }

    /// A 4.5 m step sideways and a 2 m climb: reached, within the acceleration and jerk limits,
    /// braked at half the acceleration so that it stops close to the goal.
    #[test]
    fn a_step_is_reached_within_the_limits() {
        let goal = Vector3::new(4.5, 0.0, -2.0);
        let mut s = Shaper::new(Kinematic::default(), still(goal));
        let dt = 0.01;
        let path: Vec<Kinematic> = (0..1000)
            .map(|_| s.step(&LIMITS, still(goal), dt))
            .collect();
        let end = path.last().unwrap();
        assert!((end.p - goal).norm() < 0.01, "{:?}", end.p);
        let past = path.iter().map(|k| k.p.x).fold(f64::MIN, f64::max) - goal.x;
        assert!(past < 0.2, "overshot by {past} m");
        for (a, b) in path.iter().zip(&path[1..]) {
            assert!(b.a.xy().norm() <= LIMITS.accel_max * 1.01);
            assert!((b.a.xy() - a.a.xy()).norm() <= LIMITS.jerk_max * dt + 1e-9);
            assert!(b.a.z.abs() <= LIMITS.accel_z_max * 1.01);
            assert!((b.a.z - a.a.z).abs() <= LIMITS.jerk_z_max * dt + 1e-9);
            assert!(-b.v.z <= LIMITS.vel_up_max + 1e-6);
        }
    }

    /// Extents of the plan and of the shaped target along x and y, fed the plan of `shape`
    /// (horizontal, 8 s) at 20 Hz.
    fn extents(shape: Shape, size_m: f64) -> ([f64; 2], [f64; 2]) {
        let spec = KinemeSpec::new(shape, size_m, Vector3::z(), 0.0, 8.0, Point3::origin());
        let traj = plan_kineme(&spec.unwrap()).unwrap();
        let at = |t: f64| {
            let t = t.clamp(0.0, traj.duration());
            Kinematic {
                p: traj.eval(t, 0),
                v: traj.eval(t, 1),
                a: traj.eval(t, 2),
            }
        };
        let mut s = Shaper::new(at(0.0), at(0.0));
        let (mut plan, mut shaped) = (Vec::new(), Vec::new());
        for i in 0..1000 {
            let t = i as f64 * 0.01;
            let sent = (t / 0.05).floor() * 0.05;
            shaped.push(s.step(&LIMITS, at(sent), 0.01).p);
            plan.push(at(t).p);
        }
        let span = |path: &[Vector3<f64>], i: usize| {
            let (lo, hi) = path.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
                (lo.min(p[i]), hi.max(p[i]))
            });
            hi - lo
        };
        (
            [span(&plan, 0), span(&plan, 1)],
            [span(&shaped, 0), span(&shaped, 1)],
        )
    }

    /// A kineme within the limits is kept (a 0.9 m circle asks 1.3 m/s^3); the codebook's
    /// 0.45 m Lissajous figure asks 29 m/s^3, falls behind in its sharp turns and overshoots
    /// them, as 4.5.7 SITL flew it (1.32 x 1.49 its plan).
    #[test]
    fn a_gentle_kineme_is_kept_and_a_sharp_one_flown_wide() {
        let (plan, shaped) = extents(Shape::Circle, 0.9);
        for i in 0..2 {
            assert!(
                (shaped[i] / plan[i] - 1.0).abs() < 0.02,
                "circle {plan:?} {shaped:?}"
            );
        }
        let (plan, shaped) = extents(Shape::Lissajous, 0.45);
        assert!(
            (0..2).any(|i| shaped[i] / plan[i] > 1.1),
            "lissajous {plan:?} {shaped:?}"
        );
    }
}
