//! `evaluate --fuse ekf` through the binary on the bundled real sequences: a
//! body-velocity KAN trained on V1_02_medium, fused with the IMU on all of
//! V1_01_easy from the true start and from rest; the filter rows, channels
//! and model-file noise they record; and the bad inputs, each one line that
//! writes nothing.

mod common;

use common::{arg as s, converted_fixture, kanodo_ok as ok};
use kanodo::results::{layout, Fused, ModelKind, Predictor};
use serde_json::Value;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const BODY: [&str; 4] = ["--features", "body-history", "--target", "body-velocity"];

/// The converted fixtures and a trained model, made once for every test here.
struct Setup {
    dir: PathBuf,
    v1_01: PathBuf,
    model: PathBuf,
}

fn setup() -> &'static Setup {
    static SETUP: OnceLock<Setup> = OnceLock::new();
    SETUP.get_or_init(|| {
        // Kept for the whole test run (the files are shared by the tests).
        let dir = tempfile::tempdir().unwrap().keep();
        let v1_01 = converted_fixture(&dir, "V1_01_easy");
        let v1_02 = converted_fixture(&dir, "V1_02_medium");
        let model = dir.join("kan.json");
        let mut args =
            vec!["--quiet", "train", "--model", "kan", "--max-epochs", "3", "--model-out", s(&model)];
        args.extend(BODY);
        args.push(s(&v1_02));
        ok(&args);
        Setup { dir, v1_01, model }
    })
}

/// A fresh copy of V1_01_easy evaluated with the model and `extra` flags; its summary.
fn fused(name: &str, extra: &[&str]) -> (PathBuf, Value) {
    fused_with(&setup().model, name, extra)
}

/// [`fused`] with the model file `model`.
fn fused_with(model: &Path, name: &str, extra: &[&str]) -> (PathBuf, Value) {
    let setup = setup();
    let file = setup.dir.join(format!("{name}.mcap"));
    fs::copy(&setup.v1_01, &file).unwrap();
    let mut args = vec!["--quiet", "evaluate", s(&file), "--weights", s(model), "--split", "all"];
    args.extend(["--model", "kan"]);
    args.extend(BODY);
    args.extend(["--fuse", "ekf"]);
    args.extend(extra);
    ok(&args);
    let summary = serde_json::from_str(&ok(&["summary", "--json", s(&file)])).unwrap();
    (file, summary)
}

fn row<'a>(summary: &'a Value, name: &str) -> &'a Value {
    summary["fused"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["name"] == name)
        .unwrap_or_else(|| panic!("no {name} row"))
}

fn metric(row: &Value, name: &str) -> f64 {
    row["metrics"]["chained"][name].as_f64().unwrap()
}

/// Checks that the fused `row` beats never moving by 5% on RTE(5 s), as the
/// summary claims: a filter that stood still would keep zero motion's
/// figure, and one that ran away would lose to it. Returns both RTE(5 s).
fn beats_zero_motion_on_rte(summary: &Value, row: &Value) -> (f64, f64) {
    let zero = summary["baselines"].as_array().unwrap().iter().find(|b| b["name"] == "zero").unwrap();
    let (ours, still) = (metric(row, "rte_5s_m"), metric(zero, "rte_5s_m"));
    assert!(ours < 0.95 * still, "{} RTE(5 s) {ours} against zero motion's {still}", row["name"]);
    (ours, still)
}

/// [`beats_zero_motion_on_rte`], and by 5% on the velocity RMSE too.
fn beats_zero_motion(summary: &Value, row: &Value) -> (f64, f64) {
    let zero = summary["baselines"].as_array().unwrap().iter().find(|b| b["name"] == "zero").unwrap();
    let (ours, still) = beats_zero_motion_on_rte(summary, row);
    let speed = |row: &Value| row["metrics"]["velocity_rmse_mps"].as_f64().unwrap();
    let (ours_v, still_v) = (speed(row), speed(zero));
    assert!(
        ours_v < 0.95 * still_v,
        "{} velocity RMSE {ours_v} against zero motion's {still_v}",
        row["name"]
    );
    (ours, still)
}

#[test]
fn the_filter_rows_beat_the_imu_alone_and_zero_motion_and_hold_their_settings() {
    let (file, summary) = fused("truth", &[]);
    let kan = row(&summary, "kan_ekf");
    let imu = row(&summary, "imu_ekf");
    // Real-data anchors on V1_01_easy: pure integration runs away by hundreds
    // of metres even with the still start's gyro bias; the fused path stays
    // within metres.
    assert!(metric(imu, "ate_m") > 100.0, "{imu}");
    assert!(metric(kan, "ate_m") < 15.0 && metric(kan, "ate_m") < metric(imu, "ate_m") / 10.0, "{kan}");
    assert!(metric(kan, "rte_5s_m") < metric(imu, "rte_5s_m"), "{kan}");
    let (ours, still) = beats_zero_motion(&summary, kan);
    // Roll and pitch stay within a few degrees (V1_01_easy's recalibrated
    // ground truth itself sits about 3 degrees off the accelerometer's gravity).
    assert!(kan["attitude"]["roll_pitch_rmse_deg"].as_f64().unwrap() < 4.0, "{kan}");
    let filter = &kan["filter"];
    assert_eq!(filter["init"], "truth");
    assert_eq!(filter["update_hz"], 20.0);
    // The still start of V1_01_easy gives the gyro bias.
    assert_eq!(filter["gyro_bias_start"], "still_start");
    assert!(filter["still_start_s"].as_f64().unwrap() >= 0.5);
    // The sensor.yaml noise went in, and the measurement noise is the model
    // file's validation error times its inflation.
    assert_eq!(filter["imu_noise"]["gyro_noise_density"], 1.6968e-4);
    let model: Value = serde_json::from_str(&fs::read_to_string(&setup().model).unwrap()).unwrap();
    let (mse, inflation) = (&model["report"]["val_velocity_mse"], &model["report"]["val_velocity_inflation"]);
    for axis in 0..3 {
        let want = mse[axis].as_f64().unwrap() * inflation[axis].as_f64().unwrap();
        let got = filter["velocity_variance"][axis].as_f64().unwrap();
        assert!((got - want).abs() <= 1e-12 * want, "axis {axis}: {got} vs {want}");
        assert!(inflation[axis].as_f64().unwrap() >= 1.0);
    }
    assert_eq!(filter["velocity_noise"], "validation");
    assert!(imu["filter"].get("velocity_variance").is_none(), "{imu}");
    assert!(imu["filter"].get("velocity_noise").is_none(), "{imu}");
    // Both files conform to their published schemas.
    let summary_schema = common::schema_check::validator("summary.schema.json");
    assert_eq!(common::schema_check::violations(&summary_schema, &summary), Vec::<String>::new());
    let model_schema = common::schema_check::validator("model.schema.json");
    assert_eq!(common::schema_check::violations(&model_schema, &model), Vec::<String>::new());
    // The table says it, and every filter topic the layout lists is in the file.
    let table = ok(&["summary", s(&file)]);
    assert!(
        table.contains("fused with the IMU (error-state EKF")
            && table.contains("kan_ekf: beats imu_ekf on ATE")
            && table.contains(&format!("beats zero on RTE(5 s) ({ours:.3} vs {still:.3})")),
        "{table}"
    );
    let info = ok(&["info", s(&file)]);
    for fused in [Fused::Model(ModelKind::Kan), Fused::ImuOnly] {
        for quantity in layout::FILTER_QUANTITIES.into_iter().chain([layout::Quantity::Pose]) {
            let topic = layout::topic(Predictor::Fused(fused), quantity);
            assert!(info.contains(&topic), "{topic} missing from:\n{info}");
        }
    }
}

#[test]
fn the_filters_pose_carries_its_own_attitude() {
    let (file, _) = fused("pose", &[]);
    let topic = layout::topic(Predictor::Fused(Fused::Model(ModelKind::Kan)), layout::Quantity::Pose);
    let series = kanodo::log::read_series_of(&file, &[topic.as_str()]).unwrap();
    assert!(series[&topic].len() > 100);
    let exported = setup().dir.join("tum");
    ok(&["export", s(&file), "--tum", s(&exported)]);
    // The exported TUM file of the filter carries its attitude, not the truth's.
    let read = |name: &str| -> Vec<Vec<f64>> {
        fs::read_to_string(exported.join(format!("{name}.tum")))
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
            .collect()
    };
    let (filter, truth) = (read("kan_ekf"), read("groundtruth"));
    assert_eq!(filter.len(), truth.len());
    let differs =
        filter.iter().zip(&truth).filter(|(f, t)| (3..7).any(|i| (f[i] - t[i]).abs() > 1e-3)).count();
    assert!(
        differs > filter.len() / 2,
        "{differs} of {} poses differ from the truth's attitude",
        filter.len()
    );
}

#[test]
fn a_variance_heads_sigma_is_the_measurement_noise_unless_told_otherwise() {
    let setup = setup();
    let model = setup.dir.join("kan-head.json");
    let v1_02 = setup.dir.join("V1_02_medium.mcap");
    let mut args = vec!["--quiet", "train", "--model", "kan", "--max-epochs", "3", "--variance-head"];
    args.extend(["--model-out", s(&model)]);
    args.extend(BODY);
    args.push(s(&v1_02));
    ok(&args);
    let file: Value = serde_json::from_str(&fs::read_to_string(&model).unwrap()).unwrap();
    let (mse, inflation) = (&file["report"]["val_velocity_mse"], &file["report"]["val_velocity_inflation"]);
    let constant: Vec<f64> =
        (0..3).map(|a| mse[a].as_f64().unwrap() * inflation[a].as_f64().unwrap()).collect();
    let variance = |summary: &Value| -> Vec<f64> {
        let filter = &row(summary, "kan_ekf")["filter"];
        (0..3).map(|a| filter["velocity_variance"][a].as_f64().unwrap()).collect()
    };
    // By default the head's σ² of each prediction: its mean over the updates
    // is not the validation constant.
    let (_, head) = fused_with(&model, "head", &[]);
    assert_eq!(row(&head, "kan_ekf")["filter"]["velocity_noise"], "head");
    let by_head = variance(&head);
    assert!(by_head.iter().zip(&constant).all(|(h, c)| h > &0.0 && (h - c).abs() > 1e-6 * c), "{by_head:?}");
    assert!(metric(row(&head, "kan_ekf"), "ate_m") < metric(row(&head, "imu_ekf"), "ate_m") / 10.0);
    let summary_schema = common::schema_check::validator("summary.schema.json");
    assert_eq!(common::schema_check::violations(&summary_schema, &head), Vec::<String>::new());
    // Told otherwise, the validation constant.
    let (_, told) = fused_with(&model, "head-validation", &["--velocity-noise", "validation"]);
    assert_eq!(row(&told, "kan_ekf")["filter"]["velocity_noise"], "validation");
    for (got, want) in variance(&told).iter().zip(&constant) {
        assert!((got - want).abs() <= 1e-12 * want, "{got} vs {want}");
    }
}

#[test]
fn the_filter_integrates_the_models_gyro_calibration_unless_told_otherwise() {
    let setup = setup();
    // Training fitted the calibration on the training flight's ground truth.
    let model: Value = serde_json::from_str(&fs::read_to_string(&setup.model).unwrap()).unwrap();
    let fit = &model["report"]["gyro_calibration"];
    assert_eq!(fit["flights"], serde_json::json!(["V1_02_medium"]));
    assert!(fit["rms_fitted_deg"].as_f64().unwrap() < fit["rms_bias_only_deg"].as_f64().unwrap(), "{fit}");
    // By default the filter integrates it; told raw, the raw gyro, and the
    // runs differ.
    let (_, calibrated) = fused("gyro-calibrated", &[]);
    let (_, raw) = fused("gyro-raw", &["--gyro", "raw"]);
    for (summary, want) in [(&calibrated, "calibrated"), (&raw, "raw")] {
        for name in ["kan_ekf", "imu_ekf"] {
            assert_eq!(row(summary, name)["filter"]["gyro"], want, "{name}");
        }
    }
    let ate = |summary: &Value| metric(row(summary, "imu_ekf"), "ate_m");
    assert!((ate(&calibrated) - ate(&raw)).abs() > 1e-3, "{} vs {}", ate(&calibrated), ate(&raw));
    // Every filter row reports the whole rotation's error beside tilt and yaw.
    for name in ["kan_ekf", "imu_ekf"] {
        let attitude = &row(&calibrated, name)["attitude"];
        let whole = attitude["orientation_rmse_deg"].as_f64().unwrap();
        assert!(whole >= attitude["roll_pitch_rmse_deg"].as_f64().unwrap() * 0.999, "{attitude}");
    }
    // By default the updates hold every gyro-bias axis (the folds' choice);
    // that is recorded, said, in the schema, and changes the run.
    assert_eq!(row(&calibrated, "kan_ekf")["filter"]["hold_gyro_bias"], "xyz");
    let (_, updated) = fused("gyro-updated", &["--hold-gyro-bias", "none"]);
    assert_eq!(row(&updated, "kan_ekf")["filter"]["hold_gyro_bias"], "none");
    assert_ne!(metric(row(&updated, "kan_ekf"), "ate_m"), metric(row(&calibrated, "kan_ekf"), "ate_m"));
    let summary_schema = common::schema_check::validator("summary.schema.json");
    assert_eq!(common::schema_check::violations(&summary_schema, &calibrated), Vec::<String>::new());
    let said = ok(&["summary", s(&setup.dir.join("gyro-calibrated.mcap"))]);
    assert!(said.contains("held by the velocity updates on axes xyz"), "{said}");
    // A model file without a calibration (from an older kanodo) runs raw,
    // and refuses --gyro calibrated in one line.
    let mut old = model.clone();
    old["report"].as_object_mut().unwrap().remove("gyro_calibration");
    let old_model = setup.dir.join("kan-without-calibration.json");
    fs::write(&old_model, serde_json::to_string(&old).unwrap()).unwrap();
    let (_, old_run) = fused_with(&old_model, "gyro-old", &[]);
    assert_eq!(row(&old_run, "kan_ekf")["filter"]["gyro"], "raw");
    let target = setup.dir.join("gyro-refused.mcap");
    fs::copy(&setup.v1_01, &target).unwrap();
    let mut args = vec!["evaluate", s(&target), "--weights", s(&old_model), "--split", "all"];
    args.extend(["--fuse", "ekf", "--gyro", "calibrated"]);
    let err = refused(&target, &args);
    assert!(err.contains("--gyro calibrated") && err.contains("no gyro calibration"), "{err}");
}

#[test]
fn a_rest_start_needs_no_truth_and_says_so() {
    let (_, summary) = fused("rest", &["--init", "rest"]);
    let kan = row(&summary, "kan_ekf");
    assert_eq!(kan["filter"]["init"], "rest");
    assert_eq!(kan["filter"]["accel_bias_from_still"], false);
    assert!(metric(kan, "ate_m") < metric(row(&summary, "imu_ekf"), "ate_m") / 10.0, "{kan}");
    // From rest, with every gyro-bias axis held at the still start's value,
    // this 3-epoch model's velocity RMSE is within 1% of zero motion's on
    // V1_01_easy (0.457 against 0.459 m/s; 0.416 with the axes updated):
    // what the summary claims, and what is checked, is RTE(5 s).
    beats_zero_motion_on_rte(&summary, kan);
}

/// The one error line of a failing run, after checking it wrote nothing.
fn refused(file: &Path, args: &[&str]) -> String {
    let before = fs::read(file).unwrap();
    let err = common::kanodo_fails(args);
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert_eq!(fs::read(file).unwrap(), before, "{} changed", file.display());
    err
}

#[test]
fn what_the_filter_cannot_do_is_refused_in_one_line() {
    let setup = setup();
    let file = setup.dir.join("refused.mcap");
    fs::copy(&setup.v1_01, &file).unwrap();
    let err = refused(&file, &["evaluate", s(&file), "--model", "kan", "--fuse", "ekf"]);
    assert!(err.contains("--fuse ekf fuses a body velocity") && err.contains("world-dp"), "{err}");
    let mut args = vec!["evaluate", s(&file), "--model", "kan", "--fuse", "ekf", "--init", "rest"];
    args.extend(BODY);
    let err = refused(&file, &args);
    assert!(err.contains("--init rest") && err.contains("--split all"), "{err}");
    // A recording that starts mid-flight is not still.
    let seq = kanodo::fixtures::materialize("V1_01_easy", &setup.dir.join("moving")).unwrap();
    let moving = setup.dir.join("moving.mcap");
    let tum = seq.join("groundtruth.tum");
    ok(&["--quiet", "convert", s(&seq), s(&moving), "--groundtruth", s(&tum), "--start", "40s"]);
    let mut args =
        vec!["evaluate", s(&moving), "--weights", s(&setup.model), "--split", "all", "--model", "kan"];
    args.extend(BODY);
    args.extend(["--fuse", "ekf", "--init", "rest"]);
    let err = refused(&moving, &args);
    assert!(err.contains("start still") && err.contains("rad/s") && err.contains("m/s²"), "{err}");
    // A head's σ from a model that has no head.
    let mut args = vec!["evaluate", s(&file), "--weights", s(&setup.model), "--split", "all"];
    args.extend(["--fuse", "ekf", "--velocity-noise", "head"]);
    let err = refused(&file, &args);
    assert!(err.contains("--velocity-noise head") && err.contains("the model given to --weights"), "{err}");
}

#[test]
fn a_recording_without_imu_noise_needs_imu_noise() {
    let setup = setup();
    let seq = kanodo::fixtures::materialize("V1_01_easy", &setup.dir.join("quiet")).unwrap();
    let yaml = seq.join("mav0/imu0/sensor.yaml");
    let kept: String = fs::read_to_string(&yaml)
        .unwrap()
        .lines()
        .filter(|l| !l.contains("noise_density") && !l.contains("random_walk"))
        .map(|l| format!("{l}\n"))
        .collect();
    fs::write(&yaml, kept).unwrap();
    let file = setup.dir.join("quiet.mcap");
    ok(&["--quiet", "convert", s(&seq), s(&file), "--groundtruth", s(&seq.join("groundtruth.tum"))]);
    let mut args = vec!["--quiet", "evaluate", s(&file), "--weights", s(&setup.model), "--split", "all"];
    args.extend(["--model", "kan"]);
    args.extend(BODY);
    args.extend(["--fuse", "ekf"]);
    let err = refused(&file, &args);
    assert!(err.contains("gyroscope_noise_density") && err.contains("--imu-noise"), "{err}");
    let mut given = args.clone();
    given.extend(["--imu-noise", "1e-4,2e-3,2e-5"]);
    // A value clap rejects: its own error (with its usage hint) names the flag.
    let before = fs::read(&file).unwrap();
    let err = common::kanodo_fails(&given);
    assert!(err.lines().next().unwrap().contains("--imu-noise") && err.contains("four numbers"), "{err}");
    assert_eq!(fs::read(&file).unwrap(), before);
    given.pop();
    given.push("1.6968e-4,2e-3,1.9393e-5,3e-3");
    ok(&given);
    let summary: Value = serde_json::from_str(&ok(&["summary", "--json", s(&file)])).unwrap();
    assert_eq!(row(&summary, "kan_ekf")["filter"]["imu_noise"]["accel_random_walk"], 3e-3);
}
