//! K folds of whole training flights (`train --cross-validate K`): each
//! fold's model trains on the other flights and is early-stopped on the
//! ones it leaves out, so every flight is judged once by a model that never
//! saw it. Asked for a model file, the folds then make one that honest
//! selection costs no training data, by one of two rules
//! ([`SelectionRule`], fixed before anything is measured):
//! - a refit on every flight for the median of the folds' selected epochs
//!   (per seed);
//! - or the ensemble of the K fold models themselves, which predicts their
//!   mean: every flight is trained on by K - 1 of them, and nothing trains
//!   again.
//!
//! Either way the filter's measurement noise and the variance head's 1σ
//! scale come from the folds' errors on their held-out flights, pooled,
//! the ridge baseline takes the median of the folds' chosen penalties, and
//! the model file records each fold's choice.

use super::models::{train_model, HeldOutErrors};
use super::pooled::{file_parts, pooled, FileParts, FilterPriors, PooledTraining};
use super::prepare::fit_baselines;
use crate::dataset::{AlignedSeries, Scalers, SplitPlan, SplitWindows};
use crate::models::Ridge;
use crate::protocol::Protocol;
use crate::recording::RecordingId;
use crate::results::training::{CrossValidation, FileWindows, FoldOutcome, FoldRun};
use crate::train::{
    EnsembleMember, FoldChoice, FoldSelection, Provenance, SelectionRule, StopReason, StoredBaselines,
    TrainReport, TrainedModel, TrainingSet,
};
use anyhow::{ensure, Context, Result};
use rayon::prelude::*;
use std::path::PathBuf;

/// The flights of fold `k` of `folds`: every `folds`-th file from the `k`-th,
/// so folds differ by at most one flight and keep the order given.
fn fold_members(files: usize, folds: usize, k: usize) -> Vec<usize> {
    (k..files).step_by(folds).collect()
}

/// The median of the folds' selected epochs, the refit's epoch count: the
/// middle one, or for an even count the mean of the two middle ones rounded
/// half up.
fn median_epoch(epochs: &[usize]) -> usize {
    let mut sorted = epochs.to_vec();
    sorted.sort_unstable();
    let n = sorted.len();
    if n == 0 {
        return 1;
    }
    (sorted[(n - 1) / 2] + sorted[n / 2]).div_ceil(2).max(1)
}

/// The median of the folds' ridge penalties, each as a multiple of its
/// training rows (the form `Ridge::fit` chooses from).
fn median_penalty(ridges: &[&Ridge], rows: &[usize]) -> f64 {
    let mut multiples: Vec<f64> = ridges.iter().zip(rows).map(|(r, &n)| r.lambda / n as f64).collect();
    multiples.sort_by(f64::total_cmp);
    let n = multiples.len();
    (multiples[(n - 1) / 2] + multiples[n / 2]) / 2.0
}

/// One flight of the folds: its windows, clean (what a fold that holds it
/// out validates on) and with its noisy copies (what a fold trains on).
struct Flight {
    parts: FileParts,
    training: SplitWindows,
}

impl Flight {
    fn new(parts: FileParts, copies: Option<SplitWindows>) -> Result<Flight> {
        let training = match &copies {
            Some(copies) => SplitWindows::concatenate(&[&parts.1, copies])?,
            None => parts.1.clone(),
        };
        Ok(Flight { parts, training })
    }
}

/// What one fold gave one seed.
struct FoldSeed {
    seed: u64,
    /// Trained on the fold's other flights, early-stopped on its own.
    model: TrainedModel,
    /// Its velocity errors on the held-out flights (velocity targets only).
    errors: Option<HeldOutErrors>,
}

/// One fold: the flights held out, its seeds' results and its baselines.
struct Fold {
    held_out: Vec<usize>,
    train_windows: usize,
    val_windows: usize,
    seeds: Vec<FoldSeed>,
    baselines: StoredBaselines,
    mean_val_mse: f64,
}

/// What `train --cross-validate K` gave: each fold's figures and, asked
/// for, the model the folds chose (one per seed).
pub(crate) struct FoldedTraining {
    pub(crate) report: CrossValidation,
    pub(crate) chosen: Option<PooledTraining>,
}

/// K folds of whole flights (`inputs` in order, see [`fold_members`]): for
/// each, every seed trained on the other flights, selected and judged on
/// the held-out ones; with a `rule`, then one model per seed made of them
/// by it. Folds train in parallel.
pub(crate) fn cross_validate(
    inputs: &[PathBuf],
    protocol: &Protocol,
    folds: usize,
    rule: Option<SelectionRule>,
    quiet: bool,
) -> Result<FoldedTraining> {
    ensure!(
        folds >= 2 && folds <= inputs.len(),
        "--cross-validate {folds}: needs 2 to {} folds, one flight at least in each ({} training files given)",
        inputs.len(),
        inputs.len()
    );
    let kind = protocol.one_model("train")?;
    ensure!(!protocol.seeds.is_empty(), "no seed given");
    ensure!(
        rule != Some(SelectionRule::Ensemble) || protocol.training.design.is_direct(),
        "--fold-rule {}: each fold's linear-residual network adds its own fold's ridge; ensemble \
         direct networks (--design {}) or refit (--fold-rule {})",
        SelectionRule::Ensemble,
        crate::train::Design::Direct,
        SelectionRule::RefitMedianEpoch
    );
    let mut rate = None;
    let augment = protocol.training.augment;
    let mut flights = Vec::new();
    let mut ids = Vec::new();
    for path in inputs {
        let (clean, copies, id) =
            file_parts(path, &protocol.dataset, SplitPlan::TrainOnly, augment, &mut rate)?;
        flights.push(Flight::new(clean, copies)?);
        ids.push(id);
    }
    let trained: Vec<Fold> = (0..folds)
        .into_par_iter()
        .map(|k| train_fold(&flights, fold_members(flights.len(), folds, k), protocol, quiet || k > 0))
        .collect::<Result<_>>()?;
    let report = CrossValidation {
        model: kind,
        folds: trained
            .iter()
            .map(|f| FoldOutcome {
                held_out: f.held_out.iter().map(|&i| inputs[i].clone()).collect(),
                train_windows: f.train_windows,
                val_windows: f.val_windows,
                runs: f
                    .seeds
                    .iter()
                    .map(|s| FoldRun {
                        seed: s.seed,
                        epochs: s.model.report.epochs_run,
                        best_epoch: s.model.report.best_epoch,
                        val_mse: s.model.report.best_val_mse,
                    })
                    .collect(),
                linear_val_mse: f.baselines.linear.val_mse,
                mean_val_mse: f.mean_val_mse,
            })
            .collect(),
        chosen: Vec::new(),
    };
    let chosen = match rule {
        None => None,
        Some(SelectionRule::RefitMedianEpoch) => {
            Some(refit_on_every_flight(inputs, &flights, &ids, trained, protocol, quiet)?)
        }
        Some(SelectionRule::Ensemble) => Some(ensemble_of_folds(inputs, &flights, &ids, trained, protocol)?),
    };
    Ok(FoldedTraining { report, chosen })
}

/// Trains every seed on the flights outside `held_out`, selected on those in it.
fn train_fold(flights: &[Flight], held_out: Vec<usize>, protocol: &Protocol, quiet: bool) -> Result<Fold> {
    let dataset = &protocol.dataset;
    let train: Vec<(&AlignedSeries, &SplitWindows)> = (0..flights.len())
        .filter(|i| !held_out.contains(i))
        .map(|i| (&flights[i].parts.0, &flights[i].training))
        .collect();
    let val: Vec<&SplitWindows> = held_out.iter().map(|&i| &flights[i].parts.1).collect();
    let (scalers, train_windows, val_windows) = pooled(&train, &val, dataset)?;
    let data = TrainingSet {
        train: &train_windows,
        val: Some(&val_windows),
        scalers: &scalers,
        window: dataset.window,
        base: None,
    };
    let baselines = fit_baselines(data)?;
    let kind = protocol.one_model("train")?;
    let seeds = protocol
        .seeds
        .par_iter()
        .enumerate()
        .map(|(k, &seed)| {
            let mut model =
                train_model(kind, data, dataset, protocol.training, &baselines, seed, quiet || k > 0)?;
            let errors = if dataset.target.is_world_dp() {
                None
            } else {
                Some(HeldOutErrors::of(&mut model, &val_windows)?)
            };
            Ok(FoldSeed { seed, model, errors })
        })
        .collect::<Result<_>>()?;
    let y_val = scalers.target.transform(val_windows.target.view());
    Ok(Fold {
        held_out,
        train_windows: train_windows.len(),
        val_windows: val_windows.len(),
        seeds,
        baselines,
        mean_val_mse: y_val.mapv(|v| v * v).mean().unwrap_or(f64::NAN),
    })
}

/// One model per seed trained on every flight for the median of that
/// seed's fold epochs, with the folds' held-out errors as its validation
/// figures (see the module doc).
fn refit_on_every_flight(
    inputs: &[PathBuf],
    flights: &[Flight],
    ids: &[RecordingId],
    folds: Vec<Fold>,
    protocol: &Protocol,
    quiet: bool,
) -> Result<PooledTraining> {
    let kind = protocol.one_model("train")?;
    let dataset = &protocol.dataset;
    let every = every_flight(flights);
    let scalers = Scalers::fit(&every, dataset)?;
    let windows = SplitWindows::concatenate(&every.iter().map(|f| f.1).collect::<Vec<_>>())?;
    let data =
        TrainingSet { train: &windows, val: None, scalers: &scalers, window: dataset.window, base: None };
    let baselines = refit_baselines(data, &folds)?;
    let figures = FoldFigures::of(flights, ids, &folds, protocol)?;
    let models = protocol
        .seeds
        .par_iter()
        .enumerate()
        .map(|(k, &seed)| {
            let choices = &figures.choices[k];
            let epochs = median_epoch(&choices.iter().map(|c| c.best_epoch).collect::<Vec<_>>());
            let mut overrides = protocol.training;
            overrides.max_epochs = Some(epochs);
            let mut model = train_model(kind, data, dataset, overrides, &baselines, seed, quiet || k > 0)?;
            figures.record(&mut model, k, SelectionRule::RefitMedianEpoch);
            Ok((seed, model))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(PooledTraining { files: every_flight_files(inputs, flights), baselines, models })
}

/// Each seed's K fold models as one ensemble, with the folds' held-out
/// errors as its validation figures (see the module doc). Its first member
/// is the first fold's; the stored ridge is the refit's, fitted on every
/// flight in that member's standardization.
fn ensemble_of_folds(
    inputs: &[PathBuf],
    flights: &[Flight],
    ids: &[RecordingId],
    mut folds: Vec<Fold>,
    protocol: &Protocol,
) -> Result<PooledTraining> {
    let dataset = &protocol.dataset;
    let figures = FoldFigures::of(flights, ids, &folds, protocol)?;
    let mut per_seed: Vec<Vec<TrainedModel>> = protocol.seeds.iter().map(|_| Vec::new()).collect();
    for fold in &mut folds {
        for (k, run) in fold.seeds.drain(..).enumerate() {
            per_seed[k].push(run.model);
        }
    }
    let every = every_flight(flights);
    let windows = SplitWindows::concatenate(&every.iter().map(|f| f.1).collect::<Vec<_>>())?;
    // The first fold's scalers, every seed's first member's (they depend on
    // the fold's flights only).
    let scalers = &per_seed.first().and_then(|s| s.first()).context("no fold trained")?.scalers;
    let data = TrainingSet { train: &windows, val: None, scalers, window: dataset.window, base: None };
    let baselines = refit_baselines(data, &folds)?;
    let mut models = Vec::new();
    for (k, (members, &seed)) in per_seed.into_iter().zip(&protocol.seeds).enumerate() {
        let mut members = members.into_iter();
        let mut first = members.next().context("no fold trained")?;
        let rest: Vec<TrainedModel> = members.collect();
        first.report = ensemble_report(&first.report, &rest, &figures.choices[k]);
        first.members =
            rest.into_iter().map(|m| EnsembleMember { model: m.model, scalers: m.scalers }).collect();
        first.baselines = Some(baselines.clone());
        figures.record(&mut first, k, SelectionRule::Ensemble);
        models.push((seed, first));
    }
    Ok(PooledTraining { files: every_flight_files(inputs, flights), baselines, models })
}

/// An ensemble's training report: its first member's, with the epochs and
/// seconds of every member summed, the median of their kept epochs, and no
/// history (the members trained on different flights); it stopped early
/// only if every member did.
fn ensemble_report(first: &TrainReport, rest: &[TrainedModel], choices: &[FoldChoice]) -> TrainReport {
    let reports = || std::iter::once(first).chain(rest.iter().map(|m| &m.report));
    let epochs: Vec<usize> = choices.iter().map(|c| c.best_epoch).collect();
    let early = reports().all(|r| r.stop_reason == StopReason::EarlyStop);
    TrainReport {
        epochs_run: reports().map(|r| r.epochs_run).sum(),
        best_epoch: median_epoch(&epochs),
        seconds: reports().map(|r| r.seconds).sum(),
        history: Vec::new(),
        stop_reason: if early { StopReason::EarlyStop } else { StopReason::MaxEpochs },
        ..first.clone()
    }
}

/// Every flight with the windows a fold trains on.
fn every_flight(flights: &[Flight]) -> Vec<(&AlignedSeries, &SplitWindows)> {
    flights.iter().map(|f| (&f.parts.0, &f.training)).collect()
}

/// The windows of every flight, all trained on.
fn every_flight_files(inputs: &[PathBuf], flights: &[Flight]) -> Vec<FileWindows> {
    inputs
        .iter()
        .zip(flights)
        .map(|(path, f)| FileWindows { path: path.clone(), train_windows: f.training.len(), val_windows: 0 })
        .collect()
}

/// What the folds tell the model they make, whichever the rule: each
/// fold's choice and the pooled held-out errors per seed, and the filter's
/// priors from every flight.
struct FoldFigures {
    /// Per seed, in the protocol's order: each fold's choice.
    choices: Vec<Vec<FoldChoice>>,
    /// Per seed: every fold's errors on its held-out flights, pooled
    /// (velocity targets only).
    errors: Vec<Option<HeldOutErrors>>,
    ids: Vec<RecordingId>,
    priors: FilterPriors,
    rate_hz: u32,
}

impl FoldFigures {
    fn of(
        flights: &[Flight],
        ids: &[RecordingId],
        folds: &[Fold],
        protocol: &Protocol,
    ) -> Result<FoldFigures> {
        let series: Vec<&AlignedSeries> = flights.iter().map(|f| &f.parts.0).collect();
        let names: Vec<String> = ids.iter().map(|id| id.name.clone()).collect();
        let priors = FilterPriors::of(&series, &names, &protocol.dataset)?;
        // Every fold trained every seed, in the protocol's order.
        let seeds = 0..protocol.seeds.len();
        let choices = seeds
            .clone()
            .map(|k| {
                folds
                    .iter()
                    .map(|f| {
                        let r = &f.seeds[k].model.report;
                        FoldChoice {
                            held_out: names_of(&f.held_out, ids),
                            best_epoch: r.best_epoch,
                            val_mse: r.best_val_mse,
                        }
                    })
                    .collect()
            })
            .collect();
        let errors = seeds
            .map(|k| {
                let parts: Vec<&HeldOutErrors> =
                    folds.iter().filter_map(|f| f.seeds[k].errors.as_ref()).collect();
                (!parts.is_empty()).then(|| HeldOutErrors::pooled(&parts))
            })
            .collect();
        Ok(FoldFigures { choices, errors, ids: ids.to_vec(), priors, rate_hz: protocol.dataset.rate_hz })
    }

    /// Writes into the `k`-th seed's model what the folds measured: their
    /// mean held-out MSE, the pooled held-out errors' noise model and 1σ
    /// scale, the filter's priors, the choices and `rule`; every flight is
    /// its training data.
    fn record(&self, model: &mut TrainedModel, k: usize, rule: SelectionRule) {
        let choices = self.choices[k].clone();
        let report = &mut model.report;
        report.best_val_mse = choices.iter().map(|c| c.val_mse).sum::<f64>() / choices.len() as f64;
        self.priors.record(report);
        if let Some(errors) = &self.errors[k] {
            errors.record(report, self.rate_hz);
        }
        report.selection = Some(FoldSelection { rule, folds: choices });
        model.provenance = Some(Provenance::new(self.ids.clone(), Vec::new()));
    }
}

/// The names of the flights `indices` picks.
fn names_of(indices: &[usize], ids: &[RecordingId]) -> Vec<String> {
    indices.iter().map(|&i| ids[i].name.clone()).collect()
}

/// The refit's baselines: the ridge on every flight with the median of the
/// folds' penalties, its validation MSE the folds' mean held-out MSE.
fn refit_baselines(data: TrainingSet<'_>, folds: &[Fold]) -> Result<StoredBaselines> {
    let ridges: Vec<&Ridge> = folds.iter().map(|f| &f.baselines.linear).collect();
    let rows: Vec<usize> = folds.iter().map(|f| f.train_windows).collect();
    let val_mse = ridges.iter().map(|r| r.val_mse).sum::<f64>() / ridges.len() as f64;
    fit_baselines_with_penalty(data, median_penalty(&ridges, &rows), val_mse)
}

/// [`fit_baselines`] with the ridge's penalty given (as a multiple of the
/// training rows) instead of chosen on validation windows, `val_mse` the
/// validation MSE that chose it.
fn fit_baselines_with_penalty(data: TrainingSet<'_>, multiple: f64, val_mse: f64) -> Result<StoredBaselines> {
    let x = data.scalers.feature.transform(data.train.features.view());
    let y = data.scalers.target.transform(data.train.target.view());
    let linear = Ridge::fit_with_penalty(x.view(), y.view(), multiple * x.nrows() as f64, val_mse)?;
    let training_mean_dp =
        crate::eval::mean_displacement(&crate::eval::rows_from_array(data.train.dp.view())?)?;
    Ok(StoredBaselines { linear, training_mean_dp })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folds_of_flights_are_disjoint_and_cover_every_flight() {
        for (files, folds) in [(5, 5), (5, 2), (6, 3), (2, 2)] {
            let members: Vec<Vec<usize>> = (0..folds).map(|k| fold_members(files, folds, k)).collect();
            let mut all: Vec<usize> = members.concat();
            all.sort_unstable();
            assert_eq!(all, (0..files).collect::<Vec<_>>(), "{files} files in {folds} folds");
            assert!(members.iter().all(|m| !m.is_empty()));
        }
        assert_eq!(fold_members(5, 2, 0), [0, 2, 4]);
    }

    #[test]
    fn the_refit_trains_for_the_median_of_the_fold_epochs() {
        assert_eq!(median_epoch(&[7, 3, 12]), 7);
        // Even counts: the mean of the middle two, half rounded up.
        assert_eq!(median_epoch(&[3, 8, 9, 30]), 9);
        assert_eq!(median_epoch(&[4, 5]), 5);
        assert_eq!(median_epoch(&[6, 6, 2, 40, 40, 1]), 6);
    }

    #[test]
    fn the_refit_penalty_is_the_median_multiple_of_the_training_rows() {
        let ridge = |lambda| Ridge { lambda, inputs: 1, outputs: 1, weights: vec![0.0; 2], val_mse: 0.0 };
        let (a, b, c) = (ridge(10.0), ridge(400.0), ridge(3.0));
        // Multiples 0.1, 2.0 and 0.01.
        assert_eq!(median_penalty(&[&a, &b, &c], &[100, 200, 300]), 0.1);
        assert_eq!(median_penalty(&[&a, &b], &[100, 200]), (0.1 + 2.0) / 2.0);
    }
}
