//! `swarmsign decode` (a recorded pose stream to messages) and `swarmsign eval` (the paper's
//! metrics on a dataset).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use swarmsign::decoder::{self, BackendChoice, Decoder};
use swarmsign::eval;
use swarmsign::kineme::codebook::{Codebook, CodebookMessage};
use swarmsign::receiver::ListenConfig;

/// Which inference backend to use.
#[derive(Args, Debug, Clone)]
pub struct BackendArgs {
    /// ONNX Runtime library (libonnxruntime.so) to load; default: ORT_DYLIB_PATH, then the system
    /// library path, then the built-in tract backend.
    #[arg(long)]
    pub onnxruntime: Option<PathBuf>,
    /// Use the built-in pure-Rust tract backend even if ONNX Runtime is available.
    #[arg(long, conflicts_with = "onnxruntime")]
    pub tract: bool,
}

impl BackendArgs {
    pub fn choice(&self) -> BackendChoice {
        match (&self.onnxruntime, self.tract) {
            (_, true) => BackendChoice::Tract,
            (Some(p), false) => BackendChoice::OnnxRuntime(Some(p.clone())),
            (None, false) => BackendChoice::Auto,
        }
    }
}

/// `swarmsign decode`.
#[derive(Args, Debug)]
pub struct DecodeArgs {
    /// The ONNX model (default: the shipped models/trajdecoder.onnx).
    #[arg(long, default_value = "models/trajdecoder.onnx")]
    pub model: PathBuf,
    /// Recorded pose stream: CSV `t,x,y,z,qw,qx,qy,qz` or JSON lines
    /// `{"t":..,"p":[x,y,z],"q":[w,x,y,z]}`, observer frame (x right, y down, z forward), m and s.
    #[arg(long)]
    pub input: PathBuf,
    /// Print JSON lines instead of a table.
    #[arg(long)]
    pub json: bool,
    /// The codebook naming the messages and setting what counts as a kineme (its duration, its
    /// smallest size), as `listen` reads it (default: the shipped configs/codebook.toml).
    #[arg(long)]
    pub codebook: Option<PathBuf>,
    /// Backend.
    #[command(flatten)]
    pub backend: BackendArgs,
}

/// `swarmsign eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// The ONNX model (default: the shipped models/trajdecoder.onnx).
    #[arg(long, default_value = "models/trajdecoder.onnx")]
    pub model: PathBuf,
    /// Dataset folder written by `swarmsign dataset`.
    #[arg(long)]
    pub data: PathBuf,
    /// Folder for report.md, report.json and the heatmap SVGs.
    #[arg(long, default_value = "out/eval")]
    pub out: PathBuf,
    /// Windows per kineme duration and codebook size in the duration sweep (centred complete
    /// kinemes at 4 m, T_exec 3 to 12 s); 0 skips it.
    #[arg(long, default_value_t = 30)]
    pub sweep_per_size: usize,
    /// Backend.
    #[command(flatten)]
    pub backend: BackendArgs,
}

/// Runs `swarmsign decode`: the whole stream decoded with the listener's settings for the
/// codebook (its windows, its shortest segment and smallest kineme), each kineme named as the
/// codebook reads it (the observer's camera taken as level, as `listen --replay` does).
pub fn run_decode(args: &DecodeArgs) -> Result<ExitCode> {
    let mut model = Decoder::load(&args.model, args.backend.choice())
        .with_context(|| format!("loading {}", args.model.display()))?;
    let poses = decoder::read_pose_file(&args.input)?;
    let book = Codebook::from_file_or_embedded(args.codebook.as_deref())?;
    let decoded =
        decoder::decode_stream(&mut model, &poses, &ListenConfig::new(book.clone()).decode)?;
    let meanings: Vec<Option<CodebookMessage>> = decoded
        .messages
        .iter()
        .map(|m| book.decode_message(m, None).ok())
        .collect();
    if args.json {
        for (m, meaning) in decoded.messages.iter().zip(&meanings) {
            let mut line = serde_json::to_value(m)?;
            line["meaning"] = serde_json::to_value(meaning)?;
            println!("{line}");
        }
    } else {
        print!("{}", message_table(&decoded.messages, &meanings));
        println!(
            "{} message(s) from {} windows of {} ({:?} backend)",
            decoded.messages.len(),
            decoded.windows,
            args.input.display(),
            model.backend()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The decoded kinemes for people, one a line, with what they mean.
fn message_table(messages: &[decoder::Message], meanings: &[Option<CodebookMessage>]) -> String {
    let table = decoder::messages::format_table(messages);
    let mut lines = table.lines();
    let mut out = format!("{}  message\n", lines.next().unwrap_or_default());
    for (line, meaning) in lines.zip(meanings) {
        let said = meaning
            .as_ref()
            .map_or("(no codebook message)".to_string(), |m| {
                format!("{} {} {}", m.word, m.level, m.direction.name())
            });
        out.push_str(&format!("{line}  {said}\n"));
    }
    out
}

/// Runs `swarmsign eval`.
pub fn run_eval(args: &EvalArgs) -> Result<ExitCode> {
    let mut model = Decoder::load(&args.model, args.backend.choice())
        .with_context(|| format!("loading {}", args.model.display()))?;
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} windows ({eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message("eval");
    let cfg = eval::EvalConfig {
        sweep_per_size: args.sweep_per_size,
        ..eval::EvalConfig::default()
    };
    let report = eval::run_with(&mut model, &args.data, &args.out, &bar, &cfg)?;
    bar.finish_and_clear();
    let md = args.out.join("report.md");
    print!(
        "{}",
        std::fs::read_to_string(&md).with_context(|| format!("reading {}", md.display()))?
    );
    for f in &report.failures {
        eprintln!("skipped: {f}");
    }
    println!("wrote {}", report.files.join(", "));
    Ok(if report.failures.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
