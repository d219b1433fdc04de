//! `kanodo evaluate` on an MCAP kanodo did not write: a ROS 2 bag in MCAP
//! storage, written by the `rosbags` library (scripts/asl_to_bag.py --rosbag2)
//! from the bundled V1_01_easy, with `/imu` (sensor_msgs/msg/Imu) and
//! `/mocap/pose` (geometry_msgs/msg/PoseStamped). It must give the summary
//! numbers that kanodo's own conversion of the sequence gives, keep the
//! file's own messages byte-identical, and say which topics it can use.
//!
//! Needs ROSBAGS_VENV (scripts/test.sh sets it); skipped without it, a
//! failure under CI=true.

mod common;

use common::{arg, kanodo_fails, kanodo_ok, rosbags_venv};
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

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

#[test]
fn evaluate_on_a_ros2_recording_equals_evaluate_on_the_conversion() {
    let Some(venv) = rosbags_venv() else { return };
    let dir = tempfile::tempdir().unwrap();
    // V1_01_easy's ground truth is a TUM file, poses only, which is what a
    // PoseStamped topic carries too (no velocity for dead reckoning).
    let asl = kanodo::fixtures::materialize("V1_01_easy", dir.path()).unwrap();
    let tum = asl.join("groundtruth.tum");
    let own = dir.path().join("own.mcap");
    kanodo_ok(&["convert", arg(&asl), arg(&own), "--groundtruth", arg(&tum), "--quiet"]);
    let foreign = rosbag2(&venv, &asl, &dir.path().join("ros2"), &["--tum", arg(&tum)]);

    let info = kanodo_ok(&["info", arg(&foreign)]);
    assert!(info.contains("imu topics:  /imu (sensor_msgs/msg/Imu)\n"), "{info}");
    assert!(info.contains("truth topics: /mocap/pose (geometry_msgs/msg/PoseStamped)\n"), "{info}");

    let original = messages(&foreign, &["/imu", "/mocap/pose"]);
    let evaluate = ["--model", "mlp", "--max-epochs", "3", "--quiet"];
    for file in [&own, &foreign] {
        let mut args = vec!["evaluate", arg(file)];
        args.extend(evaluate);
        kanodo_ok(&args);
    }
    assert_eq!(metrics(&foreign), metrics(&own));
    assert!(messages(&foreign, &["/imu", "/mocap/pose"]) == original, "the file's own messages changed");
    // The annotations sit under the same topics as in a converted file.
    let annotated = kanodo::log::info(&foreign).unwrap();
    let own_info = kanodo::log::info(&own).unwrap();
    let kanodo_topics = |i: &kanodo::log::FileInfo| {
        i.channels
            .iter()
            .filter(|c| c.topic.starts_with("/kanodo/"))
            .map(|c| c.topic.clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(kanodo_topics(&annotated), kanodo_topics(&own_info));
    // Named explicitly, the same topics give the same file's numbers again.
    kanodo_ok(&[
        "evaluate",
        arg(&foreign),
        "--imu",
        "/imu",
        "--truth",
        "/mocap/pose",
        "--model",
        "mlp",
        "--max-epochs",
        "3",
        "--quiet",
    ]);
    assert_eq!(metrics(&foreign), metrics(&own));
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
