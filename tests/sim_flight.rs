//! Flights against the sim over loopback UDP: takeoff, offboard, hold, land, for both flavours.

mod common;

use std::time::Duration;

use common::*;
use swarmsign::mav::command::CommandError;
use swarmsign::mav::telemetry::Landed;
use swarmsign::mav::vehicle::VehicleError;
use swarmsign::mav::{Flavour, FlightMode};

#[tokio::test(start_paused = true)]
async fn px4_detect_arm_takeoff_offboard_land() {
    limited(async {
        let mut cfg = swarmsign::sim::SimConfig::new(Flavour::Px4);
        cfg.params = vec![("COM_DISARM_LAND".into(), 0.5)]; // keep the test short
        let (sim, v) = sim_and_vehicle(cfg).await;
        let s = v
            .wait_for(Duration::from_secs(3), |s| {
                s.mode.is_some() && s.position.is_some() && s.landed.is_some()
            })
            .await
            .expect("telemetry");
        assert_eq!(s.autopilot.flavour, Flavour::Px4);
        assert_eq!(s.mode, Some(FlightMode::Position));
        assert_eq!(s.armed, Some(false));
        assert_eq!(s.landed, Some(Landed::OnGround));
        assert_eq!(v.link().identity(), (1, 191));

        // OFFBOARD without setpoints: refused (PX4 answers TEMPORARILY_REJECTED).
        match v.set_mode_offboard().await {
            Err(VehicleError::Command(CommandError::TemporarilyRejected(_))) => {}
            other => panic!("expected a denial, got {other:?}"),
        }
        v.arm().await.expect("arm");
        v.takeoff(1.5).await.expect("takeoff");
        let t = sim
            .wait_for(Duration::from_secs(8), |t| t.mode == FlightMode::Hold)
            .await
            .expect("takeoff completes");
        assert!(
            (t.position_m.z - (0.2 - 1.5)).abs() < 0.2,
            "{:?}",
            t.position_m
        );
        v.wait_for(Duration::from_secs(2), |s| s.mode == Some(FlightMode::Hold))
            .await
            .expect("companion sees Hold");

        let sp = hover_at(0.5, 0.0, -1.3);
        let streamer = stream_setpoints(&v, sp);
        tokio::time::sleep(Duration::from_millis(1200)).await;
        v.set_mode_offboard()
            .await
            .expect("offboard after 1 s of setpoints");
        v.wait_for(Duration::from_secs(2), |s| s.is_companion_control())
            .await
            .expect("heartbeat shows OFFBOARD");
        let t = sim
            .wait_for(Duration::from_secs(8), |t| {
                (t.position_m - sp.position_m).norm() < 0.1
            })
            .await
            .expect("tracks the setpoint");
        assert!(t.setpoints_received > 20);
        // Telemetry agrees with the truth within the noise.
        let s = v.state().borrow().clone();
        let p = s.position.expect("position").value.position_m;
        assert!(
            (p - t.position_m).norm() < 0.2,
            "{p:?} vs {:?}",
            t.position_m
        );

        v.land().await.expect("land");
        streamer.abort();
        sim.wait_for(Duration::from_secs(10), |t| !t.armed)
            .await
            .expect("lands and disarms");
        let s = v
            .wait_for(Duration::from_secs(3), |s| {
                s.armed == Some(false) && s.landed == Some(Landed::OnGround)
            })
            .await;
        assert!(s.is_some());
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn ardupilot_guided_takeoff_setpoints_hold() {
    limited(async {
        let (sim, v) = connected(Flavour::ArduPilot).await;
        let s = v
            .wait_for(Duration::from_secs(3), |s| s.mode.is_some())
            .await
            .expect("heartbeat");
        assert_eq!(s.autopilot.flavour, Flavour::ArduPilot);
        assert_eq!(s.mode, Some(FlightMode::Manual));
        // Takeoff outside GUIDED is refused (ArduPilot answers FAILED).
        v.arm().await.expect("arm");
        match v
            .command_long(swarmsign::mav::CommandSpec::new(
                swarmsign::mav::dialect::MavCmd::MAV_CMD_NAV_TAKEOFF,
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0],
            ))
            .await
        {
            Err(CommandError::Failed(_)) => {}
            other => panic!("expected a refusal, got {other:?}"),
        }
        v.takeoff(2.0).await.expect("guided takeoff");
        sim.wait_for(Duration::from_secs(8), |t| {
            (t.position_m.z - (0.2 - 2.0)).abs() < 0.15
        })
        .await
        .expect("climbs");
        v.wait_for(Duration::from_secs(2), |s| s.is_companion_control())
            .await
            .expect("GUIDED");
        let sp = hover_at(1.0, 1.0, -1.8);
        let streamer = stream_setpoints(&v, sp);
        sim.wait_for(Duration::from_secs(8), |t| {
            (t.position_m - sp.position_m).norm() < 0.1
        })
        .await
        .expect("tracks");
        streamer.abort();
        v.hold().await.expect("loiter");
        v.wait_for(Duration::from_secs(2), |s| s.mode == Some(FlightMode::Hold))
            .await
            .expect("LOITER");
        v.land().await.expect("land");
        sim.wait_for(Duration::from_secs(10), |t| {
            !t.armed && t.landed == Landed::OnGround
        })
        .await
        .expect("lands, disarms");
    })
    .await
}
