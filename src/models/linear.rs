//! The linear baseline: ridge regression from the standardized features to
//! the standardized targets, fitted in closed form on the same training
//! windows as the models. A nonlinear model has to beat it before its
//! nonlinearity means anything.

use anyhow::{ensure, Context, Result};
use nalgebra::DMatrix;
#[cfg(test)]
use nalgebra::DVector;
use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};

/// Penalties tried, as multiples of the number of training windows (the
/// scale of X^T X for standardized columns); the one with the lowest
/// validation MSE is kept.
pub const RIDGE_PENALTIES: [f64; 5] = [1e-4, 1e-3, 1e-2, 1e-1, 1.0];

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ridge {
    /// The chosen penalty (absolute, on the squared weights).
    pub lambda: f64,
    pub inputs: usize,
    pub outputs: usize,
    /// (inputs + 1) x outputs, row-major; the last row is the intercept,
    /// which is not penalized.
    pub weights: Vec<f64>,
    /// Validation MSE (standardized) of the chosen penalty.
    pub val_mse: f64,
}

impl Ridge {
    /// Fits on standardized training rows and picks the penalty on the
    /// validation rows.
    pub fn fit(
        x_train: ArrayView2<f64>,
        y_train: ArrayView2<f64>,
        x_val: ArrayView2<f64>,
        y_val: ArrayView2<f64>,
    ) -> Result<Ridge> {
        let (n, inputs) = x_train.dim();
        ensure!(n >= 2 && y_train.nrows() == n, "ridge needs at least 2 training rows with targets");
        ensure!(
            x_val.nrows() >= 1 && x_val.ncols() == inputs,
            "ridge needs validation rows of {inputs} features"
        );
        let system = NormalEquations::of(x_train, y_train);
        let mut best: Option<Ridge> = None;
        for multiple in RIDGE_PENALTIES {
            let mut candidate = system.solve(multiple * n as f64)?;
            let pred = candidate.predict(x_val)?;
            candidate.val_mse = (&pred - &y_val).mapv(|v| v * v).mean().unwrap_or(f64::INFINITY);
            if best.as_ref().is_none_or(|b| candidate.val_mse < b.val_mse) {
                best = Some(candidate);
            }
        }
        // RIDGE_PENALTIES is non-empty, so the loop set `best`.
        Ok(best.expect("at least one penalty was tried"))
    }

    /// Fits on standardized training rows with a penalty chosen elsewhere
    /// (a refit for the penalty that folds of flights chose), `val_mse`
    /// being the validation MSE that chose it.
    pub fn fit_with_penalty(
        x_train: ArrayView2<f64>,
        y_train: ArrayView2<f64>,
        lambda: f64,
        val_mse: f64,
    ) -> Result<Ridge> {
        ensure!(
            x_train.nrows() >= 2 && y_train.nrows() == x_train.nrows(),
            "ridge needs at least 2 training rows with targets"
        );
        ensure!(
            lambda.is_finite() && lambda >= 0.0,
            "a ridge penalty must be finite and not negative, got {lambda}"
        );
        Ok(Ridge { val_mse, ..NormalEquations::of(x_train, y_train).solve(lambda)? })
    }

    /// Standardized predictions for standardized rows.
    pub fn predict(&self, x: ArrayView2<f64>) -> Result<Array2<f64>> {
        ensure!(
            x.ncols() == self.inputs && self.weights.len() == (self.inputs + 1) * self.outputs,
            "the linear baseline takes {} features, the rows have {}",
            self.inputs,
            x.ncols()
        );
        let w = Array2::from_shape_vec((self.inputs + 1, self.outputs), self.weights.clone())?;
        Ok(with_intercept(x).dot(&w))
    }
}

/// The normal equations of a least-squares fit with an unpenalized intercept.
struct NormalEquations {
    gram: Array2<f64>,
    cross: Array2<f64>,
    inputs: usize,
    outputs: usize,
}

impl NormalEquations {
    fn of(x: ArrayView2<f64>, y: ArrayView2<f64>) -> NormalEquations {
        let augmented = with_intercept(x);
        NormalEquations {
            gram: augmented.t().dot(&augmented),
            cross: augmented.t().dot(&y),
            inputs: x.ncols(),
            outputs: y.ncols(),
        }
    }

    /// The weights for penalty `lambda` on every weight but the intercept's.
    fn solve(&self, lambda: f64) -> Result<Ridge> {
        let (inputs, outputs) = (self.inputs, self.outputs);
        let d = inputs + 1;
        let rhs = DMatrix::from_fn(d, outputs, |r, c| self.cross[[r, c]]);
        let mut a = DMatrix::from_fn(d, d, |r, c| self.gram[[r, c]]);
        for i in 0..inputs {
            a[(i, i)] += lambda;
        }
        let solution = a.cholesky().context("ridge normal equations are not positive definite")?.solve(&rhs);
        let weights = (0..d).flat_map(|r| (0..outputs).map(move |c| (r, c))).map(|(r, c)| solution[(r, c)]);
        Ok(Ridge { lambda, inputs, outputs, weights: weights.collect(), val_mse: f64::INFINITY })
    }
}

fn with_intercept(x: ArrayView2<f64>) -> Array2<f64> {
    let mut out = Array2::<f64>::ones((x.nrows(), x.ncols() + 1));
    out.slice_mut(ndarray::s![.., ..x.ncols()]).assign(&x);
    out
}

/// Solves a small dense system with nalgebra (used by the tests to check
/// the normal equations independently).
#[cfg(test)]
fn least_squares(x: &DMatrix<f64>, y: &DVector<f64>) -> DVector<f64> {
    (x.transpose() * x).cholesky().unwrap().solve(&(x.transpose() * y))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn a_given_penalty_gives_the_weights_fit_chose_for_it() {
        let x = Array2::from_shape_fn((120, 3), |(r, c)| ((r * (c + 5)) % 13) as f64 / 6.0 - 1.0);
        let y =
            Array2::from_shape_fn((120, 2), |(r, c)| x[[r, c]] * 1.5 - x[[r, 2]] + 0.1 * ((r % 7) as f64));
        let chosen = Ridge::fit(x.view(), y.view(), x.view(), y.view()).unwrap();
        let again = Ridge::fit_with_penalty(x.view(), y.view(), chosen.lambda, chosen.val_mse).unwrap();
        assert_eq!(again, chosen);
        // Another penalty gives other weights: the penalty is really applied.
        let other = Ridge::fit_with_penalty(x.view(), y.view(), chosen.lambda * 1e3 + 10.0, 0.0).unwrap();
        assert!(other.weights.iter().zip(&chosen.weights).any(|(a, b)| (a - b).abs() > 1e-3));
        assert!(Ridge::fit_with_penalty(x.view(), y.view(), f64::NAN, 0.0).is_err());
    }

    #[test]
    fn recovers_an_exact_linear_map_with_intercept() {
        // y = 2 x0 - x1 + 0.5 and y2 = x1, noise-free: the smallest penalty wins
        // and reproduces the map to a few 1e-4.
        let x = Array2::from_shape_fn((200, 2), |(r, c)| ((r * (c + 3)) % 17) as f64 / 8.0 - 1.0);
        let y = Array2::from_shape_fn((200, 2), |(r, c)| {
            if c == 0 {
                2.0 * x[[r, 0]] - x[[r, 1]] + 0.5
            } else {
                x[[r, 1]]
            }
        });
        let ridge = Ridge::fit(x.view(), y.view(), x.view(), y.view()).unwrap();
        assert_eq!(ridge.lambda, RIDGE_PENALTIES[0] * 200.0);
        let pred = ridge.predict(array![[1.0, 1.0], [0.0, 0.0]].view()).unwrap();
        for (got, want) in pred.iter().zip([1.5, 1.0, 0.5, 0.0]) {
            assert!((got - want).abs() < 1e-2, "{got} vs {want}");
        }
        // The unpenalized least-squares solution is the λ → 0 limit.
        let xm = DMatrix::from_fn(200, 3, |r, c| if c < 2 { x[[r, c]] } else { 1.0 });
        let exact = least_squares(&xm, &DVector::from_fn(200, |r, _| y[[r, 0]]));
        assert!((exact[0] - 2.0).abs() < 1e-9 && (exact[2] - 0.5).abs() < 1e-9);
        assert!((ridge.weights[0] - exact[0]).abs() < 1e-2);
    }

    #[test]
    fn the_penalty_is_chosen_on_validation() {
        // Pure-noise targets: validation prefers the heaviest shrinkage.
        let x = Array2::from_shape_fn((300, 4), |(r, c)| (((r * 7 + c * 13) % 23) as f64 / 11.0) - 1.0);
        let y = Array2::from_shape_fn((300, 1), |(r, _)| (((r * 37) % 29) as f64 / 14.0) - 1.0);
        let (xv, yv) = (x.slice(ndarray::s![..100, ..]), y.slice(ndarray::s![100..200, ..]));
        let ridge = Ridge::fit(x.view(), y.view(), xv, yv).unwrap();
        assert_eq!(ridge.lambda, RIDGE_PENALTIES[RIDGE_PENALTIES.len() - 1] * 300.0);
        let err = ridge.predict(Array2::zeros((2, 3)).view()).unwrap_err().to_string();
        assert!(err.contains("takes 4 features"), "{err}");
    }
}
