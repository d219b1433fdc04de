//! `kanodo evaluate`: read IMU and ground truth back from the MCAP, build the
//! windows, train (or load) each model, predict dp for every window, compute
//! trajectories, drift and baselines on the test split, and write all of it
//! back into the file with a summary.

use super::fuse::{self, FuseOptions};
use super::models::{fit_baselines, load_matching, train_model, ModelSource};
use crate::dataset::{
    self, Dataset, DatasetOptions, Scalers, SplitPlan, SplitPrediction, SplitWindows, Target,
};
use crate::eval::{self, Assessment, Baseline, ModeMetrics, TestWindows, Velocities};
use crate::log;
use crate::models::Ridge;
use crate::protocol::{seeded_path, Protocol, TrainOverrides};
use crate::results::layout::Replaced;
use crate::results::{
    input_labels, stored_summary, BaselineSummary, ModelKind, ModelSummary, ParamCounts, Predictor,
    ResultsWriter, SeedRun, SplineInput, SplinePanel, Split, Splits, Summary, Timeline, TrainingSummary,
    SUMMARY_FORMAT,
};
use crate::train::{StoredBaselines, TrainedModel, TrainingSet};
use anyhow::{bail, ensure, Context, Result};
use ndarray::Array2;
use std::path::{Path, PathBuf};

pub struct EvaluateOptions {
    pub input: PathBuf,
    /// Write an annotated copy here instead of updating `input` in place.
    pub output: Option<PathBuf>,
    /// The windows, models, seeds and (when trained here) training.
    pub protocol: Protocol,
    /// Train each model here, or load it.
    pub source: ModelSource,
    pub save_model: Option<PathBuf>,
    /// Which windows are the test: the study's tail, or the whole file.
    pub split: EvalSplit,
    /// `--fuse ekf`: each model's velocity fused with the IMU as well.
    pub fuse: Option<FuseOptions>,
    /// The IMU and ground-truth topics of a file kanodo did not write.
    pub topics: log::InputTopics,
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

    fn timeline(&self) -> Timeline<'_> {
        Timeline { t_ns: &self.t_ns, window: self.data.options.window }
    }

    fn windows(&self, split: Split) -> &SplitWindows {
        match split {
            Split::Train => &self.data.train,
            Split::Val => &self.data.val,
            Split::Test => &self.data.test,
        }
    }

    /// Everything the test windows say about a model's predictions.
    pub(crate) fn assess_model(&self, model: &mut TrainedModel) -> Result<Assessment> {
        self.assess(Prediction::of(model.predict(&self.data.test)?)?)
    }

    /// Everything the test windows say about one predictor's output, once.
    fn assess(&self, prediction: Prediction) -> Result<Assessment> {
        let truth = self.data.test.target.view();
        let sigma = prediction.velocity_sigma.as_ref().map(|s| s.view());
        let velocity = prediction.velocity.as_ref().map(|v| Velocities { predicted: v.view(), truth, sigma });
        eval::assess(&self.test_windows()?, prediction.dp, velocity)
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

/// The windows of a recording read from `path`, split by `plan`; a file
/// without IMU or ground truth is an error naming what to convert.
pub(crate) fn windows_of(
    logged: &log::LoggedRecording,
    path: &Path,
    options: &DatasetOptions,
    plan: SplitPlan,
) -> Result<Dataset> {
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
    dataset::build_split(&logged.imu, &logged.ground_truth, options, plan)
        .with_context(|| format!("building windows from {}", path.display()))
}

/// Builds the windows of a recording read from `path`, split by `plan`, and
/// fits the linear baseline on its training windows if it has any.
pub(crate) fn prepare_split(
    logged: &log::LoggedRecording,
    path: &Path,
    options: &DatasetOptions,
    plan: SplitPlan,
) -> Result<Prepared> {
    let data = windows_of(logged, path, options, plan)?;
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

/// The linear baseline's predictions for a split.
fn predict_linear(ridge: &Ridge, scalers: &Scalers, windows: &SplitWindows) -> Result<SplitPrediction> {
    windows.predict(|rows| {
        let y = ridge.predict(scalers.feature.transform(rows).view())?;
        Ok(scalers.target.inverse_f64(y.view()))
    })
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

/// The model of `kind` for `seed` (one of `seeds`), trained here or loaded
/// (checked to fit these windows); true when trained here.
fn obtain(
    kind: ModelKind,
    prepared: &Prepared,
    opts: &EvaluateOptions,
    seed: u64,
) -> Result<(TrainedModel, bool)> {
    match &opts.source {
        ModelSource::Load(path) => {
            let path = seeded_path(path, seed, opts.protocol.seeds.len());
            Ok((load_matching(&path, kind, &prepared.data.options)?, false))
        }
        ModelSource::Train => Ok((train_on(kind, prepared, opts.protocol.training, seed, opts.quiet)?, true)),
    }
}

/// A predictor's test-window output as the metrics take it.
struct Prediction {
    dp: Vec<[f64; 3]>,
    /// Body velocity at each window's last sample (velocity targets).
    velocity: Option<Array2<f64>>,
    /// Its 1σ, from a model's variance head.
    velocity_sigma: Option<Array2<f64>>,
}

impl Prediction {
    fn of(split: SplitPrediction) -> Result<Prediction> {
        Ok(Prediction {
            dp: eval::rows_from_array(split.dp.view())?,
            velocity: split.velocity,
            velocity_sigma: split.velocity_sigma,
        })
    }

    /// A prediction with no 1σ.
    fn of_point(dp: Vec<[f64; 3]>, velocity: Option<Array2<f64>>) -> Prediction {
        Prediction { dp, velocity, velocity_sigma: None }
    }
}

/// The baselines' predictions on the test windows, in `Baseline::ALL` order
/// (mean and linear only when they were fitted: on this recording's training
/// windows, or stored in a loaded model).
fn baseline_predictions(prepared: &Prepared) -> Result<Vec<(Baseline, Prediction)>> {
    let windows = prepared.test_windows()?;
    let test = &prepared.data.test;
    let velocity_zero = test.velocity_rows.as_ref().map(|_| Array2::zeros((test.len(), 3)));
    let mut out = Vec::new();
    for baseline in Baseline::ALL {
        let prediction = match (baseline, &prepared.fitted) {
            (Baseline::Zero, _) => Prediction::of_point(eval::zero_motion(&windows), velocity_zero.clone()),
            (Baseline::Mean, Some((stored, _))) => {
                Prediction::of_point(vec![stored.training_mean_dp; windows.len()], None)
            }
            (Baseline::DeadReckoning, _) => Prediction::of_point(
                eval::dead_reckoning(
                    &windows,
                    &prepared.data.aligned.imu(),
                    &prepared.data.aligned.ground_truth(),
                )?,
                None,
            ),
            (Baseline::Linear, Some((stored, scalers))) => {
                Prediction::of(predict_linear(&stored.linear, scalers, test)?)?
            }
            (Baseline::Mean | Baseline::Linear, None) => continue,
        };
        out.push((baseline, prediction));
    }
    Ok(out)
}

/// A baseline's summary row, with the note a reader needs to judge it.
pub(crate) fn baseline_summary(
    prepared: &Prepared,
    baseline: Baseline,
    assessment: &Assessment,
) -> BaselineSummary {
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
    BaselineSummary { name: baseline, metrics: assessment.metrics, note }
}

/// Every baseline of the protocol assessed on the test windows, in `Baseline::ALL` order.
pub(crate) fn assess_baselines(prepared: &Prepared) -> Result<Vec<(Baseline, Assessment)>> {
    baseline_predictions(prepared)?
        .into_iter()
        .map(|(baseline, prediction)| Ok((baseline, prepared.assess(prediction)?)))
        .collect()
}

/// The true dp of every split with windows, and the true chain (which every
/// chained trajectory, e.g. `chain`'s, is compared with).
fn write_ground_truth(writer: &mut ResultsWriter, prepared: &Prepared, chain: &Assessment) -> Result<()> {
    writer.truth_dp(Split::Test, &prepared.data.test.start, &prepared.dp_test);
    // True dp of the training and validation windows, beside the models' `dp_pred_train`/`_val`.
    for split in Split::FITTED {
        let windows = prepared.windows(split);
        if windows.is_empty() {
            continue;
        }
        writer.truth_dp(split, &windows.start, &eval::rows_from_array(windows.dp.view())?);
    }
    writer.truth_path(chain.trajectory(eval::Integration::Chained));
    Ok(())
}

pub fn evaluate(opts: &EvaluateOptions) -> Result<Summary> {
    let models = &opts.protocol.models;
    ensure!(!models.is_empty(), "no model selected");
    let seeds = &opts.protocol.seeds;
    ensure!(!seeds.is_empty(), "no seed given");
    let loaded = match &opts.source {
        ModelSource::Load(path) => Some(path),
        ModelSource::Train => None,
    };
    ensure!(loaded.is_none() || models.len() == 1, "--weights holds one model: {}", ModelKind::pick_one());
    ensure!(
        opts.save_model.is_none() || models.len() == 1,
        "--save-model writes one model: {}",
        ModelKind::pick_one()
    );
    let output = opts.output.as_deref().unwrap_or(&opts.input);
    // Held from the first read to the rename, so a concurrent evaluate waits
    // and then merges with this one's results instead of dropping them.
    let _writing = crate::atomic::lock_destination(output)?;
    let plan = match opts.split {
        EvalSplit::Test => SplitPlan::Study,
        EvalSplit::All => {
            ensure!(loaded.is_some(), "--split all tests on the whole file: give the model with --weights");
            SplitPlan::TestOnly
        }
    };
    let noise = match &opts.fuse {
        Some(fuse) => {
            fuse::check(opts.protocol.dataset.target, fuse, plan == SplitPlan::TestOnly)?;
            Some(fuse::imu_noise(&opts.input, fuse.imu_noise)?)
        }
        None => None,
    };
    let recording =
        log::read_recording_from(&opts.input, &opts.topics, &crate::results::layout::results_prefix())?;
    let mut prepared = prepare_split(&recording, &opts.input, &opts.protocol.dataset, plan)?;
    // Every seed's model, loaded or trained, before any baseline: a loaded
    // model brings the baselines fitted on its own training windows.
    let mut runs = Vec::new();
    for &kind in models {
        for &seed in seeds {
            runs.push((kind, seed, obtain(kind, &prepared, opts, seed)?));
        }
    }
    if let Some(path) = loaded {
        // One --weights model (checked above); its first seed's baselines stand for all.
        let (_, _, (model, _)) = &runs[0];
        let stored = model.baselines.clone().with_context(|| {
            format!(
                "{}: the model file holds no fitted baselines (saved by an older kanodo); train it again",
                path.display()
            )
        });
        match (stored, plan) {
            (Ok(stored), _) => prepared.fitted = Some((stored, model.scalers.clone())),
            (Err(err), SplitPlan::TestOnly) => return Err(err),
            (Err(_), _) => {}
        }
    }
    let baselines = assess_baselines(&prepared)?;
    let mut writer = ResultsWriter::new(prepared.timeline());
    // Zero motion is always assessed; its chain's truth is the true chain
    // (any predictor's would do: the truth does not depend on the prediction).
    let (_, zero) =
        baselines.iter().find(|(b, _)| *b == Baseline::Zero).context("zero motion was not assessed")?;
    write_ground_truth(&mut writer, &prepared, zero)?;
    for (baseline, assessment) in &baselines {
        writer.predictor(Predictor::Baseline(*baseline), &prepared.data.test.start, assessment);
    }
    let options = &prepared.data.options;
    let mut summary = Summary {
        format: SUMMARY_FORMAT,
        sequence: prepared.sequence.clone(),
        protocol: options.alignment,
        window: options.window,
        rate_hz: options.rate_hz,
        features: options.features,
        target: options.target,
        history_ms: options.features.has_history().then_some(options.history_ms),
        ground_truth_attitude: options.features.needs_attitude() || !options.target.is_world_dp(),
        splits: Splits {
            train_windows: prepared.data.train.len(),
            val_windows: prepared.data.val.len(),
            test_windows: prepared.data.test.len(),
        },
        models: Vec::new(),
        baselines: baselines
            .iter()
            .map(|(b, assessment)| baseline_summary(&prepared, *b, assessment))
            .collect(),
        fused: Vec::new(),
    };
    // Earlier models stay in the summary when they were evaluated on the same
    // windows; otherwise their annotations go too. So do earlier filters of
    // the models not evaluated now (the IMU-only one is a baseline, replaced).
    let mut replaced = Replaced::Shared(models);
    match stored_summary(&opts.input)? {
        Some(old) if old.same_protocol(&summary) => {
            summary.models = old.models;
            summary.fused = old
                .fused
                .into_iter()
                .filter(|f| f.name.model().is_some_and(|kind| !models.contains(&kind)))
                .collect();
        }
        Some(_) => replaced = Replaced::Everything,
        None => {}
    }
    if let (Some(fuse), Some(noise)) = (&opts.fuse, noise) {
        let mut models: Vec<(ModelKind, u64, &mut TrainedModel)> =
            runs.iter_mut().map(|(kind, seed, (model, _))| (*kind, *seed, model)).collect();
        let assess = |(dp, velocity)| prepared.assess(Prediction::of_point(dp, Some(velocity)));
        let fused = fuse::fuse_all(&prepared.data, &assess, &mut models, fuse, noise)?;
        for (name, assessment, channels) in &fused.annotated {
            writer.filter(*name, &prepared.data.test.start, assessment, channels);
        }
        for row in fused.rows {
            summary.upsert_fused(row);
        }
    }

    for &kind in models {
        let mut seed_runs = Vec::new();
        for (run_kind, seed, (model, trained_here)) in runs.iter_mut() {
            if *run_kind != kind {
                continue;
            }
            let assessment = prepared.assess_model(model)?;
            if seed_runs.is_empty() {
                // The first seed's model is the one annotated and attached.
                write_model(&mut writer, kind, &prepared, model, &assessment)?;
            }
            if let Some(path) = &opts.save_model {
                model.save(&seeded_path(path, *seed, seeds.len()))?;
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
            seed_runs.push((params, SeedRun { seed: *seed, metrics: assessment.metrics, training }));
        }
        let (params, first) = seed_runs[0].clone();
        let seeds: Vec<SeedRun> = seed_runs.into_iter().map(|(_, run)| run).collect();
        let all: Vec<ModeMetrics> = seeds.iter().map(|r| r.metrics).collect();
        summary.upsert_model(ModelSummary {
            name: kind,
            params,
            training: first.training,
            metrics: ModeMetrics::mean(&all),
            seeds: if seeds.len() > 1 { seeds } else { Vec::new() },
        });
    }

    writer.summary(&summary)?;
    writer.write(&opts.input, output, replaced)?;
    Ok(summary)
}

/// Everything one model writes into the file: its test-split results, its
/// dp on the splits it learned from, its splines and the model file itself.
fn write_model(
    writer: &mut ResultsWriter,
    kind: ModelKind,
    prepared: &Prepared,
    model: &mut TrainedModel,
    assessment: &Assessment,
) -> Result<()> {
    writer.predictor(Predictor::Model(kind), &prepared.data.test.start, assessment);
    // Predicted dp for the training and validation windows too, so a plot shows
    // how the model fits the data it learned from next to the test part.
    let fitted = Predictor::Model(kind).dp_splits().iter().filter(|&&s| s != Split::Test);
    for &split in fitted {
        let windows = prepared.windows(split);
        if windows.is_empty() {
            continue;
        }
        let dp = eval::rows_from_array(model.predict_dp(windows)?.view())?;
        writer.model_dp(kind, split, &windows.start, &dp);
    }
    if let Some(panel) = spline_panel(model, prepared)? {
        writer.splines(kind, &panel)?;
    }
    writer.model_file(kind, model.to_json()?);
    Ok(())
}

/// Points of the spline grid, over the standardized inputs' usual range.
const SPLINE_GRID_POINTS: usize = 121;
const SPLINE_GRID_RANGE: f64 = 3.0;
/// Training windows used for the importance scores (evenly spaced).
const IMPORTANCE_WINDOWS: usize = 2_000;

/// The first-layer edge functions of a model that has them (the KAN), one
/// per input, each labelled with what the feature layout says it is.
fn spline_panel(model: &mut TrainedModel, prepared: &Prepared) -> Result<Option<SplinePanel>> {
    let x: Vec<f64> = (0..SPLINE_GRID_POINTS)
        .map(|n| -SPLINE_GRID_RANGE + 2.0 * SPLINE_GRID_RANGE * n as f64 / (SPLINE_GRID_POINTS - 1) as f64)
        .collect();
    let Some(curves) = model.model.edge_functions(0, &x) else {
        return Ok(None);
    };
    // Importance over the windows the model learned from, or, for a file it
    // only tests on, over those.
    let data = &prepared.data;
    let seen = if data.train.is_empty() { &data.test } else { &data.train };
    let columns = model.training.input_columns.as_deref();
    let train =
        crate::train::network_columns(model.scalers.feature.transform_f32(seen.features.view()), columns);
    let step = (train.nrows() / IMPORTANCE_WINDOWS).max(1);
    let sampled = train.slice(ndarray::s![..;step, ..]).mapv(f64::from);
    let sampled_rows = seen.features.slice(ndarray::s![..;step, ..]);
    let activations = model
        .model
        .edge_activations(0, sampled.view())
        .context("the model's first layer does not take these windows' features")?;
    let (inputs, outputs, _) = curves.dim();
    let all_labels = input_labels(data.options.features, data.options.window);
    let labels = match columns {
        Some(columns) => columns.iter().filter_map(|&c| all_labels.get(c).cloned()).collect(),
        None => all_labels,
    };
    ensure!(
        labels.len() == inputs,
        "the model's first layer takes {inputs} inputs, but {} features over W = {} make {}",
        data.options.features.name(),
        data.options.window,
        labels.len()
    );
    let inputs = labels
        .into_iter()
        .enumerate()
        .map(|(i, label)| {
            // Mean |phi| of each edge over the sampled windows.
            let edge_importance = (0..outputs)
                .map(|o| {
                    activations.slice(ndarray::s![.., i, o]).iter().map(|v| v.abs()).sum::<f64>()
                        / sampled.nrows() as f64
                })
                .collect();
            // Mean |phi| over the sampled windows, summed over the node's edges.
            let importance = activations.slice(ndarray::s![.., i, ..]).iter().map(|v| v.abs()).sum::<f64>()
                / sampled.nrows() as f64;
            SplineInput {
                input: i,
                label,
                importance,
                edge_importance,
                edges: (0..outputs).map(|o| curves.slice(ndarray::s![i, o, ..]).to_vec()).collect(),
            }
        })
        .collect();
    let network_inputs: Vec<usize> = match columns {
        Some(columns) => columns.to_vec(),
        None => (0..data.options.feature_count()).collect(),
    };
    let responses = eval::input_responses(sampled_rows, &network_inputs, |rows| model.predict_targets(rows))?;
    let drag = match data.options.target {
        Target::BodyVelocity => data
            .options
            .layout()
            .mean_body_accel(sampled_rows)
            .map(|force| eval::drag_fit(force.view(), seen.target.slice(ndarray::s![..;step, ..]))),
        Target::WorldDp => None,
    };
    Ok(Some(SplinePanel { window: data.options.window, x, inputs, responses, drag }))
}
