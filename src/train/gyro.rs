//! A learned gyro calibration, TinyGC-Net's form (Liu et al., 2024): the
//! filter integrates `C·ω_raw − b` instead of the raw rate, with `C` a 3x3
//! correction (per-axis scale and misalignment) and `b` a bias, fitted on
//! the training flights' ground-truth attitude increments over short windows.
//!
//! The fit is a Levenberg-Marquardt least squares over the 12 parameters with
//! a central-difference Jacobian: each residual is the rotation between the
//! true and the integrated increment of one window, so nothing is
//! hand-differentiated. Each flight's bias random walk differs (EuRoC's
//! ADIS16448 reads 0.077-0.084 rad/s in z at rest), so `b` is the training
//! flights' mean; a filter still measures a flight's own bias where it
//! starts still, on the corrected rate.

use crate::dataset::AlignedSeries;
use anyhow::{ensure, Result};
use nalgebra::{DMatrix, DVector, Matrix3, SVector, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Length of the windows whose attitude increments are fitted \[s\]: long
/// enough that the increment is well above the ground truth's noise (about
/// 0.1°), short enough that a bias error of 0.005 rad/s stays below 0.3°.
pub const FIT_WINDOW_S: f64 = 1.0;
/// Iterations of the fit; it converges in 3-5 on EuRoC.
const FIT_ITERATIONS: usize = 20;
/// The relative gain in cost below which the fit has converged.
const CONVERGED: f64 = 1e-8;
/// Step of the central differences on the 12 parameters.
const FD_STEP: f64 = 1e-6;

/// `ω = C·ω_raw − b` \[rad/s\].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GyroCalibration {
    /// `C`, row-major.
    pub correction: [[f64; 3]; 3],
    /// `b` \[rad/s\].
    pub bias: [f64; 3],
}

impl GyroCalibration {
    /// `C = I`, `b = 0`: the raw gyro.
    pub const IDENTITY: GyroCalibration =
        GyroCalibration { correction: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], bias: [0.0; 3] };

    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::from_fn(|r, c| self.correction[r][c])
    }

    /// The corrected rate of a raw gyro reading. The map is affine, so the
    /// corrected mean of raw readings is the correction of their mean.
    pub fn apply(&self, raw: &[f64; 3]) -> [f64; 3] {
        (self.matrix() * Vector3::from(*raw) - Vector3::from(self.bias)).into()
    }

    fn to_vector(self) -> SVector<f64, 12> {
        let mut v = SVector::<f64, 12>::zeros();
        for r in 0..3 {
            for c in 0..3 {
                v[3 * r + c] = self.correction[r][c];
            }
            v[9 + r] = self.bias[r];
        }
        v
    }

    fn from_vector(v: &SVector<f64, 12>) -> GyroCalibration {
        GyroCalibration {
            correction: std::array::from_fn(|r| std::array::from_fn(|c| v[3 * r + c])),
            bias: std::array::from_fn(|r| v[9 + r]),
        }
    }
}

/// A fitted calibration and how well the training flights' increments fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GyroFit {
    pub calibration: GyroCalibration,
    /// The recordings it was fitted on.
    pub flights: Vec<String>,
    /// How many windows of [`FIT_WINDOW_S`] were fitted.
    pub windows: usize,
    /// RMS of the windows' increment errors with the best bias alone (`C`
    /// the identity), and with the fitted calibration \[deg\].
    pub rms_bias_only_deg: f64,
    pub rms_fitted_deg: f64,
}

/// One window: the raw midpoint rates and their time steps, and the true
/// rotation from the body at its first sample to the body at its last.
struct Window {
    rates: Vec<(Vector3<f64>, f64)>,
    truth: UnitQuaternion<f64>,
}

fn fit_windows(series: &AlignedSeries, length: usize) -> Vec<Window> {
    let rows = &series.rows;
    let mut out = Vec::new();
    let mut start = 0;
    while start + length < rows.len() {
        let end = start + length;
        let rates = (start + 1..=end)
            .map(|i| {
                let mid = (Vector3::from(rows[i - 1].imu.gyro) + Vector3::from(rows[i].imu.gyro)) * 0.5;
                (mid, (rows[i].imu.t_ns - rows[i - 1].imu.t_ns) as f64 * 1e-9)
            })
            .collect();
        let truth = rows[start].truth.attitude().inverse() * rows[end].truth.attitude();
        out.push(Window { rates, truth });
        start = end;
    }
    out
}

/// The rotation a window's rates integrate to under `calibration`.
fn integrated(window: &Window, calibration: &GyroCalibration) -> UnitQuaternion<f64> {
    let (c, b) = (calibration.matrix(), Vector3::from(calibration.bias));
    window.rates.iter().fold(UnitQuaternion::identity(), |q, (rate, dt)| {
        q * UnitQuaternion::from_scaled_axis((c * rate - b) * *dt)
    })
}

/// The rotation vector from the integrated to the true increment \[rad\].
fn residual(window: &Window, calibration: &GyroCalibration) -> Vector3<f64> {
    (integrated(window, calibration).inverse() * window.truth).scaled_axis()
}

/// The sum of the windows' squared residuals: what the fit minimises.
fn cost(windows: &[Window], calibration: &GyroCalibration) -> f64 {
    windows.iter().map(|w| residual(w, calibration).norm_squared()).sum()
}

fn rms_deg(windows: &[Window], calibration: &GyroCalibration) -> f64 {
    (cost(windows, calibration) / windows.len() as f64).sqrt().to_degrees()
}

/// The 12 parameters' indices in `to_vector` order: `C` row-major, then `b`.
const EVERY_PARAMETER: [usize; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];
/// `b` alone.
const BIAS_ONLY: [usize; 3] = [9, 10, 11];

/// Fits the calibration on `flights` (each with ground truth, at `rate_hz`),
/// named `names` for the record.
pub fn fit(flights: &[&AlignedSeries], names: &[String], rate_hz: u32) -> Result<GyroFit> {
    let length = ((FIT_WINDOW_S * f64::from(rate_hz)).round() as usize).max(1);
    let windows: Vec<Window> = flights.iter().flat_map(|f| fit_windows(f, length)).collect();
    // 12 parameters want many more windows than that, spread over rotations
    // about every axis; 30 s of flight gives 30.
    ensure!(
        windows.len() >= 30,
        "the gyro calibration needs at least 30 s of ground truth on its training flights; they give {} s",
        windows.len()
    );
    let calibration = least_squares(&windows, &EVERY_PARAMETER);
    ensure!(
        calibration.matrix().determinant() > 0.5 && calibration.to_vector().iter().all(|v| v.is_finite()),
        "the gyro calibration did not converge (C = {:?}): do the training flights' ground truth and IMU \
         belong together?",
        calibration.correction
    );
    let bias_only = least_squares(&windows, &BIAS_ONLY);
    Ok(GyroFit {
        calibration,
        flights: names.to_vec(),
        windows: windows.len(),
        rms_bias_only_deg: rms_deg(&windows, &bias_only),
        rms_fitted_deg: rms_deg(&windows, &calibration),
    })
}

/// Levenberg-Marquardt on the parameters `free` from the identity, the
/// others kept at the identity's values.
fn least_squares(windows: &[Window], free: &[usize]) -> GyroCalibration {
    let mut theta = GyroCalibration::IDENTITY.to_vector();
    let mut damping = 1e-3;
    let mut current = cost(windows, &GyroCalibration::from_vector(&theta));
    for _ in 0..FIT_ITERATIONS {
        let (jtj, jtr) = normal_equations(windows, &theta, free);
        let mut improved = false;
        while damping < 1e6 {
            let lhs = &jtj + DMatrix::from_diagonal(&jtj.diagonal()) * damping;
            let Some(step) = lhs.cholesky().map(|ch| ch.solve(&(-&jtr))) else {
                damping *= 10.0;
                continue;
            };
            let mut candidate = theta;
            for (k, &p) in free.iter().enumerate() {
                candidate[p] += step[k];
            }
            let next = cost(windows, &GyroCalibration::from_vector(&candidate));
            if next < current {
                let converged = (current - next) <= CONVERGED * current;
                theta = candidate;
                current = next;
                damping = (damping * 0.3).max(1e-9);
                improved = !converged;
                break;
            }
            damping *= 10.0;
        }
        if !improved {
            break;
        }
    }
    GyroCalibration::from_vector(&theta)
}

/// `JᵀJ` and `Jᵀr` of the stacked residuals at `theta` for the parameters
/// `free`, `J` by central differences.
fn normal_equations(
    windows: &[Window],
    theta: &SVector<f64, 12>,
    free: &[usize],
) -> (DMatrix<f64>, DVector<f64>) {
    let at = GyroCalibration::from_vector(theta);
    let shifted = |p: usize, sign: f64| {
        let mut t = *theta;
        t[p] += sign * FD_STEP;
        GyroCalibration::from_vector(&t)
    };
    let plus: Vec<GyroCalibration> = free.iter().map(|&p| shifted(p, 1.0)).collect();
    let minus: Vec<GyroCalibration> = free.iter().map(|&p| shifted(p, -1.0)).collect();
    let n = free.len();
    let mut jtj = DMatrix::<f64>::zeros(n, n);
    let mut jtr = DVector::<f64>::zeros(n);
    for w in windows {
        let r = residual(w, &at);
        let j = DMatrix::<f64>::from_fn(3, n, |row, k| {
            (residual(w, &plus[k])[row] - residual(w, &minus[k])[row]) / (2.0 * FD_STEP)
        });
        jtj += j.transpose() * &j;
        jtr += j.transpose() * DVector::from_column_slice(r.as_slice());
    }
    (jtj, jtr)
}

/// The attitude at every sample of `series` from `first` on, integrating
/// the corrected gyro alone from the true attitude at `first`, less a
/// constant residual bias `bias` \[rad/s\] on the corrected rate.
pub fn gyro_only_attitudes(
    series: &AlignedSeries,
    first: usize,
    calibration: &GyroCalibration,
    bias: &[f64; 3],
) -> Vec<UnitQuaternion<f64>> {
    let rows = &series.rows[first..];
    let bias = Vector3::from(*bias);
    let mut attitude = rows[0].truth.attitude();
    let mut out = vec![attitude];
    for pair in rows.windows(2) {
        let dt = (pair[1].imu.t_ns - pair[0].imu.t_ns) as f64 * 1e-9;
        let raw = (Vector3::from(pair[0].imu.gyro) + Vector3::from(pair[1].imu.gyro)) * 0.5;
        let rate = Vector3::from(calibration.apply(&raw.into())) - bias;
        attitude *= UnitQuaternion::from_scaled_axis(rate * dt);
        out.push(attitude);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::AlignedSample;
    use crate::recording::{GroundTruthSample, ImuSample};

    /// A flight turning about all three axes at once, its gyro reading
    /// `C_true⁻¹ (ω + b_true)`, so that `C_true·raw − b_true = ω`.
    fn simulated(correction: Matrix3<f64>, bias: Vector3<f64>, seconds: f64) -> AlignedSeries {
        let rate_hz = 200.0;
        let n = (seconds * rate_hz) as usize;
        let omega = |t: f64| {
            Vector3::new(0.8 * (1.3 * t).sin(), 0.6 * (0.7 * t + 1.0).cos(), 0.5 * (0.4 * t).sin() + 0.2)
        };
        let inverse = correction.try_inverse().expect("an invertible test correction");
        // Integrate the true rate finely, so that the truth is exact to far
        // below the fit's tolerance.
        let mut attitude = UnitQuaternion::identity();
        let mut rows = Vec::with_capacity(n);
        let dt = 1.0 / rate_hz;
        for i in 0..n {
            let t = i as f64 * dt;
            if i > 0 {
                let sub = 20;
                for k in 0..sub {
                    let tk = t - dt + (k as f64 + 0.5) * dt / sub as f64;
                    attitude *= UnitQuaternion::from_scaled_axis(omega(tk) * (dt / sub as f64));
                }
            }
            let q = attitude.quaternion();
            rows.push(AlignedSample {
                imu: ImuSample {
                    t_ns: (t * 1e9).round() as i64,
                    gyro: (inverse * (omega(t) + bias)).into(),
                    accel: [0.0, 0.0, 9.81],
                },
                truth: GroundTruthSample {
                    t_ns: (t * 1e9).round() as i64,
                    position: [0.0; 3],
                    orientation_wxyz: [q.w, q.i, q.j, q.k],
                    velocity: None,
                    gyro_bias: None,
                    accel_bias: None,
                },
            });
        }
        AlignedSeries { rows }
    }

    #[test]
    fn recovers_a_known_scale_misalignment_and_bias() {
        let correction = Matrix3::new(1.02, 0.004, -0.006, -0.003, 0.985, 0.005, 0.007, -0.002, 1.01);
        let bias = Vector3::new(-0.002, 0.021, 0.08);
        let flight = simulated(correction, bias, 120.0);
        let fit = fit(&[&flight], &["simulated".to_string()], 200).unwrap();
        let got = fit.calibration;
        for r in 0..3 {
            for c in 0..3 {
                assert!(
                    (got.correction[r][c] - correction[(r, c)]).abs() < 2e-4,
                    "C[{r}][{c}] = {} for {}",
                    got.correction[r][c],
                    correction[(r, c)]
                );
            }
            assert!((got.bias[r] - bias[r]).abs() < 2e-4, "b[{r}] = {} for {}", got.bias[r], bias[r]);
        }
        assert!(fit.rms_fitted_deg < 0.01, "{fit:?}");
        assert!(fit.rms_bias_only_deg > 10.0 * fit.rms_fitted_deg, "{fit:?}");
        // Integrated alone, the corrected gyro follows the truth.
        let attitudes = gyro_only_attitudes(&flight, 0, &got, &[0.0; 3]);
        let last = flight.rows.last().unwrap().truth.attitude();
        assert!(attitudes.last().unwrap().angle_to(&last).to_degrees() < 0.2);
        let raw = gyro_only_attitudes(&flight, 0, &GyroCalibration::IDENTITY, &[0.0; 3]);
        assert!(raw.last().unwrap().angle_to(&last).to_degrees() > 5.0);
    }

    #[test]
    fn the_raw_gyro_of_a_perfect_imu_fits_the_identity() {
        let flight = simulated(Matrix3::identity(), Vector3::zeros(), 60.0);
        let fit = fit(&[&flight], &["perfect".to_string()], 200).unwrap();
        let v = fit.calibration.to_vector() - GyroCalibration::IDENTITY.to_vector();
        assert!(v.amax() < 1e-4, "{:?}", fit.calibration);
    }

    #[test]
    fn too_little_ground_truth_is_refused() {
        let flight = simulated(Matrix3::identity(), Vector3::zeros(), 10.0);
        let err = fit(&[&flight], &["short".to_string()], 200).unwrap_err().to_string();
        assert!(err.contains("at least 30 s") && err.contains("give 9 s"), "{err}");
    }
}
