//! One recording's windows made ready for every predictor: built once, with
//! the true dp, positions and times the metrics need and the baselines
//! fitted on its training windows, then shared by every model, seed and
//! baseline (and by every cell of `ablate`).

use crate::dataset::{self, Dataset, DatasetOptions, Scalers, SplitPlan, SplitPrediction, SplitWindows};
use crate::eval::{self, Assessment, TestWindows, Velocities};
use crate::log;
use crate::models::Ridge;
use crate::results::{Split, Splits, Timeline};
use crate::train::{StoredBaselines, TrainedModel, TrainingSet};
use anyhow::{bail, Context, Result};
use ndarray::Array2;
use std::path::Path;

/// The windows of one recording with everything the metrics need.
pub(crate) struct Prepared {
    pub(crate) sequence: String,
    pub(crate) data: Dataset,
    pub(crate) dp_test: Vec<[f64; 3]>,
    /// True position of each aligned sample.
    positions: Vec<[f64; 3]>,
    /// Timestamp of each aligned sample.
    t_ns: Vec<i64>,
    /// The linear and mean baselines with the scalers they were fitted
    /// with: this recording's training windows, or a loaded model's.
    pub(crate) fitted: Option<(StoredBaselines, Scalers)>,
}

impl Prepared {
    /// The count of windows per split, as a summary records it.
    pub(crate) fn splits(&self) -> Splits {
        Splits {
            train_windows: self.data.train.len(),
            val_windows: self.data.val.len(),
            test_windows: self.data.test.len(),
        }
    }

    pub(crate) fn test_windows(&self) -> Result<TestWindows<'_>> {
        TestWindows::new(
            &self.data.test.start,
            &self.positions,
            &self.dp_test,
            self.data.options.window,
            self.data.options.rate_hz,
        )
    }

    pub(crate) fn timeline(&self) -> Timeline<'_> {
        Timeline { t_ns: &self.t_ns, window: self.data.options.window }
    }

    pub(crate) fn windows(&self, split: Split) -> &SplitWindows {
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
    pub(crate) fn assess(&self, prediction: Prediction) -> Result<Assessment> {
        let truth = self.data.test.target.view();
        let sigma = prediction.velocity_sigma.as_ref().map(|s| s.view());
        let velocity = prediction.velocity.as_ref().map(|v| Velocities { predicted: v.view(), truth, sigma });
        eval::assess(&self.test_windows()?, prediction.dp, velocity)
    }

    /// Takes the baselines a loaded model (`path`) stores, fitted on its own
    /// training windows, in place of this recording's. A file tested whole
    /// (`plan` TestOnly) has no windows of its own to fit them on, so a model
    /// without them is an error there.
    pub(crate) fn adopt_baselines(
        &mut self,
        model: &TrainedModel,
        path: &Path,
        plan: SplitPlan,
    ) -> Result<()> {
        match (&model.baselines, plan) {
            (Some(stored), _) => self.fitted = Some((stored.clone(), model.scalers.clone())),
            (None, SplitPlan::TestOnly) => bail!(
                "{}: the model file holds no fitted baselines (saved by an older kanodo); train it again",
                path.display()
            ),
            (None, _) => {}
        }
        Ok(())
    }
}

/// The linear and mean baselines on a training set's windows.
pub fn fit_baselines(data: TrainingSet<'_>) -> Result<StoredBaselines> {
    let scale = |w: &SplitWindows| {
        (data.scalers.feature.transform(w.features.view()), data.scalers.target.transform(w.target.view()))
    };
    let (x_train, y_train) = scale(data.train);
    let val = data.val.context("the ridge baseline chooses its penalty on validation windows")?;
    let (x_val, y_val) = scale(val);
    let linear = Ridge::fit(x_train.view(), y_train.view(), x_val.view(), y_val.view())
        .context("fitting the linear baseline")?;
    let training_mean_dp = eval::mean_displacement(&eval::rows_from_array(data.train.dp.view())?)?;
    Ok(StoredBaselines { linear, training_mean_dp })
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

/// A predictor's test-window output as the metrics take it.
pub(crate) struct Prediction {
    dp: Vec<[f64; 3]>,
    /// Body velocity at each window's last sample (velocity targets).
    velocity: Option<Array2<f64>>,
    /// Its 1σ, from a model's variance head.
    velocity_sigma: Option<Array2<f64>>,
}

impl Prediction {
    pub(crate) fn of(split: SplitPrediction) -> Result<Prediction> {
        Ok(Prediction {
            dp: eval::rows_from_array(split.dp.view())?,
            velocity: split.velocity,
            velocity_sigma: split.velocity_sigma,
        })
    }

    /// A prediction with no 1σ.
    pub(crate) fn of_point(dp: Vec<[f64; 3]>, velocity: Option<Array2<f64>>) -> Prediction {
        Prediction { dp, velocity, velocity_sigma: None }
    }
}
