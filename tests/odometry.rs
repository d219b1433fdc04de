//! `kanodo odometry` on the bundled recordings: the estimate is the same
//! with and without ground truth, the truth only judges, the embedded
//! model's provenance marks its own training flights in-sample, and bad
//! input is refused in one line before anything is written.

mod common;

use common::{arg as s, kanodo, kanodo_fails_in_one_line, kanodo_ok};
use kanodo::results::layout::{odometry_topic, OdometryChannel, ODOMETRY_NAME};
use std::fs;
use std::path::{Path, PathBuf};

/// The bundled sequence unpacked into `dir`, converted twice: with its
/// ground truth, and with the IMU and calibration alone.
fn with_and_without_truth(dir: &Path, sequence: &str) -> (PathBuf, PathBuf) {
    let with = common::converted_fixture(dir, sequence);
    let without = dir.join(format!("{sequence}.imu_only.mcap"));
    let folder = dir.join(sequence);
    kanodo_ok(&["convert", s(&folder), s(&without), "--streams", "imu", "--quiet"]);
    (with, without)
}

fn summary(mcap: &Path) -> serde_json::Value {
    let record =
        kanodo::log::read_metadata(mcap, ODOMETRY_NAME).unwrap().expect("odometry wrote its summary");
    serde_json::from_str(&record["json"]).unwrap()
}

fn row<'a>(summary: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    summary["judged"]["rows"].as_array().unwrap().iter().find(|r| r["name"] == name).unwrap()
}

#[test]
fn the_estimate_is_the_same_without_ground_truth_which_only_judges_it() {
    let dir = tempfile::tempdir().unwrap();
    let (with, without) = with_and_without_truth(dir.path(), "V1_01_easy");
    let judged = kanodo_ok(&["odometry", s(&with)]);
    let blind = kanodo_ok(&["odometry", s(&without)]);
    assert!(blind.contains("no ground truth in the file: the estimate is written, and no metric"), "{blind}");
    assert!(judged.contains("judged against the ground truth"), "{judged}");
    for channel in OdometryChannel::ESTIMATE {
        let topic = odometry_topic(channel);
        let (a, b) = (
            kanodo::log::read_messages(&with, &topic).unwrap(),
            kanodo::log::read_messages(&without, &topic).unwrap(),
        );
        assert!(!a.is_empty(), "{topic} is empty");
        assert!(a == b, "{topic} differs between the file with ground truth and the one without");
    }
    for channel in OdometryChannel::JUDGED {
        let topic = odometry_topic(channel);
        assert!(!kanodo::log::read_messages(&with, &topic).unwrap().is_empty(), "{topic}");
        assert!(kanodo::log::read_messages(&without, &topic).unwrap().is_empty(), "{topic} without truth");
    }
    assert!(summary(&without).get("judged").is_none());
    // The embedded model never saw V1_01_easy: judged, it is far ahead of
    // the IMU alone in the same filter and keeps its tilt within a few degrees.
    let judged = summary(&with);
    assert!(judged["model"]["in_sample"].is_null(), "{judged}");
    let (ours, imu) = (row(&judged, "kan_ekf"), row(&judged, "imu_ekf"));
    let ate = |r: &serde_json::Value| r["ate_m"].as_f64().unwrap();
    assert!(ate(ours) * 50.0 < ate(imu), "ATE {} against the IMU alone's {}", ate(ours), ate(imu));
    assert!(ours["attitude"]["roll_pitch_rmse_deg"].as_f64().unwrap() < 5.0, "{ours}");
    assert_eq!(judged["filter"]["init"], "auto");
    assert!(judged["start"]["window_s"].as_f64().unwrap() > 0.9);

    // Running it again replaces its channels instead of adding to them.
    let before = kanodo::log::read_messages(&with, &odometry_topic(OdometryChannel::Pose)).unwrap();
    kanodo_ok(&["odometry", s(&with)]);
    assert_eq!(kanodo::log::read_messages(&with, &odometry_topic(OdometryChannel::Pose)).unwrap(), before);
}

#[test]
fn a_training_flight_of_the_model_is_marked_in_sample() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = common::converted_fixture(dir.path(), "V1_02_medium");
    let out = kanodo(&["odometry", s(&mcap)]);
    assert!(out.status.success(), "{}", common::stderr(&out));
    let stderr = common::stderr(&out);
    assert!(stderr.contains("warning: the model was trained or validated on V1_02_medium"), "{stderr}");
    assert_eq!(summary(&mcap)["model"]["in_sample"], serde_json::json!(["V1_02_medium"]));
    // evaluate with the same model file says so too, and marks the row.
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/euroc-imu0.json");
    let out = kanodo(&["evaluate", s(&mcap), "--weights", model, "--split", "all", "--quiet"]);
    assert!(out.status.success(), "{}", common::stderr(&out));
    let stderr = common::stderr(&out);
    assert!(stderr.contains("warning: the kan model was trained or validated on V1_02_medium"), "{stderr}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("IN-SAMPLE"));
    let evaluated = common::summary_json(&mcap);
    assert_eq!(evaluated["models"][0]["in_sample"], serde_json::json!(["V1_02_medium"]));
    // A recording it never saw is not.
    let unseen = common::converted_fixture(dir.path(), "V1_01_easy");
    let out = kanodo(&["evaluate", s(&unseen), "--weights", model, "--split", "all", "--quiet"]);
    assert!(out.status.success() && !common::stderr(&out).contains("in-sample"), "{}", common::stderr(&out));
}

#[test]
fn bad_input_is_refused_in_one_line_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (with, _) = with_and_without_truth(dir.path(), "V1_01_easy");
    let folder = dir.path().join("V1_01_easy");
    // No IMU stream.
    let truth_only = dir.path().join("truth_only.mcap");
    kanodo_ok(&[
        "convert",
        s(&folder),
        s(&truth_only),
        "--streams",
        "groundtruth",
        "--groundtruth",
        s(&folder.join("groundtruth.tum")),
        "--quiet",
    ]);
    // No noise model: the calibration files removed.
    let bare = dir.path().join("bare");
    copy_tree(&folder, &bare);
    fs::remove_file(bare.join("mav0/imu0/sensor.yaml")).unwrap();
    let no_noise = dir.path().join("no_noise.mcap");
    kanodo_ok(&["convert", s(&bare), s(&no_noise), "--streams", "imu", "--quiet"]);
    // 100 Hz: every other IMU row.
    let slow = dir.path().join("slow");
    copy_tree(&folder, &slow);
    let csv = slow.join("mav0/imu0/data.csv");
    let text = fs::read_to_string(&csv).unwrap();
    let kept: Vec<&str> =
        text.lines().enumerate().filter(|(i, l)| l.starts_with('#') || i % 2 == 1).map(|(_, l)| l).collect();
    fs::write(&csv, kept.join("\n") + "\n").unwrap();
    let slow_mcap = dir.path().join("slow.mcap");
    kanodo_ok(&["convert", s(&slow), s(&slow_mcap), "--streams", "imu", "--quiet"]);
    let not_model = dir.path().join("notmodel.json");
    fs::write(&not_model, b"{\"a\": 1}").unwrap();
    for (args, expected) in [
        (vec![s(&truth_only)], "truth_only.mcap has no IMU stream"),
        (vec![s(&no_noise)], "has no imu0/sensor.yaml noise value"),
        (vec![s(&slow_mcap)], "its IMU runs at 100 Hz, but the model reads windows of a 200 Hz IMU"),
        (vec![s(&with), "--init", "rest"], "--init rest needs the recording to start still"),
        (vec![s(&with), "--weights", s(&not_model)], "notmodel.json is not a kanodo model file"),
        (vec![s(&with), "--weights", s(&truth_only)], "is not a kanodo model file (it is an MCAP file)"),
    ] {
        let file = args[0];
        let before = fs::read(file).unwrap();
        let mut full = vec!["odometry"];
        full.extend(args.iter().copied());
        let err = kanodo_fails_in_one_line(&full);
        assert!(err.contains(expected), "{full:?}: {err}");
        assert_eq!(fs::read(file).unwrap(), before, "{full:?} changed the file");
    }
    let err = kanodo_fails_in_one_line(&["odometry", s(&with), "--init", "velocity=1,2"]);
    assert!(err.contains("expected auto, rest, or velocity=VX,VY,VZ,roll=DEG,pitch=DEG"), "{err}");
    // A given start runs, and is the one the summary names.
    kanodo_ok(&[
        "odometry",
        s(&with),
        "--init",
        "velocity=0,0,0,roll=0,pitch=0",
        "--mcap-out",
        s(&dir.path().join("given.mcap")),
    ]);
    assert_eq!(summary(&dir.path().join("given.mcap"))["filter"]["init"], "given");
}

fn copy_tree(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for entry in fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// A model trained by evaluate records the recording it learned from, so
/// scoring it there again is marked in-sample too.
#[test]
fn a_model_trained_by_evaluate_records_its_recording() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = common::converted_synthetic(dir.path(), "synth.mcap", 2, 16, 8);
    let model = dir.path().join("kan.json");
    kanodo_ok(&[
        "evaluate",
        s(&mcap),
        "--model",
        "kan",
        "--max-epochs",
        "1",
        "--model-out",
        s(&model),
        "--quiet",
    ]);
    let file: serde_json::Value = serde_json::from_str(&fs::read_to_string(&model).unwrap()).unwrap();
    let provenance = &file["provenance"];
    assert_eq!(provenance["trained_on"][0]["name"], "SYNTH_01_generated", "{provenance}");
    assert_eq!(provenance["trained_on"][0]["imu_hash"].as_str().unwrap().len(), 16);
    assert_eq!(provenance["kanodo_version"], env!("CARGO_PKG_VERSION"));
    let out = kanodo(&["evaluate", s(&mcap), "--weights", s(&model), "--split", "all", "--quiet"]);
    assert!(out.status.success(), "{}", common::stderr(&out));
    assert!(common::stderr(&out).contains("the kan model was trained or validated on SYNTH_01_generated"));
}
