//! One model's training on the windows of many recordings: each file's
//! windows (its recorded rate checked against the others'), pooled with one
//! scaler fitted on the training windows only, validated on each file's tail
//! or on held-out flights, once per seed.

use super::models::train_model;
use super::prepare::{fit_baselines, windows_of};
use crate::dataset::{AlignedSeries, DatasetOptions, Scalers, SplitPlan, SplitWindows};
use crate::log;
use crate::protocol::Protocol;
use crate::recording::RecordingId;
use crate::results::training::FileWindows;
use crate::train::gyro::GyroFit;
use crate::train::{Provenance, StoredBaselines, TrainReport, TrainedModel, TrainingSet};
use anyhow::{bail, ensure, Context, Result};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// One file's windows under `plan`, with its recorded rate checked against
/// the first file's, and the training windows of its `augment` noisy copies
/// (see `study::augment`; none for 0).
pub(crate) fn file_parts(
    path: &Path,
    options: &DatasetOptions,
    plan: SplitPlan,
    augment: u32,
    rate: &mut Option<(PathBuf, u32)>,
) -> Result<(FileParts, Option<SplitWindows>, RecordingId)> {
    let logged = log::read_recording(path)?;
    let recorded = crate::dataset::recorded_rate_hz(&logged.imu)
        .with_context(|| format!("{}: fewer than two IMU samples", path.display()))?;
    match rate {
        Some((first, r)) if *r != recorded => bail!(
            "{}: IMU recorded at {recorded} Hz but {} at {r} Hz; training files must share one rate",
            path.display(),
            first.display()
        ),
        Some(_) => {}
        None => *rate = Some((path.to_path_buf(), recorded)),
    }
    let data = windows_of(&logged, path, options, plan)?;
    let name = logged
        .sequence
        .clone()
        .unwrap_or_else(|| path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
    let id = RecordingId::of(&name, &logged.imu);
    let augmented = super::augment::augmented_training(&logged, &id, recorded, path, options, plan, augment)?;
    Ok(((data.aligned, data.train, data.val), augmented, id))
}

/// One file's aligned series with its training and validation windows.
pub(crate) type FileParts = (AlignedSeries, SplitWindows, SplitWindows);

/// The training windows (with the series they come from) and the
/// validation windows pooled, with the scalers fitted on the training
/// windows only.
pub(crate) fn pooled(
    train: &[(&AlignedSeries, &SplitWindows)],
    val: &[&SplitWindows],
    options: &DatasetOptions,
) -> Result<(Scalers, SplitWindows, SplitWindows)> {
    let train: Vec<(&AlignedSeries, &SplitWindows)> =
        train.iter().copied().filter(|p| !p.1.is_empty()).collect();
    let scalers = Scalers::fit(&train, options)?;
    let train_windows = SplitWindows::concatenate(&train.iter().map(|p| p.1).collect::<Vec<_>>())?;
    let val_windows = SplitWindows::concatenate(val)?;
    Ok((scalers, train_windows, val_windows))
}

/// `pooled` over files split each into training and validation windows.
pub(crate) fn pooled_parts(
    parts: &[FileParts],
    options: &DatasetOptions,
) -> Result<(Scalers, SplitWindows, SplitWindows)> {
    let train: Vec<(&AlignedSeries, &SplitWindows)> = parts.iter().map(|(a, t, _)| (a, t)).collect();
    pooled(&train, &parts.iter().map(|p| &p.2).collect::<Vec<_>>(), options)
}

/// Refuses a validation file that is also a training file: a held-out flight
/// that was trained on measures nothing about transfer.
fn check_held_out(inputs: &[PathBuf], val: &[PathBuf]) -> Result<()> {
    let identity = |p: &PathBuf| std::fs::canonicalize(p).unwrap_or_else(|_| p.clone());
    let training: Vec<PathBuf> = inputs.iter().map(identity).collect();
    for v in val {
        if let Some(k) = training.iter().position(|t| *t == identity(v)) {
            bail!(
                "--val-sequences {}: also a training file ({}); a held-out flight must not be trained on",
                v.display(),
                inputs[k].display()
            );
        }
    }
    Ok(())
}

/// Trains one model per seed on `data`, in parallel: one training runs its
/// batches on one thread (see `models::kan::PARALLEL_MIN_EVALUATIONS`), so
/// a second core would idle, and training is deterministic whatever the
/// threads, so each seed gives the weights it gives alone. Only the first
/// seed draws its bar: concurrent bars would draw over each other.
fn train_seeds(
    protocol: &Protocol,
    quiet: bool,
    data: TrainingSet<'_>,
    baselines: &StoredBaselines,
    priors: &FilterPriors,
) -> Result<Vec<(u64, TrainedModel)>> {
    let kind = protocol.one_model("train")?;
    protocol
        .seeds
        .par_iter()
        .enumerate()
        .map(|(k, &seed)| {
            let quiet = quiet || k > 0;
            let mut model =
                train_model(kind, data, &protocol.dataset, protocol.training, baselines, seed, quiet)?;
            priors.record(&mut model.report);
            Ok((seed, model))
        })
        .collect()
}

/// What a filter fusing a velocity model learns from its training flights:
/// the mean gyro of their still starts and the gyro calibration fitted on
/// their ground truth (none for a model of world displacements).
pub(crate) struct FilterPriors {
    gyro_bias: Option<[f64; 3]>,
    gyro_calibration: Option<GyroFit>,
}

impl FilterPriors {
    pub(crate) fn of(
        flights: &[&AlignedSeries],
        names: &[String],
        dataset: &DatasetOptions,
    ) -> Result<FilterPriors> {
        if dataset.target.is_world_dp() {
            return Ok(FilterPriors { gyro_bias: None, gyro_calibration: None });
        }
        Ok(FilterPriors {
            gyro_bias: crate::fusion::run::gyro_bias_prior(flights, dataset.rate_hz),
            gyro_calibration: Some(
                crate::train::gyro::fit(flights, names, dataset.rate_hz)
                    .context("fitting the gyro calibration on the training flights")?,
            ),
        })
    }

    pub(crate) fn record(&self, report: &mut TrainReport) {
        report.training_gyro_bias = self.gyro_bias;
        report.gyro_calibration = self.gyro_calibration.clone();
    }
}

/// What one pooled training gave: each file's windows, the baselines fitted
/// on the pooled windows, and one model per seed.
pub(crate) struct PooledTraining {
    pub(crate) files: Vec<FileWindows>,
    pub(crate) baselines: StoredBaselines,
    pub(crate) models: Vec<(u64, TrainedModel)>,
}

/// Trains `protocol`'s one model once per seed on the windows of `inputs`,
/// validated on `val` (each input's tail without any), in parallel.
pub(crate) fn train_pooled(
    inputs: &[PathBuf],
    val: &[PathBuf],
    protocol: &Protocol,
    quiet: bool,
) -> Result<PooledTraining> {
    ensure!(!inputs.is_empty(), "no training recording given");
    protocol.one_model("train")?;
    ensure!(!protocol.seeds.is_empty(), "no seed given");
    let dataset = &protocol.dataset;
    let (files, parts, provenance) = training_files(inputs, val, dataset, protocol.training.augment)?;
    let (scalers, train, val) = pooled_parts(&parts, dataset)?;
    let data =
        TrainingSet { train: &train, val: Some(&val), scalers: &scalers, window: dataset.window, base: None };
    let baselines = fit_baselines(data)?;
    let training_series: Vec<&AlignedSeries> =
        parts.iter().filter(|p| !p.1.is_empty()).map(|p| &p.0).collect();
    let names: Vec<String> = provenance.trained_on.iter().map(|id| id.name.clone()).collect();
    let priors = FilterPriors::of(&training_series, &names, dataset)?;
    let mut models = train_seeds(protocol, quiet, data, &baselines, &priors)?;
    for (_, model) in &mut models {
        model.provenance = Some(provenance.clone());
    }
    Ok(PooledTraining { files, baselines, models })
}

/// The windows of the training files and of the held-out validation files
/// (each training file's tail without any), with what each contributed and
/// the recordings by content.
pub(crate) fn training_files(
    inputs: &[PathBuf],
    val: &[PathBuf],
    dataset: &DatasetOptions,
    augment: u32,
) -> Result<(Vec<FileWindows>, Vec<FileParts>, Provenance)> {
    check_held_out(inputs, val)?;
    let train_plan = if val.is_empty() { SplitPlan::TrainWithTail } else { SplitPlan::TrainOnly };
    let mut rate = None;
    let mut files = Vec::new();
    let mut parts = Vec::new();
    let (mut trained_on, mut validated_on) = (Vec::new(), Vec::new());
    for path in inputs {
        let (mut part, augmented, id) = file_parts(path, dataset, train_plan, augment, &mut rate)?;
        if let Some(copies) = augmented {
            part.1 = SplitWindows::concatenate(&[&part.1, &copies])?;
        }
        trained_on.push(id);
        files.push(FileWindows {
            path: path.clone(),
            train_windows: part.1.len(),
            val_windows: part.2.len(),
        });
        parts.push(part);
    }
    for path in val {
        // A validation-only file has no training windows (an empty split).
        let (part, _, id) = file_parts(path, dataset, SplitPlan::ValOnly, 0, &mut rate)?;
        validated_on.push(id);
        files.push(FileWindows { path: path.clone(), train_windows: 0, val_windows: part.2.len() });
        parts.push(part);
    }
    Ok((files, parts, Provenance::new(trained_on, validated_on)))
}

/// Every training and every validation window of `parts`, pooled.
pub(crate) fn pooled_windows(parts: &[FileParts]) -> Result<(SplitWindows, SplitWindows)> {
    let train: Vec<&SplitWindows> = parts.iter().map(|p| &p.1).filter(|w| !w.is_empty()).collect();
    let val: Vec<&SplitWindows> = parts.iter().map(|p| &p.2).collect();
    Ok((SplitWindows::concatenate(&train)?, SplitWindows::concatenate(&val)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::recorded_rate_hz;
    use crate::recording::ImuSample;

    #[test]
    fn the_recorded_rate_is_the_median_spacing() {
        let imu = |gaps: &[i64]| -> Vec<ImuSample> {
            let mut t = 0;
            let mut out = vec![ImuSample { t_ns: 0, gyro: [0.0; 3], accel: [0.0; 3] }];
            for g in gaps {
                t += g;
                out.push(ImuSample { t_ns: t, gyro: [0.0; 3], accel: [0.0; 3] });
            }
            out
        };
        // One dropped sample does not move the median.
        assert_eq!(recorded_rate_hz(&imu(&[5_000_000, 5_000_000, 10_000_000, 5_000_000])), Some(200));
        assert_eq!(recorded_rate_hz(&imu(&[10_000_000; 4])), Some(100));
        assert_eq!(recorded_rate_hz(&imu(&[])), None);
    }

    #[test]
    fn a_held_out_flight_may_not_be_a_training_file_under_any_spelling() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        std::fs::write(&a, b"").unwrap();
        std::fs::write(&b, b"").unwrap();
        assert!(check_held_out(std::slice::from_ref(&a), std::slice::from_ref(&b)).is_ok());
        let respelled = dir.path().join(".").join("a.mcap");
        let err = check_held_out(&[a.clone(), b], &[respelled]).unwrap_err().to_string();
        assert!(err.contains("also a training file") && err.contains("a.mcap"), "{err}");
    }
}
