//! Learned inertial odometry end to end through the binary: `kanodo train` on
//! several recordings with one scaler fitted on the training files only,
//! zero-shot `evaluate --split all` with the stored linear baseline, seeds,
//! and the bad inputs that must fail with one line and leave nothing written.

mod common;

use common::{arg as s, converted_fixture as converted, kanodo_fails_in_one_line as fails, kanodo_ok as ok};
use kanodo::dataset::{build_split, DatasetOptions, FeatureSet, Scalers, SplitPlan, Target};
use kanodo::log::read_recording;
use serde_json::Value;
use std::fs;
use std::path::Path;
use std::process::Command;

const BODY: [&str; 4] = ["--features", "body-history", "--target", "body-velocity"];

fn body_options() -> DatasetOptions {
    DatasetOptions {
        features: FeatureSet::BodyHistory,
        target: Target::BodyVelocity,
        ..DatasetOptions::default()
    }
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

/// The scaler `train` must fit: the training windows of exactly these files.
fn expected_scalers(files: &[&Path], plan: SplitPlan) -> Scalers {
    let data: Vec<_> = files
        .iter()
        .map(|f| {
            let r = read_recording(f).unwrap();
            build_split(&r.imu, &r.ground_truth, &body_options(), plan).unwrap()
        })
        .collect();
    let parts: Vec<_> = data.iter().map(|d| (&d.aligned, &d.train)).collect();
    Scalers::fit(&parts, &body_options()).unwrap()
}

fn assert_close(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() <= 1e-9 * w.abs().max(1.0), "{what}: {g} vs {w}");
    }
}

/// Trains a `kind` model on body-history windows of `file` for one epoch.
fn train_quickly(kind: &str, out: &Path, file: &Path) {
    let mut args = vec!["train", "--model", kind, "--model-out", s(out), s(file)];
    args.extend(BODY);
    args.extend(["--max-epochs", "1", "--batch-size", "256", "--quiet"]);
    ok(&args);
}

/// Evaluates the body-history KAN file `model` on all of `file`; its summary.
fn evaluated_with(model: &Path, file: &Path) -> Value {
    let mut args =
        vec!["evaluate", s(file), "--weights", s(model), "--split", "all", "--model", "kan", "--quiet"];
    args.extend(BODY);
    ok(&args);
    common::summary_json(file)
}

/// The kan row of a summary.
fn kan_row(summary: &Value) -> &Value {
    summary["models"].as_array().unwrap().iter().find(|m| m["name"] == "kan").expect("a kan row")
}

#[test]
fn train_on_many_files_fits_one_scaler_on_the_training_files_only_then_tests_zero_shot() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (converted(dir.path(), "V1_02_medium"), converted(dir.path(), "V1_01_easy"));
    let model = dir.path().join("kan.json");
    let quick = ["--max-epochs", "1", "--batch-size", "256", "--quiet"];

    // Both files train, each validating on its chronological tail.
    let mut args = vec!["train", "--model", "kan", "--model-out", s(&model), s(&a), s(&b)];
    args.extend(BODY);
    args.extend(quick);
    let table = ok(&args);
    assert!(table.contains("V1_02_medium.mcap") && table.contains("linear baseline"), "{table}");
    let file = json(&model);
    let both = expected_scalers(&[&a, &b], SplitPlan::TrainWithTail);
    assert_close(&numbers(&file["feature_scaler"]["mean"]), &both.feature.mean, "two-file feature mean");
    assert_close(&numbers(&file["target_scaler"]["std"]), &both.target.std, "two-file target std");
    assert!(file["baselines"]["linear"]["weights"].as_array().unwrap().len() == 124 * 3, "stored ridge");

    // --val B: B's windows only select, they never reach the scaler.
    let mut args = vec!["train", "--model", "kan", "--model-out", s(&model), s(&a), "--val", s(&b)];
    args.extend(BODY);
    args.extend(quick);
    ok(&args);
    let file = json(&model);
    let only_a = expected_scalers(&[&a], SplitPlan::TrainOnly);
    assert_close(&numbers(&file["feature_scaler"]["mean"]), &only_a.feature.mean, "scaler of A alone");
    assert_ne!(only_a.feature.mean, both.feature.mean);

    // Zero-shot on the whole of B, with the baselines stored in the model.
    let mut args = vec!["evaluate", s(&b), "--weights", s(&model), "--split", "all", "--model", "kan"];
    args.extend(BODY);
    args.push("--quiet");
    let table = ok(&args);
    assert!(table.contains("ground-truth attitude") && table.contains("vel m/s"), "{table}");
    let summary: Value = serde_json::from_str(&ok(&["summary", s(&b), "--json"])).unwrap();
    assert_eq!(summary["splits"]["train_windows"], 0);
    assert_eq!(summary["target"], "body-velocity");
    assert_eq!(summary["history_ms"], 1000);
    assert_eq!(summary["ground_truth_attitude"], true);
    let names: Vec<&str> =
        summary["baselines"].as_array().unwrap().iter().map(|b| b["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["zero", "mean", "dead_reckoning", "linear"]);
    let windows = summary["splits"]["test_windows"].as_u64().unwrap();
    let all = build_split(
        &read_recording(&b).unwrap().imu,
        &read_recording(&b).unwrap().ground_truth,
        &body_options(),
        SplitPlan::TestOnly,
    )
    .unwrap();
    assert_eq!(windows as usize, all.test.len(), "every window of the file is tested");
    for entry in summary["models"].as_array().unwrap().iter().chain(summary["baselines"].as_array().unwrap())
    {
        if entry["name"] == "kan" || entry["name"] == "linear" || entry["name"] == "zero" {
            let v = entry["metrics"]["velocity_rmse_mps"].as_f64().unwrap();
            assert!(v.is_finite() && v > 0.0, "{entry}");
            assert!(entry["metrics"]["chained"]["rte_5s_m"].as_f64().unwrap() > 0.0);
        }
    }
}

#[test]
fn seeds_train_one_model_each_and_the_summary_keeps_every_seed() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (converted(dir.path(), "V1_02_medium"), converted(dir.path(), "V1_01_easy"));
    let model = dir.path().join("mlp.json");
    let mut args = vec!["train", "--model", "mlp", "--model-out", s(&model), s(&a), "--seeds", "1,2"];
    args.extend(BODY);
    args.extend(["--max-epochs", "1", "--batch-size", "256", "--quiet"]);
    ok(&args);
    assert!(!model.exists(), "several seeds write one file each");
    let (one, two) = (dir.path().join("mlp.seed1.json"), dir.path().join("mlp.seed2.json"));
    assert_ne!(json(&one)["tensors"], json(&two)["tensors"], "each seed trains its own weights");
    // The seeds train in parallel; each gives what it gives trained alone.
    let alone = dir.path().join("alone.json");
    let mut args = vec!["train", "--model", "mlp", "--model-out", s(&alone), s(&a), "--seed", "2"];
    args.extend(BODY);
    args.extend(["--max-epochs", "1", "--batch-size", "256", "--quiet"]);
    ok(&args);
    assert_eq!(json(&alone)["tensors"], json(&two)["tensors"], "seed 2 trained beside seed 1 and alone");

    let mut args =
        vec!["evaluate", s(&b), "--weights", s(&model), "--split", "all", "--model", "mlp", "--seeds", "1,2"];
    args.extend(BODY);
    args.push("--quiet");
    let table = ok(&args);
    assert!(table.contains("over 2 seeds") && table.contains('±'), "{table}");
    let summary: Value = serde_json::from_str(&ok(&["summary", s(&b), "--json"])).unwrap();
    let mlp = &summary["models"][0];
    let seeds = mlp["seeds"].as_array().unwrap();
    assert_eq!(seeds.iter().map(|r| r["seed"].as_u64().unwrap()).collect::<Vec<_>>(), [1, 2]);
    let per_seed: Vec<f64> =
        seeds.iter().map(|r| r["metrics"]["chained"]["drmse_m"].as_f64().unwrap()).collect();
    let mean = mlp["metrics"]["chained"]["drmse_m"].as_f64().unwrap();
    assert!((mean - (per_seed[0] + per_seed[1]) / 2.0).abs() < 1e-12, "the row is the mean of the seeds");
    assert_ne!(per_seed[0], per_seed[1]);
}

#[test]
fn a_linear_residual_model_file_records_its_design_and_is_applied_zero_shot() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (converted(dir.path(), "V1_02_medium"), converted(dir.path(), "V1_01_easy"));
    let model = dir.path().join("mlp.json");
    let mut args =
        vec!["train", "--model", "mlp", "--model-out", s(&model), s(&a), "--design", "linear-residual"];
    args.extend(BODY);
    args.extend(["--max-epochs", "1", "--batch-size", "256", "--quiet"]);
    ok(&args);
    let file = json(&model);
    assert_eq!(file["training"]["design"], "linear-residual");
    assert!(file["baselines"]["linear"].is_object());
    // The same weights read as a direct network: evaluate must tell them apart.
    let mut direct = file.clone();
    direct["training"].as_object_mut().unwrap().remove("design");
    let direct_model = dir.path().join("direct.json");
    fs::write(&direct_model, direct.to_string()).unwrap();
    let velocity_rmse = |weights: &Path, out: &Path| {
        let mut args = vec![
            "evaluate",
            s(&b),
            "--weights",
            s(weights),
            "--split",
            "all",
            "--model",
            "mlp",
            "--mcap-out",
            s(out),
        ];
        args.extend(BODY);
        args.push("--quiet");
        ok(&args);
        let summary: Value = serde_json::from_str(&ok(&["summary", s(out), "--json"])).unwrap();
        summary["models"][0]["metrics"]["velocity_rmse_mps"].as_f64().unwrap()
    };
    let residual = velocity_rmse(&model, &dir.path().join("residual.mcap"));
    let without_ridge = velocity_rmse(&direct_model, &dir.path().join("direct.mcap"));
    assert!(residual.is_finite() && (residual - without_ridge).abs() > 1e-3, "{residual} vs {without_ridge}");
    // And exactly by the ridge: the residual file's prediction is the same
    // network's plus the stored ridge's, both in standardized units.
    let r = read_recording(&b).unwrap();
    let windows = build_split(&r.imu, &r.ground_truth, &body_options(), SplitPlan::TestOnly).unwrap().test;
    let mut with_ridge = kanodo::train::TrainedModel::load(&model).unwrap();
    let mut alone = kanodo::train::TrainedModel::load(&direct_model).unwrap();
    let (ours, net) = (
        with_ridge.predict_targets(windows.features.view()).unwrap(),
        alone.predict_targets(windows.features.view()).unwrap(),
    );
    let x = with_ridge.scalers.feature.transform(windows.features.view());
    let ridge = with_ridge.baselines.as_ref().unwrap().linear.predict(x.view()).unwrap();
    let std = &with_ridge.scalers.target.std;
    for ((row, column), value) in ours.indexed_iter() {
        let want = net[[row, column]] + ridge[[row, column]] * std[column];
        assert!(
            (value - want).abs() <= 1e-9 * want.abs().max(1.0),
            "window {row} axis {column}: {value} vs {want}"
        );
    }
}

#[test]
fn the_patience_stops_training_and_is_recorded_in_the_model_file() {
    let dir = tempfile::tempdir().unwrap();
    let a = converted(dir.path(), "V1_02_medium");
    let model = dir.path().join("kan.json");
    let mut args = vec!["train", "--model", "kan", "--model-out", s(&model), s(&a), "--patience", "2"];
    args.extend(BODY);
    args.extend(["--max-epochs", "200", "--batch-size", "256", "--quiet"]);
    ok(&args);
    let file = json(&model);
    assert_eq!(file["training"]["early_stop_patience"], 2);
    let report = &file["report"];
    assert_eq!(report["stop_reason"], "early_stop", "{report}");
    let (run, best) = (report["epochs_run"].as_u64().unwrap(), report["best_epoch"].as_u64().unwrap());
    assert_eq!(run, best + 2, "stops 2 epochs after its best");
    let err = common::kanodo_fails(&[
        "train",
        "--model",
        "kan",
        "--model-out",
        s(&model),
        s(&a),
        "--patience",
        "0",
    ]);
    assert!(err.contains("--patience"), "{err}");
}

#[test]
fn crosseval_trains_once_per_seed() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (converted(dir.path(), "V1_02_medium"), converted(dir.path(), "V1_01_easy"));
    let mut args = vec!["crosseval", "--train", s(&a), "--test", s(&b), "--model", "kan", "--seeds", "3,4"];
    args.extend(BODY);
    args.extend(["--max-epochs", "1", "--batch-size", "256", "--quiet"]);
    let table = ok(&args);
    assert!(table.contains('±'), "{table}");
    for seed in [3, 4] {
        assert!(dir.path().join(format!("V1_02_medium.kan.seed{seed}.json")).exists());
    }
    let summary: Value = serde_json::from_str(&ok(&["summary", s(&b), "--json"])).unwrap();
    assert_eq!(summary["models"][0]["seeds"].as_array().unwrap().len(), 2);
}

#[test]
fn bad_inputs_fail_with_one_line_naming_the_file_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (converted(dir.path(), "V1_02_medium"), converted(dir.path(), "V1_01_easy"));
    let model = dir.path().join("kan.json");
    train_quickly("kan", &model, &a);

    // A flag that contradicts the model file's features, target or history.
    let before = fs::read(&b).unwrap();
    for (options, contradiction) in [
        (["--features", "raw"], ["--features raw contradicts", "--features body-history"]),
        (["--target", "world-dp"], ["--target world-dp contradicts", "--target body-velocity"]),
        (["--history", "2s"], ["--history 2000ms contradicts", "--history 1000ms"]),
    ] {
        let mut args =
            vec!["evaluate", s(&b), "--weights", s(&model), "--split", "all", "--model", "kan", "--quiet"];
        args.extend(options);
        let err = fails(&args);
        assert!(err.contains("kan.json") && contradiction.iter().all(|c| err.contains(c)), "{err}");
    }
    assert_eq!(fs::read(&b).unwrap(), before, "the file is untouched");

    // Mixing rates across training files: V1_02 with every other IMU row is a 100 Hz recording.
    let seq = kanodo::fixtures::materialize("V1_02_medium", &dir.path().join("half")).unwrap();
    let csv = seq.join("mav0/imu0/data.csv");
    let text = fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_string();
    let kept: Vec<&str> = lines.step_by(2).collect();
    fs::write(&csv, format!("{header}\n{}\n", kept.join("\n"))).unwrap();
    let half = dir.path().join("half.mcap");
    ok(&["convert", s(&seq), s(&half), "--quiet"]);
    let out = dir.path().join("mixed.json");
    let mut args = vec!["train", "--model", "kan", "--model-out", s(&out), s(&a), s(&half)];
    args.extend(BODY);
    args.extend(["--max-epochs", "1", "--quiet"]);
    let err = fails(&args);
    assert!(err.contains("half.mcap") && err.contains("100 Hz") && err.contains("200 Hz"), "{err}");
    assert!(!out.exists(), "nothing written");

    // A ground truth without attitude cannot feed body-frame features.
    let seq = kanodo::fixtures::materialize("V1_01_easy", &dir.path().join("flat")).unwrap();
    let tum = fs::read_to_string(seq.join("groundtruth.tum")).unwrap();
    let flat: Vec<String> = tum
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            if f.len() == 8 {
                format!("{} {} {} {} 0 0 0 0", f[0], f[1], f[2], f[3])
            } else {
                l.to_string()
            }
        })
        .collect();
    let flat_tum = dir.path().join("flat.tum");
    fs::write(&flat_tum, flat.join("\n") + "\n").unwrap();
    let flat_mcap = dir.path().join("flat.mcap");
    ok(&["convert", s(&seq), s(&flat_mcap), "--groundtruth", s(&flat_tum), "--quiet"]);
    let out = dir.path().join("flat.json");
    let mut args = vec!["train", "--model", "kan", "--model-out", s(&out), s(&flat_mcap)];
    args.extend(BODY);
    let err = fails(&args);
    assert!(err.contains("flat.mcap") && err.contains("no attitude"), "{err}");
    assert!(!out.exists(), "nothing written");
}

#[test]
fn the_standard_split_script_trains_on_the_training_sequences_present_and_prints_one_table() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("euroc");
    for sequence in ["V1_02_medium", "V1_01_easy"] {
        kanodo::fixtures::materialize(sequence, &data).unwrap();
    }
    let out = Command::new("bash")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/standard_split.sh"))
        .arg(&data)
        .env("OUT", dir.path().join("work"))
        .env("KANODO", env!("CARGO_BIN_EXE_kanodo"))
        .env("SEEDS", "1,2")
        .env("MAX_EPOCHS", "1")
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stderr}");
    let training = stderr.lines().find(|l| l.starts_with("training on:")).unwrap_or_default();
    assert!(
        training.contains("V1_02_medium.mcap") && !training.contains("V1_01_easy"),
        "trains on V1_02 only: {stderr}"
    );
    let rows: Vec<&str> = stdout.lines().filter(|l| l.starts_with("V1_01_easy")).collect();
    for predictor in ["mlp", "kan", "zero", "linear"] {
        assert!(rows.iter().any(|r| r.split_whitespace().nth(1) == Some(predictor)), "{predictor}: {stdout}");
    }
    let kan = rows.iter().find(|r| r.contains(" kan ")).unwrap();
    assert!(kan.contains('±') && kan.ends_with(" parameters"), "{stdout}");
    let fused = rows.iter().find(|r| r.contains(" kan_ekf ")).unwrap();
    assert!(fused.contains("orientation") && fused.contains("mean NIS"), "{stdout}");
    assert!(!stdout.contains("MH_04_difficult"), "absent sequences are skipped: {stdout}");
}

/// Windows of the whole of `file` under body-history features.
fn whole_file_windows(file: &Path) -> usize {
    let r = read_recording(file).unwrap();
    build_split(&r.imu, &r.ground_truth, &body_options(), SplitPlan::TrainOnly).unwrap().train.len()
}

#[test]
fn cross_validation_holds_out_whole_flights_and_a_validation_flight_is_never_a_training_file() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (converted(dir.path(), "V1_02_medium"), converted(dir.path(), "V1_01_easy"));
    let model = dir.path().join("kan.json");
    let quick = ["--max-epochs", "1", "--batch-size", "256", "--quiet"];

    // The same file under another spelling is still a training file.
    let respelled = dir.path().join(".").join(a.file_name().unwrap());
    let mut args =
        vec!["train", "--model", "kan", "--model-out", s(&model), s(&a), "--val-sequences", s(&respelled)];
    args.extend(BODY);
    let err = fails(&args);
    assert!(err.contains("--val-sequences") && err.contains("also a training file"), "{err}");
    assert!(!model.exists(), "nothing written");

    // Two folds of one flight each: each fold trains on the other flight's
    // every window and validates on all of the held-out one's, never both.
    let mut args = vec!["train", "--model", "kan", "--cross-validate", "2", "--seeds", "1,2", s(&a), s(&b)];
    args.extend(BODY);
    args.extend(quick);
    let table = ok(&args);
    let (na, nb) = (whole_file_windows(&a), whole_file_windows(&b));
    let fold = |k: usize| table.lines().find(|l| l.starts_with(&format!("fold {k}:"))).unwrap().to_string();
    assert!(
        fold(1).contains(&format!("held out {} ({na} windows; trained on {nb})", a.display())),
        "{table}"
    );
    assert!(
        fold(2).contains(&format!("held out {} ({nb} windows; trained on {na})", b.display())),
        "{table}"
    );
    assert!(table.contains("held-out MSE over 2 folds"), "{table}");
    assert!(
        !model.exists() && !dir.path().join("kan.seed1.json").exists(),
        "cross-validation writes no model"
    );

    let mut args = vec!["train", "--model", "kan", "--cross-validate", "3", s(&a), s(&b)];
    args.extend(BODY);
    let err = fails(&args);
    assert!(err.contains("--cross-validate 3") && err.contains("2 to 2 folds"), "{err}");
}

#[test]
fn folds_with_a_model_file_refit_on_every_flight_for_the_median_of_their_epochs() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (converted(dir.path(), "V1_02_medium"), converted(dir.path(), "V1_01_easy"));
    let out = dir.path().join("refit.json");
    let mut args =
        vec!["train", "--model", "kan", "--cross-validate", "2", "--seeds", "1,2", "--model-out", s(&out)];
    args.extend(BODY);
    args.extend([
        "--variance-head",
        "--max-epochs",
        "4",
        "--patience",
        "1",
        "--batch-size",
        "256",
        "--quiet",
    ]);
    args.extend([s(&a), s(&b)]);
    let table = ok(&args);
    let schema = common::schema_check::validator("model.schema.json");
    for (k, seed) in [1, 2].into_iter().enumerate() {
        let path = dir.path().join(format!("refit.seed{seed}.json"));
        let model = json(&path);
        assert_eq!(common::schema_check::violations(&schema, &model), Vec::<String>::new());
        let report = &model["report"];
        let selection = &report["selection"];
        assert_eq!(selection["rule"], "refit-median-epoch");
        let folds = selection["folds"].as_array().unwrap();
        assert_eq!(folds[0]["held_out"], serde_json::json!(["V1_02_medium"]));
        assert_eq!(folds[1]["held_out"], serde_json::json!(["V1_01_easy"]));
        // The fold epochs are the ones the folds' table shows for this seed.
        let epochs: Vec<u64> = folds.iter().map(|f| f["best_epoch"].as_u64().unwrap()).collect();
        for (fold, &epoch) in epochs.iter().enumerate() {
            let line = table.lines().find(|l| l.starts_with(&format!("fold {}:", fold + 1))).unwrap();
            let shown = line.rsplit("selected epochs ").next().unwrap().split(',').nth(k).unwrap();
            assert_eq!(shown.parse::<u64>().unwrap(), epoch, "{table}");
        }
        // Two folds: the mean of the two epochs, half rounded up.
        let median = (epochs[0] + epochs[1]).div_ceil(2);
        assert_eq!(report["epochs_run"].as_u64(), Some(median), "{report}");
        assert_eq!(report["best_epoch"].as_u64(), Some(median));
        assert_eq!(report["history"].as_array().unwrap().len() as u64, median);
        assert!(report["history"][0].get("val_mse").is_none(), "a refit has no validation windows");
        let fold_mse: Vec<f64> = folds.iter().map(|f| f["val_mse"].as_f64().unwrap()).collect();
        common::assert_near(
            report["best_val_mse"].as_f64().unwrap(),
            (fold_mse[0] + fold_mse[1]) / 2.0,
            1e-12,
            "folds' mean",
        );
        assert!(
            report["val_sigma_scale"].is_array() && report["val_velocity_inflation"].is_array(),
            "{report}"
        );
        let needle = format!("kan seed {seed}: refit on every flight for {median} epochs");
        assert!(table.contains(&needle) && table.contains(&path.display().to_string()), "{table}");
        // Trained on every window of both flights, validated on none.
        let both = expected_scalers(&[&a, &b], SplitPlan::TrainOnly);
        assert_close(&numbers(&model["feature_scaler"]["mean"]), &both.feature.mean, "refit feature mean");
        let trained_on: Vec<&str> = model["provenance"]["trained_on"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["name"].as_str().unwrap())
            .collect();
        assert_eq!(trained_on, ["V1_02_medium", "V1_01_easy"]);
        assert!(model["provenance"].get("validated_on").is_none());
    }
}

#[test]
fn folds_as_an_ensemble_keep_each_fold_model_and_predict_their_mixture() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (converted(dir.path(), "V1_02_medium"), converted(dir.path(), "V1_01_easy"));
    let out = dir.path().join("ensemble.json");
    let quick = ["--max-epochs", "3", "--patience", "1", "--batch-size", "256", "--quiet"];
    let mut args = vec!["train", "--model", "kan", "--cross-validate", "2", "--fold-rule", "ensemble"];
    args.extend(["--variance-head", "--seeds", "1", "--model-out", s(&out)]);
    args.extend(BODY);
    args.extend(quick);
    args.extend([s(&a), s(&b)]);
    let table = ok(&args);
    assert!(table.contains("kan seed 1: the ensemble of the 2 fold models"), "{table}");
    let file = json(&out);
    let schema = common::schema_check::validator("model.schema.json");
    assert_eq!(common::schema_check::violations(&schema, &file), Vec::<String>::new());
    let report = &file["report"];
    assert_eq!(report["selection"]["rule"], "ensemble");
    assert!(report["history"].as_array().unwrap().is_empty(), "the members trained on different flights");
    assert!(report["val_sigma_scale"].is_array(), "{report}");
    // Fold 1 held out the first flight and trained on the second: the first
    // member's scalers are the second flight's, the other member's the first's.
    let members = file["members"].as_array().unwrap();
    assert_eq!(members.len(), 1);
    let only = |f: &Path| expected_scalers(&[f], SplitPlan::TrainOnly).feature.mean;
    assert_close(&numbers(&file["feature_scaler"]["mean"]), &only(&b), "first member");
    assert_close(&numbers(&members[0]["feature_scaler"]["mean"]), &only(&a), "second member");

    // Each member alone, as a one-network file with the same calibration:
    // the ensemble predicts their mean, its σ² their scaled σ² averaged
    // plus their spread.
    let alone = |k: usize| {
        let mut single = file.clone();
        let object = single.as_object_mut().unwrap();
        object.remove("members");
        if k == 1 {
            for key in ["tensors", "feature_scaler", "target_scaler"] {
                object.insert(key.to_string(), members[0][key].clone());
            }
        }
        single["report"].as_object_mut().unwrap().remove("selection");
        kanodo::train::TrainedModel::from_json(&single.to_string(), "member").unwrap()
    };
    let r = read_recording(&b).unwrap();
    let windows = build_split(&r.imu, &r.ground_truth, &body_options(), SplitPlan::TrainOnly).unwrap().train;
    let features = windows.features.view();
    let mut ensemble = kanodo::train::TrainedModel::load(&out).unwrap();
    let (mean, sigma) = ensemble.predict_with_sigma(features).unwrap();
    let (sigma, [(m0, s0), (m1, s1)]) = (
        sigma.unwrap(),
        [0, 1].map(|k| {
            let (m, s) = alone(k).predict_with_sigma(features).unwrap();
            (m, s.unwrap())
        }),
    );
    assert!(m0 != m1, "two different members");
    for ((w, axis), &got) in mean.indexed_iter() {
        let mu = (m0[[w, axis]] + m1[[w, axis]]) / 2.0;
        common::assert_near(got, mu, 1e-12, "ensemble mean");
        let spread = ((m0[[w, axis]] - mu).powi(2) + (m1[[w, axis]] - mu).powi(2)) / 2.0;
        let variance = (s0[[w, axis]].powi(2) + s1[[w, axis]].powi(2)) / 2.0 + spread;
        common::assert_near(sigma[[w, axis]], variance.sqrt(), 1e-12, "ensemble 1σ");
    }

    // It evaluates like any model file, its parameters counted for both members.
    let summary = evaluated_with(&out, &b);
    let kan = kan_row(&summary);
    let single = alone(0).parameter_counts().trainable as u64;
    assert_eq!(kan["params"]["trainable"].as_u64(), Some(2 * single), "{kan}");
    assert!(kan["metrics"]["velocity_within_1sigma"].is_array(), "{kan}");

    // One network's tools refuse it; linear-residual networks do not ensemble.
    let err = fails(&["prune", s(&out), s(&a), s(&b), "--model-out", s(&dir.path().join("p.json"))]);
    assert!(err.contains("ensemble of 2 fold models"), "{err}");
    let mut args = vec!["train", "--model", "kan", "--cross-validate", "2", "--fold-rule", "ensemble"];
    args.extend(["--design", "linear-residual", "--model-out", s(&out), s(&a), s(&b)]);
    let err = fails(&args);
    assert!(err.contains("--fold-rule ensemble") && err.contains("linear-residual"), "{err}");
    let err = fails(&["train", "--model", "kan", "--fold-rule", "ensemble", "--model-out", s(&out), s(&a)]);
    assert!(err.contains("--cross-validate"), "{err}");
}

#[test]
fn a_variance_head_gives_each_velocity_a_calibrated_sigma_channel_and_a_coverage_figure() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (converted(dir.path(), "V1_02_medium"), converted(dir.path(), "V1_01_easy"));
    let model = dir.path().join("kan.json");
    let mut args = vec!["train", "--model", "kan", "--variance-head", "--model-out", s(&model), s(&a)];
    args.extend(BODY);
    args.extend(["--max-epochs", "2", "--batch-size", "256", "--quiet"]);
    ok(&args);
    let file = json(&model);
    assert_eq!(
        file["architecture"]["width"].as_array().unwrap().last().unwrap(),
        6,
        "means and log-variances"
    );
    assert!(file["training"]["variance_nll_weight"].as_f64().unwrap() > 0.0);
    let scale = numbers(&file["report"]["val_sigma_scale"]);
    assert!(scale.len() == 3 && scale.iter().all(|k| k.is_finite() && *k > 0.0), "{scale:?}");
    // Calibrated: on the validation windows that scaled it (the last 20% of
    // the training file's), 68.27% of the errors fall within the 1σ, to one
    // window (the scale is their empirical quantile).
    let mut trained = kanodo::train::TrainedModel::load(&model).unwrap();
    let r = read_recording(&a).unwrap();
    let val = build_split(&r.imu, &r.ground_truth, &body_options(), SplitPlan::TrainWithTail).unwrap().val;
    let (predicted, sigma) = trained.predict_with_sigma(val.features.view()).unwrap();
    let sigma = sigma.expect("a variance head predicts a 1σ");
    for axis in 0..3 {
        let inside = (0..val.len())
            .filter(|&w| (predicted[[w, axis]] - val.target[[w, axis]]).abs() <= sigma[[w, axis]])
            .count();
        let share = inside as f64 / val.len() as f64;
        assert!((share - 0.6827).abs() <= 1.5 / val.len() as f64, "axis {axis}: {share} within 1σ");
    }

    let summary = evaluated_with(&model, &b);
    let kan = kan_row(&summary);
    let within = numbers(&kan["metrics"]["velocity_within_1sigma"]);
    assert!(within.len() == 3 && within.iter().all(|w| (0.0..=1.0).contains(w)), "{within:?}");
    // The channel holds one 1σ per test window and axis, and the figure is
    // the share of the velocity channel's errors within it.
    let sigma = kanodo::log::read_series(&b, "/kanodo/kan/velocity_sigma").unwrap();
    let velocity = kanodo::log::read_series(&b, "/kanodo/kan/velocity").unwrap();
    let windows = summary["splits"]["test_windows"].as_u64().unwrap() as usize;
    assert_eq!((sigma.len(), velocity.len()), (windows, windows));
    assert!(sigma.iter().all(|(_, s)| s.len() == 3 && s.iter().all(|v| *v > 0.0)));
    let r = read_recording(&b).unwrap();
    let truth =
        build_split(&r.imu, &r.ground_truth, &body_options(), SplitPlan::TestOnly).unwrap().test.target;
    for axis in 0..3 {
        let inside = (0..windows)
            .filter(|&w| (velocity[w].1[axis] - truth[[w, axis]]).abs() <= sigma[w].1[axis])
            .count();
        assert!((inside as f64 / windows as f64 - within[axis]).abs() < 1e-9, "axis {axis}");
    }
    // Baselines predict no 1σ.
    assert!(summary["baselines"]
        .as_array()
        .unwrap()
        .iter()
        .all(|b| b["metrics"].get("velocity_within_1sigma").is_none()));

    // The sparsity penalty is the KAN's (it regularises edges), nothing is written.
    let mlp = dir.path().join("mlp.json");
    let err =
        fails(&["train", "--model", "mlp", "--sparsity", "0.001", "--model-out", s(&mlp), s(&a), "--quiet"]);
    assert!(err.contains("--sparsity") && err.contains("--model kan"), "{err}");
    assert!(!mlp.exists());

    // A variance head needs a velocity target; nothing is written.
    let refused = dir.path().join("dp.json");
    let err =
        fails(&["train", "--model", "kan", "--variance-head", "--model-out", s(&refused), s(&a), "--quiet"]);
    assert!(err.contains("--variance-head") && err.contains("body-velocity"), "{err}");
    assert!(!refused.exists());
}

#[test]
fn prune_keeps_the_highest_scored_inputs_retrains_and_the_pruned_file_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (converted(dir.path(), "V1_02_medium"), converted(dir.path(), "V1_01_easy"));
    let model = dir.path().join("kan.json");
    train_quickly("kan", &model, &a);
    let pruned = dir.path().join("pruned.json");
    let table = ok(&[
        "--quiet",
        "prune",
        s(&model),
        s(&a),
        "--model-out",
        s(&pruned),
        "--inputs",
        "8",
        "--epochs",
        "1",
    ]);
    assert!(table.contains("kept 8 of 123 inputs"), "{table}");
    // The eight kept are the highest scored: each scores at least the best dropped one.
    let dropped: f64 = table.split("the highest dropped scores ").nth(1).unwrap()[..6].parse().unwrap();
    let kept_scores: Vec<f64> = table
        .lines()
        .filter(|l| l.contains(" column "))
        .map(|l| l.rsplit("score ").next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(kept_scores.len(), 8, "{table}");
    assert!(
        kept_scores.iter().all(|&k| k >= dropped),
        "kept {kept_scores:?} against a dropped {dropped}:\n{table}"
    );
    let file = json(&pruned);
    assert_eq!(file["architecture"]["width"][0], 8);
    let columns = numbers(&file["training"]["input_columns"]);
    assert_eq!(columns.len(), 8);
    assert!(columns.windows(2).all(|w| w[0] < w[1]) && columns.iter().all(|c| *c < 123.0), "{columns:?}");
    // The same scalers and baselines as the model: the pruned file stands in for it.
    let original = json(&model);
    assert_eq!(file["feature_scaler"], original["feature_scaler"]);
    assert_eq!(file["baselines"], original["baselines"]);
    let summary = evaluated_with(&pruned, &b);
    let kan = kan_row(&summary);
    assert!(kan["metrics"]["chained"]["rte_5s_m"].as_f64().unwrap() > 0.0);
    // The report shows the 8 inputs' edges with their forms, each input's
    // effect, and the drag the ground truth shows beside the model's.
    let report = dir.path().join("report");
    ok(&["report", s(&b), "--out", s(&report)]);
    let md = fs::read_to_string(report.join("report.md")).unwrap();
    let kept_line =
        md.lines().find(|l| l.contains("edges kept (8 inputs)")).unwrap_or_else(|| panic!("{md}"));
    assert!(kept_line.starts_with("56 of 56 edges kept"), "{kept_line}");
    assert!(md.contains("| edge | mean abs φ | form | R² |") && md.contains("→ node"), "{md}");
    assert!(md.contains("## Each input's effect on the prediction"), "{md}");
    let drag = md.lines().filter(|l| l.starts_with("| y |") || l.starts_with("| z |")).count();
    assert_eq!(drag, 2, "the drag rows across the thrust axis:\n{md}");

    // By score instead of a count, edges too (pykan's prune_input and
    // prune_edge). A threshold below every score keeps all inputs and lists
    // their scores; a threshold at their median then keeps the upper half.
    let thresholds = dir.path().join("thresholds.json");
    let prune_by = |input: &str, edge: &str| {
        let mut args =
            vec!["--quiet", "prune", s(&model), s(&a), "--model-out", s(&thresholds), "--epochs", "1"];
        args.extend(["--input-threshold", input, "--edge-threshold", edge]);
        ok(&args)
    };
    let all = prune_by("1e-9", "1e-9");
    let mut scores: Vec<f64> =
        all.lines().filter_map(|l| l.split("score ").nth(1)).map(|v| v.trim().parse().unwrap()).collect();
    assert_eq!(scores.len(), 123, "{all}");
    scores.sort_by(f64::total_cmp);
    // Halfway between two printed (rounded) scores, so rounding decides nothing.
    let median = (scores[60] + scores[61]) / 2.0;
    assert!(scores[61] - scores[60] > 2e-4, "{all}");
    let table = prune_by(&median.to_string(), "0.3");
    // "kept N of M inputs ..." and "kept E of F edges".
    let kept = |what: &str| -> (usize, usize) {
        let line = table
            .lines()
            .find(|l| l.starts_with("kept") && l.contains(what))
            .unwrap_or_else(|| panic!("{table}"));
        let words: Vec<&str> = line.split_whitespace().collect();
        (words[1].parse().unwrap(), words[3].parse().unwrap())
    };
    let ((inputs, of_inputs), (edges, of_edges)) = (kept("inputs"), kept("edges"));
    assert_eq!((inputs, of_inputs), (scores.iter().filter(|&&v| v >= median).count(), 123), "{table}");
    let file = json(&thresholds);
    let width = numbers(&file["architecture"]["width"]);
    let edges_of = |first: f64| -> usize {
        let w: Vec<f64> = std::iter::once(first).chain(width[1..].iter().copied()).collect();
        w.windows(2).map(|p| (p[0] * p[1]) as usize).sum()
    };
    assert_eq!(of_edges, edges_of(123.0), "{table}");
    assert!(edges < edges_of(inputs as f64), "no edge pruned: {table}");
    assert_eq!(file["architecture"]["width"][0], inputs);
    let masks = file["tensors"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["name"].as_str().unwrap().ends_with(".mask"))
        .count();
    assert!(masks >= 1, "a pruned edge leaves its layer's mask in the file");
    // Pruned edges are not trainable parameters any more.
    let trainable = |f: &Value| f["parameter_counts"]["trainable"].as_u64().unwrap();
    let per_edge = trainable(&original) / edges_of(123.0) as u64;
    assert_eq!(trainable(&file), per_edge * edges as u64, "{}", file["parameter_counts"]);
    let err = common::kanodo_fails(&[
        "prune",
        s(&model),
        s(&a),
        "--model-out",
        s(&thresholds),
        "--inputs",
        "8",
        "--input-threshold",
        "0.5",
    ]);
    assert!(err.contains("--input-threshold") && err.contains("--inputs"), "{err}");
    let never = dir.path().join("nothing-scores-that-much.json");
    let err = fails(&["prune", s(&model), s(&a), "--model-out", s(&never), "--input-threshold", "1000"]);
    assert!(err.contains("no input scores that much") && !never.exists(), "{err}");

    // An MLP has no edges; a file of another format version is refused; nothing is written.
    let mlp = dir.path().join("mlp.json");
    train_quickly("mlp", &mlp, &a);
    let out = dir.path().join("never.json");
    let err = fails(&["prune", s(&mlp), s(&a), "--model-out", s(&out)]);
    assert!(err.contains("only a kan"), "{err}");
    let mut old = json(&model);
    old["format_version"] = serde_json::json!(kanodo::train::MODEL_FORMAT_VERSION - 1);
    let old_path = dir.path().join("old.json");
    fs::write(&old_path, old.to_string()).unwrap();
    let err = fails(&["prune", s(&old_path), s(&a), "--model-out", s(&out)]);
    assert!(err.contains("format version"), "{err}");
    assert!(!out.exists());
}

#[test]
fn augmentation_adds_noisy_copies_of_the_training_windows_only_and_only_in_train() {
    let dir = tempfile::tempdir().unwrap();
    let flight = converted(dir.path(), "V1_02_medium");
    let windows = |augment: &str| -> (usize, usize, Value) {
        let model = dir.path().join(format!("kan-augment{augment}.json"));
        let mut args = vec!["--quiet", "train", "--model", "kan", "--max-epochs", "1", "--augment", augment];
        args.extend(["--model-out", s(&model), s(&flight)]);
        args.extend(BODY);
        let table = ok(&args);
        let row =
            table.lines().find(|l| l.contains("V1_02_medium.mcap")).unwrap_or_else(|| panic!("{table}"));
        let count = |after: &str| -> usize {
            let words: Vec<&str> = row.split_whitespace().collect();
            let at = words.iter().position(|w| *w == after).unwrap();
            words[at + 1].parse().unwrap()
        };
        let file: Value = serde_json::from_str(&fs::read_to_string(&model).unwrap()).unwrap();
        (count("train"), count("val"), file)
    };
    let (train, val, plain) = windows("0");
    let (train2, val2, augmented) = windows("2");
    // Two copies triple the training windows; the validation tail stays clean.
    assert_eq!((train2, val2), (3 * train, val));
    assert!(plain["training"].get("augment_copies").is_none(), "absent at 0");
    assert_eq!(augmented["training"]["augment_copies"], 2);
    let schema = common::schema_check::validator("model.schema.json");
    assert_eq!(common::schema_check::violations(&schema, &augmented), Vec::<String>::new());
    // The copies change what is learned.
    assert_ne!(plain["report"]["best_val_mse"], augmented["report"]["best_val_mse"]);
    // Commands that train on one recording's split refuse it in one line.
    let mut args = vec!["evaluate", s(&flight), "--model", "kan", "--augment", "1"];
    args.extend(BODY);
    let err = fails(&args);
    assert!(err.contains("evaluate: --augment is not used"), "{err}");
    let err = fails(&["ablate", s(&flight), "--augment", "1"]);
    assert!(err.contains("ablate: --augment is not used"), "{err}");
}
