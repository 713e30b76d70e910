//! External vision in the simulated autopilot: the ODOMETRY a mocap or VIO bridge sends becomes
//! the position estimate, as the firmware's EKF makes it when configured to fuse it.
//!
//! - **Configured** (the parameters of `firmware_params/`): PX4 EKF2_EV_CTRL bit 0 (horizontal
//!   position); ArduPilot VISO_TYPE 1 (MAVLink) with EK3_SRC1_POSXY 6 (ExternalNav).
//! - **Routed** as the firmware routes it: PX4 v1.16's MAVLink receiver sends ODOMETRY with
//!   `estimator_type` MOCAP to `vehicle_mocap_odometry`, which EKF2 never reads, so the sim
//!   ignores it (UNKNOWN, NAIVE, VISION and VIO are fused); ArduPilot does not read the field.
//! - **Accepted**: `frame_id` MAV_FRAME_LOCAL_FRD (both firmwares) or MAV_FRAME_LOCAL_NED (PX4
//!   only), `child_frame_id` MAV_FRAME_BODY_FRD, and a stamp within [`MAX_TIME_ERROR_S`] of the
//!   autopilot's boot clock as the firmware reads `time_usec` (PX4: on the bridge's clock,
//!   carried by the offset it learnt from TIMESYNC, [`super::peer_clock`]; ArduPilot: timed by
//!   arrival): poses it would fuse at the wrong moment are ignored (counted in
//!   [`Vision::rejected`]).
//! - **Fresh** (a pose within [`TIMEOUT_S`]): the estimate is the pose (its error is the mocap's)
//!   plus the EKF's own offset from it (measured in SITL; on PX4 it grows with EKF2_EVP_NOISE,
//!   the floor on the pose noise), its 1-sigma the pose covariance's. On PX4 a LOCAL_FRD pose is fused but its yaw is not
//!   aligned to north: without GNSS there is then no global position, and PX4 refuses to arm
//!   ([`Vision::north_unaligned`]; seen in v1.16 SITL).
//! - **Lost** after being used, with no GNSS aiding (PX4 EKF2_GPS_CTRL bit 0 off, ArduPilot
//!   EK3_SRC1_POSXY not 3): the estimate dead-reckons; its error walks off as integrated
//!   accelerometer bias (a random walk in velocity), and its reported 1-sigma grows with it.
//!   With GNSS aiding the sim's GNSS-grade wander takes over again.
//!
//! - **Timed** (PX4) as EKF2 times a pose: [`Vision::accept`].
//!
//! Not modelled: innovation gates beyond the timing error's, resets on `reset_counter` (the sim
//! accepts every jump), yaw and velocity fusion.

use nalgebra::Vector3;

use crate::mav::dialect::{MavEstimatorType, MavFrame, ODOMETRY_DATA};
use crate::mav::Flavour;

use super::params::ParamTable;

/// A pose older than this is no longer fused (s).
pub const TIMEOUT_S: f64 = 0.5;
/// ODOMETRY stamped further than this from the autopilot's clock is ignored (s).
pub const MAX_TIME_ERROR_S: f64 = 0.5;
/// Velocity random walk of dead reckoning, m/s per sqrt(s) (a consumer-grade IMU's bias).
const DRIFT_WALK: f64 = 0.3;
/// Correlation time of the EKF's offset from the poses it fuses, s (SITL: 0.4-1.6 s).
const FUSION_TAU_S: f64 = 1.0;

/// How far the firmware's EKF sits off the poses it fuses, 1-sigma per axis (m). Each firmware
/// fuses a pose with the larger of its covariance and a floor parameter, and the higher that
/// floor the more the inertial prediction wins. Measured in SITL as the estimate against the true
/// poses fed to it, mean offset removed (tools/sitl/, docs/sitl/): PX4 v1.16 with EKF2_EVP_NOISE
/// 0.1 (its default) 0.058 m, with 0.01 0.025 m (a straight line through both); ArduPilot 4.5.7
/// 0.009 m with VISO_POS_M_NSE 0.2 (its default) and 0.1 (its least) alike.
fn fusion_sigma_m(params: &ParamTable, flavour: Flavour) -> f64 {
    match flavour {
        Flavour::Px4 => 0.0213 + 0.367 * params.get_or("EKF2_EVP_NOISE", 0.1).max(0.01),
        Flavour::ArduPilot => 0.009,
    }
}

/// The newest accepted pose.
#[derive(Debug, Clone, Copy)]
struct Fix {
    at_s: f64,
    position_m: Vector3<f64>,
    sigma_m: f64,
    north_aligned: bool,
}

/// External-vision state of one simulated autopilot.
#[derive(Debug, Clone, Default)]
pub struct Vision {
    last: Option<Fix>,
    drift_m: Vector3<f64>,
    drift_v: Vector3<f64>,
    /// The EKF's offset from the poses while it fuses them ([`fusion_sigma_m`]).
    fusion_m: Vector3<f64>,
    /// The latest fusion time of the poses taken (PX4), boot clock (s).
    newest_stamp_s: Option<f64>,
    /// Poses ignored for their frame, their estimator type or their timestamp.
    pub rejected: u64,
}

/// What decides the estimate this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Estimate {
    /// The firmware's own (GNSS-grade) estimate.
    Own,
    /// Vision: the estimate's error from the truth, and its 1-sigma (m).
    External {
        /// Error (m).
        error_m: Vector3<f64>,
        /// 1-sigma (m).
        sigma_m: f64,
    },
}

/// Whether the parameters tell the EKF to fuse external vision positions.
pub fn configured(params: &ParamTable, flavour: Flavour) -> bool {
    match flavour {
        Flavour::Px4 => params.get_or("EKF2_EV_CTRL", 0.0) as i64 & 1 == 1,
        Flavour::ArduPilot => {
            params.get_or("VISO_TYPE", 0.0) == 1.0 && params.get_or("EK3_SRC1_POSXY", 3.0) == 6.0
        }
    }
}

/// Whether GNSS still aids the position (the estimate does not dead-reckon without vision).
pub(super) fn gnss_aiding(params: &ParamTable, flavour: Flavour) -> bool {
    match flavour {
        Flavour::Px4 => params.get_or("EKF2_GPS_CTRL", 7.0) as i64 & 1 == 1,
        Flavour::ArduPilot => params.get_or("EK3_SRC1_POSXY", 3.0) == 3.0,
    }
}

/// An ODOMETRY's arrival at the simulated autopilot.
#[derive(Debug, Clone, Copy)]
pub struct Arrival {
    /// Sim time (s).
    pub now_s: f64,
    /// The firmware's boot clock (s).
    pub boot_s: f64,
    /// The pose's time on the boot clock as the firmware reads its `time_usec` (`None`: the
    /// firmware times it by its arrival).
    pub stamp_s: Option<f64>,
    /// The vehicle's true velocity (m/s).
    pub velocity_m_s: Vector3<f64>,
}

impl Vision {
    /// Takes an ODOMETRY; false when it was ignored. A stamped pose (PX4) is taken as EKF2
    /// takes it (v1.16 `setExtVisionData`, `ev_pos_control.cpp`): at its stamp less
    /// EKF2_EV_DELAY, only if that is later than the newest pose it holds, and fused only if
    /// it lies within the innovation gate (EKF2_EVP_GATE standard deviations) of where the EKF
    /// puts the vehicle at that moment. A pose stamped `lag` late or early lies `|v| lag` off,
    /// so a wrong stamp costs nothing in a hover and rejects the poses in a kineme; those it
    /// still fuses pull the estimate `v lag` behind the vehicle.
    pub fn accept(
        &mut self,
        o: &ODOMETRY_DATA,
        at: &Arrival,
        params: &ParamTable,
        flavour: Flavour,
    ) -> bool {
        let frame_ok = match o.frame_id {
            MavFrame::MAV_FRAME_LOCAL_FRD => true,
            MavFrame::MAV_FRAME_LOCAL_NED => flavour == Flavour::Px4,
            _ => false,
        } && o.child_frame_id == MavFrame::MAV_FRAME_BODY_FRD;
        let routed = flavour == Flavour::ArduPilot
            || o.estimator_type != MavEstimatorType::MAV_ESTIMATOR_TYPE_MOCAP;
        let finite = [o.x, o.y, o.z].iter().all(|v| v.is_finite());
        if !(frame_ok && routed && finite) {
            self.rejected += 1;
            return false;
        }
        let var = o.pose_covariance[0];
        let sigma_m = if var.is_finite() && var > 0.0 {
            (var as f64).sqrt()
        } else {
            0.01
        };
        let lag_s = match at.stamp_s {
            Some(stamp_s) => match self.timed(stamp_s, at, sigma_m, params, flavour) {
                Some(lag) => lag,
                None => {
                    self.rejected += 1;
                    return false;
                }
            },
            None => 0.0,
        };
        let pose = Vector3::new(o.x as f64, o.y as f64, o.z as f64);
        self.last = Some(Fix {
            at_s: at.now_s,
            position_m: pose - at.velocity_m_s * lag_s,
            sigma_m,
            north_aligned: flavour == Flavour::ArduPilot
                || o.frame_id == MavFrame::MAV_FRAME_LOCAL_NED,
        });
        true
    }

    /// EKF2's timing rules for a pose stamped `stamp_s`: how late it is fused (s), or `None`
    /// when EKF2 would drop it or gate it out.
    fn timed(
        &mut self,
        stamp_s: f64,
        at: &Arrival,
        sigma_m: f64,
        params: &ParamTable,
        flavour: Flavour,
    ) -> Option<f64> {
        let fused_at = stamp_s - params.get_or("EKF2_EV_DELAY", 0.0) * 1e-3;
        if self.newest_stamp_s.is_some_and(|newest| fused_at <= newest) {
            return None;
        }
        self.newest_stamp_s = Some(fused_at);
        let lag_s = fused_at - at.boot_s;
        let noise_m = params.get_or("EKF2_EVP_NOISE", 0.1).max(sigma_m);
        let gate_m =
            params.get_or("EKF2_EVP_GATE", 5.0) * noise_m.hypot(fusion_sigma_m(params, flavour));
        let innovation_m = at.velocity_m_s.norm() * lag_s.abs();
        (lag_s.abs() <= MAX_TIME_ERROR_S && innovation_m <= gate_m).then_some(lag_s)
    }

    /// True when the estimate comes from fresh vision poses whose yaw the firmware does not
    /// align to north and nothing else gives a heading (PX4, LOCAL_FRD, GNSS off): there is no
    /// global position then, and PX4 refuses to arm.
    pub fn north_unaligned(&self, params: &ParamTable, flavour: Flavour, now_s: f64) -> bool {
        self.last.is_some_and(|f| {
            !f.north_aligned && now_s - f.at_s <= TIMEOUT_S && configured(params, flavour)
        }) && !gnss_aiding(params, flavour)
    }

    /// The estimate at `now_s` of a vehicle truly at `truth_m`; `kick` draws unit normals.
    pub fn step(
        &mut self,
        params: &ParamTable,
        flavour: Flavour,
        truth_m: &Vector3<f64>,
        now_s: f64,
        dt: f64,
        mut kick: impl FnMut() -> Vector3<f64>,
    ) -> Estimate {
        let Some(fix) = self.last.filter(|_| configured(params, flavour)) else {
            return Estimate::Own;
        };
        let stale_s = now_s - fix.at_s;
        if stale_s <= TIMEOUT_S {
            let a = (dt / FUSION_TAU_S).min(1.0);
            let sigma = fusion_sigma_m(params, flavour) * (2.0 * a).sqrt();
            self.fusion_m = self.fusion_m * (1.0 - a) + kick() * sigma;
            self.drift_m = fix.position_m - truth_m + self.fusion_m;
            self.drift_v = Vector3::zeros();
            return Estimate::External {
                error_m: self.drift_m,
                sigma_m: fix.sigma_m,
            };
        }
        if gnss_aiding(params, flavour) {
            return Estimate::Own;
        }
        self.drift_v += kick() * DRIFT_WALK * dt.sqrt();
        self.drift_m += self.drift_v * dt;
        let lost_s = stale_s - TIMEOUT_S;
        Estimate::External {
            error_m: self.drift_m,
            sigma_m: fix.sigma_m + DRIFT_WALK * lost_s.powf(1.5),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn px4_vision_only() -> ParamTable {
        let mut p = ParamTable::defaults(Flavour::Px4);
        p.set("EKF2_EV_CTRL", 11.0);
        p.set("EKF2_GPS_CTRL", 0.0);
        p
    }

    fn at(now_s: f64, boot_s: f64, stamp_s: Option<f64>) -> Arrival {
        Arrival {
            now_s,
            boot_s,
            stamp_s,
            velocity_m_s: Vector3::zeros(),
        }
    }

    fn odo(x: f32, time_usec: u64, frame: MavFrame) -> ODOMETRY_DATA {
        ODOMETRY_DATA {
            time_usec,
            x,
            frame_id: frame,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..Default::default()
        }
    }

    #[test]
    fn fresh_poses_are_the_estimate_and_a_lost_source_drifts() {
        let p = px4_vision_only();
        let mut v = Vision::default();
        let truth = Vector3::new(1.0, 0.0, 0.0);
        assert_eq!(
            v.step(&p, Flavour::Px4, &truth, 0.0, 0.01, Vector3::zeros),
            Estimate::Own
        );
        assert!(v.accept(
            &odo(1.01, 10_000_000, MavFrame::MAV_FRAME_LOCAL_FRD),
            &at(10.0, 10.0, Some(10_000_000_f64 * 1e-6)),
            &ParamTable::defaults(Flavour::Px4),
            Flavour::Px4
        ));
        let Estimate::External { error_m, .. } =
            v.step(&p, Flavour::Px4, &truth, 10.1, 0.01, Vector3::zeros)
        else {
            panic!("vision is in charge");
        };
        assert!((error_m.x - 0.01).abs() < 1e-6);
        // two seconds without a pose: the error walks away and the 1-sigma grows
        let mut sigma = 0.0;
        for k in 0..200 {
            if let Estimate::External { sigma_m, .. } = v.step(
                &p,
                Flavour::Px4,
                &truth,
                10.5 + 0.01 * k as f64,
                0.01,
                Vector3::x,
            ) {
                sigma = sigma_m;
            }
        }
        assert!(v.drift_m.x > 0.2 && sigma > 0.3, "{} {sigma}", v.drift_m);
    }

    /// PX4 v1.16 SIH sat 0.058 m per axis off the poses with EKF2_EVP_NOISE 0.1 and 0.025 m with
    /// 0.01; ArduPilot 4.5.7 0.009 m with VISO_POS_M_NSE 0.2 and 0.1 (docs/sitl/, runs 4 and 5).
    /// The sim must sit within a factor of 1.5 of each (it sat on the poses exactly before).
    #[test]
    fn the_ekf_sits_off_the_poses_by_its_noise_floor() {
        let mut ap = ParamTable::defaults(Flavour::ArduPilot);
        ap.set("VISO_TYPE", 1.0);
        ap.set("EK3_SRC1_POSXY", 6.0);
        let cases = [
            (Flavour::Px4, "EKF2_EVP_NOISE", 0.1, 0.058),
            (Flavour::Px4, "EKF2_EVP_NOISE", 0.01, 0.025),
            (Flavour::ArduPilot, "VISO_POS_M_NSE", 0.2, 0.009),
            (Flavour::ArduPilot, "VISO_POS_M_NSE", 0.1, 0.009),
        ];
        for (flavour, name, floor, measured) in cases {
            let mut p = if flavour == Flavour::Px4 {
                px4_vision_only()
            } else {
                ap.clone()
            };
            p.set(name, floor);
            let mut v = Vision::default();
            let mut noise = crate::sim::autopilot::Noise::new(7);
            let truth = Vector3::new(1.0, 2.0, -1.5);
            let mut sum_sq = 0.0;
            let steps = 60_000; // 10 min at 100 Hz: some 600 correlation times
            for k in 0..steps {
                let now = k as f64 * 0.01;
                let pose = ODOMETRY_DATA {
                    x: 1.0,
                    y: 2.0,
                    z: -1.5,
                    ..odo(1.0, 0, MavFrame::MAV_FRAME_LOCAL_FRD)
                };
                assert!(v.accept(
                    &pose,
                    &at(now, now, None),
                    &ParamTable::defaults(flavour),
                    flavour
                ));
                let kick = || Vector3::new(noise.gauss(1.0), noise.gauss(1.0), noise.gauss(1.0));
                let Estimate::External { error_m, .. } =
                    v.step(&p, flavour, &truth, now, 0.01, kick)
                else {
                    panic!("vision is in charge");
                };
                sum_sq += error_m.norm_squared() / 3.0;
            }
            let per_axis = (sum_sq / steps as f64).sqrt();
            assert!(
                per_axis >= measured / 1.5 && per_axis <= measured * 1.5,
                "{flavour:?} {name} {floor}: {per_axis:.4} m per axis, the firmware {measured} m"
            );
        }
    }

    #[test]
    fn px4_ignores_mocap_odometry_and_cannot_align_local_frd_to_north() {
        let p = px4_vision_only();
        let mut v = Vision::default();
        let mocap = ODOMETRY_DATA {
            estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_MOCAP,
            ..odo(0.0, 10_000_000, MavFrame::MAV_FRAME_LOCAL_NED)
        };
        assert!(
            !v.accept(
                &mocap,
                &at(10.0, 10.0, None),
                &ParamTable::defaults(Flavour::Px4),
                Flavour::Px4
            ),
            "MOCAP goes nowhere"
        );
        let mut v = Vision::default();
        assert!(v.accept(
            &odo(0.0, 10_000_000, MavFrame::MAV_FRAME_LOCAL_FRD),
            &at(10.0, 10.0, Some(10_000_000_f64 * 1e-6)),
            &ParamTable::defaults(Flavour::Px4),
            Flavour::Px4
        ));
        assert!(v.north_unaligned(&p, Flavour::Px4, 10.1));
        assert!(v.accept(
            &odo(0.0, 10_010_000, MavFrame::MAV_FRAME_LOCAL_NED),
            &at(10.01, 10.01, Some(10_010_000_f64 * 1e-6)),
            &ParamTable::defaults(Flavour::Px4),
            Flavour::Px4
        ));
        assert!(!v.north_unaligned(&p, Flavour::Px4, 10.1));
    }

    #[test]
    fn wrong_frames_and_unsynced_stamps_are_ignored() {
        let mut v = Vision::default();
        // 3 s off the autopilot's clock: a bridge that never synced
        assert!(!v.accept(
            &odo(0.0, 7_000_000, MavFrame::MAV_FRAME_LOCAL_FRD),
            &at(10.0, 10.0, Some(7_000_000_f64 * 1e-6)),
            &ParamTable::defaults(Flavour::Px4),
            Flavour::Px4
        ));
        // ArduPilot takes LOCAL_FRD only
        assert!(!v.accept(
            &odo(0.0, 10_000_000, MavFrame::MAV_FRAME_LOCAL_NED),
            &at(10.0, 10.0, Some(10_000_000_f64 * 1e-6)),
            &ParamTable::defaults(Flavour::ArduPilot),
            Flavour::ArduPilot
        ));
        assert!(v.accept(
            &odo(0.0, 10_000_000, MavFrame::MAV_FRAME_LOCAL_NED),
            &at(10.0, 10.0, Some(10_000_000_f64 * 1e-6)),
            &ParamTable::defaults(Flavour::Px4),
            Flavour::Px4
        ));
        assert_eq!(v.rejected, 2);
        // unconfigured, the estimate stays the firmware's own
        let p = ParamTable::defaults(Flavour::Px4);
        assert_eq!(
            v.step(
                &p,
                Flavour::Px4,
                &Vector3::zeros(),
                10.0,
                0.01,
                Vector3::zeros
            ),
            Estimate::Own
        );
    }

    /// EKF2's rules for a pose's stamp (shipped EKF2_EVP_NOISE 0.01: a gate of 0.135 m): in a
    /// kineme at 0.5 m/s a pose stamped 0.1 s ahead is fused and pulls the estimate 0.05 m
    /// behind the vehicle, one stamped 0.3 s ahead is 0.15 m off and gated out, and a pose
    /// stamped on arrival after them is older than the newest held and dropped.
    #[test]
    fn px4_drops_poses_stamped_out_of_order_and_gates_those_stamped_off_in_motion() {
        let mut p = px4_vision_only();
        p.set("EKF2_EVP_NOISE", 0.01);
        p.set("EKF2_EV_DELAY", 5.0);
        let mut v = Vision::default();
        let moving = |now: f64, stamp: f64| Arrival {
            velocity_m_s: Vector3::new(0.5, 0.0, 0.0),
            ..at(now, now, Some(stamp))
        };
        let pose = odo(1.0, 0, MavFrame::MAV_FRAME_LOCAL_NED);
        assert!(v.accept(&pose, &moving(10.0, 10.105), &p, Flavour::Px4));
        let fix = v.last.unwrap();
        assert!(
            (fix.position_m.x - 0.95).abs() < 1e-9,
            "{}",
            fix.position_m.x
        );
        assert!(!v.accept(&pose, &moving(10.01, 10.315), &p, Flavour::Px4));
        assert!(!v.accept(&pose, &moving(10.02, 10.025), &p, Flavour::Px4));
        assert_eq!(v.rejected, 2);
        // once the arrival passes the newest, poses are fused again, at the right moment
        assert!(v.accept(&pose, &moving(10.32, 10.325), &p, Flavour::Px4));
        assert!((v.last.unwrap().position_m.x - 1.0).abs() < 1e-9);
        // the same stamp error in a hover costs nothing
        let mut v = Vision::default();
        assert!(v.accept(&pose, &at(10.0, 10.0, Some(10.305)), &p, Flavour::Px4));
    }
}
