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
use crate::train::{self, Design, StoredBaselines, TrainOptions, TrainReport, TrainedModel, TrainingSet};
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
        "--sparsity regularises a KAN's edges: use it with --model {}, not {kind}",
        ModelKind::Kan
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
        members: Vec::new(),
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
/// the filter and the variance head (see [`HeldOutErrors::record`]); a
/// refit, without validation windows, gets them from its folds instead.
pub(crate) fn record_validation_errors(trained: &mut TrainedModel, val: Option<&SplitWindows>) -> Result<()> {
    if let Some(val) = val.filter(|v| !v.is_empty() && !trained.dataset.target.is_world_dp()) {
        HeldOutErrors::of(trained, val)?.record(&mut trained.report, trained.dataset.rate_hz);
    }
    Ok(())
}

/// A velocity model's errors on windows it did not train on, per body
/// axis, kept raw so that several folds' errors pool into one noise model
/// and one 1σ scale.
pub(crate) struct HeldOutErrors {
    errors: [Vec<f64>; 3],
    /// Each window's first sample, which tells neighbouring windows apart
    /// (see `fusion::measurement::correlation_inflation`).
    starts: Vec<usize>,
    /// |error| / σ, with a variance head.
    ratios: Option<[Vec<f64>; 3]>,
}

impl HeldOutErrors {
    pub(crate) fn of(model: &mut TrainedModel, windows: &SplitWindows) -> Result<HeldOutErrors> {
        // The head's own σ: the ratios calibrate it, whatever scale the model already has.
        let (predicted, sigma) = model.predict_with_head_sigma(windows.features.view())?;
        let errors: [Vec<f64>; 3] =
            std::array::from_fn(|axis| (&predicted.column(axis) - &windows.target.column(axis)).to_vec());
        let ratios = sigma.map(|sigma| {
            std::array::from_fn(|axis| {
                errors[axis].iter().zip(sigma.column(axis)).map(|(e, s)| e.abs() / s).collect()
            })
        });
        Ok(HeldOutErrors { errors, starts: windows.start.clone(), ratios })
    }

    /// The errors of several folds as one set. Each part's windows are
    /// moved past the previous part's by more than any lag the inflation
    /// looks at, so no pair of windows spans two flights.
    pub(crate) fn pooled(parts: &[&HeldOutErrors]) -> HeldOutErrors {
        const SEPARATION: usize = 1 << 30;
        let mut pooled = HeldOutErrors {
            errors: Default::default(),
            starts: Vec::new(),
            ratios: parts.iter().all(|p| p.ratios.is_some()).then(Default::default),
        };
        let mut offset = 0;
        for part in parts {
            pooled.starts.extend(part.starts.iter().map(|s| s + offset));
            offset += part.starts.iter().max().map_or(0, |m| m + 1) + SEPARATION;
            for axis in 0..3 {
                pooled.errors[axis].extend_from_slice(&part.errors[axis]);
                if let (Some(all), Some(ratios)) = (pooled.ratios.as_mut(), part.ratios.as_ref()) {
                    all[axis].extend_from_slice(&ratios[axis]);
                }
            }
        }
        pooled
    }

    /// Writes into `report` what the errors give: the mean squared error per
    /// axis, its inflation for the filter's update period
    /// (`fusion::measurement`) and, with a variance head, the factor that
    /// calibrates its 1σ.
    pub(crate) fn record(&self, report: &mut TrainReport, rate_hz: u32) {
        let lag = update_every(rate_hz);
        let n = self.starts.len().max(1) as f64;
        report.val_velocity_mse =
            Some(std::array::from_fn(|axis| self.errors[axis].iter().map(|e| e * e).sum::<f64>() / n));
        report.val_velocity_inflation =
            Some(std::array::from_fn(|axis| correlation_inflation(&self.errors[axis], &self.starts, lag)));
        report.val_sigma_scale = self
            .ratios
            .as_ref()
            .map(|ratios| std::array::from_fn(|axis| eval::one_sigma_scale(&ratios[axis])));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Target;
    use crate::train::tests::learnable_dataset_with;

    #[test]
    fn held_out_errors_calibrate_the_heads_own_sigma_whatever_scale_a_model_has() {
        let options = DatasetOptions { window: 4, target: Target::BodyVelocity, ..DatasetOptions::default() };
        let data = learnable_dataset_with(900, &options);
        let overrides =
            TrainOverrides { max_epochs: Some(2), variance_head: true, ..TrainOverrides::default() };
        let set = TrainingSet::of(&data).unwrap();
        let baselines = super::super::prepare::fit_baselines(set).unwrap();
        let mut model = train_model(ModelKind::Mlp, set, &options, overrides, &baselines, 3, true).unwrap();
        let first = model.report.val_sigma_scale.expect("a variance head is calibrated");
        // Calibrated again with a scale already in place, the factor stays the head's.
        model.report.val_sigma_scale = Some([5.0; 3]);
        let errors = HeldOutErrors::of(&mut model, &data.val).unwrap();
        errors.record(&mut model.report, options.rate_hz);
        assert_eq!(model.report.val_sigma_scale, Some(first));
        // Pooling one part changes nothing; pooling two keeps every window.
        let mut pooled_report = model.report.clone();
        HeldOutErrors::pooled(&[&errors]).record(&mut pooled_report, options.rate_hz);
        assert_eq!(pooled_report, model.report);
        let twice = HeldOutErrors::pooled(&[&errors, &errors]);
        assert_eq!(twice.starts.len(), 2 * data.val.len());
        HeldOutErrors::pooled(&[&errors, &errors]).record(&mut pooled_report, options.rate_hz);
        // The same errors twice: the same MSE and, with no pair across the
        // two copies, the same correlation.
        let close = |a: Option<[f64; 3]>, b: Option<[f64; 3]>| {
            a.unwrap().iter().zip(b.unwrap()).all(|(a, b)| (a - b).abs() <= 1e-12 * b.abs())
        };
        assert!(close(pooled_report.val_velocity_mse, model.report.val_velocity_mse));
        assert!(close(pooled_report.val_velocity_inflation, model.report.val_velocity_inflation));
        assert_ne!(twice.starts[data.val.len()], errors.starts[0]);
    }
}
