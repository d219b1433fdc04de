//! A trained KAN with only its most important inputs, as pykan's
//! `prune_input` leaves it, and optionally without its weak edges
//! (`prune_edge`), then retrained briefly. The inputs are
//! ranked by pykan's attribution score (`Kan::input_scores`) on the model's
//! training windows; the pruned network keeps the model's scalers, baselines
//! and window settings and takes the kept feature columns only
//! (`TrainOptions::input_columns`).

use super::models::record_validation_errors;
use super::pooled::{pooled_windows, training_files};
use crate::dataset::SplitWindows;
use crate::models::{Architecture, Kan, KanConfig, Model, ModelKind};
use crate::results::input_labels;
use crate::results::training::{KeptInput, PruneOutcome};
use crate::train::{self, Design, TrainedModel, TrainingSet};
use anyhow::{ensure, Context, Result};
use std::path::PathBuf;

/// Windows the attribution scores are computed on (evenly spaced).
const SCORE_WINDOWS: usize = 4_000;

/// The mean squared error of `model`'s targets on `windows`, in the
/// target scaler's standardized units.
fn standardized_mse(model: &mut TrainedModel, windows: &SplitWindows) -> Result<f64> {
    let predicted = model.predict_targets(windows.features.view())?;
    let std = &model.scalers.target.std;
    let n = (windows.len() * std.len()).max(1) as f64;
    let sum: f64 = ndarray::Zip::indexed(&predicted)
        .and(&windows.target)
        .fold(0.0, |acc, (_, c), p, t| acc + ((p - t) / std[c]).powi(2));
    Ok(sum / n)
}

/// Which inputs `prune` keeps, by pykan's attribution score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum KeepInputs {
    /// The N highest scored.
    Count(usize),
    /// Those scored at least this, as pykan's `prune_input(threshold)`.
    ScoredAbove(f64),
}

/// What to prune and how long to retrain.
pub struct Pruning {
    /// The KAN model file.
    pub model: PathBuf,
    /// The model's training recordings and held-out validation flights.
    pub inputs: Vec<PathBuf>,
    pub val: Vec<PathBuf>,
    /// Which inputs to keep.
    pub keep: KeepInputs,
    /// Also prune every edge (of every layer) scored below this, as pykan's
    /// `prune_edge(threshold)`.
    pub edge_threshold: Option<f64>,
    /// Epochs of retraining after pruning (the best on validation is kept).
    pub epochs: usize,
    pub quiet: bool,
}

/// The pruned and retrained KAN, and what pruning it measured.
pub fn prune(opts: &Pruning) -> Result<(TrainedModel, PruneOutcome)> {
    let origin = opts.model.display();
    let mut model = TrainedModel::load(&opts.model)?;
    let Architecture::Kan(config) = model.model.architecture() else {
        let kind = model.model.architecture().kind();
        anyhow::bail!(
            "{origin}: holds a {kind} model; only a {} has inputs and edges to prune",
            ModelKind::Kan
        );
    };
    ensure!(
        model.members.is_empty(),
        "{origin}: holds an ensemble of {} fold models; prune cuts the inputs of one network (train it \
         with --fold-rule {}, or without --cross-validate)",
        model.members.len() + 1,
        crate::train::SelectionRule::RefitMedianEpoch
    );
    ensure!(
        !opts.inputs.is_empty(),
        "no training recording given: prune retrains on the model's training files"
    );
    let inputs_before = config.width[0];
    check_thresholds(opts, inputs_before)?;
    let (_, parts, _) = training_files(&opts.inputs, &opts.val, &model.dataset, 0)?;
    let (train_windows, val_windows) = pooled_windows(&parts)?;
    let cut = cut_network(&model, config, &train_windows, opts)?;

    let val_mse_before = standardized_mse(&mut model, &val_windows)?;
    let mut training = model.training.clone();
    training.input_columns = Some(cut.keep.iter().map(|&k| cut.columns[k]).collect());
    training.max_epochs = opts.epochs;
    let mut pruned = TrainedModel {
        model: Box::new(cut.network),
        scalers: model.scalers.clone(),
        dataset: model.dataset.clone(),
        training,
        report: model.report.clone(),
        baselines: model.baselines.clone(),
        provenance: model.provenance.clone(),
        members: Vec::new(),
    };
    let val_mse_pruned = standardized_mse(&mut pruned, &val_windows)?;
    let (val_mse_after, retraining_kept) =
        retrain(&mut pruned, &model, (&train_windows, &val_windows), val_mse_pruned, opts.quiet)?;

    let labels = input_labels(model.dataset.features, model.dataset.window);
    let kept = cut
        .keep
        .iter()
        .map(|&k| KeptInput {
            column: cut.columns[k],
            label: labels.get(cut.columns[k]).map(|l| l.to_string()).unwrap_or_default(),
            score: cut.scores[k],
        })
        .collect();
    let highest_dropped_score =
        (0..cut.scores.len()).filter(|i| !cut.keep.contains(i)).map(|i| cut.scores[i]).max_by(f64::total_cmp);
    let outcome = PruneOutcome {
        kept,
        highest_dropped_score,
        inputs_before,
        edges_before: cut.edges_before,
        edges_kept: cut.edges_kept,
        val_mse_before,
        val_mse_pruned,
        val_mse_after,
        epochs: pruned.report.epochs_run,
        retraining_kept,
    };
    Ok((pruned, outcome))
}

/// A KAN cut down to its best-scored inputs (and, with a threshold, its
/// best-scored edges), before retraining.
struct CutNetwork {
    network: Kan<f32>,
    /// The positions (among the network's inputs) kept, highest score first.
    keep: Vec<usize>,
    /// The feature column of each of the network's inputs.
    columns: Vec<usize>,
    /// Each input's attribution score.
    scores: Vec<f64>,
    edges_before: usize,
    edges_kept: usize,
}

/// Scores `model`'s inputs and edges (pykan's attribution, in f64, on
/// evenly spaced training windows as the network sees them) and cuts the
/// network to what `opts` keep.
fn cut_network(
    model: &TrainedModel,
    config: KanConfig,
    train_windows: &SplitWindows,
    opts: &Pruning,
) -> Result<CutNetwork> {
    let inputs = config.width[0];
    // The network as it runs (f32), and in f64 for its scores.
    let tensors = model.model.tensors();
    let mut kan = Kan::<f32>::new(config.clone(), 0)?;
    kan.load_tensors(&tensors)
        .with_context(|| format!("{}: reading the KAN's weights", opts.model.display()))?;
    let mut scorer = Kan::<f64>::new(config, 0)?;
    scorer.load_tensors(&tensors)?;
    let columns: Vec<usize> = model.training.input_columns.clone().unwrap_or_else(|| (0..inputs).collect());
    let step = (train_windows.len() / SCORE_WINDOWS).max(1);
    let x = model.scalers.feature.transform(train_windows.features.slice(ndarray::s![..;step, ..]));
    let attribution = scorer.attribution(train::network_columns(x, Some(&columns)).view());
    let scores = attribution.inputs.clone();
    let keep = kept_inputs(&scores, opts.keep)?;
    let (edges_before, _) = kan.edge_counts();
    let mut network = kan.keep_inputs(&keep)?;
    if let Some(threshold) = opts.edge_threshold {
        // The kept inputs' first-layer edge scores, and every later layer's.
        let mut edge_scores = attribution.edges.clone();
        edge_scores[0] = edge_scores[0].select(ndarray::Axis(0), &keep);
        network.prune_edges(&edge_scores, threshold)?;
    }
    let (_, edges_kept) = network.edge_counts();
    Ok(CutNetwork { network, keep, columns, scores, edges_before, edges_kept })
}

/// Retrains the cut network on the training windows, selected on the
/// validation ones; epoch 0 is a candidate too, so retraining that makes
/// validation worse than `val_mse_pruned` is undone. Returns the validation
/// MSE after, and whether the retrained weights were kept.
fn retrain(
    pruned: &mut TrainedModel,
    model: &TrainedModel,
    (train_windows, val_windows): (&SplitWindows, &SplitWindows),
    val_mse_pruned: f64,
    quiet: bool,
) -> Result<(f64, bool)> {
    let base = match pruned.training.design {
        Design::Direct => None,
        Design::LinearResidual => pruned.baselines.as_ref().map(|b| &b.linear),
    };
    let data = TrainingSet {
        train: train_windows,
        val: Some(val_windows),
        scalers: &model.scalers,
        window: model.dataset.window,
        base,
    };
    let bar = crate::progress::EpochBar::new(&format!("pruned {}", ModelKind::Kan), quiet);
    let options = pruned.training.clone();
    let untrained = pruned.model.tensors();
    let mut report = train::train(pruned.model.as_mut(), data, &options, &mut |p| bar.show(p))?;
    crate::interrupt::check()?;
    let mut val_mse_after = standardized_mse(pruned, val_windows)?;
    let retraining_kept = val_mse_after <= val_mse_pruned;
    if !retraining_kept {
        pruned.model.load_tensors(&untrained)?;
        val_mse_after = standardized_mse(pruned, val_windows)?;
    }
    report.training_gyro_bias = model.report.training_gyro_bias;
    pruned.report = report;
    record_validation_errors(pruned, Some(val_windows))?;
    Ok((val_mse_after, retraining_kept))
}

/// `--inputs` within the model's inputs, thresholds positive.
fn check_thresholds(opts: &Pruning, inputs_before: usize) -> Result<()> {
    let input_threshold = match opts.keep {
        KeepInputs::Count(keep) => {
            ensure!(
                keep >= 1 && keep < inputs_before,
                "--inputs {keep}: the model has {inputs_before} inputs; keep 1 to {}",
                inputs_before - 1
            );
            None
        }
        KeepInputs::ScoredAbove(t) => Some(t),
    };
    for (flag, threshold) in
        [("--input-threshold", input_threshold), ("--edge-threshold", opts.edge_threshold)]
    {
        if let Some(t) = threshold {
            ensure!(
                t.is_finite() && t > 0.0,
                "{flag} {t}: a threshold is a score > 0 (pykan's defaults: 1e-2 for inputs, 3e-2 for edges)"
            );
        }
    }
    Ok(())
}

/// The inputs `keep` picks from their `scores`, in input order.
fn kept_inputs(scores: &[f64], keep: KeepInputs) -> Result<Vec<usize>> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|a, b| scores[*b].total_cmp(&scores[*a]).then(a.cmp(b)));
    let mut kept: Vec<usize> = match keep {
        KeepInputs::Count(n) => order[..n].to_vec(),
        KeepInputs::ScoredAbove(t) => order.iter().copied().filter(|&i| scores[i] >= t).collect(),
    };
    ensure!(
        !kept.is_empty(),
        "--input-threshold: no input scores that much (the highest scores {:.4})",
        scores[order[0]]
    );
    kept.sort_unstable();
    Ok(kept)
}
