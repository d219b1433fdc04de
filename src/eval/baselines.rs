//! Baselines computed on the same test windows as the models, so a model is
//! only called good when it beats them (PROTOCOL.md, "kanodo's protocol").

use super::TestWindows;
use crate::recording::{GroundTruthSample, ImuSample};
use anyhow::{bail, ensure, Context, Result};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Gravity magnitude removed in the world frame (EuRoC world z points up).
pub const GRAVITY_M_S2: f64 = 9.81;

/// Predicts no motion for every window.
pub fn zero_motion(windows: &TestWindows) -> Vec<[f64; 3]> {
    vec![[0.0; 3]; windows.len()]
}

/// Predicts, for every test window, the mean displacement of the training
/// split's windows (`train_dp`).
pub fn training_mean(windows: &TestWindows, train_dp: &[[f64; 3]]) -> Result<Vec<[f64; 3]>> {
    ensure!(!train_dp.is_empty(), "the training split has no windows to average");
    let mut mean = [0.0; 3];
    for dp in train_dp {
        for (axis, value) in mean.iter_mut().enumerate() {
            *value += dp[axis];
        }
    }
    let n = train_dp.len() as f64;
    Ok(vec![mean.map(|sum| sum / n); windows.len()])
}

/// Strapdown IMU dead reckoning over the test split, started from the true
/// state at the first test sample, returned as per-window
/// `dp = p_DR(s + W - 1) - p_DR(s)`.
///
/// `imu` and `ground_truth` are the aligned per-sample series the windows
/// index (sensor frame = body frame, as for EuRoC imu0). Only the initial
/// ground-truth state is used: pose, velocity (central difference of
/// ground-truth positions when the source has none, e.g. TUM) and biases
/// (held constant; zero when unknown). Each step integrates with the true
/// dt: orientation by the exponential map of the mean gyro rate, then the
/// world acceleration averaged over the step (trapezoid), which is exact for
/// constant rotation rate and constant world acceleration.
pub fn dead_reckoning(
    windows: &TestWindows,
    imu: &[ImuSample],
    ground_truth: &[GroundTruthSample],
) -> Result<Vec<[f64; 3]>> {
    ensure!(
        imu.len() == windows.positions.len() && ground_truth.len() == windows.positions.len(),
        "dead reckoning needs one IMU sample and one ground-truth row per aligned sample: \
         {} positions, {} IMU samples, {} ground-truth rows",
        windows.positions.len(),
        imu.len(),
        ground_truth.len()
    );
    let first = windows.starts[0];
    let end = windows.starts[windows.len() - 1] + windows.window;
    let positions = strapdown(&imu[first..end], ground_truth, first)
        .with_context(|| format!("dead reckoning from aligned sample {first}"))?;
    let offset = |sample: usize| sample - first;
    Ok(windows
        .starts
        .iter()
        .map(|&s| {
            let (from, to) = (positions[offset(s)], positions[offset(s + windows.window - 1)]);
            [to[0] - from[0], to[1] - from[1], to[2] - from[2]]
        })
        .collect())
}

/// Integrates `imu` from the ground-truth state at aligned sample `first`
/// (`imu[0]` is that sample); one position per IMU sample.
fn strapdown(
    imu: &[ImuSample],
    ground_truth: &[GroundTruthSample],
    first: usize,
) -> Result<Vec<[f64; 3]>> {
    let start = &ground_truth[first];
    let [w, x, y, z] = start.orientation_wxyz;
    let raw = Quaternion::new(w, x, y, z);
    ensure!(
        raw.norm().is_finite() && raw.norm() > 1e-9,
        "ground-truth orientation {:?} at t_ns {} is not a rotation",
        start.orientation_wxyz,
        start.t_ns
    );
    let mut orientation = UnitQuaternion::from_quaternion(raw);
    let mut position = Vector3::from(start.position);
    let mut velocity = Vector3::from(match start.velocity {
        Some(v) => v,
        None => velocity_from_positions(ground_truth, first)?,
    });
    let gyro_bias = Vector3::from(start.gyro_bias.unwrap_or([0.0; 3]));
    let accel_bias = Vector3::from(start.accel_bias.unwrap_or([0.0; 3]));
    let gravity = Vector3::new(0.0, 0.0, -GRAVITY_M_S2);
    let world_accel =
        |q: &UnitQuaternion<f64>, s: &ImuSample| q * (Vector3::from(s.accel) - accel_bias) + gravity;

    let mut positions = Vec::with_capacity(imu.len());
    positions.push(position.into());
    for pair in imu.windows(2) {
        let (now, next) = (&pair[0], &pair[1]);
        ensure!(
            next.t_ns > now.t_ns,
            "IMU timestamps must increase: {} then {}",
            now.t_ns,
            next.t_ns
        );
        let dt = (next.t_ns - now.t_ns) as f64 * 1e-9;
        let rate = (Vector3::from(now.gyro) + Vector3::from(next.gyro)) * 0.5 - gyro_bias;
        let next_orientation = orientation * UnitQuaternion::from_scaled_axis(rate * dt);
        let accel = (world_accel(&orientation, now) + world_accel(&next_orientation, next)) * 0.5;
        position += velocity * dt + accel * (0.5 * dt * dt);
        velocity += accel * dt;
        orientation = next_orientation;
        positions.push(position.into());
    }
    Ok(positions)
}

/// Velocity at aligned row `at` from neighbouring ground-truth rows with
/// distinct timestamps (an unbounded nearest match repeats rows at the
/// edges): central difference where both sides exist, one-sided otherwise.
fn velocity_from_positions(ground_truth: &[GroundTruthSample], at: usize) -> Result<[f64; 3]> {
    let t_at = ground_truth[at].t_ns;
    let before = ground_truth[..at].iter().rev().find(|row| row.t_ns < t_at);
    let after = ground_truth[at + 1..].iter().find(|row| row.t_ns > t_at);
    let (from, to) = match (before, after) {
        (Some(b), Some(a)) => (b, a),
        (Some(b), None) => (b, &ground_truth[at]),
        (None, Some(a)) => (&ground_truth[at], a),
        (None, None) => bail!(
            "cannot derive the initial velocity at t_ns {t_at}: no ground-truth row with another timestamp"
        ),
    };
    let dt = (to.t_ns - from.t_ns) as f64 * 1e-9;
    Ok([0, 1, 2].map(|axis| (to.position[axis] - from.position[axis]) / dt))
}
