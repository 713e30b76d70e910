//! Fault injection and failsafes: offboard loss, GUIDED timeout, pilot takeover, heartbeat stop,
//! battery drop, latency, geofence, a gust.

mod common;

use std::time::Duration;

use common::*;
use nalgebra::Vector3;
use swarmsign::mav::link::Impairment;
use swarmsign::mav::vehicle::{Setpoint, Vehicle};
use swarmsign::mav::{Flavour, FlightMode};
use swarmsign::sim::{Faults, SimConfig, SimHandle};

/// Arm, take off to 1.5 m and enter OFFBOARD/GUIDED with a streamed hover setpoint.
async fn airborne_in_offboard(
    sim: &SimHandle,
    v: &Vehicle,
    sp: Setpoint,
) -> tokio::task::JoinHandle<()> {
    v.arm().await.expect("arm");
    v.takeoff(1.5).await.expect("takeoff");
    sim.wait_for(Duration::from_secs(6), |t| t.position_m.z < -1.1)
        .await
        .expect("climbed");
    let streamer = stream_setpoints(v, sp);
    tokio::time::sleep(Duration::from_millis(1100)).await;
    v.set_mode_offboard().await.expect("offboard");
    streamer
}

#[tokio::test(start_paused = true)]
async fn px4_offboard_loss_lands_after_com_of_loss_t() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.params = vec![
            ("COM_OF_LOSS_T".into(), 0.5),
            ("COM_OBL_RC_ACT".into(), 4.0),
        ];
        let (sim, v) = sim_and_vehicle(cfg).await;
        let streamer = airborne_in_offboard(&sim, &v, hover_at(0.0, 0.0, -1.3)).await;
        v.wait_for(Duration::from_secs(2), |s| s.is_companion_control())
            .await
            .expect("OFFBOARD");
        streamer.abort();
        let t0 = tokio::time::Instant::now();
        let s = v
            .wait_for(Duration::from_secs(3), |s| s.mode == Some(FlightMode::Land))
            .await
            .expect("failsafe Land");
        let dt = t0.elapsed();
        // 0.5 s loss timeout plus up to one heartbeat period before the companion sees it.
        assert!(
            dt >= Duration::from_millis(400) && dt < Duration::from_millis(1800),
            "{dt:?}"
        );
        assert!(s
            .last_status_text()
            .unwrap_or_default()
            .contains("offboard lost"));
        // And it really descends (LAND at MPC_LAND_SPEED).
        sim.wait_for(Duration::from_secs(3), |t| t.velocity_m_s.z > 0.4)
            .await
            .expect("descending");
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn ardupilot_guided_timeout_stops_and_holds() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::ArduPilot);
        cfg.params = vec![("GUID_TIMEOUT".into(), 0.5)];
        let (sim, v) = sim_and_vehicle(cfg).await;
        // A velocity-only setpoint: 1 m/s north. Position ignored (bits 0-2), accel ignored.
        let mut sp = hover_at(0.0, 0.0, 0.0);
        sp.velocity_m_s = Vector3::new(1.0, 0.0, 0.0);
        v.arm().await.unwrap();
        v.takeoff(1.5).await.unwrap();
        sim.wait_for(Duration::from_secs(6), |t| t.position_m.z < -1.2)
            .await
            .expect("climbed");
        let link = v.link().clone();
        let target = v.target();
        let streamer = tokio::spawn(async move {
            loop {
                let m = swarmsign::mav::vehicle::setpoint_message(
                    &sp,
                    0x0C00 | 0b111 | 0b111000000,
                    target,
                    0,
                );
                if link.send(m).await.is_err() {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        });
        sim.wait_for(Duration::from_secs(4), |t| t.velocity_m_s.x > 0.8)
            .await
            .expect("flies north");
        streamer.abort();
        let t = sim
            .wait_for(Duration::from_secs(4), |t| {
                t.events.iter().any(|e| e.contains("timeout"))
            })
            .await
            .expect("timeout");
        let x_at_timeout = t.position_m.x;
        let t = sim
            .wait_for(Duration::from_secs(5), |t| t.velocity_m_s.norm() < 0.05)
            .await
            .expect("stops");
        assert_eq!(t.mode, FlightMode::Offboard, "stays in GUIDED");
        assert!(
            (t.position_m.x - x_at_timeout).abs() < 1.0,
            "brakes near the timeout point"
        );
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn pilot_mode_switch_is_seen_by_the_companion() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.faults.pilot_mode_switch = Some((4.5, FlightMode::Position));
        let (sim, v) = sim_and_vehicle(cfg).await;
        let streamer = airborne_in_offboard(&sim, &v, hover_at(0.0, 0.0, -1.3)).await;
        v.wait_for(Duration::from_secs(2), |s| s.is_companion_control())
            .await
            .expect("OFFBOARD");
        let s = v
            .wait_for(Duration::from_secs(6), |s| !s.is_companion_control())
            .await
            .expect("pilot takes over");
        assert_eq!(s.mode, Some(FlightMode::Position));
        // Setpoints keep arriving but no longer steer: the vehicle holds.
        streamer.abort();
        // Runtime switch through the handle as well.
        sim.pilot_set_mode(FlightMode::Hold).await;
        v.wait_for(Duration::from_secs(2), |s| s.mode == Some(FlightMode::Hold))
            .await
            .expect("Hold");
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn heartbeat_stop_marks_the_link_lost_after_3_s() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::ArduPilot);
        cfg.faults.heartbeat_stop_at = Some(2.5);
        let (sim, v) = sim_and_vehicle(cfg).await;
        let s = v
            .wait_for(Duration::from_secs(6), |s| s.link_lost)
            .await
            .expect("link lost");
        let since = s.last_heartbeat.expect("had a heartbeat").elapsed();
        assert!(since >= Duration::from_secs(3), "{since:?}");
        sim.set_heartbeat(true).await;
        v.wait_for(Duration::from_secs(2), |s| !s.link_lost)
            .await
            .expect("link back");
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn battery_drop_shows_in_telemetry() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.faults.battery_drop = Some((1.0, 12.0));
        let (_sim, v) = sim_and_vehicle(cfg).await;
        let s = v
            .wait_for(Duration::from_secs(4), |s| {
                s.battery
                    .is_some_and(|b| b.value.remaining_pct.is_some_and(|p| p <= 12.0))
            })
            .await
            .expect("battery drop seen");
        let b = s.battery.unwrap().value;
        assert!(b.voltage_v.unwrap() < 14.5);
        // And a low battery fails the pre-arm check.
        assert!(v.arm().await.is_err());
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn added_latency_delays_every_ack() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.faults = Faults {
            link: Impairment {
                latency: Duration::from_millis(120),
                ..Impairment::default()
            },
            ..Faults::default()
        };
        let (_sim, v) = sim_and_vehicle(cfg).await;
        // On the simulated clock the round trip is the two delays and nothing else.
        let t0 = tokio::time::Instant::now();
        v.set_message_interval(245, 2.0).await.expect("ack");
        let rtt = t0.elapsed();
        assert!(
            rtt >= Duration::from_millis(240) && rtt < Duration::from_millis(300),
            "{rtt:?}"
        );
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn px4_geofence_holds_on_breach() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.params = vec![("GF_MAX_VER_DIST".into(), 2.0), ("GF_ACTION".into(), 2.0)];
        let (sim, v) = sim_and_vehicle(cfg).await;
        let streamer = airborne_in_offboard(&sim, &v, hover_at(0.0, 0.0, -1.3)).await;
        // Ask for 4 m above ground: the fence at 2 m above home must stop it.
        streamer.abort();
        let streamer = stream_setpoints(&v, hover_at(0.0, 0.0, -4.0));
        v.wait_for(Duration::from_secs(2), |s| s.is_companion_control())
            .await
            .expect("OFFBOARD");
        let s = v
            .wait_for(Duration::from_secs(6), |s| s.mode == Some(FlightMode::Hold))
            .await
            .expect("fence action");
        assert!(s
            .last_status_text()
            .unwrap_or_default()
            .contains("Geofence"));
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let t = sim.truth().borrow().clone();
        assert!(
            t.position_m.z > 0.2 - 3.0,
            "held near the fence: {:?}",
            t.position_m
        );
        streamer.abort();
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn ardupilot_fence_lands_and_a_gust_is_rejected() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::ArduPilot);
        cfg.params = vec![
            ("FENCE_ENABLE".into(), 1.0),
            ("FENCE_TYPE".into(), 2.0),
            ("FENCE_RADIUS".into(), 3.0),
            ("FENCE_ACTION".into(), 2.0),
        ];
        let (sim, v) = sim_and_vehicle(cfg).await;
        let streamer = airborne_in_offboard(&sim, &v, hover_at(0.0, 0.0, -1.3)).await;
        sim.wait_for(Duration::from_secs(3), |t| {
            (t.position_m.z + 1.3).abs() < 0.1
        })
        .await
        .expect("hover");
        // A 1 s gust of 3 m/s^2 east: displaced, then back (position hold in GUIDED).
        sim.push(Vector3::new(0.0, 3.0, 0.0), Duration::from_secs(1))
            .await;
        sim.wait_for(Duration::from_secs(3), |t| t.position_m.y > 0.3)
            .await
            .expect("pushed");
        sim.wait_for(Duration::from_secs(6), |t| t.position_m.y.abs() < 0.1)
            .await
            .expect("recovers");
        // Then fly out of the 3 m circle: the fence lands it.
        streamer.abort();
        let streamer = stream_setpoints(&v, hover_at(5.0, 0.0, -1.3));
        v.wait_for(Duration::from_secs(6), |s| s.mode == Some(FlightMode::Land))
            .await
            .expect("fence Land");
        streamer.abort();
    })
    .await
}

/// A companion crash on ArduPilot: GUIDED alone hovers for ever (GUID_TIMEOUT only stops the
/// vehicle); with the GCS failsafe of firmware_params/ardupilot_guided.parm watching the
/// companion's heartbeats (SYSID_MYGCS = its system id), the vehicle lands FS_GCS_TIMEOUT after
/// the last one.
#[tokio::test(start_paused = true)]
async fn ardupilot_lands_when_the_companion_dies_with_the_shipped_failsafe() {
    limited(async {
        for (params, lands) in [(false, false), (true, true)] {
            let mut cfg = SimConfig::new(Flavour::ArduPilot);
            if params {
                cfg.params = swarmsign::sim::autopilot::shipped_params(Flavour::ArduPilot);
            }
            let (sim, v) = sim_and_vehicle(cfg).await;
            let streamer = airborne_in_offboard(&sim, &v, hover_at(0.0, 0.0, -1.5)).await;
            // The companion process dies: its setpoints and heartbeats stop.
            streamer.abort();
            drop(v);
            let landing = sim
                .wait_for(Duration::from_secs(10), |t| t.mode == FlightMode::Land)
                .await;
            assert_eq!(landing.is_some(), lands, "params applied: {params}");
            if let Some(t) = landing {
                assert!(
                    t.events.iter().any(|e| e == "GCS Failsafe"),
                    "{:?}",
                    t.events
                );
            } else {
                assert_eq!(
                    sim.truth().borrow().mode,
                    FlightMode::Offboard,
                    "hovers in GUIDED"
                );
            }
        }
    })
    .await
}
