//! Command-line interface: clap structs, converted once into library inputs.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use nalgebra::{Point3, Vector3};

use swarmsign::fence::{self, Geofence};
use swarmsign::kineme::{KinemeSpec, Shape};
use swarmsign::plan::PlanRequest;
use swarmsign::traj::allocation::Allocation;
use swarmsign::traj::feasibility::VehicleLimits;

/// The lab fence, embedded so that `plan` works from any directory.
const LAB_FENCE_TOML: &str = include_str!("../configs/fences/lab.toml");

/// swarmsign: drones that talk by flying. Plans kineme trajectories (and, in later releases,
/// flies and decodes them).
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
    Plan(Box<PlanArgs>),
    /// Time the exact min-snap solve per shape and write the cases as JSON (used by
    /// tools/bench/minsnap_compare.py, which solves the same cases with the Python package).
    BenchMinsnap(BenchMinsnapArgs),
}

/// `swarmsign plan`.
#[derive(Args, Debug)]
pub struct PlanArgs {
    /// Kineme spec as TOML (shape, size_m, normal, angle_rad, duration_s, centre_m; LOCAL_NED).
    /// Flags below override nothing when this is given.
    #[arg(long, conflicts_with_all = ["shape", "size", "normal", "duration", "angle_deg", "centre"])]
    pub spec: Option<PathBuf>,
    /// Shape: square, circle, triangle, spiral, star, heart, lemniscate, lissajous, rose.
    #[arg(long)]
    pub shape: Option<String>,
    /// Size [m]: the largest distance between two points of the path.
    #[arg(long, allow_hyphen_values = true)]
    pub size: Option<f64>,
    /// Plane normal as x,y,z in LOCAL_NED (need not be unit), e.g. 0,1,0 for a plane facing east.
    #[arg(long, allow_hyphen_values = true)]
    pub normal: Option<String>,
    /// Duration T_exec [s].
    #[arg(long, allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// In-plane rotation [deg].
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub angle_deg: f64,
    /// Centre as north,east,down [m] relative to home (default: the lab box's centre, 1.25 m up).
    #[arg(long, default_value = "0,0,-1.25", allow_hyphen_values = true)]
    pub centre: String,
    /// Vehicle limits TOML (default: the embedded configs/vehicles/default.toml).
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Geofence TOML (default: the embedded configs/fences/lab.toml, 4 x 4 x 2.5 m).
    #[arg(long)]
    pub fence: Option<PathBuf>,
    /// Time allocation over the segments.
    #[arg(long, value_enum, default_value_t = Allocation::Proportional)]
    pub allocation: Allocation,
    /// Write t, pos, vel, acc, jerk, thrust, body rate at 100 Hz to this CSV.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Write an SVG (3-D view and time plots) to this file.
    #[arg(long)]
    pub svg: Option<PathBuf>,
}

/// `swarmsign bench-minsnap`.
#[derive(Args, Debug)]
pub struct BenchMinsnapArgs {
    /// Output JSON file.
    #[arg(long)]
    pub out: PathBuf,
    /// Timed batches per shape (the median is reported).
    #[arg(long, default_value_t = 20)]
    pub repeats: usize,
}

fn parse_vec3(text: &str, what: &str) -> Result<Vector3<f64>> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        bail!("--{what} needs three comma-separated numbers like 0,1,0, got '{text}'");
    }
    let mut v = Vector3::zeros();
    for (i, p) in parts.iter().enumerate() {
        v[i] = p
            .parse::<f64>()
            .with_context(|| format!("--{what}: '{p}' is not a number"))?;
    }
    Ok(v)
}

fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

impl PlanArgs {
    /// The spec from the TOML file or from the flags.
    fn spec(&self) -> Result<KinemeSpec> {
        if let Some(path) = &self.spec {
            let spec: KinemeSpec = toml::from_str(&read(path)?)
                .map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message()))?;
            return spec
                .validated()
                .with_context(|| format!("{}", path.display()));
        }
        let missing = |flag: &str| anyhow::anyhow!("missing --{flag} (or give --spec FILE)");
        let shape: Shape = self
            .shape
            .as_deref()
            .ok_or_else(|| missing("shape"))?
            .parse()?;
        let size = self.size.ok_or_else(|| missing("size"))?;
        let normal = parse_vec3(
            self.normal.as_deref().ok_or_else(|| missing("normal"))?,
            "normal",
        )?;
        let duration = self.duration.ok_or_else(|| missing("duration"))?;
        let centre = Point3::from(parse_vec3(&self.centre, "centre")?);
        Ok(KinemeSpec::new(
            shape,
            size,
            normal,
            self.angle_deg.to_radians(),
            duration,
            centre,
        )?)
    }

    /// Converts the flags into a plan request.
    pub fn request(&self) -> Result<PlanRequest> {
        let limits = match &self.vehicle {
            Some(p) => VehicleLimits::load(p)?,
            None => VehicleLimits::default_quad(),
        };
        let fence: Geofence = match &self.fence {
            Some(p) => fence::load(p)?,
            None => Geofence::from_toml_str(LAB_FENCE_TOML).context("embedded lab fence")?,
        };
        Ok(PlanRequest {
            spec: self.spec()?,
            limits,
            fence,
            allocation: self.allocation,
        })
    }
}
