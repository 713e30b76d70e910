//! Shared test helpers: a sim on an ephemeral loopback port and a companion connected to it; and
//! (in `models`) where the model fixtures and ONNX Runtime are. Each test binary uses a part.
#![allow(dead_code)]

mod models;
#[allow(unused_imports)] // Not every test binary uses the model helpers.
pub use models::*;

use std::time::Duration;

use swarmsign::flight::FlightSummary;
use swarmsign::mav::command::CommandConfig;
use swarmsign::mav::link::LinkConfig;
use swarmsign::mav::vehicle::{Setpoint, Vehicle, VehicleConfig};
use swarmsign::mav::Flavour;
use swarmsign::sim::{self, SimConfig, SimHandle};

/// Every test body runs under this limit so that nothing can hang.
pub const TEST_LIMIT: Duration = Duration::from_secs(25);

/// Fast command settings for tests (loopback answers within milliseconds).
pub fn fast_commands() -> CommandConfig {
    CommandConfig {
        ack_timeout: Duration::from_millis(300),
        attempts: 3,
        in_progress_limit: Duration::from_secs(2),
    }
}

/// A companion config for a sim.
pub fn companion_config(sim: &SimHandle) -> VehicleConfig {
    let mut c = VehicleConfig::new(LinkConfig::new(sim.companion_address()));
    c.connect_timeout = Duration::from_secs(5);
    c.command = fast_commands();
    c
}

/// Start a sim and connect to it.
pub async fn sim_and_vehicle(cfg: SimConfig) -> (SimHandle, Vehicle) {
    let sim = sim::spawn(cfg).await.expect("sim starts");
    let v = Vehicle::connect(companion_config(&sim))
        .await
        .expect("companion connects");
    (sim, v)
}

/// Default sim for a flavour.
pub async fn connected(flavour: Flavour) -> (SimHandle, Vehicle) {
    sim_and_vehicle(SimConfig::new(flavour)).await
}

/// Stream a constant setpoint at 20 Hz in the background until the handle is dropped.
pub fn stream_setpoints(v: &Vehicle, sp: Setpoint) -> tokio::task::JoinHandle<()> {
    let link = v.link().clone();
    let mask = v.autopilot().setpoint_type_mask();
    let target = v.target();
    tokio::spawn(async move {
        let mut t = tokio::time::interval(Duration::from_millis(50));
        t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            t.tick().await;
            let m = swarmsign::mav::vehicle::setpoint_message(&sp, mask, target, 0);
            if link.send(m).await.is_err() {
                return;
            }
        }
    })
}

/// A hover setpoint `h` metres above a ground at z = ground_z.
pub fn hover_at(x: f64, y: f64, z: f64) -> Setpoint {
    Setpoint {
        position_m: nalgebra::Point3::new(x, y, z),
        velocity_m_s: nalgebra::Vector3::zeros(),
        acceleration_m_s2: nalgebra::Vector3::zeros(),
        yaw_rad: 0.0,
    }
}

/// Run a test body under [`TEST_LIMIT`].
pub async fn limited<F: std::future::Future<Output = ()>>(f: F) {
    limited_for(TEST_LIMIT, f).await
}

/// Runs the `swarmsign` binary in the repository root: exit status, stdout, stderr.
pub fn swarmsign(args: &[&str]) -> (i32, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_swarmsign"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("binary runs");
    (
        out.status.code().expect("exited normally, no signal"),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs the binary and returns its stdout, failing the test with its output unless it exits 0.
pub fn swarmsign_ok(args: &[&str]) -> String {
    let (code, stdout, stderr) = swarmsign(args);
    assert_eq!(code, 0, "{args:?}\n{stdout}\n{stderr}");
    stdout
}

/// A dry run of the shipped two-message script (orbit 2 right, alert 1 up) on a vehicle that
/// flies its setpoints exactly, logged to `log_dir` (its `sim_truth.csv` is the true path).
pub fn fly_two_messages_ideally(log_dir: &str) {
    swarmsign_ok(&[
        "fly",
        "configs/scripts/messages.toml",
        "--dry-run",
        "--ideal-vehicle",
        "--log-dir",
        log_dir,
    ]);
}

/// Run a test body under a limit of its own (the long end-to-end runs).
pub async fn limited_for<F: std::future::Future<Output = ()>>(limit: Duration, f: F) {
    tokio::time::timeout(limit, f)
        .await
        .expect("test exceeded its time limit");
}

/// The flight ended in a landing that the autopilot confirmed.
pub fn assert_landing_confirmed(summary: &FlightSummary) {
    assert!(
        summary
            .end_action
            .as_ref()
            .is_some_and(|a| a.name == "land" && a.confirmed()),
        "{summary}"
    );
}
