//! `swarmsign observe`: a recorded true path as a receiver's camera-based estimator would report
//! it, for `decode`.

use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Args;

use swarmsign::dataset::config::NoiseSection;
use swarmsign::sim::observer::{observe_recorded, ObserverConfig};
use swarmsign::sim::record;

use super::plan::{parse_vec3, read};

/// `swarmsign observe`.
#[derive(Args, Debug)]
pub struct ObserveArgs {
    /// The transmitter's true path: CSV `t_us,x_m,y_m,z_m,qw,qx,qy,qz` (µs, LOCAL_NED m,
    /// attitude body FRD to NED), as a dry run writes sim_truth.csv.
    #[arg(long)]
    pub truth: PathBuf,
    /// Where the receiver is, N,E,D in the path's frame (m), e.g. `-4,0,-1.3`.
    #[arg(long, value_name = "N,E,D")]
    pub receiver: String,
    /// The point the receiver's camera faces, N,E,D (m); default: the middle of the path's
    /// extent.
    #[arg(long, value_name = "N,E,D")]
    pub facing: Option<String>,
    /// Seed of the estimator's noise and lost frames.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No estimator noise and no lost frames: the true relative pose at 30 Hz.
    #[arg(long)]
    pub noiseless: bool,
    /// Where to write the pose stream: CSV `t,x,y,z,qw,qx,qy,qz` in the camera frame (x right,
    /// y down, z forward; s on the path's clock), the input of `swarmsign decode`.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `swarmsign observe`.
pub fn run_observe(args: &ObserveArgs) -> Result<ExitCode> {
    let path = record::read_csv(&read(&args.truth)?)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.truth.display()))?;
    if path.len() < 2 {
        bail!(
            "{}: a path needs at least two samples",
            args.truth.display()
        );
    }
    let receiver = parse_vec3(&args.receiver, "receiver")?;
    let facing = match &args.facing {
        Some(text) => parse_vec3(text, "facing")?,
        None => {
            let (lo, hi) = path.iter().fold(
                (path[0].1.coords, path[0].1.coords),
                |(lo, hi), (_, p, _)| (lo.inf(&p.coords), hi.sup(&p.coords)),
            );
            (lo + hi) / 2.0
        }
    };
    if (facing - receiver).xy().norm() < 0.1 {
        bail!("the receiver stands under or over the point it faces: it cannot face it level");
    }
    let mut cfg = ObserverConfig {
        seed: args.seed,
        ..ObserverConfig::default()
    };
    if args.noiseless {
        cfg.loss_prob = 0.0;
        cfg.noise = NoiseSection::noiseless();
    }
    let poses = observe_recorded(&path, &receiver, &facing, cfg);
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut w = BufWriter::new(file);
    writeln!(w, "t,x,y,z,qw,qx,qy,qz")?;
    for s in &poses {
        let ([x, y, z], [qw, qx, qy, qz]) = (s.position_m, s.quat_wxyz);
        writeln!(
            w,
            "{:.4},{x:.4},{y:.4},{z:.4},{qw:.5},{qx:.5},{qy:.5},{qz:.5}",
            s.t_s
        )?;
    }
    w.flush()?;
    let span_s = (path[path.len() - 1].0 - path[0].0) as f64 * 1e-6;
    eprintln!(
        "{} poses over {span_s:.1} s from [{:.2}, {:.2}, {:.2}] m facing [{:.2}, {:.2}, {:.2}] m \
         -> {}",
        poses.len(),
        receiver.x,
        receiver.y,
        receiver.z,
        facing.x,
        facing.y,
        facing.z,
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
