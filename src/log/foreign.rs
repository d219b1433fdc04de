//! IMU and ground truth from any MCAP, not only one `kanodo convert` wrote:
//! a ROS 2 recording (`ros2 bag record`, CDR) or a Foxglove one (protobuf,
//! or JSON as [`super::json`] describes). Channels are candidates by their
//! schema; `evaluate` takes the topics it is given, or the one candidate of
//! each kind. Times are the messages' own stamps.
//!
//! An IMU whose frame is not the body frame is turned into the body frame
//! before anything else sees it: by `--imu-to-body`, or else by the file's
//! `/tf_static`, from the IMU messages' frame to the truth's child frame.

use super::json::{self, JsonFrameTransform, JsonFrameTransforms, JsonImu, JsonPoseInFrame};
use super::reader::{read_recording, LoggedRecording, McapFile};
use super::schemas::{
    pose_parts, xyzw_to_wxyz, RosHeader, RosImu, RosOdometryPose, RosPose, RosPoseStamped, RosTfMessage,
    RosTransformStamped,
};
use super::topics;
use crate::recording::{GroundTruthSample, ImuSample};
use anyhow::{bail, ensure, Context, Result};
use foxglove::schemas::{FrameTransform, FrameTransforms, PoseInFrame, Timestamp};
use foxglove::Decode;
use mcap::Channel;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::str::FromStr;

/// How a Foxglove message type's channel is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    Protobuf,
    Json,
}

/// The IMU message types kanodo reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImuType {
    /// `sensor_msgs/msg/Imu`, CDR.
    Ros,
    /// A JSON message with `angular_velocity` and `linear_acceleration`
    /// (as `src/log/json.rs` describes): Foxglove has no IMU schema.
    Json,
}

/// The ground-truth message types kanodo reads poses from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseType {
    PoseStamped,
    TransformStamped,
    /// `tf2_msgs/msg/TFMessage`: several frames' transforms per message.
    TfMessage,
    Odometry,
    /// A position without orientation: listed, but refused as ground truth.
    PointStamped,
    PoseInFrame(Encoding),
    FrameTransform(Encoding),
    FrameTransforms(Encoding),
}

impl PoseType {
    /// Whether the messages carry an orientation (evaluate needs one).
    const fn has_orientation(self) -> bool {
        match self {
            PoseType::PointStamped => false,
            PoseType::PoseStamped
            | PoseType::TransformStamped
            | PoseType::TfMessage
            | PoseType::Odometry
            | PoseType::PoseInFrame(_)
            | PoseType::FrameTransform(_)
            | PoseType::FrameTransforms(_) => true,
        }
    }
}

/// What a channel can serve as.
enum Role {
    Imu(ImuType),
    Truth(PoseType),
}

/// The role of a channel, from its message encoding and schema name (and,
/// for JSON, the fields its schema declares).
fn role_of(channel: &Channel) -> Option<Role> {
    use Encoding::{Json, Protobuf};
    let schema = channel.schema.as_ref()?;
    let role = match (channel.message_encoding.as_str(), schema.name.as_str()) {
        ("cdr", "sensor_msgs/msg/Imu") => Role::Imu(ImuType::Ros),
        ("cdr", "geometry_msgs/msg/PoseStamped") => Role::Truth(PoseType::PoseStamped),
        ("cdr", "geometry_msgs/msg/TransformStamped") => Role::Truth(PoseType::TransformStamped),
        ("cdr", "tf2_msgs/msg/TFMessage") => Role::Truth(PoseType::TfMessage),
        ("cdr", "nav_msgs/msg/Odometry") => Role::Truth(PoseType::Odometry),
        ("cdr", "geometry_msgs/msg/PointStamped") => Role::Truth(PoseType::PointStamped),
        ("protobuf", "foxglove.PoseInFrame") => Role::Truth(PoseType::PoseInFrame(Protobuf)),
        ("protobuf", "foxglove.FrameTransform") => Role::Truth(PoseType::FrameTransform(Protobuf)),
        ("protobuf", "foxglove.FrameTransforms") => Role::Truth(PoseType::FrameTransforms(Protobuf)),
        ("json", "foxglove.PoseInFrame") => Role::Truth(PoseType::PoseInFrame(Json)),
        ("json", "foxglove.FrameTransform") => Role::Truth(PoseType::FrameTransform(Json)),
        ("json", "foxglove.FrameTransforms") => Role::Truth(PoseType::FrameTransforms(Json)),
        ("json", _) if json::declares_imu(&schema.data) => Role::Imu(ImuType::Json),
        _ => return None,
    };
    Some(role)
}

/// A channel that can serve as the IMU (`K` = [`ImuType`]) or as the ground
/// truth (`K` = [`PoseType`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Candidate<K> {
    pub topic: String,
    /// The schema name the file gives the channel.
    pub schema: String,
    pub kind: K,
    json: bool,
}

impl<K> std::fmt::Display for Candidate<K> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({}", self.topic, self.schema)?;
        if self.json {
            write!(f, ", JSON")?;
        }
        write!(f, ")")
    }
}

/// The IMU and the ground-truth candidates of an open file, each sorted by
/// topic, leaving out the topics under `ignored` (the results layout's
/// root, which evaluate writes: `log` does not know result names) and
/// `/tf_static` (fixed transforms, never a trajectory).
pub(super) fn candidates(
    file: &McapFile,
    ignored: &str,
) -> (Vec<Candidate<ImuType>>, Vec<Candidate<PoseType>>) {
    let mut imu = Vec::new();
    let mut truth = Vec::new();
    let mut channels: Vec<&Channel> = file.summary.channels.values().map(|c| c.as_ref()).collect();
    // kanodo's own results are poses too, but never ground truth.
    channels
        .retain(|c| (ignored.is_empty() || !c.topic.starts_with(ignored)) && c.topic != topics::TF_STATIC);
    channels.sort_by(|a, b| a.topic.cmp(&b.topic));
    for channel in channels {
        let (topic, json) = (channel.topic.clone(), channel.message_encoding == "json");
        // role_of gives a role only to channels with a schema.
        let schema = channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
        match role_of(channel) {
            Some(Role::Imu(kind)) => imu.push(Candidate { topic, schema, kind, json }),
            Some(Role::Truth(kind)) => truth.push(Candidate { topic, schema, kind, json }),
            None => {}
        }
    }
    imu.dedup_by(|a, b| a.topic == b.topic && a.kind == b.kind);
    truth.dedup_by(|a, b| a.topic == b.topic && a.kind == b.kind);
    (imu, truth)
}

/// The candidate `asked` for, or the only one; otherwise an error listing them.
fn choose<K: Clone>(
    path: &Path,
    what: &str,
    flag: &str,
    asked: Option<&str>,
    candidates: &[Candidate<K>],
) -> Result<Candidate<K>> {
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
            [] => bail!(
                "{} has no {what} stream: no topic of the file is one (give it with {flag} TOPIC)",
                path.display()
            ),
            _ => bail!(
                "{}: several {what} topics, choose one with {flag}; candidates: {}",
                path.display(),
                listed()
            ),
        },
    }
}

/// Where the IMU sits on the body: the pose of the IMU frame S in the body
/// frame B (T_BS), as `--imu-to-body x,y,z,qx,qy,qz,qw` gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuToBody {
    /// The IMU's origin in the body frame, in m.
    pub translation: [f64; 3],
    /// Turns IMU-frame vectors into body-frame ones.
    pub rotation: UnitQuaternion<f64>,
}

impl ImuToBody {
    pub const IDENTITY: ImuToBody = ImuToBody {
        translation: [0.0; 3],
        rotation: UnitQuaternion::new_unchecked(Quaternion::new(1.0, 0.0, 0.0, 0.0)),
    };

    /// The transform of a translation and an x-first quaternion that is a
    /// rotation (of norm 1 within 1e-3; normalised here).
    fn new(translation: [f64; 3], xyzw: [f64; 4]) -> Result<ImuToBody> {
        let [x, y, z, w] = xyzw;
        let q = Quaternion::new(w, x, y, z);
        ensure!(
            translation.iter().chain(&xyzw).all(|v| v.is_finite()) && (q.norm() - 1.0).abs() <= 1e-3,
            "({}, {}, {}), quaternion ({x}, {y}, {z}, {w}) is not a rigid transform (the quaternion's norm must be 1)",
            translation[0],
            translation[1],
            translation[2]
        );
        Ok(ImuToBody { translation, rotation: UnitQuaternion::from_quaternion(q) })
    }

    /// `outer` after `self`: from `self`'s frame into `outer`'s parent.
    fn then(self, outer: ImuToBody) -> ImuToBody {
        let t = outer.rotation * Vector3::from(self.translation) + Vector3::from(outer.translation);
        ImuToBody { translation: t.into(), rotation: outer.rotation * self.rotation }
    }

    /// Turns IMU samples (sorted by stamp) into what an IMU at the body's
    /// origin, axes along the body's, would measure: the rates rotated, and
    /// the specific force rotated and moved along the lever arm r (minus
    /// α × r and ω × (ω × r), α from central differences of the rates).
    pub fn apply(&self, imu: &mut [ImuSample]) {
        if *self == ImuToBody::IDENTITY {
            return;
        }
        let rates: Vec<Vector3<f64>> = imu.iter().map(|s| self.rotation * Vector3::from(s.gyro)).collect();
        let r = Vector3::from(self.translation);
        for i in 0..imu.len() {
            let omega = rates[i];
            let (before, after) = (i.saturating_sub(1), (i + 1).min(imu.len() - 1));
            let dt = (imu[after].t_ns - imu[before].t_ns) as f64 * 1e-9;
            let alpha = if dt > 0.0 { (rates[after] - rates[before]) / dt } else { Vector3::zeros() };
            let force =
                self.rotation * Vector3::from(imu[i].accel) - alpha.cross(&r) - omega.cross(&omega.cross(&r));
            imu[i].gyro = omega.into();
            imu[i].accel = force.into();
        }
    }
}

impl FromStr for ImuToBody {
    type Err = anyhow::Error;

    fn from_str(text: &str) -> Result<ImuToBody> {
        let values: Vec<f64> = text
            .split(',')
            .map(|v| v.trim().parse::<f64>().with_context(|| format!("{v:?} is not a number")))
            .collect::<Result<_>>()?;
        let [x, y, z, qx, qy, qz, qw] = values[..] else {
            bail!("expected 7 numbers x,y,z,qx,qy,qz,qw, found {}", values.len());
        };
        ImuToBody::new([x, y, z], [qx, qy, qz, qw])
    }
}

/// What to read from a file kanodo did not write: which topics (each chosen
/// among the candidates when not given), which frame of a transform topic,
/// and where the IMU sits when its frame is not the body's.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InputTopics {
    pub imu: Option<String>,
    pub truth: Option<String>,
    /// The child frame whose poses are the truth, on a topic of transforms.
    pub truth_frame: Option<String>,
    /// In place of the file's `/tf_static`.
    pub imu_to_body: Option<ImuToBody>,
}

fn ros_nanoseconds(header: &RosHeader) -> i64 {
    i64::from(header.stamp.sec) * 1_000_000_000 + i64::from(header.stamp.nanosec)
}

fn foxglove_nanoseconds(stamp: Timestamp) -> i64 {
    i64::from(stamp.sec()) * 1_000_000_000 + i64::from(stamp.nsec())
}

/// One pose a message states: of frame `child` (where it names one) in
/// frame `parent`, at `t_ns` (the message's log time where it has no stamp).
struct Transform {
    t_ns: i64,
    parent: String,
    child: Option<String>,
    translation: [f64; 3],
    rotation_xyzw: [f64; 4],
}

impl Transform {
    fn ros(header: &RosHeader, child: Option<&str>, pose: &RosPose) -> Transform {
        let q = pose.orientation;
        Transform {
            t_ns: ros_nanoseconds(header),
            parent: header.frame_id.clone(),
            child: child.map(str::to_string),
            translation: pose.position.to_array(),
            rotation_xyzw: [q.x, q.y, q.z, q.w],
        }
    }

    fn foxglove(message: &FrameTransform, log_time: i64) -> Result<Transform> {
        let t = message.translation.as_ref().context("transform without a translation")?;
        let q = message.rotation.as_ref().context("transform without a rotation")?;
        Ok(Transform {
            t_ns: message.timestamp.map_or(log_time, foxglove_nanoseconds),
            parent: message.parent_frame_id.clone(),
            child: Some(message.child_frame_id.clone()),
            translation: [t.x, t.y, t.z],
            rotation_xyzw: [q.x, q.y, q.z, q.w],
        })
    }

    fn json(message: JsonFrameTransform, log_time: i64) -> Transform {
        Transform {
            t_ns: message.timestamp.map_or(log_time, json::JsonTime::nanoseconds),
            parent: message.parent_frame_id,
            child: Some(message.child_frame_id),
            translation: message.translation.to_array(),
            rotation_xyzw: message.rotation.to_xyzw(),
        }
    }
}

/// The poses one message of `kind` states.
fn transforms(kind: PoseType, data: &[u8], log_time: i64) -> Result<Vec<Transform>> {
    use Encoding::{Json, Protobuf};
    Ok(match kind {
        PoseType::PoseStamped => {
            let message: RosPoseStamped = cdr::deserialize(data)?;
            vec![Transform::ros(&message.header, None, &message.pose)]
        }
        PoseType::TransformStamped => {
            let m: RosTransformStamped = cdr::deserialize(data)?;
            vec![Transform::ros(&m.header, Some(&m.child_frame_id), &m.transform)]
        }
        PoseType::TfMessage => {
            let message: RosTfMessage = cdr::deserialize(data)?;
            let each =
                |m: &RosTransformStamped| Transform::ros(&m.header, Some(&m.child_frame_id), &m.transform);
            message.transforms.iter().map(each).collect()
        }
        PoseType::Odometry => {
            let m: RosOdometryPose = cdr::deserialize(data)?;
            vec![Transform::ros(&m.header, Some(&m.child_frame_id), &m.pose)]
        }
        PoseType::PointStamped => bail!("geometry_msgs/msg/PointStamped has no orientation"),
        PoseType::PoseInFrame(Protobuf) => {
            let message = PoseInFrame::decode(data)?;
            let (translation, rotation_xyzw) = pose_parts(message.pose.as_ref())?;
            let stamp = message.timestamp.context("no timestamp")?;
            vec![Transform {
                t_ns: foxglove_nanoseconds(stamp),
                parent: message.frame_id,
                child: None,
                translation,
                rotation_xyzw,
            }]
        }
        PoseType::PoseInFrame(Json) => {
            let message: JsonPoseInFrame = serde_json::from_slice(data)?;
            vec![Transform {
                t_ns: message.timestamp.nanoseconds(),
                parent: message.frame_id,
                child: None,
                translation: message.pose.position.to_array(),
                rotation_xyzw: message.pose.orientation.to_xyzw(),
            }]
        }
        PoseType::FrameTransform(Protobuf) => {
            vec![Transform::foxglove(&FrameTransform::decode(data)?, log_time)?]
        }
        PoseType::FrameTransforms(Protobuf) => {
            let message = FrameTransforms::decode(data)?;
            message.transforms.iter().map(|t| Transform::foxglove(t, log_time)).collect::<Result<_>>()?
        }
        PoseType::FrameTransform(Json) => vec![Transform::json(serde_json::from_slice(data)?, log_time)],
        PoseType::FrameTransforms(Json) => {
            let message: JsonFrameTransforms = serde_json::from_slice(data)?;
            message.transforms.into_iter().map(|t| Transform::json(t, log_time)).collect()
        }
    })
}

/// One IMU message: its sample and the frame it names.
fn imu_sample(kind: ImuType, data: &[u8], log_time: i64) -> Result<(ImuSample, String)> {
    Ok(match kind {
        ImuType::Ros => {
            let m: RosImu = cdr::deserialize(data)?;
            let sample = ImuSample {
                t_ns: ros_nanoseconds(&m.header),
                gyro: m.angular_velocity.to_array(),
                accel: m.linear_acceleration.to_array(),
            };
            (sample, m.header.frame_id)
        }
        ImuType::Json => {
            let m: JsonImu = serde_json::from_slice(data)?;
            let sample = ImuSample {
                t_ns: m.timestamp.map_or(log_time, json::JsonTime::nanoseconds),
                gyro: m.angular_velocity.to_array(),
                accel: m.linear_acceleration.to_array(),
            };
            (sample, m.frame_id)
        }
    })
}

/// The IMU-to-body transform the file's fixed transforms give: along the
/// chain of parents from `imu_frame` up to `body_frame`, or, where the truth
/// names no body frame, the one transform whose child is the IMU's frame.
/// Identity when the IMU is the body, or nothing links the two.
fn static_imu_to_body(
    fixed: &BTreeMap<String, (String, ImuToBody)>,
    imu_frame: &str,
    body_frame: Option<&str>,
) -> ImuToBody {
    let Some(body) = body_frame else {
        return fixed.get(imu_frame).map_or(ImuToBody::IDENTITY, |(_, t)| *t);
    };
    let (mut frame, mut total) = (imu_frame, ImuToBody::IDENTITY);
    // Each step goes one parent up; a chain longer than the tree is a cycle.
    for _ in 0..=fixed.len() {
        if frame == body {
            return total;
        }
        let Some((parent, step)) = fixed.get(frame) else { break };
        total = total.then(*step);
        frame = parent;
    }
    ImuToBody::IDENTITY
}

/// One ground-truth pose with where it came from, for errors.
struct TruthRow {
    sample: GroundTruthSample,
    message: usize,
    log_time: u64,
}

/// kanodo's own streams when the file has them and no topic is asked for,
/// else those of the chosen topics; topics under `ignored` (kanodo's
/// results) are never candidates.
pub fn read_recording_from(path: &Path, asked: &InputTopics, ignored: &str) -> Result<LoggedRecording> {
    read_any_recording(path, asked, ignored, TruthNeed::Required)
}

/// [`read_recording_from`] for a reader that needs only the IMU: a file
/// with no ground-truth topic gives an empty `ground_truth`.
pub fn read_imu_recording_from(path: &Path, asked: &InputTopics, ignored: &str) -> Result<LoggedRecording> {
    read_any_recording(path, asked, ignored, TruthNeed::IfPresent)
}

/// Whether a reader needs the ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TruthNeed {
    Required,
    /// Read where the file has one truth topic (or `--truth` names it).
    IfPresent,
}

fn read_any_recording(
    path: &Path,
    asked: &InputTopics,
    ignored: &str,
    need: TruthNeed,
) -> Result<LoggedRecording> {
    let own = McapFile::open(path)?.summary.channels.values().any(|c| c.topic == topics::IMU);
    let topics_asked = asked.imu.is_some() || asked.truth.is_some() || asked.truth_frame.is_some();
    if own && !topics_asked {
        let mut recording = read_recording(path)?;
        asked.imu_to_body.unwrap_or(ImuToBody::IDENTITY).apply(&mut recording.imu);
        Ok(recording)
    } else {
        read_foreign_recording(path, asked, ignored, need)
    }
}

/// IMU samples and ground-truth poses of any MCAP, from the chosen topics,
/// the IMU turned into the body frame. IMU stamps that go backwards, and
/// truth without orientation, are errors naming the message.
fn read_foreign_recording(
    path: &Path,
    asked: &InputTopics,
    ignored: &str,
    need: TruthNeed,
) -> Result<LoggedRecording> {
    let mut file = McapFile::open(path)?;
    let display = path.display().to_string();
    let chosen = chosen_topics(&file, path, asked, ignored, need)?;
    let mut read = read_messages(&mut file, &display, &chosen, asked)?;
    let (body_frame, rows) = match &chosen.truth {
        Some(truth_topic) => pick_frame(&display, truth_topic, asked.truth_frame.as_deref(), read.poses)?,
        None => (None, Vec::new()),
    };
    check_orientations(&display, chosen.truth.as_ref(), &rows)?;
    let mut ground_truth: Vec<GroundTruthSample> = rows.into_iter().map(|r| r.sample).collect();
    // Poses sorted by stamp, as a converted file's ground truth is.
    ground_truth.sort_by_key(|s| s.t_ns);
    let imu_to_body = asked.imu_to_body.unwrap_or_else(|| {
        static_imu_to_body(&read.fixed, read.imu_frame.as_deref().unwrap_or_default(), body_frame.as_deref())
    });
    imu_to_body.apply(&mut read.imu);
    Ok(LoggedRecording { imu: read.imu, ground_truth, sequence: None, metadata_names: file.metadata_names() })
}

/// The topics a foreign file is read from: its IMU, its ground truth (none
/// where it has none and may go without), and `/tf_static` when it holds
/// oriented transforms.
struct ChosenTopics {
    imu: Candidate<ImuType>,
    truth: Option<Candidate<PoseType>>,
    fixed: Option<PoseType>,
}

fn chosen_topics(
    file: &McapFile,
    path: &Path,
    asked: &InputTopics,
    ignored: &str,
    need: TruthNeed,
) -> Result<ChosenTopics> {
    let (mut imu_candidates, truth_candidates) = candidates(file, ignored);
    // A JSON channel without a schema (what the Foxglove SDK's `log` of a
    // plain dict writes) says nothing of its fields: an IMU only when named.
    if let Some(named) = file.summary.channels.values().find(|c| {
        Some(c.topic.as_str()) == asked.imu.as_deref()
            && c.message_encoding == "json"
            && c.schema.as_ref().is_none_or(|s| s.data.is_empty())
    }) {
        let schema = named.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
        imu_candidates.push(Candidate {
            topic: named.topic.clone(),
            schema,
            kind: ImuType::Json,
            json: true,
        });
    }
    let imu = choose(path, "IMU", "--imu", asked.imu.as_deref(), &imu_candidates)?;
    let without_truth = need == TruthNeed::IfPresent && asked.truth.is_none() && truth_candidates.is_empty();
    let truth = match without_truth {
        true => None,
        false => Some(choose(path, "ground-truth", "--truth", asked.truth.as_deref(), &truth_candidates)?),
    };
    if let Some(truth_topic) = &truth {
        ensure!(
            truth_topic.kind.has_orientation(),
            "{}: the ground truth on {truth_topic} has positions only; kanodo needs its orientation \
             (the body-* features and targets rotate by it, dead reckoning starts from it)",
            path.display()
        );
    }
    let fixed = file.summary.channels.values().find(|c| c.topic == topics::TF_STATIC).and_then(|c| {
        match role_of(c) {
            Some(Role::Truth(kind)) if kind.has_orientation() => Some(kind),
            _ => None,
        }
    });
    Ok(ChosenTopics { imu, truth, fixed })
}

/// What the chosen topics' messages hold: the IMU in order, the frame its
/// messages name, the truth's poses by child frame, and the fixed
/// transforms (child -> parent and the child's pose in it).
struct ReadMessages {
    imu: Vec<ImuSample>,
    imu_frame: Option<String>,
    poses: BTreeMap<Option<String>, Vec<TruthRow>>,
    fixed: BTreeMap<String, (String, ImuToBody)>,
}

fn read_messages(
    file: &mut McapFile,
    display: &str,
    chosen: &ChosenTopics,
    asked: &InputTopics,
) -> Result<ReadMessages> {
    let (imu_topic, truth_topic) = (&chosen.imu, chosen.truth.as_ref());
    let mut wanted = vec![imu_topic.topic.as_str()];
    wanted.extend(truth_topic.map(|t| t.topic.as_str()));
    if chosen.fixed.is_some() && asked.imu_to_body.is_none() {
        wanted.push(topics::TF_STATIC);
    }
    let mut read =
        ReadMessages { imu: Vec::new(), imu_frame: None, poses: BTreeMap::new(), fixed: BTreeMap::new() };
    let mut truth_messages = 0;
    file.for_each_message(Some(&wanted), |channel, header, data, _| {
        let context = || format!("{display}: decoding the message on {} at {} ns", channel.topic, header.log_time);
        let log_time = i64::try_from(header.log_time).with_context(|| format!("{}: log time beyond i64", context()))?;
        if channel.topic == imu_topic.topic {
            let (sample, frame) = imu_sample(imu_topic.kind, data, log_time).with_context(context)?;
            if let Some(previous) = read.imu.last().map(|s| s.t_ns).filter(|p| sample.t_ns < *p) {
                bail!(
                    "{display}: IMU stamps go backwards: message {} of {} (log time {} ns) is stamped {} ns, before the {previous} ns of the one before it",
                    read.imu.len(),
                    channel.topic,
                    header.log_time,
                    sample.t_ns
                );
            }
            read.imu_frame.get_or_insert(frame);
            read.imu.push(sample);
        } else if let Some(truth_topic) = truth_topic.filter(|t| t.topic == channel.topic) {
            for t in transforms(truth_topic.kind, data, log_time).with_context(context)? {
                if asked.truth_frame.is_some() && t.child != asked.truth_frame {
                    read.poses.entry(t.child).or_default();
                    continue;
                }
                let sample = GroundTruthSample {
                    t_ns: t.t_ns,
                    position: t.translation,
                    orientation_wxyz: xyzw_to_wxyz(t.rotation_xyzw),
                    velocity: None,
                    gyro_bias: None,
                    accel_bias: None,
                };
                let row = TruthRow { sample, message: truth_messages, log_time: header.log_time };
                read.poses.entry(t.child).or_default().push(row);
            }
            truth_messages += 1;
        } else if let Some(kind) = chosen.fixed {
            for t in transforms(kind, data, log_time).with_context(context)? {
                if let Some(child) = t.child {
                    let step = ImuToBody::new(t.translation, t.rotation_xyzw)
                        .with_context(|| format!("{}: the transform of {child}", context()))?;
                    read.fixed.insert(child, (t.parent, step));
                }
            }
        }
        Ok(())
    })?;
    Ok(read)
}

/// Refuses ground truth whose quaternion is zero or not finite, naming the
/// first such message.
fn check_orientations(
    display: &str,
    truth_topic: Option<&Candidate<PoseType>>,
    rows: &[TruthRow],
) -> Result<()> {
    if let Some(bad) = rows.iter().find(|r| {
        let norm = r.sample.orientation_wxyz.iter().map(|v| v * v).sum::<f64>().sqrt();
        !(norm > 1e-6 && norm.is_finite())
    }) {
        let [w, x, y, z] = bad.sample.orientation_wxyz;
        bail!(
            "{display}: the ground truth on {} has no orientation: message {} (log time {} ns) has the quaternion ({x}, {y}, {z}, {w}); kanodo needs it (the body-* features and targets rotate by it, dead reckoning starts from it)",
            truth_topic.map_or("", |t| t.topic.as_str()),
            bad.message,
            bad.log_time
        );
    }
    Ok(())
}

/// The poses of the frame asked for, or of the only frame the topic holds;
/// with the frame's name where the messages give one.
fn pick_frame(
    display: &str,
    topic: &Candidate<PoseType>,
    asked: Option<&str>,
    mut poses: BTreeMap<Option<String>, Vec<TruthRow>>,
) -> Result<(Option<String>, Vec<TruthRow>)> {
    let named = |poses: &BTreeMap<Option<String>, Vec<TruthRow>>| {
        let frames: BTreeSet<&str> = poses.keys().flatten().map(String::as_str).collect();
        if frames.is_empty() {
            "none (its messages name no child frame)".to_string()
        } else {
            frames.into_iter().collect::<Vec<_>>().join(", ")
        }
    };
    if let Some(frame) = asked {
        let key = Some(frame.to_string());
        return match poses.remove(&key).filter(|rows| !rows.is_empty()) {
            Some(rows) => Ok((key, rows)),
            None => {
                bail!(
                    "{display}: --truth-frame {frame}: {topic} holds no pose of that frame; its frames: {}",
                    named(&poses)
                )
            }
        };
    }
    match poses.len() {
        0 => Ok((None, Vec::new())),
        1 => Ok(poses.pop_first().context("one frame")?),
        _ => bail!(
            "{display}: {topic} holds the poses of several frames, choose one with --truth-frame; frames: {}",
            named(&poses)
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_ns: i64, gyro: [f64; 3], accel: [f64; 3]) -> ImuSample {
        ImuSample { t_ns, gyro, accel }
    }

    #[test]
    fn imu_to_body_parses_seven_numbers_and_refuses_a_non_rotation() {
        let t: ImuToBody = "0.1, 0, -0.2, 0, 0, 1, 0".parse().unwrap();
        assert_eq!(t.translation, [0.1, 0.0, -0.2]);
        assert_eq!(t.rotation * Vector3::x(), -Vector3::x());
        assert!("1,2,3".parse::<ImuToBody>().unwrap_err().to_string().contains("expected 7 numbers"));
        let zero = "0,0,0,0,0,0,0".parse::<ImuToBody>().unwrap_err().to_string();
        assert!(zero.contains("is not a rigid transform"), "{zero}");
        assert!("0,0,0,0,0,0,x"
            .parse::<ImuToBody>()
            .unwrap_err()
            .to_string()
            .contains("\"x\" is not a number"));
    }

    #[test]
    fn a_turned_imu_reads_as_the_body_and_a_lever_arm_loses_its_centripetal_force() {
        // Turned 180 degrees about z: x and y change sign, exactly.
        let turned = ImuToBody::new([0.0; 3], [0.0, 0.0, 1.0, 0.0]).unwrap();
        let mut imu = vec![sample(0, [1.0, 2.0, 3.0], [4.0, 5.0, 6.0])];
        turned.apply(&mut imu);
        assert_eq!(imu[0].gyro, [-1.0, -2.0, 3.0]);
        assert_eq!(imu[0].accel, [-4.0, -5.0, 6.0]);
        // Spinning at 2 rad/s about z, 0.5 m out along x: the IMU feels
        // ω²r = 2 m/s² towards the axis that the body's centre does not.
        let arm = ImuToBody::new([0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).unwrap();
        let mut imu: Vec<ImuSample> =
            (0..3).map(|i| sample(i * 5_000_000, [0.0, 0.0, 2.0], [-2.0, 0.0, 9.81])).collect();
        arm.apply(&mut imu);
        for s in &imu {
            assert!(
                s.accel.iter().zip([0.0, 0.0, 9.81]).all(|(a, b)| (a - b).abs() < 1e-12),
                "{:?}",
                s.accel
            );
        }
    }

    #[test]
    fn fixed_transforms_chain_from_the_imu_up_to_the_body() {
        let turn = ImuToBody::new([0.0; 3], [0.0, 0.0, 1.0, 0.0]).unwrap();
        let shift = ImuToBody::new([1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).unwrap();
        let fixed: BTreeMap<String, (String, ImuToBody)> = [
            ("imu".to_string(), ("mount".to_string(), shift)),
            ("mount".to_string(), ("base".to_string(), turn)),
        ]
        .into();
        let chained = static_imu_to_body(&fixed, "imu", Some("base"));
        assert_eq!(chained.translation, [-1.0, 0.0, 0.0]);
        assert_eq!(static_imu_to_body(&fixed, "imu", None), shift);
        assert_eq!(static_imu_to_body(&fixed, "imu", Some("elsewhere")), ImuToBody::IDENTITY);
        assert_eq!(static_imu_to_body(&fixed, "base", Some("base")), ImuToBody::IDENTITY);
    }
}
