//! `kanodo evaluate`: read IMU and ground truth back from the MCAP, build the
//! windows, train (or load) each model, predict dp for every window, compute
//! trajectories, drift and baselines on the test split, and write all of it
//! back into the file with a summary.

use crate::dataset::{
    self, Dataset, DatasetOptions, FeatureSet, Scalers, SplitPlan, SplitPrediction, SplitWindows,
};
use crate::eval::{self, Baseline, Integration, ModeMetrics, TestWindows, Trajectory};
use crate::log::{self, Annotations};
use crate::models::{Architecture, KanConfig, MlpConfig, Ridge};
use crate::report::{
    BaselineSummary, ModelSummary, ParamCounts, SeedRun, SplineInput, SplinePanel, Splits, Summary,
    TrainingSummary, CHANNEL_NAMES, SPLINES_NAME, SUMMARY_FORMAT, SUMMARY_NAME,
};
use crate::train::{self, Design, StoredBaselines, TrainOptions, TrainedModel, TrainingSet};
use anyhow::{bail, ensure, Context, Result};
use ndarray::Array2;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Every topic evaluate writes starts with this.
pub const TOPIC_ROOT: &str = "/kanodo";
/// Identity orientation (x, y, z, w): the models estimate position only.
const NO_ROTATION: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

/// The models kanodo knows, by name.
pub const MODEL_NAMES: [&str; 2] = ["mlp", "kan"];

pub struct EvaluateOptions {
    pub input: PathBuf,
    /// Write an annotated copy here instead of updating `input` in place.
    pub output: Option<PathBuf>,
    /// `mlp`, `kan`, or both.
    pub models: Vec<String>,
    pub weights: Option<PathBuf>,
    pub save_model: Option<PathBuf>,
    pub dataset: DatasetOptions,
    /// Which windows are the test: the study's tail, or the whole file.
    pub split: EvalSplit,
    /// Batch size, epoch cap and design of models trained here (a loaded
    /// model keeps its own).
    pub training: TrainChoices,
    /// One training (or one saved model, see [`seeded_path`]) per seed.
    pub seeds: Vec<u64>,
    pub quiet: bool,
}

/// What `evaluate` tests on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalSplit {
    /// The study's chronological split; models are trained on the rest.
    Test,
    /// The whole file is one test sequence; models come from `--weights`.
    All,
}

/// The model file of one seed: `path` itself for a single seed, else
/// `<stem>.seed<N>.json` beside it (what `train --seeds` writes).
pub fn seeded_path(path: &Path, seed: u64, seeds: usize) -> PathBuf {
    if seeds <= 1 {
        return path.to_path_buf();
    }
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!("{stem}.seed{seed}.json"))
}

/// The windows of one recording with everything the metrics need, built once
/// and shared by every model and baseline (and by every cell of `ablate`).
pub(crate) struct Prepared {
    sequence: String,
    pub(crate) data: Dataset,
    dp_test: Vec<[f64; 3]>,
    /// True position of each aligned sample.
    positions: Vec<[f64; 3]>,
    /// Timestamp of each aligned sample.
    t_ns: Vec<i64>,
    /// The linear and mean baselines with the scalers they were fitted
    /// with: this recording's training windows, or a loaded model's.
    fitted: Option<(StoredBaselines, Scalers)>,
}

impl Prepared {
    pub(crate) fn test_windows(&self) -> Result<TestWindows<'_>> {
        TestWindows::new(
            &self.data.test.start,
            &self.positions,
            &self.dp_test,
            self.data.options.window,
            self.data.options.rate_hz,
        )
    }

    /// Timestamp of the last sample of each window (when its dp is known).
    fn window_end_times(&self, starts: &[usize]) -> Vec<i64> {
        let last = self.data.options.window - 1;
        starts.iter().map(|&s| self.t_ns[s + last]).collect()
    }
}

/// [`prepare_split`] with the study's split, on a recording already read from `path`.
pub(crate) fn prepare_recording(
    logged: &log::LoggedRecording,
    path: &Path,
    options: &DatasetOptions,
) -> Result<Prepared> {
    prepare_split(logged, path, options, SplitPlan::Study)
}

/// Builds the windows of a recording read from `path`, split by `plan`, and
/// fits the linear baseline on its training windows if it has any.
pub(crate) fn prepare_split(
    logged: &log::LoggedRecording,
    path: &Path,
    options: &DatasetOptions,
    plan: SplitPlan,
) -> Result<Prepared> {
    if logged.imu.is_empty() {
        bail!("{} has no IMU messages on {} (convert a recording first)", path.display(), log::topics::IMU);
    }
    if logged.ground_truth.is_empty() {
        bail!(
            "{} has no ground truth on {} (convert with --groundtruth FILE)",
            path.display(),
            log::topics::GROUND_TRUTH_POSE
        );
    }
    let data = dataset::build_split(&logged.imu, &logged.ground_truth, options, plan)
        .with_context(|| format!("building windows from {}", path.display()))?;
    let dp_test = eval::rows_from_array(data.test.dp.view())?;
    let positions = data.aligned.positions();
    let t_ns = data.aligned.rows.iter().map(|r| r.imu.t_ns).collect();
    let sequence = logged
        .sequence
        .clone()
        .unwrap_or_else(|| path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
    let fitted = match &data.scalers {
        Some(scalers) => Some((fit_baselines(TrainingSet::of(&data)?)?, scalers.clone())),
        None => None,
    };
    Ok(Prepared { sequence, data, dp_test, positions, t_ns, fitted })
}

/// The linear and mean baselines on a training set's windows.
pub fn fit_baselines(data: TrainingSet<'_>) -> Result<StoredBaselines> {
    let scale = |w: &SplitWindows| {
        (data.scalers.feature.transform(w.features.view()), data.scalers.target.transform(w.target.view()))
    };
    let (x_train, y_train) = scale(data.train);
    let (x_val, y_val) = scale(data.val);
    let linear = Ridge::fit(x_train.view(), y_train.view(), x_val.view(), y_val.view())
        .context("fitting the linear baseline")?;
    let training_mean_dp = eval::mean_displacement(&eval::rows_from_array(data.train.dp.view())?)?;
    Ok(StoredBaselines { linear, training_mean_dp })
}

/// The linear baseline's predictions for a split.
fn predict_linear(ridge: &Ridge, scalers: &Scalers, windows: &SplitWindows) -> Result<SplitPrediction> {
    windows.predict(|rows| {
        let y = ridge.predict(scalers.feature.transform(rows).view())?;
        Ok(scalers.target.inverse_f64(y.view()))
    })
}

/// The study's architectures, with the input layer sized for `features`
/// (6 channels x W samples; 60 for the study's W = 10).
fn architecture(name: &str, features: usize) -> Result<Architecture> {
    match name {
        "mlp" => Ok(Architecture::Mlp(MlpConfig { inputs: features, ..MlpConfig::default() })),
        "kan" => {
            let mut config = KanConfig::default();
            config.width[0] = features;
            Ok(Architecture::Kan(config))
        }
        other => bail!("unknown model {other:?} (known: {})", MODEL_NAMES.join(", ")),
    }
}

/// Loads a model file and checks it was trained on windows built like `options`.
pub fn load_matching(path: &Path, name: &str, options: &DatasetOptions) -> Result<TrainedModel> {
    let model = TrainedModel::load_kind(path, name)?;
    if let Some(mismatch) = options.mismatch(&model.dataset) {
        bail!(
            "{}: the model was trained with other settings than given ({mismatch}; model vs options)",
            path.display()
        );
    }
    Ok(model)
}

/// What a command line may change of the study's training options.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrainChoices {
    pub batch_size: Option<usize>,
    pub max_epochs: Option<usize>,
    pub design: Design,
}

/// Trains a fresh model of `name` with `seed` on a training set; `baselines`
/// are the ones fitted on the same set (once for every seed: they do not
/// depend on it), stored in the model file and, for the residual design, the
/// network's base.
pub fn train_model(
    name: &str,
    data: TrainingSet<'_>,
    dataset: &DatasetOptions,
    choices: TrainChoices,
    baselines: &StoredBaselines,
    seed: u64,
    quiet: bool,
) -> Result<TrainedModel> {
    let arch = architecture(name, data.train.features.ncols())?;
    let mut options = TrainOptions::for_architecture(&arch);
    options.seed = seed;
    options.design = choices.design;
    if let Some(b) = choices.batch_size {
        options.batch_size = b;
    }
    if let Some(e) = choices.max_epochs {
        options.max_epochs = e;
    }
    let mut model = arch.build::<f32>(seed)?;
    let bar = crate::progress::EpochBar::new(arch.name(), options.max_epochs, quiet);
    let base = match choices.design {
        Design::Direct => None,
        Design::LinearResidual => Some(&baselines.linear),
    };
    let report = train::train(model.as_mut(), TrainingSet { base, ..data }, &options, &mut |p| bar.show(p))?;
    crate::interrupt::check()?;
    Ok(TrainedModel {
        model,
        scalers: data.scalers.clone(),
        dataset: dataset.clone(),
        training: options,
        report,
        baselines: Some(baselines.clone()),
    })
}

/// Trains a fresh model with the first seed, or loads `weights` and checks
/// it fits these windows.
pub(crate) fn obtain_model(
    name: &str,
    prepared: &Prepared,
    opts: &EvaluateOptions,
) -> Result<(TrainedModel, bool)> {
    let seed = opts.seeds.first().copied().context("no seed given")?;
    obtain_seeded(name, prepared, opts, seed)
}

fn obtain_seeded(
    name: &str,
    prepared: &Prepared,
    opts: &EvaluateOptions,
    seed: u64,
) -> Result<(TrainedModel, bool)> {
    if let Some(path) = &opts.weights {
        let path = seeded_path(path, seed, opts.seeds.len());
        return Ok((load_matching(&path, name, &prepared.data.options)?, false));
    }
    let data = TrainingSet::of(&prepared.data)?;
    let (baselines, _) = prepared.fitted.as_ref().context("no training windows to fit the baselines on")?;
    let model = train_model(name, data, &prepared.data.options, opts.training, baselines, seed, opts.quiet)?;
    Ok((model, true))
}

/// Writes the dp series, trajectories and drift of one predictor under `prefix`.
fn annotate_predictor(
    ann: &mut Annotations,
    prefix: &str,
    prepared: &Prepared,
    dp_pred_test: &[[f64; 3]],
) -> Result<()> {
    let windows = prepared.test_windows()?;
    let ends = prepared.window_end_times(windows.starts());
    ann.scalars(&format!("{prefix}/dp_pred"), series(&ends, dp_pred_test));
    let errors = eval::step_errors(&windows, dp_pred_test)?;
    ann.scalars(
        &format!("{prefix}/dp_error"),
        ends.iter().zip(&errors).map(|(&t, &e)| (t, vec![e])).collect(),
    );
    for integration in Integration::ALL {
        let traj = eval::trajectory(&windows, dp_pred_test, integration)?;
        let mode = integration_name(integration);
        let times: Vec<i64> = traj.sample_indices.iter().map(|&i| prepared.t_ns[i]).collect();
        ann.scalars(
            &format!("{prefix}/drift/{mode}"),
            times.iter().zip(&traj.drift_m).map(|(&t, &d)| (t, vec![d])).collect(),
        );
        if integration == Integration::Chained {
            annotate_trajectory(ann, prefix, &times, &traj);
        }
    }
    Ok(())
}

fn annotate_trajectory(ann: &mut Annotations, prefix: &str, times: &[i64], traj: &Trajectory) {
    let frame = log::frames::WORLD;
    let poses: Vec<(i64, [f64; 3], [f64; 4])> =
        times.iter().zip(&traj.estimated).map(|(&t, &p)| (t, p, NO_ROTATION)).collect();
    ann.poses(&format!("{prefix}/pose"), frame, poses.clone());
    let child = prefix.trim_start_matches('/').replace('/', "_");
    ann.transforms(&format!("{prefix}/tf"), frame, &child, poses);
    // The whole path at the start of the test split, so a 3D view shows the
    // line from the moment playback reaches the test part.
    let path = traj.estimated.iter().map(|&p| (p, NO_ROTATION)).collect();
    ann.path(&format!("{prefix}/trajectory"), frame, times[0], path);
}

fn integration_name(integration: Integration) -> &'static str {
    match integration {
        Integration::Chained => "chained",
        Integration::Overlapping => "overlapping",
    }
}

fn series(times: &[i64], rows: &[[f64; 3]]) -> Vec<(i64, Vec<f64>)> {
    times.iter().zip(rows).map(|(&t, r)| (t, r.to_vec())).collect()
}

/// What the ground-truth side of the plots needs once per file.
fn annotate_ground_truth(ann: &mut Annotations, prepared: &Prepared) -> Result<()> {
    let windows = prepared.test_windows()?;
    let ends = prepared.window_end_times(windows.starts());
    let prefix = format!("{TOPIC_ROOT}/groundtruth");
    ann.scalars(&format!("{prefix}/dp"), series(&ends, &prepared.dp_test));
    // True dp of the training and validation windows, beside `dp_pred_train`/`_val`.
    for (split, split_windows) in [("train", &prepared.data.train), ("val", &prepared.data.val)] {
        if split_windows.is_empty() {
            continue;
        }
        let dp = eval::rows_from_array(split_windows.dp.view())?;
        ann.scalars(
            &format!("{prefix}/dp_{split}"),
            series(&prepared.window_end_times(&split_windows.start), &dp),
        );
    }
    // The perfect-prediction trajectory is the true chain: the reference line in 3D.
    let truth = eval::trajectory(&windows, &prepared.dp_test, Integration::Chained)?;
    let times: Vec<i64> = truth.sample_indices.iter().map(|&i| prepared.t_ns[i]).collect();
    let path = truth.truth.iter().map(|&p| (p, NO_ROTATION)).collect();
    ann.path(&format!("{prefix}/trajectory"), log::frames::WORLD, times[0], path);
    Ok(())
}

/// A baseline and its predictions for the test windows.
pub(crate) type NamedPrediction = (Baseline, Prediction);

/// A predictor's test-window output as the metrics take it.
pub(crate) struct Prediction {
    pub(crate) dp: Vec<[f64; 3]>,
    /// Body velocity at each window's last sample (velocity targets).
    pub(crate) velocity: Option<Array2<f64>>,
}

impl Prediction {
    fn of(split: SplitPrediction) -> Result<Prediction> {
        Ok(Prediction { dp: eval::rows_from_array(split.dp.view())?, velocity: split.velocity })
    }
}

/// The baselines' predictions on the test windows, in `Baseline::ALL` order
/// (mean and linear only when they were fitted: on this recording's training
/// windows, or stored in a loaded model).
pub(crate) fn baseline_predictions(prepared: &Prepared) -> Result<Vec<NamedPrediction>> {
    let windows = prepared.test_windows()?;
    let test = &prepared.data.test;
    let velocity_zero = test.velocity_rows.as_ref().map(|_| Array2::zeros((test.len(), 3)));
    let mut out = Vec::new();
    for baseline in Baseline::ALL {
        let prediction = match (baseline, &prepared.fitted) {
            (Baseline::Zero, _) => {
                Prediction { dp: eval::zero_motion(&windows), velocity: velocity_zero.clone() }
            }
            (Baseline::Mean, Some((stored, _))) => {
                Prediction { dp: vec![stored.training_mean_dp; windows.len()], velocity: None }
            }
            (Baseline::DeadReckoning, _) => Prediction {
                dp: eval::dead_reckoning(
                    &windows,
                    &prepared.data.aligned.imu(),
                    &prepared.data.aligned.ground_truth(),
                )?,
                velocity: None,
            },
            (Baseline::Linear, Some((stored, scalers))) => {
                Prediction::of(predict_linear(&stored.linear, scalers, test)?)?
            }
            (Baseline::Mean | Baseline::Linear, None) => continue,
        };
        out.push((baseline, prediction));
    }
    Ok(out)
}

/// Metrics of one predictor on the test windows, with the velocity error
/// for velocity targets.
fn metrics_of(prepared: &Prepared, prediction: &Prediction) -> Result<ModeMetrics> {
    let mut metrics = eval::evaluate(&prepared.test_windows()?, &prediction.dp)?;
    if let Some(velocity) = &prediction.velocity {
        metrics.velocity_rmse_mps =
            Some(eval::velocity_rmse(velocity.view(), prepared.data.test.target.view())?);
    }
    Ok(metrics)
}

/// A baseline's summary row, with the note a reader needs to judge it.
pub(crate) fn baseline_summary(
    prepared: &Prepared,
    baseline: Baseline,
    prediction: &Prediction,
) -> Result<BaselineSummary> {
    let without_biases = prepared
        .data
        .aligned
        .rows
        .iter()
        .all(|r| r.truth.gyro_bias.is_none() || r.truth.accel_bias.is_none());
    let note = match baseline {
        Baseline::DeadReckoning if without_biases => Some(
            "the ground truth carries no IMU bias estimates (e.g. a TUM file), so the raw IMU is integrated and drifts within seconds".to_string(),
        ),
        Baseline::Linear => prepared.fitted.as_ref().map(|(stored, _)| {
            format!(
                "ridge regression on the models' features and targets, penalty {:.3e} chosen on validation",
                stored.linear.lambda
            )
        }),
        Baseline::Zero | Baseline::Mean | Baseline::DeadReckoning => None,
    };
    Ok(BaselineSummary {
        name: baseline.name().to_string(),
        metrics: metrics_of(prepared, prediction)?,
        note,
    })
}

/// The baselines of the protocol, on the same test windows.
fn baselines(prepared: &Prepared, ann: &mut Annotations) -> Result<Vec<BaselineSummary>> {
    let mut out = Vec::new();
    for (baseline, prediction) in baseline_predictions(prepared)? {
        annotate_predictor(
            ann,
            &format!("{TOPIC_ROOT}/baseline/{}", baseline.name()),
            prepared,
            &prediction.dp,
        )?;
        out.push(baseline_summary(prepared, baseline, &prediction)?);
    }
    Ok(out)
}

fn protocol_name(prepared: &Prepared) -> String {
    serde_json::to_value(prepared.data.options.alignment)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// Reads the summary evaluate stored in a file earlier, if any.
pub fn stored_summary(path: &Path) -> Result<Option<Summary>> {
    let Some(summary) = log::read_json_document::<Summary>(path, SUMMARY_NAME)? else {
        return Ok(None);
    };
    ensure!(
        summary.format == SUMMARY_FORMAT,
        "{}: summary format {} (this kanodo reads {SUMMARY_FORMAT}); run evaluate again",
        path.display(),
        summary.format
    );
    Ok(Some(summary))
}

pub fn evaluate(opts: &EvaluateOptions) -> Result<Summary> {
    ensure!(!opts.models.is_empty(), "no model selected");
    ensure!(!opts.seeds.is_empty(), "no seed given");
    ensure!(
        opts.weights.is_none() || opts.models.len() == 1,
        "--weights holds one model: pick it with --model mlp or --model kan"
    );
    ensure!(
        opts.save_model.is_none() || opts.models.len() == 1,
        "--save-model writes one model: pick it with --model mlp or --model kan"
    );
    let output = opts.output.as_deref().unwrap_or(&opts.input);
    // Held from the first read to the rename, so a concurrent evaluate waits
    // and then merges with this one's results instead of dropping them.
    let _writing = crate::atomic::lock_destination(output)?;
    let plan = match opts.split {
        EvalSplit::Test => SplitPlan::Study,
        EvalSplit::All => {
            ensure!(
                opts.weights.is_some(),
                "--split all tests on the whole file: give the model with --weights"
            );
            SplitPlan::TestOnly
        }
    };
    let mut prepared = prepare_split(&log::read_recording(&opts.input)?, &opts.input, &opts.dataset, plan)?;
    // Every seed's model, loaded or trained, before any baseline: a loaded
    // model brings the baselines fitted on its own training windows.
    let mut runs = Vec::new();
    for name in &opts.models {
        for &seed in &opts.seeds {
            runs.push((name, seed, obtain_seeded(name, &prepared, opts, seed)?));
        }
    }
    if opts.weights.is_some() {
        // One --weights model (checked above); its first seed's baselines stand for all.
        let (_, _, (model, _)) = &runs[0];
        let stored = model.baselines.clone().with_context(|| {
            format!(
                "{}: the model file holds no fitted baselines (saved by an older kanodo); train it again",
                opts.weights.as_ref().map(|p| p.display().to_string()).unwrap_or_default()
            )
        });
        match (stored, plan) {
            (Ok(stored), _) => prepared.fitted = Some((stored, model.scalers.clone())),
            (Err(err), SplitPlan::TestOnly) => return Err(err),
            (Err(_), _) => {}
        }
    }
    let mut ann = Annotations::new();
    annotate_ground_truth(&mut ann, &prepared)?;
    let baselines = baselines(&prepared, &mut ann)?;
    let options = &prepared.data.options;
    let mut summary = Summary {
        format: SUMMARY_FORMAT,
        sequence: prepared.sequence.clone(),
        protocol: protocol_name(&prepared),
        window: options.window,
        rate_hz: options.rate_hz,
        features: options.features,
        target: options.target,
        history_ms: (options.features == FeatureSet::BodyHistory).then_some(options.history_ms),
        ground_truth_attitude: options.features.needs_attitude() || !options.target.is_world_dp(),
        splits: Splits {
            train_windows: prepared.data.train.len(),
            val_windows: prepared.data.val.len(),
            test_windows: prepared.data.test.len(),
        },
        models: Vec::new(),
        baselines,
    };
    // Earlier models stay in the summary when they were evaluated on the same
    // windows; otherwise their annotations go too.
    let mut replace: Vec<String> =
        ["groundtruth", "baseline", "summary"].iter().map(|p| format!("{TOPIC_ROOT}/{p}")).collect();
    match stored_summary(&opts.input)? {
        Some(old) if old.same_protocol(&summary) => summary.models = old.models,
        Some(_) => replace = vec![format!("{TOPIC_ROOT}/")],
        None => {}
    }

    for name in &opts.models {
        let mut seed_runs = Vec::new();
        for (run_name, seed, (model, trained_here)) in runs.iter_mut() {
            if *run_name != name {
                continue;
            }
            let prediction = Prediction::of(model.predict(&prepared.data.test)?)?;
            let metrics = metrics_of(&prepared, &prediction)?;
            if seed_runs.is_empty() {
                // The first seed's model is the one annotated and attached.
                annotate_model(&mut ann, name, &prepared, model, &prediction)?;
            }
            if let Some(path) = &opts.save_model {
                model.save(&seeded_path(path, *seed, opts.seeds.len()))?;
            }
            let r = &model.report;
            let training = TrainingSummary {
                epochs: r.epochs_run,
                best_epoch: r.best_epoch,
                best_val_mse: r.best_val_mse,
                seconds: r.seconds,
                trained_here: *trained_here,
            };
            let counts = model.parameter_counts();
            let params =
                ParamCounts { trainable: counts.trainable, pykan_equivalent: counts.pykan_equivalent };
            seed_runs.push((params, SeedRun { seed: *seed, metrics, training }));
        }
        let (params, first) = seed_runs[0].clone();
        let seeds: Vec<SeedRun> = seed_runs.into_iter().map(|(_, run)| run).collect();
        let all: Vec<ModeMetrics> = seeds.iter().map(|r| r.metrics).collect();
        summary.upsert_model(ModelSummary {
            name: name.clone(),
            params,
            training: first.training,
            metrics: ModeMetrics::mean(&all),
            seeds: if seeds.len() > 1 { seeds } else { Vec::new() },
        });
        replace.push(format!("{TOPIC_ROOT}/{name}/"));
    }

    let t0 = prepared.t_ns[0];
    ann.json_document(SUMMARY_NAME, t0, &summary)?;
    ann.log_text(&format!("{TOPIC_ROOT}/summary"), t0, "kanodo", &summary.table());
    log::annotate(&opts.input, output, &replace, &ann)?;
    Ok(summary)
}

/// Everything one model writes into the file: its dp series, trajectories,
/// drift, the other splits' dp, its splines and the model file itself.
fn annotate_model(
    ann: &mut Annotations,
    name: &str,
    prepared: &Prepared,
    model: &mut TrainedModel,
    prediction: &Prediction,
) -> Result<()> {
    let prefix = format!("{TOPIC_ROOT}/{name}");
    annotate_predictor(ann, &prefix, prepared, &prediction.dp)?;
    annotate_all_splits(ann, &prefix, prepared, model)?;
    if let Some(panel) = spline_panel(model, prepared) {
        annotate_splines(ann, &prefix, prepared.t_ns[0], &panel)?;
    }
    ann.attachment(
        &format!("kanodo.{name}.model.json"),
        "application/json",
        prepared.t_ns[0],
        model.to_json()?.into_bytes(),
    );
    Ok(())
}

/// Predicted dp for the training and validation windows too, so a plot shows
/// how the model fits the data it learned from next to the test part.
fn annotate_all_splits(
    ann: &mut Annotations,
    prefix: &str,
    prepared: &Prepared,
    model: &mut TrainedModel,
) -> Result<()> {
    for (split, windows) in [("train", &prepared.data.train), ("val", &prepared.data.val)] {
        if windows.is_empty() {
            continue;
        }
        let dp = eval::rows_from_array(model.predict_dp(windows)?.view())?;
        let ends = prepared.window_end_times(&windows.start);
        ann.scalars(&format!("{prefix}/dp_pred_{split}"), series(&ends, &dp));
    }
    Ok(())
}

/// Points of the spline grid, over the standardized inputs' usual range.
const SPLINE_GRID_POINTS: usize = 121;
const SPLINE_GRID_RANGE: f64 = 3.0;
/// Training windows used for the importance scores (evenly spaced).
const IMPORTANCE_WINDOWS: usize = 2_000;

/// The first-layer edge functions of a model that has them (the KAN).
fn spline_panel(model: &TrainedModel, prepared: &Prepared) -> Option<SplinePanel> {
    let x: Vec<f64> = (0..SPLINE_GRID_POINTS)
        .map(|n| -SPLINE_GRID_RANGE + 2.0 * SPLINE_GRID_RANGE * n as f64 / (SPLINE_GRID_POINTS - 1) as f64)
        .collect();
    let curves = model.model.edge_functions(0, &x)?;
    // Importance over the windows the model learned from, or, for a file it
    // only tests on, over those.
    let data = &prepared.data;
    let seen = if data.train.is_empty() { &data.test } else { &data.train };
    let train = model.scalers.feature.transform_f32(seen.features.view());
    let step = (train.nrows() / IMPORTANCE_WINDOWS).max(1);
    let sampled = train.slice(ndarray::s![..;step, ..]).mapv(f64::from);
    let activations = model.model.edge_activations(0, sampled.view())?;
    let (_, outputs, _) = curves.dim();
    // The window's samples; attitude and history inputs are not samples.
    let inputs = (0..CHANNEL_NAMES.len() * prepared.data.options.window)
        .map(|i| {
            // Mean |phi| over the sampled windows, summed over the node's edges.
            let importance = activations.slice(ndarray::s![.., i, ..]).iter().map(|v| v.abs()).sum::<f64>()
                / sampled.nrows() as f64;
            SplineInput {
                input: i,
                channel: CHANNEL_NAMES[i % CHANNEL_NAMES.len()].to_string(),
                sample: i / CHANNEL_NAMES.len(),
                importance,
                edges: (0..outputs).map(|o| curves.slice(ndarray::s![i, o, ..]).to_vec()).collect(),
            }
        })
        .collect();
    Some(SplinePanel { window: prepared.data.options.window, x, inputs })
}

/// The panel as an attachment (for `kanodo report`) and, per input node, one
/// message whose data are its edge functions one after another (in a viewer,
/// plot `.data[:]` against the index: `outputs` curves of `x.len()` points).
fn annotate_splines(ann: &mut Annotations, prefix: &str, t0: i64, panel: &SplinePanel) -> Result<()> {
    for input in &panel.inputs {
        let topic = format!("{prefix}/spline/{}/sample{:02}", input.channel, input.sample);
        ann.scalars(&topic, vec![(t0, input.edges.concat())]);
    }
    let importance: BTreeMap<String, String> =
        panel.channel_importance().into_iter().map(|(c, v)| (c, format!("{v:.6}"))).collect();
    ann.metadata("kanodo.kan.channel_importance", importance);
    ann.attachment(SPLINES_NAME, "application/json", t0, serde_json::to_vec(panel)?);
    Ok(())
}
