//! `kanodo demo`: the whole pipeline on the real V1_01_easy bundled under
//! `fixtures/`, so a fresh clone shows what kanodo does with no download.

use super::convert::{convert, ConvertOptions};
use super::evaluate::{evaluate, EvalSplit, EvaluateOptions};
use super::odometry::{odometry, OdometryCommand};
use crate::fixtures;
use crate::fusion::FilterInit;
use crate::ingest::IngestOptions;
use crate::protocol::Protocol;
use crate::results::study_comparison;
use crate::study::models::ModelSource;
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// The study's sequence, and the one bundled for the demo.
pub const DEMO_SEQUENCE: &str = "V1_01_easy";

pub struct DemoOptions {
    pub out: PathBuf,
    /// What evaluate trains and tests (the study's, by default).
    pub protocol: Protocol,
    pub quiet: bool,
}

/// Runs convert, odometry with the embedded model, evaluate (every model)
/// and summary; returns what to print.
pub fn run_demo(opts: &DemoOptions) -> Result<String> {
    let started = Instant::now();
    crate::atomic::check_output(&opts.out, crate::atomic::OutputKind::Folder, &[])?;
    std::fs::create_dir_all(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    let sequence = fixtures::materialize(DEMO_SEQUENCE, &opts.out)?;
    let mcap = opts.out.join(format!("{DEMO_SEQUENCE}.mcap"));
    let converted = convert(&ConvertOptions {
        input: sequence.clone(),
        output: mcap.clone(),
        // The bundled recording's ground truth exists only as TUM (fixtures/euroc/PROVENANCE.md).
        ingest: IngestOptions {
            ground_truth: Some(sequence.join("groundtruth.tum")),
            skip_bad_rows: false,
            calibration: None,
        },
        selection: crate::ingest::Selection::default(),
        quiet: opts.quiet,
    })?;
    // First what kanodo delivers: the embedded model's odometry from the IMU
    // alone (it never saw V1_01_easy), the truth only judging it.
    let odometry = odometry(&OdometryCommand {
        input: mcap.clone(),
        output: None,
        weights: None,
        init: FilterInit::Auto,
        given: None,
        imu_noise: None,
        gyro: None,
        hold_gyro_bias: crate::fusion::run::DEFAULT_HELD_GYRO_BIAS,
        topics: Default::default(),
    })?;
    let summary = evaluate(&EvaluateOptions {
        input: mcap.clone(),
        output: None,
        protocol: opts.protocol.clone(),
        source: ModelSource::Train,
        model_out: None,
        split: EvalSplit::Test,
        fuse: None,
        topics: Default::default(),
        // The file was just converted: it holds no earlier results.
        replace: false,
        quiet: opts.quiet,
    })?;
    let mut text = String::new();
    // Writing into a String cannot fail.
    let _ = writeln!(text, "{}\n", converted.line);
    let _ = writeln!(text, "{}", odometry.table());
    let _ = writeln!(
        text,
        "The study's setting: MLP and KAN trained on V1_01_easy's first 80%, predicting each 50 ms window's dp from raw IMU.\n"
    );
    let _ = writeln!(text, "{}", summary.table());
    let _ = writeln!(text, "{}", study_comparison(&summary));
    let _ = writeln!(
        text,
        "demo finished in {:.1} s; open {} in Foxglove (import viewers/foxglove-layout.json) or Rerun (viewers/rerun_view.py)",
        started.elapsed().as_secs_f64(),
        mcap.display()
    );
    Ok(text)
}
