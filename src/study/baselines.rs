//! The baselines every model is judged against, on the same test windows:
//! zero motion, the training mean, dead reckoning and the ridge regression
//! (the mean and the ridge as fitted on a recording's or a model's training
//! windows, see `prepare::fit_baselines`).

use super::prepare::{Prediction, Prepared};
use crate::dataset::{Scalers, SplitPrediction, SplitWindows};
use crate::eval::{self, Assessment, Baseline};
use crate::models::Ridge;
use crate::results::BaselineSummary;
use anyhow::Result;
use ndarray::Array2;

/// The linear baseline's predictions for a split.
fn predict_linear(ridge: &Ridge, scalers: &Scalers, windows: &SplitWindows) -> Result<SplitPrediction> {
    windows.predict(|rows| {
        let y = ridge.predict(scalers.feature.transform(rows).view())?;
        Ok(scalers.target.inverse_f64(y.view()))
    })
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
fn baseline_summary(prepared: &Prepared, baseline: Baseline, assessment: &Assessment) -> BaselineSummary {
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

/// The summary rows of `assessed` baselines.
pub(crate) fn baseline_rows(
    prepared: &Prepared,
    assessed: &[(Baseline, Assessment)],
) -> Vec<BaselineSummary> {
    assessed.iter().map(|(baseline, assessment)| baseline_summary(prepared, *baseline, assessment)).collect()
}
