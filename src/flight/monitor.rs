//! In-flight monitors, checked every streamer tick. Pure functions of the latest vehicle state and
//! the setpoint about to be sent, so they are tested without a vehicle.

use std::fmt;
use std::time::Duration;

use tokio::time::Instant;

use nalgebra::Point3;

use crate::fence::Geofence;
use crate::mav::telemetry::VehicleState;
use crate::mav::FlightMode;

/// Thresholds of the monitors.
#[derive(Debug, Clone, PartialEq)]
pub struct MonitorConfig {
    /// Largest setpoint-to-vehicle distance (m).
    pub tracking_error_max_m: f64,
    /// Battery floor (percent).
    pub battery_min_pct: f64,
    /// Position telemetry older than this is stale.
    pub telemetry_timeout: Duration,
    /// Deceleration assumed for the stopping point (m/s²).
    pub braking_acc_m_s2: f64,
}

/// Why a flight stopped early.
#[derive(Debug, Clone, PartialEq)]
pub enum Abort {
    /// A setpoint would leave the fence: it was not sent.
    SetpointOutsideFence {
        /// The setpoint (NED, m).
        setpoint: Point3<f64>,
    },
    /// The vehicle is outside the fence.
    VehicleOutsideFence {
        /// Position (NED, m).
        position: Point3<f64>,
        /// How far outside (m).
        by_m: f64,
    },
    /// The vehicle could not stop inside the fence from its current speed.
    StoppingPointOutsideFence {
        /// Predicted stopping point (NED, m).
        stop: Point3<f64>,
        /// How far outside (m).
        by_m: f64,
    },
    /// The vehicle is too far from its setpoint.
    TrackingError {
        /// Distance (m).
        error_m: f64,
        /// Threshold (m).
        max_m: f64,
    },
    /// Someone (pilot, GCS, a failsafe) switched the mode: hands off, never take it back.
    ModeChanged {
        /// The new mode, if known.
        mode: Option<FlightMode>,
    },
    /// No autopilot heartbeat for the link-lost timeout.
    LinkLost,
    /// No position telemetry for too long.
    TelemetryStale {
        /// Its age, `None` when none ever came.
        age: Option<Duration>,
    },
    /// Battery below its floor.
    BatteryLow {
        /// Remaining (percent).
        pct: f64,
        /// Floor (percent).
        min_pct: f64,
    },
    /// The operator pressed Ctrl-C.
    Interrupted,
    /// The mocap / vision bridge stopped forwarding poses: the estimate will drift.
    ExternalPoseLost {
        /// Since the last pose (`None`: none ever came).
        age: Option<Duration>,
        /// The limit.
        max: Duration,
    },
    /// The autopilot's estimate has left the poses the bridge forwards: its EKF no longer
    /// fuses them (PX4 v1.16 SITL flew on 4 s of dead reckoning after a timesync jump while
    /// the bridge kept forwarding).
    EstimateOffPoses {
        /// Distance between the estimate and the last pose (m).
        gap_m: f64,
        /// The limit (m).
        max_m: f64,
    },
}

impl Abort {
    /// Whether the companion must keep its hands off (no mode change, no setpoints): someone else
    /// has the vehicle, or we cannot reach it.
    pub fn hands_off(&self) -> bool {
        matches!(self, Abort::ModeChanged { .. } | Abort::LinkLost)
    }
}

impl fmt::Display for Abort {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Abort::SetpointOutsideFence { setpoint: p } => write!(
                f,
                "the next setpoint [{:.2}, {:.2}, {:.2}] m NED is outside the fence; it was not sent",
                p.x, p.y, p.z
            ),
            Abort::VehicleOutsideFence { position: p, by_m } => write!(
                f,
                "vehicle at [{:.2}, {:.2}, {:.2}] m NED is {by_m:.2} m outside the fence",
                p.x, p.y, p.z
            ),
            Abort::StoppingPointOutsideFence { stop: p, by_m } => write!(
                f,
                "vehicle could not stop inside the fence: stopping point [{:.2}, {:.2}, {:.2}] m NED is {by_m:.2} m outside",
                p.x, p.y, p.z
            ),
            Abort::TrackingError { error_m, max_m } => {
                write!(f, "tracking error {error_m:.3} m exceeds {max_m:.3} m")
            }
            Abort::ModeChanged { mode } => {
                let now = mode.map_or("unknown".to_string(), |m| m.to_string());
                write!(f, "the autopilot left offboard control (now {now}): hands off")
            }
            Abort::LinkLost => write!(f, "autopilot heartbeat lost: its own failsafe takes over"),
            Abort::TelemetryStale { age: Some(a) } => write!(f, "no position telemetry for {:.2} s", a.as_secs_f64()),
            Abort::TelemetryStale { age: None } => write!(f, "no position telemetry yet"),
            Abort::BatteryLow { pct, min_pct } => write!(f, "battery {pct:.0} % is below the {min_pct:.0} % floor"),
            Abort::Interrupted => write!(f, "interrupted by the operator (Ctrl-C)"),
            Abort::ExternalPoseLost { age, max } => match age {
                Some(a) => write!(
                    f,
                    "no mocap / vision pose for {:.2} s (limit {:.2} s): the estimate is dead-reckoning",
                    a.as_secs_f64(),
                    max.as_secs_f64()
                ),
                None => write!(f, "no mocap / vision pose ever came"),
            },
            Abort::EstimateOffPoses { gap_m, max_m } => write!(
                f,
                "the autopilot's estimate is {gap_m:.2} m from the mocap / vision poses (limit \
                 {max_m:.2} m): its EKF no longer fuses them"
            ),
        }
    }
}

/// Checks the setpoint about to be sent and the vehicle's latest state. `in_control` is false
/// before offboard is confirmed (pre-stream), when a mode other than offboard is expected.
pub fn check(
    state: &VehicleState,
    setpoint: &Point3<f64>,
    fence: &Geofence,
    cfg: &MonitorConfig,
    in_control: bool,
    now: Instant,
) -> Result<(), Abort> {
    if !fence.contains(setpoint, 0.0) {
        return Err(Abort::SetpointOutsideFence {
            setpoint: *setpoint,
        });
    }
    if state.link_lost {
        return Err(Abort::LinkLost);
    }
    if in_control && !state.is_companion_control() {
        return Err(Abort::ModeChanged { mode: state.mode });
    }
    let Some(pos) = &state.position else {
        return Err(Abort::TelemetryStale { age: None });
    };
    let age = now.saturating_duration_since(pos.at);
    if age > cfg.telemetry_timeout {
        return Err(Abort::TelemetryStale { age: Some(age) });
    }
    let p = pos.value.position_m;
    let v = pos.value.velocity_m_s;
    let clearance = fence.clearance(&p);
    if clearance < 0.0 {
        return Err(Abort::VehicleOutsideFence {
            position: p,
            by_m: -clearance,
        });
    }
    // Braking at a constant deceleration covers v² / (2 a).
    let stop = p + v * (v.norm() / (2.0 * cfg.braking_acc_m_s2));
    let stop_clearance = fence.clearance(&stop);
    if stop_clearance < 0.0 {
        return Err(Abort::StoppingPointOutsideFence {
            stop,
            by_m: -stop_clearance,
        });
    }
    if in_control {
        let error = (p - setpoint).norm();
        if error > cfg.tracking_error_max_m {
            return Err(Abort::TrackingError {
                error_m: error,
                max_m: cfg.tracking_error_max_m,
            });
        }
    }
    if let Some(b) = &state.battery {
        if let Some(pct) = b.value.remaining_pct {
            if pct < cfg.battery_min_pct {
                return Err(Abort::BatteryLow {
                    pct,
                    min_pct: cfg.battery_min_pct,
                });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mav::dialect::MavType;
    use crate::mav::telemetry::{AutopilotInfo, Battery, PositionNed, Stamped};
    use crate::mav::Flavour;
    use nalgebra::Vector3;

    fn lab() -> Geofence {
        Geofence::from_toml_str(include_str!("../../configs/fences/lab.toml")).unwrap()
    }

    fn cfg() -> MonitorConfig {
        MonitorConfig {
            tracking_error_max_m: 0.5,
            battery_min_pct: 25.0,
            telemetry_timeout: Duration::from_millis(500),
            braking_acc_m_s2: 3.0,
        }
    }

    fn state(now: Instant, p: Point3<f64>, v: Vector3<f64>) -> VehicleState {
        let mut s = VehicleState::new(AutopilotInfo {
            flavour: Flavour::Px4,
            vehicle_type: MavType::MAV_TYPE_QUADROTOR,
            system_id: 1,
            component_id: 1,
        });
        s.mode = Some(FlightMode::Offboard);
        s.position = Some(Stamped {
            value: PositionNed {
                position_m: p,
                velocity_m_s: v,
            },
            at: now,
            time_boot_ms: None,
        });
        s
    }

    #[test]
    fn each_monitor_fires_with_its_reason() {
        let now = Instant::now();
        let (fence, c) = (lab(), cfg());
        let here = Point3::new(0.0, 0.0, -1.2);
        let ok = state(now, here, Vector3::zeros());
        assert_eq!(check(&ok, &here, &fence, &c, true, now), Ok(()));

        let outside_sp = Point3::new(2.5, 0.0, -1.2);
        assert!(matches!(
            check(&ok, &outside_sp, &fence, &c, true, now),
            Err(Abort::SetpointOutsideFence { .. })
        ));

        // 1.8 m north at 2 m/s north: stops 0.67 m later, beyond the 2 m wall.
        let fast = state(
            now,
            Point3::new(1.8, 0.0, -1.2),
            Vector3::new(2.0, 0.0, 0.0),
        );
        let sp = Point3::new(1.8, 0.0, -1.2);
        match check(&fast, &sp, &fence, &c, true, now) {
            Err(Abort::StoppingPointOutsideFence { by_m, .. }) => {
                assert!((by_m - (1.8 + 4.0 / 6.0 - 2.0)).abs() < 1e-9)
            }
            other => panic!("{other:?}"),
        }

        let far = state(now, Point3::new(0.8, 0.0, -1.2), Vector3::zeros());
        assert!(matches!(
            check(&far, &here, &fence, &c, true, now),
            Err(Abort::TrackingError { .. })
        ));
        // Before offboard is ours, tracking is not judged.
        assert_eq!(check(&far, &here, &fence, &c, false, now), Ok(()));

        let mut pilot = ok.clone();
        pilot.mode = Some(FlightMode::Position);
        let e = check(&pilot, &here, &fence, &c, true, now).unwrap_err();
        assert!(e.hands_off() && matches!(e, Abort::ModeChanged { .. }));

        let mut lost = ok.clone();
        lost.link_lost = true;
        assert_eq!(
            check(&lost, &here, &fence, &c, true, now),
            Err(Abort::LinkLost)
        );

        let later = now + Duration::from_secs(1);
        assert!(matches!(
            check(&ok, &here, &fence, &c, true, later),
            Err(Abort::TelemetryStale { age: Some(_) })
        ));

        let mut low = ok.clone();
        low.battery = Some(Stamped {
            value: Battery {
                voltage_v: Some(14.0),
                current_a: None,
                remaining_pct: Some(12.0),
            },
            at: now,
            time_boot_ms: None,
        });
        assert!(matches!(
            check(&low, &here, &fence, &c, true, now),
            Err(Abort::BatteryLow { .. })
        ));
    }
}
