//! Every command path against the sim: accepted, denied, unsupported, timed out, retried.

mod common;

use std::time::Duration;

use common::*;
use swarmsign::mav::command::{command_long, CommandConfig, CommandError};
use swarmsign::mav::dialect::MavCmd;
use swarmsign::mav::link::{Impairment, Link, LinkConfig};
use swarmsign::mav::vehicle::VehicleError;
use swarmsign::mav::{CommandSpec, Flavour, FlightMode};
use swarmsign::sim::{self, Faults, SimConfig};

#[tokio::test(start_paused = true)]
async fn arm_denied_by_pre_arm_checks_then_accepted() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.faults.deny_arm = true;
        let (sim, v) = sim_and_vehicle(cfg).await;
        match v.arm().await {
            Err(CommandError::TemporarilyRejected(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)) => {}
            other => panic!("expected a PX4 refusal, got {other:?}"),
        }
        let s = v
            .wait_for(Duration::from_secs(2), |s| s.last_status_text().is_some())
            .await
            .expect("statustext");
        assert!(s.last_status_text().unwrap().starts_with("PreArm"));
        sim.set_deny_arm(false).await;
        // Low battery is a pre-arm failure too.
        sim.set_battery_pct(5.0).await;
        assert!(matches!(
            v.arm().await,
            Err(CommandError::TemporarilyRejected(_))
        ));
        sim.set_battery_pct(90.0).await;
        v.arm().await.expect("arm");
        v.wait_for(Duration::from_secs(2), |s| s.armed == Some(true))
            .await
            .expect("armed in heartbeat");
        v.disarm(false).await.expect("disarm on the ground");
        sim.wait_for(Duration::from_secs(1), |t| !t.armed)
            .await
            .expect("disarmed");
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn disarm_in_air_refused_unless_forced() {
    limited(async {
        let (sim, v) = connected(Flavour::Px4).await;
        v.arm().await.unwrap();
        v.takeoff(1.0).await.unwrap();
        sim.wait_for(Duration::from_secs(5), |t| t.position_m.z < -0.3)
            .await
            .expect("airborne");
        assert!(matches!(
            v.disarm(false).await,
            Err(CommandError::TemporarilyRejected(_))
        ));
        v.disarm(true).await.expect("forced disarm");
        sim.wait_for(Duration::from_secs(1), |t| !t.armed)
            .await
            .expect("disarmed in the air");
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn takeoff_while_disarmed_px4_waits_ardupilot_refuses() {
    limited(async {
        let (_sim, v) = connected(Flavour::ArduPilot).await;
        let r = v.takeoff(1.0).await;
        assert!(
            matches!(
                r,
                Err(VehicleError::Command(CommandError::Failed(
                    MavCmd::MAV_CMD_NAV_TAKEOFF
                )))
            ),
            "{r:?}"
        );
        // PX4 selects AUTO.TAKEOFF while disarmed and climbs once armed.
        let (sim, v) = connected(Flavour::Px4).await;
        v.takeoff(1.0)
            .await
            .expect("PX4 takes the takeoff while disarmed");
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(sim.truth().borrow().landed == swarmsign::mav::telemetry::Landed::OnGround);
        v.arm().await.unwrap();
        sim.wait_for(Duration::from_secs(5), |t| t.position_m.z < -0.5)
            .await
            .expect("climbs after arming");
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn unsupported_and_unknown_modes() {
    limited(async {
        let (_sim, v) = connected(Flavour::ArduPilot).await;
        let r = v
            .command_long(CommandSpec::new(
                MavCmd::MAV_CMD_DO_FLIGHTTERMINATION,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ))
            .await;
        assert!(
            matches!(
                r,
                Err(CommandError::Unsupported(
                    MavCmd::MAV_CMD_DO_FLIGHTTERMINATION
                ))
            ),
            "{r:?}"
        );
        assert!(r.unwrap_err().is_refusal());
        // An ArduCopter mode number the sim does not fly (SPORT = 13) is refused.
        let r = v.set_mode(FlightMode::Other(13)).await;
        assert!(
            matches!(r, Err(VehicleError::Command(CommandError::Failed(_)))),
            "{r:?}"
        );
        // PX4-only mode name has no Copter equivalent.
        assert!(matches!(
            v.set_mode(FlightMode::Takeoff).await,
            Err(VehicleError::NoSuchMode(..))
        ));
        // PX4 acks an unknown main mode and changes nothing: only the heartbeat tells.
        let sim = sim::spawn(SimConfig::new(Flavour::Px4)).await.unwrap();
        let mut c = companion_config(&sim);
        c.mode_confirm_timeout = Duration::from_millis(1500);
        let v = swarmsign::mav::vehicle::Vehicle::connect(c).await.unwrap();
        match v.set_mode(FlightMode::Other(9 << 16)).await {
            Err(VehicleError::ModeNotConfirmed { wanted, actual }) => {
                assert_eq!(wanted, FlightMode::Other(9 << 16));
                assert_eq!(actual, Some(FlightMode::Position));
            }
            other => panic!("expected ModeNotConfirmed, got {other:?}"),
        }
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn guided_refused_until_the_ekf_origin_is_set() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::ArduPilot);
        cfg.origin_set = false;
        let (sim, v) = sim_and_vehicle(cfg).await;
        assert!(matches!(
            v.set_mode_offboard().await,
            Err(VehicleError::Command(CommandError::Failed(_)))
        ));
        // MAV_CMD_DO_SET_GLOBAL_ORIGIN is not handled by ArduPilot 4.5 (nor PX4 v1.16): the
        // deprecated message is what sets the origin.
        assert!(matches!(
            v.command_long(CommandSpec::new(
                MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN,
                [0.0; 7]
            ))
            .await,
            Err(CommandError::Unsupported(_))
        ));
        v.set_global_origin(&swarmsign::flight::origin::DEFAULT_ORIGIN)
            .await
            .expect("sent");
        sim.wait_for(Duration::from_secs(1), |t| t.origin_set)
            .await
            .expect("origin set");
        let announced = v
            .wait_for(Duration::from_secs(1), |s| s.global_origin.is_some())
            .await
            .and_then(|s| s.global_origin)
            .expect("GPS_GLOBAL_ORIGIN announced");
        assert!(
            (announced.value.lat_deg - 47.397742).abs() < 1e-6,
            "{announced:?}"
        );
        v.set_mode_offboard().await.expect("GUIDED now");
        v.wait_for(Duration::from_secs(2), |s| s.is_companion_control())
            .await
            .expect("GUIDED in heartbeat");
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn message_interval_changes_the_stream_rate() {
    limited(async {
        let (_sim, v) = connected(Flavour::Px4).await;
        // connect() asked for LOCAL_POSITION_NED at 30 Hz; ask for 50 and count.
        v.set_message_interval(32, 50.0)
            .await
            .expect("interval accepted");
        let mut sub = v.link().subscribe();
        let t0 = tokio::time::Instant::now();
        let mut n = 0;
        while t0.elapsed() < Duration::from_secs(1) {
            if let Ok(r) = sub.recv(Duration::from_millis(200)).await {
                if matches!(
                    r.frame.msg,
                    swarmsign::mav::MavMessage::LOCAL_POSITION_NED(_)
                ) {
                    n += 1;
                }
            }
        }
        assert!(
            (40..=60).contains(&n),
            "{n} LOCAL_POSITION_NED in 1 s at 50 Hz"
        );
        // A message the sim cannot stream is refused.
        assert!(matches!(
            v.set_message_interval(147, 5.0).await,
            Err(CommandError::Denied(_))
        ));
    })
    .await
}

/// On the wall clock: the retry timeouts against a real socket, measured in real time.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wall_clock_command_to_nobody_times_out_after_every_attempt() {
    limited(async {
        let sim = sim::spawn(SimConfig::new(Flavour::Px4)).await.unwrap();
        let link = Link::open(LinkConfig::new(sim.companion_address()))
            .await
            .unwrap();
        let cfg = CommandConfig {
            ack_timeout: Duration::from_millis(100),
            attempts: 3,
            in_progress_limit: Duration::from_secs(1),
        };
        let t0 = std::time::Instant::now();
        // System 42 does not exist: the sim ignores commands for other systems.
        let r = command_long(
            &link,
            (42, 1),
            swarmsign::mav::arm_command(true, false),
            &cfg,
        )
        .await;
        match r {
            Err(CommandError::TimedOut { command, attempts }) => {
                assert_eq!(command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
                assert_eq!(attempts, 3);
                assert!(!CommandError::TimedOut { command, attempts }.is_refusal());
            }
            other => panic!("expected TimedOut, got {other:?}"),
        }
        let dt = t0.elapsed();
        assert!(
            dt >= Duration::from_millis(300) && dt < Duration::from_secs(2),
            "{dt:?}"
        );
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn retries_get_through_heavy_loss() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.faults = Faults {
            link: Impairment {
                loss_pct: 30.0,
                ..Impairment::default()
            },
            ..Faults::default()
        };
        let (_sim, v) = {
            let sim = sim::spawn(cfg).await.unwrap();
            let mut c = companion_config(&sim);
            c.command.attempts = 15;
            c.command.ack_timeout = Duration::from_millis(150);
            let v = swarmsign::mav::vehicle::Vehicle::connect(c)
                .await
                .expect("connects through loss");
            (sim, v)
        };
        // Each attempt survives both ways with p = 0.49; fifteen attempts all fail with p < 5e-5.
        v.arm().await.expect("arm through 30 % loss");
        let stats = v.link().stats();
        assert!(stats.rx.frames > 0);
    })
    .await
}
