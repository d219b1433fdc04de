//! Augmentation as TLIO and AirIO train (`train --augment N`): each training
//! flight is also seen as N noisy copies of its IMU, the same ground truth
//! and timestamps, so its windows come N + 1 times. A copy carries constant
//! per-axis gyro and accelerometer bias offsets, each drawn from a normal
//! of σ = random walk · √T (how far `imu0/sensor.yaml`'s bias random walk
//! wanders over the flight's T seconds), plus white noise of σ = density ·
//! √rate on every sample. Rotation about gravity is not offered: the
//! body-history inputs are yaw-invariant already. Validation windows are
//! never augmented.

use crate::dataset::{self, DatasetOptions, SplitPlan, SplitWindows};
use crate::log::LoggedRecording;
use crate::recording::{ImuNoiseModel, ImuSample, RecordingId};
use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// A standard normal draw (Box-Muller; `rand` 0.8 has no normal of its own
/// without `rand_distr`).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = 1.0 - rng.gen::<f64>(); // in (0, 1]: ln is finite
    let v: f64 = rng.gen();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// A noisy copy of `imu` recorded at `rate_hz` (see the module doc), drawn
/// from `seed`.
pub(crate) fn noisy_copy(
    imu: &[ImuSample],
    noise: &ImuNoiseModel,
    rate_hz: u32,
    seed: u64,
) -> Vec<ImuSample> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let seconds = match (imu.first(), imu.last()) {
        (Some(first), Some(last)) => (last.t_ns - first.t_ns) as f64 * 1e-9,
        _ => 0.0,
    };
    let mut draw = |sigma: f64| -> [f64; 3] { std::array::from_fn(|_| sigma * standard_normal(&mut rng)) };
    let gyro_offset = draw(noise.gyro_random_walk * seconds.sqrt());
    let accel_offset = draw(noise.accel_random_walk * seconds.sqrt());
    let rate = f64::from(rate_hz).sqrt();
    let (gyro_white, accel_white) = (noise.gyro_noise_density * rate, noise.accel_noise_density * rate);
    imu.iter()
        .map(|sample| {
            let (g, a) = (draw(gyro_white), draw(accel_white));
            ImuSample {
                t_ns: sample.t_ns,
                gyro: std::array::from_fn(|k| sample.gyro[k] + gyro_offset[k] + g[k]),
                accel: std::array::from_fn(|k| sample.accel[k] + accel_offset[k] + a[k]),
            }
        })
        .collect()
}

/// The training windows of `copies` noisy copies of `logged` (read from
/// `path` as recording `id`, its IMU recorded at `rate_hz`), split by `plan`
/// as its clean windows are; `None` for no copies or a plan without training
/// windows. The noise model is the file's `imu0/sensor.yaml`; each copy's
/// draws are seeded by the recording's IMU hash and the copy's number, so
/// every command that augments a flight sees the same copies.
pub(crate) fn augmented_training(
    logged: &LoggedRecording,
    id: &RecordingId,
    rate_hz: u32,
    path: &Path,
    options: &DatasetOptions,
    plan: SplitPlan,
    copies: u32,
) -> Result<Option<SplitWindows>> {
    if copies == 0 || plan == SplitPlan::ValOnly {
        return Ok(None);
    }
    let noise =
        super::fuse::imu_noise(path, None).context("--augment draws its noise from the IMU's noise model")?;
    // The hash is 16 hex digits by construction.
    let base = u64::from_str_radix(&id.imu_hash, 16).unwrap_or_default();
    let windows = (1..=copies)
        .map(|copy| {
            let imu = noisy_copy(&logged.imu, &noise, rate_hz, base ^ u64::from(copy));
            let split =
                dataset::build_split(&imu, &logged.ground_truth, options, plan).with_context(|| {
                    format!("building the windows of noisy copy {copy} of {}", path.display())
                })?;
            Ok(split.train)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Some(SplitWindows::concatenate(&windows.iter().collect::<Vec<_>>())?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fusion::ekf::EUROC_NOISE;

    #[test]
    fn a_copy_carries_the_bias_offsets_and_white_noise_it_is_told_to() {
        let imu: Vec<ImuSample> = (0..20_000)
            .map(|i| ImuSample { t_ns: i * 5_000_000, gyro: [0.1, -0.2, 0.3], accel: [0.0, 0.0, 9.81] })
            .collect();
        // Over 100 s: gyro offsets of σ 1.9e-4 rad/s, white noise 2.4e-3.
        let copies: Vec<Vec<ImuSample>> =
            (0..200).map(|seed| noisy_copy(&imu, &EUROC_NOISE, 200, seed)).collect();
        let seconds = 19_999.0 * 0.005;
        let mean = |c: &[ImuSample], k: usize| c.iter().map(|s| s.gyro[k]).sum::<f64>() / c.len() as f64;
        // Each copy's mean gyro minus the truth is its offset; their spread is the random walk's.
        let offsets: Vec<f64> = copies.iter().map(|c| mean(c, 2) - 0.3).collect();
        let spread = (offsets.iter().map(|o| o * o).sum::<f64>() / offsets.len() as f64).sqrt();
        let want = EUROC_NOISE.gyro_random_walk * f64::sqrt(seconds);
        assert!((spread / want - 1.0).abs() < 0.15, "offset spread {spread} for {want}");
        // Within a copy, the samples scatter about its offset by the white noise.
        let c = &copies[0];
        let m = mean(c, 0);
        let white = (c.iter().map(|s| (s.gyro[0] - m).powi(2)).sum::<f64>() / c.len() as f64).sqrt();
        let want = EUROC_NOISE.gyro_noise_density * f64::sqrt(200.0);
        assert!((white / want - 1.0).abs() < 0.03, "white noise {white} for {want}");
        // Times are kept; the same seed draws the same copy.
        assert!(c.iter().zip(&imu).all(|(a, b)| a.t_ns == b.t_ns));
        assert_eq!(noisy_copy(&imu, &EUROC_NOISE, 200, 7), noisy_copy(&imu, &EUROC_NOISE, 200, 7));
        assert_ne!(noisy_copy(&imu, &EUROC_NOISE, 200, 7), noisy_copy(&imu, &EUROC_NOISE, 200, 8));
    }
}
