//! Command-line interface: clap structs per concern, converted once into library inputs. The
//! binary's `main` only parses, calls [`run`], and maps the result to an exit status.

pub mod camera;
pub mod dataset;
pub mod decode;
pub mod flight;
pub mod mav;
pub mod mocap;
pub mod observe;
pub mod plan;
pub mod receive;
pub mod send;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// swarmsign: drones that talk by flying. Plans and flies kinemes (small planar gestures that
/// carry a message) from a companion computer next to a PX4 or ArduPilot autopilot.
#[derive(Parser, Debug)]
#[command(name = "swarmsign", version, about, long_about = None)]
pub struct Cli {
    /// Log verbosity (error, warn, info, debug, trace); RUST_LOG overrides it.
    #[arg(long, global = true, default_value = "warn")]
    pub log: String,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Plan one kineme: exact minimum snap, feasibility and geofence gate, CSV and SVG.
    ///
    /// Exit status: 0 accepted, 2 refused (the reasons are printed), 1 bad input.
    Plan(Box<plan::PlanArgs>),
    /// Check a flight script offline: every segment solved, feasibility- and fence-checked.
    ///
    /// Exit status: 0 flyable, 2 refused (the failing step and why), 1 bad input.
    Check(flight::CheckArgs),
    /// Fly a flight script in PX4 OFFBOARD / ArduPilot GUIDED (or against the simulated
    /// autopilot with --dry-run).
    ///
    /// Exit status: 0 flown to the end, 2 refused before arming (the plan, the estimate, the
    /// parameters, or the autopilot denying a command, with its reason) or aborted in flight,
    /// 1 bad input or an error (no link, no answer).
    Fly(Box<flight::FlyArgs>),
    /// Fly one codebook message for a receiver at a known place, as a one-shot flight: transit,
    /// hover, kineme, hover (`--check` prints the plan and flies nothing).
    ///
    /// Example: `swarmsign send orbit 2 right --receiver -4,0,0 --connect udpin:0.0.0.0:14540`
    /// (a receiver 4 m south of the hovering vehicle, at its height). Exit status, as `fly`'s:
    /// 0 flown, 2 refused or aborted, 1 bad input or an error.
    Send(Box<send::SendArgs>),
    /// Generate a training or test dataset (seeded, config-driven), or inspect one.
    Dataset(Box<dataset::DatasetArgs>),
    /// Decode a recorded pose stream (CSV or JSON lines) into messages with the ONNX model.
    Decode(Box<decode::DecodeArgs>),
    /// Evaluate a model on a dataset: the paper's metrics, PCA baseline, heatmaps, offsets.
    Eval(Box<decode::EvalArgs>),
    /// Observe a recorded true path (a dry run's sim_truth.csv, a SITL's ground truth) from a
    /// receiver's camera, with the estimator noise the decoder was trained on: a pose stream for
    /// `decode`.
    ///
    /// Example: `swarmsign observe --truth out/flight/sim_truth.csv --receiver -4,0,-1.3 --out
    /// poses.csv && swarmsign decode --input poses.csv`.
    Observe(Box<observe::ObserveArgs>),
    /// The receiver's camera without a camera: film a pose stream into frames (for `listen
    /// --frames`), or measure the tag pose estimator on rendered frames.
    Camera(Box<camera::CameraArgs>),
    /// Listen for a neighbour's poses (MAVLink ODOMETRY, UDP JSON lines or a replay file) and
    /// print the messages it flies, decoded live by the ONNX model.
    Listen(Box<receive::ListenArgs>),
    /// Two (or more) simulated drones on loopback: one flies codebook messages with the real
    /// `fly` path, the others observe it through the camera model and decode it with `listen`.
    ///
    /// Exit status: 0 every message flown and every receiver read >= 99 % of them exactly with at
    /// most 1 spurious reading per 50 messages (issue 13's target), 2 otherwise, 1 on errors.
    Demo(Box<receive::DemoArgs>),
    /// Forward mocap or VIO poses (UDP JSON lines) to the autopilot as ODOMETRY, with
    /// TIMESYNC-corrected timestamps, so that its EKF flies on them (firmware_params/*_mocap.*
    /// say how to configure each firmware). `fly --mocap-udp` runs the same bridge.
    Mocap(Box<mocap::MocapCmdArgs>),
    /// Run a simulated PX4 or ArduPilot autopilot speaking MAVLink.
    Sim(Box<mav::SimArgs>),
    /// Check or apply an autopilot parameter file.
    Params(mav::ParamsArgs),
    /// Time the exact min-snap solve per shape and write the cases as JSON (used by
    /// tools/bench/minsnap_compare.py, which solves the same cases with the Python package).
    BenchMinsnap(plan::BenchMinsnapArgs),
}

impl Cli {
    /// The runtime the command runs on. `demo` and the dry runs of `fly` and `send` (unless
    /// `--realtime`) run in lockstep: one thread and a paused clock that jumps to the next timer
    /// whenever every task waits, so the vehicles, the observers, the flight code and the
    /// decoders all step on one simulated clock (as PX4 SITL does with its simulator) and a
    /// seed gives the same readings on every run, as fast as the CPU allows. Everything else
    /// runs on the wall clock, multi-threaded.
    pub fn runtime(&self) -> tokio::runtime::Builder {
        let lockstep = match &self.command {
            Command::Demo(a) => !a.realtime,
            Command::Fly(a) => a.link.lockstep(),
            Command::Send(a) => a.link.lockstep(),
            _ => false,
        };
        let mut b = if lockstep {
            let mut b = tokio::runtime::Builder::new_current_thread();
            b.start_paused(true);
            b
        } else {
            tokio::runtime::Builder::new_multi_thread()
        };
        b.enable_all();
        b
    }
}

/// Runs a parsed command line.
pub async fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Plan(a) => plan::run_plan(&a),
        Command::Check(a) => flight::run_check(&a),
        Command::Fly(a) => flight::run_fly(*a).await,
        Command::Send(a) => send::run_send(*a).await,
        Command::Dataset(a) => dataset::run_dataset(&a),
        Command::Decode(a) => decode::run_decode(&a),
        Command::Eval(a) => decode::run_eval(&a),
        Command::Observe(a) => observe::run_observe(&a),
        Command::Camera(a) => camera::run_camera(&a),
        Command::Listen(a) => receive::run_listen(*a).await,
        Command::Demo(a) => receive::run_demo(*a).await,
        Command::Mocap(a) => mocap::run_mocap(*a).await,
        Command::Sim(a) => mav::run_sim(*a).await,
        Command::Params(a) => mav::run_params(a).await,
        Command::BenchMinsnap(a) => plan::run_bench_minsnap(&a),
    }
}
