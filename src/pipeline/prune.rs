//! `kanodo prune`: a trained KAN pruned to its most important inputs and
//! retrained briefly (see `study::prune`), written as a new model file.

use crate::atomic::{check_output, OutputKind};
use crate::results::training::PruneOutcome;
use crate::study::prune::{prune as prune_model, Pruning};
use anyhow::Result;
use std::path::{Path, PathBuf};

pub struct PruneOptions {
    /// What to prune, on which recordings, and how long to retrain.
    pub pruning: Pruning,
    /// The pruned model file to write.
    pub model_out: PathBuf,
}

pub fn prune(opts: &PruneOptions) -> Result<PruneOutcome> {
    let p = &opts.pruning;
    let inputs: Vec<&Path> =
        std::iter::once(&p.model).chain(&p.inputs).chain(&p.val).map(PathBuf::as_path).collect();
    check_output(&opts.model_out, OutputKind::File, &inputs)?;
    let (pruned, outcome) = prune_model(&opts.pruning)?;
    pruned.save(&opts.model_out)?;
    Ok(outcome)
}
