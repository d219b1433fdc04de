//! A 15-state error-state extended Kalman filter that fuses the IMU with a
//! body-frame velocity measurement (AirIO's filter, `EKF/ekf.py` of
//! Air-IO/Air-IO, written after J. Solà, "Quaternion kinematics for the
//! error-state Kalman filter", 2017, sections 5 and 7, local attitude error).
//!
//! # State
//! The nominal state is the attitude `R` (IMU to world, a unit quaternion),
//! the world velocity `v`, the world position `p`, the gyro bias `b_g` and
//! the accelerometer bias `b_a`. The error state has 15 entries, in this
//! order: `δθ` (attitude error in the IMU frame, `R_true = R Exp(δθ)`), `δv`,
//! `δp`, `δb_g`, `δb_a` (all additive).
//!
//! # Propagation
//! Over one IMU interval of `dt` seconds with the readings `ω_m`, `a_m`
//! (the mean of the interval's two samples, which makes the scheme second
//! order), with `ω = (ω_m - b_g) dt`, `f = a_m - b_a` and
//! `R_mid = R Exp(ω / 2)`:
//! - `R' = R Exp(ω)`, `a = R_mid f + g` (`g = [0, 0, -9.81]`),
//! - `v' = v + a dt`, `p' = p + v dt + a dt² / 2`, biases constant.
//!
//! The error transition `Φ` is the exact first-order Jacobian of that
//! discrete step (checked against finite differences in the tests), with
//! `J_r` the right Jacobian of SO(3) and `u = Exp(ω / 2) f`:
//! - `δθ' = Exp(ω)ᵀ δθ - J_r(ω) dt δb_g`,
//! - `∂a/∂δθ = -R [u]×`, `∂a/∂δb_g = R_mid [f]× J_r(ω / 2) dt / 2`, `∂a/∂δb_a = -R_mid`,
//! - `δv' = δv + ∂a dt`, `δp' = δp + δv dt + ∂a dt² / 2`.
//!
//! # Noise
//! Kalibr's continuous-time model, as `imu0/sensor.yaml` states it: white
//! noise densities `σ_g`, `σ_a` and bias random walks `σ_bg`, `σ_ba`. One
//! sample's white noise has variance `σ² / dt`, held over its interval, so
//! the discrete process noise is `σ_g² dt` on `δθ`, `σ_a² dt` on `δv`,
//! `σ_a² dt³ / 4` on `δp` with `σ_a² dt² / 2` between them, and `σ_b² dt` on
//! each bias.
//!
//! # Measurement
//! The network's body-frame velocity `z = Rᵀ v + n`, `n ~ N(0, diag(σ_v²))`,
//! with `H = [[Rᵀ v]×, Rᵀ, 0, 0, 0]`. The update uses the Joseph form
//! `P = (I - K H) P (I - K H)ᵀ + K R_n Kᵀ`, which keeps `P` symmetric and
//! positive definite under rounding where the short form `(I - K H) P` does
//! not, then injects the error into the nominal state and applies the reset
//! Jacobian `G = I - [δθ / 2]×` to the attitude block (Solà, eq. 287).

use crate::recording::GRAVITY_M_S2;
use anyhow::Result;
use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector3};

/// The error-state covariance.
pub type Covariance = SMatrix<f64, 15, 15>;
/// One error state (or a column of the covariance).
pub type ErrorState = SVector<f64, 15>;

/// Offsets of the error-state blocks.
pub const ATTITUDE: usize = 0;
pub const VELOCITY: usize = 3;
pub const POSITION: usize = 6;
pub const GYRO_BIAS: usize = 9;
pub const ACCEL_BIAS: usize = 12;

pub use crate::recording::ImuNoiseModel;

/// EuRoC's `imu0/sensor.yaml` (its ADIS16448, the same in every sequence):
/// what the tests simulate and the benchmark runs with.
pub const EUROC_NOISE: ImuNoiseModel = ImuNoiseModel {
    gyro_noise_density: 1.6968e-4,
    accel_noise_density: 2.0e-3,
    gyro_random_walk: 1.9393e-5,
    accel_random_walk: 3.0e-3,
};

/// World gravity: down along z, as EuRoC's world frame has it.
fn gravity() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -GRAVITY_M_S2)
}

/// The cross-product matrix: `skew(a) b = a × b`.
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// SO(3)'s right Jacobian: `Exp(φ + δ) ≈ Exp(φ) Exp(J_r(φ) δ)`.
pub fn right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let angle = phi.norm();
    let k = skew(phi);
    if angle < 1e-6 {
        // The series' leading terms: their θ² corrections (θ²/24 of 1/2,
        // θ²/120 of 1/6) move no entry by more than 1e-13 of itself here.
        return Matrix3::identity() - k * 0.5 + k * k * (1.0 / 6.0);
    }
    let a2 = angle * angle;
    Matrix3::identity() - k * ((1.0 - angle.cos()) / a2) + k * k * ((angle - angle.sin()) / (a2 * angle))
}

/// How an attitude error moves when `dtheta` is injected into the nominal
/// attitude: δθ⁺ = Log(Exp(dθ)⁻¹ Exp(δθ)), whose Jacobian at δθ = dθ is
/// I - [dθ/2]× to first order (Solà's ESKF reset).
fn attitude_reset(dtheta: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::identity() - skew(&(dtheta * 0.5))
}

fn exp(phi: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*phi)
}

/// The filter's nominal state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalState {
    /// IMU to world.
    pub attitude: UnitQuaternion<f64>,
    /// World frame [m/s].
    pub velocity: Vector3<f64>,
    /// World frame \[m\].
    pub position: Vector3<f64>,
    /// [rad/s]
    pub gyro_bias: Vector3<f64>,
    /// [m/s²]
    pub accel_bias: Vector3<f64>,
}

impl NominalState {
    /// The state one IMU interval of `dt` s later, with the interval's mean
    /// readings (see the module doc).
    pub fn propagate(&self, gyro: &Vector3<f64>, accel: &Vector3<f64>, dt: f64) -> NominalState {
        let omega = (gyro - self.gyro_bias) * dt;
        let specific_force = accel - self.accel_bias;
        let acceleration = (self.attitude * exp(&(omega * 0.5))) * specific_force + gravity();
        NominalState {
            attitude: self.attitude * exp(&omega),
            velocity: self.velocity + acceleration * dt,
            position: self.position + self.velocity * dt + acceleration * (0.5 * dt * dt),
            ..*self
        }
    }

    /// `self ⊕ δx`: the error added onto the nominal state.
    pub fn inject(&self, dx: &ErrorState) -> NominalState {
        let block = |at: usize| Vector3::new(dx[at], dx[at + 1], dx[at + 2]);
        NominalState {
            attitude: self.attitude * exp(&block(ATTITUDE)),
            velocity: self.velocity + block(VELOCITY),
            position: self.position + block(POSITION),
            gyro_bias: self.gyro_bias + block(GYRO_BIAS),
            accel_bias: self.accel_bias + block(ACCEL_BIAS),
        }
    }

    /// `self ⊖ base`: the error `δx` with `base ⊕ δx = self`.
    pub fn minus(&self, base: &NominalState) -> ErrorState {
        let mut dx = ErrorState::zeros();
        let blocks = [
            (ATTITUDE, (base.attitude.inverse() * self.attitude).scaled_axis()),
            (VELOCITY, self.velocity - base.velocity),
            (POSITION, self.position - base.position),
            (GYRO_BIAS, self.gyro_bias - base.gyro_bias),
            (ACCEL_BIAS, self.accel_bias - base.accel_bias),
        ];
        for (at, value) in blocks {
            dx.fixed_rows_mut::<3>(at).copy_from(&value);
        }
        dx
    }

    /// The velocity in the IMU frame, what the network measures.
    pub fn body_velocity(&self) -> Vector3<f64> {
        self.attitude.inverse() * self.velocity
    }
}

/// `Φ`, the error transition of [`NominalState::propagate`] at `state`.
pub fn transition(state: &NominalState, gyro: &Vector3<f64>, accel: &Vector3<f64>, dt: f64) -> Covariance {
    let omega = (gyro - state.gyro_bias) * dt;
    let specific_force = accel - state.accel_bias;
    let rotation = state.attitude.to_rotation_matrix().into_inner();
    let half = exp(&(omega * 0.5)).to_rotation_matrix().into_inner();
    let mid = rotation * half;
    let d_theta = -rotation * skew(&(half * specific_force));
    let d_gyro_bias = mid * skew(&specific_force) * right_jacobian(&(omega * 0.5)) * (0.5 * dt);
    let d_accel_bias = -mid;
    let mut phi = Covariance::identity();
    let mut set =
        |row: usize, col: usize, block: Matrix3<f64>| phi.fixed_view_mut::<3, 3>(row, col).copy_from(&block);
    set(ATTITUDE, ATTITUDE, exp(&omega).to_rotation_matrix().into_inner().transpose());
    set(ATTITUDE, GYRO_BIAS, -right_jacobian(&omega) * dt);
    for (col, da) in [(ATTITUDE, d_theta), (GYRO_BIAS, d_gyro_bias), (ACCEL_BIAS, d_accel_bias)] {
        set(VELOCITY, col, da * dt);
        set(POSITION, col, da * (0.5 * dt * dt));
    }
    set(POSITION, VELOCITY, Matrix3::identity() * dt);
    phi
}

/// The process noise added over one interval of `dt` s (see the module doc).
pub fn process_noise(noise: &ImuNoiseModel, dt: f64) -> Covariance {
    let mut q = Covariance::zeros();
    let accel = noise.accel_noise_density.powi(2);
    let mut diagonal = |at: usize, value: f64| {
        for i in at..at + 3 {
            q[(i, i)] += value;
        }
    };
    diagonal(ATTITUDE, noise.gyro_noise_density.powi(2) * dt);
    diagonal(VELOCITY, accel * dt);
    diagonal(POSITION, accel * dt.powi(3) / 4.0);
    diagonal(GYRO_BIAS, noise.gyro_random_walk.powi(2) * dt);
    diagonal(ACCEL_BIAS, noise.accel_random_walk.powi(2) * dt);
    for i in 0..3 {
        q[(VELOCITY + i, POSITION + i)] = accel * dt * dt / 2.0;
        q[(POSITION + i, VELOCITY + i)] = accel * dt * dt / 2.0;
    }
    q
}

/// `H`, the Jacobian of the body-velocity measurement at `state`.
pub fn velocity_jacobian(state: &NominalState) -> SMatrix<f64, 3, 15> {
    let mut h = SMatrix::<f64, 3, 15>::zeros();
    h.fixed_view_mut::<3, 3>(0, ATTITUDE).copy_from(&skew(&state.body_velocity()));
    h.fixed_view_mut::<3, 3>(0, VELOCITY)
        .copy_from(&state.attitude.inverse().to_rotation_matrix().into_inner());
    h
}

/// The nominal state and its error covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorStateEkf {
    pub state: NominalState,
    pub covariance: Covariance,
    noise: ImuNoiseModel,
    /// The gyro-bias axes (body x, y, z) that velocity updates leave alone:
    /// Schmidt's "consider" states, whose uncertainty the filter still
    /// carries (so the gain of every other state accounts for it) but whose
    /// value only the still start and the prior set.
    held_gyro_bias: [bool; 3],
}

/// What one velocity update saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityInnovation {
    /// `z - h(x)` before the update [m/s].
    pub residual: Vector3<f64>,
    /// Its normalised square `rᵀ S⁻¹ r` (χ² with 3 degrees of freedom for a consistent filter).
    pub normalized_squared: f64,
}

impl ErrorStateEkf {
    pub fn new(state: NominalState, covariance: Covariance, noise: ImuNoiseModel) -> Self {
        Self { state, covariance, noise, held_gyro_bias: [false; 3] }
    }

    /// The same filter with the gyro-bias axes `held` left alone by updates.
    pub fn holding_gyro_bias(self, held: [bool; 3]) -> Self {
        Self { held_gyro_bias: held, ..self }
    }

    /// One IMU interval of `dt` s with the interval's mean readings.
    pub fn propagate(&mut self, gyro: &Vector3<f64>, accel: &Vector3<f64>, dt: f64) {
        let phi = transition(&self.state, gyro, accel, dt);
        self.state = self.state.propagate(gyro, accel, dt);
        self.covariance = phi * self.covariance * phi.transpose() + process_noise(&self.noise, dt);
        self.symmetrize();
    }

    /// Fuses one body-frame velocity `measured` [m/s] with per-axis variance
    /// `variance` [(m/s)²]; an innovation covariance that cannot be inverted
    /// leaves the filter as it was and is an error. The Joseph form keeps the
    /// covariance right for any gain, the held axes' zeroed one included.
    pub fn update_body_velocity(
        &mut self,
        measured: &Vector3<f64>,
        variance: &Vector3<f64>,
    ) -> Result<VelocityInnovation> {
        let h = velocity_jacobian(&self.state);
        let noise = Matrix3::from_diagonal(variance);
        let innovation_cov = h * self.covariance * h.transpose() + noise;
        let inverse = innovation_cov
            .try_inverse()
            .ok_or_else(|| anyhow::anyhow!("the velocity update's innovation covariance is singular"))?;
        let mut gain = self.covariance * h.transpose() * inverse;
        for axis in (0..3).filter(|&axis| self.held_gyro_bias[axis]) {
            gain.row_mut(GYRO_BIAS + axis).fill(0.0);
        }
        let residual = measured - self.state.body_velocity();
        let dx = gain * residual;
        let keep = Covariance::identity() - gain * h;
        self.covariance = keep * self.covariance * keep.transpose() + gain * noise * gain.transpose();
        self.state = self.state.inject(&dx);
        let mut reset = Covariance::identity();
        let dtheta: Vector3<f64> = dx.fixed_rows::<3>(ATTITUDE).into();
        reset.fixed_view_mut::<3, 3>(ATTITUDE, ATTITUDE).copy_from(&attitude_reset(&dtheta));
        self.covariance = reset * self.covariance * reset.transpose();
        self.symmetrize();
        Ok(VelocityInnovation {
            residual,
            normalized_squared: (residual.transpose() * inverse * residual)[0],
        })
    }

    /// Removes the asymmetry rounding leaves after each product.
    fn symmetrize(&mut self) {
        self.covariance = (self.covariance + self.covariance.transpose()) * 0.5;
    }

    /// The 1σ of the position per world axis \[m\].
    pub fn position_sigma(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.covariance[(POSITION + i, POSITION + i)].max(0.0).sqrt())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    pub(crate) use super::EUROC_NOISE;

    fn some_state() -> NominalState {
        NominalState {
            attitude: UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
            velocity: Vector3::new(0.8, -0.4, 0.3),
            position: Vector3::new(1.0, 2.0, -0.5),
            gyro_bias: Vector3::new(-0.002, 0.02, 0.08),
            accel_bias: Vector3::new(0.05, -0.1, 0.07),
        }
    }

    /// Central differences of `f(x ⊕ δx) ⊖ f(x)` by each error coordinate.
    fn numeric_jacobian<const M: usize>(
        state: &NominalState,
        f: impl Fn(&NominalState) -> SVector<f64, M>,
    ) -> SMatrix<f64, M, 15> {
        let step = 1e-6;
        let mut jac = SMatrix::<f64, M, 15>::zeros();
        for j in 0..15 {
            let mut dx = ErrorState::zeros();
            dx[j] = step;
            let plus = f(&state.inject(&dx));
            dx[j] = -step;
            let minus = f(&state.inject(&dx));
            jac.set_column(j, &((plus - minus) / (2.0 * step)));
        }
        jac
    }

    #[test]
    fn the_transition_is_the_jacobian_of_the_discrete_step() {
        let state = some_state();
        let (gyro, accel) = (Vector3::new(0.4, -1.3, 0.9), Vector3::new(1.2, 0.3, 9.5));
        // A long interval makes every second-order term visible.
        for dt in [0.005, 0.1] {
            let next = state.propagate(&gyro, &accel, dt);
            let numeric = numeric_jacobian(&state, |x| x.propagate(&gyro, &accel, dt).minus(&next));
            let analytic = transition(&state, &gyro, &accel, dt);
            let worst = (numeric - analytic).abs().max();
            assert!(worst < 1e-7, "dt {dt}: largest difference {worst}\n{analytic}\n{numeric}");
        }
    }

    #[test]
    fn the_measurement_jacobian_is_that_of_the_body_velocity() {
        let state = some_state();
        let numeric = numeric_jacobian(&state, |x| x.body_velocity());
        let worst = (numeric - velocity_jacobian(&state)).abs().max();
        assert!(worst < 1e-8, "largest difference {worst}");
    }

    #[test]
    fn the_right_jacobian_matches_exp_of_a_perturbed_angle() {
        for phi in [Vector3::new(0.3, -0.7, 1.2), Vector3::new(1e-8, 2e-8, -1e-8)] {
            let delta = Vector3::new(1e-6, -2e-6, 0.5e-6);
            let exact = (exp(&phi).inverse() * exp(&(phi + delta))).scaled_axis();
            let linear = right_jacobian(&phi) * delta;
            assert!((exact - linear).norm() < 1e-11, "{phi}: {exact} vs {linear}");
        }
    }

    /// Below 1e-6 rad the series replaces the closed form, whose 1 - cos θ
    /// cancels; checked against the stable 2 sin²(θ/2) / θ² for the k term,
    /// and the k² term on its own.
    #[test]
    fn the_right_jacobian_of_a_tiny_angle_has_the_series_terms() {
        let phi = Vector3::new(4e-7, -6e-7, 2e-7);
        let (angle, k) = (phi.norm(), skew(&phi));
        let jacobian = right_jacobian(&phi);
        let first = 2.0 * (angle / 2.0).sin().powi(2) / (angle * angle);
        let k_term = Matrix3::identity() - jacobian.transpose();
        let k_term = (k_term - (Matrix3::identity() - jacobian)) * 0.5;
        assert!((k_term + k * first).abs().max() < 1e-9 * (k * first).abs().max(), "{k_term}");
        let square_term = jacobian - Matrix3::identity() + k * first;
        let expected = k * k / 6.0;
        assert!(
            (square_term - expected).abs().max() < 1e-2 * expected.abs().max(),
            "{square_term} vs {expected}"
        );
    }

    /// Over one interval the velocity and the position are pushed by the
    /// same accelerometer sample (variance σ²/dt, through dt and dt²/2), so
    /// per axis their noise block is g gᵀ σ²/dt with g = (dt, dt²/2): rank 1.
    #[test]
    fn velocity_and_position_noise_come_from_one_accelerometer_sample() {
        let dt = 0.005;
        let q = process_noise(&EUROC_NOISE, dt);
        let sample_variance = EUROC_NOISE.accel_noise_density.powi(2) / dt;
        for axis in 0..3 {
            let (v, p) = (VELOCITY + axis, POSITION + axis);
            let expected = [[dt * dt, dt.powi(3) / 2.0], [dt.powi(3) / 2.0, dt.powi(4) / 4.0]];
            for (i, row) in [v, p].into_iter().enumerate() {
                for (j, col) in [v, p].into_iter().enumerate() {
                    let want = expected[i][j] * sample_variance;
                    assert!(
                        (q[(row, col)] - want).abs() <= 1e-12 * want,
                        "({row}, {col}): {} vs {want}",
                        q[(row, col)]
                    );
                }
            }
        }
    }

    /// The reset against the numerical Jacobian of δθ ↦ Log(Exp(dθ)⁻¹ Exp(δθ))
    /// at δθ = dθ, which it matches to second order in dθ.
    #[test]
    fn the_attitude_reset_is_the_jacobian_of_the_injected_error() {
        let dtheta = Vector3::new(0.012, -0.007, 0.009);
        let after = |error: Vector3<f64>| (exp(&dtheta).inverse() * exp(&error)).scaled_axis();
        let h = 1e-7;
        let numeric = Matrix3::from_fn(|row, col| {
            let step = Vector3::from_fn(|i, _| if i == col { h } else { 0.0 });
            (after(dtheta + step)[row] - after(dtheta - step)[row]) / (2.0 * h)
        });
        let worst = (numeric - attitude_reset(&dtheta)).abs().max();
        assert!(worst < 1e-4, "largest difference {worst}:\n{numeric}\n{}", attitude_reset(&dtheta));
    }

    #[test]
    fn the_position_sigma_is_read_from_the_position_rows() {
        let sigmas = ErrorState::from_fn(|i, _| 1.0 + i as f64);
        let filter = ErrorStateEkf::new(
            some_state(),
            Covariance::from_diagonal(&sigmas.component_mul(&sigmas)),
            EUROC_NOISE,
        );
        let expected: [f64; 3] = std::array::from_fn(|axis| 1.0 + (POSITION + axis) as f64);
        assert_eq!(filter.position_sigma(), expected);
    }

    #[test]
    fn minus_undoes_inject() {
        let state = some_state();
        let dx = ErrorState::from_fn(|i, _| 0.01 * (i as f64 - 7.0));
        let back = state.inject(&dx).minus(&state);
        assert!((back - dx).abs().max() < 1e-12, "{back}");
    }

    #[test]
    fn updates_keep_the_covariance_symmetric_and_positive_definite() {
        let mut filter = ErrorStateEkf::new(some_state(), Covariance::identity() * 1e-2, EUROC_NOISE);
        let (gyro, accel) = (Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.0, 0.2, 9.8));
        for k in 0..2000 {
            filter.propagate(&gyro, &accel, 0.005);
            if k % 10 == 0 {
                // Very precise measurements are where the short form loses definiteness.
                filter.update_body_velocity(&Vector3::new(0.5, 0.0, -0.1), &Vector3::repeat(1e-10)).unwrap();
            }
        }
        let p = filter.covariance;
        assert_eq!(p, p.transpose());
        let smallest = p.symmetric_eigenvalues().min();
        assert!(smallest > 0.0, "smallest eigenvalue {smallest}");
    }

    #[test]
    fn held_gyro_bias_axes_stay_put_while_the_others_are_updated() {
        let (gyro, accel) = (Vector3::new(0.4, -0.6, 0.5), Vector3::new(0.3, 0.2, 9.8));
        let run = |held: [bool; 3]| {
            let mut filter = ErrorStateEkf::new(some_state(), Covariance::identity() * 1e-2, EUROC_NOISE)
                .holding_gyro_bias(held);
            for k in 0..400 {
                filter.propagate(&gyro, &accel, 0.005);
                if k % 10 == 0 {
                    filter
                        .update_body_velocity(&Vector3::new(0.5, 0.1, -0.1), &Vector3::repeat(1e-3))
                        .unwrap();
                }
            }
            filter
        };
        let start = some_state().gyro_bias;
        let free = run([false; 3]);
        let held_z = run([false, false, true]);
        // Updated, every axis moves; held, z keeps its start exactly.
        for axis in 0..3 {
            assert!((free.state.gyro_bias[axis] - start[axis]).abs() > 1e-4, "{}", free.state.gyro_bias);
        }
        assert_eq!(held_z.state.gyro_bias[2], start[2]);
        assert!((held_z.state.gyro_bias[0] - start[0]).abs() > 1e-4);
        // Its uncertainty is carried, not shrunk by what it was not told.
        assert!(
            held_z.covariance[(GYRO_BIAS + 2, GYRO_BIAS + 2)]
                > free.covariance[(GYRO_BIAS + 2, GYRO_BIAS + 2)]
        );
        let p = held_z.covariance;
        assert_eq!(p, p.transpose());
        assert!(p.symmetric_eigenvalues().min() > 0.0);
    }

    #[test]
    fn noise_models_must_be_positive() {
        assert!(EUROC_NOISE.checked().is_ok());
        let err = ImuNoiseModel { accel_random_walk: 0.0, ..EUROC_NOISE }.checked().unwrap_err().to_string();
        assert!(err.contains("accelerometer random walk"), "{err}");
    }

    /// A smooth flight with analytic position and Z-Y-X Euler attitude,
    /// whose IMU readings are computed exactly.
    struct SmoothFlight;

    impl SmoothFlight {
        /// (position, velocity, acceleration) in the world at `t`.
        fn translation(t: f64) -> [Vector3<f64>; 3] {
            let w = [0.5, 0.7, 0.3];
            let amp = [2.0, 1.5, 0.5];
            let p = Vector3::from_fn(|i, _| amp[i] * (w[i] * t).sin());
            let v = Vector3::from_fn(|i, _| amp[i] * w[i] * (w[i] * t).cos());
            let a = Vector3::from_fn(|i, _| -amp[i] * w[i] * w[i] * (w[i] * t).sin());
            [p, v, a]
        }

        /// (roll, pitch, yaw) and their rates at `t`.
        fn angles(t: f64) -> ([f64; 3], [f64; 3]) {
            let (roll, pitch, yaw) = (0.2 * (0.9 * t).sin(), 0.15 * (0.6 * t).cos(), 0.4 * t);
            let rates = [0.2 * 0.9 * (0.9 * t).cos(), -0.15 * 0.6 * (0.6 * t).sin(), 0.4];
            ([roll, pitch, yaw], rates)
        }

        fn attitude(t: f64) -> UnitQuaternion<f64> {
            let ([roll, pitch, yaw], _) = Self::angles(t);
            UnitQuaternion::from_euler_angles(roll, pitch, yaw)
        }

        /// The true state at `t` with the given biases.
        fn state(t: f64, gyro_bias: Vector3<f64>, accel_bias: Vector3<f64>) -> NominalState {
            let [p, v, _] = Self::translation(t);
            NominalState { attitude: Self::attitude(t), velocity: v, position: p, gyro_bias, accel_bias }
        }

        /// Noise-free, bias-free (gyro, accel) at `t`.
        fn imu(t: f64) -> (Vector3<f64>, Vector3<f64>) {
            let ([roll, pitch, _], [droll, dpitch, dyaw]) = Self::angles(t);
            // R = Rz(yaw) Ry(pitch) Rx(roll): body rates from the Euler rates.
            let rx = UnitQuaternion::from_euler_angles(roll, 0.0, 0.0);
            let ry = UnitQuaternion::from_euler_angles(0.0, pitch, 0.0);
            let gyro = Vector3::new(droll, 0.0, 0.0)
                + rx.inverse() * Vector3::new(0.0, dpitch, 0.0)
                + rx.inverse() * (ry.inverse() * Vector3::new(0.0, 0.0, dyaw));
            let [_, _, a] = Self::translation(t);
            (gyro, Self::attitude(t).inverse() * (a - gravity()))
        }
    }

    const RATE_HZ: f64 = 200.0;

    #[test]
    fn the_simulated_gyro_is_the_attitude_derivative() {
        let (t, h) = (3.7, 1e-6);
        let numeric = (SmoothFlight::attitude(t - h).inverse() * SmoothFlight::attitude(t + h)).scaled_axis()
            / (2.0 * h);
        let (gyro, _) = SmoothFlight::imu(t);
        assert!((numeric - gyro).norm() < 1e-8, "{numeric} vs {gyro}");
    }

    #[test]
    fn noise_free_propagation_reproduces_the_trajectory() {
        let dt = 1.0 / RATE_HZ;
        let zero = Vector3::zeros();
        let mut state = SmoothFlight::state(0.0, zero, zero);
        let seconds = 30.0;
        let steps = (seconds * RATE_HZ) as usize;
        let mut previous = SmoothFlight::imu(0.0);
        for k in 1..=steps {
            let now = SmoothFlight::imu(k as f64 * dt);
            state = state.propagate(&((previous.0 + now.0) * 0.5), &((previous.1 + now.1) * 0.5), dt);
            previous = now;
        }
        let truth = SmoothFlight::state(seconds, zero, zero);
        let error = state.minus(&truth);
        let position = error.fixed_rows::<3>(POSITION).norm();
        let attitude = error.fixed_rows::<3>(ATTITUDE).norm().to_degrees();
        // A second-order scheme at 200 Hz: millimetres after 30 s of pure integration.
        assert!(position < 5e-3 && attitude < 1e-3, "position {position} m, attitude {attitude} deg");
    }

    /// Average NEES over `runs` Monte-Carlo flights of `seconds`, at each
    /// whole second, for a filter whose IMU noise model is `assumed` while
    /// the simulated sensor follows EuRoC's.
    fn average_nees(runs: usize, seconds: usize, assumed: ImuNoiseModel) -> Vec<f64> {
        let dt = 1.0 / RATE_HZ;
        let velocity_sigma = 0.1;
        let initial_sigma = [0.01, 0.05, 0.01, 5e-3, 0.05];
        let mut p0 = Covariance::zeros();
        for (block, sigma) in initial_sigma.iter().enumerate() {
            for i in 0..3 {
                p0[(3 * block + i, 3 * block + i)] = sigma * sigma;
            }
        }
        let noise = EUROC_NOISE;
        let mut sums = vec![0.0; seconds];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        // Box-Muller: a standard normal from two uniforms.
        let mut gauss = || -> f64 {
            let (u, v): (f64, f64) = (rng.gen_range(f64::EPSILON..1.0), rng.gen());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        for _ in 0..runs {
            let mut gyro_bias = Vector3::new(-0.002, 0.02, 0.08);
            let mut accel_bias = Vector3::new(0.05, -0.1, 0.07);
            let truth0 = SmoothFlight::state(0.0, gyro_bias, accel_bias);
            // The start is drawn from the filter's own prior.
            let cholesky = p0.cholesky().expect("a diagonal prior with positive entries");
            let start_error = cholesky.l() * ErrorState::from_fn(|_, _| gauss());
            let mut filter = ErrorStateEkf::new(truth0.inject(&start_error), p0, assumed);
            let reading = |t: f64, gb: &Vector3<f64>, ab: &Vector3<f64>, gauss: &mut dyn FnMut() -> f64| {
                let (gyro, accel) = SmoothFlight::imu(t);
                let white = |density: f64, gauss: &mut dyn FnMut() -> f64| {
                    Vector3::new(gauss(), gauss(), gauss()) * (density / dt.sqrt())
                };
                (
                    gyro + gb + white(noise.gyro_noise_density, gauss),
                    accel + ab + white(noise.accel_noise_density, gauss),
                )
            };
            let mut previous = reading(0.0, &gyro_bias, &accel_bias, &mut gauss);
            for k in 1..=seconds * RATE_HZ as usize {
                let t = k as f64 * dt;
                for i in 0..3 {
                    gyro_bias[i] += noise.gyro_random_walk * dt.sqrt() * gauss();
                    accel_bias[i] += noise.accel_random_walk * dt.sqrt() * gauss();
                }
                let now = reading(t, &gyro_bias, &accel_bias, &mut gauss);
                filter.propagate(&((previous.0 + now.0) * 0.5), &((previous.1 + now.1) * 0.5), dt);
                previous = now;
                let truth = SmoothFlight::state(t, gyro_bias, accel_bias);
                if k % 10 == 0 {
                    let measured =
                        truth.body_velocity() + Vector3::new(gauss(), gauss(), gauss()) * velocity_sigma;
                    filter.update_body_velocity(&measured, &Vector3::repeat(velocity_sigma.powi(2))).unwrap();
                }
                if k % RATE_HZ as usize == 0 {
                    let error = truth.minus(&filter.state);
                    let inverse = filter.covariance.try_inverse().expect("a positive definite covariance");
                    sums[k / RATE_HZ as usize - 1] += (error.transpose() * inverse * error)[0];
                }
            }
        }
        sums.iter().map(|s| s / runs as f64).collect()
    }

    /// The chi-square quantile at standard-normal quantile `z` (Wilson-Hilferty).
    fn chi_square_quantile(dof: f64, z: f64) -> f64 {
        let c = 2.0 / (9.0 * dof);
        dof * (1.0 - c + z * c.sqrt()).powi(3)
    }

    #[test]
    fn the_filter_is_consistent_its_nees_within_the_chi_square_bounds() {
        let runs = 24;
        let dof = 15.0 * runs as f64;
        // 99% two-sided bounds of the average of `runs` 15-dof NEES values.
        let (low, high) =
            (chi_square_quantile(dof, -2.576) / runs as f64, chi_square_quantile(dof, 2.576) / runs as f64);
        let nees = average_nees(runs, 20, EUROC_NOISE);
        let outside: Vec<(usize, f64)> =
            nees.iter().copied().enumerate().filter(|(_, v)| *v < low || *v > high).collect();
        // At 99% per second, one of 20 seconds may fall outside by chance.
        assert!(outside.len() <= 1, "average NEES outside [{low:.2}, {high:.2}]: {outside:?} of {nees:?}");
        // The same test catches a filter that believes its IMU ten times better than it is.
        let scaled = |k: f64| ImuNoiseModel {
            gyro_noise_density: EUROC_NOISE.gyro_noise_density * k,
            accel_noise_density: EUROC_NOISE.accel_noise_density * k,
            gyro_random_walk: EUROC_NOISE.gyro_random_walk * k,
            accel_random_walk: EUROC_NOISE.accel_random_walk * k,
        };
        let overconfident = average_nees(runs, 20, scaled(0.1));
        assert!(overconfident.iter().filter(|v| **v > high).count() > 10, "{overconfident:?}");
        let underconfident = average_nees(runs, 20, scaled(10.0));
        assert!(underconfident.iter().filter(|v| **v < low).count() > 10, "{underconfident:?}");
    }
}
