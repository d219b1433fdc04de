//! A model's runs over the protocol's seeds and their aggregate: one model
//! per (kind, seed), trained here or loaded, and one summary row per kind
//! whose metrics are the mean over its seeds.

use super::models::{load_matching, train_on, ModelSource};
use super::prepare::Prepared;
use crate::eval::{Assessment, ModeMetrics};
use crate::protocol::{seeded_path, Protocol};
use crate::results::{ModelKind, ModelSummary, ParamCounts, SeedRun, TrainingSummary};
use crate::train::TrainedModel;
use anyhow::Result;

/// One seed's model of one kind.
pub(crate) struct SeedModel {
    pub(crate) kind: ModelKind,
    pub(crate) seed: u64,
    pub(crate) model: TrainedModel,
    /// False when the weights were loaded from a model file.
    pub(crate) trained_here: bool,
}

impl SeedModel {
    /// This seed's row: its test metrics and how its training went.
    pub(crate) fn seed_run(&self, assessment: &Assessment) -> SeedRun {
        let r = &self.model.report;
        SeedRun {
            seed: self.seed,
            metrics: assessment.metrics,
            training: TrainingSummary {
                epochs: r.epochs_run,
                best_epoch: r.best_epoch,
                best_val_mse: r.best_val_mse,
                seconds: r.seconds,
                trained_here: self.trained_here,
            },
        }
    }
}

/// Every model of `protocol` once per seed, models in order and then seeds:
/// trained on `prepared`'s training windows, or loaded from `source` (one
/// file per seed) and checked to fit these windows.
pub(crate) fn obtain_all(
    prepared: &Prepared,
    protocol: &Protocol,
    source: &ModelSource,
    quiet: bool,
) -> Result<Vec<SeedModel>> {
    let mut runs = Vec::new();
    for &kind in &protocol.models {
        for &seed in &protocol.seeds {
            let (model, trained_here) = match source {
                ModelSource::Load(path) => {
                    let path = seeded_path(path, seed, protocol.seeds.len());
                    (load_matching(&path, kind, &prepared.data.options)?, false)
                }
                ModelSource::Train => (train_on(kind, prepared, protocol.training, seed, quiet)?, true),
            };
            runs.push(SeedModel { kind, seed, model, trained_here });
        }
    }
    Ok(runs)
}

/// The summary row of `first`'s kind over its seeds' `runs` (`first`'s own
/// run first): the mean metrics, the first seed's training and size, every
/// seed's row when there are several, and the protocol as `first`'s model
/// records it (what it really trained with, loaded or not) with every seed.
pub(crate) fn model_summary(first: &SeedModel, runs: Vec<SeedRun>) -> ModelSummary {
    let counts = first.model.parameter_counts();
    let settings =
        Protocol { seeds: runs.iter().map(|r| r.seed).collect(), ..Protocol::of_model(&first.model) };
    let all: Vec<ModeMetrics> = runs.iter().map(|r| r.metrics).collect();
    ModelSummary {
        name: first.kind,
        kept_from_earlier_run: false,
        in_sample: Vec::new(),
        params: ParamCounts { trainable: counts.trainable, pykan_equivalent: counts.pykan_equivalent },
        training: runs[0].training.clone(),
        metrics: ModeMetrics::mean(&all),
        seeds: if runs.len() > 1 { runs } else { Vec::new() },
        settings: Some(settings),
    }
}
