//! `swarmsign camera`: the receiver's camera, without a camera: frames rendered from a pose
//! stream, and the tag pose estimator measured on rendered frames.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use swarmsign::camera::film::{film, FilmSettings, Filmed};
use swarmsign::camera::measure::{measure, MeasureConfig};
use swarmsign::camera::sequence::FrameWriter;
use swarmsign::camera::{CameraModel, Renderer, TagBitmap, TagMount};
use swarmsign::decoder::window::read_pose_file;

/// The camera and the tag, as `listen --frames` and `camera` take them.
#[derive(Args, Debug, Clone)]
pub struct CameraSetup {
    /// The receiver camera's calibration: a ROS camera_info or OpenCV YAML file. Default: an
    /// ideal 640x480 camera with a 60 deg horizontal field of view.
    #[arg(long, value_name = "YAML")]
    pub camera_info: Option<PathBuf>,
    /// The transmitter's AprilTag 36h11: the edge of its black border (m).
    #[arg(long, default_value_t = 0.2)]
    pub tag_size: f64,
    /// How far the transmitter's centre is ahead of the tag's plane (the tag is on its rear
    /// face, upright), m.
    #[arg(long, default_value_t = 0.05)]
    pub tag_offset: f64,
    /// The detector's image decimation for its quad search: 1 reads the farthest tags, larger
    /// is faster (at 640x480 and a 0.2 m tag, 1.5 finds it in 98.5 % of lone frames at 6 m, and
    /// the tracker, which searches near its last corners at full resolution, in all of them).
    #[arg(long, default_value_t = swarmsign::camera::estimate::DEFAULT_DECIMATION)]
    pub tag_decimate: f32,
}

impl CameraSetup {
    /// The calibrated camera.
    pub fn camera(&self) -> Result<CameraModel> {
        match &self.camera_info {
            Some(path) => Ok(CameraModel::from_file(path)?),
            None => Ok(CameraModel::default_receiver()),
        }
    }

    /// The tag's mount.
    pub fn mount(&self) -> Result<TagMount> {
        if !(self.tag_size > 0.0 && self.tag_size.is_finite()) {
            bail!("--tag-size must be positive, got {}", self.tag_size);
        }
        if !self.tag_offset.is_finite() {
            bail!("--tag-offset must be a number, got {}", self.tag_offset);
        }
        Ok(TagMount {
            size_m: self.tag_size,
            behind_centre_m: self.tag_offset,
        })
    }
}

/// `swarmsign camera`.
#[derive(Args, Debug)]
pub struct CameraArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: CameraCommand,
}

/// `swarmsign camera` subcommands.
#[derive(Subcommand, Debug)]
pub enum CameraCommand {
    /// Film a transmitter's pose stream: the frames a receiver's camera would take of it (its
    /// tag on its airframe, motion blur, noise, exposure drift, occlusion), written as PGM
    /// frames and frames.csv for `swarmsign listen --frames`.
    ///
    /// Example: `swarmsign observe --truth out/fly/sim_truth.csv --receiver=-4,0,-1.3
    /// --noiseless --out poses.csv && swarmsign camera render --poses poses.csv --out frames/
    /// && swarmsign listen --frames frames/`.
    Render(RenderArgs),
    /// Measure the tag pose estimator on rendered frames: detection rate and pose error by
    /// range, frames per second on one core, and its noise as the dataset's [noise] keys.
    Measure(MeasureArgs),
}

/// `swarmsign camera render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// A transmitter's poses in the receiver camera's frame (CSV t,x,y,z,qw,qx,qy,qz or JSON
    /// lines, as `observe` writes them; body FLU to camera). Repeat it for several
    /// transmitters in one view.
    #[arg(long, required = true)]
    pub poses: Vec<PathBuf>,
    /// The folder to write the frames and frames.csv to.
    #[arg(long)]
    pub out: PathBuf,
    /// The tag's id (tag36h11, 0-586): which neighbour the transmitter is. One per --poses,
    /// in the same order (default: 0, 1, 2, ...).
    #[arg(long)]
    pub tag_id: Vec<u32>,
    /// Frames per second.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Exposure time (ms): the motion blur.
    #[arg(long, default_value_t = 8.0)]
    pub exposure_ms: f64,
    /// Sensor read noise, 1 sigma, in grey levels.
    #[arg(long, default_value_t = 2.0)]
    pub noise: f64,
    /// Share of frames with part of the transmitter occluded.
    #[arg(long, default_value_t = 0.0)]
    pub occlusion_share: f64,
    /// Seed of the noise, the exposure drift and the occlusions.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The camera and tag.
    #[command(flatten)]
    pub setup: CameraSetup,
}

/// `swarmsign camera measure`.
#[derive(Args, Debug)]
pub struct MeasureArgs {
    /// Ranges (m), comma separated.
    #[arg(long, value_delimiter = ',', default_value = "2,3,4,5,6")]
    pub ranges: Vec<f64>,
    /// Frames at each range.
    #[arg(long, default_value_t = 200)]
    pub frames: usize,
    /// Largest turn of the tag from facing the camera (deg).
    #[arg(long, default_value_t = 40.0)]
    pub max_yaw: f64,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// The detector that finds the tags' corners (the pose is solved from them the same way for
    /// both): the AprilTag C library receivers use, or kornia-apriltag for comparison (only in a
    /// build with `--features kornia`).
    #[arg(long, value_enum, default_value = "apriltag")]
    pub detector: swarmsign::camera::Detector,
    /// Compress every frame to JPEG at this quality (1-100) before detection, as an MJPEG
    /// camera does, to measure what it costs (decoding counted in the frames per second).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub jpeg_quality: Option<u8>,
    /// The camera and tag.
    #[command(flatten)]
    pub setup: CameraSetup,
}

/// Runs `swarmsign camera`.
pub fn run_camera(args: &CameraArgs) -> Result<ExitCode> {
    match &args.command {
        CameraCommand::Render(a) => run_render(a),
        CameraCommand::Measure(a) => run_measure(a),
    }
}

fn bar(len: u64, what: &str) -> ProgressBar {
    ProgressBar::new(len).with_style(
        ProgressStyle::with_template(&format!(
            "{{msg}} [{{bar:40}}] {{pos}}/{{len}} {what} ({{eta}})"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    )
}

fn run_render(a: &RenderArgs) -> Result<ExitCode> {
    if !(a.fps > 0.0 && a.fps <= 1000.0) {
        bail!("--fps must be in (0, 1000], got {}", a.fps);
    }
    if !(a.exposure_ms >= 0.0 && a.exposure_ms * 1e-3 < 1.0 / a.fps) {
        bail!(
            "--exposure-ms must be at least 0 and shorter than a frame, got {}",
            a.exposure_ms
        );
    }
    if !(0.0..=1.0).contains(&a.occlusion_share) || a.noise.is_nan() || a.noise < 0.0 {
        bail!("--occlusion-share must be in [0, 1] and --noise at least 0");
    }
    let ids: Vec<u32> = if a.tag_id.is_empty() {
        (0..a.poses.len() as u32).collect()
    } else {
        a.tag_id.clone()
    };
    if ids.len() != a.poses.len() {
        bail!(
            "{} --tag-id for {} --poses: give one per transmitter, or none",
            ids.len(),
            a.poses.len()
        );
    }
    if let Some(id) = ids
        .iter()
        .find(|id| ids.iter().filter(|j| j == id).count() > 1)
    {
        bail!("tag id {id} given twice: each transmitter carries its own tag");
    }
    let mut streams = Vec::new();
    for path in &a.poses {
        let stream = read_pose_file(path)?;
        if stream.len() < 2 {
            bail!(
                "{}: a pose stream needs at least two samples",
                path.display()
            );
        }
        streams.push(stream);
    }
    let tags = ids
        .iter()
        .map(|id| TagBitmap::tag36h11(*id).map_err(anyhow::Error::msg))
        .collect::<Result<Vec<_>>>()?;
    let filmed: Vec<Filmed> = tags
        .iter()
        .zip(&streams)
        .map(|(tag, stream)| Filmed { tag, stream })
        .collect();
    let (camera, mount) = (a.setup.camera()?, a.setup.mount()?);
    let renderer = Renderer::new(camera, mount.size_m);
    let mut settings = FilmSettings {
        fps: a.fps,
        exposure_s: a.exposure_ms * 1e-3,
        occlusion_share: a.occlusion_share,
        ..FilmSettings::default()
    };
    settings.render.noise_sigma = a.noise;
    let first = streams.iter().map(|s| s[0].t_s).fold(f64::MAX, f64::min);
    let last = streams
        .iter()
        .map(|s| s[s.len() - 1].t_s)
        .fold(f64::MIN, f64::max);
    let span = last - first;
    let progress = bar((span * a.fps) as u64 + 1, "frames");
    progress.set_message("render");
    let mut out =
        FrameWriter::create(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    film(&filmed, &renderer, &mount, &settings, a.seed, |t, frame| {
        progress.inc(1);
        out.write(t, &frame)
    })
    .with_context(|| format!("writing frames to {}", a.out.display()))?;
    progress.finish_and_clear();
    let n = out.finish()?;
    let ids: Vec<String> = ids.iter().map(u32::to_string).collect();
    println!(
        "wrote {n} frames ({:.1} s at {} frames/s, tag36h11 id {}) and frames.csv to {}",
        span,
        a.fps,
        ids.join(", "),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn run_measure(a: &MeasureArgs) -> Result<ExitCode> {
    if a.ranges.is_empty() || a.ranges.iter().any(|r| !(*r > 0.3 && *r <= 100.0)) {
        bail!("--ranges must be distances in (0.3, 100] m");
    }
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let camera = a.setup.camera()?;
    let cfg = MeasureConfig {
        ranges_m: a.ranges.clone(),
        frames_per_range: a.frames,
        max_yaw_deg: a.max_yaw,
        tag_size_m: a.setup.mount()?.size_m,
        decimation: a.setup.tag_decimate,
        detector: a.detector,
        jpeg_quality: a.jpeg_quality,
        seed: a.seed,
        ..MeasureConfig::default()
    };
    let tracked = (cfg.track_s * cfg.film.fps) as usize + 1;
    let progress = bar(((a.frames + tracked) * a.ranges.len()) as u64, "frames");
    progress.set_message("measure");
    let m = measure(&camera, &cfg, || progress.inc(1)).map_err(anyhow::Error::msg)?;
    progress.finish_and_clear();
    println!(
        "tag36h11, {} m, {}x{} camera (fx {:.1}), up to {} deg off facing, {} ms exposure, {:?} detector, decimation {}, {}:\n",
        cfg.tag_size_m, camera.width, camera.height, camera.fx, cfg.max_yaw_deg, cfg.film.exposure_s * 1e3, cfg.detector, cfg.decimation,
        cfg.jpeg_quality.map_or("uncompressed frames".to_string(), |q| format!("JPEG quality {q}"))
    );
    print!("{}", m.table());
    println!(
        "\nwhole-frame detection and pose: {:.0} frames/s on one thread (rendering not counted)\n",
        m.frames_per_s
    );
    println!(
        "tracked for {} s at each range, a 0.6 m circle (searched near the last corners first):\n",
        cfg.track_s
    );
    print!("{}", m.tracking_table());
    println!();
    println!("[noise]\n{}", m.noise_toml());
    if let Some(path) = &a.json {
        std::fs::write(path, serde_json::to_string_pretty(&m)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}
