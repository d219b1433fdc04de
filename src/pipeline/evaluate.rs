//! `kanodo evaluate`: read IMU and ground truth back from the MCAP, build the
//! windows, train (or load) each model, predict dp for every window, compute
//! trajectories, drift and baselines on the test split, and write all of it
//! back into the file with a summary.

use crate::dataset::{self, Dataset, DatasetOptions};
use crate::eval::{self, Integration, TestWindows, Trajectory};
use crate::log::{self, Annotations};
use crate::models::{Architecture, KanConfig, MlpConfig, TrainedModel};
use crate::recording::GroundTruthSample;
use crate::report::{
    BaselineSummary, ModelSummary, ParamCounts, SplineInput, SplinePanel, Splits, Summary, TrainingSummary,
    CHANNEL_NAMES, SPLINES_NAME, SUMMARY_FORMAT, SUMMARY_NAME,
};
use crate::train::{self, Progress, TrainOptions};
use anyhow::{bail, ensure, Context, Result};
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
    pub batch_size: Option<usize>,
    pub max_epochs: Option<usize>,
    pub seed: u64,
    pub quiet: bool,
}

/// The windows of one recording with everything the metrics need, built once
/// and shared by every model and baseline (and by every cell of `ablate`).
pub(crate) struct Prepared {
    sequence: String,
    pub(crate) data: Dataset,
    dp_test: Vec<[f64; 3]>,
    aligned_gt: Vec<GroundTruthSample>,
    /// Timestamp of each aligned sample.
    t_ns: Vec<i64>,
}

impl Prepared {
    pub(crate) fn test_windows(&self) -> Result<TestWindows<'_>> {
        TestWindows::new(
            &self.data.test.start,
            &self.data.aligned.position,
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

fn prepare(path: &Path, options: &DatasetOptions) -> Result<Prepared> {
    prepare_recording(&log::read_recording(path)?, path, options)
}

/// [`prepare`] on a recording already read from `path`.
pub(crate) fn prepare_recording(
    logged: &log::LoggedRecording,
    path: &Path,
    options: &DatasetOptions,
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
    let data = dataset::build(&logged.imu, &logged.ground_truth, options)
        .with_context(|| format!("building windows from {}", path.display()))?;
    let dp_test = eval::rows_from_array(data.test.dp.view())?;
    // gt_index points into the ground truth as read back, which ingest sorted
    // and de-duplicated before it was written.
    let aligned_gt = data.aligned.gt_index.iter().map(|&i| logged.ground_truth[i]).collect();
    let t_ns = data.aligned.imu.iter().map(|s| s.t_ns).collect();
    let sequence = logged
        .sequence
        .clone()
        .unwrap_or_else(|| path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
    Ok(Prepared { sequence, data, dp_test, aligned_gt, t_ns })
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

/// Trains a fresh model, or loads `weights` and checks it fits these windows.
pub(crate) fn obtain_model(
    name: &str,
    prepared: &Prepared,
    opts: &EvaluateOptions,
) -> Result<(TrainedModel, bool)> {
    if let Some(path) = &opts.weights {
        let model = TrainedModel::load_kind(path, name)?;
        ensure!(
            model.dataset.window == prepared.data.options.window
                && model.dataset.rate_hz == prepared.data.options.rate_hz
                && model.dataset.features == prepared.data.options.features,
            "{} was trained on windows of {} samples at {} Hz with {:?} features, but these are {} samples at {} Hz with {:?}",
            path.display(),
            model.dataset.window,
            model.dataset.rate_hz,
            model.dataset.features,
            prepared.data.options.window,
            prepared.data.options.rate_hz,
            prepared.data.options.features
        );
        return Ok((model, false));
    }
    let arch = architecture(name, prepared.data.train.features.ncols())?;
    let mut options = TrainOptions::for_architecture(&arch);
    options.seed = opts.seed;
    if let Some(b) = opts.batch_size {
        options.batch_size = b;
    }
    if let Some(e) = opts.max_epochs {
        options.max_epochs = e;
    }
    let mut model = arch.build::<f32>(opts.seed)?;
    let progress = if crate::progress::visible(opts.quiet) { Progress::Bar } else { Progress::Hidden };
    let report = train::train(model.as_mut(), &prepared.data, &options, progress)?;
    crate::interrupt::check()?;
    let trained = TrainedModel {
        model,
        feature_scaler: prepared.data.feature_scaler.clone(),
        target_scaler: prepared.data.target_scaler.clone(),
        dataset: prepared.data.options.clone(),
        training: options,
        report,
    };
    Ok((trained, true))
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

/// A predictor's name and its dp for every test window.
pub(crate) type NamedPrediction = (&'static str, Vec<[f64; 3]>);

/// The baselines' dp on the test windows, by name.
pub(crate) fn baseline_predictions(prepared: &Prepared) -> Result<[NamedPrediction; 3]> {
    let windows = prepared.test_windows()?;
    let train_dp = eval::rows_from_array(prepared.data.train.dp.view())?;
    Ok([
        ("zero", eval::zero_motion(&windows)),
        ("mean", eval::training_mean(&windows, &train_dp)?),
        ("dead_reckoning", eval::dead_reckoning(&windows, &prepared.data.aligned.imu, &prepared.aligned_gt)?),
    ])
}

/// A baseline's summary row, with the note a reader needs to judge it.
pub(crate) fn baseline_summary(prepared: &Prepared, name: &str, dp: &[[f64; 3]]) -> Result<BaselineSummary> {
    let without_biases = prepared.aligned_gt.iter().all(|g| g.gyro_bias.is_none() || g.accel_bias.is_none());
    let note = (name == "dead_reckoning" && without_biases).then(|| {
        "the ground truth carries no IMU bias estimates (e.g. a TUM file), so the raw IMU is integrated and drifts within seconds".to_string()
    });
    Ok(BaselineSummary {
        name: name.to_string(),
        metrics: eval::evaluate(&prepared.test_windows()?, dp)?,
        note,
    })
}

/// The baselines of the protocol, on the same test windows.
fn baselines(prepared: &Prepared, ann: &mut Annotations) -> Result<Vec<BaselineSummary>> {
    let mut out = Vec::new();
    for (name, dp) in baseline_predictions(prepared)? {
        annotate_predictor(ann, &format!("{TOPIC_ROOT}/baseline/{name}"), prepared, &dp)?;
        out.push(baseline_summary(prepared, name, &dp)?);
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
    let prepared = prepare(&opts.input, &opts.dataset)?;
    let mut ann = Annotations::new();
    annotate_ground_truth(&mut ann, &prepared)?;
    let baselines = baselines(&prepared, &mut ann)?;
    let mut summary = Summary {
        format: SUMMARY_FORMAT,
        sequence: prepared.sequence.clone(),
        protocol: protocol_name(&prepared),
        window: prepared.data.options.window,
        rate_hz: prepared.data.options.rate_hz,
        features: prepared.data.options.features,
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

    let windows = prepared.test_windows()?;
    for name in &opts.models {
        let (mut model, trained_here) = obtain_model(name, &prepared, opts)?;
        let dp_test = eval::rows_from_array(model.predict_dp(&prepared.data.test)?.view())?;
        let prefix = format!("{TOPIC_ROOT}/{name}");
        annotate_predictor(&mut ann, &prefix, &prepared, &dp_test)?;
        annotate_all_splits(&mut ann, &prefix, &prepared, &mut model)?;
        if let Some(panel) = spline_panel(&model, &prepared) {
            annotate_splines(&mut ann, &prefix, prepared.t_ns[0], &panel)?;
        }
        let json = model.to_json()?;
        if let Some(path) = &opts.save_model {
            model.save(path)?;
        }
        ann.attachment(
            &format!("kanodo.{name}.model.json"),
            "application/json",
            prepared.t_ns[0],
            json.into_bytes(),
        );
        let counts = model.parameter_counts();
        summary.upsert_model(ModelSummary {
            name: name.clone(),
            params: ParamCounts { trainable: counts.trainable, pykan_equivalent: counts.pykan_equivalent },
            training: TrainingSummary {
                epochs: model.report.epochs_run,
                best_epoch: model.report.best_epoch,
                best_val_mse: model.report.best_val_mse,
                seconds: model.report.seconds,
                trained_here,
            },
            metrics: eval::evaluate(&windows, &dp_test)?,
        });
        replace.push(format!("{prefix}/"));
    }

    let t0 = prepared.t_ns[0];
    ann.json_document(SUMMARY_NAME, t0, &summary)?;
    ann.log_text(&format!("{TOPIC_ROOT}/summary"), t0, "kanodo", &summary.table());
    log::annotate(&opts.input, output, &replace, &ann)?;
    Ok(summary)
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
    let train = model.feature_scaler.transform_f32(prepared.data.train.features.view());
    let step = (train.nrows() / IMPORTANCE_WINDOWS).max(1);
    let sampled = train.slice(ndarray::s![..;step, ..]).mapv(f64::from);
    let activations = model.model.edge_activations(0, sampled.view())?;
    let (inputs, outputs, _) = curves.dim();
    let inputs = (0..inputs)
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
