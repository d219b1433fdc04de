//! What `kanodo odometry` reports and writes: the estimate's channels (see
//! [`OdometryChannel`]), and a summary saying which model ran, how the
//! filter started, what it measured at the start, and, where the file has
//! ground truth, the metrics of `evaluate --fuse ekf` beside zero motion
//! and the IMU alone in the same filter.

use super::columns::Column;
use super::document::{add_document, read_versioned, Versioned};
use super::layout::{self, odometry_topic, OdometryChannel, ODOMETRY_NAME};
use super::names::{Fused, Predictor};
use super::summary::FilterSummary;
use crate::eval::{AttitudeMetrics, Baseline};
use crate::fusion::StartMeasurement;
use crate::log::{self, Annotations};
use crate::models::ModelKind;
use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// The format number of the odometry summary; a change that older
/// readers would misread gets a new one.
pub const ODOMETRY_FORMAT: u32 = 1;

/// Where the model came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelOrigin {
    pub kind: ModelKind,
    /// `embedded` for the model inside the binary, else the file given.
    pub source: String,
    /// The recordings it was trained and validated on that this file is
    /// one of, by content: its results are in-sample.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub in_sample: Vec<String>,
}

/// One row of the judgement: the odometry, the IMU alone, zero motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OdometryRow {
    /// The predictor's name (`kan_ekf`, `imu_ekf`, `zero`).
    pub name: String,
    pub ate_m: f64,
    pub rte_1s_m: Option<f64>,
    pub rte_5s_m: Option<f64>,
    /// None for zero motion, which has no attitude.
    pub attitude: Option<AttitudeMetrics>,
}

/// The estimate against the ground truth, on the samples matched to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Judgement {
    /// Trajectory points (one per update period) with a ground-truth match.
    pub points: usize,
    /// The seconds they span.
    pub seconds: f64,
    pub rows: Vec<OdometryRow>,
}

/// Everything one `kanodo odometry` run says.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OdometrySummary {
    pub format: u32,
    pub sequence: String,
    pub model: ModelOrigin,
    /// IMU samples the filter ran over, and the seconds they span.
    pub samples: usize,
    pub seconds: f64,
    pub updates: usize,
    pub filter: FilterSummary,
    /// What `--init auto` measured to start from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<StartMeasurement>,
    /// `None` where the file has no ground truth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub judged: Option<Judgement>,
}

impl OdometrySummary {
    /// The rows' names, in order: the model's filter, the IMU alone, zero motion.
    pub fn row_names(kind: ModelKind) -> [&'static str; 3] {
        [
            Predictor::Fused(Fused::Model(kind)),
            Predictor::Fused(Fused::ImuOnly),
            Predictor::Baseline(Baseline::Zero),
        ]
        .map(Predictor::name)
    }

    /// What the run did and, with ground truth, one row per predictor and a
    /// sentence reading them.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let m = &self.model;
        let _ = writeln!(
            out,
            "{}: odometry from the IMU alone, {} IMU samples over {:.1} s, {} velocity updates of the {} model ({})",
            self.sequence, self.samples, self.seconds, self.updates, m.kind, m.source
        );
        if !m.in_sample.is_empty() {
            let _ = writeln!(
                out,
                "warning: the model was trained or validated on {} (the same IMU data): these results are in-sample",
                m.in_sample.join(", ")
            );
        }
        let _ = writeln!(out, "start: {}", self.start_sentence());
        let Some(judged) = &self.judged else {
            let _ = writeln!(out, "no ground truth in the file: the estimate is written, and no metric");
            return out;
        };
        let _ = writeln!(
            out,
            "\njudged against the ground truth at {} points over {:.1} s (the estimate placed on the truth's start position and heading)",
            judged.points, judged.seconds
        );
        let columns = [
            Column::Row,
            Column::Ate,
            Column::Rte1s,
            Column::Rte5s,
            Column::Tilt,
            Column::Yaw,
            Column::YawDrift,
        ];
        let headers: Vec<String> = columns.iter().map(|c| format!("{:>13}", c.header())).collect();
        let _ = writeln!(out, "{:<16}{}", Column::Row.header(), headers[1..].join(""));
        let cell = |v: Option<f64>, decimals: usize| {
            v.map_or(format!("{:>13}", "-"), |v| format!("{v:>13.decimals$}"))
        };
        for row in &judged.rows {
            let a = row.attitude;
            let _ = writeln!(
                out,
                "{:<16}{}{}{}{}{}{}",
                row.name,
                cell(Some(row.ate_m), 3),
                cell(row.rte_1s_m, 3),
                cell(row.rte_5s_m, 3),
                cell(a.map(|a| a.roll_pitch_rmse_deg), 2),
                cell(a.map(|a| a.yaw_rmse_deg), 2),
                cell(a.map(|a| a.yaw_drift_deg_per_min), 2)
            );
        }
        if let Some(reading) = self.reading() {
            let _ = writeln!(out, "\n{reading}");
        }
        out
    }

    fn start_sentence(&self) -> String {
        let f = &self.filter;
        match (f.init, &self.start) {
            (crate::fusion::FilterInit::Auto, Some(s)) => format!(
                "auto: the network's first velocity ({:.2} m/s) and the gravity direction of the first {:.1} s (roll {:.1}°, pitch {:.1}°, after taking out the {:.2} m/s² the network's velocities imply), yaw 0",
                s.speed_mps, s.window_s, s.roll_deg, s.pitch_deg, s.implied_accel_mps2
            ),
            (crate::fusion::FilterInit::Rest, _) => format!(
                "rest: the first {:.2} s still (roll and pitch from the accelerometer, yaw 0, velocity 0)",
                f.still_start_s.unwrap_or_default()
            ),
            (init, _) => format!("{init}: the given velocity, roll and pitch, yaw 0"),
        }
    }

    /// One plain sentence on whether the odometry beats zero motion and the
    /// IMU alone, and how far its tilt is off.
    fn reading(&self) -> Option<String> {
        let rows = &self.judged.as_ref()?.rows;
        let [ours, imu, zero] = Self::row_names(self.model.kind);
        let find = |name: &str| rows.iter().find(|r| r.name == name);
        let (ours, imu, zero) = (find(ours)?, find(imu)?, find(zero)?);
        let rte = |r: &OdometryRow| r.rte_5s_m.unwrap_or(f64::NAN);
        let verdict = if rte(ours) < rte(zero) { "beats" } else { "does not beat" };
        Some(format!(
            "The odometry {verdict} zero motion on RTE(5 s) ({:.2} m against {:.2} m), its ATE is {:.1}x below the IMU alone's in the same filter ({:.2} m against {:.1} m), and its tilt is off by {:.2}° RMS.",
            rte(ours),
            rte(zero),
            imu.ate_m / ours.ate_m,
            ours.ate_m,
            imu.ate_m,
            ours.attitude.map_or(f64::NAN, |a| a.roll_pitch_rmse_deg)
        ))
    }
}

/// The odometry summary stored in a file, if `kanodo odometry` ran on it.
pub fn stored_odometry(path: &Path) -> Result<Option<OdometrySummary>> {
    let kind = Versioned {
        name: ODOMETRY_NAME,
        what: "odometry summary",
        format: ODOMETRY_FORMAT,
        written_by: "odometry",
    };
    read_versioned(path, &kind)
}

/// The estimate's channels, as [`OdometryChannel`] names them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct OdometryChannels {
    /// Time, position and attitude (x, y, z, w) of each pose, every update period.
    pub poses: Vec<crate::log::StampedPose>,
    /// At each update: its time, the network's velocity and 1σ, the
    /// filter's body velocity, position 1σ, biases and roll/pitch/yaw.
    pub update_t_ns: Vec<i64>,
    pub network_velocity: Vec<[f64; 3]>,
    pub network_sigma: Option<Vec<[f64; 3]>>,
    pub filter_velocity: Vec<[f64; 3]>,
    pub position_sigma: Vec<[f64; 3]>,
    pub gyro_bias: Vec<[f64; 3]>,
    pub accel_bias: Vec<[f64; 3]>,
    pub roll_pitch_yaw_deg: Vec<[f64; 3]>,
    /// With ground truth: the estimate placed on the truth, and the truth.
    pub aligned: Option<AlignedChannels>,
}

/// The estimate placed on the truth, and the truth at the same points.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AlignedChannels {
    pub poses: Vec<crate::log::StampedPose>,
    pub truth: Vec<[f64; 3]>,
}

fn series(times: &[i64], rows: &[[f64; 3]]) -> Vec<(i64, Vec<f64>)> {
    times.iter().zip(rows).map(|(&t, r)| (t, r.to_vec())).collect()
}

/// Writes `channels` and `summary` from `input` into `output` (the same
/// file, or a copy), replacing an earlier odometry's.
pub fn write_odometry(
    input: &Path,
    output: &Path,
    channels: &OdometryChannels,
    summary: &OdometrySummary,
) -> Result<()> {
    let mut ann = Annotations::new();
    let world = log::frames::WORLD;
    let topic = odometry_topic;
    let t0 = channels.poses.first().map_or(0, |p| p.0);
    ann.poses(&topic(OdometryChannel::Pose), world, channels.poses.clone());
    ann.transforms(&topic(OdometryChannel::Tf), world, &layout::odometry_frame(), channels.poses.clone());
    let path = |poses: &[crate::log::StampedPose]| poses.iter().map(|&(_, p, q)| (p, q)).collect();
    ann.path(&topic(OdometryChannel::Trajectory), world, t0, path(&channels.poses));
    let times = &channels.update_t_ns;
    ann.scalars(&topic(OdometryChannel::NetworkVelocity), series(times, &channels.network_velocity));
    if let Some(sigma) = &channels.network_sigma {
        ann.scalars(&topic(OdometryChannel::NetworkVelocitySigma), series(times, sigma));
    }
    for (channel, rows) in [
        (OdometryChannel::FilterVelocity, &channels.filter_velocity),
        (OdometryChannel::PositionSigma, &channels.position_sigma),
        (OdometryChannel::GyroBias, &channels.gyro_bias),
        (OdometryChannel::AccelBias, &channels.accel_bias),
        (OdometryChannel::RollPitchYaw, &channels.roll_pitch_yaw_deg),
    ] {
        ann.scalars(&topic(channel), series(times, rows));
    }
    if let Some(aligned) = &channels.aligned {
        ann.poses(&topic(OdometryChannel::AlignedPose), world, aligned.poses.clone());
        let a0 = aligned.poses.first().map_or(t0, |p| p.0);
        ann.path(&topic(OdometryChannel::AlignedTrajectory), world, a0, path(&aligned.poses));
        let truth = aligned.truth.iter().map(|&p| (p, [0.0, 0.0, 0.0, 1.0])).collect();
        ann.path(&topic(OdometryChannel::TruthTrajectory), world, a0, truth);
    }
    add_document(&mut ann, ODOMETRY_NAME, t0, summary)?;
    ann.log_text(&topic(OdometryChannel::Log), t0, "kanodo", &summary.table());
    log::annotate(input, output, &layout::odometry_prefixes(), &ann)
}
