//! `swarmsign send`: one codebook message flown as a one-shot flight.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Result};
use clap::Args;
use nalgebra::Point3;

use swarmsign::flight::message::PREAMBLE_HOVER_S;
use swarmsign::flight::script::FlightScript;
use swarmsign::kineme::codebook::{Codebook, Direction, DirectionFrame};

use super::flight::{fly_script, limits_and_fence, print_check, FlightLinkArgs};

/// Take-off height of a dry run, whose simulated vehicle starts on the ground, and the hover
/// height `--check` assumes without --takeoff (m).
const DRY_RUN_TAKEOFF_M: f64 = 1.3;

/// `swarmsign send`.
#[derive(Args, Debug)]
pub struct SendArgs {
    /// Command word (the codebook's [words]: stop, orbit, goto, search, alert, ok, follow,
    /// regroup, land).
    pub word: String,
    /// Size level, 0 = smallest (the codebook's [size] levels_m).
    pub level: usize,
    /// Direction in the receiver's camera: right, left, up, down, toward (at the receiver) or
    /// away; with a world-frame codebook north, south, east, west, up or down.
    pub direction: Direction,
    /// Where the receiver is, north,east,down (m) from where this vehicle is when `send` starts
    /// (its hover point; with --takeoff, its take-off spot); a world-frame codebook's message
    /// may leave the receiver out (a broadcast)
    #[arg(long, allow_hyphen_values = true, value_name = "N,E,D",
          conflicts_with_all = ["receiver_bearing", "receiver_range"])]
    pub receiver: Option<String>,
    /// The receiver's compass bearing from the kineme's centre (deg, clockwise from north),
    /// with --receiver-range; it is taken at the kineme's height.
    #[arg(long, requires = "receiver_range", allow_hyphen_values = true)]
    pub receiver_bearing: Option<f64>,
    /// The receiver's distance from the kineme's centre (m), with --receiver-bearing.
    #[arg(long, requires = "receiver_bearing")]
    pub receiver_range: Option<f64>,
    /// Take off to this height (m) first, and land afterwards. Without it the vehicle must be
    /// hovering (a pilot put it there) and holds afterwards; a dry run takes off to 1.3 m.
    #[arg(long)]
    pub takeoff: Option<f64>,
    /// Kineme duration (s); default: the codebook's.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Hover at the kineme's entry point before it (s): the preamble receivers expect.
    #[arg(long, default_value_t = PREAMBLE_HOVER_S)]
    pub hover: f64,
    /// Codebook (default: the shipped configs/codebook.toml).
    #[arg(long)]
    pub codebook: Option<PathBuf>,
    /// Geofence file (default: the embedded lab box).
    #[arg(long)]
    pub fence: Option<PathBuf>,
    /// Vehicle limits file (default: the embedded quadrotor).
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// What to do when the autopilot's parameters differ from the firmware file
    /// (firmware_params/): refuse, warn or skip. Default: refuse (a dry run's simulated
    /// autopilot starts with the file applied).
    #[arg(long, value_parser = ["refuse", "warn", "skip"])]
    pub params: Option<String>,
    /// Plan the flight and print the message's expansion; fly nothing.
    #[arg(long)]
    pub check: bool,
    /// With --check: where the vehicle is, LOCAL_NED north,east,down (m). Default: on the
    /// ground at 0,0,0 with --takeoff, else hovering 1.3 m above it.
    #[arg(
        long,
        allow_hyphen_values = true,
        value_name = "N,E,D",
        requires = "check"
    )]
    pub start: Option<String>,
    /// Where and how to fly it.
    #[command(flatten)]
    pub link: FlightLinkArgs,
}

/// A TOML string literal.
fn quoted(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

/// The one-shot flight script of `args`, taking off to `takeoff` when given.
fn one_shot_script(args: &SendArgs, book: &Codebook, takeoff: Option<f64>) -> Result<String> {
    let (start, end) = match takeoff {
        Some(_) => ("takeoff", "land"),
        None => ("hover", "hold"),
    };
    let params = args.params.as_deref().unwrap_or("refuse");
    let mut s = format!(
        "[flight]\nname = {}\nframe = \"start\"\nstart = \"{start}\"\nend = \"{end}\"\nparams = \"{params}\"\n",
        quoted(&format!(
            "send {} {} {}",
            args.word,
            args.level,
            args.direction.name()
        ))
    );
    for (key, path) in [("fence", &args.fence), ("vehicle", &args.vehicle)] {
        if let Some(p) = path {
            s += &format!("{key} = {}\n", quoted(&p.display().to_string()));
        }
    }
    if let Some(alt) = takeoff {
        s += &format!("\n[[step]]\ntype = \"takeoff\"\nalt_m = {alt}\n");
    }
    s += &format!(
        "\n[[step]]\ntype = \"message\"\nword = {}\nlevel = {}\ndirection = \"{}\"\nhover_s = {}\n",
        quoted(&args.word),
        args.level,
        args.direction.name(),
        args.hover
    );
    match (&args.receiver, args.receiver_bearing, args.receiver_range) {
        (Some(p), None, None) => {
            let v = super::plan::parse_vec3(p, "receiver")?;
            s += &format!("receiver_m = [{}, {}, {}]\n", v.x, v.y, v.z);
        }
        (None, Some(b), Some(r)) => {
            s += &format!("receiver_bearing_deg = {b}\nreceiver_range_m = {r}\n");
        }
        (None, None, None) if book.direction_frame == DirectionFrame::World => {}
        _ => bail!(
            "give the receiver as --receiver N,E,D, or --receiver-bearing with --receiver-range \
             (this codebook's directions are the receiver's own)"
        ),
    }
    if let Some(d) = args.duration {
        s += &format!("duration_s = {d}\n");
    }
    Ok(s)
}

/// Runs `swarmsign send`.
pub async fn run_send(args: SendArgs) -> Result<ExitCode> {
    let takeoff = match (args.takeoff, args.link.dry_run) {
        (None, true) => {
            println!(
                "dry run: the simulated vehicle starts on the ground, so it takes off to \
                 {DRY_RUN_TAKEOFF_M} m first and lands afterwards"
            );
            Some(DRY_RUN_TAKEOFF_M)
        }
        (t, _) => t,
    };
    let book = Codebook::from_file_or_embedded(args.codebook.as_deref())?;
    let text = one_shot_script(&args, &book, takeoff)?;
    let script = FlightScript::with_codebook(&text, "send", PathBuf::from("."), book)?;
    let (limits, fence) = limits_and_fence(&script)?;
    if args.check {
        let start = match (&args.start, takeoff) {
            (Some(p), _) => Point3::from(super::plan::parse_vec3(p, "start")?),
            (None, Some(_)) => Point3::origin(),
            (None, None) => Point3::new(0.0, 0.0, -DRY_RUN_TAKEOFF_M),
        };
        // sized as the dry run's simulated autopilot would be flown; a real one is known only
        // once connected
        let sized_for =
            (args.link.dry_run && !args.link.size_as_planned).then_some(args.link.flavour);
        return Ok(print_check(&script, start, &limits, &fence, sized_for));
    }
    fly_script(&script, &limits, &fence, &args.link).await
}
