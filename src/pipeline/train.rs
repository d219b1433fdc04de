//! `kanodo train`: one model trained on the windows of many recordings (see
//! `study::pooled`), written once per seed; or, with `--cross-validate`, K
//! folds of whole flights judged and nothing written. The model file also
//! stores the linear and mean baselines fitted on the same windows, so
//! `evaluate --weights MODEL.json --split all FILE` judges it zero-shot.

use crate::atomic::{check_output, OutputKind};
use crate::protocol::{seeded_path, Protocol};
use crate::results::training::{CrossValidation, SeedOutcome, TrainOutcome};
use crate::study::pooled;
use anyhow::{ensure, Result};
use std::path::{Path, PathBuf};

pub struct TrainCommandOptions {
    /// The training recordings (converted MCAPs).
    pub inputs: Vec<PathBuf>,
    /// Validation recordings; empty means each training file's tail.
    pub val: Vec<PathBuf>,
    /// One model, and one model file per seed (see `protocol::seeded_path`).
    pub protocol: Protocol,
    pub out: PathBuf,
    pub quiet: bool,
}

pub fn train_command(opts: &TrainCommandOptions) -> Result<TrainOutcome> {
    let kind = opts.protocol.one_model("train")?;
    let inputs: Vec<&Path> = opts.inputs.iter().chain(&opts.val).map(PathBuf::as_path).collect();
    for &seed in &opts.protocol.seeds {
        check_output(&seeded_path(&opts.out, seed, opts.protocol.seeds.len()), OutputKind::File, &inputs)?;
    }
    let trained = pooled::train_pooled(&opts.inputs, &opts.val, &opts.protocol, opts.quiet)?;
    // Written only once every seed has trained, so a failure leaves nothing behind.
    let mut runs = Vec::new();
    for (seed, model) in &trained.models {
        let path = seeded_path(&opts.out, *seed, opts.protocol.seeds.len());
        model.save(&path)?;
        let r = &model.report;
        runs.push(SeedOutcome {
            seed: *seed,
            path,
            epochs: r.epochs_run,
            best_val_mse: r.best_val_mse,
            seconds: r.seconds,
        });
    }
    Ok(TrainOutcome {
        model: kind,
        files: trained.files,
        runs,
        linear_val_mse: trained.baselines.linear.val_mse,
    })
}

/// `kanodo train --cross-validate K`: for each of K folds of whole flights
/// (K = the number of files: leave one flight out), trains every seed on the
/// other flights and selects and judges it on the held-out ones. Writes no
/// model: the figures are for choosing settings, which are then trained on
/// every flight.
pub fn cross_validate(opts: &TrainCommandOptions, folds: usize) -> Result<CrossValidation> {
    ensure!(
        opts.val.is_empty(),
        "--cross-validate holds out training flights itself; leave out --val-sequences"
    );
    pooled::cross_validate(&opts.inputs, &opts.protocol, folds, opts.quiet)
}
