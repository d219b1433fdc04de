//! Windows of raw IMU and their ground-truth displacement, split and scaled
//! exactly as the study does (see `docs/PROTOCOL.md`): align, split 80/20 by time,
//! window inside each part, split train+validation 80/20 by window, fit the
//! scalers on the training part only.

use crate::recording::{GroundTruthSample, ImuSample};
use anyhow::{bail, ensure, Result};
use nalgebra::{UnitQuaternion, Vector3};
use ndarray::{Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};

/// Native rate of the EuRoC ADIS16448 IMU; lower rates are made by keeping
/// every n-th sample.
pub const NATIVE_IMU_RATE_HZ: u32 = 200;
/// Rates the study's sampling-rate ablation uses.
pub const SUPPORTED_RATES_HZ: [u32; 4] = [25, 50, 100, 200];
/// IMU channels per sample: gyro xyz then accel xyz.
pub const CHANNELS: usize = 6;
/// Where the accelerometer's x sits among a sample's channels (gyro xyz first).
const ACCEL_CHANNEL: usize = 3;

/// How IMU samples are matched to ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Alignment {
    #[default]
    Sound,
    /// Nearest ground-truth row however far away, as the study does; this is
    /// what gives its 29,120 samples on V1_01_easy.
    Paper,
}

impl Alignment {
    pub const ALL: [Alignment; 2] = [Alignment::Sound, Alignment::Paper];

    /// The name used on the command line (`--alignment`), in summaries and model files.
    pub fn name(&self) -> &'static str {
        match self {
            Alignment::Sound => "sound",
            Alignment::Paper => "paper",
        }
    }

    /// What `--help` says of it.
    pub fn description(&self) -> &'static str {
        match self {
            Alignment::Sound => "Ground truth matched within half its period; unmatched IMU samples dropped",
            Alignment::Paper => "The study's unbounded nearest match (reproduces its window counts)",
        }
    }
}

crate::named::spelled_by_name!(Alignment, "alignment", described);

/// Windowing settings; these travel into the model file so a model is always
/// applied to windows built the way it was trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetOptions {
    pub alignment: Alignment,
    /// Samples per window (W).
    pub window: usize,
    /// Samples between the starts of consecutive windows.
    pub stride: usize,
    /// Sampling rate after decimation; one of `SUPPORTED_RATES_HZ`.
    pub rate_hz: u32,
    /// What a window carries; absent in model files saved before it existed
    /// (and left out when raw, so the study's model files keep their shape).
    #[serde(default, skip_serializing_if = "FeatureSet::is_raw")]
    pub features: FeatureSet,
    /// What the models predict; left out when it is the study's world dp.
    #[serde(default, skip_serializing_if = "Target::is_world_dp")]
    pub target: Target,
    /// Past horizon of `body-history` features in ms; left out at its default.
    #[serde(default = "default_history_ms", skip_serializing_if = "is_default_history_ms")]
    pub history_ms: u32,
}

/// AirIO's lesson: about a second of body-frame IMU is what makes velocity
/// observable (rotor drag); 50 ms is not.
pub const DEFAULT_HISTORY_MS: u32 = 1000;
/// Block means the `body-history` horizon is compressed into. Ten blocks
/// (100 ms each at 1 s) were chosen by measurement: see docs/RESULTS.md,
/// "Compressing the history".
pub const HISTORY_BLOCKS: usize = 10;

/// The study's window: W = 10 samples, 50 ms at 200 Hz.
pub const STUDY_WINDOW: usize = 10;

/// Serde's default of a stored history (the files of every options struct
/// that records one).
pub(crate) fn default_history_ms() -> u32 {
    DEFAULT_HISTORY_MS
}

pub(crate) fn is_default_history_ms(ms: &u32) -> bool {
    *ms == DEFAULT_HISTORY_MS
}

/// The input of the models. The study gives them the raw IMU window only,
/// which tells them nothing about attitude, so they cannot know which way
/// gravity or the world's axes point; the other sets add what the
/// ground-truth orientation knows, as learned inertial odometry usually does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FeatureSet {
    #[default]
    Raw,
    /// AirIO's attitude encoding: 6W + 3 features.
    Attitude,
    /// Each sample's gyro and accel rotated by its ground-truth orientation
    /// (RoNIN's heading-agnostic frame, with the world's yaw kept because the
    /// targets are world-frame dp).
    GravityAligned,
    /// The raw window, then `HISTORY_BLOCKS` block means of the body-frame
    /// IMU over the `history_ms` ending at the window's last sample (oldest
    /// first), then "up" in the IMU frame at the last sample from the
    /// ground-truth attitude: 6W + 6 * HISTORY_BLOCKS + 3 features.
    BodyHistory,
}

impl FeatureSet {
    pub const ALL: [FeatureSet; 4] =
        [FeatureSet::Raw, FeatureSet::Attitude, FeatureSet::GravityAligned, FeatureSet::BodyHistory];

    pub fn is_raw(&self) -> bool {
        *self == FeatureSet::Raw
    }

    /// What a window's feature row holds, in column order: the one place a
    /// feature set is defined (see [`FeatureLayout`]).
    pub fn parts(self) -> &'static [FeaturePart] {
        use FeaturePart::{History, Samples, Up};
        match self {
            FeatureSet::Raw => &[Samples { world_frame: false }],
            FeatureSet::Attitude => {
                &[Samples { world_frame: false }, Up { at_last_sample: false, tilted: false }]
            }
            FeatureSet::GravityAligned => &[Samples { world_frame: true }],
            FeatureSet::BodyHistory => {
                &[Samples { world_frame: false }, History, Up { at_last_sample: true, tilted: true }]
            }
        }
    }

    /// Whether these features read the attitude (the ground truth's, or an estimate's).
    pub fn needs_attitude(&self) -> bool {
        self.parts().iter().any(|p| match p {
            FeaturePart::Samples { world_frame } => *world_frame,
            FeaturePart::History => false,
            FeaturePart::Up { .. } => true,
        })
    }

    /// Whether these features hold the body-frame history (`--history`).
    pub fn has_history(&self) -> bool {
        self.parts().contains(&FeaturePart::History)
    }

    /// The name used on the command line and in summaries.
    pub fn name(&self) -> &'static str {
        match self {
            FeatureSet::Raw => "raw",
            FeatureSet::Attitude => "attitude",
            FeatureSet::GravityAligned => "gravity-aligned",
            FeatureSet::BodyHistory => "body-history",
        }
    }

    /// What `--help` says of it.
    pub fn description(&self) -> &'static str {
        match self {
            FeatureSet::Raw => "The raw IMU window: 6 channels per sample in the IMU frame (the study)",
            FeatureSet::Attitude => {
                "The raw window plus the up direction in the IMU frame at the window start"
            }
            FeatureSet::GravityAligned => "Each sample rotated into the gravity-aligned world frame",
            FeatureSet::BodyHistory => {
                "The raw window, block means of the body-frame IMU over --history, and up in the body frame"
            }
        }
    }
}

crate::named::spelled_by_name!(FeatureSet, "feature set", described);

/// One run of columns in a window's feature row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FeaturePart {
    /// The window's samples, oldest first, `CHANNELS` each (gyro xyz, accel
    /// xyz) in the IMU frame, or rotated into the world frame by the attitude.
    Samples { world_frame: bool },
    /// `HISTORY_BLOCKS` block means of the body-frame IMU over the history
    /// ending at the window's last sample, oldest first, `CHANNELS` each.
    History,
    /// World up in the IMU frame at the window's first or last sample;
    /// `tilted`: training rows get the tilt augmentation (`UP_TILT_DEG`).
    Up { at_last_sample: bool, tilted: bool },
}

impl FeaturePart {
    /// Columns of this part in a row of `window` samples.
    pub fn width(self, window: usize) -> usize {
        match self {
            FeaturePart::Samples { .. } => CHANNELS * window,
            FeaturePart::History => CHANNELS * HISTORY_BLOCKS,
            FeaturePart::Up { .. } => UP_FEATURES,
        }
    }
}

/// What a window's input vector holds, part by part: the one definition its
/// column count, its filling, the tilt augmentation's columns and the input
/// labels (`results::input_labels`) are read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FeatureLayout {
    pub parts: &'static [FeaturePart],
    pub window: usize,
}

impl FeatureLayout {
    pub fn new(features: FeatureSet, window: usize) -> FeatureLayout {
        FeatureLayout { parts: features.parts(), window }
    }

    /// Each part with its columns, in row order.
    pub fn columns(&self) -> impl Iterator<Item = (FeaturePart, std::ops::Range<usize>)> + '_ {
        self.parts.iter().scan(0, |at, &part| {
            let start = *at;
            *at += part.width(self.window);
            Some((part, start..*at))
        })
    }

    /// Feature columns per window.
    pub fn count(&self) -> usize {
        self.parts.iter().map(|p| p.width(self.window)).sum()
    }

    /// Whether every column is an IMU-frame sample channel, so one scaler per
    /// channel serves the whole row (the study's standardisation).
    fn is_imu_samples_only(&self) -> bool {
        self.parts == [FeaturePart::Samples { world_frame: false }]
    }

    /// Each row's mean IMU-frame specific force over its window's samples,
    /// (n, 3); `None` where the window is rotated into the world frame.
    pub fn mean_body_accel(&self, features: ArrayView2<f64>) -> Option<Array2<f64>> {
        let (_, columns) = self.columns().find(|(p, _)| *p == FeaturePart::Samples { world_frame: false })?;
        Some(Array2::from_shape_fn((features.nrows(), 3), |(r, axis)| {
            let row = features.row(r);
            (0..self.window).map(|j| row[columns.start + j * CHANNELS + ACCEL_CHANNEL + axis]).sum::<f64>()
                / self.window as f64
        }))
    }

    /// The first column of the up direction the tilt augmentation turns, if any.
    fn tilted_up(&self) -> Option<usize> {
        self.columns().find(|(p, _)| matches!(p, FeaturePart::Up { tilted: true, .. })).map(|(_, c)| c.start)
    }
}

/// What a model predicts for a window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Target {
    #[default]
    WorldDp,
    /// Velocity in the IMU frame at the window's last sample e (AirIO's
    /// target): R(e)^T (p(e) - p(e-1)) / (t(e) - t(e-1)), R the ground-truth
    /// attitude (IMU to world; EuRoC's body frame is the IMU frame, T_BS =
    /// identity in imu0/sensor.yaml). A window's dp is then the sum of the
    /// rotated velocities predicted at its samples s+1..s+W-1 times their
    /// sample spacing; with the true velocities that sum telescopes to the
    /// true dp exactly, so integration adds no error of its own.
    BodyVelocity,
}

impl Target {
    pub const ALL: [Target; 2] = [Target::WorldDp, Target::BodyVelocity];

    pub fn is_world_dp(&self) -> bool {
        *self == Target::WorldDp
    }

    pub fn name(&self) -> &'static str {
        match self {
            Target::WorldDp => "world-dp",
            Target::BodyVelocity => "body-velocity",
        }
    }

    /// What `--help` says of it.
    pub fn description(&self) -> &'static str {
        match self {
            Target::WorldDp => "World-frame displacement over the window, p(s+W-1) - p(s) (the study)",
            Target::BodyVelocity => {
                "Body-frame velocity at the window's last sample, rotated and integrated into dp"
            }
        }
    }
}

crate::named::spelled_by_name!(Target, "target", described);

/// Which windows of a recording go where.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplitPlan {
    /// The study's: 80/20 by time into train+validation and test, then
    /// train+validation 80/20 by window.
    Study,
    /// Training windows with the chronological last 20% as validation, no
    /// test (a training file of `kanodo train`).
    TrainWithTail,
    /// Every window for training (validation comes from other files).
    TrainOnly,
    /// Every window for validation (a `--val` file of `kanodo train`).
    ValOnly,
    /// Every window is a test window (`evaluate --split all`).
    TestOnly,
}

impl Default for DatasetOptions {
    fn default() -> Self {
        DatasetOptions {
            alignment: Alignment::Sound,
            window: STUDY_WINDOW,
            stride: 1,
            rate_hz: NATIVE_IMU_RATE_HZ,
            features: FeatureSet::Raw,
            target: Target::WorldDp,
            history_ms: DEFAULT_HISTORY_MS,
        }
    }
}

impl DatasetOptions {
    /// Samples in one history block of `body-history` features (at least 1).
    fn history_block(&self) -> usize {
        let samples = self.history_ms as usize * self.rate_hz as usize / 1000;
        (samples / HISTORY_BLOCKS).max(1)
    }

    /// What a window's feature row holds.
    pub fn layout(&self) -> FeatureLayout {
        FeatureLayout::new(self.features, self.window)
    }

    /// Feature columns per window.
    pub fn feature_count(&self) -> usize {
        self.layout().count()
    }

    /// The first sample a window with its history can end at: where a
    /// model can first predict on a series that starts with the recording.
    pub fn first_window_end(&self) -> usize {
        self.lookback() + self.window - 1
    }

    /// Samples before a window's first one that its features read.
    fn lookback(&self) -> usize {
        if self.features.has_history() {
            (HISTORY_BLOCKS * self.history_block()).saturating_sub(self.window)
        } else {
            0
        }
    }

    /// First aligned sample a window may start at: its features' lookback,
    /// plus, for velocity targets, the W-2 earlier windows whose velocities
    /// its dp integrates.
    fn first_start(&self) -> usize {
        let integration = match self.target {
            Target::WorldDp => 0,
            Target::BodyVelocity => self.window - 2,
        };
        self.lookback() + integration
    }

    /// Why a model file's settings cannot be applied to windows built with
    /// `self`, if they cannot.
    pub fn mismatch(&self, model: &DatasetOptions) -> Option<String> {
        let mut differences = Vec::new();
        if model.window != self.window {
            differences.push(format!("window {} vs {}", model.window, self.window));
        }
        if model.rate_hz != self.rate_hz {
            differences.push(format!("rate {} Hz vs {} Hz", model.rate_hz, self.rate_hz));
        }
        if model.features != self.features {
            differences.push(format!("features {} vs {}", model.features.name(), self.features.name()));
        }
        if model.target != self.target {
            differences.push(format!("target {} vs {}", model.target.name(), self.target.name()));
        }
        if model.features.has_history() && model.history_ms != self.history_ms {
            differences.push(format!("history {} ms vs {} ms", model.history_ms, self.history_ms));
        }
        (!differences.is_empty()).then(|| differences.join(", "))
    }
}

/// An IMU sample and the ground-truth row matched to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignedSample {
    pub imu: ImuSample,
    /// The nearest ground-truth row with a finite position; its
    /// `orientation_wxyz` turns the IMU frame into the world frame.
    pub truth: GroundTruthSample,
}

/// IMU samples that got a ground-truth match, after decimation, in time
/// order. Window starts and the metrics' sample indices index `rows`.
#[derive(Debug, Clone, PartialEq)]
pub struct AlignedSeries {
    pub rows: Vec<AlignedSample>,
}

impl AlignedSeries {
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Each row's IMU sample, for consumers that take one slice per stream
    /// (dead reckoning).
    pub fn imu(&self) -> Vec<ImuSample> {
        self.rows.iter().map(|r| r.imu).collect()
    }

    /// Each row's ground truth, for consumers that take one slice per stream.
    pub fn ground_truth(&self) -> Vec<GroundTruthSample> {
        self.rows.iter().map(|r| r.truth).collect()
    }

    /// Each row's true position in m (what the metrics' trajectories index).
    pub fn positions(&self) -> Vec<[f64; 3]> {
        self.rows.iter().map(|r| r.truth.position).collect()
    }
}

/// IMU samples in time order at the windows' rate, indexed as windows and
/// the filter index them. Window features and the filter read nothing else,
/// so the same code runs on an aligned series (which also carries ground
/// truth, to judge) and on a recording's IMU alone ([`ImuOnly`]).
pub trait ImuSeries {
    fn sample_count(&self) -> usize;
    fn imu(&self, i: usize) -> &ImuSample;
}

impl ImuSeries for AlignedSeries {
    fn sample_count(&self) -> usize {
        self.rows.len()
    }

    fn imu(&self, i: usize) -> &ImuSample {
        &self.rows[i].imu
    }
}

/// A recording's IMU alone, as the windows read it: its finite samples in
/// time order, decimated to the options' rate exactly as [`build_split`]
/// decimates before aligning.
#[derive(Debug, Clone, PartialEq)]
pub struct ImuOnly {
    pub samples: Vec<ImuSample>,
}

impl ImuSeries for ImuOnly {
    fn sample_count(&self) -> usize {
        self.samples.len()
    }

    fn imu(&self, i: usize) -> &ImuSample {
        &self.samples[i]
    }
}

/// The IMU rate of a recording as recorded \[Hz\]: the median sample spacing,
/// rounded to a whole Hz; `None` for fewer than two distinct stamps.
pub fn recorded_rate_hz(imu: &[ImuSample]) -> Option<u32> {
    let mut gaps: Vec<i64> = imu.windows(2).map(|w| w[1].t_ns - w[0].t_ns).filter(|g| *g > 0).collect();
    if gaps.is_empty() {
        return None;
    }
    gaps.sort_unstable();
    Some((1e9 / gaps[gaps.len() / 2] as f64).round() as u32)
}

/// `imu` as the windows of `opts` read it, with no ground truth.
pub fn imu_only(imu: &[ImuSample], opts: &DatasetOptions) -> Result<ImuOnly> {
    ensure!(
        SUPPORTED_RATES_HZ.contains(&opts.rate_hz),
        "rate {} Hz is not one of {SUPPORTED_RATES_HZ:?}",
        opts.rate_hz
    );
    Ok(ImuOnly { samples: usable_imu(imu, opts).collect() })
}

/// The finite samples of `imu` in time order, every one the rate of `opts`
/// keeps of the native 200 Hz.
fn usable_imu(imu: &[ImuSample], opts: &DatasetOptions) -> impl Iterator<Item = ImuSample> {
    let mut usable: Vec<ImuSample> =
        imu.iter().filter(|s| s.gyro.iter().chain(&s.accel).all(|v| v.is_finite())).copied().collect();
    usable.sort_by_key(|s| s.t_ns);
    let step = (NATIVE_IMU_RATE_HZ / opts.rate_hz) as usize;
    usable.into_iter().step_by(step)
}

/// What a velocity-target split needs to turn per-sample velocity
/// predictions into window displacements: the feature rows of the windows
/// ending at every sample from `first_end` on, with that sample's attitude
/// and spacing to the previous sample.
#[derive(Debug, Clone, PartialEq)]
pub struct VelocityRows {
    /// Aligned index of the last sample of the first row.
    pub first_end: usize,
    /// Raw, unscaled features, one row per end sample.
    pub features: Array2<f64>,
    /// IMU to world at each end sample.
    pub rotation: Vec<UnitQuaternion<f64>>,
    /// t(e) - t(e-1) in s at each end sample e.
    pub dt_s: Vec<f64>,
    /// Samples per window (W).
    pub window: usize,
}

/// The windows of one split.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitWindows {
    /// Aligned index of each window's first sample.
    pub start: Vec<usize>,
    /// Raw, unscaled features, (n, feature_count), sample-major.
    pub features: Array2<f64>,
    /// What the model learns, (n, 3): `dp` for world-dp, the body velocity
    /// at the last sample [m/s] for body-velocity.
    pub target: Array2<f64>,
    /// Displacement p(start+W-1) - p(start) in m, (n, 3).
    pub dp: Array2<f64>,
    /// Present for velocity targets.
    pub velocity_rows: Option<VelocityRows>,
}

/// A predictor's output for a split, in physical units.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitPrediction {
    /// Displacement of each window in m, (n, 3).
    pub dp: Array2<f64>,
    /// Body velocity at each window's last sample [m/s] (velocity targets).
    pub velocity: Option<Array2<f64>>,
    /// The 1σ of that velocity per axis [m/s], from a variance head.
    pub velocity_sigma: Option<Array2<f64>>,
}

impl SplitWindows {
    pub fn len(&self) -> usize {
        self.start.len()
    }

    pub fn is_empty(&self) -> bool {
        self.start.is_empty()
    }

    /// Turns a predictor of physical targets from raw feature rows into each
    /// window's dp (and, for velocity targets, its last sample's velocity).
    pub fn predict(
        &self,
        mut predict_targets: impl FnMut(ArrayView2<f64>) -> Result<Array2<f64>>,
    ) -> Result<SplitPrediction> {
        self.predict_with_sigma(|rows| Ok((predict_targets(rows)?, None)))
    }

    /// [`Self::predict`] for a predictor that also gives each target's 1σ,
    /// kept for the velocity at each window's last sample.
    pub fn predict_with_sigma(
        &self,
        mut predict_targets: impl FnMut(ArrayView2<f64>) -> Result<(Array2<f64>, Option<Array2<f64>>)>,
    ) -> Result<SplitPrediction> {
        let Some(rows) = &self.velocity_rows else {
            let (dp, _) = predict_targets(self.features.view())?;
            return Ok(SplitPrediction { dp, velocity: None, velocity_sigma: None });
        };
        let (velocity, sigma) = predict_targets(rows.features.view())?;
        ensure!(
            velocity.dim() == (rows.rotation.len(), 3),
            "velocity predictions of shape {:?}",
            velocity.dim()
        );
        // prefix[k] = sum of the rotated velocity steps of rows 0..k.
        let mut prefix = vec![[0.0; 3]; rows.rotation.len() + 1];
        for (k, (v, (r, dt))) in
            velocity.rows().into_iter().zip(rows.rotation.iter().zip(&rows.dt_s)).enumerate()
        {
            let step = r * Vector3::new(v[0], v[1], v[2]) * *dt;
            for axis in 0..3 {
                prefix[k + 1][axis] = prefix[k][axis] + step[axis];
            }
        }
        let window = rows.window;
        let mut dp = Array2::<f64>::zeros((self.len(), 3));
        let mut last = Array2::<f64>::zeros((self.len(), 3));
        for (w, &start) in self.start.iter().enumerate() {
            // Rows of the end samples start+1 ..= start+W-1.
            let (from, to) = (start + 1 - rows.first_end, start + window - rows.first_end);
            for axis in 0..3 {
                dp[[w, axis]] = prefix[to][axis] - prefix[from][axis];
                last[[w, axis]] = velocity[[to - 1, axis]];
            }
        }
        // The sigma of each window's last sample, as its velocity above.
        let velocity_sigma = sigma.map(|sigma| {
            Array2::from_shape_fn((self.len(), 3), |(w, axis)| {
                sigma[[self.start[w] + window - 1 - rows.first_end, axis]]
            })
        });
        Ok(SplitPrediction { dp, velocity: Some(last), velocity_sigma })
    }

    /// The windows of both splits, one after the other (for training on many files).
    pub fn concatenate(parts: &[&SplitWindows]) -> Result<SplitWindows> {
        let stack = |pick: fn(&SplitWindows) -> ArrayView2<f64>| -> Result<Array2<f64>> {
            let views: Vec<ArrayView2<f64>> = parts.iter().map(|p| pick(p)).collect();
            Ok(ndarray::concatenate(ndarray::Axis(0), &views)?)
        };
        Ok(SplitWindows {
            start: parts.iter().flat_map(|p| p.start.iter().copied()).collect(),
            features: stack(|p| p.features.view())?,
            target: stack(|p| p.target.view())?,
            dp: stack(|p| p.dp.view())?,
            // Integration rows index one file's samples; a concatenation is
            // for training, which uses the windows' own targets only.
            velocity_rows: None,
        })
    }
}

/// Per-column standardisation (sklearn's StandardScaler: mean and
/// population standard deviation; a constant column keeps scale 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scaler {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

impl Scaler {
    /// Fits one mean/std per column of `rows`.
    pub fn fit(rows: ArrayView2<f64>) -> Scaler {
        Self::fit_parts(&[rows])
    }

    /// [`Scaler::fit`] on the rows of all `parts` stacked, without stacking
    /// them (they must have the same columns).
    fn fit_parts(parts: &[ArrayView2<f64>]) -> Scaler {
        let columns = parts.first().map_or(0, |p| p.ncols());
        let rows = parts.iter().map(|p| p.nrows()).sum();
        Self::fit_columns(columns, rows, |c| parts.iter().flat_map(move |p| p.column(c).into_iter().copied()))
    }

    /// One mean/std per column of a table of `rows` rows whose column `c`
    /// holds `column(c)`, in row order. Each sum runs from the first row to
    /// the last, one value at a time, whatever the table is made of, so a
    /// table in pieces gives the very bits the stacked table gives.
    fn fit_columns<I: Iterator<Item = f64>>(
        columns: usize,
        rows: usize,
        column: impl Fn(usize) -> I,
    ) -> Scaler {
        let n = rows.max(1) as f64;
        let mut mean = vec![0.0; columns];
        let mut std = vec![0.0; columns];
        for c in 0..columns {
            let m = column(c).fold(0.0, |sum, v| sum + v) / n;
            let var = column(c).map(|v| (v - m) * (v - m)).sum::<f64>() / n;
            mean[c] = m;
            std[c] = if var > 0.0 { var.sqrt() } else { 1.0 };
        }
        Scaler { mean, std }
    }

    /// Standardises `rows` whose columns cycle through this scaler's columns
    /// (a window of W samples uses the 6-channel IMU scaler W times), in f32
    /// for the networks: each value standardised in f64, then rounded.
    pub fn transform_f32(&self, rows: ArrayView2<f64>) -> Array2<f32> {
        self.standardize(rows, |v| v as f32)
    }

    /// [`Scaler::transform_f32`] in f64 (for the closed-form linear baseline).
    pub fn transform(&self, rows: ArrayView2<f64>) -> Array2<f64> {
        self.standardize(rows, |v| v)
    }

    fn standardize<T: Clone + num_traits::Zero>(
        &self,
        rows: ArrayView2<f64>,
        cast: fn(f64) -> T,
    ) -> Array2<T> {
        let k = self.mean.len();
        let mut out = Array2::<T>::zeros(rows.raw_dim());
        for (src, mut dst) in rows.rows().into_iter().zip(out.rows_mut()) {
            for (c, (v, d)) in src.iter().zip(dst.iter_mut()).enumerate() {
                *d = cast((v - self.mean[c % k]) / self.std[c % k]);
            }
        }
        out
    }

    /// Maps standardised columns back to physical units.
    pub fn inverse(&self, rows: ArrayView2<f32>) -> Array2<f64> {
        self.inverse_f64(rows.mapv(f64::from).view())
    }

    /// [`Scaler::inverse`] in f64.
    pub fn inverse_f64(&self, rows: ArrayView2<f64>) -> Array2<f64> {
        let k = self.mean.len();
        let mut out = Array2::<f64>::zeros(rows.raw_dim());
        for (src, mut dst) in rows.rows().into_iter().zip(out.rows_mut()) {
            for (c, (v, d)) in src.iter().zip(dst.iter_mut()).enumerate() {
                *d = *v * self.std[c % k] + self.mean[c % k];
            }
        }
        out
    }
}

/// The feature and target scalers, fitted on training windows only.
#[derive(Debug, Clone, PartialEq)]
pub struct Scalers {
    pub feature: Scaler,
    pub target: Scaler,
}

impl Scalers {
    /// Fits both scalers on the training windows of one or more recordings.
    /// Raw windows share one 6-column scaler fitted on every IMU sample the
    /// training windows cover (the study's per-channel standardisation); the
    /// other sets mix frames, so each column gets its own.
    /// The windows are read where they are, never copied into one table.
    pub fn fit(parts: &[(&AlignedSeries, &SplitWindows)], options: &DatasetOptions) -> Result<Scalers> {
        let train: Vec<&SplitWindows> = parts.iter().map(|(_, w)| *w).filter(|w| !w.is_empty()).collect();
        let Some(first) = train.first() else { bail!("no training windows to fit the scalers on") };
        if let Some(other) = train.iter().find(|w| w.features.ncols() != first.features.ncols()) {
            bail!(
                "training windows of {} and of {} features cannot share scalers",
                first.features.ncols(),
                other.features.ncols()
            );
        }
        let feature = match options.layout().is_imu_samples_only() {
            true => {
                let covered: Vec<&[AlignedSample]> = parts
                    .iter()
                    .filter(|(_, w)| !w.is_empty())
                    .map(|(aligned, w)| &aligned.rows[w.start[0]..w.start[w.len() - 1] + options.window])
                    .collect();
                let samples = covered.iter().map(|rows| rows.len()).sum();
                Scaler::fit_columns(CHANNELS, samples, |c| {
                    covered.iter().flat_map(move |rows| rows.iter().map(move |r| imu_channels(&r.imu)[c]))
                })
            }
            false => Scaler::fit_parts(&train.iter().map(|w| w.features.view()).collect::<Vec<_>>()),
        };
        let target = Scaler::fit_parts(&train.iter().map(|w| w.target.view()).collect::<Vec<_>>());
        Ok(Scalers { feature, target })
    }
}

/// Everything the models need from one recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub aligned: AlignedSeries,
    pub train: SplitWindows,
    pub val: SplitWindows,
    pub test: SplitWindows,
    /// Fitted on this recording's training windows; absent when it has none
    /// (a test-only or validation-only file takes a model's scalers).
    pub scalers: Option<Scalers>,
    pub options: DatasetOptions,
}

/// Aligns, windows, splits and fits the scalers, as the study does.
pub fn build(imu: &[ImuSample], gt: &[GroundTruthSample], opts: &DatasetOptions) -> Result<Dataset> {
    build_split(imu, gt, opts, SplitPlan::Study)
}

/// Aligns and windows a recording, splits it by `plan` and fits the scalers
/// on its training windows (if it has any).
pub fn build_split(
    imu: &[ImuSample],
    gt: &[GroundTruthSample],
    opts: &DatasetOptions,
    plan: SplitPlan,
) -> Result<Dataset> {
    ensure!(opts.window >= 2, "--window must be at least 2, got {}", opts.window);
    ensure!(opts.stride >= 1, "stride must be at least 1 (got {})", opts.stride);
    ensure!(
        SUPPORTED_RATES_HZ.contains(&opts.rate_hz),
        "sampling rate {} Hz is not supported (use one of {:?})",
        opts.rate_hz,
        SUPPORTED_RATES_HZ
    );
    let aligned = align(imu, gt, opts)?;
    if opts.features.needs_attitude() || opts.target == Target::BodyVelocity {
        check_attitude(&aligned, opts)?;
    }
    if opts.target == Target::BodyVelocity {
        if let Some(i) = aligned.rows.windows(2).position(|pair| pair[1].imu.t_ns <= pair[0].imu.t_ns) {
            bail!(
                "IMU timestamps must increase for velocity targets: aligned samples {i} and {} are both at {} ns",
                i + 1,
                aligned.rows[i + 1].imu.t_ns
            );
        }
    }
    let n = aligned.len();
    let first = opts.first_start().min(n);
    let (train, val, test) = match plan {
        SplitPlan::Study => {
            // 80% of the samples for train+validation, integer arithmetic so
            // that 29,120 gives exactly 23,296.
            let n_trainval = n * 4 / 5;
            let trainval = window_starts(first, n_trainval, opts);
            let test = window_starts(n_trainval.max(first), n, opts);
            let n_train = trainval.len() * 4 / 5;
            (trainval[..n_train].to_vec(), trainval[n_train..].to_vec(), test)
        }
        SplitPlan::TrainWithTail => {
            let all = window_starts(first, n, opts);
            let n_train = all.len() * 4 / 5;
            (all[..n_train].to_vec(), all[n_train..].to_vec(), Vec::new())
        }
        SplitPlan::TrainOnly => (window_starts(first, n, opts), Vec::new(), Vec::new()),
        SplitPlan::ValOnly => (Vec::new(), window_starts(first, n, opts), Vec::new()),
        SplitPlan::TestOnly => (Vec::new(), Vec::new(), window_starts(first, n, opts)),
    };
    let wanted: [(&str, &[usize], bool); 3] = [
        (
            "training",
            &train,
            matches!(plan, SplitPlan::Study | SplitPlan::TrainWithTail | SplitPlan::TrainOnly),
        ),
        (
            "validation",
            &val,
            matches!(plan, SplitPlan::Study | SplitPlan::TrainWithTail | SplitPlan::ValOnly),
        ),
        ("test", &test, matches!(plan, SplitPlan::Study | SplitPlan::TestOnly)),
    ];
    for (name, starts, needed) in wanted {
        if needed && starts.is_empty() {
            bail!(
                "too few samples for one {name} window: {n} aligned samples with window {}, stride {} \
                 and {first} samples of history before the first window",
                opts.window,
                opts.stride
            );
        }
    }
    let mut train = windows(&aligned, &train, opts);
    tilt_training_up(&mut train, opts);
    let scalers = if train.is_empty() { None } else { Some(Scalers::fit(&[(&aligned, &train)], opts)?) };
    let val = windows(&aligned, &val, opts);
    let test = windows(&aligned, &test, opts);
    Ok(Dataset { aligned, train, val, test, scalers, options: opts.clone() })
}

/// Body-frame features and velocity targets rotate by the ground-truth
/// attitude; a ground truth without one (zero or non-finite quaternions, as a
/// position-only source gives) cannot feed them.
fn check_attitude(aligned: &AlignedSeries, opts: &DatasetOptions) -> Result<()> {
    if let Some(bad) = aligned.rows.iter().map(|r| r.truth.orientation_wxyz).position(|q| {
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        !norm.is_finite() || (norm - 1.0).abs() > 1e-3
    }) {
        bail!(
            "ground truth has no attitude at aligned sample {bad} (orientation {:?} is not a unit quaternion), \
             which features {} with target {} need",
            aligned.rows[bad].truth.orientation_wxyz,
            opts.features.name(),
            opts.target.name()
        );
    }
    Ok(())
}

/// Decimates the IMU stream, then gives each remaining sample its nearest
/// ground-truth row (within half a ground-truth period for `Sound`).
fn align(imu: &[ImuSample], gt: &[GroundTruthSample], opts: &DatasetOptions) -> Result<AlignedSeries> {
    let mut gt: Vec<&GroundTruthSample> =
        gt.iter().filter(|g| g.position.iter().all(|v| v.is_finite())).collect();
    gt.sort_by_key(|g| g.t_ns);
    ensure!(!gt.is_empty(), "no ground-truth rows with finite positions to align the IMU to");
    let tolerance_ns = match opts.alignment {
        Alignment::Paper => i64::MAX,
        Alignment::Sound => {
            ensure!(
                gt.len() >= 2,
                "sound alignment needs at least two ground-truth rows to know their period"
            );
            let mut gaps: Vec<i64> = gt.windows(2).map(|w| w[1].t_ns - w[0].t_ns).collect();
            gaps.sort_unstable();
            gaps[gaps.len() / 2] / 2
        }
    };
    let mut aligned = AlignedSeries { rows: Vec::new() };
    let mut next = 0; // first ground-truth row at or after the current IMU time
    for sample in usable_imu(imu, opts) {
        while next < gt.len() && gt[next].t_ns < sample.t_ns {
            next += 1;
        }
        let before = next.checked_sub(1);
        let after = (next < gt.len()).then_some(next);
        let nearest = match (before, after) {
            (Some(b), Some(a)) => {
                if sample.t_ns - gt[b].t_ns <= gt[a].t_ns - sample.t_ns {
                    b
                } else {
                    a
                }
            }
            (Some(b), None) => b,
            (None, Some(a)) => a,
            (None, None) => unreachable!("ground truth was checked to be non-empty"),
        };
        if (gt[nearest].t_ns - sample.t_ns).abs() <= tolerance_ns {
            aligned.rows.push(AlignedSample { imu: sample, truth: *gt[nearest] });
        }
    }
    Ok(aligned)
}

/// Starts of the windows that fit entirely inside aligned samples [from, to).
fn window_starts(from: usize, to: usize, opts: &DatasetOptions) -> Vec<usize> {
    if to < from + opts.window {
        return Vec::new();
    }
    (from..=to - opts.window).step_by(opts.stride).collect()
}

fn imu_channels(s: &ImuSample) -> [f64; CHANNELS] {
    let mut channels = [0.0; CHANNELS];
    channels[..ACCEL_CHANNEL].copy_from_slice(&s.gyro);
    channels[ACCEL_CHANNEL..].copy_from_slice(&s.accel);
    channels
}

/// A sample's channels in the world frame, `r` its IMU to world.
fn world_channels(sample: &ImuSample, r: UnitQuaternion<f64>) -> [f64; CHANNELS] {
    let gyro = r * Vector3::from(sample.gyro);
    let accel = r * Vector3::from(sample.accel);
    [gyro.x, gyro.y, gyro.z, accel.x, accel.y, accel.z]
}

/// Extra features giving the direction of "up" in the IMU frame.
const UP_FEATURES: usize = 3;

/// IMU to world at an aligned sample: the ground truth's, or an estimate's.
pub type AttitudeAt<'a> = dyn Fn(usize) -> UnitQuaternion<f64> + 'a;

/// The ground truth's attitude at each aligned sample.
fn true_attitudes(aligned: &AlignedSeries) -> impl Fn(usize) -> UnitQuaternion<f64> + '_ {
    |i| aligned.rows[i].truth.attitude()
}

/// World up (+z, against gravity) seen from the IMU with attitude `r`.
fn up_in_imu(r: UnitQuaternion<f64>) -> Vector3<f64> {
    r.inverse() * Vector3::z()
}

/// The features of the window ending at aligned sample `end`, with the
/// attitudes of `attitude` (an estimator's, such as a filter's) in place of
/// the ground truth's: what a model reads when no truth is at hand.
pub fn features_ending_at<S: ImuSeries + ?Sized>(
    series: &S,
    end: usize,
    opts: &DatasetOptions,
    attitude: &AttitudeAt,
) -> Result<Vec<f64>> {
    let first =
        (end + 1).checked_sub(opts.window).filter(|&s| s >= opts.lookback() && end < series.sample_count());
    let Some(start) = first else {
        bail!("no window of {} samples with its history ends at aligned sample {end}", opts.window);
    };
    let mut row = vec![0.0; opts.feature_count()];
    fill_features(series, start, opts, attitude, &mut row);
    Ok(row)
}

/// Fills `row` with the features of the window starting at `start`, its
/// attitudes read from `attitude`.
fn fill_features<S: ImuSeries + ?Sized>(
    series: &S,
    start: usize,
    opts: &DatasetOptions,
    attitude: &AttitudeAt,
    row: &mut [f64],
) {
    let end = start + opts.window;
    for (part, columns) in opts.layout().columns() {
        let out = &mut row[columns];
        match part {
            FeaturePart::Samples { world_frame } => {
                for (j, i) in (start..end).enumerate() {
                    let sample = series.imu(i);
                    let channels = match world_frame {
                        true => world_channels(sample, attitude(i)),
                        false => imu_channels(sample),
                    };
                    out[j * CHANNELS..(j + 1) * CHANNELS].copy_from_slice(&channels);
                }
            }
            FeaturePart::History => {
                let block = opts.history_block();
                let from = end - HISTORY_BLOCKS * block;
                for b in 0..HISTORY_BLOCKS {
                    let mut sum = [0.0; CHANNELS];
                    for i in from + b * block..from + (b + 1) * block {
                        for (s, v) in sum.iter_mut().zip(imu_channels(series.imu(i))) {
                            *s += v;
                        }
                    }
                    for (c, s) in sum.iter().enumerate() {
                        out[b * CHANNELS + c] = s / block as f64;
                    }
                }
            }
            FeaturePart::Up { at_last_sample, .. } => {
                let at = if at_last_sample { end - 1 } else { start };
                out.copy_from_slice(up_in_imu(attitude(at)).as_slice());
            }
        }
    }
}

/// Largest tilt in deg applied to the "up" features of training windows.
pub const UP_TILT_DEG: f64 = 5.0;

/// Tilts each training window's "up" by a random rotation of at most
/// `UP_TILT_DEG` about a random horizontal axis (TLIO's gravity
/// augmentation), with a fixed seed. Ground-truth attitudes differ between
/// recordings by a few degrees (V1_01_easy's recalibrated one sits ~3 deg
/// off the accelerometer's gravity), and a model that reads the exact
/// difference between accel and up as drag does not transfer.
fn tilt_training_up(train: &mut SplitWindows, opts: &DatasetOptions) {
    use rand::{Rng, SeedableRng};
    let Some(offset) = opts.layout().tilted_up() else {
        return;
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x75b);
    for mut row in train.features.rows_mut() {
        let up = Vector3::new(row[offset], row[offset + 1], row[offset + 2]);
        let heading: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
        let angle = rng.gen_range(0.0..UP_TILT_DEG).to_radians();
        // An axis perpendicular to up, at a random heading around it.
        let base = up.cross(&Vector3::x()).try_normalize(1e-9).unwrap_or_else(Vector3::y);
        let axis = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(up), heading) * base;
        let tilted = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle) * up;
        for axis in 0..UP_FEATURES {
            row[offset + axis] = tilted[axis];
        }
    }
}

/// Seconds between aligned samples e-1 and e.
fn spacing_s(aligned: &AlignedSeries, e: usize) -> f64 {
    (aligned.rows[e].imu.t_ns - aligned.rows[e - 1].imu.t_ns) as f64 * 1e-9
}

/// The body-frame velocity target at aligned sample `e` (see `Target::BodyVelocity`).
fn body_velocity(aligned: &AlignedSeries, e: usize) -> Vector3<f64> {
    let (p1, p0) =
        (Vector3::from(aligned.rows[e].truth.position), Vector3::from(aligned.rows[e - 1].truth.position));
    let world = (p1 - p0) / spacing_s(aligned, e);
    aligned.rows[e].truth.attitude().inverse() * world
}

fn feature_rows(
    aligned: &AlignedSeries,
    starts: impl ExactSizeIterator<Item = usize>,
    opts: &DatasetOptions,
) -> Array2<f64> {
    let mut features = Array2::<f64>::zeros((starts.len(), opts.feature_count()));
    let truth = true_attitudes(aligned);
    for (mut row, start) in features.rows_mut().into_iter().zip(starts) {
        // A freshly allocated row is contiguous.
        let row = row.as_slice_mut().expect("rows of a standard-layout array");
        fill_features(aligned, start, opts, &truth, row);
    }
    features
}

fn windows(aligned: &AlignedSeries, starts: &[usize], opts: &DatasetOptions) -> SplitWindows {
    let window = opts.window;
    let mut dp = Array2::<f64>::zeros((starts.len(), 3));
    let mut target = Array2::<f64>::zeros((starts.len(), 3));
    for (w, &start) in starts.iter().enumerate() {
        let (p0, p1) = (aligned.rows[start].truth.position, aligned.rows[start + window - 1].truth.position);
        let goal = match opts.target {
            Target::WorldDp => Vector3::from(p1) - Vector3::from(p0),
            Target::BodyVelocity => body_velocity(aligned, start + window - 1),
        };
        for axis in 0..3 {
            dp[[w, axis]] = p1[axis] - p0[axis];
            target[[w, axis]] = goal[axis];
        }
    }
    let velocity_rows = match (opts.target, starts.first(), starts.last()) {
        (Target::BodyVelocity, Some(&first), Some(&last)) => {
            let ends = first + 1..last + window;
            Some(VelocityRows {
                first_end: first + 1,
                features: feature_rows(aligned, ends.clone().map(|e| e + 1 - window), opts),
                rotation: ends.clone().map(|e| aligned.rows[e].truth.attitude()).collect(),
                dt_s: ends.map(|e| spacing_s(aligned, e)).collect(),
                window,
            })
        }
        _ => None,
    };
    let features = match &velocity_rows {
        // A window's features are those of the velocity row ending at its
        // last sample: take them instead of computing every row twice.
        Some(rows) => {
            let ends: Vec<usize> = starts.iter().map(|&s| s + window - 1 - rows.first_end).collect();
            rows.features.select(Axis(0), &ends)
        }
        None => feature_rows(aligned, starts.iter().copied(), opts),
    };
    SplitWindows { start: starts.to_vec(), features, target, dp, velocity_rows }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The bundled real V1_01_easy through the real ingest stage.
    pub(crate) fn v1_01_easy() -> (Vec<ImuSample>, Vec<GroundTruthSample>) {
        let dir = tempfile::tempdir().unwrap();
        let seq = crate::fixtures::materialize("V1_01_easy", dir.path()).unwrap();
        let opts = crate::ingest::IngestOptions {
            ground_truth: Some(seq.join("groundtruth.tum")),
            skip_bad_rows: false,
            calibration: None,
        };
        let (recording, _) = crate::ingest::open(&seq, &opts).unwrap();
        (recording.imu, recording.ground_truth)
    }

    /// 200 Hz IMU from t=0 and 200 Hz ground truth from `gt_offset_ns`, moving
    /// along x at 1 m/s.
    /// Every ground-truth attitude rolled 90 degrees about x.
    fn roll_90_degrees_about_x(gt: &mut [GroundTruthSample]) {
        let half = std::f64::consts::FRAC_PI_4;
        for g in gt {
            g.orientation_wxyz = [half.cos(), half.sin(), 0.0, 0.0];
        }
    }

    fn synthetic(n_imu: usize, n_gt: usize, gt_offset_ns: i64) -> (Vec<ImuSample>, Vec<GroundTruthSample>) {
        let imu = (0..n_imu)
            .map(|i| ImuSample {
                t_ns: i as i64 * 5_000_000,
                gyro: [i as f64, 0.0, 1.0],
                accel: [0.0, 2.0 * i as f64, 9.8],
            })
            .collect();
        let gt = (0..n_gt)
            .map(|i| {
                let t_ns = gt_offset_ns + i as i64 * 5_000_000;
                GroundTruthSample {
                    t_ns,
                    position: [t_ns as f64 * 1e-9, 0.0, 0.0],
                    orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
                    velocity: None,
                    gyro_bias: None,
                    accel_bias: None,
                }
            })
            .collect();
        (imu, gt)
    }

    #[test]
    fn paper_alignment_reproduces_the_study_window_counts_on_v1_01_easy() {
        let (imu, gt) = v1_01_easy();
        let opts = DatasetOptions { alignment: Alignment::Paper, ..DatasetOptions::default() };
        let ds = build(&imu, &gt, &opts).unwrap();
        assert_eq!(ds.aligned.len(), 29_120);
        assert_eq!((ds.train.len(), ds.val.len(), ds.test.len()), (18_629, 4_658, 5_815));
        assert_eq!(ds.train.features.dim(), (18_629, 60));
        // The training split's target std under the study's alignment: 0.0106, 0.0130, 0.0061 m.
        for (got, want) in ds.scalers.as_ref().unwrap().target.std.iter().zip([0.0106, 0.0130, 0.0061]) {
            assert!((got - want).abs() < 5e-4, "target std {got} vs {want}");
        }
        // Sound alignment drops the ~400 samples outside the ground truth.
        let sound = build(&imu, &gt, &DatasetOptions::default()).unwrap();
        let dropped = 29_120 - sound.aligned.len();
        assert!((300..500).contains(&dropped), "sound alignment dropped {dropped}");
    }

    #[test]
    fn windows_are_sample_major_and_dp_spans_the_window() {
        let (imu, gt) = synthetic(200, 200, 0);
        let ds = build(&imu, &gt, &DatasetOptions { window: 4, ..DatasetOptions::default() }).unwrap();
        let start = ds.val.start[2];
        let row = ds.val.features.row(2);
        // Sample j's gyro x is its index; accel y is twice that.
        for j in 0..4 {
            assert_eq!(row[j * CHANNELS], (start + j) as f64);
            assert_eq!(row[j * CHANNELS + 4], 2.0 * (start + j) as f64);
        }
        assert!((ds.val.dp[[2, 0]] - 3.0 * 0.005).abs() < 1e-12);
        // 160 train+val samples -> 157 windows -> 125 train / 32 val; 40 test -> 37.
        assert_eq!((ds.train.len(), ds.val.len(), ds.test.len()), (125, 32, 37));
        assert_eq!(ds.test.start[0], 160, "test windows start inside the test part");
    }

    /// What `Scaler::fit` computed on one stacked table before it learnt to
    /// read tables in pieces: ndarray's column sums.
    fn stacked_reference(rows: ArrayView2<f64>) -> Scaler {
        let n = rows.nrows() as f64;
        let (mut mean, mut std) = (Vec::new(), Vec::new());
        for column in rows.columns() {
            let m = column.sum() / n;
            let var = column.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / n;
            mean.push(m);
            std.push(if var > 0.0 { var.sqrt() } else { 1.0 });
        }
        Scaler { mean, std }
    }

    #[test]
    fn scalers_of_several_recordings_are_those_of_their_stacked_windows_to_the_bit() {
        // Values whose sums round differently in another order.
        let recording = |n: usize, phase: f64| {
            let (mut imu, mut gt) = synthetic(n, n, 0);
            for (i, (s, g)) in imu.iter_mut().zip(&mut gt).enumerate() {
                let t = i as f64 * 0.37 + phase;
                s.gyro = [t.sin() * 1e3, (t * 1.7).cos() / 3.0, 0.1 * t];
                s.accel = [(t * 0.3).sin() + 9.81, t.cos() * 1e-3, -t / 7.0];
                g.position = [t.sin() / 3.0, t * t * 1e-2, t.cos()];
            }
            (imu, gt)
        };
        let (a, b) = (recording(700, 0.0), recording(450, 2.5));
        for features in [FeatureSet::Raw, FeatureSet::Attitude] {
            let options = DatasetOptions { window: 10, features, ..DatasetOptions::default() };
            let (da, db) = (build(&a.0, &a.1, &options).unwrap(), build(&b.0, &b.1, &options).unwrap());
            let fitted =
                Scalers::fit(&[(&da.aligned, &da.train), (&db.aligned, &db.train)], &options).unwrap();
            let stacked = SplitWindows::concatenate(&[&da.train, &db.train]).unwrap();
            let feature = match features {
                FeatureSet::Raw => {
                    let covered = |d: &Dataset| {
                        let (first, last) = (d.train.start[0], d.train.start[d.train.len() - 1] + 10);
                        d.aligned.rows[first..last]
                            .iter()
                            .flat_map(|r| imu_channels(&r.imu))
                            .collect::<Vec<_>>()
                    };
                    let channels = [covered(&da), covered(&db)].concat();
                    stacked_reference(
                        ArrayView2::from_shape((channels.len() / CHANNELS, CHANNELS), &channels).unwrap(),
                    )
                }
                _ => stacked_reference(stacked.features.view()),
            };
            assert_eq!(fitted.feature, feature, "{features:?}");
            assert_eq!(fitted.target, stacked_reference(stacked.target.view()), "{features:?}");
        }
        // Windows of different widths cannot share scalers.
        let narrow = build(&a.0, &a.1, &DatasetOptions { window: 4, ..DatasetOptions::default() }).unwrap();
        let wide = build(&b.0, &b.1, &DatasetOptions::default()).unwrap();
        let options = DatasetOptions::default();
        let err = Scalers::fit(&[(&narrow.aligned, &narrow.train), (&wide.aligned, &wide.train)], &options);
        assert!(err.is_err_and(|e| e.to_string().contains("cannot share scalers")));
    }

    #[test]
    fn transform_f32_rounds_the_f64_standardisation() {
        let rows = Array2::from_shape_fn((7, 12), |(r, c)| (r * 12 + c) as f64 * 0.731 - 20.0);
        let scaler =
            Scaler { mean: vec![0.3, -1.0, 2.5, 0.0, 1e-3, 7.0], std: vec![0.7, 3.0, 1.0, 0.01, 2.0, 9.0] };
        assert_eq!(scaler.transform_f32(rows.view()), scaler.transform(rows.view()).mapv(|v| v as f32));
    }

    #[test]
    fn scalers_are_fitted_on_training_samples_only() {
        let (imu, gt) = synthetic(200, 200, 0);
        let ds = build(&imu, &gt, &DatasetOptions { window: 4, ..DatasetOptions::default() }).unwrap();
        let scalers = ds.scalers.as_ref().unwrap();
        // Training windows cover samples 0..128: gyro x is 0..127, mean 63.5.
        assert!((scalers.feature.mean[0] - 63.5).abs() < 1e-12);
        assert_eq!(scalers.feature.std[2], 1.0, "a constant channel keeps scale 1");
        let scaled = scalers.target.transform_f32(ds.train.dp.view());
        let back = scalers.target.inverse(scaled.view());
        assert!((back[[5, 0]] - ds.train.dp[[5, 0]]).abs() < 1e-6);
    }

    #[test]
    fn sound_alignment_drops_samples_outside_ground_truth_and_paper_keeps_them() {
        // Ground truth starts 50 IMU periods late.
        let (imu, gt) = synthetic(300, 250, 250_000_000);
        let paper =
            build(&imu, &gt, &DatasetOptions { alignment: Alignment::Paper, ..Default::default() }).unwrap();
        let sound = build(&imu, &gt, &DatasetOptions::default()).unwrap();
        assert_eq!(paper.aligned.len(), 300);
        // Samples before the ground truth take its first row; each row keeps its match.
        assert_eq!(paper.aligned.rows[0].truth, gt[0]);
        let matched = |i: usize, r: &AlignedSample| r.imu == imu[i] && r.truth == gt[i.saturating_sub(50)];
        assert!(paper.aligned.rows.iter().enumerate().all(|(i, r)| matched(i, r)));
        assert_eq!(sound.aligned.len(), 250);
        assert_eq!(sound.aligned.rows[0].imu.t_ns, 250_000_000);
        assert_eq!(sound.aligned.ground_truth(), gt);
    }

    #[test]
    fn decimation_keeps_every_nth_sample() {
        let (imu, gt) = synthetic(800, 800, 0);
        let ds = build(&imu, &gt, &DatasetOptions { rate_hz: 50, ..Default::default() }).unwrap();
        assert_eq!(ds.aligned.len(), 200);
        assert_eq!(ds.aligned.rows[1].imu.t_ns - ds.aligned.rows[0].imu.t_ns, 20_000_000);
        let err = build(&imu, &gt, &DatasetOptions { rate_hz: 30, ..Default::default() }).unwrap_err();
        assert!(err.to_string().contains("30 Hz"), "{err}");
    }

    #[test]
    fn attitude_and_gravity_aligned_features_use_the_ground_truth_orientation() {
        let (imu, mut gt) = synthetic(200, 200, 0);
        // IMU y is world z.
        roll_90_degrees_about_x(&mut gt);
        let base = DatasetOptions { window: 4, ..DatasetOptions::default() };
        let raw = build(&imu, &gt, &base).unwrap();
        let attitude =
            build(&imu, &gt, &DatasetOptions { features: FeatureSet::Attitude, ..base.clone() }).unwrap();
        assert_eq!(attitude.train.features.ncols(), 4 * CHANNELS + 3);
        assert_eq!(attitude.scalers.as_ref().unwrap().feature.mean.len(), 4 * CHANNELS + 3);
        let row = attitude.val.features.row(1);
        assert_eq!(row.slice(ndarray::s![..4 * CHANNELS]), raw.val.features.row(1));
        // World up seen from the rolled IMU is its y axis.
        for (got, want) in row.slice(ndarray::s![4 * CHANNELS..]).iter().zip([0.0, 1.0, 0.0]) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        let aligned =
            build(&imu, &gt, &DatasetOptions { features: FeatureSet::GravityAligned, ..base }).unwrap();
        let (r, a) = (raw.val.features.row(1), aligned.val.features.row(1));
        // IMU accel (0, 2i, 9.8) becomes world (0, -9.8, 2i); gyro (i, 0, 1) becomes (i, -1, 0).
        for (got, want) in
            [(a[3], r[3]), (a[4], -r[5]), (a[5], r[4]), (a[0], r[0]), (a[1], -r[2]), (a[2], r[1])]
        {
            assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        }
        assert_eq!(aligned.val.dp, raw.val.dp, "targets stay world-frame dp");
    }

    #[test]
    fn model_files_without_features_read_as_raw() {
        let json = r#"{"alignment":"sound","window":10,"stride":1,"rate_hz":200}"#;
        let opts: DatasetOptions = serde_json::from_str(json).unwrap();
        assert_eq!(opts.features, FeatureSet::Raw);
        assert_eq!(serde_json::to_string(&opts).unwrap(), json, "raw stays out of the file");
    }

    /// `synthetic`, yawed 90 degrees: the IMU's x axis points along world y.
    fn yawed(n: usize) -> (Vec<ImuSample>, Vec<GroundTruthSample>) {
        let (imu, mut gt) = synthetic(n, n, 0);
        let half = std::f64::consts::FRAC_PI_4;
        for g in &mut gt {
            g.orientation_wxyz = [half.cos(), 0.0, 0.0, half.sin()];
            // Moving along world y at 2 m/s, and up at 0.5 m/s.
            let t = g.t_ns as f64 * 1e-9;
            g.position = [0.0, 2.0 * t, 0.5 * t];
        }
        (imu, gt)
    }

    #[test]
    fn body_velocity_targets_rotate_world_velocity_into_the_imu_frame() {
        let (imu, gt) = yawed(300);
        let opts = DatasetOptions { window: 4, target: Target::BodyVelocity, ..DatasetOptions::default() };
        let ds = build(&imu, &gt, &opts).unwrap();
        // World (0, 2, 0.5) seen from an IMU yawed +90 degrees is (2, 0, 0.5).
        for row in ds.train.target.rows() {
            for (got, want) in row.iter().zip([2.0, 0.0, 0.5]) {
                assert!((got - want).abs() < 1e-9, "{got} vs {want}");
            }
        }
        // dp stays world-frame: 3 samples of 5 ms at (0, 2, 0.5) m/s.
        assert!((ds.test.dp[[0, 1]] - 0.03).abs() < 1e-12 && ds.test.dp[[0, 0]].abs() < 1e-12);
        // The first window leaves room for the W-2 earlier windows its dp integrates.
        assert_eq!(ds.train.start[0], 2);
    }

    #[test]
    fn integrating_the_true_body_velocities_gives_the_true_dp_exactly() {
        // Irregular spacing and a turning attitude: the sum must telescope anyway.
        let (mut imu, mut gt) = synthetic(400, 400, 0);
        for (i, (s, g)) in imu.iter_mut().zip(gt.iter_mut()).enumerate() {
            let t_ns = i as i64 * 5_000_000 + (i as i64 * 7919 % 13) * 97_000;
            let t = t_ns as f64 * 1e-9;
            s.t_ns = t_ns;
            g.t_ns = t_ns;
            g.position = [t.sin(), t * t, 0.3 * t];
            let (half_yaw, half_roll) = (0.4 * t, 0.1 * t);
            let q = UnitQuaternion::from_euler_angles(2.0 * half_roll, 0.0, 2.0 * half_yaw);
            g.orientation_wxyz = [q.w, q.i, q.j, q.k];
        }
        let opts = DatasetOptions { window: 6, target: Target::BodyVelocity, ..DatasetOptions::default() };
        let ds = build(&imu, &gt, &opts).unwrap();
        let rows = ds.test.velocity_rows.as_ref().unwrap();
        let truth: Vec<Vector3<f64>> =
            (0..rows.rotation.len()).map(|k| body_velocity(&ds.aligned, rows.first_end + k)).collect();
        let prediction = ds
            .test
            .predict(|features| {
                assert_eq!(features.nrows(), truth.len());
                Ok(Array2::from_shape_fn((truth.len(), 3), |(r, c)| truth[r][c]))
            })
            .unwrap();
        for (got, want) in prediction.dp.iter().zip(ds.test.dp.iter()) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        // The velocity reported per window is the one at its last sample: the target.
        let velocity = prediction.velocity.unwrap();
        for (got, want) in velocity.iter().zip(ds.test.target.iter()) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
    }

    #[test]
    fn a_constant_body_velocity_is_rotated_by_each_samples_attitude() {
        let (imu, gt) = yawed(300);
        let opts = DatasetOptions { window: 4, target: Target::BodyVelocity, ..DatasetOptions::default() };
        let ds = build(&imu, &gt, &opts).unwrap();
        // 1 m/s along the IMU's x, which is world y: 3 steps of 5 ms each.
        let prediction = ds
            .test
            .predict(|f| Ok(Array2::from_shape_fn((f.nrows(), 3), |(_, c)| f64::from(c == 0))))
            .unwrap();
        for row in prediction.dp.rows() {
            for (got, want) in row.iter().zip([0.0, 0.015, 0.0]) {
                assert!((got - want).abs() < 1e-12, "{got} vs {want}");
            }
        }
    }

    #[test]
    fn body_history_holds_block_means_then_up_at_the_last_sample() {
        let (imu, mut gt) = synthetic(600, 600, 0);
        // World up is the IMU's y axis.
        roll_90_degrees_about_x(&mut gt);
        // 100 ms of history at 200 Hz: 20 samples, 10 blocks of 2.
        let opts = DatasetOptions {
            window: 4,
            features: FeatureSet::BodyHistory,
            history_ms: 100,
            ..DatasetOptions::default()
        };
        let ds = build(&imu, &gt, &opts).unwrap();
        assert_eq!(ds.train.features.ncols(), 4 * CHANNELS + CHANNELS * HISTORY_BLOCKS + 3);
        // The history reaches 16 samples before the window's first.
        assert_eq!(ds.train.start[0], 16);
        let (w, start) = (7, ds.train.start[7]);
        let row = ds.train.features.row(w);
        for j in 0..4 {
            assert_eq!(row[j * CHANNELS], (start + j) as f64, "the raw window comes first");
        }
        let history = 4 * CHANNELS;
        for b in 0..HISTORY_BLOCKS {
            // Block b covers samples start+4-20+2b and the next: gyro x is the index.
            let first = (start + 4 - 20 + 2 * b) as f64;
            assert_eq!(row[history + b * CHANNELS], first + 0.5, "gyro x mean of block {b}");
            assert_eq!(row[history + b * CHANNELS + 4], 2.0 * (first + 0.5), "accel y mean of block {b}");
        }
        let up_at = history + CHANNELS * HISTORY_BLOCKS;
        let val = ds.val.features.row(3);
        for (got, want) in val.slice(ndarray::s![up_at..]).iter().zip([0.0, 1.0, 0.0]) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        // Training windows see up tilted by at most UP_TILT_DEG, never the same way twice.
        let tilts: Vec<f64> = ds
            .train
            .features
            .rows()
            .into_iter()
            .map(|r| {
                let up = Vector3::new(r[up_at], r[up_at + 1], r[up_at + 2]);
                assert!((up.norm() - 1.0).abs() < 1e-12);
                up.angle(&Vector3::y()).to_degrees()
            })
            .collect();
        assert!(tilts.iter().all(|t| *t <= UP_TILT_DEG + 1e-9), "{tilts:?}");
        assert!(tilts.iter().any(|t| *t > 1.0) && tilts[0] != tilts[1], "{tilts:?}");
        assert_eq!(ds.scalers.as_ref().unwrap().feature.mean.len(), ds.train.features.ncols());
    }

    #[test]
    fn every_feature_set_is_laid_out_part_after_part_and_filled_where_its_layout_says() {
        let (imu, mut gt) = synthetic(600, 600, 0);
        roll_90_degrees_about_x(&mut gt);
        for &features in <FeatureSet as clap::ValueEnum>::value_variants() {
            let opts = DatasetOptions { window: 4, features, history_ms: 100, ..DatasetOptions::default() };
            let layout = opts.layout();
            let columns: Vec<_> = layout.columns().collect();
            assert_eq!(columns[0].1.start, 0, "{features}");
            assert!(columns.windows(2).all(|w| w[0].1.end == w[1].1.start), "{features}: {columns:?}");
            assert_eq!(columns.last().map(|(_, c)| c.end), Some(layout.count()), "{features}");
            let ds = build(&imu, &gt, &opts).unwrap();
            assert_eq!(ds.val.features.ncols(), layout.count(), "{features}");
            let (start, row) = (ds.val.start[0], ds.val.features.row(0));
            for (part, cols) in columns {
                let values = row.slice(ndarray::s![cols.clone()]);
                match part {
                    // accel y of the first sample is twice its index; rotated into the world it moves to z.
                    FeaturePart::Samples { world_frame } => {
                        assert_eq!(values[4] == 2.0 * start as f64, !world_frame, "{features}: {values}")
                    }
                    FeaturePart::History => assert_eq!(values.len(), CHANNELS * HISTORY_BLOCKS),
                    // Validation rows are not tilted: up is the IMU's y axis.
                    FeaturePart::Up { .. } => {
                        assert!((values[1] - 1.0).abs() < 1e-12, "{features}: {values}")
                    }
                }
            }
        }
    }

    #[test]
    fn features_with_an_estimated_attitude_differ_only_where_the_attitude_is_read() {
        let (imu, mut gt) = synthetic(600, 600, 0);
        roll_90_degrees_about_x(&mut gt);
        for features in
            [FeatureSet::Attitude, FeatureSet::BodyHistory, FeatureSet::GravityAligned, FeatureSet::Raw]
        {
            let opts = DatasetOptions {
                window: 4,
                features,
                target: Target::BodyVelocity,
                history_ms: 100,
                ..DatasetOptions::default()
            };
            let ds = build_split(&imu, &gt, &opts, SplitPlan::TestOnly).unwrap();
            let rows = ds.test.velocity_rows.as_ref().unwrap();
            let end = rows.first_end + 5;
            let truth = true_attitudes(&ds.aligned);
            // With the ground truth's attitude: the row the windows hold.
            let same = features_ending_at(&ds.aligned, end, &opts, &truth).unwrap();
            assert_eq!(same.as_slice(), rows.features.row(5).as_slice().unwrap(), "{features:?}");
            // With a level attitude instead: "up" is +z, and world channels are the raw ones.
            let level = features_ending_at(&ds.aligned, end, &opts, &|_| UnitQuaternion::identity()).unwrap();
            let window = CHANNELS * opts.window;
            match features {
                FeatureSet::Raw => assert_eq!(level, same),
                FeatureSet::Attitude | FeatureSet::BodyHistory => {
                    assert_eq!(level[..level.len() - 3], same[..same.len() - 3]);
                    assert_eq!(level[level.len() - 3..], [0.0, 0.0, 1.0]);
                }
                FeatureSet::GravityAligned => {
                    let raw = features_ending_at(
                        &ds.aligned,
                        end,
                        &DatasetOptions { features: FeatureSet::Raw, ..opts.clone() },
                        &truth,
                    )
                    .unwrap();
                    assert_eq!(level[..window], raw[..window]);
                    assert_ne!(level[..window], same[..window]);
                }
            }
        }
        let opts = DatasetOptions {
            features: FeatureSet::BodyHistory,
            history_ms: 100,
            ..DatasetOptions::default()
        };
        let aligned = build_split(&imu, &gt, &opts, SplitPlan::TestOnly).unwrap().aligned;
        let err = features_ending_at(&aligned, 5, &opts, &true_attitudes(&aligned)).unwrap_err().to_string();
        assert!(err.contains("no window of 10 samples with its history ends at aligned sample 5"), "{err}");
    }

    #[test]
    fn body_features_without_attitude_are_a_clear_error() {
        let (imu, mut gt) = synthetic(300, 300, 0);
        for g in &mut gt[100..] {
            g.orientation_wxyz = [0.0; 4];
        }
        for opts in [
            DatasetOptions {
                features: FeatureSet::BodyHistory,
                history_ms: 100,
                ..DatasetOptions::default()
            },
            DatasetOptions { target: Target::BodyVelocity, ..DatasetOptions::default() },
        ] {
            let err = build(&imu, &gt, &opts).unwrap_err().to_string();
            assert!(err.contains("no attitude at aligned sample 100"), "{err}");
        }
        // The study's raw windows do not read the attitude.
        assert!(build(&imu, &gt, &DatasetOptions::default()).is_ok());
    }

    #[test]
    fn split_plans_put_every_window_where_they_say() {
        let (imu, gt) = synthetic(200, 200, 0);
        let opts = DatasetOptions { window: 4, ..DatasetOptions::default() };
        let all = build_split(&imu, &gt, &opts, SplitPlan::TestOnly).unwrap();
        assert_eq!((all.train.len(), all.val.len(), all.test.len()), (0, 0, 197));
        assert!(all.scalers.is_none(), "a test-only file fits no scaler");
        let tail = build_split(&imu, &gt, &opts, SplitPlan::TrainWithTail).unwrap();
        assert_eq!((tail.train.len(), tail.val.len(), tail.test.len()), (157, 40, 0));
        assert_eq!(tail.val.start[0], 157, "validation is the chronological tail");
        let only = build_split(&imu, &gt, &opts, SplitPlan::TrainOnly).unwrap();
        assert_eq!(only.train.len(), 197);
    }

    #[test]
    fn model_settings_that_differ_are_named() {
        let base = DatasetOptions { features: FeatureSet::BodyHistory, ..DatasetOptions::default() };
        assert_eq!(base.mismatch(&base), None);
        let other = DatasetOptions { target: Target::BodyVelocity, history_ms: 2000, ..base.clone() };
        let text = base.mismatch(&other).unwrap();
        assert!(
            text.contains("target body-velocity vs world-dp") && text.contains("history 2000 ms vs 1000 ms"),
            "{text}"
        );
        let json = serde_json::to_string(&other).unwrap();
        assert!(
            json.contains(r#""target":"body-velocity""#) && json.contains(r#""history_ms":2000"#),
            "{json}"
        );
    }

    #[test]
    fn the_mean_body_accel_is_read_from_the_window_samples_only() {
        // Each feature is its column number: sample j's accel axis a sits at 6j + 3 + a.
        let layout = FeatureLayout::new(FeatureSet::BodyHistory, 4);
        let row = Array2::from_shape_fn((2, layout.count()), |(r, c)| (c + 1000 * r) as f64);
        let mean = layout.mean_body_accel(row.view()).unwrap();
        // Axis y: columns 4, 10, 16, 22, mean 13 (and 1013 for the second row).
        assert_eq!(mean.row(0).to_vec(), [12.0, 13.0, 14.0]);
        assert_eq!(mean[[1, 1]], 1013.0);
        assert!(FeatureLayout::new(FeatureSet::GravityAligned, 4).mean_body_accel(row.view()).is_none());
    }

    #[test]
    fn too_few_samples_is_a_clear_error() {
        let (imu, gt) = synthetic(30, 30, 0);
        let err = build(&imu, &gt, &DatasetOptions::default()).unwrap_err().to_string();
        assert!(err.contains("too few samples"), "{err}");
        let err = build(&imu, &[], &DatasetOptions::default()).unwrap_err().to_string();
        assert!(err.contains("ground-truth"), "{err}");
    }
}
