//! Typed streams of one recording: the vocabulary every stage shares.
//!
//! `ingest` produces these from EuRoC files, `log` writes them to MCAP and
//! reads them back, `dataset` turns them into windows. Timestamps stay
//! integer nanoseconds end to end (never f32, never seconds as f64 in storage).

use anyhow::{bail, ensure, Context, Result};
use nalgebra::{Quaternion, UnitQuaternion};
use std::fs::File;
use std::sync::Arc;

/// Gravity magnitude in the world frame, whose z points up (EuRoC's world),
/// as dead reckoning removes it and the filter predicts it.
pub const GRAVITY_M_S2: f64 = 9.81;

/// Bytes that sit verbatim in a file: `length` bytes at `offset`, whose
/// CRC-32 the reader has checked (a camera frame's PNG in the input). A
/// stored chunk copies them from the file when it is written rather than
/// holding them in memory; `ingest` finds them, `log` splices them.
#[derive(Debug, Clone)]
pub struct FileSpan {
    pub file: Arc<File>,
    pub offset: u64,
    pub length: u64,
    pub crc: u32,
}

/// One IMU sample in the sensor frame S (EuRoC `imu0/data.csv`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    pub t_ns: i64,
    /// w_RS_S [rad/s]
    pub gyro: [f64; 3],
    /// a_RS_S [m/s^2]
    pub accel: [f64; 3],
}

/// One ground-truth state: body pose in the world frame R, plus the
/// estimator's velocity and biases when the source has them (EuRoC CSV does,
/// a TUM file does not).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundTruthSample {
    pub t_ns: i64,
    /// p_RS_R in m
    pub position: [f64; 3],
    /// q_RS, stored w-first as in EuRoC CSV.
    pub orientation_wxyz: [f64; 4],
    /// v_RS_R [m/s]
    pub velocity: Option<[f64; 3]>,
    /// b_w_RS_S [rad/s]
    pub gyro_bias: Option<[f64; 3]>,
    /// b_a_RS_S [m/s^2]
    pub accel_bias: Option<[f64; 3]>,
}

impl GroundTruthSample {
    /// The orientation as a rotation from the IMU frame to the world frame.
    pub fn attitude(&self) -> UnitQuaternion<f64> {
        let [w, x, y, z] = self.orientation_wxyz;
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))
    }
}

/// A pose from a motion-capture system (EuRoC `vicon0`, V* sequences).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    pub t_ns: i64,
    pub position: [f64; 3],
    pub orientation_wxyz: [f64; 4],
}

/// A position from a laser tracker (EuRoC `leica0`, MH* sequences).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionSample {
    pub t_ns: i64,
    pub position: [f64; 3],
}

/// One camera frame; its bytes are read lazily from the source so a
/// recording never holds all frames at once.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRef {
    pub t_ns: i64,
    pub location: FrameLocation,
}

/// Where a frame's bytes are in its recording.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameLocation {
    /// A PNG file of an ASL recording, named as in `camN/data.csv`, e.g.
    /// `1403715273262142976.png`.
    File(String),
    /// The pixels of a mono8 `sensor_msgs/Image` in a ROS 1 bag.
    Bag(BagPixels),
}

/// Where one mono8 image's pixels lie in a ROS 1 bag: `height` rows of
/// `step` bytes from `offset`, of which the first `width` are pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BagPixels {
    pub offset: u64,
    pub width: u32,
    pub height: u32,
    pub step: u32,
}

/// The index of one camera stream.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraStream {
    /// `cam0` or `cam1`.
    pub name: String,
    pub frames: Vec<FrameRef>,
}

/// One `sensor.yaml` or `body.yaml`, kept verbatim plus the parsed extrinsics.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorConfig {
    /// Folder name (`imu0`, `cam0`, ...) or `body` for `mav0/body.yaml`.
    pub name: String,
    /// The file text exactly as it was read.
    pub yaml_text: String,
    /// Flat key/value view of the top-level scalars and lists, for MCAP metadata.
    pub fields: Vec<(String, String)>,
    /// T_BS, sensor to body, row-major 4x4, when the file has one.
    pub t_bs: Option<[f64; 16]>,
}

/// A camera's pinhole model from its `sensor.yaml` (`camera_model: pinhole`).
#[derive(Debug, Clone, PartialEq)]
pub struct PinholeCamera {
    /// `cam0` or `cam1`, also the camera's frame in the frame tree.
    pub camera: String,
    /// Image size in pixels (`resolution: [width, height]`).
    pub width: u32,
    pub height: u32,
    /// fu, fv in px (`intrinsics[0..2]`).
    pub focal_px: [f64; 2],
    /// cu, cv in px (`intrinsics[2..4]`).
    pub principal_point_px: [f64; 2],
    pub distortion: LensDistortion,
}

/// The lens models EuRoC's (Kalibr's) `distortion_model` names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LensDistortion {
    /// `radial-tangential`: k1, k2, p1, p2 (OpenCV's plumb bob with k3 = 0).
    RadialTangential([f64; 4]),
    /// `equidistant`: k1..k4 (OpenCV's fisheye model).
    Equidistant([f64; 4]),
}

/// The IMU's noise model: Kalibr's continuous-time white-noise densities
/// and bias random walks (`imu0/sensor.yaml`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImuNoiseModel {
    /// `gyroscope_noise_density` [rad/s/√Hz].
    pub gyro_noise_density: f64,
    /// `accelerometer_noise_density` [m/s²/√Hz].
    pub accel_noise_density: f64,
    /// `gyroscope_random_walk` [rad/s²/√Hz].
    pub gyro_random_walk: f64,
    /// `accelerometer_random_walk` [m/s³/√Hz].
    pub accel_random_walk: f64,
}

/// The `sensor.yaml` fields of the noise model, in `--imu-noise`'s order.
pub const IMU_NOISE_FIELDS: [&str; 4] = [
    "gyroscope_noise_density",
    "accelerometer_noise_density",
    "gyroscope_random_walk",
    "accelerometer_random_walk",
];

impl ImuNoiseModel {
    /// The noise model in an IMU's `sensor.yaml` fields, as ingest flattens
    /// them and convert stores them (the `sensor/imu0` metadata record): the
    /// one reader of both. `None` when none of [`IMU_NOISE_FIELDS`] is there;
    /// an error naming `origin` and the field when only some are, or one is
    /// not a number above zero.
    pub fn from_sensor_fields<'a>(
        field: impl Fn(&str) -> Option<&'a str>,
        origin: &str,
    ) -> Result<Option<Self>> {
        if IMU_NOISE_FIELDS.iter().all(|name| field(name).is_none()) {
            return Ok(None);
        }
        let mut values = [0.0; 4];
        for (value, name) in values.iter_mut().zip(IMU_NOISE_FIELDS) {
            *value = positive_sensor_field(field(name), name, origin)?;
        }
        Ok(Some(ImuNoiseModel::in_field_order(values)))
    }

    /// The model of four values in [`IMU_NOISE_FIELDS`]' order (that of
    /// `sensor.yaml` and `--imu-noise`).
    pub fn in_field_order([gyro, accel, gyro_walk, accel_walk]: [f64; 4]) -> Self {
        ImuNoiseModel {
            gyro_noise_density: gyro,
            accel_noise_density: accel,
            gyro_random_walk: gyro_walk,
            accel_random_walk: accel_walk,
        }
    }

    /// Refuses a density that is not a finite number above zero.
    pub fn checked(self) -> Result<Self> {
        for (name, value) in [
            ("gyroscope noise density", self.gyro_noise_density),
            ("accelerometer noise density", self.accel_noise_density),
            ("gyroscope random walk", self.gyro_random_walk),
            ("accelerometer random walk", self.accel_random_walk),
        ] {
            ensure!(
                value.is_finite() && value > 0.0,
                "the IMU's {name} must be a number above 0, got {value}"
            );
        }
        Ok(self)
    }
}

/// A sensor file's field `name` as a number above zero; `origin` names the
/// file (or metadata record) in errors.
pub fn positive_sensor_field(text: Option<&str>, name: &str, origin: &str) -> Result<f64> {
    let text = text.with_context(|| format!("{origin}: field `{name}` is missing"))?;
    match text.trim().parse::<f64>() {
        Ok(number) if number.is_finite() && number > 0.0 => Ok(number),
        _ => bail!("{origin}: field `{name}` is `{}`, not a positive number", text.escape_debug()),
    }
}

/// The IMU's noise model with the sample rate (`sensor.yaml`'s `rate_hz`)
/// that turns its densities into per-sample variances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampledImuNoise {
    pub noise: ImuNoiseModel,
    pub rate_hz: f64,
}

impl SampledImuNoise {
    /// Variance of one gyroscope sample [(rad/s)²]: σ_d² with Kalibr's
    /// discrete-time σ_d = σ_c / √dt.
    pub fn gyro_variance(&self) -> f64 {
        self.discrete_variance(self.noise.gyro_noise_density)
    }

    /// Variance of one accelerometer sample [(m/s²)²], as above.
    pub fn accel_variance(&self) -> f64 {
        self.discrete_variance(self.noise.accel_noise_density)
    }

    fn discrete_variance(&self, density: f64) -> f64 {
        let dt = 1.0 / self.rate_hz;
        let sigma_d = density / dt.sqrt();
        sigma_d * sigma_d
    }
}

/// A recording a model learned from, known by its content: the same IMU
/// data under any file name or path is the same recording.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RecordingId {
    /// The recording's sequence name (`V1_01_easy`).
    pub name: String,
    /// FNV-1a (64 bit, hex) of every IMU sample's stamp and readings in
    /// order: cheap, dependency-free, and enough to tell recordings apart
    /// (it is no defence against a forged file).
    pub imu_hash: String,
    /// The first and last IMU stamps \[ns\].
    pub start_ns: i64,
    pub end_ns: i64,
}

impl RecordingId {
    pub fn of(name: &str, imu: &[ImuSample]) -> RecordingId {
        const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
        const PRIME: u64 = 0x0000_0100_0000_01b3;
        let mut hash = OFFSET;
        for sample in imu {
            let words = std::iter::once(sample.t_ns as u64)
                .chain(sample.gyro.iter().chain(&sample.accel).map(|v| v.to_bits()));
            for byte in words.flat_map(u64::to_le_bytes) {
                hash = (hash ^ u64::from(byte)).wrapping_mul(PRIME);
            }
        }
        RecordingId {
            name: name.to_string(),
            imu_hash: format!("{hash:016x}"),
            start_ns: imu.first().map_or(0, |s| s.t_ns),
            end_ns: imu.last().map_or(0, |s| s.t_ns),
        }
    }

    /// Whether `other` is this recording or a part of it: the same IMU
    /// content, or the same sequence over overlapping times.
    pub fn overlaps(&self, other: &RecordingId) -> bool {
        self.imu_hash == other.imu_hash
            || (self.name == other.name && self.start_ns <= other.end_ns && other.start_ns <= self.end_ns)
    }

    /// Its duration \[s\].
    pub fn seconds(&self) -> f64 {
        (self.end_ns - self.start_ns) as f64 * 1e-9
    }
}
