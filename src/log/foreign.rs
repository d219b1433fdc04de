//! IMU and ground truth from any MCAP, not only one `kanodo convert` wrote:
//! a ROS 2 recording (`ros2 bag record`, CDR) or a Foxglove one. Channels
//! are candidates by their schema; `evaluate` takes the topics it is given,
//! or the one candidate of each kind. Times are the messages' own stamps.

use super::reader::{read_recording, LoggedRecording, McapFile};
use super::schemas::{
    pose_parts, xyzw_to_wxyz, RosHeader, RosImu, RosOdometryPose, RosPose, RosPoseStamped,
    RosTransformStamped,
};
use super::topics;
use crate::recording::{GroundTruthSample, ImuSample};
use anyhow::{bail, Context, Result};
use foxglove::schemas::PoseInFrame;
use foxglove::Decode;
use std::path::Path;

/// The message types kanodo reads IMU samples or ground-truth poses from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputType {
    Imu,
    PoseStamped,
    TransformStamped,
    Odometry,
    PoseInFrame,
}

impl InputType {
    const ALL: [InputType; 5] = [
        InputType::Imu,
        InputType::PoseStamped,
        InputType::TransformStamped,
        InputType::Odometry,
        InputType::PoseInFrame,
    ];

    /// The schema name and channel message encoding of the type.
    const fn schema(self) -> (&'static str, &'static str) {
        match self {
            InputType::Imu => ("sensor_msgs/msg/Imu", "cdr"),
            InputType::PoseStamped => ("geometry_msgs/msg/PoseStamped", "cdr"),
            InputType::TransformStamped => ("geometry_msgs/msg/TransformStamped", "cdr"),
            InputType::Odometry => ("nav_msgs/msg/Odometry", "cdr"),
            InputType::PoseInFrame => ("foxglove.PoseInFrame", "protobuf"),
        }
    }

    const fn is_imu(self) -> bool {
        matches!(self, InputType::Imu)
    }
}

/// A channel that can serve as the IMU or as the ground truth.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Candidate {
    pub topic: String,
    pub kind: InputType,
}

impl std::fmt::Display for Candidate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({})", self.topic, self.kind.schema().0)
    }
}

/// The IMU and the ground-truth candidates of an open file, each sorted by
/// topic, leaving out the topics under `ignored` (the results layout's
/// root, which evaluate writes: `log` does not know result names).
pub(super) fn candidates(file: &McapFile, ignored: &str) -> (Vec<Candidate>, Vec<Candidate>) {
    let mut found: Vec<Candidate> = file
        .summary
        .channels
        .values()
        .filter_map(|channel| {
            let schema = channel.schema.as_ref()?;
            let kind = InputType::ALL
                .into_iter()
                .find(|k| k.schema() == (schema.name.as_str(), channel.message_encoding.as_str()))?;
            Some(Candidate { topic: channel.topic.clone(), kind })
        })
        .collect();
    // kanodo's own results are poses too, but never ground truth.
    found.retain(|c| ignored.is_empty() || !c.topic.starts_with(ignored));
    found.sort_by(|a, b| a.topic.cmp(&b.topic));
    found.dedup();
    found.into_iter().partition(|c| c.kind.is_imu())
}

/// The candidate `asked` for, or the only one; otherwise an error listing them.
fn choose(
    path: &Path,
    what: &str,
    flag: &str,
    asked: Option<&str>,
    candidates: &[Candidate],
) -> Result<Candidate> {
    let listed = || {
        if candidates.is_empty() {
            "none".to_string()
        } else {
            candidates.iter().map(Candidate::to_string).collect::<Vec<_>>().join(", ")
        }
    };
    match asked {
        Some(topic) => match candidates.iter().find(|c| c.topic == topic) {
            Some(candidate) => Ok(candidate.clone()),
            None => bail!(
                "{}: {flag} {topic} is not a {what} topic of the file; candidates: {}",
                path.display(),
                listed()
            ),
        },
        None => match candidates {
            [only] => Ok(only.clone()),
            _ => bail!(
                "{}: {} {what} topics, choose one with {flag}; candidates: {}",
                path.display(),
                if candidates.is_empty() { "no" } else { "several" },
                listed()
            ),
        },
    }
}

/// Which topics to read IMU and ground truth from (each chosen among the
/// candidates when not given).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct InputTopics {
    pub imu: Option<String>,
    pub truth: Option<String>,
}

fn nanoseconds(header: &RosHeader) -> i64 {
    i64::from(header.stamp.sec) * 1_000_000_000 + i64::from(header.stamp.nanosec)
}

fn pose_of(pose: &RosPose) -> ([f64; 3], [f64; 4]) {
    let q = pose.orientation;
    (pose.position.to_array(), [q.x, q.y, q.z, q.w])
}

/// kanodo's own streams when the file has them and no topic is asked for,
/// else those of the chosen topics; topics under `ignored` (kanodo's
/// results) are never candidates.
pub fn read_recording_from(path: &Path, asked: &InputTopics, ignored: &str) -> Result<LoggedRecording> {
    let own = McapFile::open(path)?.summary.channels.values().any(|c| c.topic == topics::IMU);
    if own && *asked == InputTopics::default() {
        read_recording(path)
    } else {
        read_foreign_recording(path, asked, ignored)
    }
}

/// IMU samples and ground-truth poses of any MCAP, from the chosen topics.
/// IMU stamps that go backwards are an error naming the message.
fn read_foreign_recording(path: &Path, topics: &InputTopics, ignored: &str) -> Result<LoggedRecording> {
    let mut file = McapFile::open(path)?;
    let (imu_candidates, truth_candidates) = candidates(&file, ignored);
    let imu_topic = choose(path, "IMU", "--imu", topics.imu.as_deref(), &imu_candidates)?;
    let truth_topic = choose(path, "ground-truth", "--truth", topics.truth.as_deref(), &truth_candidates)?;
    let display = path.display().to_string();
    let mut imu = Vec::new();
    let mut ground_truth = Vec::new();
    let wanted = [imu_topic.topic.as_str(), truth_topic.topic.as_str()];
    file.for_each_message(Some(&wanted), |channel, header, data, _| {
        let context = || format!("{display}: decoding the message on {} at {} ns", channel.topic, header.log_time);
        let kind = if channel.topic == imu_topic.topic { imu_topic.kind } else { truth_topic.kind };
        let (t_ns, position, orientation) = match kind {
            InputType::Imu => {
                let message: RosImu = cdr::deserialize(data).with_context(context)?;
                let t_ns = nanoseconds(&message.header);
                if let Some(previous) = imu.last().map(|s: &ImuSample| s.t_ns).filter(|p| t_ns < *p) {
                    bail!(
                        "{display}: IMU stamps go backwards: message {} of {} (log time {} ns) is stamped {t_ns} ns, before the {previous} ns of the one before it",
                        imu.len(),
                        channel.topic,
                        header.log_time
                    );
                }
                imu.push(ImuSample {
                    t_ns,
                    gyro: message.angular_velocity.to_array(),
                    accel: message.linear_acceleration.to_array(),
                });
                return Ok(());
            }
            InputType::PoseStamped => {
                let message: RosPoseStamped = cdr::deserialize(data).with_context(context)?;
                let (p, q) = pose_of(&message.pose);
                (nanoseconds(&message.header), p, q)
            }
            InputType::TransformStamped => {
                let message: RosTransformStamped = cdr::deserialize(data).with_context(context)?;
                let (p, q) = pose_of(&message.transform);
                (nanoseconds(&message.header), p, q)
            }
            InputType::Odometry => {
                let message: RosOdometryPose = cdr::deserialize(data).with_context(context)?;
                let (p, q) = pose_of(&message.pose);
                (nanoseconds(&message.header), p, q)
            }
            InputType::PoseInFrame => {
                let message = PoseInFrame::decode(data).with_context(context)?;
                let (p, q) = pose_parts(message.pose.as_ref()).with_context(context)?;
                let stamp = message.timestamp.with_context(|| format!("{}: no timestamp", context()))?;
                (i64::from(stamp.sec()) * 1_000_000_000 + i64::from(stamp.nsec()), p, q)
            }
        };
        ground_truth.push(GroundTruthSample {
            t_ns,
            position,
            orientation_wxyz: xyzw_to_wxyz(orientation),
            velocity: None,
            gyro_bias: None,
            accel_bias: None,
        });
        Ok(())
    })?;
    // Poses sorted by stamp, as a converted file's ground truth is.
    ground_truth.sort_by_key(|s| s.t_ns);
    Ok(LoggedRecording { imu, ground_truth, sequence: None, metadata_names: file.metadata_names() })
}
