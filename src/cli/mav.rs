//! `swarmsign sim` and `swarmsign params`: the simulated autopilot and the parameter file tools.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context};
use clap::{Args, Subcommand};

use swarmsign::mav::link::{Impairment, LinkAddress, LinkConfig, Signing, UdpPeer};
use swarmsign::mav::params;
use swarmsign::mav::signing::SigningKey;
use swarmsign::mav::vehicle::{TelemetryRates, Vehicle, VehicleConfig};
use swarmsign::mav::{Flavour, FlightMode};
use swarmsign::sim::{self, Faults, SimConfig, SlowClock};

/// `swarmsign sim`.
#[derive(Debug, Args)]
pub struct SimArgs {
    /// Where to listen: udpin:HOST:PORT or tcpin:HOST:PORT; or udpout:HOST:PORT to speak first,
    /// as PX4 SITL does towards a companion on 14540.
    #[arg(long, default_value = "udpin:127.0.0.1:14540")]
    pub listen: LinkAddress,
    /// Firmware to imitate: px4 or ardupilot.
    #[arg(long, default_value = "px4")]
    pub flavour: Flavour,
    /// System id of the simulated autopilot.
    #[arg(long, default_value_t = 1)]
    pub sysid: u8,
    /// Require MAVLink 2 signing with this key file (64 hex digits, or a passphrase).
    #[arg(long)]
    pub sign_key: Option<PathBuf>,
    /// Record the sim's link to this .tlog.
    #[arg(long)]
    pub tlog: Option<PathBuf>,
    /// Lose this percentage of frames, each way.
    #[arg(long, default_value_t = 0.0)]
    pub loss_pct: f64,
    /// Add this one-way latency, milliseconds.
    #[arg(long, default_value_t = 0)]
    pub latency_ms: u64,
    /// A pilot switches the mode at this time (seconds after start).
    #[arg(long)]
    pub pilot_mode_switch_at: Option<f64>,
    /// The mode the pilot switches to.
    #[arg(long, default_value = "position")]
    pub pilot_mode: FlightMode,
    /// Make pre-arm checks fail.
    #[arg(long)]
    pub deny_arm: bool,
    /// Stop heartbeats at this time (seconds after start).
    #[arg(long)]
    pub heartbeat_stop_at: Option<f64>,
    /// Drop the battery at this time (seconds after start) ...
    #[arg(long, requires = "battery_drop_to")]
    pub battery_drop_at: Option<f64>,
    /// ... to this percentage.
    #[arg(long)]
    pub battery_drop_to: Option<f64>,
    /// Run the firmware's boot clock slow for a spell, AT,FOR,RATE (seconds after start, seconds,
    /// clock seconds per second), as PX4 SITL's lockstep clock did on a loaded machine; e.g.
    /// 60,3,0.75.
    #[arg(long, value_parser = parse_slow_clock, value_name = "AT,FOR,RATE")]
    pub slow_clock: Option<SlowClock>,
    /// ArduPilot: start without an EKF origin (GUIDED waits for SET_GPS_GLOBAL_ORIGIN).
    #[arg(long)]
    pub no_origin: bool,
    /// Override a parameter at start: NAME=VALUE (repeatable).
    #[arg(long = "param", value_parser = parse_param)]
    pub params: Vec<(String, f64)>,
    /// Stop after this many seconds (default: run until interrupted).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Seed of the sensor noise and of the link's loss pattern.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// How far the reported position wanders from the truth, 1-sigma metres: 0 is a mocap-grade
    /// estimate, about 0.5 a GNSS-grade EKF (PX4's ESTIMATOR_STATUS reports it).
    #[arg(long, default_value_t = 0.0)]
    pub estimate_wander_m: f64,
    /// Whom a udpin sim answers: first (PX4's habit, the PX4 default) or last (ArduPilot's).
    #[arg(long)]
    pub udp_peer: Option<UdpPeer>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use clap::Parser;

    #[test]
    fn sim_flags_become_a_config() {
        let cli = Cli::try_parse_from([
            "swarmsign",
            "sim",
            "--flavour",
            "ardupilot",
            "--listen",
            "udpin:127.0.0.1:0",
            "--loss-pct",
            "5",
            "--latency-ms",
            "40",
            "--pilot-mode-switch-at",
            "20",
            "--pilot-mode",
            "loiter",
            "--deny-arm",
            "--heartbeat-stop-at",
            "30",
            "--battery-drop-at",
            "40",
            "--battery-drop-to",
            "15",
            "--param",
            "GUID_TIMEOUT=0.5",
            "--udp-peer",
            "first",
            "--slow-clock",
            "60,3,0.75",
        ])
        .unwrap();
        let Command::Sim(a) = cli.command else {
            panic!("not sim")
        };
        let c = a.to_config().unwrap();
        assert_eq!(c.flavour, Flavour::ArduPilot);
        assert_eq!(c.faults.link.loss_pct, 5.0);
        assert_eq!(c.faults.link.latency, Duration::from_millis(40));
        assert_eq!(c.faults.pilot_mode_switch, Some((20.0, FlightMode::Hold)));
        assert!(c.faults.deny_arm);
        assert_eq!(c.faults.heartbeat_stop_at, Some(30.0));
        assert_eq!(c.faults.battery_drop, Some((40.0, 15.0)));
        assert_eq!(
            c.faults.slow_clock,
            Some(SlowClock {
                at_s: 60.0,
                for_s: 3.0,
                rate: 0.75
            })
        );
        assert_eq!(c.params, vec![("GUID_TIMEOUT".to_string(), 0.5)]);
        assert_eq!(c.udp_peer, Some(UdpPeer::First));
    }

    #[test]
    fn bad_flags_are_refused() {
        assert!(Cli::try_parse_from(["swarmsign", "sim", "--flavour", "inav"]).is_err());
        assert!(Cli::try_parse_from(["swarmsign", "sim", "--listen", "udp:nope"]).is_err());
        assert!(Cli::try_parse_from(["swarmsign", "sim", "--battery-drop-at", "3"]).is_err());
        let cli = Cli::try_parse_from(["swarmsign", "sim", "--loss-pct", "120"]).unwrap();
        let Command::Sim(a) = cli.command else {
            panic!("not sim")
        };
        assert!(a.to_config().is_err());
        assert!(Cli::try_parse_from(["swarmsign", "params", "check", "x.params"]).is_err());
    }
}

fn parse_param(s: &str) -> Result<(String, f64), String> {
    let (k, v) = s.split_once('=').ok_or("expected NAME=VALUE")?;
    let v = v.parse().map_err(|_| format!("bad value in {s:?}"))?;
    Ok((k.to_owned(), v))
}

/// `swarmsign params`.
#[derive(Debug, Args)]
pub struct ParamsArgs {
    /// check or apply.
    #[command(subcommand)]
    pub action: ParamsAction,
}

/// Parameter actions.
#[derive(Debug, Subcommand)]
pub enum ParamsAction {
    /// List the parameters whose values differ from the file (exit code 1 if any).
    Check(ParamsFileArgs),
    /// Set the parameters that differ, verify each, and report exactly what changed.
    Apply(ParamsFileArgs),
}

/// Connection and file of a parameter action.
#[derive(Debug, Args)]
pub struct ParamsFileArgs {
    /// Autopilot link: udpin:, udpout:, tcpout:, serial:DEVICE:BAUD.
    #[arg(long)]
    pub connect: LinkAddress,
    /// QGroundControl .params or Mission Planner .parm file.
    pub file: PathBuf,
    /// Sign with this key file.
    #[arg(long)]
    pub sign_key: Option<PathBuf>,
    /// Record the link to this .tlog.
    #[arg(long)]
    pub tlog: Option<PathBuf>,
    /// Seconds to wait for the autopilot.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
}

pub fn signing(key: &Option<PathBuf>) -> anyhow::Result<Signing> {
    Ok(match key {
        Some(p) => Signing::Required(SigningKey::from_file(p)?),
        None => Signing::Off,
    })
}

/// `AT,FOR,RATE` of `--slow-clock`.
fn parse_slow_clock(text: &str) -> Result<SlowClock, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{text}: {e}"))?;
    match v[..] {
        [at_s, for_s, rate] if at_s >= 0.0 && for_s >= 0.0 && rate > 0.0 => {
            Ok(SlowClock { at_s, for_s, rate })
        }
        _ => Err(format!(
            "{text}: expected AT,FOR,RATE (seconds, seconds, a rate above 0), e.g. 60,3,0.75"
        )),
    }
}

impl SimArgs {
    /// The library config these arguments describe.
    pub fn to_config(&self) -> anyhow::Result<SimConfig> {
        let mut c = SimConfig::new(self.flavour);
        c.listen = self.listen.clone();
        c.system_id = self.sysid;
        c.signing = signing(&self.sign_key)?;
        c.tlog = self.tlog.clone();
        if !(0.0..=100.0).contains(&self.loss_pct) {
            bail!("--loss-pct must be within 0..100");
        }
        c.faults = Faults {
            link: Impairment {
                loss_pct: self.loss_pct,
                latency: Duration::from_millis(self.latency_ms),
                seed: self.seed,
            },
            pilot_mode_switch: self.pilot_mode_switch_at.map(|t| (t, self.pilot_mode)),
            deny_arm: self.deny_arm,
            heartbeat_stop_at: self.heartbeat_stop_at,
            battery_drop: self.battery_drop_at.zip(self.battery_drop_to),
            slow_clock: self.slow_clock,
        };
        c.origin_set = !self.no_origin;
        c.params = self.params.clone();
        c.seed = self.seed;
        if !(self.estimate_wander_m >= 0.0 && self.estimate_wander_m.is_finite()) {
            bail!("--estimate-wander-m must be a distance of 0 or more");
        }
        c.estimate_wander_m = self.estimate_wander_m;
        c.udp_peer = self.udp_peer;
        Ok(c)
    }
}

pub async fn run_sim(a: SimArgs) -> anyhow::Result<ExitCode> {
    let cfg = a.to_config()?;
    let sim = sim::spawn(cfg).await.context("starting the sim")?;
    eprintln!(
        "sim: {:?} autopilot listening on {} (connect with {})",
        a.flavour,
        sim.local_addr(),
        sim.companion_address()
    );
    match a.duration {
        Some(d) => tokio::time::sleep(Duration::from_secs_f64(d)).await,
        None => {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = sim.join() => {}
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

pub async fn run_params(a: ParamsArgs) -> anyhow::Result<ExitCode> {
    let (f, apply) = match &a.action {
        ParamsAction::Check(f) => (f, false),
        ParamsAction::Apply(f) => (f, true),
    };
    let entries = params::load_file(&f.file)?;
    let mut link = LinkConfig::new(f.connect.clone());
    link.signing = signing(&f.sign_key)?;
    link.tlog = f.tlog.clone();
    let mut vc = VehicleConfig::new(link);
    vc.connect_timeout = Duration::from_secs_f64(f.timeout);
    // A parameter tool must not change the vehicle's telemetry rates.
    vc.rates = TelemetryRates::unchanged();
    let v = Vehicle::connect(vc)
        .await
        .with_context(|| format!("connecting to {}", f.connect))?;
    let client = v.params();
    if !apply {
        let mismatches = params::check(&client, &entries).await?;
        for m in &mismatches {
            println!("{m}");
        }
        println!(
            "{}: {} parameters, {} mismatched",
            f.file.display(),
            entries.len(),
            mismatches.len()
        );
        return Ok(if mismatches.is_empty() {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(1)
        });
    }
    match params::apply(&client, &entries).await {
        Ok(r) => {
            for n in &r.changed {
                println!("set {n}");
            }
            println!(
                "{}: applied; {} changed and verified, {} already right",
                f.file.display(),
                r.changed.len(),
                r.unchanged.len()
            );
            Ok(ExitCode::SUCCESS)
        }
        Err(e @ params::ParamError::Missing(_)) => {
            println!("nothing applied: {e}");
            Ok(ExitCode::from(2))
        }
        Err(params::ParamError::PartlyApplied { applied, failed }) => {
            println!("FILE APPLIED ONLY PARTLY");
            for n in &applied {
                println!("set {n}");
            }
            for (n, why) in &failed {
                println!("NOT set {n}: {why}");
            }
            Ok(ExitCode::from(3))
        }
        Err(e) => Err(e.into()),
    }
}
