//! The kanodo command line: parse flags, call into `kanodo::pipeline`, print
//! errors once with their context chain, pick the exit code.

use clap::{Parser, Subcommand};
use kanodo::ingest::IngestOptions;
use anyhow::Context as _;
use kanodo::bench::{run_bench, BenchOptions};
use kanodo::dataset::{Alignment, DatasetOptions};
use kanodo::pipeline::convert::{convert, ConvertOptions};
use kanodo::pipeline::demo::{run_demo, DemoOptions};
use kanodo::pipeline::evaluate::{evaluate, stored_summary, EvaluateOptions, MODEL_NAMES};
use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "kanodo", version, about = "EuRoC to MCAP, MLP and KAN inertial odometry, results back in the MCAP")]
struct Cli {
    /// No progress bars.
    #[arg(long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Convert a EuRoC MAV recording (official ASL zip or extracted folder) into an indexed MCAP.
    Convert {
        /// The recording: `V1_01_easy.zip` or a folder holding `mav0/`.
        input: PathBuf,
        /// The MCAP file to write (replaced atomically when complete).
        output: PathBuf,
        /// Ground truth to use instead of (or where missing) state_groundtruth_estimate0: a TUM file or a EuRoC CSV.
        #[arg(long, value_name = "FILE")]
        groundtruth: Option<PathBuf>,
        /// Skip rows holding NaN or infinite values (counted in the final line) instead of failing.
        #[arg(long)]
        skip_bad_rows: bool,
    },
    /// Print what an MCAP file holds: channels, schemas, counts, time range, metadata, attachments.
    Info { file: PathBuf },
    /// Train (or load) models on a converted recording, predict dp, measure drift beside the
    /// baselines, and write everything back into the MCAP.
    Evaluate(EvaluateArgs),
    /// Print the evaluation summary stored in an MCAP (the study's Table 2 layout).
    Summary {
        file: PathBuf,
        /// Machine-readable JSON instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// The whole pipeline on the bundled real V1_01_easy: convert, evaluate mlp and kan, summary.
    Demo {
        /// Folder for the unpacked recording, the MCAP and the models.
        #[arg(long, default_value = "demo-out")]
        out: PathBuf,
        #[arg(long, value_enum, default_value_t = ProtocolArg::Sound)]
        protocol: ProtocolArg,
        /// Cap on training epochs (the study's protocol allows 2000 with early stopping).
        #[arg(long)]
        max_epochs: Option<usize>,
    },
    /// Seconds per training epoch of each model at the study's size, beside PyTorch/pykan when available.
    Bench {
        /// Print JSON: {"models": [...], "reference": [...]}.
        #[arg(long)]
        json: bool,
        /// Timed epochs per configuration (median reported).
        #[arg(long, default_value_t = 5)]
        epochs: usize,
    },
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ModelArg {
    Mlp,
    Kan,
    All,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ProtocolArg {
    /// Ground truth matched within half its period; unmatched IMU samples dropped.
    Sound,
    /// The study's unbounded nearest match (reproduces its window counts).
    Paper,
}

impl From<ProtocolArg> for Alignment {
    fn from(p: ProtocolArg) -> Self {
        match p {
            ProtocolArg::Sound => Alignment::Sound,
            ProtocolArg::Paper => Alignment::Paper,
        }
    }
}

#[derive(clap::Args)]
struct EvaluateArgs {
    /// A file written by `kanodo convert`; updated in place unless --out is given.
    file: PathBuf,
    #[arg(long, value_enum, default_value_t = ModelArg::All)]
    model: ModelArg,
    /// Apply a saved model instead of training (zero-shot).
    #[arg(long, value_name = "FILE")]
    weights: Option<PathBuf>,
    /// Also save the trained model as JSON here.
    #[arg(long, value_name = "FILE")]
    save_model: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = ProtocolArg::Sound)]
    protocol: ProtocolArg,
    /// Samples per window (W).
    #[arg(long, default_value_t = 10)]
    window: usize,
    /// Sampling rate after decimation: 25, 50, 100 or 200 Hz.
    #[arg(long, default_value_t = 200)]
    rate: u32,
    /// Default 64 (the study does not say).
    #[arg(long)]
    batch_size: Option<usize>,
    /// Default 2000, with early stopping after 80 epochs without improvement.
    #[arg(long)]
    max_epochs: Option<usize>,
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Write the annotated file here instead of updating FILE.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
}

impl EvaluateArgs {
    fn options(self, quiet: bool) -> EvaluateOptions {
        let models = match self.model {
            ModelArg::Mlp => vec!["mlp".to_string()],
            ModelArg::Kan => vec!["kan".to_string()],
            ModelArg::All => MODEL_NAMES.iter().map(|m| m.to_string()).collect(),
        };
        EvaluateOptions {
            input: self.file,
            output: self.out,
            models,
            weights: self.weights,
            save_model: self.save_model,
            dataset: DatasetOptions {
                alignment: self.protocol.into(),
                window: self.window,
                stride: 1,
                rate_hz: self.rate,
                features: kanodo::dataset::FeatureSet::Raw,
            },
            batch_size: self.batch_size,
            max_epochs: self.max_epochs,
            seed: self.seed,
            quiet,
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    kanodo::interrupt::install_handler();
    match cli.command {
        Command::Convert { input, output, groundtruth, skip_bad_rows } => {
            let opts = ConvertOptions {
                input,
                output,
                ingest: IngestOptions { ground_truth: groundtruth, skip_bad_rows },
                quiet: cli.quiet,
            };
            emit(&convert(&opts)?.line)?;
        }
        Command::Info { file } => emit(&kanodo::log::info(&file)?.to_string())?,
        Command::Evaluate(args) => emit(&evaluate(&args.options(cli.quiet))?.table())?,
        Command::Summary { file, json } => {
            let summary = stored_summary(&file)?
                .with_context(|| format!("{} holds no summary yet: run kanodo evaluate on it", file.display()))?;
            if json {
                emit(&serde_json::to_string_pretty(&summary)?)?;
            } else {
                emit(&summary.table())?;
            }
        }
        Command::Demo { out, protocol, max_epochs } => {
            let opts = DemoOptions { out, alignment: protocol.into(), max_epochs, quiet: cli.quiet };
            emit(&run_demo(&opts)?)?;
        }
        Command::Bench { json, epochs } => {
            let report = run_bench(&BenchOptions { epochs, ..BenchOptions::default() })?;
            if json {
                emit(&serde_json::to_string_pretty(&report)?)?;
            } else {
                emit(&report.to_string())?;
            }
        }
    }
    Ok(())
}

/// Prints `text` with one trailing newline; a closed stdout is an error the
/// caller maps to a quiet exit (println! would panic instead).
fn emit(text: &str) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_all(text.trim_end_matches('\n').as_bytes())?;
    out.write_all(b"\n")?;
    out.flush()
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            // A closed pipe (`kanodo info x | head`) is the reader's choice, not a failure.
            if err.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) {
                return ExitCode::SUCCESS;
            }
            eprintln!("kanodo: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
