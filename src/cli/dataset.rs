//! `swarmsign dataset` (generate) and `swarmsign dataset inspect`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};

use swarmsign::dataset::{self, DatasetConfig};

/// `swarmsign dataset`: generate a dataset from a config, or inspect one.
#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct DatasetArgs {
    /// Inspect an existing dataset instead of generating one.
    #[command(subcommand)]
    pub action: Option<DatasetAction>,
    /// Dataset config (TOML), e.g. configs/dataset/train.toml.
    #[arg(long, required = true)]
    pub config: Option<PathBuf>,
    /// Output folder (shards and manifest.json).
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Generate only share K of N (0-based: K in 0..N): shard files j with j % N == K. The shares
    /// of N machines concatenate to the same bytes as one whole run.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// Worker threads (default: every core). Never changes the bytes written.
    #[arg(long)]
    pub threads: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Dataset subcommands.
#[derive(Subcommand, Debug)]
pub enum DatasetAction {
    /// Class and size histograms, rejection rates, completeness and SNR, and an SVG of samples.
    Inspect {
        /// The dataset folder.
        dir: PathBuf,
        /// Where to write the SVG (default: DIR/inspect.svg).
        #[arg(long)]
        svg: Option<PathBuf>,
    },
}

fn parse_shard(text: &str) -> Result<(usize, usize)> {
    let Some((k, n)) = text.split_once('/') else {
        bail!("--shard needs K/N, e.g. 0/4, got '{text}'");
    };
    let k = k
        .trim()
        .parse()
        .with_context(|| format!("--shard {text}: K is not a number"))?;
    let n = n
        .trim()
        .parse()
        .with_context(|| format!("--shard {text}: N is not a number"))?;
    Ok((k, n))
}

/// Runs `swarmsign dataset`.
pub fn run_dataset(args: &DatasetArgs) -> Result<ExitCode> {
    if let Some(DatasetAction::Inspect { dir, svg }) = &args.action {
        let report = dataset::inspect(dir)?;
        print!("{report}");
        let svg = svg.clone().unwrap_or_else(|| dir.join("inspect.svg"));
        report.write_svg(&svg)?;
        println!("wrote {}", svg.display());
        return Ok(ExitCode::SUCCESS);
    }
    let (Some(config), Some(out)) = (&args.config, &args.out) else {
        unreachable!("clap requires --config and --out without a subcommand")
    };
    let cfg = DatasetConfig::load(config)?;
    let shard = args.shard.as_deref().map(parse_shard).transpose()?;
    if let Some(threads) = args.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global()
            .context("cannot set the thread count")?;
    }
    let summary = dataset::generate(&cfg, out, shard, !args.quiet)?;
    println!(
        "wrote {} samples in {} shard file(s) to {} in {:.1} s ({:.0} samples/s)",
        summary.samples,
        summary.shards.len(),
        out.display(),
        summary.elapsed_s,
        summary.samples_per_s()
    );
    Ok(ExitCode::SUCCESS)
}
