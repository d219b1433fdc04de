//! `kanodo prune`: a trained KAN pruned to its most important inputs and
//! retrained briefly (see `study::prune`), written as a new model file.

use crate::results::training::PruneOutcome;
use crate::study::prune::{prune as prune_model, KeepInputs, Pruning};
use anyhow::Result;
use std::path::PathBuf;

pub struct PruneOptions {
    /// The KAN model file to prune.
    pub model: PathBuf,
    /// The pruned model file to write.
    pub model_out: PathBuf,
    /// The model's training recordings and held-out validation flights.
    pub inputs: Vec<PathBuf>,
    pub val: Vec<PathBuf>,
    /// Which inputs to keep.
    pub keep: KeepInputs,
    /// Also prune every edge scored below this (`--edge-threshold`).
    pub edge_threshold: Option<f64>,
    /// Epochs of retraining after pruning (the best on validation is kept).
    pub epochs: usize,
    pub quiet: bool,
}

pub fn prune(opts: &PruneOptions) -> Result<PruneOutcome> {
    let (pruned, outcome) = prune_model(&Pruning {
        model: &opts.model,
        inputs: &opts.inputs,
        val: &opts.val,
        keep: opts.keep,
        edge_threshold: opts.edge_threshold,
        epochs: opts.epochs,
        quiet: opts.quiet,
    })?;
    pruned.save(&opts.model_out)?;
    Ok(outcome)
}
