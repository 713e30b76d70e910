//! Quadrotor translational dynamics under a cascaded position / velocity controller, the way PX4's
//! `mc_pos_control` and ArduCopter's `AC_PosControl` shape it: P on position, P on velocity plus
//! feed-forward, velocity / acceleration / tilt limits, then a dead time and a first-order lag that
//! stand in for the attitude loop and motors. Attitude is derived from the thrust direction
//! (differential flatness: the body z axis is anti-parallel to the specific force).
//!
//! Frame: LOCAL_NED (x north, y east, z down), SI units.

use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};
use std::collections::VecDeque;

use crate::sim::shaping::{Kinematic, Shaper, ShapingLimits};

/// Standard gravity, m/s^2.
pub const G: f64 = 9.80665;

/// Controller limits and gains (defaults: PX4 v1.16 multicopter defaults, see shared/NOTES.md).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleModel {
    /// Horizontal position gain, 1/s (PX4 MPC_XY_P 0.95).
    pub kp_pos: f64,
    /// Horizontal velocity gain, 1/s (PX4 MPC_XY_VEL_P_ACC 1.8).
    pub kp_vel: f64,
    /// Vertical position gain, 1/s (PX4 MPC_Z_P 1.0).
    pub kp_pos_z: f64,
    /// Vertical velocity gain, 1/s (PX4 MPC_Z_VEL_P_ACC 4.0).
    pub kp_vel_z: f64,
    /// Maximum horizontal speed, m/s (MPC_XY_VEL_MAX).
    pub vel_hor_max: f64,
    /// Maximum climb rate, m/s (MPC_Z_VEL_MAX_UP).
    pub vel_up_max: f64,
    /// Maximum descent rate, m/s (MPC_Z_VEL_MAX_DN).
    pub vel_down_max: f64,
    /// Maximum horizontal acceleration, m/s^2 (MPC_ACC_HOR_MAX).
    pub acc_hor_max: f64,
    /// Maximum vertical acceleration command either way, m/s^2, of a target not shaped.
    pub acc_vert_max: f64,
    /// Maximum rate of change of the vertical acceleration command, m/s^3 (infinite: none), of
    /// a target not shaped.
    pub jerk_vert_max: f64,
    /// The firmware's shaping of a position target before its controller tracks it
    /// (ArduCopter's, which then bounds the target instead of the command; `None`: the target
    /// is tracked as it comes, as PX4's offboard does).
    pub shaping: Option<ShapingLimits>,
    /// Maximum tilt, rad (MPC_TILTMAX_AIR).
    pub tilt_max_rad: f64,
    /// Attitude / thrust response time constant, s (about 10 rad/s bandwidth).
    pub tau_s: f64,
    /// Dead time between command and response, s.
    pub delay_s: f64,
    /// How late the controller acts on a target, s, horizontally and vertically: a lag of the
    /// whole response that leaves its size alone (see each firmware's figures where it is set).
    pub target_delay_s: [f64; 2],
    /// Linear drag, 1/s.
    pub drag: f64,
    /// Maximum yaw rate, rad/s.
    pub yaw_rate_max: f64,
    /// Share of a setpoint's velocity and acceleration feed-forward that takes effect (1: all
    /// of it, as both firmware models take it). Below 1 the vehicle lags a moving setpoint by
    /// about `(1 - share) / kp_pos` and flies sharp kinemes small: a sluggish vehicle.
    pub feed_forward: f64,
    /// How far the vehicle strays from where this controller would hold it.
    pub stray: Stray,
}

/// What a real vehicle adds to this linear model: it strays from where its controller holds it
/// (the attitude loop's nonlinearity, the airframe, the estimator as the controller sees it), by
/// a slowly varying offset per axis, a first-order Gauss-Markov process. Each firmware's figures
/// were measured in its SITL (see where they are set); zero is an ideal vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stray {
    /// Stationary 1-sigma, north and east, m.
    pub horizontal_m: f64,
    /// Stationary 1-sigma, down, m.
    pub vertical_m: f64,
    /// Correlation time, s.
    pub tau_s: f64,
}

impl Stray {
    /// The offset `dt` later, from `unit_kick`: N(0, 1) per axis.
    pub fn step(&self, offset: Vector3<f64>, dt: f64, unit_kick: Vector3<f64>) -> Vector3<f64> {
        if self.tau_s <= 0.0 {
            return Vector3::zeros();
        }
        let a = (dt / self.tau_s).min(1.0);
        let sigma = Vector3::new(self.horizontal_m, self.horizontal_m, self.vertical_m);
        offset * (1.0 - a) + unit_kick.component_mul(&sigma) * (2.0 * a).sqrt()
    }
}

impl Default for VehicleModel {
    fn default() -> Self {
        Self {
            kp_pos: 0.95,
            kp_vel: 1.8,
            kp_pos_z: 1.0,
            kp_vel_z: 4.0,
            vel_hor_max: 12.0,
            vel_up_max: 3.0,
            vel_down_max: 1.5,
            acc_hor_max: 5.0,
            acc_vert_max: 4.0,
            jerk_vert_max: f64::INFINITY,
            shaping: None,
            tilt_max_rad: 45f64.to_radians(),
            tau_s: 0.1,
            delay_s: 0.02,
            target_delay_s: [0.0; 2],
            drag: 0.05,
            yaw_rate_max: 90f64.to_radians(),
            feed_forward: 1.0,
            stray: Stray::default(),
        }
    }
}

/// What the controller tracks this step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Target {
    /// Position to track; `None` tracks velocity only.
    pub position: Option<Point3<f64>>,
    /// Velocity feed-forward, m/s.
    pub velocity: Vector3<f64>,
    /// Acceleration feed-forward, m/s^2.
    pub acceleration: Vector3<f64>,
    /// Yaw to turn to, rad; `None` keeps the heading.
    pub yaw: Option<f64>,
    /// Climb/descent rate override (takeoff, land): vertical velocity command, m/s (NED).
    pub vz_override: Option<f64>,
}

/// The simulated vehicle's true state.
#[derive(Debug, Clone)]
pub struct Quad {
    /// Position, m.
    pub p: Point3<f64>,
    /// Velocity, m/s.
    pub v: Vector3<f64>,
    /// Acceleration produced by thrust (excluding gravity balance), m/s^2.
    pub a: Vector3<f64>,
    /// Heading, rad.
    pub yaw: f64,
    /// Attitude, body FRD to NED.
    pub q: UnitQuaternion<f64>,
    /// Body rates, rad/s.
    pub rates: Vector3<f64>,
    /// Ground height (NED z of the ground; positive is below the origin).
    pub ground_z: f64,
    /// On the ground.
    pub on_ground: bool,
    /// Where the autopilot's estimate puts the vehicle, less the truth (m): the controller acts
    /// on the estimate, so the vehicle flies off its setpoint by the estimate's error.
    pub estimate_error: Vector3<f64>,
    /// Where the vehicle holds itself, less where the controller would (m): [`Stray`].
    pub stray_m: Vector3<f64>,
    /// The last vertical acceleration command (for the jerk limit).
    a_cmd_z: f64,
    /// The shaped target, while a position target is shaped.
    shaper: Option<Shaper>,
    pipeline: VecDeque<Vector3<f64>>,
    /// Targets not yet acted on, with their age (s): [`VehicleModel::target_delay_s`].
    targets: VecDeque<(f64, Target)>,
}

impl Quad {
    /// A vehicle resting on the ground at (0, 0, ground_z).
    pub fn new(ground_z: f64) -> Self {
        Self {
            p: Point3::new(0.0, 0.0, ground_z),
            v: Vector3::zeros(),
            a: Vector3::zeros(),
            yaw: 0.0,
            q: UnitQuaternion::identity(),
            rates: Vector3::zeros(),
            ground_z,
            on_ground: true,
            estimate_error: Vector3::zeros(),
            stray_m: Vector3::zeros(),
            a_cmd_z: 0.0,
            shaper: None,
            pipeline: VecDeque::new(),
            targets: VecDeque::new(),
        }
    }

    /// Advance by `dt` seconds. `thrust` false means motors off (disarmed): on the ground it
    /// stays, in the air it falls. `external` is an extra acceleration (wind gust, push).
    pub fn step(
        &mut self,
        m: &VehicleModel,
        t: &Target,
        dt: f64,
        thrust: bool,
        external: Vector3<f64>,
    ) {
        let t = &self.delayed(m, *t, dt);
        let a_cmd = if thrust {
            let shaped = self.shaped(m, t, dt);
            let mut a = self.control(m, shaped.as_ref().unwrap_or(t), shaped.is_none());
            if shaped.is_none() {
                // The vertical command moves at most jerk_vert_max per second.
                let step = m.jerk_vert_max * dt;
                a.z = a.z.clamp(self.a_cmd_z - step, self.a_cmd_z + step);
            }
            self.a_cmd_z = a.z;
            a
        } else {
            self.a_cmd_z = 0.0;
            self.shaper = None;
            Vector3::new(0.0, 0.0, G)
        };
        // Dead time: a FIFO of commands, delay_s long.
        let n = (m.delay_s / dt).round().max(0.0) as usize;
        self.pipeline.push_back(a_cmd);
        let a_delayed = if self.pipeline.len() > n {
            self.pipeline.pop_front().expect("non-empty")
        } else {
            *self.pipeline.front().expect("non-empty")
        };
        // First-order lag of the attitude/thrust loop; motors off act at once.
        if thrust {
            let k = (dt / m.tau_s).min(1.0);
            self.a += (a_delayed - self.a) * k;
        } else {
            self.a = a_cmd;
        }
        let acc = self.a + external - self.v * m.drag;
        self.v += acc * dt;
        self.p += self.v * dt;
        // Ground contact: no penetration; friction stops sliding while thrust does not lift.
        if self.p.z >= self.ground_z {
            self.p.z = self.ground_z;
            if self.v.z > 0.0 {
                self.v.z = 0.0;
            }
            let lifting = acc.z < -1e-3 && thrust;
            if !lifting {
                self.v = Vector3::zeros();
            }
            self.on_ground = !lifting;
        } else {
            self.on_ground = false;
        }
        if thrust {
            if let Some(yaw_sp) = t.yaw {
                let e = wrap_pi(yaw_sp - self.yaw);
                let max = m.yaw_rate_max * dt;
                self.yaw = wrap_pi(self.yaw + e.clamp(-max, max));
            }
        }
        let q_new = attitude_from_accel(self.a, self.yaw);
        let dq = self.q.inverse() * q_new;
        self.rates = dq.scaled_axis() / dt;
        self.q = q_new;
    }

    /// The target as the controller acts on it: its horizontal part as it was
    /// [`VehicleModel::target_delay_s`] ago, its vertical part as it was that vertical delay ago
    /// (the oldest kept, at first).
    fn delayed(&mut self, m: &VehicleModel, t: Target, dt: f64) -> Target {
        let [horizontal, vertical] = m.target_delay_s;
        let longest = horizontal.max(vertical);
        if longest <= 0.0 {
            self.targets.clear();
            return t;
        }
        for (age, _) in self.targets.iter_mut() {
            *age += dt;
        }
        self.targets.push_back((0.0, t));
        while self.targets.len() > 1 && self.targets[1].0 >= longest {
            self.targets.pop_front();
        }
        // the newest target at least `delay` old
        let at = |delay: f64| {
            self.targets
                .iter()
                .rev()
                .find(|(age, _)| *age >= delay)
                .or(self.targets.front())
                .expect("just pushed")
                .1
        };
        let (h, v) = (at(horizontal), at(vertical));
        let z = |p: Option<Point3<f64>>| p.map(|p| p.z);
        Target {
            position: match (h.position, z(v.position)) {
                (Some(p), Some(vz)) => Some(Point3::new(p.x, p.y, vz)),
                (p, _) => p,
            },
            velocity: Vector3::new(h.velocity.x, h.velocity.y, v.velocity.z),
            acceleration: Vector3::new(h.acceleration.x, h.acceleration.y, v.acceleration.z),
            ..h
        }
    }

    /// `t` shaped as the firmware shapes it (`None`: not shaped, as without
    /// [`VehicleModel::shaping`], or a target with no position or a climb override).
    fn shaped(&mut self, m: &VehicleModel, t: &Target, dt: f64) -> Option<Target> {
        let (Some(limits), Some(p), None) = (m.shaping, t.position, t.vz_override) else {
            self.shaper = None;
            return None;
        };
        let command = Kinematic {
            p: p.coords,
            v: t.velocity,
            a: t.acceleration,
        };
        // it starts where the controller sees the vehicle, at rest on the ground (where `a`,
        // the thrust's share, is the free fall the ground holds up)
        let vehicle = Kinematic {
            p: (self.p + self.estimate_error).coords,
            v: self.v,
            a: if self.on_ground {
                Vector3::zeros()
            } else {
                self.a
            },
        };
        let k = self
            .shaper
            .get_or_insert_with(|| Shaper::new(vehicle, command))
            .step(&limits, command, dt);
        Some(Target {
            position: Some(Point3::from(k.p)),
            velocity: k.v,
            acceleration: k.a,
            ..*t
        })
    }

    /// The cascaded controller: acceleration command (thrust-produced, i.e. gravity compensated);
    /// the vertical one within `acc_vert_max` if `limit_vertical`.
    fn control(&self, m: &VehicleModel, t: &Target, limit_vertical: bool) -> Vector3<f64> {
        let kp_pos = Vector3::new(m.kp_pos, m.kp_pos, m.kp_pos_z);
        let kp_vel = Vector3::new(m.kp_vel, m.kp_vel, m.kp_vel_z);
        let mut v_cmd = t.velocity * m.feed_forward;
        if let Some(p) = t.position {
            v_cmd += (p + self.stray_m - (self.p + self.estimate_error)).component_mul(&kp_pos);
        }
        if let Some(vz) = t.vz_override {
            v_cmd.z = vz;
        }
        let h = v_cmd.xy();
        let hn = h.norm();
        if hn > m.vel_hor_max {
            let s = m.vel_hor_max / hn;
            v_cmd.x *= s;
            v_cmd.y *= s;
        }
        v_cmd.z = v_cmd.z.clamp(-m.vel_up_max, m.vel_down_max);
        let mut a = t.acceleration * m.feed_forward + (v_cmd - self.v).component_mul(&kp_vel);
        if limit_vertical {
            a.z = a.z.clamp(-m.acc_vert_max, m.acc_vert_max);
        }
        // Tilt limit: horizontal specific force may be at most tan(tilt) of the vertical one.
        let vert = (G - a.z).max(0.5);
        let a_h_max = m.acc_hor_max.min(vert * m.tilt_max_rad.tan());
        let ah = a.xy();
        let n = ah.norm();
        if n > a_h_max {
            a.x *= a_h_max / n;
            a.y *= a_h_max / n;
        }
        a
    }
}

/// Wrap an angle to (-pi, pi].
pub fn wrap_pi(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

/// Body attitude whose -z axis carries the specific force `a - g` (NED), with heading `yaw`.
pub fn attitude_from_accel(a: Vector3<f64>, yaw: f64) -> UnitQuaternion<f64> {
    let f = a - Vector3::new(0.0, 0.0, G); // specific force, NED; points up when hovering
    let bz = if f.norm() < 1e-6 {
        Vector3::z()
    } else {
        -f.normalize()
    };
    let xc = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let by = bz.cross(&xc);
    let by = if by.norm() < 1e-6 {
        Vector3::y()
    } else {
        by.normalize()
    };
    let bx = by.cross(&bz);
    let r = Matrix3::from_columns(&[bx, by, bz]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fly_to(target: Point3<f64>, secs: f64) -> Quad {
        let m = VehicleModel::default();
        let mut q = Quad::new(0.0);
        let t = Target {
            position: Some(target),
            ..Default::default()
        };
        let dt = 0.01;
        for _ in 0..(secs / dt) as usize {
            q.step(&m, &t, dt, true, Vector3::zeros());
        }
        q
    }

    #[test]
    fn climbs_and_settles_at_the_setpoint() {
        let q = fly_to(Point3::new(1.0, -1.0, -2.0), 12.0);
        assert!(
            (q.p - Point3::new(1.0, -1.0, -2.0)).norm() < 0.05,
            "{:?}",
            q.p
        );
        assert!(q.v.norm() < 0.05);
        assert!(!q.on_ground);
        // Hovering: level, body z down.
        let bz = q.q * Vector3::z();
        assert!((bz - Vector3::z()).norm() < 0.02, "{bz:?}");
    }

    #[test]
    fn limits_hold_on_a_far_target() {
        let m = VehicleModel::default();
        let mut q = Quad::new(0.0);
        let t = Target {
            position: Some(Point3::new(100.0, 0.0, -50.0)),
            ..Default::default()
        };
        let (mut max_tilt, mut max_climb): (f64, f64) = (0.0, 0.0);
        for _ in 0..1000 {
            q.step(&m, &t, 0.01, true, Vector3::zeros());
            let bz = q.q * Vector3::z();
            max_tilt = max_tilt.max(bz.angle(&Vector3::z()));
            // The commands are clamped; the attitude lag lets the climb overshoot a little,
            // as on the real vehicle.
            max_climb = max_climb.max(-q.v.z);
            assert!(q.v.xy().norm() <= m.vel_hor_max + 1e-6);
        }
        assert!(
            max_climb <= m.vel_up_max * 1.05,
            "climbed at {max_climb} m/s"
        );
        assert!(max_tilt <= m.tilt_max_rad + 1e-3, "{max_tilt}");
        assert!(max_tilt > 0.1);
    }

    /// A 0.5 m circle in 6 s (the scale of a kineme): with velocity and acceleration feed-forward
    /// the lag and dead time leave centimetres of error; position alone lags far behind.
    #[test]
    fn feed_forward_tracks_a_kineme_sized_circle() {
        let m = VehicleModel::default();
        let run = |ff: bool| {
            let mut q = Quad::new(0.0);
            q.p = Point3::new(0.5, 0.0, -1.5);
            q.on_ground = false;
            q.a = Vector3::zeros();
            let (r, w, dt) = (0.5, std::f64::consts::TAU / 6.0, 0.01);
            let mut worst: f64 = 0.0;
            for i in 0..1800 {
                let t = i as f64 * dt;
                let p = Point3::new(r * (w * t).cos(), r * (w * t).sin(), -1.5);
                let v = Vector3::new(-r * w * (w * t).sin(), r * w * (w * t).cos(), 0.0);
                let a = Vector3::new(-r * w * w * (w * t).cos(), -r * w * w * (w * t).sin(), 0.0);
                let target = Target {
                    position: Some(p),
                    velocity: if ff { v } else { Vector3::zeros() },
                    acceleration: if ff { a } else { Vector3::zeros() },
                    ..Default::default()
                };
                q.step(&m, &target, dt, true, Vector3::zeros());
                if t > 6.0 {
                    worst = worst.max((q.p - p).norm());
                }
            }
            worst
        };
        let with_ff = run(true);
        let without = run(false);
        assert!(with_ff < 0.05, "with feed-forward: {with_ff}");
        assert!(
            without > 3.0 * with_ff,
            "without: {without}, with: {with_ff}"
        );
    }

    #[test]
    fn motors_off_stays_on_ground() {
        let m = VehicleModel::default();
        let mut q = Quad::new(0.3);
        for _ in 0..100 {
            q.step(&m, &Target::default(), 0.01, false, Vector3::zeros());
        }
        assert_eq!(q.p, Point3::new(0.0, 0.0, 0.3));
        assert!(q.on_ground);
    }
}
