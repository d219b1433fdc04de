//! Where the models of a command come from: trained with a command line's
//! overrides of the study's settings (once per seed, beside the baselines
//! fitted on the same windows), or loaded from a model file. Evaluate,
//! train, ablate, crosseval, prune and the benchmark all obtain models here.

use super::prepare::Prepared;
use crate::dataset::{DatasetOptions, SplitWindows};
use crate::eval;
use crate::fusion::{measurement::correlation_inflation, run::update_every};
use crate::models::{Architecture, ModelKind};
use crate::protocol::TrainOverrides;
use crate::train::{self, Design, StoredBaselines, TrainOptions, TrainedModel, TrainingSet};
use anyhow::{bail, ensure, Context, Result};
use std::path::{Path, PathBuf};

/// Where the evaluated models come from; either way one model per seed.
#[derive(Debug, Clone, PartialEq)]
pub enum ModelSource {
    /// Trained on the recording's training windows, as the protocol says.
    Train,
    /// Loaded from a model file (one per seed, see [`crate::protocol::seeded_path`]).
    Load(PathBuf),
}

/// Loads a model file and checks it was trained on windows built like `options`.
pub fn load_matching(path: &Path, kind: ModelKind, options: &DatasetOptions) -> Result<TrainedModel> {
    let model = TrainedModel::load_kind(path, kind)?;
    if let Some(mismatch) = options.mismatch(&model.dataset) {
        bail!(
            "{}: the model was trained with other settings than given ({mismatch}; model vs options)",
            path.display()
        );
    }
    Ok(model)
}

/// Trains a fresh model of `kind` with `seed` on a training set; `baselines`
/// are the ones fitted on the same set (once for every seed: they do not
/// depend on it), stored in the model file and, for the residual design, the
/// network's base.
pub fn train_model(
    kind: ModelKind,
    data: TrainingSet<'_>,
    dataset: &DatasetOptions,
    overrides: TrainOverrides,
    baselines: &StoredBaselines,
    seed: u64,
    quiet: bool,
) -> Result<TrainedModel> {
    ensure!(
        !overrides.variance_head || !dataset.target.is_world_dp(),
        "--variance-head predicts the 1σ of a velocity: use it with --target body-velocity, not {}",
        dataset.target.name()
    );
    ensure!(
        overrides.sparsity.is_none() || kind == ModelKind::Kan,
        "--sparsity regularises a KAN's edges: use it with --model kan, not {kind}"
    );
    let study = Architecture::study(kind, data.train.features.ncols());
    let options = overrides.apply(TrainOptions { seed, ..TrainOptions::for_architecture(&study) });
    let arch = if overrides.variance_head { study.with_variance_head() } else { study };
    let mut model = arch.build::<f32>(seed)?;
    let bar = crate::progress::EpochBar::new(kind.name(), quiet);
    let base = match options.design {
        Design::Direct => None,
        Design::LinearResidual => Some(&baselines.linear),
    };
    let report = train::train(model.as_mut(), TrainingSet { base, ..data }, &options, &mut |p| bar.show(p))?;
    crate::interrupt::check()?;
    let mut trained = TrainedModel {
        model,
        scalers: data.scalers.clone(),
        dataset: dataset.clone(),
        training: options,
        report,
        baselines: Some(baselines.clone()),
        provenance: None,
    };
    record_validation_errors(&mut trained, data.val)?;
    Ok(trained)
}

/// Trains a fresh model of `kind` with `seed` on the recording's training windows.
pub(crate) fn train_on(
    kind: ModelKind,
    prepared: &Prepared,
    overrides: TrainOverrides,
    seed: u64,
    quiet: bool,
) -> Result<TrainedModel> {
    let data = TrainingSet::of(&prepared.data)?;
    let (baselines, _) = prepared.fitted.as_ref().context("no training windows to fit the baselines on")?;
    train_model(kind, data, &prepared.data.options, overrides, baselines, seed, quiet)
}

/// Records what a velocity model's errors on the validation windows give
/// the filter and the variance head (see [`VelocityErrors`]).
pub(crate) fn record_validation_errors(trained: &mut TrainedModel, val: &SplitWindows) -> Result<()> {
    if !trained.dataset.target.is_world_dp() && !val.is_empty() {
        let errors = velocity_errors(trained, val)?;
        trained.report.val_velocity_mse = Some(errors.mse);
        trained.report.val_velocity_inflation = Some(errors.inflation);
        trained.report.val_sigma_scale = errors.sigma_scale;
    }
    Ok(())
}

/// What a velocity model's errors on the validation windows give the
/// filter and the variance head.
struct VelocityErrors {
    /// Mean squared error per body axis [(m/s)²].
    mse: [f64; 3],
    /// Its inflation for the filter's update period (`fusion::measurement`).
    inflation: [f64; 3],
    /// With a variance head, the factor per axis that calibrates its 1σ.
    sigma_scale: Option<[f64; 3]>,
}

fn velocity_errors(model: &mut TrainedModel, windows: &SplitWindows) -> Result<VelocityErrors> {
    let (predicted, sigma) = model.predict_with_sigma(windows.features.view())?;
    let n = windows.len() as f64;
    let lag = update_every(model.dataset.rate_hz);
    let errors: Vec<Vec<f64>> =
        (0..3).map(|axis| (&predicted.column(axis) - &windows.target.column(axis)).to_vec()).collect();
    Ok(VelocityErrors {
        mse: std::array::from_fn(|axis| errors[axis].iter().map(|e| e * e).sum::<f64>() / n),
        inflation: std::array::from_fn(|axis| correlation_inflation(&errors[axis], &windows.start, lag)),
        sigma_scale: sigma.map(|sigma| {
            std::array::from_fn(|axis| {
                let ratios: Vec<f64> =
                    errors[axis].iter().zip(sigma.column(axis)).map(|(e, s)| e.abs() / s).collect();
                eval::one_sigma_scale(&ratios)
            })
        }),
    })
}
