//! Where results live in an MCAP: every topic, metadata record and
//! attachment name evaluate, ablate and crosseval write, built here from the
//! typed names and nowhere else. `report`, `export` and the viewer files
//! (checked by `tests/viewers.rs` against [`evaluated_topics`]) read the same.

use super::inputs::{InputGroup, InputLabel};
use super::names::{Fused, ModelKind, Predictor, Split};
use super::splines::SplinePanel;
use super::summary::Summary;
use crate::eval::Integration;
use crate::log::PATH_POINTS_SUFFIX;
use anyhow::Result;

/// Every topic of the results starts with this.
const TOPIC_ROOT: &str = "/kanodo";

/// The metadata record and attachment (`.json`) holding the summary.
pub const SUMMARY_NAME: &str = "kanodo.summary";
/// The attachment holding the KAN's first-layer edge functions.
pub const SPLINES_NAME: &str = "kanodo.kan.splines.json";
/// The metadata record of the KAN's mean importance per input row.
pub const CHANNEL_IMPORTANCE_NAME: &str = "kanodo.kan.channel_importance";
/// The metadata record and attachment (`.json`) holding the ablation.
pub const ABLATION_NAME: &str = "kanodo.ablation";

/// The attachment holding a model's file.
pub fn model_attachment(kind: ModelKind) -> String {
    format!("kanodo.{}.model.json", kind.name())
}

/// What a predictor's topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity<'a> {
    /// Predicted dp per window of a split (baselines: the test split only).
    DpPred(Split),
    /// |dp_hat - dp| per test window.
    DpError,
    /// The predicted body velocity at each test window's last sample [m/s]
    /// (predictors of velocity).
    Velocity,
    /// Its 1σ per body axis [m/s] (models with a variance head).
    VelocitySigma,
    /// Drift of the trajectory integrated this way.
    Drift(Integration),
    /// The chained trajectory, one pose per point.
    Pose,
    /// The chained trajectory as a moving frame ([`frame`]).
    Tf,
    /// The chained trajectory as one path message.
    Trajectory,
    /// The same path as a point cloud (which `log` writes beside every path).
    TrajectoryPoints,
    /// One first-layer edge function group of the KAN.
    Spline(&'a InputLabel),
    /// A filter's 1σ of the position per world axis \[m\], at each update.
    PositionSigma,
    /// A filter's gyro bias estimate [rad/s], at each update.
    GyroBias,
    /// A filter's accelerometer bias estimate [m/s²], at each update.
    AccelBias,
    /// A filter's attitude error against the truth, `[roll/pitch, yaw]` \[deg\], at each update.
    AttitudeError,
}

/// What only a filter's predictor carries, beside the quantities of every predictor.
pub const FILTER_QUANTITIES: [Quantity<'static>; 4] =
    [Quantity::PositionSigma, Quantity::GyroBias, Quantity::AccelBias, Quantity::AttitudeError];

/// What a ground-truth topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Truth {
    /// True dp per window of a split.
    Dp(Split),
    /// The true chained path over the test split.
    Trajectory,
    /// The same path as a point cloud.
    TrajectoryPoints,
}

fn predictor_prefix(predictor: Predictor) -> String {
    match predictor {
        Predictor::Model(kind) => format!("{TOPIC_ROOT}/{}", kind.name()),
        Predictor::Baseline(baseline) => format!("{TOPIC_ROOT}/baseline/{}", baseline.name()),
        // Pure IMU integration is a baseline, replaced with the others.
        Predictor::Fused(Fused::ImuOnly) => format!("{TOPIC_ROOT}/baseline/{}", Fused::ImuOnly.name()),
        Predictor::Fused(fused) => format!("{TOPIC_ROOT}/{}", fused.name()),
    }
}

fn truth_prefix() -> String {
    format!("{TOPIC_ROOT}/groundtruth")
}

/// `_train` / `_val` after a dp topic, nothing for the test split.
fn split_suffix(split: Split) -> String {
    match split {
        Split::Test => String::new(),
        Split::Train | Split::Val => format!("_{}", split.name()),
    }
}

/// The topic of `quantity` of `predictor`.
pub fn topic(predictor: Predictor, quantity: Quantity) -> String {
    let prefix = predictor_prefix(predictor);
    match quantity {
        Quantity::DpPred(split) => format!("{prefix}/dp_pred{}", split_suffix(split)),
        Quantity::DpError => format!("{prefix}/dp_error"),
        Quantity::Velocity => format!("{prefix}/velocity"),
        Quantity::VelocitySigma => format!("{prefix}/velocity_sigma"),
        Quantity::Drift(integration) => format!("{prefix}/drift/{}", integration.name()),
        Quantity::Pose => format!("{prefix}/pose"),
        Quantity::Tf => format!("{prefix}/tf"),
        Quantity::Trajectory => format!("{prefix}/trajectory"),
        Quantity::TrajectoryPoints => format!("{prefix}/trajectory{PATH_POINTS_SUFFIX}"),
        Quantity::Spline(label) => match label.group {
            InputGroup::Window => format!("{prefix}/spline/{}/sample{:02}", label.channel, label.sample),
            InputGroup::History => format!("{prefix}/spline/{}/block{:02}", label.channel, label.sample),
            InputGroup::Up => format!("{prefix}/spline/{}", label.channel),
        },
        Quantity::PositionSigma => format!("{prefix}/position_sigma"),
        Quantity::GyroBias => format!("{prefix}/gyro_bias"),
        Quantity::AccelBias => format!("{prefix}/accel_bias"),
        Quantity::AttitudeError => format!("{prefix}/attitude_error"),
    }
}

/// The topic of a ground-truth quantity.
pub fn truth_topic(truth: Truth) -> String {
    let prefix = truth_prefix();
    match truth {
        Truth::Dp(split) => format!("{prefix}/dp{}", split_suffix(split)),
        Truth::Trajectory => format!("{prefix}/trajectory"),
        Truth::TrajectoryPoints => format!("{prefix}/trajectory{PATH_POINTS_SUFFIX}"),
    }
}

/// What `kanodo odometry` writes, each under `/kanodo/odometry/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OdometryChannel {
    /// The filter's pose (position and attitude) every update period.
    Pose,
    /// The same poses as a moving frame, world -> `kanodo_odometry`.
    Tf,
    /// The whole path as one message.
    Trajectory,
    /// The same path as a point cloud.
    TrajectoryPoints,
    /// The network's body velocity at each update [m/s].
    NetworkVelocity,
    /// Its 1σ per body axis [m/s] (models with a variance head).
    NetworkVelocitySigma,
    /// The filter's body velocity at each update [m/s].
    FilterVelocity,
    /// The position's 1σ per world axis \[m\].
    PositionSigma,
    /// The gyro bias estimate [rad/s].
    GyroBias,
    /// The accelerometer bias estimate [m/s²].
    AccelBias,
    /// Roll, pitch and yaw of the filter's attitude \[deg\].
    RollPitchYaw,
    /// The estimate placed on the truth at its first matched sample, for
    /// viewing beside it (files with ground truth only): its poses...
    AlignedPose,
    /// ... and its path, as one message and as points.
    AlignedTrajectory,
    AlignedTrajectoryPoints,
    /// The true path over the same samples, as one message and as points.
    TruthTrajectory,
    TruthTrajectoryPoints,
    /// The summary's table as a log message.
    Log,
}

impl OdometryChannel {
    /// The estimate itself, which never depends on whether the file has ground truth.
    pub const ESTIMATE: [OdometryChannel; 11] = [
        OdometryChannel::Pose,
        OdometryChannel::Tf,
        OdometryChannel::Trajectory,
        OdometryChannel::TrajectoryPoints,
        OdometryChannel::NetworkVelocity,
        OdometryChannel::NetworkVelocitySigma,
        OdometryChannel::FilterVelocity,
        OdometryChannel::PositionSigma,
        OdometryChannel::GyroBias,
        OdometryChannel::AccelBias,
        OdometryChannel::RollPitchYaw,
    ];
    /// What only a file with ground truth gets.
    pub const JUDGED: [OdometryChannel; 5] = [
        OdometryChannel::AlignedPose,
        OdometryChannel::AlignedTrajectory,
        OdometryChannel::AlignedTrajectoryPoints,
        OdometryChannel::TruthTrajectory,
        OdometryChannel::TruthTrajectoryPoints,
    ];
}

/// Every topic `kanodo odometry` writes, sorted: the estimate's (the
/// network's 1σ only for a model with a variance head), its log, and with
/// ground truth the judged ones.
pub fn odometry_topics(judged: bool, sigma: bool) -> Vec<String> {
    let judged_channels: &[OdometryChannel] = if judged { &OdometryChannel::JUDGED } else { &[] };
    let mut topics: Vec<String> = OdometryChannel::ESTIMATE
        .iter()
        .chain(judged_channels)
        .chain(&[OdometryChannel::Log])
        .filter(|&&c| sigma || c != OdometryChannel::NetworkVelocitySigma)
        .map(|&c| odometry_topic(c))
        .collect();
    topics.sort();
    topics
}

fn odometry_prefix() -> String {
    format!("{TOPIC_ROOT}/odometry")
}

/// The topic of one of `kanodo odometry`'s channels.
pub fn odometry_topic(channel: OdometryChannel) -> String {
    let prefix = odometry_prefix();
    match channel {
        OdometryChannel::Pose => format!("{prefix}/pose"),
        OdometryChannel::Tf => format!("{prefix}/tf"),
        OdometryChannel::Trajectory => format!("{prefix}/trajectory"),
        OdometryChannel::TrajectoryPoints => format!("{prefix}/trajectory{PATH_POINTS_SUFFIX}"),
        OdometryChannel::NetworkVelocity => format!("{prefix}/network_velocity"),
        OdometryChannel::NetworkVelocitySigma => format!("{prefix}/network_velocity_sigma"),
        OdometryChannel::FilterVelocity => format!("{prefix}/velocity"),
        OdometryChannel::PositionSigma => format!("{prefix}/position_sigma"),
        OdometryChannel::GyroBias => format!("{prefix}/gyro_bias"),
        OdometryChannel::AccelBias => format!("{prefix}/accel_bias"),
        OdometryChannel::RollPitchYaw => format!("{prefix}/roll_pitch_yaw"),
        OdometryChannel::AlignedPose => format!("{prefix}/aligned/pose"),
        OdometryChannel::AlignedTrajectory => format!("{prefix}/aligned/trajectory"),
        OdometryChannel::AlignedTrajectoryPoints => {
            format!("{prefix}/aligned/trajectory{PATH_POINTS_SUFFIX}")
        }
        OdometryChannel::TruthTrajectory => format!("{prefix}/aligned/groundtruth"),
        OdometryChannel::TruthTrajectoryPoints => format!("{prefix}/aligned/groundtruth{PATH_POINTS_SUFFIX}"),
        OdometryChannel::Log => format!("{prefix}/log"),
    }
}

/// The child frame of the odometry's moving frame.
pub fn odometry_frame() -> String {
    odometry_prefix().trim_start_matches('/').replace('/', "_")
}

/// Every topic odometry replaces when it runs again: all of its own.
pub fn odometry_prefixes() -> Vec<String> {
    vec![format!("{}/", odometry_prefix())]
}

/// The metadata record and attachment (`.json`) holding the odometry summary.
pub const ODOMETRY_NAME: &str = "kanodo.odometry";

/// The summary table as a log message.
pub fn summary_topic() -> String {
    format!("{TOPIC_ROOT}/summary")
}

/// The child frame of a predictor's moving frame (`kanodo_kan`, `kanodo_baseline_zero`).
pub fn frame(predictor: Predictor) -> String {
    predictor_prefix(predictor).trim_start_matches('/').replace('/', "_")
}

/// The root every result topic is under (`/kanodo/`): never an input topic.
pub fn results_prefix() -> String {
    format!("{TOPIC_ROOT}/")
}

/// What one evaluation replaces of an earlier one's topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Replaced<'a> {
    /// The ground truth, the baselines, the summary and these models with
    /// the filters fusing them: the earlier models stay (their windows were
    /// the same).
    Shared(&'a [ModelKind]),
    /// Every result topic (the earlier results came from other windows).
    Everything,
}

/// The topic prefixes `replaced` covers.
pub fn replaced_prefixes(replaced: Replaced) -> Vec<String> {
    match replaced {
        // Every result of evaluate's; odometry's stay, as they do not depend on windows.
        Replaced::Everything => replaced_prefixes(Replaced::Shared(&ModelKind::ALL)),
        Replaced::Shared(models) => [truth_prefix(), format!("{TOPIC_ROOT}/baseline"), summary_topic()]
            .into_iter()
            .chain(models.iter().flat_map(|&kind| {
                [Predictor::Model(kind), Predictor::Fused(Fused::Model(kind))]
                    .map(|p| format!("{}/", predictor_prefix(p)))
            }))
            .collect(),
    }
}

/// The attachments and metadata records that go with the results
/// `replaced` covers, so none outlives its topics: each replaced model's
/// file, and the KAN's spline panel and channel importance with the KAN.
pub fn replaced_records(replaced: Replaced) -> Vec<String> {
    let models = match replaced {
        Replaced::Everything => &ModelKind::ALL[..],
        Replaced::Shared(models) => models,
    };
    let mut names: Vec<String> = models.iter().map(|&kind| model_attachment(kind)).collect();
    if models.contains(&ModelKind::Kan) {
        names.extend([SPLINES_NAME, CHANNEL_IMPORTANCE_NAME].map(String::from));
    }
    names
}

/// The splits whose windows `summary` says exist.
pub fn splits_of(summary: &Summary) -> Vec<Split> {
    let s = &summary.splits;
    Split::ALL
        .into_iter()
        .filter(|split| match split {
            Split::Train => s.train_windows > 0,
            Split::Val => s.val_windows > 0,
            Split::Test => s.test_windows > 0,
        })
        .collect()
}

/// Every result topic of a file evaluate wrote `summary` (and, for the KAN,
/// `panel`) into, sorted.
pub fn evaluated_topics(summary: &Summary, panel: Option<&SplinePanel>) -> Result<Vec<String>> {
    let splits = splits_of(summary);
    let mut topics =
        vec![summary_topic(), truth_topic(Truth::Trajectory), truth_topic(Truth::TrajectoryPoints)];
    topics.extend(splits.iter().map(|&split| truth_topic(Truth::Dp(split))));
    for predictor in summary.predictors() {
        let mut quantities = vec![
            Quantity::DpError,
            Quantity::Pose,
            Quantity::Tf,
            Quantity::Trajectory,
            Quantity::TrajectoryPoints,
        ];
        quantities.extend(Integration::ALL.map(Quantity::Drift));
        let written = predictor.dp_splits().iter().filter(|s| splits.contains(s));
        quantities.extend(written.map(|&s| Quantity::DpPred(s)));
        if let Some(metrics) = summary.metrics_of(predictor) {
            if metrics.velocity_rmse_mps.is_some() {
                quantities.push(Quantity::Velocity);
            }
            if metrics.velocity_within_1sigma.is_some() {
                quantities.push(Quantity::VelocitySigma);
            }
        }
        match (predictor, panel) {
            (Predictor::Model(ModelKind::Kan), Some(panel)) => {
                quantities.extend(panel.inputs.iter().map(|input| Quantity::Spline(&input.label)))
            }
            (Predictor::Fused(_), _) => quantities.extend(FILTER_QUANTITIES),
            _ => {}
        }
        topics.extend(quantities.into_iter().map(|q| topic(predictor, q)));
    }
    topics.sort();
    Ok(topics)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::Baseline;

    #[test]
    fn topics_keep_the_names_files_were_written_with() {
        let kan = Predictor::Model(ModelKind::Kan);
        let zero = Predictor::Baseline(Baseline::Zero);
        assert_eq!(topic(kan, Quantity::DpPred(Split::Test)), "/kanodo/kan/dp_pred");
        assert_eq!(topic(kan, Quantity::DpPred(Split::Val)), "/kanodo/kan/dp_pred_val");
        assert_eq!(topic(kan, Quantity::Velocity), "/kanodo/kan/velocity");
        assert_eq!(topic(kan, Quantity::VelocitySigma), "/kanodo/kan/velocity_sigma");
        assert_eq!(
            topic(zero, Quantity::Drift(Integration::Overlapping)),
            "/kanodo/baseline/zero/drift/overlapping"
        );
        assert_eq!(topic(zero, Quantity::TrajectoryPoints), "/kanodo/baseline/zero/trajectory_points");
        assert_eq!(truth_topic(Truth::Dp(Split::Train)), "/kanodo/groundtruth/dp_train");
        assert_eq!(frame(zero), "kanodo_baseline_zero");
        let label = InputLabel { channel: "gyro_y".into(), sample: 2, group: InputGroup::Window };
        assert_eq!(topic(kan, Quantity::Spline(&label)), "/kanodo/kan/spline/gyro_y/sample02");
        let up = InputLabel { channel: "up_z".into(), sample: 0, group: InputGroup::Up };
        assert_eq!(topic(kan, Quantity::Spline(&up)), "/kanodo/kan/spline/up_z");
        assert_eq!(model_attachment(ModelKind::Mlp), "kanodo.mlp.model.json");
        // A filter fusing a model has topics of its own; the IMU alone in it is a baseline.
        let kan_ekf = Predictor::Fused(Fused::Model(ModelKind::Kan));
        assert_eq!(topic(kan_ekf, Quantity::Pose), "/kanodo/kan_ekf/pose");
        assert_eq!(topic(kan_ekf, Quantity::PositionSigma), "/kanodo/kan_ekf/position_sigma");
        assert_eq!(topic(kan_ekf, Quantity::AttitudeError), "/kanodo/kan_ekf/attitude_error");
        let imu_ekf = Predictor::Fused(Fused::ImuOnly);
        assert_eq!(topic(imu_ekf, Quantity::GyroBias), "/kanodo/baseline/imu_ekf/gyro_bias");
        assert_eq!(frame(kan_ekf), "kanodo_kan_ekf");
    }

    #[test]
    fn a_new_evaluation_replaces_the_shared_topics_and_its_own_models() {
        let prefixes = replaced_prefixes(Replaced::Shared(&[ModelKind::Kan]));
        // A model's filter goes with the model: it fused the model being replaced.
        assert_eq!(
            prefixes,
            [
                "/kanodo/groundtruth",
                "/kanodo/baseline",
                "/kanodo/summary",
                "/kanodo/kan/",
                "/kanodo/kan_ekf/"
            ]
        );
        let everything = replaced_prefixes(Replaced::Everything);
        assert_eq!(everything, replaced_prefixes(Replaced::Shared(&ModelKind::ALL)));
        let pose = odometry_topic(OdometryChannel::Pose);
        assert!(everything.iter().all(|p| !pose.starts_with(p.as_str())), "evaluate keeps odometry's {pose}");
    }
}
