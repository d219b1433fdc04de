//! What a model makes of each input on its own, and the rotor drag the
//! ground truth shows: the two sides of reading what a KAN learned. A
//! KAN's first-layer edge ends in a hidden node, not in a velocity, so the
//! input-to-velocity curve is read off the whole predictor instead: one
//! input swept over the range the recording gives it, every other input at
//! its mean (a partial-dependence curve). The drag reference is a
//! least-squares fit of the body-frame specific force against the true
//! body velocity, which a quadrotor's rotor drag makes linear on the axes
//! across the thrust: f = -k v + c.

use anyhow::{ensure, Result};
use ndarray::{Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};

/// Points of each input's sweep.
pub const RESPONSE_POINTS: usize = 25;
/// The sweep runs between these quantiles of the input over the recording,
/// so it stays where the model has seen data.
const SWEEP_QUANTILES: [f64; 2] = [0.02, 0.98];

/// One input's partial-dependence curve.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct InputResponse {
    /// The feature column swept (a column of the window's full feature row).
    pub column: usize,
    /// The input's values, in its own physical units.
    pub x: Vec<f64>,
    /// The predicted targets at each value, one row per target axis, in
    /// the target's units.
    pub targets: Vec<Vec<f64>>,
}

/// Sweeps each of `columns` over its 2-98% range in `rows` (raw feature
/// rows), the other columns at their means, through `predict` (raw rows to
/// physical targets).
pub fn input_responses(
    rows: ArrayView2<f64>,
    columns: &[usize],
    mut predict: impl FnMut(ArrayView2<f64>) -> Result<Array2<f64>>,
) -> Result<Vec<InputResponse>> {
    ensure!(rows.nrows() > 1, "input responses need at least two feature rows, got {}", rows.nrows());
    // `rows` is not empty (checked above), so the mean exists.
    let mean = rows.mean_axis(Axis(0)).expect("rows were checked to be non-empty");
    let mut responses = Vec::with_capacity(columns.len());
    for &column in columns {
        ensure!(column < rows.ncols(), "feature column {column} of rows with {} columns", rows.ncols());
        let mut values = rows.column(column).to_vec();
        values.sort_by(f64::total_cmp);
        let [lo, hi] = SWEEP_QUANTILES.map(|q| super::percentile_of_sorted(&values, q));
        let x: Vec<f64> =
            (0..RESPONSE_POINTS).map(|n| lo + (hi - lo) * n as f64 / (RESPONSE_POINTS - 1) as f64).collect();
        let mut sweep = Array2::from_shape_fn((RESPONSE_POINTS, rows.ncols()), |(_, c)| mean[c]);
        for (n, &v) in x.iter().enumerate() {
            sweep[[n, column]] = v;
        }
        let predicted = predict(sweep.view())?;
        ensure!(
            predicted.nrows() == RESPONSE_POINTS,
            "the model gave {} rows for {RESPONSE_POINTS}",
            predicted.nrows()
        );
        let targets = predicted.columns().into_iter().map(|c| c.to_vec()).collect();
        responses.push(InputResponse { column, x, targets });
    }
    Ok(responses)
}

/// A straight line fitted by least squares.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct LineFit {
    pub slope: f64,
    pub intercept: f64,
    /// The share of the variance of y the line explains.
    pub r2: f64,
}

impl LineFit {
    /// `None` where x does not vary.
    pub fn of(x: &[f64], y: &[f64]) -> Option<LineFit> {
        let n = x.len().min(y.len()) as f64;
        let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
        let sxx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
        let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
        let syy: f64 = y.iter().map(|b| (b - my).powi(2)).sum();
        if sxx <= 0.0 || !sxx.is_finite() {
            return None;
        }
        let slope = sxy / sxx;
        // A constant y is a perfect line of slope 0.
        let r2 = if syy > 0.0 { sxy * sxy / (sxx * syy) } else { 1.0 };
        Some(LineFit { slope, intercept: my - slope * mx, r2 })
    }
}

/// Rotor drag on one body axis, from the ground truth.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct AxisDrag {
    /// k of f = -k v + c \[1/s\]: specific force on the axis against the true velocity along it.
    pub coefficient_per_s: f64,
    /// R² of that fit.
    pub r2: f64,
    /// The slope of the least-squares velocity from the force, dv/df
    /// [(m/s) / (m/s²)]: what a model predicting v from f alone would learn.
    pub velocity_per_force: f64,
}

/// Rotor drag per body axis of a recording's windows.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct DragFit {
    /// Windows fitted.
    pub windows: usize,
    /// x, y, z of the IMU frame; `None` where the fit has no spread.
    pub axes: [Option<AxisDrag>; 3],
}

/// The drag fit of windows whose mean body-frame specific force per axis is
/// `force` and whose true body velocity at the last sample is `velocity`,
/// both (n, 3).
pub fn drag_fit(force: ArrayView2<f64>, velocity: ArrayView2<f64>) -> DragFit {
    let axes = std::array::from_fn(|axis| {
        let (f, v) = (force.column(axis).to_vec(), velocity.column(axis).to_vec());
        let along = LineFit::of(&v, &f)?;
        let back = LineFit::of(&f, &v)?;
        Some(AxisDrag { coefficient_per_s: -along.slope, r2: along.r2, velocity_per_force: back.slope })
    });
    DragFit { windows: force.nrows(), axes }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn a_line_is_fitted_exactly_and_a_flat_x_has_none() {
        let x = [0.0, 1.0, 2.0, 3.0];
        let fit = LineFit::of(&x, &x.map(|v| 2.0 * v - 1.0)).unwrap();
        assert!((fit.slope - 2.0).abs() < 1e-12 && (fit.intercept + 1.0).abs() < 1e-12);
        assert!((fit.r2 - 1.0).abs() < 1e-12);
        // y = x² on symmetric x: no linear part at all.
        let x = [-2.0, -1.0, 0.0, 1.0, 2.0];
        assert!(LineFit::of(&x, &x.map(|v| v * v)).unwrap().r2 < 1e-12);
        assert!(LineFit::of(&[1.0, 1.0], &[0.0, 1.0]).is_none());
    }

    #[test]
    fn drag_is_read_back_from_forces_made_by_it() {
        // f = -0.4 v + 0.1 on y and z, thrust on x with no relation.
        let v = array![[0.0, -1.0, 2.0], [1.0, 0.5, -1.0], [2.0, 1.5, 0.0], [0.5, -2.0, 1.0]];
        let mut f = v.mapv(|v| -0.4 * v + 0.1);
        f.column_mut(0).assign(&array![9.8, 9.8, 9.8, 9.8]);
        let fit = drag_fit(f.view(), v.view());
        assert_eq!(fit.windows, 4);
        // A constant force says nothing about drag.
        assert!(fit.axes[0].is_none());
        for axis in 1..3 {
            let drag = fit.axes[axis].unwrap();
            assert!((drag.coefficient_per_s - 0.4).abs() < 1e-12 && (drag.r2 - 1.0).abs() < 1e-12);
            assert!((drag.velocity_per_force + 2.5).abs() < 1e-12, "{drag:?}");
        }
    }

    #[test]
    fn a_response_sweeps_one_column_with_the_others_at_their_means() {
        let rows = Array2::from_shape_fn((101, 3), |(r, c)| r as f64 * (c + 1) as f64);
        // y0 = 2 x1 + x2, y1 = x0.
        let responses = input_responses(rows.view(), &[1], |sweep| {
            Ok(Array2::from_shape_fn((sweep.nrows(), 2), |(n, axis)| match axis {
                0 => 2.0 * sweep[[n, 1]] + sweep[[n, 2]],
                _ => sweep[[n, 0]],
            }))
        })
        .unwrap();
        let r = &responses[0];
        assert_eq!((r.column, r.x.len(), r.targets.len()), (1, RESPONSE_POINTS, 2));
        // Column 1 runs 0..200: its 2% and 98% points.
        assert_eq!((r.x[0], r.x[RESPONSE_POINTS - 1]), (4.0, 196.0));
        assert!((LineFit::of(&r.x, &r.targets[0]).unwrap().slope - 2.0).abs() < 1e-12);
        // The other columns stay at their means: x0 = 50, x2 = 150.
        assert!(r.targets[1].iter().all(|&y| y == 50.0));
        assert!((r.targets[0][0] - (8.0 + 150.0)).abs() < 1e-12);
    }
}
