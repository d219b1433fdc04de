//! Windows of raw IMU and their ground-truth displacement, split and scaled
//! exactly as the study does (see `PROTOCOL.md`): align, split 80/20 by time,
//! window inside each part, split train+validation 80/20 by window, fit the
//! scalers on the training part only.

use crate::recording::{GroundTruthSample, ImuSample};
use anyhow::{bail, ensure, Result};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};

/// Native rate of the EuRoC ADIS16448 IMU; lower rates are made by keeping
/// every n-th sample.
pub const NATIVE_IMU_RATE_HZ: u32 = 200;
/// Rates the study's sampling-rate ablation uses.
pub const SUPPORTED_RATES_HZ: [u32; 4] = [25, 50, 100, 200];
/// IMU channels per sample: gyro xyz then accel xyz.
pub const CHANNELS: usize = 6;

/// How IMU samples are matched to ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// Nearest ground-truth row at most half a ground-truth period away;
    /// unmatched IMU samples are dropped (kanodo's default).
    #[default]
    Sound,
    /// Nearest ground-truth row however far away, as the study does; this is
    /// what gives its 29,120 samples on V1_01_easy.
    Paper,
}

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
}

/// The input of the models. The study gives them the raw IMU window only,
/// which tells them nothing about attitude, so they cannot know which way
/// gravity or the world's axes point; the other two sets add what the
/// ground-truth orientation knows, as learned inertial odometry usually does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FeatureSet {
    /// 6 channels per sample in the IMU frame (the study).
    #[default]
    Raw,
    /// The raw window plus the direction of "up" in the IMU frame at the
    /// window start (AirIO's attitude encoding): 6W + 3 features.
    Attitude,
    /// Each sample's gyro and accel rotated into the gravity-aligned world
    /// frame by its ground-truth orientation (RoNIN's heading-agnostic frame,
    /// with the world's yaw kept because the targets are world-frame dp).
    GravityAligned,
}

impl FeatureSet {
    pub fn is_raw(&self) -> bool {
        *self == FeatureSet::Raw
    }
}

impl Default for DatasetOptions {
    fn default() -> Self {
        DatasetOptions {
            alignment: Alignment::Sound,
            window: 10,
            stride: 1,
            rate_hz: NATIVE_IMU_RATE_HZ,
            features: FeatureSet::Raw,
        }
    }
}

/// IMU samples that got a ground-truth match, after decimation.
#[derive(Debug, Clone, PartialEq)]
pub struct AlignedSeries {
    pub imu: Vec<ImuSample>,
    /// Row in the (sorted, finite) ground-truth slice matched to each sample.
    pub gt_index: Vec<usize>,
    /// Ground-truth position of each aligned sample [m].
    pub position: Vec<[f64; 3]>,
    /// Ground-truth orientation (w, x, y, z) of each aligned sample: IMU frame to world.
    pub orientation_wxyz: Vec<[f64; 4]>,
}

/// The windows of one split.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitWindows {
    /// Aligned index of each window's first sample.
    pub start: Vec<usize>,
    /// Raw, unscaled features, (n, 6W), sample-major.
    pub features: Array2<f64>,
    /// Displacement p(start+W-1) - p(start) [m], (n, 3).
    pub dp: Array2<f64>,
}

impl SplitWindows {
    pub fn len(&self) -> usize {
        self.start.len()
    }

    pub fn is_empty(&self) -> bool {
        self.start.is_empty()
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
        let n = rows.nrows().max(1) as f64;
        let mut mean = vec![0.0; rows.ncols()];
        let mut std = vec![0.0; rows.ncols()];
        for (c, column) in rows.columns().into_iter().enumerate() {
            let m = column.sum() / n;
            let var = column.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / n;
            mean[c] = m;
            std[c] = if var > 0.0 { var.sqrt() } else { 1.0 };
        }
        Scaler { mean, std }
    }

    /// Standardises `rows` whose columns cycle through this scaler's columns
    /// (a window of W samples uses the 6-channel IMU scaler W times).
    pub fn transform_f32(&self, rows: ArrayView2<f64>) -> Array2<f32> {
        let k = self.mean.len();
        let mut out = Array2::<f32>::zeros(rows.raw_dim());
        for (src, mut dst) in rows.rows().into_iter().zip(out.rows_mut()) {
            for (c, (v, d)) in src.iter().zip(dst.iter_mut()).enumerate() {
                *d = ((v - self.mean[c % k]) / self.std[c % k]) as f32;
            }
        }
        out
    }

    /// Maps standardised columns back to physical units.
    pub fn inverse(&self, rows: ArrayView2<f32>) -> Array2<f64> {
        let k = self.mean.len();
        let mut out = Array2::<f64>::zeros(rows.raw_dim());
        for (src, mut dst) in rows.rows().into_iter().zip(out.rows_mut()) {
            for (c, (v, d)) in src.iter().zip(dst.iter_mut()).enumerate() {
                *d = f64::from(*v) * self.std[c % k] + self.mean[c % k];
            }
        }
        out
    }
}

/// Everything the models need from one recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub aligned: AlignedSeries,
    pub train: SplitWindows,
    pub val: SplitWindows,
    pub test: SplitWindows,
    /// Fitted on the training IMU samples, per channel (6 columns).
    pub feature_scaler: Scaler,
    /// Fitted on the training displacements (3 columns).
    pub target_scaler: Scaler,
    pub options: DatasetOptions,
}

/// Aligns, windows, splits and fits the scalers.
pub fn build(imu: &[ImuSample], gt: &[GroundTruthSample], opts: &DatasetOptions) -> Result<Dataset> {
    ensure!(opts.window >= 2, "window must be at least 2 samples (got {})", opts.window);
    ensure!(opts.stride >= 1, "stride must be at least 1 (got {})", opts.stride);
    ensure!(
        SUPPORTED_RATES_HZ.contains(&opts.rate_hz),
        "sampling rate {} Hz is not supported (use one of {:?})",
        opts.rate_hz,
        SUPPORTED_RATES_HZ
    );
    let aligned = align(imu, gt, opts)?;
    let n = aligned.imu.len();
    // 80% of the samples for train+validation, integer arithmetic so that
    // 29,120 gives exactly 23,296.
    let n_trainval = n * 4 / 5;
    let trainval_starts = window_starts(0, n_trainval, opts);
    let test = window_starts(n_trainval, n, opts);
    let n_train = trainval_starts.len() * 4 / 5;
    let (train, val) = trainval_starts.split_at(n_train);
    for (name, starts) in [("training", train), ("validation", val), ("test", &test[..])] {
        if starts.is_empty() {
            bail!(
                "too few samples for one {name} window: {n} aligned samples \
                 ({n_trainval} train+validation, {} test) with window {} and stride {}",
                n - n_trainval,
                opts.window,
                opts.stride
            );
        }
    }
    // Training IMU samples: every sample covered by a training window.
    let last_train_sample = train[train.len() - 1] + opts.window;
    let train = windows(&aligned, train, opts);
    // Raw windows share one 6-column scaler (the study's per-channel
    // standardisation); the other sets mix frames, so each column gets its own.
    let feature_scaler = match opts.features {
        FeatureSet::Raw => fit_imu_scaler(&aligned.imu[..last_train_sample]),
        FeatureSet::Attitude | FeatureSet::GravityAligned => Scaler::fit(train.features.view()),
    };
    let target_scaler = Scaler::fit(train.dp.view());
    let val = windows(&aligned, val, opts);
    let test = windows(&aligned, &test, opts);
    Ok(Dataset { aligned, train, val, test, feature_scaler, target_scaler, options: opts.clone() })
}

/// Decimates the IMU stream, then gives each remaining sample its nearest
/// ground-truth row (within half a ground-truth period for `Sound`).
fn align(imu: &[ImuSample], gt: &[GroundTruthSample], opts: &DatasetOptions) -> Result<AlignedSeries> {
    let mut imu: Vec<ImuSample> =
        imu.iter().filter(|s| s.gyro.iter().chain(&s.accel).all(|v| v.is_finite())).copied().collect();
    imu.sort_by_key(|s| s.t_ns);
    let mut gt: Vec<&GroundTruthSample> =
        gt.iter().filter(|g| g.position.iter().all(|v| v.is_finite())).collect();
    gt.sort_by_key(|g| g.t_ns);
    ensure!(!gt.is_empty(), "no ground-truth rows with finite positions to align the IMU to");
    let step = (NATIVE_IMU_RATE_HZ / opts.rate_hz) as usize;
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
    let mut aligned = AlignedSeries {
        imu: Vec::new(),
        gt_index: Vec::new(),
        position: Vec::new(),
        orientation_wxyz: Vec::new(),
    };
    let mut next = 0; // first ground-truth row at or after the current IMU time
    for sample in imu.iter().step_by(step) {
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
            aligned.imu.push(*sample);
            aligned.gt_index.push(nearest);
            aligned.position.push(gt[nearest].position);
            aligned.orientation_wxyz.push(gt[nearest].orientation_wxyz);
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
    [s.gyro[0], s.gyro[1], s.gyro[2], s.accel[0], s.accel[1], s.accel[2]]
}

fn fit_imu_scaler(samples: &[ImuSample]) -> Scaler {
    let mut rows = Array2::<f64>::zeros((samples.len(), CHANNELS));
    for (s, mut row) in samples.iter().zip(rows.rows_mut()) {
        row.assign(&ndarray::aview1(&imu_channels(s)));
    }
    Scaler::fit(rows.view())
}

/// Rotation from the IMU frame to the world frame.
fn imu_to_world(wxyz: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]))
}

/// A sample's channels in the world frame.
fn world_channels(sample: &ImuSample, wxyz: [f64; 4]) -> [f64; CHANNELS] {
    let r = imu_to_world(wxyz);
    let gyro = r * Vector3::from(sample.gyro);
    let accel = r * Vector3::from(sample.accel);
    [gyro.x, gyro.y, gyro.z, accel.x, accel.y, accel.z]
}

/// Extra features after the window's samples.
const ATTITUDE_FEATURES: usize = 3;

fn windows(aligned: &AlignedSeries, starts: &[usize], opts: &DatasetOptions) -> SplitWindows {
    let window = opts.window;
    let extra = if opts.features == FeatureSet::Attitude { ATTITUDE_FEATURES } else { 0 };
    let mut features = Array2::<f64>::zeros((starts.len(), CHANNELS * window + extra));
    let mut dp = Array2::<f64>::zeros((starts.len(), 3));
    for (w, &start) in starts.iter().enumerate() {
        for (j, sample) in aligned.imu[start..start + window].iter().enumerate() {
            let channels = match opts.features {
                FeatureSet::Raw | FeatureSet::Attitude => imu_channels(sample),
                FeatureSet::GravityAligned => world_channels(sample, aligned.orientation_wxyz[start + j]),
            };
            for (c, v) in channels.into_iter().enumerate() {
                features[[w, j * CHANNELS + c]] = v;
            }
        }
        if extra > 0 {
            let up_in_imu = imu_to_world(aligned.orientation_wxyz[start]).inverse() * Vector3::z();
            for axis in 0..ATTITUDE_FEATURES {
                features[[w, CHANNELS * window + axis]] = up_in_imu[axis];
            }
        }
        let (p0, p1) = (aligned.position[start], aligned.position[start + window - 1]);
        for axis in 0..3 {
            dp[[w, axis]] = p1[axis] - p0[axis];
        }
    }
    SplitWindows { start: starts.to_vec(), features, dp }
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
        };
        let (recording, _) = crate::ingest::open(&seq, &opts).unwrap();
        (recording.imu, recording.ground_truth)
    }

    /// 200 Hz IMU from t=0 and 200 Hz ground truth from `gt_offset_ns`, moving
    /// along x at 1 m/s.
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
        assert_eq!(ds.aligned.imu.len(), 29_120);
        assert_eq!((ds.train.len(), ds.val.len(), ds.test.len()), (18_629, 4_658, 5_815));
        assert_eq!(ds.train.features.dim(), (18_629, 60));
        // PROTOCOL.md: training-split target std 0.0106, 0.0130, 0.0061 m.
        for (got, want) in ds.target_scaler.std.iter().zip([0.0106, 0.0130, 0.0061]) {
            assert!((got - want).abs() < 5e-4, "target std {got} vs {want}");
        }
        // Sound alignment drops the ~400 samples outside the ground truth.
        let sound = build(&imu, &gt, &DatasetOptions::default()).unwrap();
        let dropped = 29_120 - sound.aligned.imu.len();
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

    #[test]
    fn scalers_are_fitted_on_training_samples_only() {
        let (imu, gt) = synthetic(200, 200, 0);
        let ds = build(&imu, &gt, &DatasetOptions { window: 4, ..DatasetOptions::default() }).unwrap();
        // Training windows cover samples 0..128: gyro x is 0..127, mean 63.5.
        assert!((ds.feature_scaler.mean[0] - 63.5).abs() < 1e-12);
        assert_eq!(ds.feature_scaler.std[2], 1.0, "a constant channel keeps scale 1");
        let scaled = ds.target_scaler.transform_f32(ds.train.dp.view());
        let back = ds.target_scaler.inverse(scaled.view());
        assert!((back[[5, 0]] - ds.train.dp[[5, 0]]).abs() < 1e-6);
    }

    #[test]
    fn sound_alignment_drops_samples_outside_ground_truth_and_paper_keeps_them() {
        // Ground truth starts 50 IMU periods late.
        let (imu, gt) = synthetic(300, 250, 250_000_000);
        let paper =
            build(&imu, &gt, &DatasetOptions { alignment: Alignment::Paper, ..Default::default() }).unwrap();
        let sound = build(&imu, &gt, &DatasetOptions::default()).unwrap();
        assert_eq!(paper.aligned.imu.len(), 300);
        assert_eq!(paper.aligned.gt_index[0], 0);
        assert_eq!(sound.aligned.imu.len(), 250);
        assert_eq!(sound.aligned.imu[0].t_ns, 250_000_000);
    }

    #[test]
    fn decimation_keeps_every_nth_sample() {
        let (imu, gt) = synthetic(800, 800, 0);
        let ds = build(&imu, &gt, &DatasetOptions { rate_hz: 50, ..Default::default() }).unwrap();
        assert_eq!(ds.aligned.imu.len(), 200);
        assert_eq!(ds.aligned.imu[1].t_ns - ds.aligned.imu[0].t_ns, 20_000_000);
        let err = build(&imu, &gt, &DatasetOptions { rate_hz: 30, ..Default::default() }).unwrap_err();
        assert!(err.to_string().contains("30 Hz"), "{err}");
    }

    #[test]
    fn attitude_and_gravity_aligned_features_use_the_ground_truth_orientation() {
        let (imu, mut gt) = synthetic(200, 200, 0);
        // Rolled 90 degrees about x: IMU y is world z.
        let half = std::f64::consts::FRAC_PI_4;
        for g in &mut gt {
            g.orientation_wxyz = [half.cos(), half.sin(), 0.0, 0.0];
        }
        let base = DatasetOptions { window: 4, ..DatasetOptions::default() };
        let raw = build(&imu, &gt, &base).unwrap();
        let attitude =
            build(&imu, &gt, &DatasetOptions { features: FeatureSet::Attitude, ..base.clone() }).unwrap();
        assert_eq!(attitude.train.features.ncols(), 4 * CHANNELS + 3);
        assert_eq!(attitude.feature_scaler.mean.len(), 4 * CHANNELS + 3);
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

    #[test]
    fn too_few_samples_is_a_clear_error() {
        let (imu, gt) = synthetic(30, 30, 0);
        let err = build(&imu, &gt, &DatasetOptions::default()).unwrap_err().to_string();
        assert!(err.contains("too few samples"), "{err}");
        let err = build(&imu, &[], &DatasetOptions::default()).unwrap_err().to_string();
        assert!(err.contains("ground-truth"), "{err}");
    }
}
