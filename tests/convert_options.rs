//! What `convert` adds beyond the raw streams and what it can leave out:
//! camera calibrations and IMU noise from the sensor.yaml files, and the
//! `--streams` / `--no-images` / `--start` / `--end` selection.

mod common;

use common::{arg as s, kanodo, kanodo_ok as ok};

use foxglove::schemas::{CameraCalibration, FrameTransforms};
use foxglove::Decode;
use kanodo::log::info;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Every message of `topic` as (log time, data).
fn messages(mcap: &Path, topic: &str) -> Vec<(u64, Vec<u8>)> {
    let bytes = std::fs::read(mcap).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == topic)
        .map(|m| (m.log_time, m.data.into_owned()))
        .collect()
}

fn message_counts(mcap: &Path) -> BTreeMap<String, u64> {
    info(mcap).unwrap().channels.iter().map(|c| (c.topic.clone(), c.message_count)).collect()
}

fn converted(dir: &Path, extra: &[&str]) -> PathBuf {
    let seq = common::synthetic_recording(dir, 6, 16, 12);
    let mcap = dir.join(format!("out{}.mcap", extra.join("_").replace(['/', '.'], "-")));
    let mut args = vec!["convert", s(&seq), s(&mcap), "--quiet"];
    args.extend_from_slice(extra);
    ok(&args);
    mcap
}

#[test]
fn cameras_get_their_calibration_once_in_their_tf_static_frame() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = converted(dir.path(), &[]);
    let tf_static = messages(&mcap, "/tf_static");
    let children: Vec<String> = FrameTransforms::decode(&tf_static[0].1[..])
        .unwrap()
        .transforms
        .into_iter()
        .map(|t| t.child_frame_id)
        .collect();
    for camera in ["cam0", "cam1"] {
        let calibrations = messages(&mcap, &format!("/{camera}/camera_info"));
        assert_eq!(calibrations.len(), 1, "{camera}");
        let (t, data) = &calibrations[0];
        // At the recording's first sample, with the static frame tree.
        assert_eq!(*t, tf_static[0].0);
        let c = CameraCalibration::decode(&data[..]).unwrap();
        assert!(children.contains(&c.frame_id), "{} not in /tf_static {children:?}", c.frame_id);
        assert_eq!(c.frame_id, camera);
        assert_eq!((c.width, c.height), (16, 12));
        assert_eq!(c.distortion_model, "plumb_bob");
        assert_eq!(c.d, [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0]);
        assert_eq!(c.k, [458.654, 0.0, 8.0, 0.0, 457.296, 6.0, 0.0, 0.0, 1.0]);
        assert_eq!(c.p, [458.654, 0.0, 8.0, 0.0, 0.0, 457.296, 6.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        assert_eq!(c.r, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    }
}

#[test]
fn imu_messages_carry_the_discrete_noise_of_sensor_yaml() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = converted(dir.path(), &[]);
    let imu = messages(&mcap, "/imu0");
    // CDR: 4-byte encapsulation, stamp (8), frame_id "imu0" (4 + 5), padding
    // to 8, then orientation (4 doubles) and its covariance (9), angular
    // velocity (3), its covariance (9), linear acceleration (3), its covariance (9).
    let doubles = |data: &[u8]| -> Vec<f64> {
        data[4 + 24..].chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap())).collect()
    };
    // sigma_d = sigma_c / sqrt(dt), dt = 1 / 200 Hz.
    let gyro = (1.6968e-4f64 / (1.0f64 / 200.0).sqrt()).powi(2);
    let accel = (2.0e-3f64 / (1.0f64 / 200.0).sqrt()).powi(2);
    let diagonal = |v: f64| vec![v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, v];
    for (_, data) in [&imu[0], &imu[imu.len() - 1]] {
        let values = doubles(data);
        assert_eq!(values.len(), 37);
        assert_eq!(values[4], -1.0, "orientation covariance says: no orientation");
        assert_eq!(values[16..25], diagonal(gyro)[..]);
        assert_eq!(values[28..37], diagonal(accel)[..]);
    }
}

#[test]
fn streams_and_time_range_select_what_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let all = converted(dir.path(), &[]);
    let (first, _) = info(&all).unwrap().time_range_ns.unwrap();
    let selected = converted(dir.path(), &["--streams", "imu,groundtruth", "--start", "1.5s", "--end", "2s"]);
    let counts = message_counts(&selected);
    let topics: Vec<&str> = counts.keys().map(String::as_str).collect();
    assert_eq!(
        topics,
        [
            "/groundtruth/accel_bias",
            "/groundtruth/gyro_bias",
            "/groundtruth/pose",
            "/groundtruth/velocity",
            "/imu0",
            "/tf",
            "/tf_static"
        ]
    );
    // 200 Hz over [1.5 s, 2 s): 100 samples each.
    assert_eq!(counts["/imu0"], 100);
    assert_eq!(counts["/groundtruth/pose"], 100);
    let (start, end) = info(&selected).unwrap().time_range_ns.unwrap();
    assert_eq!(start, first + 1_500_000_000);
    assert!(end < first + 2_000_000_000);
    let recording = kanodo::log::read_metadata(&selected, "recording").unwrap().unwrap();
    assert_eq!(recording["streams"], "imu,groundtruth");
    assert_eq!((recording["start"].as_str(), recording["end"].as_str()), ("1.5s", "2s"));

    // Absolute nanoseconds (`mcap filter`'s log times) after an @: the same range.
    let (start, end) = (format!("@{}", first + 1_500_000_000), format!("@{}", first + 2_000_000_000));
    let absolute = converted(dir.path(), &["--streams", "imu,groundtruth", "--start", &start, "--end", &end]);
    assert_eq!(message_counts(&absolute), counts);

    let no_images = converted(dir.path(), &["--no-images"]);
    let counts = message_counts(&no_images);
    assert!(counts.keys().all(|t| !t.starts_with("/cam")), "{counts:?}");
    assert!(counts.contains_key("/vicon0/pose") && counts.contains_key("/imu0"));
}

#[test]
fn a_selection_that_leaves_nothing_is_an_error_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let seq = common::synthetic_recording(dir.path(), 2, 8, 8);
    let out = dir.path().join("empty.mcap");
    std::fs::write(&out, b"old").unwrap();
    for (args, message) in [
        (vec!["--start", "1000s"], "the selection leaves nothing to convert: no sample of any stream in ["),
        (
            vec!["--streams", "leica"],
            "--streams names leica, but SYNTH_01_generated has no mav0/leica0/data.csv",
        ),
        (vec!["--start", "2s", "--end", "1s"], "must come before --end"),
    ] {
        let mut full = vec!["convert", s(&seq), s(&out)];
        full.extend(args);
        let result = kanodo(&full);
        assert!(!result.status.success(), "{full:?}");
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert!(stderr.contains(message), "{full:?}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
    }
    assert_eq!(std::fs::read(&out).unwrap(), b"old");
    for bad in
        [vec!["--start", "1.5"], vec!["--streams", "imu,lidar"], vec!["--no-images", "--streams", "imu"]]
    {
        let mut full = vec!["convert", s(&seq), s(&out)];
        full.extend(bad);
        assert!(!kanodo(&full).status.success(), "{full:?}");
    }
}
