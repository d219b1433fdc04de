//! Drives the [`ErrorStateEkf`] over a recording's aligned samples: the start
//! (the first true state, or a still start without any truth), the gyro and
//! accelerometer biases of a still period, propagation at every IMU sample
//! and a velocity update every [`UPDATE_PERIOD_S`].
//!
//! The velocity source is a callback, so this stage knows nothing of models:
//! it hands the callback the filter's attitude history and gets back the
//! body-frame velocity at that sample (see `pipeline::evaluate`).

use super::ekf::{
    Covariance, ErrorStateEkf, ImuNoiseModel, NominalState, ACCEL_BIAS, ATTITUDE, GYRO_BIAS, POSITION,
    VELOCITY,
};
use crate::dataset::{AlignedSeries, ImuOnly, ImuSeries};
use crate::recording::GRAVITY_M_S2;
use crate::train::gyro::GyroCalibration;
use anyhow::{bail, ensure, Context, Result};
use nalgebra::{UnitQuaternion, Vector3};

/// Seconds between two velocity updates: 20 Hz, about AirIO's rate (one
/// every 9 IMU samples). The network's outputs at neighbouring samples see
/// almost the same window, so their errors are far from independent, and
/// fusing each of them would count one error many times.
pub const UPDATE_PERIOD_S: f64 = 0.05;
/// [`UPDATE_PERIOD_S`] in samples at `rate_hz` (at least one).
pub fn update_every(rate_hz: u32) -> usize {
    ((UPDATE_PERIOD_S * f64::from(rate_hz)).round() as usize).max(1)
}

/// Length of the blocks whose means a still period is judged by \[s\].
const STILL_BLOCK_S: f64 = 0.1;
/// Largest spread (standard deviation over blocks, worst axis) of the gyro's
/// and the accelerometer's block means in a still period. Rotors shake the
/// IMU even on the ground (per-sample spreads of 0.1-1 m/s² on EuRoC), but
/// their block means stay put: 0.0005-0.005 rad/s and 0.007-0.05 m/s² over
/// the still starts of the bundled flights, 0.07-0.35 rad/s where they move.
const STILL_GYRO_SPREAD: f64 = 0.01;
const STILL_ACCEL_SPREAD: f64 = 0.1;
/// The shortest still period whose mean is trusted as a bias \[s\].
const SHORTEST_STILL_S: f64 = 0.5;
/// What `--init rest` needs still at the start \[s\].
pub const REST_START_S: f64 = 1.0;

/// How the filter starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FilterInit {
    /// From the true pose and velocity at the first test sample (AirIO's start).
    Truth,
    /// From a still start: roll and pitch from the mean accelerometer, yaw 0,
    /// velocity 0; no ground truth at all (the path is placed on the truth
    /// afterwards, for the metrics only).
    Rest,
    /// From the network's own first velocity and the gravity direction of
    /// the first second (the mean specific force less the acceleration the
    /// network's velocities imply), yaw 0, with a covariance wide enough for
    /// what that leaves unknown: a start that need not be still.
    Auto,
    /// From a velocity, roll and pitch the user gives, yaw 0.
    Given,
}

impl FilterInit {
    pub const ALL: [FilterInit; 4] =
        [FilterInit::Truth, FilterInit::Rest, FilterInit::Auto, FilterInit::Given];

    pub fn name(self) -> &'static str {
        match self {
            FilterInit::Truth => "truth",
            FilterInit::Rest => "rest",
            FilterInit::Auto => "auto",
            FilterInit::Given => "given",
        }
    }
}

/// A state the filter starts from that is known from outside the IMU: the
/// truth's (`--init truth`), or the user's (`--init velocity=...`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KnownStart {
    /// IMU to world.
    pub attitude: UnitQuaternion<f64>,
    /// World velocity [m/s].
    pub velocity: Vector3<f64>,
    /// World position \[m\].
    pub position: Vector3<f64>,
}

impl KnownStart {
    /// The ground truth's state at aligned sample `first`.
    pub fn truth_at(aligned: &AlignedSeries, first: usize) -> KnownStart {
        let truth = &aligned.rows[first].truth;
        KnownStart {
            attitude: truth.attitude(),
            velocity: true_velocity(aligned, first),
            position: Vector3::from(truth.position),
        }
    }
}

crate::named::spelled_by_name!(FilterInit, "filter start");

/// A still period at the start of the recording and what it says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StillStart {
    /// Aligned samples `0..samples` are still.
    pub samples: usize,
    pub seconds: f64,
    /// The mean gyro over the period [rad/s].
    pub gyro_bias: Vector3<f64>,
    /// The mean accelerometer over the period [m/s²].
    pub mean_accel: Vector3<f64>,
}

/// How still the first blocks of a recording are: the spread of the gyro's
/// and the accelerometer's block means over `0..samples`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stillness {
    pub gyro_spread: f64,
    pub accel_spread: f64,
}

impl Stillness {
    fn is_still(&self) -> bool {
        self.gyro_spread < STILL_GYRO_SPREAD && self.accel_spread < STILL_ACCEL_SPREAD
    }
}

fn block_samples(rate_hz: u32) -> usize {
    ((STILL_BLOCK_S * f64::from(rate_hz)).round() as usize).max(1)
}

/// The mean gyro and accelerometer reading of one block.
type BlockMean = (Vector3<f64>, Vector3<f64>);

/// The spread of the block means over the first `blocks` blocks.
fn stillness<S: ImuSeries + ?Sized>(series: &S, block: usize, blocks: usize) -> Stillness {
    let means: Vec<BlockMean> = (0..blocks)
        .map(|b| {
            let sum = (b * block..(b + 1) * block)
                .map(|i| imu_of(series, i))
                .fold((Vector3::zeros(), Vector3::zeros()), |(g, a), (gyro, accel)| (g + gyro, a + accel));
            (sum.0 / block as f64, sum.1 / block as f64)
        })
        .collect();
    let spread = |pick: fn(&BlockMean) -> Vector3<f64>| {
        let mean = means.iter().map(pick).sum::<Vector3<f64>>() / means.len() as f64;
        let var =
            means.iter().map(|m| (pick(m) - mean).map(|v| v * v)).sum::<Vector3<f64>>() / means.len() as f64;
        var.max().sqrt()
    };
    Stillness { gyro_spread: spread(|m| m.0), accel_spread: spread(|m| m.1) }
}

/// The longest still period starting at aligned sample 0 and ending by
/// `limit` (the filter's first sample, so that nothing after the start is
/// used), if it lasts at least half a second.
pub fn still_start<S: ImuSeries + ?Sized>(series: &S, rate_hz: u32, limit: usize) -> Option<StillStart> {
    let block = block_samples(rate_hz);
    let most = limit.min(series.sample_count()) / block;
    let mut blocks = 0;
    while blocks < most && stillness(series, block, blocks + 1).is_still() {
        blocks += 1;
    }
    let samples = blocks * block;
    let seconds = samples as f64 / f64::from(rate_hz);
    if seconds + 1e-9 < SHORTEST_STILL_S {
        return None;
    }
    let (gyro, accel) = (0..samples)
        .map(|i| imu_of(series, i))
        .fold((Vector3::zeros(), Vector3::zeros()), |(g, a), (gi, ai)| (g + gi, a + ai));
    Some(StillStart {
        samples,
        seconds,
        gyro_bias: gyro / samples as f64,
        mean_accel: accel / samples as f64,
    })
}

/// The mean gyro over the still starts of `recordings` (those that start
/// still): a prior for the gyro bias of the same IMU on a recording that
/// does not start still. EuRoC's one ADIS16448 reads (-0.002, 0.019-0.024,
/// 0.077-0.084) rad/s at rest in every flight here, and its z component is
/// unobservable from a body velocity: without a start value, it becomes
/// yaw drift.
pub fn gyro_bias_prior(recordings: &[&AlignedSeries], rate_hz: u32) -> Option<[f64; 3]> {
    let biases: Vec<Vector3<f64>> =
        recordings.iter().filter_map(|a| still_start(*a, rate_hz, a.len())).map(|s| s.gyro_bias).collect();
    (!biases.is_empty()).then(|| (biases.iter().sum::<Vector3<f64>>() / biases.len() as f64).into())
}

/// Where the filter's gyro bias started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GyroBiasStart {
    /// The mean gyro over the recording's own still start.
    StillStart,
    /// The model's prior from its training flights' still starts.
    TrainingFlights,
    /// Unknown: zero, with a wide uncertainty.
    Unknown,
}

impl GyroBiasStart {
    pub const ALL: [GyroBiasStart; 3] =
        [GyroBiasStart::StillStart, GyroBiasStart::TrainingFlights, GyroBiasStart::Unknown];

    pub fn name(self) -> &'static str {
        match self {
            GyroBiasStart::StillStart => "still_start",
            GyroBiasStart::TrainingFlights => "training_flights",
            GyroBiasStart::Unknown => "unknown",
        }
    }
}

crate::named::spelled_by_name!(GyroBiasStart, "gyro bias start");

/// What a velocity update's measurement variance is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VelocityNoise {
    /// The model's mean squared velocity error on its validation windows,
    /// one constant per axis.
    Validation,
    /// The model's variance head: the calibrated σ² of each prediction.
    Head,
}

impl VelocityNoise {
    pub const ALL: [VelocityNoise; 2] = [VelocityNoise::Validation, VelocityNoise::Head];

    pub fn name(self) -> &'static str {
        match self {
            VelocityNoise::Validation => "validation",
            VelocityNoise::Head => "head",
        }
    }
}

crate::named::spelled_by_name!(VelocityNoise, "velocity noise");

/// Which gyro rate the filter integrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GyroInput {
    /// The gyro as recorded.
    Raw,
    /// The model's learned calibration of it (see [`crate::train::gyro`]).
    Calibrated,
}

impl GyroInput {
    pub const ALL: [GyroInput; 2] = [GyroInput::Raw, GyroInput::Calibrated];

    pub fn name(self) -> &'static str {
        match self {
            GyroInput::Raw => "raw",
            GyroInput::Calibrated => "calibrated",
        }
    }
}

crate::named::spelled_by_name!(GyroInput, "gyro input");

/// Which body axes of the gyro bias the velocity updates leave alone. A
/// body velocity tells little about the gyro bias, about z least (its error
/// only turns the path), and the network's correlated errors pull an
/// updated bias away from the still start's; a held axis keeps the start's
/// value and its uncertainty (see `ErrorStateEkf::holding_gyro_bias`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeldGyroBias {
    /// Updates correct every axis (the standard filter).
    Nothing,
    /// Updates leave z alone.
    Z,
    /// Updates leave all three alone.
    Xyz,
}

impl HeldGyroBias {
    pub const ALL: [HeldGyroBias; 3] = [HeldGyroBias::Nothing, HeldGyroBias::Z, HeldGyroBias::Xyz];

    pub fn name(self) -> &'static str {
        match self {
            HeldGyroBias::Nothing => "none",
            HeldGyroBias::Z => "z",
            HeldGyroBias::Xyz => "xyz",
        }
    }

    fn axes(self) -> [bool; 3] {
        match self {
            HeldGyroBias::Nothing => [false; 3],
            HeldGyroBias::Z => [false, false, true],
            HeldGyroBias::Xyz => [true; 3],
        }
    }
}

crate::named::spelled_by_name!(HeldGyroBias, "held gyro bias");

/// `--hold-gyro-bias` where it is not given, chosen on folds of the
/// training flights (docs/FILTER.md).
pub const DEFAULT_HELD_GYRO_BIAS: HeldGyroBias = HeldGyroBias::Xyz;

/// What the filter ran with, for the summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionSettings {
    pub init: FilterInit,
    pub noise: ImuNoiseModel,
    /// The gyro bias to start from where the recording does not start
    /// still (see [`gyro_bias_prior`]), on the rate the filter integrates.
    pub gyro_bias_prior: Option<[f64; 3]>,
    /// The calibration applied to the raw gyro before the filter sees it;
    /// `None`: the raw gyro.
    pub gyro_calibration: Option<GyroCalibration>,
    pub hold_gyro_bias: HeldGyroBias,
}

impl FusionSettings {
    pub fn gyro_input(&self) -> GyroInput {
        match self.gyro_calibration {
            Some(_) => GyroInput::Calibrated,
            None => GyroInput::Raw,
        }
    }
}

/// `series` with its gyro corrected by `calibration`.
fn calibrated<S: ImuSeries + ?Sized>(series: &S, calibration: &GyroCalibration) -> ImuOnly {
    let samples = (0..series.sample_count())
        .map(|i| {
            let raw = series.imu(i);
            crate::recording::ImuSample { gyro: calibration.apply(&raw.gyro), ..*raw }
        })
        .collect();
    ImuOnly { samples }
}

/// The filter's output over aligned samples `first..`.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedRun {
    pub first: usize,
    /// The state at each aligned sample from `first` on.
    pub states: Vec<NominalState>,
    /// The position's 1σ per world axis at each of those samples \[m\].
    pub position_sigma: Vec<[f64; 3]>,
    /// The aligned samples where a velocity update was made.
    pub updates: Vec<usize>,
    /// The mean normalised innovation squared of the updates (3 for a
    /// consistent filter); `None` without updates.
    pub mean_nis: Option<f64>,
    /// The mean measurement variance of the updates per body axis
    /// [(m/s)²]; `None` without updates.
    pub mean_velocity_variance: Option<[f64; 3]>,
    pub still: Option<StillStart>,
    /// Whether the accelerometer bias started at the still period's mean.
    pub accel_bias_from_still: bool,
    pub gyro_bias_start: GyroBiasStart,
    /// What `--init auto` measured to start from.
    pub start_measured: Option<StartMeasurement>,
}

impl FusedRun {
    /// The state at aligned sample `i` (at least `first`).
    pub fn at(&self, i: usize) -> &NominalState {
        &self.states[i - self.first]
    }
}

/// The filter's attitude history, as the velocity callback reads it.
pub struct AttitudeHistory<'a> {
    first: usize,
    states: &'a [NominalState],
}

impl AttitudeHistory<'_> {
    /// IMU to world at aligned sample `i`; samples before the start read the
    /// starting attitude (the filter knows nothing earlier).
    pub fn at(&self, i: usize) -> UnitQuaternion<f64> {
        // `states` holds at least the start, and the callback is asked only
        // for samples up to the current one.
        self.states[i.saturating_sub(self.first).min(self.states.len() - 1)].attitude
    }
}

/// One velocity update's measurement: the body velocity and the variance it is trusted with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityMeasurement {
    /// Body velocity \[m/s\].
    pub velocity: [f64; 3],
    /// Variance per body axis [(m/s)²]: a constant, or a variance head's for this prediction.
    pub variance: [f64; 3],
}

/// The velocity measurement at an aligned sample, given the filter's attitudes so far.
pub type VelocitySource<'a> = dyn FnMut(usize, &AttitudeHistory) -> Result<VelocityMeasurement> + 'a;

fn imu_of<S: ImuSeries + ?Sized>(series: &S, i: usize) -> (Vector3<f64>, Vector3<f64>) {
    let imu = series.imu(i);
    (Vector3::from(imu.gyro), Vector3::from(imu.accel))
}

/// The true world velocity at aligned sample `i`: the ground truth's own
/// where it has one, else the central difference of its positions.
fn true_velocity(aligned: &AlignedSeries, i: usize) -> Vector3<f64> {
    if let Some(v) = aligned.rows[i].truth.velocity {
        return Vector3::from(v);
    }
    let (before, after) = (i.saturating_sub(1), (i + 1).min(aligned.len() - 1));
    let dt = (aligned.rows[after].imu.t_ns - aligned.rows[before].imu.t_ns) as f64 * 1e-9;
    let dp = Vector3::from(aligned.rows[after].truth.position)
        - Vector3::from(aligned.rows[before].truth.position);
    if dt > 0.0 {
        dp / dt
    } else {
        Vector3::zeros()
    }
}

/// The attitude whose "up" is along the mean specific force at rest, yaw 0.
fn level_attitude(mean_accel: &Vector3<f64>) -> Result<UnitQuaternion<f64>> {
    let up = mean_accel.try_normalize(1e-6).context("the accelerometer reads nothing at rest")?;
    // The rotation taking the IMU's up to the world's +z, then without yaw.
    let tilt = UnitQuaternion::rotation_between(&up, &Vector3::z()).unwrap_or_else(UnitQuaternion::identity);
    let (roll, pitch, _) = tilt.euler_angles();
    Ok(UnitQuaternion::from_euler_angles(roll, pitch, 0.0))
}

fn diagonal(blocks: [(usize, [f64; 3]); 5]) -> Covariance {
    let mut p = Covariance::zeros();
    for (at, sigma) in blocks {
        for (i, s) in sigma.iter().enumerate() {
            p[(at + i, at + i)] = s * s;
        }
    }
    p
}

/// The samples `--init rest` needs still: its first second, and at least up
/// to the filter's start (where velocity 0 is assumed).
/// Rounded up to whole blocks, which is how still periods are measured.
fn rest_samples(first: usize, rate_hz: u32) -> usize {
    let block = block_samples(rate_hz);
    ((REST_START_S * f64::from(rate_hz)).round() as usize).max(first).div_ceil(block) * block
}

/// Where the filter starts.
#[derive(Debug, Clone)]
struct Start {
    state: NominalState,
    covariance: Covariance,
    accel_bias_from_still: bool,
    gyro_bias: GyroBiasStart,
    measured: Option<StartMeasurement>,
}

/// What `--init auto` measured to start from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StartMeasurement {
    /// Roll and pitch of the starting attitude \[deg\].
    pub roll_deg: f64,
    pub pitch_deg: f64,
    /// The network's first speed [m/s].
    pub speed_mps: f64,
    /// The acceleration its velocities imply over the gravity window, which
    /// the mean specific force is corrected by [m/s²].
    pub implied_accel_mps2: f64,
    /// Seconds of IMU the gravity direction was measured over.
    pub window_s: f64,
}

/// The gyro bias to start from, its 1σ and where it came from: the still
/// start's mean, else the training flights' prior, else zero.
fn gyro_bias_start(still: Option<StillStart>, prior: Option<[f64; 3]>) -> (Vector3<f64>, f64, GyroBiasStart) {
    // The spread of the still-start means between EuRoC's flights is about
    // 0.003 rad/s, within one still period 0.001.
    match (still, prior) {
        (Some(s), _) => (s.gyro_bias, 0.002, GyroBiasStart::StillStart),
        (None, Some(prior)) => (Vector3::from(prior), 0.005, GyroBiasStart::TrainingFlights),
        (None, None) => (Vector3::zeros(), 0.05, GyroBiasStart::Unknown),
    }
}

/// Samples `first..=last` of `series` gyro-integrated from `first` (less
/// `gyro_bias`): the rotation from the body at each sample to the body at
/// `first`.
fn relative_rotations<S: ImuSeries + ?Sized>(
    series: &S,
    first: usize,
    last: usize,
    gyro_bias: &Vector3<f64>,
) -> Vec<UnitQuaternion<f64>> {
    let mut rotations = vec![UnitQuaternion::identity()];
    for i in first + 1..=last {
        let dt = (series.imu(i).t_ns - series.imu(i - 1).t_ns) as f64 * 1e-9;
        let rate = (imu_of(series, i - 1).0 + imu_of(series, i).0) * 0.5 - gyro_bias;
        let previous = *rotations.last().expect("starts with the identity");
        rotations.push(previous * UnitQuaternion::from_scaled_axis(rate * dt));
    }
    rotations
}

/// `--init auto`: the attitude whose "up" is the mean specific force of the
/// first second less the acceleration the network's velocities imply over
/// it, yaw 0; the velocity the network gives at its first sample. The
/// network reads the attitude it is given, so the estimate is made twice.
fn auto_start<S: ImuSeries + ?Sized>(
    series: &S,
    first: usize,
    first_update: usize,
    rate_hz: u32,
    gyro_bias: &Vector3<f64>,
    source: &mut VelocitySource,
) -> Result<(UnitQuaternion<f64>, Vector3<f64>, StartMeasurement)> {
    let second = ((REST_START_S * f64::from(rate_hz)).round() as usize).max(2);
    let last = (first_update + second).min(series.sample_count() - 1);
    ensure!(
        last > first_update,
        "--init auto needs {REST_START_S} s of IMU after the network's first velocity; the recording ends first"
    );
    let rotations = relative_rotations(series, first, last, gyro_bias);
    let in_start_frame = |i: usize, v: Vector3<f64>| rotations[i - first] * v;
    let samples = (last - first_update + 1) as f64;
    let specific_force =
        (first_update..=last).map(|i| in_start_frame(i, imu_of(series, i).1)).sum::<Vector3<f64>>() / samples;
    let seconds = (series.imu(last).t_ns - series.imu(first_update).t_ns) as f64 * 1e-9;
    let mut attitude = level_attitude(&specific_force)?;
    let (mut velocity, mut accel) = (Vector3::zeros(), Vector3::zeros());
    for _ in 0..2 {
        let states: Vec<NominalState> = rotations
            .iter()
            .map(|r| NominalState {
                attitude: attitude * r,
                velocity: Vector3::zeros(),
                position: Vector3::zeros(),
                gyro_bias: *gyro_bias,
                accel_bias: Vector3::zeros(),
            })
            .collect();
        let history = AttitudeHistory { first, states: &states };
        let at_first = in_start_frame(first_update, Vector3::from(source(first_update, &history)?.velocity));
        let at_last = in_start_frame(last, Vector3::from(source(last, &history)?.velocity));
        accel = (at_last - at_first) / seconds;
        velocity = attitude * at_first;
        attitude = level_attitude(&(specific_force - accel))?;
    }
    let (roll, pitch, _) = attitude.euler_angles();
    let measured = StartMeasurement {
        roll_deg: roll.to_degrees(),
        pitch_deg: pitch.to_degrees(),
        speed_mps: velocity.norm(),
        implied_accel_mps2: accel.norm(),
        window_s: seconds,
    };
    Ok((attitude, velocity, measured))
}

/// The starting state and covariance at sample `first`: from `known` (the
/// truth's or the user's state), a still start, or the network's velocity.
#[allow(clippy::too_many_arguments)]
fn start<S: ImuSeries + ?Sized>(
    series: &S,
    first: usize,
    first_update: usize,
    rate_hz: u32,
    settings: &FusionSettings,
    still: Option<StillStart>,
    known: Option<KnownStart>,
    velocity: Option<&mut VelocitySource>,
) -> Result<Start> {
    let init = settings.init;
    let gyro = gyro_bias_start(still, settings.gyro_bias_prior);
    match init {
        FilterInit::Truth | FilterInit::Given => {
            let known = known.with_context(|| format!("--init {init} needs the state to start from"))?;
            Ok(known_start(init, known, first, still, gyro))
        }
        FilterInit::Rest => rest_start(series, first, rate_hz, still),
        FilterInit::Auto => {
            let source =
                velocity.context("--init auto starts from a network's velocity: it needs a model")?;
            network_start(series, first, first_update, rate_hz, gyro, source)
        }
    }
}

/// `--init truth` or `given`: the `known` state, with the gyro bias `gyro`
/// (value, 1σ, source) and the accelerometer's bias from a still period that
/// lasts up to the start, where there is one.
fn known_start(
    init: FilterInit,
    known: KnownStart,
    first: usize,
    still: Option<StillStart>,
    (gyro_bias, gyro_sigma, gyro_source): (Vector3<f64>, f64, GyroBiasStart),
) -> Start {
    let attitude = known.attitude;
    // The accelerometer bias is observable at rest only where the attitude
    // at rest is known: when the still period lasts up to the start.
    let gravity_in = attitude.inverse() * Vector3::new(0.0, 0.0, GRAVITY_M_S2);
    let accel_bias = still.filter(|s| s.samples >= first).map(|s| s.mean_accel - gravity_in);
    let state = NominalState {
        attitude,
        velocity: known.velocity,
        position: known.position,
        gyro_bias,
        accel_bias: accel_bias.unwrap_or_else(Vector3::zeros),
    };
    let accel_sigma = if accel_bias.is_some() { 0.02 } else { 0.2 };
    // The truth is known to its own accuracy; a given start to a few
    // degrees and a tenth of a metre per second, its yaw 0 exact.
    let (attitude_sigma, velocity_sigma) = match init {
        FilterInit::Truth => ([0.01; 3], 0.05),
        _ => ([0.03, 0.03, 1e-3], 0.1),
    };
    let covariance = diagonal([
        (ATTITUDE, attitude_sigma),
        (VELOCITY, [velocity_sigma; 3]),
        (POSITION, [0.01; 3]),
        (GYRO_BIAS, [gyro_sigma; 3]),
        (ACCEL_BIAS, [accel_sigma; 3]),
    ]);
    Start {
        state,
        covariance,
        accel_bias_from_still: accel_bias.is_some(),
        gyro_bias: gyro_source,
        measured: None,
    }
}

/// `--init rest`: level and still, from a recording whose first second is
/// still, or an error saying how much it moves.
fn rest_start<S: ImuSeries + ?Sized>(
    series: &S,
    first: usize,
    rate_hz: u32,
    still: Option<StillStart>,
) -> Result<Start> {
    let needed = rest_samples(first, rate_hz);
    let Some(still) = still.filter(|s| s.samples >= needed) else {
        let block = block_samples(rate_hz);
        let blocks = (needed.div_ceil(block)).min(series.sample_count() / block).max(1);
        let measured = stillness(series, block, blocks);
        bail!(
            "--init rest needs the recording to start still for {:.2} s, but it moves: the spread of \
             its {STILL_BLOCK_S} s gyro means is {:.4} rad/s (still: below {STILL_GYRO_SPREAD}) and of \
             its accelerometer means {:.3} m/s² (still: below {STILL_ACCEL_SPREAD}); use --init auto",
            needed as f64 / f64::from(rate_hz),
            measured.gyro_spread,
            measured.accel_spread
        );
    };
    let state = NominalState {
        attitude: level_attitude(&still.mean_accel)?,
        velocity: Vector3::zeros(),
        position: Vector3::zeros(),
        gyro_bias: still.gyro_bias,
        accel_bias: Vector3::zeros(),
    };
    // Yaw 0 defines the filter's world frame, so it is known exactly; roll
    // and pitch from the accelerometer carry its bias.
    let covariance = diagonal([
        (ATTITUDE, [0.02, 0.02, 1e-3]),
        (VELOCITY, [0.01; 3]),
        (POSITION, [1e-3; 3]),
        (GYRO_BIAS, [0.002; 3]),
        (ACCEL_BIAS, [0.2; 3]),
    ]);
    Ok(Start {
        state,
        covariance,
        accel_bias_from_still: false,
        gyro_bias: GyroBiasStart::StillStart,
        measured: None,
    })
}

/// `--init auto`: the network's first velocity and the first second's
/// gravity (see [`auto_start`]), with the gyro bias `gyro`.
fn network_start<S: ImuSeries + ?Sized>(
    series: &S,
    first: usize,
    first_update: usize,
    rate_hz: u32,
    (gyro_bias, gyro_sigma, gyro_source): (Vector3<f64>, f64, GyroBiasStart),
    source: &mut VelocitySource,
) -> Result<Start> {
    let (attitude, velocity, measured) =
        auto_start(series, first, first_update, rate_hz, &gyro_bias, source)?;
    let state = NominalState {
        attitude,
        velocity,
        position: Vector3::zeros(),
        gyro_bias,
        accel_bias: Vector3::zeros(),
    };
    // Roll and pitch to about 3 degrees (the network's acceleration error
    // over a second, and the accelerometer's bias), yaw 0 by definition;
    // the network's velocity to its own error.
    let covariance = diagonal([
        (ATTITUDE, [0.05, 0.05, 1e-3]),
        (VELOCITY, [0.3; 3]),
        (POSITION, [1e-3; 3]),
        (GYRO_BIAS, [gyro_sigma; 3]),
        (ACCEL_BIAS, [0.2; 3]),
    ]);
    Ok(Start {
        state,
        covariance,
        accel_bias_from_still: false,
        gyro_bias: gyro_source,
        measured: Some(measured),
    })
}

/// Where a run of the filter from sample `first` of `series` starts: from
/// `known` (the truth's or the user's state, for `--init truth` and
/// `--init given`) or as `settings` say, and the still start it found.
pub fn start_of<S: ImuSeries + ?Sized>(
    series: &S,
    rate_hz: u32,
    first: usize,
    first_update: usize,
    settings: &FusionSettings,
    known: Option<KnownStart>,
    velocity: Option<&mut VelocitySource>,
) -> Result<RunStart> {
    if let Some(calibration) = &settings.gyro_calibration {
        let series = calibrated(series, calibration);
        let raw_rate = FusionSettings { gyro_calibration: None, ..*settings };
        return start_of(&series, rate_hz, first, first_update, &raw_rate, known, velocity);
    }
    ensure!(first + 1 < series.sample_count(), "the filter needs at least two samples after its start");
    // Nothing after the start goes into the biases, except for a rest start,
    // which is told the first second is still.
    let limit = match settings.init {
        FilterInit::Rest => rest_samples(first, rate_hz),
        FilterInit::Truth | FilterInit::Auto | FilterInit::Given => first.max(1),
    };
    let still = still_start(series, rate_hz, limit);
    let start = start(series, first, first_update, rate_hz, settings, still, known, velocity)?;
    Ok(RunStart { start, still })
}

/// A filter's start, found once so that runs with and without velocity
/// updates (a model's filter and the IMU alone) start alike.
#[derive(Debug, Clone)]
pub struct RunStart {
    start: Start,
    still: Option<StillStart>,
}

impl RunStart {
    /// What `--init auto` measured, if it started the run.
    pub fn measured(&self) -> Option<StartMeasurement> {
        self.start.measured
    }
}

/// Runs the filter from `start` (see [`start_of`]) to the last sample of
/// `series`. With a `velocity` source it is updated every
/// [`UPDATE_PERIOD_S`] from sample `first_update` on; without one it
/// integrates the IMU alone.
pub fn run_from<S: ImuSeries + ?Sized>(
    series: &S,
    rate_hz: u32,
    first: usize,
    first_update: usize,
    settings: &FusionSettings,
    start: RunStart,
    mut velocity: Option<&mut VelocitySource>,
) -> Result<FusedRun> {
    if let Some(calibration) = &settings.gyro_calibration {
        let series = calibrated(series, calibration);
        let raw_rate = FusionSettings { gyro_calibration: None, ..*settings };
        return run_from(&series, rate_hz, first, first_update, &raw_rate, start, velocity);
    }
    let RunStart { start, still } = start;
    let mut filter = ErrorStateEkf::new(start.state, start.covariance, settings.noise.checked()?)
        .holding_gyro_bias(settings.hold_gyro_bias.axes());
    let every = update_every(rate_hz);
    let mut states = vec![filter.state];
    let mut position_sigma = vec![filter.position_sigma()];
    let mut updates = Vec::new();
    let mut nis_sum = 0.0;
    let mut variance_sum = Vector3::zeros();
    for i in first + 1..series.sample_count() {
        let dt = (series.imu(i).t_ns - series.imu(i - 1).t_ns) as f64 * 1e-9;
        ensure!(
            dt > 0.0,
            "IMU timestamps must increase: samples {} and {i} are at {} ns",
            i - 1,
            series.imu(i).t_ns
        );
        let (g0, a0) = imu_of(series, i - 1);
        let (g1, a1) = imu_of(series, i);
        filter.propagate(&((g0 + g1) * 0.5), &((a0 + a1) * 0.5), dt);
        states.push(filter.state);
        if let Some(source) = velocity.as_mut() {
            if i >= first_update && (i - first).is_multiple_of(every) {
                let history = AttitudeHistory { first, states: &states };
                let measured = source(i, &history)?;
                let variance = Vector3::from(measured.variance);
                ensure!(
                    variance.iter().all(|v| v.is_finite() && *v > 0.0),
                    "the velocity measurement at aligned sample {i} has variance {:?}: it must be finite and \
                     positive",
                    measured.variance
                );
                let innovation = filter
                    .update_body_velocity(&Vector3::from(measured.velocity), &variance)
                    .with_context(|| format!("the velocity update at aligned sample {i}"))?;
                nis_sum += innovation.normalized_squared;
                variance_sum += variance;
                updates.push(i);
                // The sample's state is the updated one.
                *states.last_mut().expect("pushed above") = filter.state;
            }
        }
        position_sigma.push(filter.position_sigma());
    }
    let mean_nis = (!updates.is_empty()).then(|| nis_sum / updates.len() as f64);
    let mean_velocity_variance = (!updates.is_empty()).then(|| (variance_sum / updates.len() as f64).into());
    Ok(FusedRun {
        first,
        states,
        position_sigma,
        updates,
        mean_nis,
        mean_velocity_variance,
        still,
        accel_bias_from_still: start.accel_bias_from_still,
        gyro_bias_start: start.gyro_bias,
        start_measured: start.measured,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::AlignedSample;
    use crate::recording::{GroundTruthSample, ImuSample};

    /// `n` samples at 200 Hz of a level IMU at rest, then moving (a rocking
    /// gyro) after `still` samples; biases added to the readings.
    fn resting(n: usize, still: usize, gyro_bias: [f64; 3]) -> AlignedSeries {
        let rows = (0..n)
            .map(|i| {
                let t = i as f64 / 200.0;
                let rock = if i < still { 0.0 } else { 0.5 * (6.0 * t).sin() };
                // Rotor shake: a fast oscillation whose block means vanish.
                let shake = 0.3 * (2.0 * std::f64::consts::PI * 50.0 * t).sin();
                AlignedSample {
                    imu: ImuSample {
                        t_ns: (i as i64) * 5_000_000,
                        gyro: [gyro_bias[0] + rock, gyro_bias[1], gyro_bias[2]],
                        accel: [shake, 0.0, GRAVITY_M_S2],
                    },
                    truth: GroundTruthSample {
                        t_ns: (i as i64) * 5_000_000,
                        position: [0.0; 3],
                        orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
                        velocity: None,
                        gyro_bias: None,
                        accel_bias: None,
                    },
                }
            })
            .collect();
        AlignedSeries { rows }
    }

    #[test]
    fn a_still_start_gives_the_gyro_bias_and_ends_where_motion_begins() {
        let bias = [-0.002, 0.02, 0.08];
        let aligned = resting(2000, 300, bias);
        let still = still_start(&aligned, 200, 1000).unwrap();
        // Blocks of 20 samples: the still ones are 0..300, and the block that
        // holds the first rocking samples may still pass.
        assert!((300..=320).contains(&still.samples), "{still:?}");
        assert!((still.gyro_bias - Vector3::from(bias)).norm() < 0.01, "{still:?}");
        // Never past the limit (the filter's start).
        assert_eq!(still_start(&aligned, 200, 200).unwrap().samples, 200);
        // Too short to trust.
        assert!(still_start(&resting(2000, 60, bias), 200, 1000).is_none());
    }

    /// A start found and run in one call.
    fn run<S: ImuSeries + ?Sized>(
        series: &S,
        rate_hz: u32,
        first: usize,
        first_update: usize,
        settings: &FusionSettings,
        known: Option<KnownStart>,
        mut velocity: Option<&mut VelocitySource>,
    ) -> Result<FusedRun> {
        let start = start_of(series, rate_hz, first, first_update, settings, known, velocity.as_deref_mut())?;
        run_from(series, rate_hz, first, first_update, settings, start, velocity)
    }

    /// EuRoC's noise, a 0.1 m/s velocity and no gyro bias prior.
    fn settings(init: FilterInit) -> FusionSettings {
        FusionSettings {
            init,
            noise: crate::fusion::ekf::tests::EUROC_NOISE,
            gyro_bias_prior: None,
            gyro_calibration: None,
            hold_gyro_bias: HeldGyroBias::Nothing,
        }
    }

    #[test]
    fn a_moving_start_takes_the_training_flights_gyro_bias_or_zero() {
        let bias = [-0.002, 0.02, 0.08];
        // Two training flights that start still with the same IMU, one that does not.
        let (a, b, moving) = (resting(1000, 500, bias), resting(1000, 400, bias), resting(1000, 0, bias));
        let prior = gyro_bias_prior(&[&a, &b, &moving], 200).unwrap();
        assert!((Vector3::from(prior) - Vector3::from(bias)).norm() < 0.01, "{prior:?}");
        assert_eq!(gyro_bias_prior(&[&moving], 200), None);
        let mut settings = FusionSettings { gyro_bias_prior: Some(prior), ..settings(FilterInit::Truth) };
        let fused =
            run(&moving, 200, 210, 211, &settings, Some(KnownStart::truth_at(&moving, 210)), None).unwrap();
        assert_eq!(fused.gyro_bias_start, GyroBiasStart::TrainingFlights);
        assert_eq!(fused.states[0].gyro_bias, Vector3::from(prior));
        settings.gyro_bias_prior = None;
        let fused =
            run(&moving, 200, 210, 211, &settings, Some(KnownStart::truth_at(&moving, 210)), None).unwrap();
        assert_eq!(
            (fused.gyro_bias_start, fused.states[0].gyro_bias),
            (GyroBiasStart::Unknown, Vector3::zeros())
        );
        // The recording's own still start wins over the prior.
        settings.gyro_bias_prior = Some([0.0; 3]);
        assert_eq!(
            run(&a, 200, 210, 211, &settings, Some(KnownStart::truth_at(&a, 210)), None)
                .unwrap()
                .gyro_bias_start,
            GyroBiasStart::StillStart
        );
    }

    #[test]
    fn a_rest_start_refuses_a_moving_recording_with_what_it_measured() {
        let settings = settings(FilterInit::Rest);
        let err =
            run(&resting(1000, 0, [0.0; 3]), 200, 210, 211, &settings, None, None).unwrap_err().to_string();
        assert!(err.contains("--init rest") && err.contains("rad/s") && err.contains("m/s²"), "{err}");
        // Still long enough: roll and pitch level, velocity zero, the gyro bias measured.
        let run = run(&resting(1000, 600, [0.01, 0.0, 0.0]), 200, 210, 211, &settings, None, None).unwrap();
        let start = run.states[0];
        assert!(start.attitude.angle() < 1e-9 && start.velocity == Vector3::zeros());
        assert!((start.gyro_bias.x - 0.01).abs() < 1e-3, "{start:?}");
    }

    #[test]
    fn the_velocity_source_is_asked_every_update_period_with_the_filters_attitude() {
        let settings = settings(FilterInit::Truth);
        let aligned = resting(1000, 1000, [0.0; 3]);
        let mut asked = Vec::new();
        let mut source = |i: usize, history: &AttitudeHistory| -> Result<VelocityMeasurement> {
            asked.push(i);
            assert!(history.at(i).angle() < 0.01);
            // A variance that changes per update, so its mean is checked.
            let variance = if asked.len() % 2 == 0 { 0.03 } else { 0.01 };
            Ok(VelocityMeasurement { velocity: [0.0; 3], variance: [variance; 3] })
        };
        let truth = Some(KnownStart::truth_at(&aligned, 100));
        let run = run(&aligned, 200, 100, 105, &settings, truth, Some(&mut source)).unwrap();
        assert_eq!(asked.first(), Some(&110));
        assert!(asked.windows(2).all(|w| w[1] - w[0] == 10));
        assert_eq!(run.updates, asked);
        assert_eq!(run.states.len(), 900);
        // At rest with zero velocity measured, the filter stays put.
        assert!(run.states.last().unwrap().position.norm() < 0.01, "{:?}", run.states.last());
        assert!(run.mean_nis.is_some());
        let mean = run.mean_velocity_variance.unwrap();
        let expected =
            if asked.len() % 2 == 0 { 0.02 } else { (0.02 * asked.len() as f64 - 0.01) / asked.len() as f64 };
        assert!((mean[0] - expected).abs() < 1e-12, "{mean:?} against {expected}");
    }

    #[test]
    fn a_measurement_without_a_positive_variance_is_refused_naming_the_sample() {
        let aligned = resting(300, 300, [0.0; 3]);
        let mut source = |_: usize, _: &AttitudeHistory| -> Result<VelocityMeasurement> {
            Ok(VelocityMeasurement { velocity: [0.0; 3], variance: [0.01, 0.0, 0.01] })
        };
        let truth = Some(KnownStart::truth_at(&aligned, 100));
        let error =
            run(&aligned, 200, 100, 105, &settings(FilterInit::Truth), truth, Some(&mut source)).unwrap_err();
        assert!(error.to_string().contains("sample 110"), "{error}");
    }

    /// An IMU tilted by `roll` about x and accelerating at `accel` along
    /// world x, with no rotation: its specific force, as read in its frame.
    fn tilted_and_accelerating(n: usize, roll: f64, accel: f64) -> crate::dataset::ImuOnly {
        let attitude = UnitQuaternion::from_euler_angles(roll, 0.0, 0.0);
        let force = attitude.inverse() * Vector3::new(accel, 0.0, GRAVITY_M_S2);
        let samples = (0..n)
            .map(|i| ImuSample { t_ns: (i as i64) * 5_000_000, gyro: [0.0; 3], accel: force.into() })
            .collect();
        crate::dataset::ImuOnly { samples }
    }

    #[test]
    fn an_auto_start_takes_the_tilt_from_gravity_less_the_networks_acceleration() {
        let (roll, accel) = (0.2_f64, 1.5);
        let series = tilted_and_accelerating(600, roll, accel);
        let attitude = UnitQuaternion::from_euler_angles(roll, 0.0, 0.0);
        // A network that knows the true body velocity: v = accel * t along world x.
        let mut source = |i: usize, _: &AttitudeHistory| -> Result<VelocityMeasurement> {
            let world = Vector3::new(accel * i as f64 * 0.005, 0.0, 0.0);
            Ok(VelocityMeasurement { velocity: (attitude.inverse() * world).into(), variance: [0.01; 3] })
        };
        let auto = run(&series, 200, 100, 100, &settings(FilterInit::Auto), None, Some(&mut source)).unwrap();
        let start = auto.states[0];
        let (r, p, y) = start.attitude.euler_angles();
        assert!((r - roll).abs() < 1e-3 && p.abs() < 1e-3 && y.abs() < 1e-9, "{r} {p} {y}");
        assert!((start.velocity - Vector3::new(accel * 0.5, 0.0, 0.0)).norm() < 1e-6, "{:?}", start.velocity);
        let measured = auto.start_measured.unwrap();
        assert!((measured.implied_accel_mps2 - accel).abs() < 1e-6 && (measured.window_s - 1.0).abs() < 1e-9);

        // Without taking the acceleration out, the tilt would be off by atan(1.5 / 9.81) = 8.7°.
        let mut still_network = |_: usize, _: &AttitudeHistory| -> Result<VelocityMeasurement> {
            Ok(VelocityMeasurement { velocity: [0.0; 3], variance: [0.01; 3] })
        };
        let naive =
            run(&series, 200, 100, 100, &settings(FilterInit::Auto), None, Some(&mut still_network)).unwrap();
        let tilt_error = (naive.states[0].attitude.inverse() * attitude).angle().to_degrees();
        assert!((tilt_error - (accel / GRAVITY_M_S2).atan().to_degrees()).abs() < 0.1, "{tilt_error}");
        // Auto needs a network; a given start needs its state.
        assert!(run(&series, 200, 100, 100, &settings(FilterInit::Auto), None, None).is_err());
        assert!(run(&series, 200, 100, 100, &settings(FilterInit::Given), None, None).is_err());
    }
}
