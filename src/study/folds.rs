//! K folds of whole training flights (`train --cross-validate K`): each
//! fold's model trains on the other flights and is early-stopped on the
//! ones it leaves out, so every flight is judged once by a model that never
//! saw it. Asked for a model file, the folds then choose a refit on every
//! flight, so that honest selection costs no training data:
//! - the epoch count is the median of the folds' selected epochs (per seed);
//! - the filter's measurement noise and the variance head's 1σ scale come
//!   from the folds' errors on their held-out flights, pooled;
//! - the ridge baseline takes the median of the folds' chosen penalties.
//!
//! The rule is fixed before anything is measured ([`SelectionRule`]), and
//! the model file records each fold's choice.

use super::models::{train_model, HeldOutErrors};
use super::pooled::{file_parts, pooled, FileParts, FilterPriors, PooledTraining};
use super::prepare::fit_baselines;
use crate::dataset::{AlignedSeries, Scalers, SplitPlan, SplitWindows};
use crate::models::Ridge;
use crate::protocol::Protocol;
use crate::recording::RecordingId;
use crate::results::training::{CrossValidation, FileWindows, FoldOutcome, FoldRun};
use crate::train::{FoldChoice, FoldSelection, Provenance, SelectionRule, StoredBaselines, TrainingSet};
use anyhow::{ensure, Result};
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
    epochs_run: usize,
    best_epoch: usize,
    val_mse: f64,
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
/// for, the refit on every flight (one model per seed).
pub(crate) struct FoldedTraining {
    pub(crate) report: CrossValidation,
    pub(crate) refit: Option<PooledTraining>,
}

/// K folds of whole flights (`inputs` in order, see [`fold_members`]): for
/// each, every seed trained on the other flights, selected and judged on
/// the held-out ones; with `refit`, then one model per seed trained on
/// every flight as the folds chose. Folds train in parallel.
pub(crate) fn cross_validate(
    inputs: &[PathBuf],
    protocol: &Protocol,
    folds: usize,
    refit: bool,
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
                        epochs: s.epochs_run,
                        best_epoch: s.best_epoch,
                        val_mse: s.val_mse,
                    })
                    .collect(),
                linear_val_mse: f.baselines.linear.val_mse,
                mean_val_mse: f.mean_val_mse,
            })
            .collect(),
        refits: Vec::new(),
    };
    let refit = if refit {
        Some(refit_on_every_flight(inputs, &flights, &ids, trained, protocol, quiet)?)
    } else {
        None
    };
    Ok(FoldedTraining { report, refit })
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
            let r = &model.report;
            Ok(FoldSeed {
                seed,
                epochs_run: r.epochs_run,
                best_epoch: r.best_epoch,
                val_mse: r.best_val_mse,
                errors,
            })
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
    let every: Vec<(&AlignedSeries, &SplitWindows)> =
        flights.iter().map(|f| (&f.parts.0, &f.training)).collect();
    let scalers = Scalers::fit(&every, dataset)?;
    let windows = SplitWindows::concatenate(&every.iter().map(|f| f.1).collect::<Vec<_>>())?;
    let data =
        TrainingSet { train: &windows, val: None, scalers: &scalers, window: dataset.window, base: None };
    let baselines = refit_baselines(data, &folds)?;
    let series: Vec<&AlignedSeries> = flights.iter().map(|f| &f.parts.0).collect();
    let names: Vec<String> = ids.iter().map(|id| id.name.clone()).collect();
    let priors = FilterPriors::of(&series, &names, dataset)?;
    let provenance = Provenance::new(ids.to_vec(), Vec::new());
    let names = |held_out: &[usize]| held_out.iter().map(|&i| ids[i].name.clone()).collect::<Vec<_>>();
    let mut models = protocol
        .seeds
        .par_iter()
        .enumerate()
        .map(|(k, &seed)| {
            let choices: Vec<FoldChoice> = folds
                .iter()
                .map(|f| {
                    // Every fold trained every seed, in the protocol's order.
                    let s = &f.seeds[k];
                    FoldChoice { held_out: names(&f.held_out), best_epoch: s.best_epoch, val_mse: s.val_mse }
                })
                .collect();
            let epochs = median_epoch(&choices.iter().map(|c| c.best_epoch).collect::<Vec<_>>());
            let mut overrides = protocol.training;
            overrides.max_epochs = Some(epochs);
            let mut model = train_model(kind, data, dataset, overrides, &baselines, seed, quiet || k > 0)?;
            let report = &mut model.report;
            report.best_val_mse = choices.iter().map(|c| c.val_mse).sum::<f64>() / choices.len() as f64;
            priors.record(report);
            let errors: Vec<&HeldOutErrors> =
                folds.iter().filter_map(|f| f.seeds[k].errors.as_ref()).collect();
            if !errors.is_empty() {
                HeldOutErrors::pooled(&errors).record(report, dataset.rate_hz);
            }
            report.selection = Some(FoldSelection { rule: SelectionRule::RefitMedianEpoch, folds: choices });
            model.provenance = Some(provenance.clone());
            Ok((seed, model))
        })
        .collect::<Result<Vec<_>>>()?;
    models.sort_by_key(|(seed, _)| protocol.seeds.iter().position(|s| s == seed));
    let files = inputs
        .iter()
        .zip(flights)
        .map(|(path, f)| FileWindows { path: path.clone(), train_windows: f.training.len(), val_windows: 0 })
        .collect();
    Ok(PooledTraining { files, baselines, models })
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
