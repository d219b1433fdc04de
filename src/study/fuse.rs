//! `evaluate --fuse ekf`: each model's body velocity fused with the IMU by
//! the error-state EKF (`fusion`), with the network fed the filter's own
//! attitude, and the IMU alone in the same filter beside it. Each filter
//! becomes a predictor of its own: its dp per test window comes from its
//! path, so every metric and channel of the other predictors applies.

use super::prepare::{Prediction, Prepared};
use super::seeds::SeedModel;
use crate::dataset::{features_ending_at, Dataset, SplitWindows, Target};
use crate::eval::{attitude_error_deg, attitude_metrics, orientation_rmse_deg, Assessment, AttitudeMetrics};
use crate::fusion::{
    ekf::NominalState,
    run::{run_from, start_of, update_every, RunStart, VelocitySource, UPDATE_PERIOD_S},
    AttitudeHistory, FilterInit, FusedRun, FusionSettings, GyroInput, HeldGyroBias, ImuNoiseModel,
    KnownStart, VelocityMeasurement, VelocityNoise,
};
use crate::log;
use crate::recording::IMU_NOISE_FIELDS;
use crate::results::{FilterChannels, FilterSummary, Fused, FusedSeedRun, FusedSummary, ModelKind};
use crate::train::TrainedModel;
use anyhow::{bail, ensure, Context, Result};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use ndarray::{Array2, ArrayView2};
use std::path::Path;

/// What `--fuse ekf` was given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FuseOptions {
    pub init: FilterInit,
    /// `--imu-noise`, in place of the recording's `imu0/sensor.yaml`.
    pub imu_noise: Option<ImuNoiseModel>,
    /// `--velocity-noise`; `None`: the variance head's where the model has one.
    pub velocity_noise: Option<VelocityNoise>,
    /// `--gyro`; `None`: the model's calibration where it has one.
    pub gyro: Option<GyroInput>,
    /// `--hold-gyro-bias`.
    pub hold_gyro_bias: HeldGyroBias,
}

impl FuseOptions {
    /// The measurement noise for `model`: `--velocity-noise`, else the
    /// variance head's where the model has one, else its validation error.
    pub(crate) fn velocity_noise(&self, kind: ModelKind, model: &TrainedModel) -> Result<VelocityNoise> {
        let has_head = model.report.val_sigma_scale.is_some();
        match self.velocity_noise {
            Some(VelocityNoise::Head) if !has_head => bail!(
                "--velocity-noise head: the {kind} model has no variance head (train it with --variance-head, \
                 or leave --velocity-noise out)"
            ),
            Some(noise) => Ok(noise),
            None if has_head => Ok(VelocityNoise::Head),
            None => Ok(VelocityNoise::Validation),
        }
    }

    /// The filter's settings with `model`: `--gyro`, else the model's gyro
    /// calibration where it has one; its bias prior on that rate (the
    /// calibration's own bias is the training flights' mean, so what is
    /// left of it starts at zero).
    pub(crate) fn settings(&self, noise: ImuNoiseModel, model: &TrainedModel) -> Result<FusionSettings> {
        let fitted = model.report.gyro_calibration.as_ref().map(|fit| fit.calibration);
        let gyro_calibration = match (self.gyro, fitted) {
            (Some(GyroInput::Calibrated), None) => bail!(
                "--gyro calibrated: the model has no gyro calibration (train it again with this kanodo, or \
                 leave --gyro out)"
            ),
            (Some(GyroInput::Raw), _) => None,
            (Some(GyroInput::Calibrated) | None, fitted) => fitted,
        };
        let gyro_bias_prior = match gyro_calibration {
            Some(_) => Some([0.0; 3]),
            None => model.report.training_gyro_bias,
        };
        Ok(FusionSettings {
            init: self.init,
            noise,
            gyro_bias_prior,
            gyro_calibration,
            hold_gyro_bias: self.hold_gyro_bias,
        })
    }
}

/// How the filter trusts one model's predictions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Trust {
    /// The same variance per axis for every prediction.
    Constant([f64; 3]),
    /// Each prediction's calibrated σ² from the variance head, times the
    /// validation errors' correlation inflation.
    Head { inflation: [f64; 3] },
}

impl Trust {
    /// How far the filter trusts `model` (of `kind`) with `velocity_noise`:
    /// its validation error per axis, or its variance head's σ², each times
    /// its errors' autocorrelation inflation.
    pub(crate) fn of(kind: ModelKind, model: &TrainedModel, velocity_noise: VelocityNoise) -> Result<Trust> {
        let report = &model.report;
        let (Some(mse), Some(inflation)) = (report.val_velocity_mse, report.val_velocity_inflation) else {
            bail!(
                "the {kind} model records no velocity error on validation windows (saved by an older kanodo, \
                 trained without validation, or not a body-velocity model): train it again with --target \
                 body-velocity to fuse it"
            );
        };
        Ok(match velocity_noise {
            VelocityNoise::Validation => {
                Trust::Constant(std::array::from_fn(|axis| mse[axis] * inflation[axis]))
            }
            VelocityNoise::Head => Trust::Head { inflation },
        })
    }

    pub(crate) fn measurement(
        self,
        velocity: &Array2<f64>,
        sigma: Option<&Array2<f64>>,
    ) -> Result<VelocityMeasurement> {
        let variance = match self {
            Trust::Constant(variance) => variance,
            Trust::Head { inflation } => {
                let sigma = sigma.context("the model's variance head gave no σ")?;
                std::array::from_fn(|axis| sigma[[0, axis]].powi(2) * inflation[axis])
            }
        };
        Ok(VelocityMeasurement { velocity: std::array::from_fn(|axis| velocity[[0, axis]]), variance })
    }
}

/// Parses `--imu-noise G,A,GW,AW` (the four `sensor.yaml` values).
pub fn parse_imu_noise(text: &str) -> Result<ImuNoiseModel> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>().with_context(|| format!("--imu-noise: {v:?} is not a number")))
        .collect::<Result<_>>()?;
    let Ok(values) = <[f64; 4]>::try_from(values.as_slice()) else {
        bail!("--imu-noise takes four numbers, {}; got {}", IMU_NOISE_FIELDS.join(","), values.len());
    };
    ImuNoiseModel::in_field_order(values).checked()
}

/// The IMU noise model: `--imu-noise`, else the `imu0/sensor.yaml` that
/// convert stored in the file's `sensor/imu0` metadata record.
pub fn imu_noise(path: &Path, given: Option<ImuNoiseModel>) -> Result<ImuNoiseModel> {
    if let Some(noise) = given {
        return Ok(noise);
    }
    let record = format!("{}imu0", log::SENSOR_METADATA_PREFIX);
    let fields = log::read_metadata(path, &record)?.unwrap_or_default();
    let origin = format!("{}: metadata record {record}", path.display());
    let noise = ImuNoiseModel::from_sensor_fields(|name| fields.get(name).map(String::as_str), &origin)?;
    noise.with_context(|| {
        format!(
            "{} has no imu0/sensor.yaml noise values (metadata record {record}); give the four with --imu-noise {}",
            path.display(),
            IMU_NOISE_FIELDS.join(",")
        )
    })
}

/// Refuses what `--fuse` cannot do, before anything is trained or read.
pub fn check(target: Target, fuse: &FuseOptions, whole_file: bool) -> Result<()> {
    ensure!(
        !target.is_world_dp(),
        "--fuse ekf fuses a body velocity, but these models predict {}: use --target body-velocity",
        target.name()
    );
    ensure!(
        fuse.init != FilterInit::Given,
        "--init given is kanodo odometry's (--init velocity=VX,VY,VZ,roll=DEG,pitch=DEG)"
    );
    ensure!(
        fuse.init == FilterInit::Truth || whole_file,
        "--init {} starts the filter at the recording's start: use it with --split all",
        fuse.init
    );
    Ok(())
}

/// The rotation about world z that turns the filter's heading at its start
/// into the true one: identity for a start from the truth, the placement of
/// a rest start's path (whose yaw 0 is arbitrary) for the metrics.
pub(crate) fn heading_placement(
    estimated: UnitQuaternion<f64>,
    truth: UnitQuaternion<f64>,
) -> UnitQuaternion<f64> {
    let q = (truth * estimated.inverse()).into_inner();
    let twist = Quaternion::new(q.w, 0.0, 0.0, q.k);
    if twist.norm() < 1e-9 {
        // A tilt of exactly 180 degrees has no heading to take.
        return UnitQuaternion::identity();
    }
    UnitQuaternion::from_quaternion(twist)
}

/// One filter run as a predictor: placed on the truth at its start.
struct Placed {
    positions: Vec<Vector3<f64>>,
    attitudes: Vec<UnitQuaternion<f64>>,
}

fn place(run: &FusedRun, data: &Dataset) -> Placed {
    let aligned = &data.aligned;
    let truth = &aligned.rows[run.first].truth;
    let rotation = heading_placement(run.states[0].attitude, truth.attitude());
    let (origin, start) = (Vector3::from(truth.position), run.states[0].position);
    Placed {
        positions: run.states.iter().map(|s| origin + rotation * (s.position - start)).collect(),
        attitudes: run.states.iter().map(|s| rotation * s.attitude).collect(),
    }
}

/// The filter's test-window output: its dp per window, and its body velocity at each window's last sample.
type FilterOutput = (Vec<[f64; 3]>, Array2<f64>);

fn prediction(run: &FusedRun, placed: &Placed, data: &Dataset) -> FilterOutput {
    let test = &data.test;
    let window = data.options.window;
    let at = |i: usize| i - run.first;
    let dp = test
        .start
        .iter()
        .map(|&s| {
            let d = placed.positions[at(s + window - 1)] - placed.positions[at(s)];
            [d.x, d.y, d.z]
        })
        .collect();
    let mut velocity = Array2::<f64>::zeros((test.len(), 3));
    for (w, &s) in test.start.iter().enumerate() {
        let v: &NominalState = run.at(s + window - 1);
        let body = v.body_velocity();
        for axis in 0..3 {
            velocity[[w, axis]] = body[axis];
        }
    }
    (dp, velocity)
}

fn xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let q = q.quaternion();
    [q.i, q.j, q.k, q.w]
}

/// A filter's assessment, its attitude metrics and its channels.
struct FilterResult {
    assessment: Assessment,
    attitude: AttitudeMetrics,
    channels: FilterChannels,
}

/// A filter's run assessed on the test windows, as every predictor is.
fn assess_run(run: &FusedRun, prepared: &Prepared) -> Result<FilterResult> {
    let data = &prepared.data;
    let aligned = &data.aligned;
    let placed = place(run, data);
    let (dp, velocity) = prediction(run, &placed, data);
    let assessment = prepared.assess(Prediction::of_point(dp, Some(velocity)))?;
    let samples: Vec<usize> = (run.first..aligned.len()).collect();
    let errors: Vec<[f64; 2]> = samples
        .iter()
        .map(|&i| attitude_error_deg(&placed.attitudes[i - run.first], &aligned.rows[i].truth.attitude()))
        .collect();
    let t_ns: Vec<i64> = samples.iter().map(|&i| aligned.rows[i].imu.t_ns).collect();
    let truths: Vec<UnitQuaternion<f64>> =
        samples.iter().map(|&i| aligned.rows[i].truth.attitude()).collect();
    let attitude = AttitudeMetrics {
        orientation_rmse_deg: Some(orientation_rmse_deg(&placed.attitudes, &truths)),
        ..attitude_metrics(&t_ns, &errors)?
    };
    // The channels at each update, or for the IMU alone at the same rate.
    let every = update_every(data.options.rate_hz);
    let updates: Vec<usize> = if run.updates.is_empty() {
        samples.iter().copied().step_by(every).collect()
    } else {
        run.updates.clone()
    };
    let pick = |f: fn(&NominalState) -> Vector3<f64>| -> Vec<[f64; 3]> {
        updates.iter().map(|&i| f(run.at(i)).into()).collect()
    };
    let channels = FilterChannels {
        attitudes: assessment
            .chained
            .sample_indices
            .iter()
            .map(|&i| xyzw(&placed.attitudes[i - run.first]))
            .collect(),
        position_sigma: updates.iter().map(|&i| run.position_sigma[i - run.first]).collect(),
        gyro_bias: pick(|s| s.gyro_bias),
        accel_bias: pick(|s| s.accel_bias),
        attitude_error_deg: updates.iter().map(|&i| errors[i - run.first]).collect(),
        updates,
    };
    Ok(FilterResult { assessment, attitude, channels })
}

/// The filter's run from the first of `windows` to the end of the
/// recording, updated with `model`'s velocity (or not at all), the network
/// fed the filter's own attitude; from `start` where given (another run's,
/// so that the IMU alone starts as a model's filter did, `--init auto`
/// included), else from the start `settings` say. Returns the run and its start.
pub(crate) fn run_over(
    data: &Dataset,
    windows: &SplitWindows,
    settings: &FusionSettings,
    model: Option<(&mut TrainedModel, Trust)>,
    start: Option<RunStart>,
) -> Result<(FusedRun, RunStart)> {
    let first = *windows.start.first().context("no windows to run the filter over")?;
    // Velocity rows start one sample after the first window's start.
    let first_update = windows.velocity_rows.as_ref().map_or(first + 1, |rows| rows.first_end);
    let rate = data.options.rate_hz;
    let known = (settings.init == FilterInit::Truth).then(|| KnownStart::truth_at(&data.aligned, first));
    let options = &data.options;
    let mut source = model.map(|(model, trust)| {
        move |end: usize, history: &AttitudeHistory| -> Result<VelocityMeasurement> {
            let row = features_ending_at(&data.aligned, end, options, &|i| history.at(i))?;
            let features = ArrayView2::from_shape((1, row.len()), &row)?;
            let (velocity, sigma) = model.predict_with_sigma(features)?;
            trust.measurement(&velocity, sigma.as_ref())
        }
    });
    let start = match start {
        Some(start) => start,
        None => start_of(
            &data.aligned,
            rate,
            first,
            first_update,
            settings,
            known,
            source.as_mut().map(|s| s as &mut VelocitySource),
        )?,
    };
    let run = run_from(
        &data.aligned,
        rate,
        first,
        first_update,
        settings,
        start.clone(),
        source.as_mut().map(|s| s as &mut VelocitySource),
    )?;
    Ok((run, start))
}

fn filter_summary(
    settings: &FusionSettings,
    run: &FusedRun,
    fused: Fused,
    velocity_noise: Option<VelocityNoise>,
) -> FilterSummary {
    FilterSummary {
        init: settings.init,
        imu_noise: settings.noise,
        update_hz: fused.model().map(|_| 1.0 / UPDATE_PERIOD_S),
        velocity_noise,
        velocity_variance: run.mean_velocity_variance,
        still_start_s: run.still.map(|s| s.seconds),
        gyro_bias_start: run.gyro_bias_start,
        accel_bias_from_still: run.accel_bias_from_still,
        gyro: settings.gyro_input(),
        hold_gyro_bias: settings.hold_gyro_bias,
    }
}

/// Every filter of one evaluation: per model its seeds' runs, then the IMU alone.
pub(crate) struct FusedResults {
    /// Summary rows, the models' in `runs` order, then `imu_ekf`.
    pub rows: Vec<FusedSummary>,
    /// The first seed's assessment and channels of each row, to annotate.
    pub annotated: Vec<(Fused, Assessment, FilterChannels)>,
}

/// Runs the filter with each model of `runs` and with the IMU alone.
pub(crate) fn fuse_all(
    prepared: &Prepared,
    runs: &mut [SeedModel],
    fuse: &FuseOptions,
    noise: ImuNoiseModel,
) -> Result<FusedResults> {
    let data = &prepared.data;
    let mut rows = Vec::new();
    let mut annotated = Vec::new();
    // The first model's start, which the IMU alone starts from.
    let mut first_start = None;
    let kinds: Vec<ModelKind> = runs.iter().fold(Vec::new(), |mut kinds, run| {
        if !kinds.contains(&run.kind) {
            kinds.push(run.kind);
        }
        kinds
    });
    for kind in kinds {
        let fused = Fused::Model(kind);
        let mut seeds = Vec::new();
        let mut first_settings = None;
        for SeedModel { seed, model, .. } in runs.iter_mut().filter(|run| run.kind == kind) {
            let velocity_noise = fuse.velocity_noise(kind, model)?;
            let trust = Trust::of(kind, model, velocity_noise)?;
            let settings = fuse.settings(noise, model)?;
            let (run, start) = run_over(data, &data.test, &settings, Some((&mut *model, trust)), None)?;
            first_start.get_or_insert(start);
            let result = assess_run(&run, prepared)?;
            if first_settings.is_none() {
                first_settings = Some(filter_summary(&settings, &run, fused, Some(velocity_noise)));
                annotated.push((fused, result.assessment.clone(), result.channels));
            }
            seeds.push(FusedSeedRun {
                seed: *seed,
                metrics: result.assessment.metrics,
                attitude: result.attitude,
                mean_nis: run.mean_nis,
            });
        }
        // `kinds` lists only kinds with runs.
        let filter = first_settings.context("no run of a listed model")?;
        rows.push(summary_row(fused, filter, seeds));
    }
    // The IMU alone integrates the same gyro as the first model's filter.
    let settings = match runs.first() {
        Some(run) => fuse.settings(noise, &run.model)?,
        None => FusionSettings {
            init: fuse.init,
            noise,
            gyro_bias_prior: None,
            gyro_calibration: None,
            hold_gyro_bias: fuse.hold_gyro_bias,
        },
    };
    let (run, _) = run_over(data, &data.test, &settings, None, first_start)?;
    let result = assess_run(&run, prepared)?;
    let filter = filter_summary(&settings, &run, Fused::ImuOnly, None);
    annotated.push((Fused::ImuOnly, result.assessment.clone(), result.channels));
    let only = FusedSeedRun {
        seed: 0,
        metrics: result.assessment.metrics,
        attitude: result.attitude,
        mean_nis: None,
    };
    rows.push(FusedSummary { seeds: Vec::new(), ..summary_row(Fused::ImuOnly, filter, vec![only]) });
    Ok(FusedResults { rows, annotated })
}

fn summary_row(name: Fused, filter: FilterSummary, seeds: Vec<FusedSeedRun>) -> FusedSummary {
    let metrics: Vec<_> = seeds.iter().map(|s| s.metrics).collect();
    let attitude: Vec<_> = seeds.iter().map(|s| s.attitude).collect();
    let nis: Option<Vec<f64>> = seeds.iter().map(|s| s.mean_nis).collect();
    FusedSummary {
        name,
        filter,
        metrics: crate::eval::ModeMetrics::mean(&metrics),
        attitude: AttitudeMetrics::mean(&attitude),
        mean_nis: nis.map(|v| v.iter().sum::<f64>() / v.len().max(1) as f64),
        seeds: if seeds.len() > 1 { seeds } else { Vec::new() },
    }
}
