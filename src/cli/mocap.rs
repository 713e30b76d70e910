//! `swarmsign mocap` (the mocap / vision bridge on its own) and the bridge's options, shared with
//! `fly --mocap-udp`.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;

use swarmsign::fence::GeoOrigin;
use swarmsign::mav::link::{Link, LinkAddress, LinkConfig};
use swarmsign::mocap::pose::PoseFrame;
use swarmsign::mocap::{self, MocapConfig};

use super::mav::signing;

/// How the bridge reads and reports the poses.
#[derive(Args, Debug, Clone)]
pub struct MocapArgs {
    /// The frame the poses are written in: ned (body FRD) or enu (ROS: body FLU).
    #[arg(long, value_enum, default_value = "ned")]
    pub mocap_frame: PoseFrame,
    /// Position 1-sigma reported to the EKF (m).
    #[arg(long, default_value_t = 0.005)]
    pub mocap_sigma_m: f64,
    /// Attitude 1-sigma reported to the EKF (deg).
    #[arg(long, default_value_t = 0.5)]
    pub mocap_sigma_deg: f64,
    /// Velocity 1-sigma reported to the EKF with poses that carry a velocity ("v") (m/s).
    #[arg(long, default_value_t = 0.05)]
    pub mocap_sigma_m_s: f64,
    /// The source's own latency (ms): each pose is stamped this much before it arrived. PX4
    /// stamps poses on arrival instead: set EKF2_EV_DELAY to the same (px4_mocap.params: 5).
    #[arg(long, default_value_t = 5.0)]
    pub mocap_latency_ms: f64,
    /// A step larger than this between two poses is a reset of the source (m).
    #[arg(long, default_value_t = 0.3)]
    pub mocap_jump_m: f64,
    /// A flight on the bridge aborts after this long without a pose (ms).
    #[arg(long, default_value_t = 300.0)]
    pub mocap_stale_ms: f64,
    /// The global origin a flight sets when the autopilot has none (no GNSS: PX4 then has no
    /// global position and refuses Hold, ArduPilot refuses GUIDED): LAT,LON in degrees, and
    /// optionally ,ALT in metres above sea level. Never sent when the autopilot has an origin.
    /// Default: PX4 SITL's home, 47.397742,8.545594, altitude 0
    #[arg(long, value_name = "LAT,LON[,ALT]", value_parser = parse_origin)]
    pub mocap_origin: Option<GeoOrigin>,
}

/// `LAT,LON` or `LAT,LON,ALT`, within the globe.
fn parse_origin(text: &str) -> std::result::Result<GeoOrigin, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if !(2..=3).contains(&parts.len()) {
        return Err(format!("want LAT,LON or LAT,LON,ALT, got {text:?}"));
    }
    let num = |what: &str, t: &str| {
        t.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{what} {t:?} is not a number"))
    };
    let lat_deg = num("latitude", parts[0])?;
    let lon_deg = num("longitude", parts[1])?;
    let alt_m = parts.get(2).map_or(Ok(0.0), |t| num("altitude", t))?;
    if lat_deg.abs() > 90.0 || lon_deg.abs() > 180.0 {
        return Err(format!(
            "latitude must be within +-90 and longitude +-180 degrees, got {lat_deg}, {lon_deg}"
        ));
    }
    Ok(GeoOrigin {
        lat_deg,
        lon_deg,
        alt_m,
    })
}

impl MocapArgs {
    /// The bridge's settings; an error names a bad value.
    pub fn config(&self) -> Result<MocapConfig> {
        let positive = [
            ("mocap-sigma-m", self.mocap_sigma_m),
            ("mocap-sigma-deg", self.mocap_sigma_deg),
            ("mocap-sigma-m-s", self.mocap_sigma_m_s),
            ("mocap-jump-m", self.mocap_jump_m),
            ("mocap-stale-ms", self.mocap_stale_ms),
        ];
        if let Some((name, v)) = positive.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            bail!("--{name} must be positive, got {v}");
        }
        if !(self.mocap_latency_ms.is_finite() && self.mocap_latency_ms >= 0.0) {
            bail!(
                "--mocap-latency-ms must be 0 or more, got {}",
                self.mocap_latency_ms
            );
        }
        let defaults = MocapConfig::default();
        Ok(MocapConfig {
            frame: self.mocap_frame,
            position_sigma_m: self.mocap_sigma_m,
            attitude_sigma_rad: self.mocap_sigma_deg.to_radians(),
            velocity_sigma_m_s: self.mocap_sigma_m_s,
            jump_m: self.mocap_jump_m,
            latency: Duration::from_secs_f64(self.mocap_latency_ms / 1000.0),
            stale_after: Duration::from_secs_f64(self.mocap_stale_ms / 1000.0),
            ..defaults
        })
    }
}

/// `swarmsign mocap`.
#[derive(Args, Debug)]
pub struct MocapCmdArgs {
    /// The autopilot's MAVLink link (its own port: a UDP autopilot answers one peer per port).
    #[arg(long)]
    pub connect: LinkAddress,
    /// Take poses as UDP JSON lines {"t":s,"p":[x,y,z],"q":[w,x,y,z]} on HOST:PORT.
    #[arg(long, default_value = "127.0.0.1:5005")]
    pub udp: String,
    /// Sign the link with this key file (MAVLink 2 signing).
    #[arg(long)]
    pub sign_key: Option<std::path::PathBuf>,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    /// The bridge's options.
    #[command(flatten)]
    pub mocap: MocapArgs,
}

/// Runs `swarmsign mocap`: forwards poses until Ctrl-C, printing its counters every 5 s.
pub async fn run_mocap(args: MocapCmdArgs) -> Result<ExitCode> {
    let cfg = args.mocap.config()?;
    let mut link_cfg = LinkConfig::new(args.connect.clone());
    link_cfg.signing = signing(&args.sign_key)?;
    let link = Link::open(link_cfg)
        .await
        .with_context(|| format!("opening {}", args.connect))?;
    let bridge = mocap::spawn(link, &args.udp, cfg)
        .await
        .with_context(|| format!("binding udp {}", args.udp))?;
    eprintln!(
        "mocap bridge: poses on udp {} -> ODOMETRY on {}",
        bridge.local_addr, args.connect
    );
    let until = args.duration.map(Duration::from_secs_f64);
    let started = tokio::time::Instant::now();
    let mut report = tokio::time::interval(Duration::from_secs(5));
    report.tick().await;
    loop {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => break,
            _ = report.tick() => eprintln!("{}", describe(&bridge.status.borrow())),
            _ = tokio::time::sleep(until.unwrap_or(Duration::MAX).saturating_sub(started.elapsed())), if until.is_some() => break,
        }
    }
    eprintln!("{}", describe(&bridge.status.borrow()));
    bridge.task.abort();
    Ok(ExitCode::SUCCESS)
}

/// One line of the bridge's counters.
pub fn describe(s: &mocap::BridgeStatus) -> String {
    format!(
        "mocap: {} forwarded, {} rejected, {} before the heartbeat, {} resets; autopilot clock offset {}",
        s.forwarded,
        s.rejected,
        s.waited,
        s.reset_counter,
        s.offset_ns
            .map_or("not synced".into(), |o| format!("{:.6} s", o as f64 * 1e-9))
    )
}
