//! Training as the study does it, with PyTorch's semantics: Adam, MSE on
//! standardized targets, ReduceLROnPlateau on validation MSE, early
//! stopping, best weights kept. Runs in f32.
//!
//! Deterministic: the model's initial weights come from its own seed, the
//! batch order from `TrainOptions::seed`, and every parallel reduction inside
//! the models has a fixed order, so the same inputs give bit-identical
//! weights whatever the thread count.
//!
//! What training produces, a [`TrainedModel`], lives here too, with the one
//! module that reads and writes its file (`model_file`).

pub mod gyro;
mod model_file;

pub use model_file::{
    EnsembleMember, ParameterCounts, Provenance, StoredBaselines, TrainedModel, MODEL_FORMAT_VERSION,
};

use crate::dataset::{Dataset, Scalers, SplitWindows};
use crate::models::{mse_and_nll_loss, mse_loss, Architecture, Mode, Model, NamedTensor, Ridge};
use anyhow::{ensure, Context, Result};
use ndarray::{s, Array2, ArrayView2};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Rows per forward pass when evaluating (bounds memory, not results).
const EVAL_BATCH: usize = 4096;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    pub learning_rate: f64,
    /// Not given by the study; 64 by default, a common choice for ~19k
    /// windows that keeps ~290 updates per epoch.
    pub batch_size: usize,
    pub max_epochs: usize,
    /// Stop after this many epochs without a validation improvement larger
    /// than `early_stop_min_delta`.
    pub early_stop_patience: usize,
    pub early_stop_min_delta: f64,
    pub plateau_factor: f64,
    pub plateau_patience: usize,
    /// PyTorch's relative threshold: better means < best * (1 - threshold).
    pub plateau_threshold: f64,
    pub min_learning_rate: f64,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub adam_eps: f64,
    /// Seeds the batch order (the model's initial weights have their own).
    pub seed: u64,
    /// What the network's output is; left out of model files when direct
    /// (the study's design), so those keep their shape.
    #[serde(default, skip_serializing_if = "Design::is_direct")]
    pub design: Design,
    /// With a variance head: the weight of its Gaussian likelihood beside
    /// the point loss (see `models::mse_and_nll_loss`); absent without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variance_nll_weight: Option<f64>,
    /// λ of pykan's sparsity penalty on a KAN's edges (`--sparsity`); absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sparsity: Option<f64>,
    /// For a pruned network (`kanodo prune`): the columns of a window's
    /// standardized features it takes, in its input order; absent: all.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_columns: Option<Vec<usize>>,
    /// Noisy copies of each training flight its windows held beside the
    /// clean ones (`--augment`); absent: none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub augment_copies: u32,
}

/// Serde's test for a count left out of files at zero.
pub(crate) fn is_zero(count: &u32) -> bool {
    *count == 0
}

/// The columns `columns` of `x` (all of it for none).
pub fn network_columns<T: Clone>(x: Array2<T>, columns: Option<&[usize]>) -> Array2<T> {
    match columns {
        Some(columns) => x.select(ndarray::Axis(1), columns),
        None => x,
    }
}

/// The likelihood's weight `--variance-head` trains with. With the means
/// detached in the likelihood it only sets how strongly the head's errors
/// pull on the layers the means share; 0.1 left the held-out MSE of the
/// means as it was without the head (docs/RESULTS.md).
pub const VARIANCE_NLL_WEIGHT: f64 = 0.1;

/// How the network's output becomes the prediction.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Design {
    #[default]
    Direct,
    /// target = ridge(x) + net(x), standardized: the net starts
    /// from the linear fit and only has to learn what is nonlinear, the
    /// usual residual-on-a-physical-or-linear-prior design (e.g. TLIO/AirIMU
    /// correct an integrator rather than replace it).
    LinearResidual,
}

impl Design {
    pub const ALL: [Design; 2] = [Design::Direct, Design::LinearResidual];

    pub fn is_direct(&self) -> bool {
        *self == Design::Direct
    }

    /// The name on the command line and in model files.
    pub fn name(&self) -> &'static str {
        match self {
            Design::Direct => "direct",
            Design::LinearResidual => "linear-residual",
        }
    }

    /// What `--help` says of it.
    pub fn description(&self) -> &'static str {
        match self {
            Design::Direct => "The network predicts the (standardized) target itself: the study",
            Design::LinearResidual => {
                "The network predicts the residual of the ridge baseline stored in the model file"
            }
        }
    }
}

// Older model files say `linear_residual`; they still load.
crate::named::spelled_by_name!(Design, "design", described, formerly ["linear_residual" => Design::LinearResidual]);

/// The study's batch size (it does not give one): a common choice for ~19k
/// windows that keeps ~290 updates per epoch.
pub const STUDY_BATCH_SIZE: usize = 64;
/// The smallest batch: BatchNorm needs two samples to have a variance.
pub const MIN_BATCH_SIZE: usize = 2;
/// The study's epoch budget, with early stopping.
pub const STUDY_MAX_EPOCHS: usize = 2000;
/// Epochs without a validation gain before the study's training stops.
pub const STUDY_PATIENCE: usize = 80;
/// The seed of kanodo's runs unless told otherwise.
pub const STUDY_SEED: u64 = 42;

impl TrainOptions {
    /// The study's settings, with its learning rate for this architecture
    /// (1e-3 MLP, 5e-4 KAN).
    pub fn for_architecture(architecture: &Architecture) -> TrainOptions {
        let learning_rate = match architecture {
            Architecture::Mlp(_) => 1e-3,
            Architecture::Kan(_) => 5e-4,
        };
        TrainOptions {
            learning_rate,
            batch_size: STUDY_BATCH_SIZE,
            max_epochs: STUDY_MAX_EPOCHS,
            early_stop_patience: STUDY_PATIENCE,
            early_stop_min_delta: 1e-5,
            plateau_factor: 0.5,
            plateau_patience: 20,
            plateau_threshold: 1e-4,
            min_learning_rate: 1e-5,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            seed: STUDY_SEED,
            design: Design::Direct,
            variance_nll_weight: None,
            sparsity: None,
            input_columns: None,
            augment_copies: 0,
        }
    }
}

/// Where training stands after an epoch, handed to the caller's callback
/// (which may draw a bar: see `progress::EpochBar`); the trainer draws nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochProgress {
    /// 1-based epoch just finished.
    pub epoch: usize,
    pub max_epochs: usize,
    pub train_mse: f64,
    /// Absent in a refit, which has no validation windows.
    pub val_mse: Option<f64>,
    /// Best validation MSE so far and the epoch that reached it (in a
    /// refit, infinite and the epoch just finished).
    pub best_val_mse: f64,
    pub best_epoch: usize,
    /// Learning rate for the next epoch (after the plateau step).
    pub learning_rate: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    EarlyStop,
    MaxEpochs,
    Interrupted,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    pub epoch: usize,
    /// Mean training MSE over the epoch's batches (standardized units).
    pub train_mse: f64,
    /// Absent in a refit, which has no validation windows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_mse: Option<f64>,
    /// Learning rate used during this epoch.
    pub learning_rate: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    pub epochs_run: usize,
    /// 1-based epoch whose weights were kept.
    pub best_epoch: usize,
    /// Validation MSE of the kept weights (standardized units).
    pub best_val_mse: f64,
    pub seconds: f64,
    pub stop_reason: StopReason,
    pub history: Vec<EpochRecord>,
    /// For velocity targets: the kept weights' mean squared error per body
    /// axis on the validation windows [(m/s)²], the measurement noise a
    /// filter fusing this model uses (`--fuse ekf`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_velocity_mse: Option<[f64; 3]>,
    /// For velocity targets: how much less the validation errors, sampled at
    /// the filter's update period, tell than independent ones (their
    /// integrated autocorrelation, see `fusion::measurement`); the filter's
    /// noise is `val_velocity_mse` times this.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_velocity_inflation: Option<[f64; 3]>,
    /// For velocity targets trained by `kanodo train`: the mean gyro over
    /// the still starts of the training flights [rad/s], the filter's gyro
    /// bias where a recording of the same IMU does not start still.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training_gyro_bias: Option<[f64; 3]>,
    /// With a variance head: per body axis, the factor that makes 68.27% of
    /// the validation errors fall within the head's 1σ (the head learns its
    /// errors on training windows, which are smaller than on new flights;
    /// scaled on held-out flights, the σ means what it says there).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_sigma_scale: Option<[f64; 3]>,
    /// For a model chosen by folds of whole flights (`train --cross-validate
    /// K --model-out`): what each fold chose and the rule that made the
    /// model of it. The validation figures above then come from the folds'
    /// held-out flights, `best_val_mse` being their mean.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<FoldSelection>,
    /// For velocity targets trained by `kanodo train`: the gyro
    /// calibration fitted on the training flights' ground truth, which a
    /// filter fusing this model integrates (see [`gyro`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gyro_calibration: Option<gyro::GyroFit>,
}

/// How K folds of whole flights chose a model trained on every flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FoldSelection {
    pub rule: SelectionRule,
    pub folds: Vec<FoldChoice>,
}

/// The rule that turns the folds' choices into the model, fixed before
/// anything is measured (`train --cross-validate K --fold-rule`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SelectionRule {
    /// Train on every flight for the median of the folds' selected epochs.
    #[default]
    RefitMedianEpoch,
    /// Keep the K fold models, each early-stopped on the flights it left
    /// out, and predict their mean (a deep ensemble).
    Ensemble,
}

impl SelectionRule {
    pub const ALL: [SelectionRule; 2] = [SelectionRule::RefitMedianEpoch, SelectionRule::Ensemble];

    /// The name on the command line and in model files.
    pub fn name(&self) -> &'static str {
        match self {
            SelectionRule::RefitMedianEpoch => "refit-median-epoch",
            SelectionRule::Ensemble => "ensemble",
        }
    }

    /// What `--help` says of it.
    pub fn description(&self) -> &'static str {
        match self {
            SelectionRule::RefitMedianEpoch => {
                "Train each seed again on every flight for the median of its folds' selected epochs"
            }
            SelectionRule::Ensemble => {
                "Keep each seed's K fold models as one model file that predicts their mean, its 1σ \
                 the members' spread beside their calibrated variance heads"
            }
        }
    }
}

// Model files written before the ensemble say `refit_median_epoch`; they still load.
crate::named::spelled_by_name!(SelectionRule, "fold rule", described, formerly ["refit_median_epoch" => SelectionRule::RefitMedianEpoch]);

/// One fold's choice: the flights it held out, the epoch its early
/// stopping kept and its held-out MSE there (standardized).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FoldChoice {
    pub held_out: Vec<String>,
    pub best_epoch: usize,
    pub val_mse: f64,
}

/// Adam with PyTorch's update (bias corrections folded into step and denominator).
struct Adam {
    first: Vec<Vec<f32>>,
    second: Vec<Vec<f32>>,
    steps: i32,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

impl Adam {
    fn new(model: &mut dyn Model<f32>, options: &TrainOptions) -> Adam {
        let sizes: Vec<usize> = model.parameters().iter().map(|p| p.value.len()).collect();
        Adam::for_sizes(&sizes, options)
    }

    /// An optimizer for tensors of these sizes, in this order.
    fn for_sizes(sizes: &[usize], options: &TrainOptions) -> Adam {
        Adam {
            first: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            second: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            steps: 0,
            beta1: options.adam_beta1,
            beta2: options.adam_beta2,
            eps: options.adam_eps,
        }
    }

    fn step(&mut self, model: &mut dyn Model<f32>, learning_rate: f64) {
        self.step_tensors(model.parameters().into_iter().map(|p| (p.value, p.grad)), learning_rate);
    }

    /// One update of each (values, gradients) pair, in the order `new` saw them.
    fn step_tensors<'a>(
        &mut self,
        tensors: impl Iterator<Item = (&'a mut [f32], &'a [f32])>,
        learning_rate: f64,
    ) {
        self.steps += 1;
        let correction1 = 1.0 - self.beta1.powi(self.steps);
        let correction2_sqrt = (1.0 - self.beta2.powi(self.steps)).sqrt();
        let step_size = (learning_rate / correction1) as f32;
        let (b1, b2) = (self.beta1 as f32, self.beta2 as f32);
        let (inv_c2, eps) = ((1.0 / correction2_sqrt) as f32, self.eps as f32);
        for (k, (values, grads)) in tensors.enumerate() {
            let (m, v) = (&mut self.first[k], &mut self.second[k]);
            for (((w, &g), m), v) in values.iter_mut().zip(grads).zip(m.iter_mut()).zip(v.iter_mut()) {
                *m = b1 * *m + (1.0 - b1) * g;
                *v = b2 * *v + (1.0 - b2) * g * g;
                *w -= step_size * *m / (v.sqrt() * inv_c2 + eps);
            }
        }
    }
}

/// PyTorch's ReduceLROnPlateau (mode min, relative threshold, no cooldown).
struct Plateau {
    best: f64,
    bad_epochs: usize,
}

impl Plateau {
    fn step(&mut self, val: f64, learning_rate: &mut f64, options: &TrainOptions) {
        if val < self.best * (1.0 - options.plateau_threshold) {
            self.best = val;
            self.bad_epochs = 0;
        } else {
            self.bad_epochs += 1;
        }
        if self.bad_epochs > options.plateau_patience {
            let reduced = (*learning_rate * options.plateau_factor).max(options.min_learning_rate);
            if *learning_rate - reduced > 1e-8 {
                *learning_rate = reduced;
            }
            self.bad_epochs = 0;
        }
    }
}

/// What one training run reads: the windows to learn from and to select
/// on, with the scalers fitted on the training windows.
#[derive(Clone, Copy)]
pub struct TrainingSet<'a> {
    pub train: &'a SplitWindows,
    /// The windows that select the epoch and drive the learning-rate
    /// plateau; `None` for a refit, which trains exactly `max_epochs` and
    /// keeps the last weights (the epoch count chosen elsewhere, by folds).
    pub val: Option<&'a SplitWindows>,
    pub scalers: &'a Scalers,
    /// Samples per window, for error messages.
    pub window: usize,
    /// With [`Design::LinearResidual`], the ridge whose standardized
    /// predictions are subtracted from the targets the network learns.
    pub base: Option<&'a Ridge>,
}

impl<'a> TrainingSet<'a> {
    /// One recording's training and validation windows.
    pub fn of(data: &'a Dataset) -> Result<TrainingSet<'a>> {
        let scalers = data.scalers.as_ref().context("this recording has no training windows")?;
        Ok(TrainingSet {
            train: &data.train,
            val: Some(&data.val),
            scalers,
            window: data.options.window,
            base: None,
        })
    }
}

/// Trains `model` on `data.train`, selects on `data.val`, and leaves the
/// best weights in the model (without validation windows, the last
/// epoch's); `on_epoch` hears after every epoch.
pub fn train(
    model: &mut dyn Model<f32>,
    data: TrainingSet<'_>,
    options: &TrainOptions,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> Result<TrainReport> {
    let columns = checked_columns(model, &data, options)?;
    let (x_train, y_train) = network_inputs_and_targets(data.train, data.scalers, data.base)?;
    let x_train = network_columns(x_train, columns);
    let validation = match data.val {
        Some(val) => {
            let (x_val, y_val) = network_inputs_and_targets(val, data.scalers, data.base)?;
            ensure!(!val.is_empty(), "need at least 1 validation window");
            Some((network_columns(x_val, columns), y_val))
        }
        None => None,
    };
    ensure!(x_train.nrows() >= 2, "need at least 2 training windows");

    if let Some(lambda) = options.sparsity {
        model.set_sparsity(lambda)?;
    }
    let started = Instant::now();
    let validation_view = validation.as_ref().map(|(x, y)| (x.view(), y.view()));
    let run = run_epochs(model, (x_train.view(), y_train.view()), validation_view, options, on_epoch);
    if validation.is_some() {
        model.load_tensors(&run.best_state)?;
    }
    Ok(TrainReport {
        epochs_run: run.history.len(),
        best_epoch: run.best_epoch,
        best_val_mse: run.best_val,
        seconds: started.elapsed().as_secs_f64(),
        stop_reason: run.stop_reason,
        history: run.history,
        val_velocity_mse: None,
        val_velocity_inflation: None,
        training_gyro_bias: None,
        val_sigma_scale: None,
        selection: None,
        gyro_calibration: None,
    })
}

/// Refuses options no run can use and windows the network cannot take;
/// returns the feature columns the network reads (all when `None`).
fn checked_columns<'o>(
    model: &dyn Model<f32>,
    data: &TrainingSet<'_>,
    options: &'o TrainOptions,
) -> Result<Option<&'o [usize]>> {
    ensure!(
        options.batch_size >= MIN_BATCH_SIZE,
        "--batch-size must be at least {MIN_BATCH_SIZE}, got {}",
        options.batch_size
    );
    ensure!(options.max_epochs >= 1, "--max-epochs must be at least 1, got 0");
    let inputs = model.architecture().inputs();
    let columns = options.input_columns.as_deref();
    let features = columns.map_or(data.train.features.ncols(), <[usize]>::len);
    ensure!(
        columns.is_none_or(|c| c.iter().all(|&i| i < data.train.features.ncols())),
        "the network takes feature columns {columns:?} of windows that have {}",
        data.train.features.ncols()
    );
    ensure!(
        features == inputs,
        "the {} model takes {inputs} features per window but the windows have {} (window of {} samples)",
        model.architecture().name(),
        data.train.features.ncols(),
        data.window
    );
    Ok(columns)
}

/// What the epochs left: their records, the best validation MSE, its epoch
/// and weights, and why they stopped.
struct EpochsRun {
    history: Vec<EpochRecord>,
    best_val: f64,
    best_epoch: usize,
    best_state: Vec<NamedTensor>,
    stop_reason: StopReason,
}

/// Adam over shuffled mini-batches of `train` (inputs, targets), epoch after
/// epoch until `options.max_epochs`, early stopping or an interrupt; the
/// learning rate halves on validation plateaus.
fn run_epochs(
    model: &mut dyn Model<f32>,
    (x_train, y_train): (ArrayView2<f32>, ArrayView2<f32>),
    validation: Option<(ArrayView2<f32>, ArrayView2<f32>)>,
    options: &TrainOptions,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> EpochsRun {
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut adam = Adam::new(model, options);
    let mut plateau = Plateau { best: f64::INFINITY, bad_epochs: 0 };
    let mut learning_rate = options.learning_rate;
    let mut order: Vec<usize> = (0..x_train.nrows()).collect();
    let mut run = EpochsRun {
        history: Vec::new(),
        best_val: f64::INFINITY,
        best_epoch: 0,
        best_state: model.tensors(),
        stop_reason: StopReason::MaxEpochs,
    };
    for epoch in 1..=options.max_epochs {
        if crate::interrupt::requested() {
            run.stop_reason = StopReason::Interrupted;
            break;
        }
        order.shuffle(&mut rng);
        let train_mse = run_epoch(model, &mut adam, x_train, y_train, &order, options, learning_rate);
        let val_mse = validation.map(|(x, y)| evaluate_mse(model, x, y));
        run.history.push(EpochRecord { epoch, train_mse, val_mse, learning_rate });
        match val_mse {
            Some(val) => {
                if val < run.best_val - options.early_stop_min_delta {
                    run.best_val = val;
                    run.best_epoch = epoch;
                    run.best_state = model.tensors();
                }
                plateau.step(val, &mut learning_rate, options);
            }
            // A refit keeps its last weights, taken once the loop ends.
            None => run.best_epoch = epoch,
        }
        on_epoch(&EpochProgress {
            epoch,
            max_epochs: options.max_epochs,
            train_mse,
            val_mse,
            best_val_mse: run.best_val,
            best_epoch: run.best_epoch,
            learning_rate,
        });
        if epoch - run.best_epoch >= options.early_stop_patience {
            run.stop_reason = StopReason::EarlyStop;
            break;
        }
    }
    run
}

/// The standardized features of `windows` in f32 and what the network
/// learns from them: the standardized targets, less the standardized
/// predictions of `base` when there is one (a residual network).
fn network_inputs_and_targets(
    windows: &SplitWindows,
    scalers: &Scalers,
    base: Option<&Ridge>,
) -> Result<(Array2<f32>, Array2<f32>)> {
    let targets = scalers.target.transform_f32(windows.target.view());
    let Some(ridge) = base else {
        return Ok((scalers.feature.transform_f32(windows.features.view()), targets));
    };
    // Standardized once, in f64 for the ridge; the network's f32 copy is its rounding.
    let x = scalers.feature.transform(windows.features.view());
    let linear = ridge.predict(x.view())?;
    Ok((x.mapv(|v| v as f32), targets - &linear.mapv(|v| v as f32)))
}

/// One pass over the training rows in `order`; returns the sample-weighted
/// mean batch MSE. A trailing batch of one sample is skipped, since
/// BatchNorm cannot normalise a single sample (PyTorch raises there).
fn run_epoch(
    model: &mut dyn Model<f32>,
    adam: &mut Adam,
    x: ArrayView2<f32>,
    y: ArrayView2<f32>,
    order: &[usize],
    options: &TrainOptions,
    learning_rate: f64,
) -> f64 {
    let mut total = 0.0;
    let mut seen = 0;
    for batch in order.chunks(options.batch_size).filter(|b| b.len() >= 2) {
        let xb = gather_rows(x, batch);
        let yb = gather_rows(y, batch);
        let out = model.forward(xb.view(), Mode::Train);
        let (loss, grad) = match options.variance_nll_weight {
            None => mse_loss(out.view(), yb.view()),
            Some(w) => mse_and_nll_loss(out.view(), yb.view(), w as f32),
        };
        model.zero_grad();
        model.backward(grad.view(), false);
        adam.step(model, learning_rate);
        total += f64::from(loss) * batch.len() as f64;
        seen += batch.len();
    }
    total / seen.max(1) as f64
}

/// Rows `rows` of `x`, in that order: what `x.select(Axis(0), rows)` gives,
/// row slices copied instead of ndarray 0.16's general concatenation, which
/// took about 10% of a KAN epoch.
fn gather_rows(x: ArrayView2<f32>, rows: &[usize]) -> Array2<f32> {
    let mut out = Vec::with_capacity(rows.len() * x.ncols());
    for &r in rows {
        let row = x.row(r);
        match row.as_slice() {
            Some(values) => out.extend_from_slice(values),
            None => out.extend(row.iter()),
        }
    }
    Array2::from_shape_vec((rows.len(), x.ncols()), out).expect("rows x columns values")
}

/// Seconds for each of `epochs` training epochs over (x, y) with the
/// trainer's own batching and Adam step (what `bench` measures).
pub fn time_epochs(
    model: &mut dyn Model<f32>,
    x: ArrayView2<f32>,
    y: ArrayView2<f32>,
    options: &TrainOptions,
    epochs: usize,
) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut adam = Adam::new(model, options);
    let mut order: Vec<usize> = (0..x.nrows()).collect();
    (0..epochs)
        .map(|_| {
            order.shuffle(&mut rng);
            let started = Instant::now();
            run_epoch(model, &mut adam, x, y, &order, options, options.learning_rate);
            started.elapsed().as_secs_f64()
        })
        .collect()
}

/// Predictions in evaluation mode, in bounded batches.
pub fn predict_standardized(model: &mut dyn Model<f32>, x: ArrayView2<f32>) -> Array2<f32> {
    let mut out = Array2::<f32>::zeros((x.nrows(), 0));
    let mut start = 0;
    while start < x.nrows() {
        let end = (start + EVAL_BATCH).min(x.nrows());
        let part = model.forward(x.slice(s![start..end, ..]), Mode::Eval);
        if out.ncols() != part.ncols() {
            out = Array2::zeros((x.nrows(), part.ncols()));
        }
        out.slice_mut(s![start..end, ..]).assign(&part);
        start = end;
    }
    out
}

/// Mean squared error of the predicted means in standardized units,
/// evaluation mode (a variance head's outputs are not compared).
pub fn evaluate_mse(model: &mut dyn Model<f32>, x: ArrayView2<f32>, y: ArrayView2<f32>) -> f64 {
    let pred = predict_standardized(model, x);
    let means = pred.slice(s![.., ..y.ncols()]);
    let sum: f64 = means.iter().zip(y.iter()).map(|(p, t)| f64::from(p - t).powi(2)).sum();
    sum / y.len().max(1) as f64
}

/// Predicted targets in physical units for raw feature rows: features
/// scaled in, plus `base`'s standardized prediction for a residual network,
/// targets unscaled out.
pub fn predict_targets(
    model: &mut dyn Model<f32>,
    features: ArrayView2<f64>,
    scalers: &Scalers,
    base: Option<&Ridge>,
) -> Result<Array2<f64>> {
    Ok(predict_with_sigma(model, features, scalers, base, None)?.0)
}

/// [`predict_targets`], and for a network with a variance head the 1σ of
/// each target in physical units, exp(s / 2) times the target's scale, as
/// the head predicts it (uncalibrated).
pub fn predict_with_sigma(
    model: &mut dyn Model<f32>,
    features: ArrayView2<f64>,
    scalers: &Scalers,
    base: Option<&Ridge>,
    columns: Option<&[usize]>,
) -> Result<(Array2<f64>, Option<Array2<f64>>)> {
    let targets = scalers.target.mean.len();
    // Standardized once, in f64 for a residual's ridge, as in training.
    let x = scalers.feature.transform(features);
    let net = predict_standardized(model, network_columns(x.mapv(|v| v as f32), columns).view());
    let means = net.slice(s![.., ..targets]).mapv(f64::from);
    let standardized = match base {
        Some(ridge) => ridge.predict(x.view())? + means,
        None => means,
    };
    let sigma = (net.ncols() == 2 * targets).then(|| {
        let limit = crate::models::LOG_VARIANCE_LIMIT;
        Array2::from_shape_fn((net.nrows(), targets), |(r, c)| {
            (0.5 * f64::from(net[[r, targets + c]]).clamp(-limit, limit)).exp() * scalers.target.std[c]
        })
    });
    Ok((scalers.target.inverse_f64(standardized.view()), sigma))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::dataset::{build, DatasetOptions};
    use crate::models::{Kan, KanConfig, Mlp, MlpConfig};
    use crate::recording::{GroundTruthSample, ImuSample};

    /// A recording whose displacement is a smooth function of the IMU, so a
    /// model can learn it: position integrates gyro x.
    pub(crate) fn learnable_dataset(n: usize, window: usize) -> Dataset {
        learnable_dataset_with(n, &DatasetOptions { window, ..DatasetOptions::default() })
    }

    /// [`learnable_dataset`] with its windows built as `options` say.
    pub(crate) fn learnable_dataset_with(n: usize, options: &DatasetOptions) -> Dataset {
        let mut p = 0.0;
        let mut imu = Vec::new();
        let mut gt = Vec::new();
        for i in 0..n {
            let t = i as f64 * 0.005;
            let w = (t * 1.3).sin() + 0.5 * (t * 3.7).cos();
            imu.push(ImuSample {
                t_ns: i as i64 * 5_000_000,
                gyro: [w, (t * 0.7).sin(), 0.1],
                accel: [0.2, -w, 9.81],
            });
            gt.push(GroundTruthSample {
                t_ns: i as i64 * 5_000_000,
                position: [p, 0.5 * p, -p],
                orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
                velocity: None,
                gyro_bias: None,
                accel_bias: None,
            });
            p += 0.005 * w;
        }
        build(&imu, &gt, options).unwrap()
    }

    fn small_mlp() -> Mlp<f32> {
        Mlp::new(MlpConfig { inputs: 24, hidden: vec![16, 8], outputs: 3, ..MlpConfig::default() }, 42)
            .unwrap()
    }

    fn small_kan() -> Kan<f32> {
        Kan::new(KanConfig { width: vec![24, 4, 3], ..KanConfig::default() }, 42).unwrap()
    }

    fn quick_options(model: &dyn Model<f32>, epochs: usize) -> TrainOptions {
        TrainOptions {
            max_epochs: epochs,
            batch_size: 32,
            ..TrainOptions::for_architecture(&model.architecture())
        }
    }

    #[test]
    fn training_beats_predicting_the_mean_for_both_models() {
        let data = learnable_dataset(1500, 4);
        for mut model in [Box::new(small_mlp()) as Box<dyn Model<f32>>, Box::new(small_kan())] {
            let opts = TrainOptions { learning_rate: 1e-2, ..quick_options(model.as_ref(), 30) };
            let report = train(model.as_mut(), TrainingSet::of(&data).unwrap(), &opts, &mut |_| ()).unwrap();
            assert_eq!(report.epochs_run, 30);
            assert_eq!(report.history.len(), 30);
            // Predicting the training mean scores ~1.0 in standardized units.
            assert!(
                report.best_val_mse < 0.3,
                "{} val mse {}",
                model.architecture().name(),
                report.best_val_mse
            );
            // The kept weights are the best epoch's.
            let scalers = data.scalers.as_ref().unwrap();
            let x = scalers.feature.transform_f32(data.val.features.view());
            let y = scalers.target.transform_f32(data.val.dp.view());
            let again = evaluate_mse(model.as_mut(), x.view(), y.view());
            assert!((again - report.best_val_mse).abs() < 1e-9, "{again} vs {}", report.best_val_mse);
            let dp = predict_targets(model.as_mut(), data.val.features.view(), scalers, None).unwrap();
            let rmse = ((&dp - &data.val.dp).mapv(|v| v * v).mean().unwrap()).sqrt();
            let spread = data.val.dp.std(0.0);
            assert!(rmse < spread, "metre predictions {rmse} vs spread {spread}");
        }
    }

    #[test]
    fn a_trained_models_f32_predictions_are_its_weights_in_f64() {
        // Training and prediction run in f32; the same weights in f64 say
        // what rounding costs: the predictions agree to 1e-5 of their range.
        let data = learnable_dataset(900, 4);
        let scalers = data.scalers.as_ref().unwrap();
        let x = scalers.feature.transform(data.val.features.view());
        for mut model in [Box::new(small_mlp()) as Box<dyn Model<f32>>, Box::new(small_kan())] {
            let opts = TrainOptions { learning_rate: 1e-2, ..quick_options(model.as_ref(), 3) };
            train(model.as_mut(), TrainingSet::of(&data).unwrap(), &opts, &mut |_| ()).unwrap();
            let mut wide = model.architecture().build::<f64>(0).unwrap();
            wide.load_tensors(&model.tensors()).unwrap();
            let narrow = predict_standardized(model.as_mut(), x.mapv(|v| v as f32).view());
            let exact = wide.forward(x.view(), Mode::Eval);
            let range = exact.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let worst = narrow.iter().zip(&exact).fold(0.0f64, |m, (a, b)| m.max((f64::from(*a) - b).abs()));
            let name = model.architecture().name();
            assert!(range > 0.1 && worst <= 1e-5 * range, "{name}: f32 off by {worst} of {range}");
        }
    }

    #[test]
    fn a_residual_network_is_selected_on_the_ridge_plus_its_output() {
        let data = learnable_dataset(1500, 4);
        let scalers = data.scalers.as_ref().unwrap();
        let standardized = |w: &SplitWindows| {
            (scalers.feature.transform(w.features.view()), scalers.target.transform(w.target.view()))
        };
        let ((xt, yt), (xv, yv)) = (standardized(&data.train), standardized(&data.val));
        let ridge = Ridge::fit(xt.view(), yt.view(), xv.view(), yv.view()).unwrap();
        let mut model: Box<dyn Model<f32>> = Box::new(small_mlp());
        let opts = quick_options(model.as_ref(), 5);
        let set = TrainingSet { base: Some(&ridge), ..TrainingSet::of(&data).unwrap() };
        let report = train(model.as_mut(), set, &opts, &mut |_| ()).unwrap();
        // The kept validation MSE is that of ridge + network, in standardized units.
        let pred = predict_targets(model.as_mut(), data.val.features.view(), scalers, Some(&ridge)).unwrap();
        let pred = scalers.target.transform(pred.view());
        let mse = (&pred - &yv).mapv(|v| v * v).mean().unwrap();
        assert!((mse - report.best_val_mse).abs() < 1e-5, "{mse} vs {}", report.best_val_mse);
        // Without the ridge the same network is far off: the base is really used.
        let alone = predict_targets(model.as_mut(), data.val.features.view(), scalers, None).unwrap();
        let alone = (&scalers.target.transform(alone.view()) - &yv).mapv(|v| v * v).mean().unwrap();
        assert!(alone > mse + 0.1, "network alone {alone} vs with its base {mse}");
    }

    #[test]
    fn training_is_bit_identical_across_runs_and_thread_counts() {
        // Study-sized layers; the KAN's parallel passes themselves are pinned by
        // `kan::tests::parallel_passes_give_the_same_bits_on_one_and_two_threads`.
        let data = learnable_dataset(1200, 10);
        let run = |threads: usize, kan: bool| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut model: Box<dyn Model<f32>> = if kan {
                    Box::new(
                        Kan::new(KanConfig { width: vec![60, 7, 3], ..KanConfig::default() }, 42).unwrap(),
                    )
                } else {
                    Box::new(
                        Mlp::new(MlpConfig { inputs: 60, hidden: vec![16, 8], ..MlpConfig::default() }, 42)
                            .unwrap(),
                    )
                };
                let opts = TrainOptions { batch_size: 64, ..quick_options(model.as_ref(), 3) };
                train(model.as_mut(), TrainingSet::of(&data).unwrap(), &opts, &mut |_| ()).unwrap();
                model.tensors()
            })
        };
        for kan in [false, true] {
            let one = run(1, kan);
            assert_eq!(one, run(1, kan), "same thread count, kan={kan}");
            assert_eq!(one, run(2, kan), "1 vs 2 threads, kan={kan}");
        }
    }

    #[test]
    fn a_refit_trains_exactly_its_epochs_and_keeps_the_last_weights() {
        let data = learnable_dataset(1200, 4);
        let run = |validated: bool| {
            let mut model: Box<dyn Model<f32>> = Box::new(small_kan());
            // Every epoch counts as a gain, so selection keeps the last epoch too.
            let opts =
                TrainOptions { early_stop_min_delta: f64::NEG_INFINITY, ..quick_options(model.as_ref(), 4) };
            let set = TrainingSet::of(&data).unwrap();
            let set = if validated { set } else { TrainingSet { val: None, ..set } };
            let report = train(model.as_mut(), set, &opts, &mut |_| ()).unwrap();
            (model.tensors(), report)
        };
        let (selected, validated) = run(true);
        let (refit, report) = run(false);
        assert_eq!(validated.best_epoch, 4);
        assert_eq!(refit, selected, "the same epochs, without validation");
        assert_eq!((report.epochs_run, report.best_epoch, report.stop_reason), (4, 4, StopReason::MaxEpochs));
        assert!(report.history.iter().all(|e| e.val_mse.is_none()));
    }

    #[test]
    fn early_stopping_and_plateau_follow_their_patience() {
        let opts = TrainOptions::for_architecture(&Architecture::Mlp(MlpConfig::default()));
        let mut plateau = Plateau { best: f64::INFINITY, bad_epochs: 0 };
        let mut lr = 1e-3;
        plateau.step(1.0, &mut lr, &opts);
        // Within the relative threshold is not an improvement.
        for _ in 0..20 {
            plateau.step(0.99995, &mut lr, &opts);
        }
        assert_eq!(lr, 1e-3, "patience 20 not yet exceeded");
        plateau.step(0.99995, &mut lr, &opts);
        assert_eq!(lr, 5e-4);
        let mut lr = 1.5e-5;
        let mut p = Plateau { best: 1.0, bad_epochs: 21 };
        p.step(2.0, &mut lr, &opts);
        assert_eq!(lr, 1e-5, "clamped at min lr");
        // PyTorch's rules at their edges: a value exactly at the relative
        // threshold is no improvement (`a < best * (1 - threshold)`), and a
        // reduction of at most its eps (1e-8) is not made.
        let mut p = Plateau { best: 2.0, bad_epochs: 0 };
        let mut lr = 1e-3;
        p.step(2.0 * (1.0 - opts.plateau_threshold), &mut lr, &opts);
        assert_eq!((p.best, p.bad_epochs), (2.0, 1), "on the threshold");
        let mut lr = opts.min_learning_rate + 5e-9;
        let mut p = Plateau { best: 1.0, bad_epochs: opts.plateau_patience };
        p.step(2.0, &mut lr, &opts);
        assert_eq!(lr, opts.min_learning_rate + 5e-9, "a step under eps is not taken");
        assert_eq!(p.bad_epochs, 0, "patience starts again either way");
        // Nor one of exactly eps: 2e-8 halved is 1e-8 and the step 1e-8, exactly.
        let floorless = TrainOptions { min_learning_rate: 0.0, ..opts.clone() };
        let (mut lr, mut p) = (2e-8, Plateau { best: 1.0, bad_epochs: opts.plateau_patience });
        p.step(2.0, &mut lr, &floorless);
        assert_eq!(lr, 2e-8, "a step of exactly eps is not taken");

        // A model that cannot improve stops after `early_stop_patience` epochs.
        let data = learnable_dataset(600, 4);
        let mut model = small_kan();
        let opts = TrainOptions { learning_rate: 0.0, early_stop_patience: 3, ..quick_options(&model, 50) };
        let mut heard = Vec::new();
        let report =
            train(&mut model, TrainingSet::of(&data).unwrap(), &opts, &mut |p| heard.push(*p)).unwrap();
        assert_eq!((report.best_epoch, report.epochs_run, report.stop_reason), (1, 4, StopReason::EarlyStop));
        // The callback hears every epoch the report records, as it records it.
        assert_eq!(heard.len(), report.history.len());
        for (p, record) in heard.iter().zip(&report.history) {
            assert_eq!(
                (p.epoch, p.max_epochs, p.train_mse, p.val_mse),
                (record.epoch, 50, record.train_mse, record.val_mse)
            );
            assert_eq!((p.best_epoch, p.best_val_mse), (1, report.best_val_mse));
        }
    }

    #[test]
    fn gathered_rows_are_ndarray_selects_in_both_layouts() {
        use ndarray::Axis;
        let x = Array2::from_shape_fn((9, 5), |(r, c)| (r * 10 + c) as f32);
        let rows = [7, 0, 7, 3];
        assert_eq!(gather_rows(x.view(), &rows), x.select(Axis(0), &rows));
        // A transposed view has no contiguous rows: the element-wise path.
        let t = x.t();
        assert_eq!(gather_rows(t, &[4, 1]), t.select(Axis(0), &[4, 1]));
    }

    #[test]
    fn a_model_of_another_window_width_is_a_clear_error() {
        let data = learnable_dataset(600, 4);
        let mut model = Kan::<f32>::new(KanConfig::default(), 1).unwrap();
        let opts = quick_options(&model, 1);
        let err =
            train(&mut model, TrainingSet::of(&data).unwrap(), &opts, &mut |_| ()).unwrap_err().to_string();
        assert!(err.contains("takes 60 features") && err.contains("have 24"), "{err}");
    }

    #[test]
    fn adams_eps_is_added_to_the_root_of_the_second_moment() {
        // At the first step m̂ = g and √v̂ = |g|, so the update is lr g / (|g| + eps):
        // for gradients far below eps, a tenth and a half of lr.
        let options = TrainOptions::for_architecture(&Architecture::Mlp(MlpConfig::default()));
        assert_eq!(options.adam_eps, 1e-8);
        let mut adam = Adam::for_sizes(&[2], &options);
        let mut values = [0.0f32; 2];
        let grads = [1e-9f32, -1e-8];
        adam.step_tensors(std::iter::once((&mut values[..], &grads[..])), 1.0);
        for (w, want) in values.iter().zip([-1.0 / 11.0, 0.5]) {
            // f32 arithmetic: a few parts in a million.
            assert!((f64::from(*w) - want).abs() < 1e-5, "{w} vs {want}");
        }
    }

    #[test]
    fn adam_follows_pytorch_over_twenty_steps() {
        // fixtures/reference/adam.json, from scripts/reference/make_adam.py:
        // torch.optim.Adam on two tensors, gradients of every size and sign.
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/reference/adam.json");
        let fixture: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let floats = |v: &serde_json::Value| -> Vec<Vec<f32>> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|t| t.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect())
                .collect()
        };
        let betas = &fixture["betas"];
        let options = TrainOptions {
            adam_beta1: betas[0].as_f64().unwrap(),
            adam_beta2: betas[1].as_f64().unwrap(),
            adam_eps: fixture["eps"].as_f64().unwrap(),
            ..TrainOptions::for_architecture(&Architecture::Mlp(MlpConfig::default()))
        };
        assert_eq!((options.adam_beta1, options.adam_beta2), (0.9, 0.999), "the study's betas");
        let mut values = floats(&fixture["initial"]);
        let mut adam = Adam::for_sizes(&values.iter().map(Vec::len).collect::<Vec<_>>(), &options);
        let learning_rate = fixture["learning_rate"].as_f64().unwrap();
        for (step, record) in fixture["steps"].as_array().unwrap().iter().enumerate() {
            let grads = floats(&record["grads"]);
            adam.step_tensors(
                values.iter_mut().map(Vec::as_mut_slice).zip(grads.iter().map(Vec::as_slice)),
                learning_rate,
            );
            for (ours, theirs) in values.iter().flatten().zip(floats(&record["after"]).iter().flatten()) {
                assert!((ours - theirs).abs() <= 2e-6, "step {}: {ours} vs PyTorch's {theirs}", step + 1);
            }
        }
    }
}
