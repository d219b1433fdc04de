//! `kanodo odometry`: a trajectory for a recording that has an IMU and
//! nothing else (see `study::odometry`), written into the file with its
//! summary; a file with ground truth also gets the metrics.

use crate::atomic::{check_output, lock_destination, OutputKind};
use crate::dataset::{self, NATIVE_IMU_RATE_HZ};
use crate::fusion::{FilterInit, GyroInput, HeldGyroBias, ImuNoiseModel, KnownStart};
use crate::log::{self, InputTopics};
use crate::recording::RecordingId;
use crate::results::layout::results_prefix;
use crate::results::odometry::{write_odometry, ModelOrigin, OdometrySummary, ODOMETRY_FORMAT};
use crate::study::fuse::imu_noise;
use crate::study::odometry::{channels, estimate, judge, OdometryOptions};
use crate::train::TrainedModel;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

pub struct OdometryCommand {
    pub input: PathBuf,
    /// Write an annotated copy here instead of updating `input` in place.
    pub output: Option<PathBuf>,
    /// The model file; `None`: the model embedded in the binary.
    pub weights: Option<PathBuf>,
    pub init: FilterInit,
    /// The state of `--init velocity=...`.
    pub given: Option<KnownStart>,
    /// `--imu-noise`, in place of the file's `imu0/sensor.yaml`.
    pub imu_noise: Option<ImuNoiseModel>,
    /// `--gyro`; `None`: the model's calibration where it has one.
    pub gyro: Option<GyroInput>,
    /// `--hold-gyro-bias`.
    pub hold_gyro_bias: HeldGyroBias,
    /// The IMU topic and IMU-to-body transform of a file kanodo did not write.
    pub topics: InputTopics,
}

/// The IMU's recorded rate may differ from the model's by this share
/// (clock jitter) before the recording is refused.
const RATE_TOLERANCE: f64 = 0.02;

pub fn odometry(opts: &OdometryCommand) -> Result<OdometrySummary> {
    let output = opts.output.as_deref().unwrap_or(&opts.input);
    let inputs: Vec<&Path> = opts
        .weights
        .iter()
        .map(PathBuf::as_path)
        .chain(opts.output.is_some().then_some(opts.input.as_path()))
        .collect();
    check_output(output, OutputKind::File, &inputs)?;
    let (mut model, source) = match &opts.weights {
        Some(path) => (TrainedModel::load(path)?, path.display().to_string()),
        None => (TrainedModel::embedded()?, "embedded".to_string()),
    };
    let _writing = lock_destination(output)?;
    let noise = imu_noise(&opts.input, opts.imu_noise)?;
    let recording = log::read_imu_recording_from(&opts.input, &opts.topics, &results_prefix())?;
    let display = opts.input.display();
    let Some(rate) = dataset::recorded_rate_hz(&recording.imu) else {
        bail!("{display} has no IMU stream to run odometry on (fewer than two IMU samples)");
    };
    if (f64::from(rate) / f64::from(NATIVE_IMU_RATE_HZ) - 1.0).abs() > RATE_TOLERANCE {
        bail!(
            "{display}: its IMU runs at {rate} Hz, but the model reads windows of a {NATIVE_IMU_RATE_HZ} Hz IMU \
             (EuRoC's); resample the recording to {NATIVE_IMU_RATE_HZ} Hz first"
        );
    }
    let series = dataset::imu_only(&recording.imu, &model.dataset)?;
    let rate_hz = model.dataset.rate_hz;
    let run_options = OdometryOptions {
        init: opts.init,
        given: opts.given,
        noise,
        gyro: opts.gyro,
        hold_gyro_bias: opts.hold_gyro_bias,
    };
    let estimated =
        estimate(&series, &mut model, &run_options).with_context(|| format!("odometry of {display}"))?;
    let kind = model.model.architecture().kind();
    let names = OdometrySummary::row_names(kind);
    let (judged, aligned) = match recording.ground_truth.is_empty() {
        true => (None, None),
        false => {
            let (judged, aligned) = judge(&series, &estimated, &recording.ground_truth, rate_hz, names)?;
            (Some(judged), Some(aligned))
        }
    };
    let written = channels(&series, &estimated, rate_hz, aligned);
    let first = series.samples[estimated.run.first].t_ns;
    let last = series.samples[series.samples.len() - 1].t_ns;
    let sequence = recording.sequence.clone().unwrap_or_else(|| {
        opts.input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    });
    let in_sample = model
        .provenance
        .as_ref()
        .map(|p| p.in_sample(&RecordingId::of(&sequence, &recording.imu)))
        .unwrap_or_default();
    if !in_sample.is_empty() {
        eprintln!(
            "kanodo: warning: the model was trained or validated on {} (the same IMU data as {display}): the results are in-sample",
            in_sample.join(", ")
        );
    }
    let summary = OdometrySummary {
        format: ODOMETRY_FORMAT,
        sequence,
        model: ModelOrigin { kind, source, in_sample },
        samples: series.samples.len() - estimated.run.first,
        seconds: (last - first) as f64 * 1e-9,
        updates: estimated.run.updates.len(),
        filter: estimated.filter.clone(),
        start: estimated.run.start_measured,
        judged,
    };
    write_odometry(&opts.input, output, &written, &summary)?;
    Ok(summary)
}
