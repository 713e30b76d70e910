//! `swarmsign listen` (neighbour poses in, messages out) and `swarmsign demo` (two or more
//! simulated drones on loopback).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Args;
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

use swarmsign::decoder::Decoder;
use swarmsign::demo::{self, DemoConfig, Live};
use swarmsign::kineme::codebook::{Codebook, DirectionFrame};
use swarmsign::mav::link::{Link, LinkAddress, LinkConfig};
use swarmsign::mav::vehicle::{Vehicle, VehicleConfig};
use swarmsign::mav::Flavour;
use swarmsign::receiver::attitude::{CameraAttitude, CameraMount};
use swarmsign::receiver::ego::EgoMotion;
use swarmsign::receiver::recording::Recorder;
use swarmsign::receiver::sources::{self, EstimatorId, Source};
use swarmsign::receiver::{listen, ListenConfig, Sinks};
use swarmsign::sim::camera_observer::CameraSettings;

use super::camera::CameraSetup;
use super::decode::BackendArgs;

/// `swarmsign listen`.
#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["mavlink", "udp", "replay", "frames", "camera"])))]
#[command(group(clap::ArgGroup::new("pixels").multiple(false).args(["frames", "camera"])))]
pub struct ListenArgs {
    /// Take ODOMETRY (MAV_FRAME_BODY_FRD of this drone) from the pose estimator on this MAVLink
    /// link, e.g. udpin:0.0.0.0:14560.
    #[arg(long)]
    pub mavlink: Option<LinkAddress>,
    /// The pose estimator's MAVLink system:component ids.
    #[arg(long, default_value = "1:197")]
    pub estimator: String,
    /// Take JSON lines {"t":..,"p":[x,y,z],"q":[w,x,y,z]} (camera frame: x right, y down,
    /// z forward; m, s) from UDP datagrams on HOST:PORT.
    #[arg(long)]
    pub udp: Option<String>,
    /// Replay a file: CSV t,x,y,z,qw,qx,qy,qz, JSON lines, or a .tlog with ODOMETRY.
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Read camera frames instead: a folder of PGM frames and frames.csv (`file,t_s`), as
    /// `swarmsign camera render` writes; the transmitters' AprilTags 36h11 are found in each and
    /// their poses solved (--camera-info, --tag-size, --tag-id). Each tag id is a neighbour,
    /// with its own window and messages (a report's "neighbour").
    #[arg(long, value_name = "DIR")]
    pub frames: Option<PathBuf>,
    /// Read a live camera instead (V4L2: a USB camera, a Raspberry Pi or Jetson CSI camera
    /// through its V4L2 driver), e.g. /dev/video0, as --frames reads a folder: grey or YUYV
    /// frames at the calibration's image size (--camera-info; without one 640x480), each
    /// stamped by the driver on the monotonic clock. A camera that gives another size or only
    /// MJPEG is refused with what it offers.
    #[arg(long, value_name = "DEVICE")]
    pub camera: Option<PathBuf>,
    /// With --frames or --camera: a transmitter's tag id, repeatable (default: every tag seen).
    #[arg(long, requires = "pixels", value_name = "ID")]
    pub tag_id: Vec<u32>,
    /// With --frames or --camera: the camera and the tag.
    #[command(flatten)]
    pub camera_setup: CameraSetup,
    /// With --replay or --frames: deliver the poses at the file's own pace.
    #[arg(long)]
    pub realtime: bool,
    /// The ONNX model.
    #[arg(long, default_value = "models/trajdecoder.onnx")]
    pub model: PathBuf,
    /// The codebook naming the messages (default: the shipped configs/codebook.toml).
    #[arg(long)]
    pub codebook: Option<PathBuf>,
    /// This drone's own autopilot (e.g. udpin:0.0.0.0:14541): its attitude turns decoded
    /// normals into world directions, for a codebook with direction_frame = "world".
    #[arg(long, conflicts_with = "attitude")]
    pub vehicle: Option<LinkAddress>,
    /// With --vehicle: what of this drone's own motion is taken out of the poses before they
    /// are decoded. A hovering drone tilts a degree or two and strays centimetres, and its
    /// camera with it (at 4 m a degree moves the transmitter 7 cm); "full" turns each pose into
    /// NED with the drone's attitude at its capture, takes the drone's displacement off, and
    /// gives it in a level camera frame at a held heading (it follows a turn of 10 deg or a
    /// move of 1 m); "attitude" leaves the displacement in (a position estimate that wanders
    /// more than the drone); "off" decodes the camera's view as it is.
    #[arg(
        long,
        default_value = "full",
        value_name = "full|attitude|off",
        requires = "vehicle"
    )]
    pub ego_motion: EgoMotion,
    /// With --vehicle: how long after its capture a pose reaches the listener (s), to look up
    /// the drone's attitude at the capture.
    #[arg(long, default_value_t = 0.05, requires = "vehicle")]
    pub pose_latency: f64,
    /// This drone's fixed attitude instead, roll,pitch,yaw (deg, FRD to NED; yaw from north).
    #[arg(long, allow_hyphen_values = true, value_name = "R,P,Y")]
    pub attitude: Option<String>,
    /// How the camera sits on the body: roll,pitch,yaw (deg) of its optical axis from body x;
    /// pitch positive tilts it up, yaw positive turns it right. Default: level, looking forward.
    #[arg(
        long,
        allow_hyphen_values = true,
        value_name = "R,P,Y",
        default_value = "0,0,0"
    )]
    pub camera_mount: String,
    /// Also send each message as a JSON line to this UDP HOST:PORT.
    #[arg(long)]
    pub out_udp: Option<SocketAddr>,
    /// Also send each message to the autopilot or GCS on this MAVLink link, as a STATUSTEXT and
    /// a NAMED_VALUE_INT "kineme" (class*100 + level*10 + direction).
    #[arg(long)]
    pub notify: Option<LinkAddress>,
    /// Do not print the messages on stdout.
    #[arg(long)]
    pub quiet: bool,
    /// Record what the receiver saw and decoded as an MCAP file, for Foxglove or another
    /// robotics viewer: every pose given to the decoder (/neighbours/<id>/pose), every message
    /// (/messages), and with --frames or --camera every frame (/camera/image, mono8) with the tags found
    /// in it outlined (/camera/tags). Frames make it large: about 12 MB a second of 30 frames/s
    /// video (see --mcap-every).
    #[arg(long, value_name = "FILE")]
    pub mcap: Option<PathBuf>,
    /// With --mcap and --frames or --camera: record one frame in N (its poses are all recorded).
    #[arg(long, value_name = "N", default_value_t = 1, requires = "mcap",
          value_parser = clap::value_parser!(u32).range(1..))]
    pub mcap_every: u32,
    /// Seconds between two decoded windows.
    #[arg(long, default_value_t = swarmsign::receiver::LIVE_STRIDE_S)]
    pub stride: f64,
    /// Hold each kineme's first complete sighting for this many seconds of stream, for a surer
    /// one (a later window that saw more of it, or a likelier class); 0 reports it at once.
    #[arg(long, default_value_t = 0.0, value_name = "S")]
    pub hold: f64,
    /// Live poses that arrive later than this many seconds are skipped as stale.
    #[arg(long, default_value_t = 1.0)]
    pub max_delay: f64,
    /// Backend.
    #[command(flatten)]
    pub backend: BackendArgs,
}

fn parse_ids(s: &str) -> Result<EstimatorId> {
    let (a, b) = s
        .split_once(':')
        .with_context(|| format!("--estimator {s:?}: expected SYSTEM:COMPONENT, e.g. 1:197"))?;
    Ok(EstimatorId {
        system_id: a
            .trim()
            .parse()
            .with_context(|| format!("--estimator system id {a:?}"))?,
        component_id: b
            .trim()
            .parse()
            .with_context(|| format!("--estimator component id {b:?}"))?,
    })
}

fn ctrl_c() -> watch::Receiver<bool> {
    let (tx, rx) = watch::channel(false);
    tokio::spawn(async move {
        if tokio::signal::ctrl_c().await.is_ok() {
            let _ = tx.send(true);
        }
    });
    rx
}

/// The camera attitude `--vehicle` or `--attitude` give, and the vehicle link to keep open; a
/// world-frame codebook needs one of them.
async fn camera_attitude(
    args: &ListenArgs,
    codebook: &Codebook,
) -> Result<(Option<CameraAttitude>, Option<Vehicle>)> {
    let v = super::plan::parse_vec3(&args.camera_mount, "camera-mount")?;
    let mount = CameraMount {
        rpy_deg: [v.x, v.y, v.z],
    };
    match (&args.vehicle, &args.attitude) {
        (Some(a), _) => {
            let vehicle = Vehicle::connect(VehicleConfig::new(LinkConfig::new(a.clone())))
                .await
                .with_context(|| format!("--vehicle {a}"))?;
            let camera = CameraAttitude::Vehicle {
                state: vehicle.state(),
                mount,
            };
            Ok((Some(camera), Some(vehicle)))
        }
        (None, Some(text)) => {
            let v = super::plan::parse_vec3(text, "attitude")?;
            Ok((Some(CameraAttitude::fixed([v.x, v.y, v.z], mount)), None))
        }
        (None, None) if codebook.direction_frame == DirectionFrame::World => bail!(
            "this codebook's directions are in the world frame: give this drone's autopilot \
             (--vehicle ADDR) or its attitude (--attitude R,P,Y) to turn what the camera sees \
             into north, east and up"
        ),
        (None, None) => Ok((None, None)),
    }
}

/// Runs `swarmsign listen`.
pub async fn run_listen(args: ListenArgs) -> Result<ExitCode> {
    if args.stride.is_nan() || args.stride <= 0.0 {
        bail!("--stride must be positive, got {}", args.stride);
    }
    let estimator = parse_ids(&args.estimator)?;
    let codebook = Codebook::from_file_or_embedded(args.codebook.as_deref())?;
    let decoder = Decoder::load(&args.model, args.backend.choice())
        .with_context(|| format!("loading {}", args.model.display()))?;
    let source = match (&args.mavlink, &args.udp, &args.replay) {
        (Some(a), _, _) => Source::Mavlink {
            address: a.clone(),
            estimator,
        },
        (_, Some(b), _) => Source::Udp { bind: b.clone() },
        (_, _, Some(p)) => Source::Replay {
            path: p.clone(),
            estimator,
            realtime: args.realtime,
        },
        _ => {
            let keep_frames = if args.mcap.is_some() {
                args.mcap_every
            } else {
                0
            };
            let (camera, mount) = (args.camera_setup.camera()?, args.camera_setup.mount()?);
            let (tag_ids, decimation) = (args.tag_id.clone(), args.camera_setup.tag_decimate);
            match (&args.frames, &args.camera) {
                (Some(dir), _) => Source::Frames {
                    dir: dir.clone(),
                    camera,
                    mount,
                    tag_ids,
                    decimation,
                    realtime: args.realtime,
                    keep_frames,
                },
                (None, Some(device)) => Source::Camera {
                    device: device.clone(),
                    camera,
                    mount,
                    tag_ids,
                    decimation,
                    keep_frames,
                },
                (None, None) => unreachable!("clap requires one source"),
            }
        }
    };
    if args.realtime && args.replay.is_none() && args.frames.is_none() {
        bail!(
            "--realtime paces a --replay file or --frames folder; live sources have their own pace"
        );
    }
    let epoch = Instant::now();
    let (tx, rx) = mpsc::channel(4096);
    let running = sources::start(&source, tx, epoch).await?;
    if let Some(a) = running.local_addr {
        eprintln!("listening for poses on udp {a}");
    }
    let mut sinks = Sinks {
        stdout: !args.quiet,
        started: Some(epoch),
        ..Sinks::default()
    };
    if let Some(peer) = args.out_udp {
        sinks.udp = Some(Sinks::udp_to(peer).await.context("--out-udp socket")?);
    }
    if let Some(path) = &args.mcap {
        sinks.recording = std::sync::Mutex::new(Some(Recorder::create(path)?));
    }
    if let Some(a) = &args.notify {
        sinks.mavlink = Some(
            Link::open(LinkConfig::new(a.clone()))
                .await
                .with_context(|| format!("--notify {a}"))?,
        );
    }
    let (camera, _own_vehicle) = camera_attitude(&args, &codebook).await?;
    let mut cfg = ListenConfig::new(codebook);
    cfg.decode.window.stride_s = args.stride;
    if !(0.0..=10.0).contains(&args.hold) {
        bail!("--hold must be 0 to 10 s, got {}", args.hold);
    }
    cfg.decode.messages.hold_s = args.hold;
    cfg.max_delay_s = args.max_delay;
    cfg.camera = camera;
    cfg.ego_motion = args.ego_motion;
    if !(0.0..=1.0).contains(&args.pose_latency) {
        bail!("--pose-latency must be 0 to 1 s, got {}", args.pose_latency);
    }
    cfg.pose_latency_s = args.pose_latency;
    let summary = listen(decoder, rx, &sinks, &cfg, ctrl_c()).await?;
    running.task.abort();
    let ids: Vec<String> = summary.neighbours.iter().map(u32::to_string).collect();
    eprintln!(
        "{} message(s) from {} windows in {} batches, {} neighbour{} ({}); input: {}",
        summary.reports.len(),
        summary.windows,
        summary.batches,
        ids.len(),
        if ids.len() == 1 { "" } else { "s" },
        ids.join(", "),
        summary.input
    );
    Ok(ExitCode::SUCCESS)
}

/// `swarmsign demo`.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Messages the transmitter flies (drawn from the codebook by --seed).
    #[arg(long, default_value_t = 6)]
    pub messages: usize,
    /// Receivers, evenly from 2 to 6 m away (one: 4 m), at bearings 0, +20, -20, +10, -10°
    /// (with --world: all around the transmitter, each facing it).
    #[arg(long, default_value_t = 1)]
    pub receivers: usize,
    /// Receiver ranges in metres, comma separated (instead of --receivers).
    #[arg(long, conflicts_with = "receivers", value_delimiter = ',')]
    pub ranges: Vec<f64>,
    /// Seed of the messages and of the observation noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Seconds of hover at each kineme's entry point, before it is flown.
    #[arg(long, default_value_t = 4.0)]
    pub hover: f64,
    /// Seconds of hover after each kineme, before the transit to the next.
    #[arg(long, default_value_t = swarmsign::flight::message::AFTER_HOVER_S)]
    pub after_hover: f64,
    /// The ONNX model.
    #[arg(long, default_value = "models/trajdecoder.onnx")]
    pub model: PathBuf,
    /// The codebook the transmitter flies and the receivers read (default: the shipped
    /// configs/codebook.toml); e.g. a copy with a shorter duration_s, to measure a faster one.
    #[arg(long)]
    pub codebook: Option<PathBuf>,
    /// Firmware of the simulated autopilots.
    #[arg(long, default_value = "px4")]
    pub flavour: Flavour,
    /// Write the full result (every kineme, every reading, latencies) as JSON here.
    #[arg(long, default_value = "out/demo/summary.json")]
    pub summary: PathBuf,
    /// Also record each receiver's observed poses to DIR/rx<i>.jsonl (replay them with
    /// `swarmsign listen --replay`; times match the summary's kineme times), and with --camera
    /// its frames to DIR/rx<i>_frames/ (`swarmsign listen --frames`; 307 kB a frame, about
    /// 9 MB/s of flight per receiver).
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// Read the transmitter from pixels: each receiver's camera frames are rendered from the
    /// true poses (its AprilTag on the airframe, motion blur, sensor noise, exposure drift) and
    /// its tag tracked in them (--camera-info, --tag-size, --tag-decimate), instead of the
    /// estimator noise model. Slower: a 50-message, 3-receiver run renders 70,000 frames.
    #[arg(long)]
    pub camera: bool,
    /// With --camera: the receivers' camera and the transmitter's tag.
    #[command(flatten)]
    pub camera_setup: CameraSetup,
    /// Fly at the pace of the wall clock, as real vehicles would (a 50-message run takes about
    /// 12 min). Default: lockstep on a simulated clock, as fast as the CPU allows, with the same
    /// readings on every run of a seed; inference then takes no simulated time.
    #[arg(long)]
    pub realtime: bool,
    /// Name directions in the world frame (north, south, east, west, up, down) instead of each
    /// receiver's own: the receivers stand all around the transmitter, each yawed to face it,
    /// and every one must read the same direction, using its own drone's attitude.
    #[arg(long)]
    pub world: bool,
    /// Vehicles that fly exactly what their controller commands. By default the simulated
    /// vehicles stray from their setpoints as PX4 and ArduPilot did in SITL, and lag as they
    /// did; this shows what the decoder makes of ideal kinemes instead.
    #[arg(long)]
    pub ideal_vehicle: bool,
    /// What of each receiver's own motion its listener takes out, from its drone's telemetry
    /// (as `listen --vehicle --ego-motion`): full, attitude or off.
    #[arg(long, default_value = "full", value_name = "full|attitude|off")]
    pub ego_motion: EgoMotion,
    /// Backend.
    #[command(flatten)]
    pub backend: BackendArgs,
}

/// Runs `swarmsign demo`. Exit status 0 when every message was decoded exactly by every
/// receiver, 2 when some were not, 1 on errors.
pub async fn run_demo(args: DemoArgs) -> Result<ExitCode> {
    if args.messages == 0 {
        bail!("--messages must be at least 1");
    }
    let ranges = if args.ranges.is_empty() {
        if args.receivers == 0 {
            bail!("--receivers must be at least 1");
        }
        DemoConfig::spread_ranges(args.receivers)
    } else {
        args.ranges.clone()
    };
    if let Some(r) = ranges.iter().find(|r| !(1.0..=30.0).contains(*r)) {
        bail!("receiver range {r} m is outside 1..30 m");
    }
    let mut cfg = DemoConfig::new(args.model.clone());
    cfg.messages = args.messages;
    cfg.ranges_m = ranges;
    cfg.seed = args.seed;
    for (name, s) in [("--hover", args.hover), ("--after-hover", args.after_hover)] {
        if !(0.0..=30.0).contains(&s) {
            bail!("{name} must be 0 to 30 s, got {s}");
        }
    }
    cfg.hover_s = args.hover;
    cfg.after_hover_s = args.after_hover;
    cfg.flavour = args.flavour;
    cfg.ideal_vehicle = args.ideal_vehicle;
    cfg.ego_motion = args.ego_motion;
    cfg.backend = args.backend.choice();
    cfg.codebook = Codebook::from_file_or_embedded(args.codebook.as_deref())?;
    if args.world {
        cfg.codebook.direction_frame = DirectionFrame::World;
    }
    if let Some(dir) = &args.record {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    cfg.record = args.record.clone();
    if args.camera {
        cfg.camera = Some(CameraSettings {
            camera: args.camera_setup.camera()?,
            mount: args.camera_setup.mount()?,
            decimation: args.camera_setup.tag_decimate,
            ..CameraSettings::default()
        });
    }
    println!(
        "demo: {} message(s), kinemes of {} s, {} directions, receivers at {} m{}; model {}; {}",
        cfg.messages,
        cfg.codebook.duration_s,
        cfg.codebook.direction_frame.name(),
        cfg.ranges_m
            .iter()
            .map(|r| format!("{r:.1}"))
            .collect::<Vec<_>>()
            .join(", "),
        match &cfg.camera {
            Some(c) => format!(
                " reading a {} m tag from {}x{} frames (--camera)",
                c.mount.size_m, c.camera.width, c.camera.height
            ),
            None => String::new(),
        },
        cfg.model.display(),
        if cfg.ideal_vehicle {
            format!("ideal {:?} vehicles (--ideal-vehicle)", cfg.flavour)
        } else {
            format!(
                "{:?} vehicles lag and stray as the firmware did in SITL (--ideal-vehicle: not)",
                cfg.flavour
            )
        }
    );
    let (wall, simulated) = (std::time::Instant::now(), Instant::now());
    let result = demo::run(&cfg, ctrl_c(), |ev| match ev {
        Live::Sent(k, m) => println!(
            "sent     #{:<3} {} L{} {}",
            k + 1,
            m.word,
            m.level,
            m.direction.name()
        ),
        Live::Decoded {
            receiver,
            report,
            at_s,
        } => println!(
            "decoded  rx{receiver} {} (kineme {:.1}-{:.1} s, at {at_s:.1} s)",
            report.summary(),
            report.message.start_s,
            report.message.end_s
        ),
    })
    .await?;
    print!("{}", demo::format_summary(&result));
    let (wall_s, sim_s) = (
        wall.elapsed().as_secs_f64(),
        simulated.elapsed().as_secs_f64(),
    );
    if args.realtime {
        println!("real time: {wall_s:.0} s");
    } else {
        println!(
            "lockstep: {sim_s:.0} s of flight simulated in {wall_s:.0} s ({:.1}x real time)",
            sim_s / wall_s.max(1e-3)
        );
    }
    if let Some(dir) = args.summary.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(&args.summary, serde_json::to_string_pretty(&result)?)
        .with_context(|| format!("writing {}", args.summary.display()))?;
    println!("wrote {}", args.summary.display());
    Ok(if result.meets_targets() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}
