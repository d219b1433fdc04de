//! `kanodo evaluate` on an MCAP kanodo did not write: a ROS 2 bag in MCAP
//! storage, written by the `rosbags` library (scripts/asl_to_bag.py --rosbag2)
//! from the bundled V1_01_easy, with `/imu` (sensor_msgs/msg/Imu) and
//! `/mocap/pose` (geometry_msgs/msg/PoseStamped), and Foxglove recordings of
//! the same, written by the Foxglove SDK and by the `mcap` package
//! (scripts/asl_to_foxglove.py), with `/tf` (foxglove.FrameTransforms) and a
//! JSON `/imu`. Each must give the summary numbers that kanodo's own
//! conversion of the sequence gives, keep the file's own messages
//! byte-identical, and say which topics it can use; an IMU in a frame turned
//! from the body's must read as the body's.
//!
//! Needs ROSBAGS_VENV, a venv with rosbags, mcap and foxglove-sdk
//! (scripts/test.sh sets it); skipped without it, a failure under CI=true.

mod common;

use common::{arg, kanodo_fails, kanodo_ok, rosbags_venv};
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Writes the rosbag2 folder and returns its one .mcap file.
fn rosbag2(venv: &Path, asl: &Path, out: &Path, args: &[&str]) -> PathBuf {
    let mut script_args = vec!["--rosbag2"];
    script_args.extend(args);
    common::asl_to_bag(venv, asl, out, &script_args);
    let mcap = fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"));
    mcap.expect("rosbags writes one .mcap file")
}

/// Writes a Foxglove recording of `asl` with `writer` (sdk or mcap).
fn foxglove(venv: &Path, asl: &Path, out: &Path, writer: &str, args: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/asl_to_foxglove.py");
    let run = Command::new(venv.join("bin/python"))
        .arg(script)
        .args([arg(asl), arg(out), "--writer", writer])
        .args(args)
        .output()
        .expect("the venv's python runs");
    assert!(run.status.success(), "asl_to_foxglove.py: {}", String::from_utf8_lossy(&run.stderr));
}

/// Every message of `topics` as (topic, log time, publish time, bytes).
fn messages(path: &Path, topics: &[&str]) -> Vec<(String, u64, u64, Vec<u8>)> {
    let bytes = fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| topics.contains(&m.channel.topic.as_str()))
        .map(|m| (m.channel.topic.clone(), m.log_time, m.publish_time, m.data.to_vec()))
        .collect()
}

/// The summary's metrics by predictor and its split sizes, from `kanodo summary --json`.
fn metrics(path: &Path) -> BTreeMap<String, serde_json::Value> {
    let json: serde_json::Value =
        serde_json::from_str(&kanodo_ok(&["summary", arg(path), "--json"])).unwrap();
    let mut out = BTreeMap::new();
    for key in ["models", "baselines"] {
        for entry in json[key].as_array().unwrap_or(&Vec::new()) {
            let name = entry["name"].as_str().unwrap_or("?").to_string();
            out.insert(format!("{key}/{name}"), entry["metrics"].clone());
        }
    }
    out.insert("splits".to_string(), json["splits"].clone());
    assert!(!out.is_empty(), "no metrics in {json}");
    out
}

/// The bundled V1_01_easy with its TUM ground truth (poses only, which is
/// what a pose topic carries too: no velocity for dead reckoning), and the
/// metrics of evaluating kanodo's own conversion of it.
struct Reference {
    dir: tempfile::TempDir,
    asl: PathBuf,
    tum: PathBuf,
    metrics: BTreeMap<String, serde_json::Value>,
    kanodo_topics: Vec<String>,
}

const EVALUATE: [&str; 5] = ["--model", "mlp", "--max-epochs", "3", "--quiet"];

fn kanodo_topics(path: &Path) -> Vec<String> {
    let info = kanodo::log::info(path).unwrap();
    info.channels.iter().filter(|c| c.topic.starts_with("/kanodo/")).map(|c| c.topic.clone()).collect()
}

impl Reference {
    fn new() -> Reference {
        let dir = tempfile::tempdir().unwrap();
        let asl = kanodo::fixtures::materialize("V1_01_easy", dir.path()).unwrap();
        let tum = asl.join("groundtruth.tum");
        let own = dir.path().join("own.mcap");
        kanodo_ok(&["convert", arg(&asl), arg(&own), "--groundtruth", arg(&tum), "--quiet"]);
        evaluate(&own, &[]);
        Reference { metrics: metrics(&own), kanodo_topics: kanodo_topics(&own), dir, asl, tum }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// Evaluates `file` with `args` and checks it gives the reference's
    /// numbers and annotations, leaving `topics`' messages as they were.
    fn assert_same(&self, file: &Path, args: &[&str], topics: &[&str]) {
        let original = messages(file, topics);
        evaluate(file, args);
        assert_eq!(metrics(file), self.metrics, "{} {args:?}", file.display());
        assert!(messages(file, topics) == original, "the file's own messages changed");
        assert_eq!(kanodo_topics(file), self.kanodo_topics);
    }
}

fn evaluate(file: &Path, args: &[&str]) {
    let mut all = vec!["evaluate", arg(file)];
    all.extend(args);
    all.extend(EVALUATE);
    kanodo_ok(&all);
}

#[test]
fn evaluate_on_a_ros2_recording_equals_evaluate_on_the_conversion() {
    let Some(venv) = rosbags_venv() else { return };
    let reference = Reference::new();
    let foreign = rosbag2(&venv, &reference.asl, &reference.path("ros2"), &["--tum", arg(&reference.tum)]);
    let info = kanodo_ok(&["info", arg(&foreign)]);
    assert!(info.contains("imu topics:  /imu (sensor_msgs/msg/Imu)\n"), "{info}");
    assert!(info.contains("truth topics: /mocap/pose (geometry_msgs/msg/PoseStamped)\n"), "{info}");
    let topics = ["/imu", "/mocap/pose"];
    reference.assert_same(&foreign, &[], &topics);
    // Named explicitly, the same topics give the same numbers again.
    reference.assert_same(&foreign, &["--imu", "/imu", "--truth", "/mocap/pose"], &topics);
}

#[test]
fn unclear_or_wrong_topics_are_errors_listing_the_candidates() {
    let Some(venv) = rosbags_venv() else { return };
    let dir = tempfile::tempdir().unwrap();
    let asl = kanodo::fixtures::materialize("V1_02_medium", dir.path()).unwrap();
    let two = rosbag2(&venv, &asl, &dir.path().join("two"), &["--also-imu", "/imu_raw"]);
    let before = fs::read(&two).unwrap();
    let error = kanodo_fails(&["evaluate", arg(&two), "--model", "mlp", "--max-epochs", "1", "--quiet"]);
    assert!(
        error.contains("several IMU topics, choose one with --imu; candidates: /imu (sensor_msgs/msg/Imu), /imu_raw (sensor_msgs/msg/Imu)"),
        "{error}"
    );
    assert_eq!(error.trim_end().lines().count(), 1, "{error}");
    let error = kanodo_fails(&["evaluate", arg(&two), "--imu", "/imu", "--truth", "/imu", "--quiet"]);
    assert!(
        error.contains("--truth /imu is not a ground-truth topic of the file; candidates: /mocap/pose"),
        "{error}"
    );
    assert_eq!(fs::read(&two).unwrap(), before, "a failed evaluate leaves the file as it was");
}

#[test]
fn evaluate_on_foxglove_recordings_equals_evaluate_on_the_conversion() {
    let Some(venv) = rosbags_venv() else { return };
    let reference = Reference::new();
    let tum = arg(&reference.tum);
    // The Foxglove SDK: protobuf frame transforms of two frames, the IMU
    // turned from the body and /tf_static saying by how much.
    let sdk = reference.path("sdk.mcap");
    foxglove(&venv, &reference.asl, &sdk, "sdk", &["--tum", tum, "--second-frame", "--imu-turned"]);
    let info = kanodo_ok(&["info", arg(&sdk)]);
    assert!(info.contains("library:     foxglove-sdk-python/"), "{info}");
    assert!(info.contains("imu topics:  /imu (Imu, JSON)\n"), "{info}");
    assert!(info.contains("truth topics: /tf (foxglove.FrameTransforms)\n"), "{info}");
    let before = fs::read(&sdk).unwrap();
    let error = kanodo_fails(&["evaluate", arg(&sdk), "--model", "mlp", "--max-epochs", "1", "--quiet"]);
    assert!(
        error.contains("/tf (foxglove.FrameTransforms) holds the poses of several frames, choose one with --truth-frame; frames: body, marker"),
        "{error}"
    );
    assert_eq!(error.trim_end().lines().count(), 1, "{error}");
    assert_eq!(fs::read(&sdk).unwrap(), before, "a failed evaluate leaves the file as it was");
    reference.assert_same(&sdk, &["--truth-frame", "body"], &["/imu", "/tf", "/tf_static"]);

    // The SDK's log of a plain dict: JSON without a schema, an IMU when named.
    let schemaless = reference.path("schemaless.mcap");
    foxglove(&venv, &reference.asl, &schemaless, "sdk", &["--tum", tum, "--imu-schemaless"]);
    let info = kanodo_ok(&["info", arg(&schemaless)]);
    assert!(info.contains("imu topics:  none\n"), "{info}");
    let error = kanodo_fails(&["evaluate", arg(&schemaless), "--model", "mlp", "--quiet"]);
    assert!(
        error.contains("has no IMU stream: no topic of the file is one (give it with --imu TOPIC)"),
        "{error}"
    );
    reference.assert_same(&schemaless, &["--imu", "/imu"], &["/imu", "/tf"]);

    // The mcap package: JSON throughout, one frame, picked by itself.
    let plain = reference.path("mcap.mcap");
    foxglove(&venv, &reference.asl, &plain, "mcap", &["--tum", tum, "--imu-turned"]);
    let info = kanodo_ok(&["info", arg(&plain)]);
    assert!(info.contains("truth topics: /tf (foxglove.FrameTransforms, JSON)\n"), "{info}");
    reference.assert_same(&plain, &[], &["/imu", "/tf", "/tf_static"]);
}

#[test]
fn an_imu_turned_from_the_body_reads_as_the_body_by_tf_static_or_imu_to_body() {
    let Some(venv) = rosbags_venv() else { return };
    let reference = Reference::new();
    let turned = rosbag2(
        &venv,
        &reference.asl,
        &reference.path("turned"),
        &["--tum", arg(&reference.tum), "--imu-turned"],
    );
    let topics = ["/imu", "/mocap/pose", "/tf_static"];
    // tf2_msgs/msg/TFMessage on /tf_static: imu in body, turned about z.
    reference.assert_same(&turned, &[], &topics);
    // --imu-to-body takes the place of /tf_static.
    reference.assert_same(&turned, &["--imu-to-body", "0,0,0,0,0,1,0"], &topics);
    evaluate(&turned, &["--imu-to-body", "0,0,0,0,0,0,1"]);
    assert_ne!(metrics(&turned), reference.metrics, "the IMU read as it was recorded, turned");
    let error = kanodo_fails(&["evaluate", arg(&turned), "--imu-to-body", "1,2,3", "--quiet"]);
    assert!(error.contains("expected 7 numbers x,y,z,qx,qy,qz,qw, found 3"), "{error}");
}

/// Runs an evaluate that must fail with one line holding `expected`, and
/// checks that it wrote nothing: the file as it was, nothing beside it.
fn evaluate_fails_writing_nothing(file: &Path, expected: &str) {
    let before = fs::read(file).unwrap();
    let listing = || {
        let mut names: Vec<_> =
            fs::read_dir(file.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
        names.sort();
        names
    };
    let beside = listing();
    let error = kanodo_fails(&["evaluate", arg(file), "--model", "mlp", "--max-epochs", "1", "--quiet"]);
    assert!(error.contains(expected), "{error}");
    assert_eq!(error.trim_end().lines().count(), 1, "{error}");
    assert_eq!(fs::read(file).unwrap(), before, "{}: changed", file.display());
    assert_eq!(listing(), beside, "written beside {}", file.display());
}

#[test]
fn truth_without_orientation_and_backward_stamps_are_one_line_errors_that_write_nothing() {
    let Some(venv) = rosbags_venv() else { return };
    let dir = tempfile::tempdir().unwrap();
    let asl = kanodo::fixtures::materialize("V1_02_medium", dir.path()).unwrap();
    let short = ["--seconds", "20"];
    let points =
        rosbag2(&venv, &asl, &dir.path().join("points"), &[&short[..], &["--truth-points"]].concat());
    evaluate_fails_writing_nothing(
        &points,
        "the ground truth on /mocap/position (geometry_msgs/msg/PointStamped) has positions only; kanodo needs its orientation (the body-* features and targets rotate by it",
    );
    let zeros =
        rosbag2(&venv, &asl, &dir.path().join("zeros"), &[&short[..], &["--zero-quaternions"]].concat());
    evaluate_fails_writing_nothing(
        &zeros,
        "the ground truth on /mocap/pose has no orientation: message 0 (log time 1403715524907143168 ns) has the quaternion (0, 0, 0, 0)",
    );
    let backwards = rosbag2(
        &venv,
        &asl,
        &dir.path().join("backwards"),
        &[&short[..], &["--imu-backwards", "5"]].concat(),
    );
    evaluate_fails_writing_nothing(&backwards, "IMU stamps go backwards: message 6 of /imu (log time ");
}

/// `kanodo odometry` on a ROS 2 recording, which has no imu0/sensor.yaml:
/// with the noise model given, its estimate is the same as on kanodo's own
/// conversion of the sequence, with or without the truth topic; the truth
/// only judges it. An IMU at 100 Hz is refused, not misread.
#[test]
fn odometry_on_a_ros2_recording_with_or_without_truth_equals_the_conversions() {
    let Some(venv) = rosbags_venv() else { return };
    let reference = Reference::new();
    let own = reference.path("own.mcap");
    let noise = "1.6968e-04,2.0000e-3,1.9393e-05,3.0000e-3";
    kanodo_ok(&["odometry", arg(&own), "--imu-noise", noise]);
    let with = rosbag2(&venv, &reference.asl, &reference.path("ros2"), &["--tum", arg(&reference.tum)]);
    let without = rosbag2(
        &venv,
        &reference.asl,
        &reference.path("ros2_imu"),
        &["--tum", arg(&reference.tum), "--drop", "/mocap/pose"],
    );
    let err = kanodo_fails(&["odometry", arg(&without)]);
    assert!(err.contains("has no imu0/sensor.yaml noise value") && err.contains("--imu-noise"), "{err}");
    kanodo_ok(&["odometry", arg(&with), "--imu-noise", noise]);
    let blind = kanodo_ok(&["odometry", arg(&without), "--imu-noise", noise]);
    assert!(blind.contains("no ground truth in the file"), "{blind}");
    for channel in kanodo::results::layout::OdometryChannel::ESTIMATE {
        let topic = kanodo::results::layout::odometry_topic(channel);
        let ours = kanodo::log::read_messages(&own, &topic).unwrap();
        assert!(!ours.is_empty(), "{topic}");
        for file in [&with, &without] {
            assert!(
                kanodo::log::read_messages(file, &topic).unwrap() == ours,
                "{topic} of {}",
                file.display()
            );
        }
    }
    let slow = rosbag2(
        &venv,
        &reference.asl,
        &reference.path("ros2_100hz"),
        &["--tum", arg(&reference.tum), "--imu-every", "2"],
    );
    let before = fs::read(&slow).unwrap();
    let err = kanodo_fails(&["odometry", arg(&slow), "--imu-noise", noise]);
    assert!(err.contains("its IMU runs at 100 Hz, but the model reads windows of a 200 Hz IMU"), "{err}");
    assert_eq!(fs::read(&slow).unwrap(), before);
}
