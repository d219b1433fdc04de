//! Evaluation stage: turns per-window displacement predictions into
//! trajectories, drift and step metrics, and provides the baselines every
//! model is judged against (see `docs/PROTOCOL.md`).
//!
//! Inputs are plain slices so this stage knows nothing about files or MCAP:
//! an aligned per-sample position series (world frame, metres), the index of
//! each test window's first sample, and per-window displacements
//! `dp = p(s + W - 1) - p(s)` as `[x, y, z]` rows (use [`rows_from_array`] to
//! convert an `(n, 3)` ndarray).
//!
//! Two integration modes are reported side by side because they answer
//! different questions: [`Integration::Chained`] (windows meeting end to
//! start, zero drift for perfect predictions) measures odometry quality;
//! [`Integration::Overlapping`] reproduces the study's sum over windows that
//! overlap by W-1 samples, which counts each displacement about W-1 times and
//! therefore drifts even for perfect predictions.

mod attitude;
mod baselines;
mod calibration;
mod odometry;
mod responses;
mod tum;

pub use attitude::{attitude_error_deg, attitude_metrics, orientation_rmse_deg, AttitudeMetrics};
pub use baselines::{dead_reckoning, mean_displacement, zero_motion, Baseline};
pub use calibration::{one_sigma_scale, share_within_sigma, ONE_SIGMA_SHARE};
pub use odometry::{absolute_trajectory_error, relative_trajectory_error, steps_spanning};
pub use responses::{drag_fit, input_responses, AxisDrag, DragFit, InputResponse, LineFit};
pub use tum::write_tum;

use anyhow::{bail, ensure, Result};
use ndarray::ArrayView2;
use serde::{Deserialize, Serialize};

/// How window displacements are accumulated into a trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Integration {
    /// kanodo's default: every (W-1)-th window from the first, so consecutive
    /// chained windows share exactly one sample; p_hat starts at the true
    /// position of the first window's start and each chained dp moves it to
    /// that window's end, where it is compared with the truth.
    Chained,
    /// The study's (paper-compatible) sum: p_hat(0) = p*(0) and
    /// p_hat(t) = p_hat(t-1) + dp_hat_t for every window t >= 1, where p*(t)
    /// is the true position at window t's FIRST sample; dp_hat_0 is never
    /// used. This convention reproduces the study's figures on V1_01_easy.
    Overlapping,
}

impl Integration {
    /// Both modes, in the order summaries report them.
    pub const ALL: [Integration; 2] = [Integration::Chained, Integration::Overlapping];

    /// The name in topics, tables and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Integration::Chained => "chained",
            Integration::Overlapping => "overlapping",
        }
    }
}

crate::named::spelled_by_name!(Integration, "integration mode");

/// Test-split metrics of one predictor under one integration mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// sqrt(mean |dp_hat - dp|^2) over ALL test windows (mode-independent).
    pub drmse_m: f64,
    /// mean |dp_hat - dp| over ALL test windows (mode-independent).
    pub dmae_m: f64,
    /// Median drift over the trajectory points (linear interpolation).
    pub p50_m: f64,
    /// 90th-percentile drift over the trajectory points (linear interpolation).
    pub p90_m: f64,
    /// Drift at the last trajectory point.
    pub final_m: f64,
    /// AirIO's ATE: RMSE of the drift over every trajectory point, no
    /// alignment, from the true start. Chained mode only (the overlapping
    /// sum is not an odometry trajectory).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ate_m: Option<f64>,
    /// AirIO's RTE over 1 s (see [`relative_trajectory_error`]); chained
    /// mode only, absent when the test split is shorter than 1 s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rte_1s_m: Option<f64>,
    /// AirIO's RTE over 5 s; chained mode only, absent when the test split
    /// is shorter than 5 s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rte_5s_m: Option<f64>,
}

/// Metrics under both integration modes, shaped as the summary JSON's
/// `"metrics": {"chained": M, "overlapping": M}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModeMetrics {
    pub chained: Metrics,
    pub overlapping: Metrics,
    /// For velocity targets: sqrt(mean |v_hat - v|^2) over the test windows
    /// of the body velocity at each window's last sample [m/s]
    /// (see [`velocity_rmse`]); absent for dp targets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_rmse_mps: Option<f64>,
    /// For a velocity with a predicted 1σ (a variance head): the share of
    /// the test windows' velocity errors within 1σ, per body axis (68.27%
    /// when calibrated).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_within_1sigma: Option<[f64; 3]>,
}

impl Metrics {
    /// The field-wise mean of several runs' metrics (an optional metric is
    /// kept only when every run has it).
    pub fn mean(runs: &[Metrics]) -> Metrics {
        let n = runs.len().max(1) as f64;
        let avg = |pick: fn(&Metrics) -> f64| runs.iter().map(pick).sum::<f64>() / n;
        let avg_opt = |pick: fn(&Metrics) -> Option<f64>| {
            runs.iter().map(pick).collect::<Option<Vec<f64>>>().map(|v| v.iter().sum::<f64>() / n)
        };
        Metrics {
            drmse_m: avg(|m| m.drmse_m),
            dmae_m: avg(|m| m.dmae_m),
            p50_m: avg(|m| m.p50_m),
            p90_m: avg(|m| m.p90_m),
            final_m: avg(|m| m.final_m),
            ate_m: avg_opt(|m| m.ate_m),
            rte_1s_m: avg_opt(|m| m.rte_1s_m),
            rte_5s_m: avg_opt(|m| m.rte_5s_m),
        }
    }
}

impl ModeMetrics {
    /// The metrics of one integration mode.
    pub fn of(&self, integration: Integration) -> Metrics {
        match integration {
            Integration::Chained => self.chained,
            Integration::Overlapping => self.overlapping,
        }
    }

    /// The field-wise mean of several runs' metrics (one seed each).
    pub fn mean(runs: &[ModeMetrics]) -> ModeMetrics {
        let chained: Vec<Metrics> = runs.iter().map(|r| r.chained).collect();
        let overlapping: Vec<Metrics> = runs.iter().map(|r| r.overlapping).collect();
        let n = runs.len().max(1) as f64;
        let velocity = runs.iter().map(|r| r.velocity_rmse_mps).collect::<Option<Vec<f64>>>();
        let within = runs.iter().map(|r| r.velocity_within_1sigma).collect::<Option<Vec<[f64; 3]>>>();
        ModeMetrics {
            chained: Metrics::mean(&chained),
            overlapping: Metrics::mean(&overlapping),
            velocity_rmse_mps: velocity.map(|v| v.iter().sum::<f64>() / n),
            velocity_within_1sigma: within
                .map(|w| std::array::from_fn(|axis| w.iter().map(|a| a[axis]).sum::<f64>() / n)),
        }
    }
}

/// An integrated trajectory, one entry per point, ready to be logged.
///
/// Point 0 is the anchor (estimate = truth, drift 0) in both modes and is
/// included in the drift percentiles, as in the study's d(t) for t = 0..T.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub integration: Integration,
    /// Index into the aligned per-sample series of the sample each point
    /// refers to (map it to a timestamp with the series' `t_ns`).
    pub sample_indices: Vec<usize>,
    pub estimated: Vec<[f64; 3]>,
    pub truth: Vec<[f64; 3]>,
    /// |estimated - truth| per point in metres.
    pub drift_m: Vec<f64>,
}

/// The test windows of one split, validated once so every consumer can index
/// without further checks.
#[derive(Debug, Clone, Copy)]
pub struct TestWindows<'a> {
    starts: &'a [usize],
    positions: &'a [[f64; 3]],
    dp_true: &'a [[f64; 3]],
    window: usize,
    sample_rate_hz: u32,
}

impl<'a> TestWindows<'a> {
    /// `starts`: first sample of each window, consecutive (stride 1);
    /// `positions`: true world position of every aligned sample; `dp_true`:
    /// one row per window; `window`: W, samples per window (at least 2);
    /// `sample_rate_hz`: the rate of the series, which turns the RTE
    /// horizons into trajectory steps.
    pub fn new(
        starts: &'a [usize],
        positions: &'a [[f64; 3]],
        dp_true: &'a [[f64; 3]],
        window: usize,
        sample_rate_hz: u32,
    ) -> Result<Self> {
        ensure!(window >= 2, "window must span at least 2 samples, got {window}");
        ensure!(sample_rate_hz > 0, "the sample rate must be positive");
        let Some(&last_start) = starts.last() else {
            bail!("no test windows to evaluate");
        };
        if let Some(gap) = starts.windows(2).position(|pair| pair[1] != pair[0] + 1) {
            bail!(
                "window starts must be consecutive (stride 1): window {} starts at {}, window {} at {}",
                gap,
                starts[gap],
                gap + 1,
                starts[gap + 1]
            );
        }
        let last_sample = last_start + window - 1;
        ensure!(
            last_sample < positions.len(),
            "last window ends at sample {last_sample} but only {} positions were given",
            positions.len()
        );
        ensure!(
            dp_true.len() == starts.len(),
            "{} true displacements for {} windows",
            dp_true.len(),
            starts.len()
        );
        Ok(Self { starts, positions, dp_true, window, sample_rate_hz })
    }

    /// Number of windows.
    pub fn len(&self) -> usize {
        self.starts.len()
    }

    /// Always false: construction rejects an empty split.
    pub fn is_empty(&self) -> bool {
        self.starts.is_empty()
    }

    /// Samples per window (W).
    pub fn window(&self) -> usize {
        self.window
    }

    /// Seconds between two chained trajectory points (W - 1 samples).
    pub fn chained_step_s(&self) -> f64 {
        (self.window - 1) as f64 / f64::from(self.sample_rate_hz)
    }

    /// First sample of each window.
    pub fn starts(&self) -> &'a [usize] {
        self.starts
    }

    /// True displacement of each window.
    pub fn dp_true(&self) -> &'a [[f64; 3]] {
        self.dp_true
    }

    fn check_predictions(&self, dp_pred: &[[f64; 3]]) -> Result<()> {
        ensure!(
            dp_pred.len() == self.len(),
            "{} predicted displacements for {} windows",
            dp_pred.len(),
            self.len()
        );
        if let Some(bad) = dp_pred.iter().position(|dp| dp.iter().any(|v| !v.is_finite())) {
            bail!("predicted displacement of window {bad} is not finite: {:?}", dp_pred[bad]);
        }
        Ok(())
    }
}

/// Converts an `(n, 3)` array (displacements, velocities) into rows.
pub fn rows_from_array(array: ArrayView2<f64>) -> Result<Vec<[f64; 3]>> {
    ensure!(array.ncols() == 3, "displacements must have 3 columns, got shape {:?}", array.shape());
    Ok(array.rows().into_iter().map(|row| [row[0], row[1], row[2]]).collect())
}

/// |dp_hat - dp| per window in metres.
pub fn step_errors(windows: &TestWindows, dp_pred: &[[f64; 3]]) -> Result<Vec<f64>> {
    windows.check_predictions(dp_pred)?;
    Ok(windows.dp_true.iter().zip(dp_pred).map(|(truth, pred)| distance(truth, pred)).collect())
}

/// Integrates the predictions into a trajectory under `integration`.
pub fn trajectory(
    windows: &TestWindows,
    dp_pred: &[[f64; 3]],
    integration: Integration,
) -> Result<Trajectory> {
    windows.check_predictions(dp_pred)?;
    let first = windows.starts[0];
    // (window whose dp moves the estimate, sample the result is compared at)
    let steps: Vec<(usize, usize)> = match integration {
        Integration::Chained => (0..windows.len())
            .step_by(windows.window - 1)
            .map(|w| (w, windows.starts[w] + windows.window - 1))
            .collect(),
        Integration::Overlapping => (1..windows.len()).map(|w| (w, windows.starts[w])).collect(),
    };
    let mut estimate = windows.positions[first];
    let mut sample_indices = vec![first];
    let mut estimated = vec![estimate];
    for &(w, sample) in &steps {
        for (axis, value) in estimate.iter_mut().enumerate() {
            *value += dp_pred[w][axis];
        }
        sample_indices.push(sample);
        estimated.push(estimate);
    }
    let truth: Vec<[f64; 3]> = sample_indices.iter().map(|&s| windows.positions[s]).collect();
    let drift_m = estimated.iter().zip(&truth).map(|(e, t)| distance(e, t)).collect();
    Ok(Trajectory { integration, sample_indices, estimated, truth, drift_m })
}

/// Everything the test split says about one predictor, computed once and
/// kept as plain values: the metrics for the summary, the series and
/// trajectories for the annotations.
#[derive(Debug, Clone, PartialEq)]
pub struct Assessment {
    /// The predicted dp of each test window.
    pub dp: Vec<[f64; 3]>,
    /// |dp_hat - dp| per test window in metres.
    pub step_errors: Vec<f64>,
    /// The trajectory of each integration mode (see [`Assessment::trajectory`]).
    pub chained: Trajectory,
    pub overlapping: Trajectory,
    pub metrics: ModeMetrics,
    /// The predicted body velocity at each test window's last sample [m/s],
    /// for predictors of velocity.
    pub velocity: Option<Vec<[f64; 3]>>,
    /// Its 1σ per axis [m/s], for predictors that give one.
    pub velocity_sigma: Option<Vec<[f64; 3]>>,
}

impl Assessment {
    /// The trajectory integrated by `integration`.
    pub fn trajectory(&self, integration: Integration) -> &Trajectory {
        match integration {
            Integration::Chained => &self.chained,
            Integration::Overlapping => &self.overlapping,
        }
    }
}

/// Velocity predictions and their truths, (n, 3) each [m/s].
pub struct Velocities<'a> {
    pub predicted: ArrayView2<'a, f64>,
    pub truth: ArrayView2<'a, f64>,
    /// The predictions' 1σ, (n, 3), when the predictor gives one.
    pub sigma: Option<ArrayView2<'a, f64>>,
}

/// Assesses one predictor's test-window predictions: step errors, both
/// trajectories and their metrics, and the velocity error when it predicts
/// velocities.
pub fn assess(
    windows: &TestWindows,
    dp_pred: Vec<[f64; 3]>,
    velocity: Option<Velocities>,
) -> Result<Assessment> {
    let step_errors = step_errors(windows, &dp_pred)?;
    let chained = trajectory(windows, &dp_pred, Integration::Chained)?;
    let overlapping = trajectory(windows, &dp_pred, Integration::Overlapping)?;
    let within = |v: &Velocities| {
        v.sigma.map(|sigma| {
            std::array::from_fn(|axis| {
                let errors = (&v.predicted.column(axis) - &v.truth.column(axis)).to_vec();
                share_within_sigma(errors, sigma.column(axis).iter().copied())
            })
        })
    };
    let metrics = ModeMetrics {
        chained: summarize(windows, &step_errors, &chained),
        overlapping: summarize(windows, &step_errors, &overlapping),
        velocity_rmse_mps: velocity.as_ref().map(|v| velocity_rmse(v.predicted, v.truth)).transpose()?,
        velocity_within_1sigma: velocity.as_ref().and_then(within),
    };
    Ok(Assessment {
        dp: dp_pred,
        step_errors,
        chained,
        overlapping,
        metrics,
        velocity: velocity.as_ref().map(|v| rows_from_array(v.predicted)).transpose()?,
        velocity_sigma: velocity.as_ref().and_then(|v| v.sigma).map(rows_from_array).transpose()?,
    })
}

/// The metrics of a trajectory, given the step errors of its predictions.
fn summarize(windows: &TestWindows, errors: &[f64], path: &Trajectory) -> Metrics {
    let n = errors.len() as f64;
    let rte =
        |horizon_s: f64| relative_trajectory_error(path, steps_spanning(horizon_s, windows.chained_step_s()));
    let (ate_m, rte_1s_m, rte_5s_m) = match path.integration {
        Integration::Chained => (Some(absolute_trajectory_error(path)), rte(1.0), rte(5.0)),
        Integration::Overlapping => (None, None, None),
    };
    let drift = &path.drift_m;
    // The anchor point guarantees a non-empty trajectory.
    let final_m = *drift.last().expect("trajectory holds at least its anchor point");
    let mut sorted = drift.clone();
    sorted.sort_by(f64::total_cmp);
    Metrics {
        drmse_m: (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
        dmae_m: errors.iter().sum::<f64>() / n,
        p50_m: percentile_of_sorted(&sorted, 0.5),
        p90_m: percentile_of_sorted(&sorted, 0.9),
        final_m,
        ate_m,
        rte_1s_m,
        rte_5s_m,
    }
}

/// Root mean squared norm of the velocity error, sqrt(mean_i |v_hat_i - v_i|^2),
/// over rows of (n, 3) velocities [m/s] (AirIO's velocity error).
pub fn velocity_rmse(predicted: ArrayView2<f64>, truth: ArrayView2<f64>) -> Result<f64> {
    ensure!(
        predicted.dim() == truth.dim() && predicted.ncols() == 3 && predicted.nrows() > 0,
        "velocity predictions of shape {:?} for truths of shape {:?}",
        predicted.dim(),
        truth.dim()
    );
    let sum: f64 = (&predicted - &truth).mapv(|v| v * v).sum();
    Ok((sum / predicted.nrows() as f64).sqrt())
}

/// Percentile with linear interpolation between closest ranks (numpy's
/// default): rank h = (n - 1) q. `sorted` is ascending and non-empty,
/// `q` in [0, 1].
fn percentile_of_sorted(sorted: &[f64], q: f64) -> f64 {
    let rank = (sorted.len() - 1) as f64 * q;
    let below = rank.floor() as usize;
    let above = (below + 1).min(sorted.len() - 1);
    sorted[below] + (rank - below as f64) * (sorted[above] - sorted[below])
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Step and drift metrics under one integration mode, computed on their
    /// own (what `assess` must agree with).
    fn metrics(windows: &TestWindows, dp_pred: &[[f64; 3]], integration: Integration) -> Result<Metrics> {
        let errors = step_errors(windows, dp_pred)?;
        Ok(summarize(windows, &errors, &trajectory(windows, dp_pred, integration)?))
    }

    /// Metrics under both integration modes.
    fn evaluate(windows: &TestWindows, dp_pred: &[[f64; 3]]) -> Result<ModeMetrics> {
        Ok(assess(windows, dp_pred.to_vec(), None)?.metrics)
    }

    fn along_x(values: &[f64]) -> Vec<[f64; 3]> {
        values.iter().map(|&x| [x, 0.0, 0.0]).collect()
    }

    /// Six samples at x = 0..5, W = 3, four windows each truly moving 2 m.
    struct HandExample {
        starts: Vec<usize>,
        positions: Vec<[f64; 3]>,
        dp_true: Vec<[f64; 3]>,
    }

    impl HandExample {
        fn new() -> Self {
            Self {
                starts: vec![0, 1, 2, 3],
                positions: along_x(&[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]),
                dp_true: along_x(&[2.0; 4]),
            }
        }

        fn windows(&self) -> TestWindows<'_> {
            TestWindows::new(&self.starts, &self.positions, &self.dp_true, 3, 200).unwrap()
        }
    }

    fn assert_metrics(actual: Metrics, expected: Metrics) {
        let pairs = [
            (actual.drmse_m, expected.drmse_m),
            (actual.dmae_m, expected.dmae_m),
            (actual.p50_m, expected.p50_m),
            (actual.p90_m, expected.p90_m),
            (actual.final_m, expected.final_m),
        ];
        for (a, e) in pairs {
            assert!((a - e).abs() < 1e-12, "{actual:?} != {expected:?}");
        }
        let optional = [
            (actual.ate_m, expected.ate_m),
            (actual.rte_1s_m, expected.rte_1s_m),
            (actual.rte_5s_m, expected.rte_5s_m),
        ];
        for (a, e) in optional {
            match (a, e) {
                (Some(a), Some(e)) => assert!((a - e).abs() < 1e-12, "{actual:?} != {expected:?}"),
                (a, e) => assert_eq!(a, e, "{actual:?} != {expected:?}"),
            }
        }
    }

    #[test]
    fn metrics_match_values_worked_out_by_hand() {
        let example = HandExample::new();
        let windows = example.windows();
        // Step errors 1, 0, 1, 0.
        let pred = along_x(&[1.0, 2.0, 3.0, 2.0]);
        let both = evaluate(&windows, &pred).unwrap();
        // Overlapping: estimates 0, 0+2, 2+3, 5+2 against x = 0, 1, 2, 3
        // (each window's first sample): drift 0, 1, 3, 4.
        assert_metrics(
            both.overlapping,
            Metrics {
                drmse_m: 0.5f64.sqrt(),
                dmae_m: 0.5,
                p50_m: 2.0,
                p90_m: 3.7,
                final_m: 4.0,
                ate_m: None,
                rte_1s_m: None,
                rte_5s_m: None,
            },
        );
        // Chained: windows 0 and 2; estimates 0, 1, 4 against x = 0, 2, 4:
        // drift 0, 1, 0 -> sorted 0, 0, 1; ATE sqrt(1 / 3). At 200 Hz a
        // chained step is 10 ms, so 1 s needs 100 steps: no RTE.
        assert_metrics(
            both.chained,
            Metrics {
                drmse_m: 0.5f64.sqrt(),
                dmae_m: 0.5,
                p50_m: 0.0,
                p90_m: 0.8,
                final_m: 0.0,
                ate_m: Some((1.0f64 / 3.0).sqrt()),
                rte_1s_m: None,
                rte_5s_m: None,
            },
        );
        let chained = trajectory(&windows, &pred, Integration::Chained).unwrap();
        assert_eq!(chained.sample_indices, vec![0, 2, 4]);
        assert_eq!(chained.estimated, along_x(&[0.0, 1.0, 4.0]));
        assert_eq!(chained.truth, along_x(&[0.0, 2.0, 4.0]));
        assert_eq!(chained.drift_m, vec![0.0, 1.0, 0.0]);
        let overlapping = trajectory(&windows, &pred, Integration::Overlapping).unwrap();
        assert_eq!(overlapping.sample_indices, vec![0, 1, 2, 3]);
        assert_eq!(overlapping.drift_m, vec![0.0, 1.0, 3.0, 4.0]);
    }

    /// A helix sampled at 200 Hz with W = 10 windows over part of it.
    fn helix(samples: usize) -> Vec<[f64; 3]> {
        (0..samples)
            .map(|i| {
                let t = i as f64 * 0.005;
                [t.cos(), (1.3 * t).sin(), 0.2 * t]
            })
            .collect()
    }

    fn true_dp(starts: &[usize], positions: &[[f64; 3]], window: usize) -> Vec<[f64; 3]> {
        starts
            .iter()
            .map(|&s| {
                let (a, b) = (positions[s], positions[s + window - 1]);
                [b[0] - a[0], b[1] - a[1], b[2] - a[2]]
            })
            .collect()
    }

    #[test]
    fn perfect_predictions_have_zero_chained_drift_but_overlapping_drifts() {
        let positions = helix(700);
        let starts: Vec<usize> = (37..600).collect();
        let dp = true_dp(&starts, &positions, 10);
        let windows = TestWindows::new(&starts, &positions, &dp, 10, 200).unwrap();
        let both = evaluate(&windows, &dp).unwrap();
        assert_eq!(both.chained.drmse_m, 0.0);
        assert!(both.chained.final_m < 1e-12 && both.chained.p90_m < 1e-12, "{both:?}");
        assert!(both.overlapping.final_m > 1.0, "{both:?}");
        let chained = trajectory(&windows, &dp, Integration::Chained).unwrap();
        // 563 windows chained at stride 9: windows 0, 9, ..., 558 plus the anchor.
        assert_eq!(chained.sample_indices.len(), 1 + 63);
        assert_eq!(chained.sample_indices[1], 37 + 9);
    }

    #[test]
    fn overlapping_counts_each_displacement_w_minus_1_times() {
        // Constant velocity v per sample: every true dp is (W-1) v, so the
        // study's sum after t windows is (W-1) v t against a true v t,
        // drift (W-2) |v| t.
        let window = 10;
        let v = [0.01, -0.02, 0.005];
        let positions: Vec<[f64; 3]> = (0..300).map(|i| v.map(|component| component * i as f64)).collect();
        let starts: Vec<usize> = (0..200).collect();
        let dp = true_dp(&starts, &positions, window);
        let windows = TestWindows::new(&starts, &positions, &dp, window, 200).unwrap();
        let speed = distance(&v, &[0.0; 3]);
        let traj = trajectory(&windows, &dp, Integration::Overlapping).unwrap();
        assert_eq!(traj.drift_m.len(), 200);
        for (t, drift) in traj.drift_m.iter().enumerate() {
            let expected = (window - 2) as f64 * speed * t as f64;
            assert!((drift - expected).abs() < 1e-9, "t {t}: {drift} vs {expected}");
        }
    }

    #[test]
    fn percentile_interpolates_linearly_like_numpy() {
        let sorted = [1.0, 2.0, 4.0, 8.0, 16.0];
        assert_eq!(percentile_of_sorted(&sorted, 0.5), 4.0);
        // numpy.percentile([1, 2, 4, 8, 16], 90) == 12.8
        assert!((percentile_of_sorted(&sorted, 0.9) - 12.8).abs() < 1e-12);
        assert_eq!(percentile_of_sorted(&[3.0], 0.9), 3.0);
    }

    #[test]
    fn malformed_windows_and_predictions_are_errors() {
        let example = HandExample::new();
        let (s, p, d) = (&example.starts[..], &example.positions[..], &example.dp_true[..]);
        let message = |r: Result<TestWindows>| r.err().map(|e| e.to_string()).unwrap_or_default();
        assert!(message(TestWindows::new(&[], p, &[], 3, 200)).contains("no test windows"));
        assert!(message(TestWindows::new(s, p, d, 1, 200)).contains("at least 2"));
        assert!(message(TestWindows::new(&[0, 2, 3, 4], p, d, 2, 200)).contains("consecutive"));
        assert!(message(TestWindows::new(s, p, d, 4, 200)).contains("ends at sample 6"));
        assert!(message(TestWindows::new(s, p, &d[..3], 3, 200)).contains("3 true displacements"));
        let windows = example.windows();
        let short = along_x(&[0.0; 3]);
        assert!(metrics(&windows, &short, Integration::Chained).is_err());
        let mut nan = along_x(&[0.0; 4]);
        nan[2][1] = f64::NAN;
        let err = evaluate(&windows, &nan).unwrap_err().to_string();
        assert!(err.contains("window 2 is not finite"), "{err}");
    }

    #[test]
    fn mode_metrics_serialize_as_the_summary_shape() {
        let overlapping = Metrics {
            drmse_m: 0.1,
            dmae_m: 0.2,
            p50_m: 0.3,
            p90_m: 0.4,
            final_m: 0.5,
            ate_m: None,
            rte_1s_m: None,
            rte_5s_m: None,
        };
        let chained = Metrics { ate_m: Some(0.6), rte_1s_m: Some(0.7), rte_5s_m: Some(0.8), ..overlapping };
        let both =
            ModeMetrics { chained, overlapping, velocity_rmse_mps: None, velocity_within_1sigma: None };
        let json = serde_json::to_value(both).unwrap();
        assert_eq!(json["chained"]["drmse_m"], 0.1);
        assert_eq!(json["chained"]["rte_5s_m"], 0.8);
        assert_eq!(json["overlapping"]["final_m"], 0.5);
        assert!(json["overlapping"].get("ate_m").is_none(), "{json}");
        let back: ModeMetrics = serde_json::from_value(json).unwrap();
        assert_eq!(back, both);
        assert_eq!(serde_json::to_string(&Integration::Overlapping).unwrap(), "\"overlapping\"");
    }

    #[test]
    fn summaries_key_the_metrics_by_the_integration_names() {
        let example = HandExample::new();
        let json = serde_json::to_value(evaluate(&example.windows(), &example.dp_true).unwrap()).unwrap();
        for mode in Integration::ALL {
            assert_eq!(serde_json::to_value(mode).unwrap(), mode.name());
            assert!(json.get(mode.name()).is_some(), "ModeMetrics has no {} field: {json}", mode.name());
        }
    }

    #[test]
    fn an_assessment_holds_what_the_separate_functions_compute() {
        let example = HandExample::new();
        let windows = example.windows();
        let pred = along_x(&[1.0, 2.0, 3.0, 2.0]);
        let truth = ndarray::array![[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
        let predicted = ndarray::array![[1.0, 0.0, 0.0], [0.0, 3.0, 4.0]];
        // σ = 1 on every axis: the errors (0, 0, 0) and (0, 3, 4) are within it on x only.
        let sigma = ndarray::Array2::ones((2, 3));
        let velocity =
            Velocities { predicted: predicted.view(), truth: truth.view(), sigma: Some(sigma.view()) };
        let assessment = assess(&windows, pred.clone(), Some(velocity)).unwrap();
        assert_eq!(assessment.metrics.velocity_within_1sigma, Some([1.0, 0.5, 0.5]));
        assert_eq!(assessment.velocity_sigma, Some(vec![[1.0; 3]; 2]));
        assert_eq!(assessment.velocity, Some(vec![[1.0, 0.0, 0.0], [0.0, 3.0, 4.0]]));
        assert_eq!(assessment.step_errors, step_errors(&windows, &pred).unwrap());
        for mode in Integration::ALL {
            assert_eq!(*assessment.trajectory(mode), trajectory(&windows, &pred, mode).unwrap());
            assert_eq!(assessment.metrics.of(mode), metrics(&windows, &pred, mode).unwrap());
        }
        let velocity = assessment.metrics.velocity_rmse_mps.unwrap();
        assert!((velocity - 12.5f64.sqrt()).abs() < 1e-12, "{velocity}");
        assert!(assess(&windows, along_x(&[0.0; 3]), None).is_err());
    }

    #[test]
    fn displacement_arrays_convert_to_rows() {
        let array = ndarray::array![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]];
        assert_eq!(rows_from_array(array.view()).unwrap(), vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        let wrong = ndarray::Array2::<f64>::zeros((2, 2));
        assert!(rows_from_array(wrong.view()).unwrap_err().to_string().contains("3 columns"));
    }

    #[test]
    fn velocity_rmse_is_the_root_mean_squared_error_norm() {
        // Errors of norm 1 and 5 (a 3-4-5 triangle): sqrt((1 + 25) / 2).
        let predicted = ndarray::array![[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
        let truth = ndarray::array![[0.0, 0.0, 0.0], [0.0, 3.0, 4.0]];
        let rmse = velocity_rmse(predicted.view(), truth.view()).unwrap();
        assert!((rmse - 13f64.sqrt()).abs() < 1e-12, "{rmse}");
        assert_eq!(velocity_rmse(truth.view(), truth.view()).unwrap(), 0.0);
        assert!(velocity_rmse(predicted.view(), truth.slice(ndarray::s![..1, ..])).is_err());
    }

    #[test]
    fn the_mean_over_seeds_is_field_wise_and_keeps_only_shared_optionals() {
        let one = Metrics {
            drmse_m: 1.0,
            dmae_m: 2.0,
            p50_m: 3.0,
            p90_m: 4.0,
            final_m: 5.0,
            ate_m: Some(1.0),
            rte_1s_m: Some(2.0),
            rte_5s_m: None,
        };
        let two = Metrics { drmse_m: 3.0, ate_m: Some(2.0), rte_1s_m: Some(4.0), rte_5s_m: Some(1.0), ..one };
        let runs = [
            ModeMetrics {
                chained: one,
                overlapping: one,
                velocity_rmse_mps: Some(0.2),
                velocity_within_1sigma: Some([0.6, 0.7, 0.8]),
            },
            ModeMetrics {
                chained: two,
                overlapping: two,
                velocity_rmse_mps: Some(0.4),
                velocity_within_1sigma: Some([0.8, 0.7, 0.6]),
            },
        ];
        let mean = ModeMetrics::mean(&runs);
        assert_eq!(mean.chained.drmse_m, 2.0);
        assert_eq!(mean.chained.dmae_m, 2.0);
        assert_eq!(mean.chained.ate_m, Some(1.5));
        assert_eq!(mean.chained.rte_1s_m, Some(3.0));
        assert_eq!(mean.chained.rte_5s_m, None, "one run has no RTE(5 s)");
        assert!((mean.velocity_rmse_mps.unwrap() - 0.3).abs() < 1e-12);
    }
}
