//! `swarmsign check` and `swarmsign fly`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;
use nalgebra::Point3;
use tokio::sync::watch;

use swarmsign::fence::{self, Geofence};
use swarmsign::flight::route::plan_route;
use swarmsign::flight::script::FlightScript;
use swarmsign::flight::{self as flight_lib, FlyOptions, Outcome};
use swarmsign::mav::link::{LinkAddress, LinkConfig};
use swarmsign::mav::vehicle::{Vehicle, VehicleConfig};
use swarmsign::mav::Flavour;
use swarmsign::sim::record::TruthRecorder;
use swarmsign::sim::{self, SimConfig};
use swarmsign::traj::feasibility::VehicleLimits;

use super::mav::signing;
use super::plan::EXIT_REFUSED;

/// `swarmsign check`.
#[derive(Args, Debug)]
pub struct CheckArgs {
    /// The flight script (TOML; see configs/scripts/).
    pub script: PathBuf,
    /// Start point in LOCAL_NED, north,east,down (m): where the vehicle sits before takeoff, or
    /// its hover point for start = "hover".
    #[arg(long, default_value = "0,0,0", allow_hyphen_values = true)]
    pub start: String,
    /// Plan each kineme at the size this autopilot's response flies at the size asked for, as
    /// `fly` and `send` do (default: at the size asked for).
    #[arg(long)]
    pub autopilot: Option<Flavour>,
}

/// `swarmsign fly`.
#[derive(Args, Debug)]
pub struct FlyArgs {
    /// The flight script (TOML; see configs/scripts/).
    pub script: PathBuf,
    /// Where and how to fly it.
    #[command(flatten)]
    pub link: FlightLinkArgs,
}

/// The autopilot to fly with, and where the flight log goes (`fly` and `send`).
#[derive(Args, Debug)]
pub struct FlightLinkArgs {
    /// Autopilot link: udpin:HOST:PORT, udpout:HOST:PORT, tcpout:HOST:PORT, serial:DEVICE:BAUD
    /// (or --dry-run).
    #[arg(long, conflicts_with = "dry_run")]
    pub connect: Option<LinkAddress>,
    /// Fly against the simulated autopilot, started in-process on loopback. The flight and the
    /// simulated vehicle step on one simulated clock, as fast as the CPU allows, as `demo` does
    /// (with --realtime, or --mocap-udp whose poses come from outside, on the wall clock).
    #[arg(long)]
    pub dry_run: bool,
    /// With --dry-run: fly at the pace of the wall clock, as a real vehicle would.
    #[arg(long, requires = "dry_run")]
    pub realtime: bool,
    /// With --dry-run: a vehicle that flies exactly what its controller commands. By default the
    /// simulated vehicle strays from its setpoints as PX4 and ArduPilot did in SITL (as `demo`'s
    /// do); this checks what a receiver makes of the kinemes themselves.
    #[arg(long, requires = "dry_run")]
    pub ideal_vehicle: bool,
    /// Firmware of the simulated autopilot (with --dry-run).
    #[arg(long, default_value = "px4")]
    pub flavour: Flavour,
    /// Sign the link with this key file (MAVLink 2 signing).
    #[arg(long)]
    pub sign_key: Option<PathBuf>,
    /// Folder for the flight log: flight.tlog, flight.csv (planned vs actual), flight.svg,
    /// flight.txt, segments.csv (when each segment was flown); a dry run adds sim_truth.csv
    /// (the simulated vehicle's true path, 50 Hz).
    #[arg(long, default_value = "out/flight")]
    pub log_dir: PathBuf,
    /// Seconds the autopilot's takeoff may take.
    #[arg(long, default_value_t = 30.0)]
    pub takeoff_timeout: f64,
    /// Run the mocap / vision bridge on the flight's link, taking poses as UDP JSON lines on
    /// HOST:PORT: the flight is refused without poses and aborts when they stop. The
    /// autopilot's settings for it (firmware_params/*_mocap.*) are checked too; a dry run's
    /// simulated autopilot starts with them.
    #[arg(long, value_name = "HOST:PORT")]
    pub mocap_udp: Option<String>,
    /// The bridge's options.
    #[command(flatten)]
    pub mocap: super::mocap::MocapArgs,
    /// Plan each kineme at the size the script asks for. By default a kineme is planned at the
    /// size that the autopilot's response (its vehicle model with the shipped parameters of
    /// firmware_params/) flies at the size asked for, so that receivers read the size meant;
    /// `check --autopilot` shows the sizes.
    #[arg(long)]
    pub size_as_planned: bool,
}

impl FlightLinkArgs {
    /// Whether the flight runs in lockstep: a dry run, not asked for the wall clock, and fed by
    /// nothing outside the process.
    pub fn lockstep(&self) -> bool {
        self.dry_run && !self.realtime && self.mocap_udp.is_none()
    }
}

/// Script, limits and fence, with the script's paths resolved against its folder.
fn load(script_path: &Path) -> Result<(FlightScript, VehicleLimits, Geofence)> {
    let script = FlightScript::load(script_path)?;
    let (limits, fence) = limits_and_fence(&script)?;
    Ok((script, limits, fence))
}

/// Limits and fence a script names, or the embedded defaults.
pub(super) fn limits_and_fence(script: &FlightScript) -> Result<(VehicleLimits, Geofence)> {
    let limits = match &script.flight.vehicle {
        Some(p) => VehicleLimits::load(&script.resolve(p))?,
        None => VehicleLimits::default_quad(),
    };
    let fence = match &script.flight.fence {
        Some(p) => fence::load(&script.resolve(p))?,
        None => fence::lab(),
    };
    Ok((limits, fence))
}

/// Runs `swarmsign check`.
pub fn run_check(args: &CheckArgs) -> Result<ExitCode> {
    let (script, limits, fence) = load(&args.script)?;
    let start = Point3::from(super::plan::parse_vec3(&args.start, "start")?);
    Ok(print_check(&script, start, &limits, &fence, args.autopilot))
}

/// Plans the script from `start`, prints the route and the verdict; the exit status.
pub(super) fn print_check(
    script: &FlightScript,
    start: Point3<f64>,
    limits: &VehicleLimits,
    fence: &Geofence,
    sized_for: Option<Flavour>,
) -> ExitCode {
    let response = sized_for.map(swarmsign::flight::sizing::response_of);
    let route = plan_route(script, start, limits, fence, response.as_ref());
    print!("{route}");
    if route.ok() {
        println!(
            "verdict  FLYABLE: every segment is feasible and inside the fence (margin {:.2} m)",
            fence.margin_m()
        );
        ExitCode::SUCCESS
    } else {
        let (seg, reasons) = route.first_failure().expect("not ok means a failure");
        println!(
            "verdict  REFUSED at step {}: {}",
            seg.step,
            reasons.join("; ")
        );
        ExitCode::from(EXIT_REFUSED)
    }
}

/// Runs `swarmsign fly`.
pub async fn run_fly(args: FlyArgs) -> Result<ExitCode> {
    let (script, limits, fence) = load(&args.script)?;
    fly_script(&script, &limits, &fence, &args.link).await
}

/// Flies a loaded script on the link `args` names (or a simulated autopilot), writes the log.
/// The vehicle flies on the bridge's poses until it is disarmed, landing or hovering under a
/// pilot: the bridge stays up until then (at most [`BRIDGE_AFTER_FLIGHT`]), or Ctrl-C.
/// The bridge is the caller's: it runs for as long as this waits.
async fn keep_bridge_until_disarmed(vehicle: &Vehicle) {
    if vehicle.state().borrow().armed != Some(true) {
        return;
    }
    println!(
        "mocap bridge: kept up until the vehicle is disarmed (it flies on the poses); Ctrl-C \
         stops it"
    );
    tokio::select! {
        done = flight_lib::until_disarmed(vehicle, BRIDGE_AFTER_FLIGHT) => {
            if !done {
                eprintln!("mocap bridge: still armed after {BRIDGE_AFTER_FLIGHT:?}; stopping the bridge");
            }
        }
        _ = tokio::signal::ctrl_c() => eprintln!("mocap bridge: stopped by Ctrl-C, the vehicle still armed"),
    }
}

/// Writes each segment as it is flown to `path`: its script step, what it was and when it
/// started and ended on the flight.tlog's clock (Unix seconds), so that a log can be cut into
/// kinemes (`tools/sitl/readback.py` decodes them from the true path).
fn segment_journal(
    path: &Path,
) -> Result<tokio::sync::mpsc::UnboundedSender<flight_lib::SegmentFlown>> {
    let mut file =
        File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    writeln!(file, "index,step,segment,start_unix_s,end_unix_s")?;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<flight_lib::SegmentFlown>();
    tokio::spawn(async move {
        while let Some(seg) = rx.recv().await {
            let end = swarmsign::mav::tlog::now_us() as f64 * 1e-6;
            let start = end - (seg.ended - seg.started).as_secs_f64();
            let kind = seg.kind.to_string();
            let _ = writeln!(
                file,
                "{},{},{kind},{start:.3},{end:.3}",
                seg.index, seg.step
            );
        }
    });
    Ok(tx)
}

/// How long a bridge stays up after a flight for a vehicle that is still armed.
const BRIDGE_AFTER_FLIGHT: Duration = Duration::from_secs(15 * 60);

pub(super) async fn fly_script(
    script: &FlightScript,
    limits: &VehicleLimits,
    fence: &Geofence,
    args: &FlightLinkArgs,
) -> Result<ExitCode> {
    std::fs::create_dir_all(&args.log_dir)
        .with_context(|| format!("cannot create {}", args.log_dir.display()))?;
    let (wall, simulated) = (std::time::Instant::now(), tokio::time::Instant::now());
    // The sim (dry run) lives as long as this function.
    let (sim, address) = match (&args.connect, args.dry_run) {
        (_, true) => {
            let mut cfg = SimConfig::new(args.flavour);
            cfg.ideal_vehicle = args.ideal_vehicle;
            // As if the firmware files had been applied (firmware_params/), as on a vehicle
            // set up for swarmsign; with the bridge the sim fuses its poses.
            let mut entries = flight_lib::firmware_params(args.flavour);
            if args.mocap_udp.is_some() {
                entries.extend(flight_lib::mocap_params(args.flavour));
            }
            cfg.params = entries.into_iter().map(|e| (e.name, e.value)).collect();
            let sim = sim::spawn(cfg)
                .await
                .context("starting the simulated autopilot")?;
            let address = sim.companion_address();
            println!(
                "dry run: simulated {:?} autopilot on {}",
                args.flavour,
                sim.local_addr()
            );
            (Some(sim), address)
        }
        (Some(a), false) => (None, a.clone()),
        (None, false) => bail!(
            "no autopilot to fly with: give --connect ADDR (e.g. udpin:0.0.0.0:14540), or \
             --dry-run for the simulated one"
        ),
    };
    let mut link = LinkConfig::new(address.clone());
    link.signing = signing(&args.sign_key)?;
    link.tlog = Some(args.log_dir.join("flight.tlog"));
    let vehicle = Arc::new(
        Vehicle::connect(VehicleConfig::new(link))
            .await
            .with_context(|| format!("connecting to the autopilot on {address}"))?,
    );
    let mocap = match &args.mocap_udp {
        Some(bind) => {
            let cfg = args.mocap.config()?;
            let stale_after = cfg.stale_after;
            let bridge = swarmsign::mocap::spawn(vehicle.link().clone(), bind, cfg)
                .await
                .with_context(|| format!("--mocap-udp {bind}"))?;
            println!("mocap bridge: poses on udp {}", bridge.local_addr);
            Some((bridge, stale_after))
        }
        None => None,
    };
    let (interrupt_tx, interrupt) = watch::channel(false);
    tokio::spawn(async move {
        if tokio::signal::ctrl_c().await.is_ok() {
            let _ = interrupt_tx.send(true);
        }
    });
    // flight.txt is written as the flight goes (a companion killed mid-flight leaves what it
    // checked and why), the summary appended at the end.
    let txt = args.log_dir.join("flight.txt");
    let mut journal =
        File::create(&txt).with_context(|| format!("cannot create {}", txt.display()))?;
    // What the flight checks before arming is printed as it happens, not after the flight.
    let (preflight, mut preflight_rx) = tokio::sync::mpsc::unbounded_channel::<String>();
    let mut preflight_journal = journal.try_clone()?;
    tokio::spawn(async move {
        while let Some(line) = preflight_rx.recv().await {
            println!("preflight: {line}");
            let _ = writeln!(preflight_journal, "preflight: {line}");
        }
    });
    let progress = segment_journal(&args.log_dir.join("segments.csv"))?;
    let opts = FlyOptions {
        interrupt,
        takeoff_timeout: Duration::from_secs_f64(args.takeoff_timeout),
        progress: Some(progress),
        preflight: Some(preflight),
        csv_log: Some(args.log_dir.join("flight.csv")),
        size_for_autopilot: !args.size_as_planned,
        mocap: mocap
            .as_ref()
            .map(|(b, stale_after)| flight_lib::MocapWatch {
                status: b.status.clone(),
                stale_after: *stale_after,
                origin: args
                    .mocap
                    .mocap_origin
                    .unwrap_or(flight_lib::origin::DEFAULT_ORIGIN),
            }),
    };
    let truth = sim.as_ref().map(|s| TruthRecorder::start(s.truth()));
    let flown = flight_lib::fly(vehicle.clone(), script, limits, fence, opts).await;
    if mocap.is_some() {
        keep_bridge_until_disarmed(&vehicle).await;
    }
    let summary = match flown {
        Ok(s) => s,
        Err(e) if e.is_refusal() => {
            eprintln!("refused: {e}");
            writeln!(journal, "refused: {e}")?;
            return Ok(ExitCode::from(EXIT_REFUSED));
        }
        Err(e) => {
            writeln!(journal, "error: {e}")?;
            return Err(e.into());
        }
    };
    // A dry run keeps the simulated vehicle's true path too, on the tlog's clock.
    if let Some(rec) = truth {
        let path = args.log_dir.join("sim_truth.csv");
        let file =
            File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
        sim::record::write_csv(&rec.finish().await, BufWriter::new(file))?;
    }
    if let Some((bridge, _)) = &mocap {
        println!("{}", super::mocap::describe(&bridge.status.borrow()));
        bridge.task.abort();
    }
    print!("{}", summary.route);
    print!("{summary}");
    let svg = args.log_dir.join("flight.svg");
    std::fs::write(&svg, summary.log.svg(&script.flight.name))?;
    // The summary as printed, parameters changed and restored included, beside the tlog.
    write!(journal, "{}{summary}", summary.route)
        .with_context(|| format!("cannot write {}", txt.display()))?;
    println!(
        "  log          {} (flight.tlog, .csv, .svg, .txt, segments.csv; a dry run's sim_truth.csv)",
        args.log_dir.display()
    );
    if args.lockstep() {
        println!(
            "  lockstep     {:.0} s of flight simulated in {:.1} s (--realtime flies at the wall \
             clock's pace)",
            simulated.elapsed().as_secs_f64(),
            wall.elapsed().as_secs_f64()
        );
    }
    Ok(match summary.outcome {
        Outcome::Completed => ExitCode::SUCCESS,
        _ => ExitCode::from(EXIT_REFUSED),
    })
}
