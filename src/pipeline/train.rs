//! `kanodo train`: one model trained on the windows of many recordings (see
//! `study::pooled`), written once per seed; or, with `--cross-validate`, K
//! folds of whole flights judged and, given a model file, the refit on
//! every flight that they choose (`study::folds`). The model file also
//! stores the linear and mean baselines fitted on the same windows, so
//! `evaluate --weights MODEL.json --split all FILE` judges it zero-shot.

use crate::atomic::{check_output, OutputKind};
use crate::protocol::{seeded_path, Protocol};
use crate::results::training::{ChosenOutcome, CrossValidation, SeedOutcome, TrainOutcome};
use crate::study::{folds, pooled};
use crate::train::{SelectionRule, TrainedModel};
use anyhow::{ensure, Context, Result};
use std::path::{Path, PathBuf};

pub struct TrainCommandOptions {
    /// The training recordings (converted MCAPs).
    pub inputs: Vec<PathBuf>,
    /// Validation recordings; empty means each training file's tail.
    pub val: Vec<PathBuf>,
    /// One model, and one model file per seed (see `protocol::seeded_path`).
    pub protocol: Protocol,
    /// The model file; optional only with `--cross-validate`, which then
    /// reports the folds alone.
    pub out: Option<PathBuf>,
    /// With `--cross-validate` and a model file: what the folds make of it.
    pub fold_rule: SelectionRule,
    pub quiet: bool,
}

pub fn train_command(opts: &TrainCommandOptions) -> Result<TrainOutcome> {
    ensure!(
        opts.fold_rule == SelectionRule::RefitMedianEpoch,
        "--fold-rule {}: an ensemble is made of the folds' models; give --cross-validate K",
        opts.fold_rule
    );
    let kind = opts.protocol.one_model("train")?;
    let out = opts.out.as_deref().context("train writes a model file: give --model-out")?;
    let inputs: Vec<&Path> = opts.inputs.iter().chain(&opts.val).map(PathBuf::as_path).collect();
    check_outputs(out, &opts.protocol, &inputs)?;
    let trained = pooled::train_pooled(&opts.inputs, &opts.val, &opts.protocol, opts.quiet)?;
    let runs = save_models(&trained.models, out, &opts.protocol)?
        .into_iter()
        .zip(&trained.models)
        .map(|(path, (seed, model))| {
            let r = &model.report;
            SeedOutcome {
                seed: *seed,
                path,
                epochs: r.epochs_run,
                best_val_mse: r.best_val_mse,
                seconds: r.seconds,
            }
        })
        .collect();
    Ok(TrainOutcome {
        model: kind,
        files: trained.files,
        runs,
        linear_val_mse: trained.baselines.linear.val_mse,
    })
}

/// Refuses, before anything trains, a model file that would overwrite an input.
fn check_outputs(out: &Path, protocol: &Protocol, inputs: &[&Path]) -> Result<()> {
    for &seed in &protocol.seeds {
        check_output(&seeded_path(out, seed, protocol.seeds.len()), OutputKind::File, inputs)?;
    }
    Ok(())
}

/// Writes one model file per seed, only once every seed has trained, so a
/// failure leaves nothing behind; returns their paths in seed order.
fn save_models(models: &[(u64, TrainedModel)], out: &Path, protocol: &Protocol) -> Result<Vec<PathBuf>> {
    models
        .iter()
        .map(|(seed, model)| {
            let path = seeded_path(out, *seed, protocol.seeds.len());
            model.save(&path)?;
            Ok(path)
        })
        .collect()
}

/// `kanodo train --cross-validate K`: for each of K folds of whole flights
/// (K = the number of files: leave one flight out), trains every seed on the
/// other flights and selects and judges it on the held-out ones. With a
/// model file to write, each seed's folds then make its model by
/// `fold_rule` (see `study::folds`).
pub fn cross_validate(opts: &TrainCommandOptions, folds: usize) -> Result<CrossValidation> {
    ensure!(
        opts.val.is_empty(),
        "--cross-validate holds out training flights itself; leave out --val-sequences"
    );
    let inputs: Vec<&Path> = opts.inputs.iter().map(PathBuf::as_path).collect();
    if let Some(out) = &opts.out {
        check_outputs(out, &opts.protocol, &inputs)?;
    }
    let rule = opts.out.is_some().then_some(opts.fold_rule);
    let trained = folds::cross_validate(&opts.inputs, &opts.protocol, folds, rule, opts.quiet)?;
    let mut report = trained.report;
    if let (Some(out), Some(chosen)) = (&opts.out, &trained.chosen) {
        let paths = save_models(&chosen.models, out, &opts.protocol)?;
        report.chosen = paths
            .into_iter()
            .zip(&chosen.models)
            .map(|(path, (seed, model))| ChosenOutcome {
                seed: *seed,
                path,
                rule: opts.fold_rule,
                epochs: model.report.epochs_run,
                fold_epochs: model
                    .report
                    .selection
                    .iter()
                    .flat_map(|s| s.folds.iter().map(|f| f.best_epoch))
                    .collect(),
                held_out_mse: model.report.best_val_mse,
                seconds: model.report.seconds,
            })
            .collect();
    }
    Ok(report)
}
