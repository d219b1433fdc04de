//! The kanodo command line: parse flags, call into `kanodo::pipeline`, print
//! errors once with their context chain, pick the exit code.

use clap::{Parser, Subcommand};
use kanodo::ingest::IngestOptions;
use kanodo::pipeline::convert::{convert, ConvertOptions};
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
