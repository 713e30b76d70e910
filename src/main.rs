//! The `swarmsign` binary: parse, run, map the outcome to an exit status.

mod cli;

use std::fs::File;
use std::io::BufWriter;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;

use cli::{BenchMinsnapArgs, Cli, Command, PlanArgs};

/// Exit status for a plan that was refused (distinct from 1, bad input or an internal error).
const EXIT_REFUSED: u8 = 2;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(&cli.log));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Plan(args) => plan(&args),
        Command::BenchMinsnap(args) => bench_minsnap(&args),
    }
}

fn plan(args: &PlanArgs) -> Result<ExitCode> {
    let request = args.request()?;
    let report = swarmsign::plan::plan(&request)?;
    print!("{report}");
    if let Some(path) = &args.csv {
        let file =
            File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        report.write_csv(BufWriter::new(file), 100.0)?;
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

fn bench_minsnap(args: &BenchMinsnapArgs) -> Result<ExitCode> {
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
