//! `swarmsign plan` and `swarmsign bench-minsnap`.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Args;
use nalgebra::{Point3, Vector3};

use swarmsign::fence::{self, Geofence};
use swarmsign::kineme::{KinemeSpec, Shape};
use swarmsign::plan::PlanRequest;
use swarmsign::traj::allocation::Allocation;
use swarmsign::traj::feasibility::VehicleLimits;

/// Exit status for a plan that was refused (distinct from 1, bad input or an internal error).
pub const EXIT_REFUSED: u8 = 2;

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
    /// Write the waypoints and the times the trajectory passes them (t_s, x, y, z) to this CSV:
    /// the same problem for another planner (tools/train/heldout.py flies them through one).
    #[arg(long)]
    pub waypoints: Option<PathBuf>,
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

pub fn parse_vec3(text: &str, what: &str) -> Result<Vector3<f64>> {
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

pub fn read(path: &Path) -> Result<String> {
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
            None => fence::lab(),
        };
        Ok(PlanRequest {
            spec: self.spec()?,
            limits,
            fence,
            allocation: self.allocation,
        })
    }
}

/// Runs `swarmsign plan`.
pub fn run_plan(args: &PlanArgs) -> Result<ExitCode> {
    let request = args.request()?;
    let report = swarmsign::plan::plan(&request)?;
    print!("{report}");
    if let Some(path) = &args.csv {
        let file =
            File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        report.write_csv(BufWriter::new(file), 100.0)?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.waypoints {
        let file =
            File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        report.write_waypoints_csv(BufWriter::new(file))?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.svg {
        std::fs::write(path, report.svg(&request.limits))
            .with_context(|| format!("cannot write {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(if report.accepted() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_REFUSED)
    })
}

/// Runs `swarmsign bench-minsnap`.
pub fn run_bench_minsnap(args: &BenchMinsnapArgs) -> Result<ExitCode> {
    let timings = swarmsign::bench::time_minsnap(args.repeats);
    let doc = serde_json::json!({
        "generator": format!("swarmsign {}", env!("CARGO_PKG_VERSION")),
        "cases": timings,
    });
    std::fs::write(&args.out, serde_json::to_string_pretty(&doc)?)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    for t in &timings {
        println!(
            "{:<11} {:>8.2} us  snap cost {:.6e}",
            t.case.shape,
            t.rust_solve_s * 1e6,
            t.rust_snap_cost
        );
    }
    Ok(ExitCode::SUCCESS)
}
