//! `kanodo odometry`: a trajectory from an IMU and nothing else. A
//! body-velocity model, fed the filter's own attitude, updates the
//! error-state EKF over the whole recording from the first sample a window
//! with its history ends at. The estimate is computed from the IMU alone,
//! in its own frame (the start's, yaw 0); only then, where the file has
//! ground truth, is it judged: placed on the truth's start position and
//! heading, it gets `evaluate --fuse ekf`'s metrics beside zero motion and
//! the IMU alone, started alike, in the same filter.

use super::fuse::{heading_placement, FuseOptions, Trust};
use crate::dataset::{features_ending_at, ImuOnly, ImuSeries};
use crate::eval::{
    absolute_trajectory_error, attitude_error_deg, attitude_metrics, orientation_rmse_deg,
    relative_trajectory_error, steps_spanning, AttitudeMetrics, Integration, Trajectory,
};
use crate::fusion::ekf::NominalState;
use crate::fusion::run::{run_from, start_of, update_every, UPDATE_PERIOD_S};
use crate::fusion::{
    AttitudeHistory, FilterInit, FusedRun, GyroInput, HeldGyroBias, ImuNoiseModel, KnownStart,
    VelocityMeasurement,
};
use crate::recording::GroundTruthSample;
use crate::results::odometry::{AlignedChannels, Judgement, OdometryChannels, OdometryRow};
use crate::results::FilterSummary;
use crate::train::TrainedModel;
use anyhow::{bail, ensure, Context, Result};
use nalgebra::{UnitQuaternion, Vector3};
use ndarray::ArrayView2;

/// How the filter of `kanodo odometry` starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryOptions {
    /// `auto`, `rest` or `given` (never the truth: it only judges).
    pub init: FilterInit,
    /// The state of `--init velocity=...`.
    pub given: Option<KnownStart>,
    pub noise: ImuNoiseModel,
    /// `--gyro`; `None`: the model's calibration where it has one.
    pub gyro: Option<GyroInput>,
    pub hold_gyro_bias: HeldGyroBias,
}

/// The estimate over the whole recording, and the IMU alone in the same
/// filter from the same start (to judge it by).
pub struct Estimate {
    pub run: FusedRun,
    pub imu_only: FusedRun,
    /// The network's body velocity and its 1σ at each of `run.updates`.
    pub network: Vec<([f64; 3], Option<[f64; 3]>)>,
    pub filter: FilterSummary,
}

/// Runs `model` and the filter over `series` from the first sample the
/// model can predict at.
pub fn estimate(series: &ImuOnly, model: &mut TrainedModel, opts: &OdometryOptions) -> Result<Estimate> {
    ensure!(
        opts.init != FilterInit::Truth,
        "odometry never starts from the ground truth: the truth only judges"
    );
    let options = model.dataset.clone();
    let rate_hz = options.rate_hz;
    let kind = model.model.architecture().kind();
    ensure!(
        !options.target.is_world_dp(),
        "the {kind} model predicts {}; odometry fuses a body velocity (train with --target body-velocity)",
        options.target.name()
    );
    let first = options.first_window_end();
    ensure!(
        first + update_every(rate_hz) < series.sample_count(),
        "{} IMU samples are too few for odometry: the model's window and history need {} before its first velocity",
        series.sample_count(),
        first + 1
    );
    let fuse = FuseOptions {
        init: opts.init,
        imu_noise: None,
        velocity_noise: None,
        gyro: opts.gyro,
        hold_gyro_bias: opts.hold_gyro_bias,
    };
    let velocity_noise = fuse.velocity_noise(kind, model)?;
    let trust = Trust::of(kind, model, velocity_noise)?;
    let settings = fuse.settings(opts.noise, model)?;
    let mut network = Vec::new();
    let mut source = |end: usize, history: &AttitudeHistory| -> Result<VelocityMeasurement> {
        let row = features_ending_at(series, end, &options, &|i| history.at(i))?;
        let features = ArrayView2::from_shape((1, row.len()), &row)?;
        let (velocity, sigma) = model.predict_with_sigma(features)?;
        let measured = trust.measurement(&velocity, sigma.as_ref())?;
        network.push((measured.velocity, sigma.map(|s| std::array::from_fn(|axis| s[[0, axis]]))));
        Ok(measured)
    };
    let start = start_of(series, rate_hz, first, first, &settings, opts.given, Some(&mut source))?;
    let imu_only = run_from(series, rate_hz, first, first, &settings, start.clone(), None)?;
    let run = run_from(series, rate_hz, first, first, &settings, start, Some(&mut source))?;
    // The start may have asked the network too; the last ones are the updates'.
    let network = network.split_off(network.len() - run.updates.len());
    let filter = FilterSummary {
        init: opts.init,
        imu_noise: opts.noise,
        update_hz: Some(1.0 / UPDATE_PERIOD_S),
        velocity_noise: Some(velocity_noise),
        velocity_variance: run.mean_velocity_variance,
        still_start_s: run.still.map(|s| s.seconds),
        gyro_bias_start: run.gyro_bias_start,
        accel_bias_from_still: run.accel_bias_from_still,
        gyro: settings.gyro_input(),
        hold_gyro_bias: settings.hold_gyro_bias,
    };
    Ok(Estimate { run, imu_only, network, filter })
}

fn xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let q = q.quaternion();
    [q.i, q.j, q.k, q.w]
}

/// The samples the channels are written at: every update period from the
/// filter's start.
fn channel_samples(run: &FusedRun, rate_hz: u32, len: usize) -> Vec<usize> {
    (run.first..len).step_by(update_every(rate_hz)).collect()
}

/// The estimate's channels, in its own frame; `aligned` adds the copy placed on the truth.
pub fn channels(
    series: &ImuOnly,
    estimate: &Estimate,
    rate_hz: u32,
    aligned: Option<AlignedChannels>,
) -> OdometryChannels {
    let run = &estimate.run;
    let t = |i: usize| series.imu(i).t_ns;
    let poses = channel_samples(run, rate_hz, series.sample_count())
        .into_iter()
        .map(|i| {
            let s = run.at(i);
            (t(i), s.position.into(), xyzw(&s.attitude))
        })
        .collect();
    let at_updates = |f: fn(&NominalState) -> Vector3<f64>| -> Vec<[f64; 3]> {
        run.updates.iter().map(|&i| f(run.at(i)).into()).collect()
    };
    let network_sigma: Option<Vec<[f64; 3]>> = estimate.network.iter().map(|(_, sigma)| *sigma).collect();
    OdometryChannels {
        poses,
        update_t_ns: run.updates.iter().map(|&i| t(i)).collect(),
        network_velocity: estimate.network.iter().map(|(v, _)| *v).collect(),
        network_sigma,
        filter_velocity: at_updates(NominalState::body_velocity),
        position_sigma: run.updates.iter().map(|&i| run.position_sigma[i - run.first]).collect(),
        gyro_bias: at_updates(|s| s.gyro_bias),
        accel_bias: at_updates(|s| s.accel_bias),
        roll_pitch_yaw_deg: run
            .updates
            .iter()
            .map(|&i| {
                let (roll, pitch, yaw) = run.at(i).attitude.euler_angles();
                [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()]
            })
            .collect(),
        aligned,
    }
}

/// For each sample of `series`, the ground-truth row nearest in time within
/// half the truth's period (as the sound alignment matches), if any.
fn matched_truth(series: &ImuOnly, truth: &[GroundTruthSample]) -> Result<Vec<Option<GroundTruthSample>>> {
    let mut rows: Vec<&GroundTruthSample> =
        truth.iter().filter(|g| g.position.iter().all(|v| v.is_finite())).collect();
    rows.sort_by_key(|g| g.t_ns);
    ensure!(
        rows.len() >= 2,
        "the ground truth has {} rows with a finite position: too few to judge by",
        rows.len()
    );
    let mut gaps: Vec<i64> = rows.windows(2).map(|w| w[1].t_ns - w[0].t_ns).collect();
    gaps.sort_unstable();
    let tolerance = gaps[gaps.len() / 2] / 2;
    let mut next = 0;
    Ok(series
        .samples
        .iter()
        .map(|s| {
            while next < rows.len() && rows[next].t_ns < s.t_ns {
                next += 1;
            }
            let nearest = [next.checked_sub(1), (next < rows.len()).then_some(next)]
                .into_iter()
                .flatten()
                .min_by_key(|&j| (rows[j].t_ns - s.t_ns).abs())?;
            ((rows[nearest].t_ns - s.t_ns).abs() <= tolerance).then(|| *rows[nearest])
        })
        .collect())
}

/// A run placed on the truth at its first matched point, as a trajectory
/// over the matched points (every update period) with its attitudes.
fn placed(run: &FusedRun, points: &[(usize, GroundTruthSample)]) -> (Trajectory, Vec<UnitQuaternion<f64>>) {
    let (i0, truth0) = points[0];
    let rotation = heading_placement(run.at(i0).attitude, truth0.attitude());
    let (origin, start) = (Vector3::from(truth0.position), run.at(i0).position);
    let estimated: Vec<[f64; 3]> =
        points.iter().map(|&(i, _)| (origin + rotation * (run.at(i).position - start)).into()).collect();
    let attitudes = points.iter().map(|&(i, _)| rotation * run.at(i).attitude).collect();
    (trajectory(estimated, points), attitudes)
}

fn trajectory(estimated: Vec<[f64; 3]>, points: &[(usize, GroundTruthSample)]) -> Trajectory {
    let truth: Vec<[f64; 3]> = points.iter().map(|(_, g)| g.position).collect();
    let drift_m = estimated
        .iter()
        .zip(&truth)
        .map(|(e, t)| (0..3).map(|a| (e[a] - t[a]).powi(2)).sum::<f64>().sqrt())
        .collect();
    Trajectory {
        integration: Integration::Chained,
        sample_indices: points.iter().map(|(i, _)| *i).collect(),
        estimated,
        truth,
        drift_m,
    }
}

fn row(
    name: &str,
    trajectory: &Trajectory,
    step_s: f64,
    attitude: Option<crate::eval::AttitudeMetrics>,
) -> OdometryRow {
    OdometryRow {
        name: name.to_string(),
        ate_m: absolute_trajectory_error(trajectory),
        rte_1s_m: relative_trajectory_error(trajectory, steps_spanning(1.0, step_s)),
        rte_5s_m: relative_trajectory_error(trajectory, steps_spanning(5.0, step_s)),
        attitude,
    }
}

/// The estimate judged against `truth`: its rows, the IMU alone's and zero
/// motion's (`names`, in that order), and the placed copy for viewing.
pub fn judge(
    series: &ImuOnly,
    estimate: &Estimate,
    truth: &[GroundTruthSample],
    rate_hz: u32,
    names: [&str; 3],
) -> Result<(Judgement, AlignedChannels)> {
    let matched = matched_truth(series, truth)?;
    let points: Vec<(usize, GroundTruthSample)> =
        channel_samples(&estimate.run, rate_hz, series.sample_count())
            .into_iter()
            .filter_map(|i| matched[i].map(|g| (i, g)))
            .collect();
    if points.len() < 2 {
        bail!("the ground truth overlaps the estimate at {} points: too few to judge by", points.len());
    }
    let step_s = update_every(rate_hz) as f64 / f64::from(rate_hz);
    let t_ns: Vec<i64> = points.iter().map(|&(i, _)| series.imu(i).t_ns).collect();
    let mut rows = Vec::new();
    let mut aligned = None;
    for (name, run) in [(names[0], &estimate.run), (names[1], &estimate.imu_only)] {
        let (trajectory, attitudes) = placed(run, &points);
        let errors: Vec<[f64; 2]> =
            attitudes.iter().zip(&points).map(|(q, (_, g))| attitude_error_deg(q, &g.attitude())).collect();
        let truths: Vec<UnitQuaternion<f64>> = points.iter().map(|(_, g)| g.attitude()).collect();
        let attitude = AttitudeMetrics {
            orientation_rmse_deg: Some(orientation_rmse_deg(&attitudes, &truths)),
            ..attitude_metrics(&t_ns, &errors).context("judging the attitude")?
        };
        rows.push(row(name, &trajectory, step_s, Some(attitude)));
        if aligned.is_none() {
            let poses = t_ns
                .iter()
                .zip(&trajectory.estimated)
                .zip(&attitudes)
                .map(|((&t, &p), q)| (t, p, xyzw(q)))
                .collect();
            aligned = Some(AlignedChannels { poses, truth: trajectory.truth.clone() });
        }
    }
    let zero = trajectory(vec![points[0].1.position; points.len()], &points);
    rows.push(row(names[2], &zero, step_s, None));
    let seconds = (t_ns[t_ns.len() - 1] - t_ns[0]) as f64 * 1e-9;
    // `aligned` was set in the first iteration.
    let aligned = aligned.context("no run was judged")?;
    Ok((Judgement { points: points.len(), seconds, rows }, aligned))
}

/// `--init`: how odometry starts, as its flag spells it: `auto`, `rest`, or
/// `velocity=VX,VY,VZ,roll=DEG,pitch=DEG` (the body-frame velocity in m/s
/// and the attitude's roll and pitch; yaw 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartChoice {
    pub init: FilterInit,
    pub given: Option<KnownStart>,
}

impl std::str::FromStr for StartChoice {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let expected = || {
            format!("{text:?}: expected auto, rest, or velocity=VX,VY,VZ,roll=DEG,pitch=DEG (e.g. velocity=0.5,0,0,roll=2,pitch=-1)")
        };
        match text {
            "auto" => return Ok(StartChoice { init: FilterInit::Auto, given: None }),
            "rest" => return Ok(StartChoice { init: FilterInit::Rest, given: None }),
            _ => {}
        }
        let rest = text.strip_prefix("velocity=").ok_or_else(expected)?;
        let parts: Vec<&str> = rest.split(',').collect();
        let [vx, vy, vz, roll, pitch] = parts[..] else { return Err(expected()) };
        let number = |t: &str| t.trim().parse::<f64>().ok().filter(|v| v.is_finite());
        let angle = |t: &str, key: &str| t.strip_prefix(key).and_then(number);
        let (Some(vx), Some(vy), Some(vz), Some(roll), Some(pitch)) =
            (number(vx), number(vy), number(vz), angle(roll, "roll="), angle(pitch, "pitch="))
        else {
            return Err(expected());
        };
        let attitude = UnitQuaternion::from_euler_angles(roll.to_radians(), pitch.to_radians(), 0.0);
        let given = KnownStart {
            attitude,
            velocity: attitude * Vector3::new(vx, vy, vz),
            position: Vector3::zeros(),
        };
        Ok(StartChoice { init: FilterInit::Given, given: Some(given) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_start_is_auto_rest_or_a_given_body_velocity_and_tilt() {
        assert_eq!("auto".parse::<StartChoice>().unwrap().init, FilterInit::Auto);
        assert_eq!("rest".parse::<StartChoice>().unwrap().init, FilterInit::Rest);
        let given: StartChoice = "velocity=1,0,0,roll=0,pitch=90".parse().unwrap();
        let state = given.given.unwrap();
        assert_eq!(given.init, FilterInit::Given);
        // Pitched up by 90°, the body's forward velocity points down the world z axis.
        assert!((state.velocity - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12, "{:?}", state.velocity);
        for bad in
            ["truth", "velocity=1,0,0", "velocity=1,0,0,pitch=1,roll=2", "velocity=a,0,0,roll=0,pitch=0"]
        {
            assert!(bad.parse::<StartChoice>().is_err(), "{bad}");
        }
    }
}
