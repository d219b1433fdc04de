//! `kanodo export`: the TUM trajectories and dp tables of an evaluated file,
//! their format, and agreement with the real evo (`evo_ape`, `evo_rpe`) on
//! the bundled V1_01_easy.
//!
//! The evo check needs EVO_VENV pointing at a virtual environment with the
//! `evo` package (scripts/test.sh makes one); without it the check says so
//! and passes, except under CI=true, where it fails.

mod common;

use common::{arg as s, kanodo, kanodo_ok as ok, summary_json};

use serde_json::Value;
use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A synthetic recording converted and evaluated with every model (1 epoch).
fn evaluated_synthetic(dir: &Path) -> PathBuf {
    let mcap = common::converted_synthetic(dir, "synthetic.mcap", 40, 8, 8);
    ok(&["evaluate", s(&mcap), "--max-epochs", "1", "--quiet"]);
    mcap
}

/// Names of every model and baseline in the summary, models first.
fn predictor_names(summary: &Value) -> Vec<String> {
    let names = |key: &str| {
        summary[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["name"].as_str().unwrap().to_string())
            .collect::<Vec<_>>()
    };
    [names("models"), names("baselines")].concat()
}

/// The data lines of a TUM file as (timestamp text, 7 numbers).
fn tum_rows(path: &Path) -> Vec<(String, [f64; 7])> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|line| {
            let fields: Vec<&str> = line.split(' ').collect();
            assert_eq!(fields.len(), 8, "{}: {line}", path.display());
            let numbers: Vec<f64> = fields[1..].iter().map(|f| f.parse().unwrap()).collect();
            (fields[0].to_string(), numbers.try_into().unwrap())
        })
        .collect()
}

#[test]
fn tum_and_csv_files_hold_every_predictor_in_the_documented_format() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = evaluated_synthetic(dir.path());
    let (tum, csv) = (dir.path().join("tum"), dir.path().join("csv"));
    ok(&["export", s(&mcap), "--tum", s(&tum), "--csv", s(&csv)]);
    let summary = summary_json(&mcap);
    let names = predictor_names(&summary);
    assert_eq!(names, ["mlp", "kan", "zero", "mean", "dead_reckoning", "linear"]);

    let truth = tum_rows(&tum.join("groundtruth.tum"));
    assert!(truth.len() > 5, "{} poses", truth.len());
    for name in &names {
        let path = tum.join(format!("{name}.tum"));
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("attitude is the ground truth's"), "{text}");
        let rows = tum_rows(&path);
        assert_eq!(rows.len(), truth.len(), "{name}");
        let mut previous = f64::NEG_INFINITY;
        for ((time, pose), (truth_time, truth_pose)) in rows.iter().zip(&truth) {
            // Seconds with exactly nine decimals, increasing, the same stamps as the truth.
            assert_eq!(time.split_once('.').unwrap().1.len(), 9, "{time}");
            assert_eq!(time, truth_time);
            let t: f64 = time.parse().unwrap();
            assert!(t > previous, "{name}: {time} not after {previous}");
            previous = t;
            // qx qy qz qw: a unit quaternion, the ground truth's.
            let norm = pose[3..].iter().map(|q| q * q).sum::<f64>().sqrt();
            assert!((norm - 1.0).abs() < 1e-9, "{name}: |q| = {norm}");
            assert_eq!(pose[3..], truth_pose[3..]);
        }
        // The chain starts at the true position (the anchor).
        assert_eq!(rows[0].1[..3], truth[0].1[..3], "{name}");
    }
    // The zero-motion chain never leaves the anchor.
    assert!(tum_rows(&tum.join("zero.tum")).iter().all(|(_, p)| p[..3] == truth[0].1[..3]));

    let windows = &summary["splits"];
    for (split, key, predictors) in [
        ("train", "train_windows", &names[..2]),
        ("val", "val_windows", &names[..2]),
        ("test", "test_windows", &names[..]),
    ] {
        let text = std::fs::read_to_string(csv.join(format!("{split}.csv"))).unwrap();
        let mut lines = text.lines();
        let mut expected = vec!["window_end_ns".to_string()];
        for group in std::iter::once("groundtruth").chain(predictors.iter().map(String::as_str)) {
            expected.extend(["x", "y", "z"].map(|axis| format!("{group}_dp_{axis}")));
        }
        assert_eq!(lines.next().unwrap(), expected.join(","), "{split}.csv header");
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len() as u64, windows[key].as_u64().unwrap(), "{split}.csv rows");
        assert!(rows.iter().all(|r| r.len() == expected.len()));
        assert!(rows.windows(2).all(|w| w[0][0].parse::<i64>().unwrap() < w[1][0].parse::<i64>().unwrap()));
    }
    // No temporary file is left beside the outputs.
    for folder in [&tum, &csv] {
        for entry in std::fs::read_dir(folder).unwrap() {
            let name = entry.unwrap().file_name().to_string_lossy().into_owned();
            assert!(name.ends_with(".tum") || name.ends_with(".csv"), "left behind: {name}");
        }
    }
}

#[test]
fn a_whole_file_evaluation_exports_its_test_windows_alone() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = common::converted_synthetic(dir.path(), "synthetic.mcap", 40, 8, 8);
    let model = dir.path().join("kan.json");
    ok(&["evaluate", s(&mcap), "--model", "kan", "--max-epochs", "1", "--model-out", s(&model), "--quiet"]);
    let whole = dir.path().join("whole.mcap");
    std::fs::copy(&mcap, &whole).unwrap();
    ok(&["evaluate", s(&whole), "--weights", s(&model), "--split", "all", "--model", "kan", "--quiet"]);
    let csv = dir.path().join("csv");
    let said = ok(&["export", s(&whole), "--csv", s(&csv)]);
    assert!(said.contains("test.csv") && !said.contains("train.csv"), "{said}");
    let names: Vec<String> = std::fs::read_dir(&csv)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["test.csv"]);
    let summary = summary_json(&whole);
    let rows = std::fs::read_to_string(csv.join("test.csv")).unwrap().lines().count() - 1;
    assert_eq!(rows as u64, summary["splits"]["test_windows"].as_u64().unwrap());
}

#[test]
fn exporting_a_file_without_an_evaluation_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = common::converted_synthetic(dir.path(), "plain.mcap", 0, 8, 8);
    let tum = dir.path().join("tum");
    let out = kanodo(&["export", s(&mcap), "--tum", s(&tum)]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("plain.mcap holds no summary"), "{stderr}");
    assert!(!tum.exists() || std::fs::read_dir(&tum).unwrap().next().is_none());
    // Without --tum or --csv there is nothing to do: a usage error.
    assert!(!kanodo(&["export", s(&mcap)]).status.success());
}

fn evo_venv() -> Option<PathBuf> {
    let venv = PathBuf::from(std::env::var_os("EVO_VENV")?);
    venv.join("bin").join("evo_ape").is_file().then_some(venv)
}

/// RMSE of an evo result, from the `stats.json` inside its `--save_results` zip.
fn evo_rmse(venv: &Path, dir: &Path, command: &str, args: &[&str]) -> f64 {
    let zip_path = dir.join(format!("{command}-{}.zip", args.join("_").replace(['/', '.'], "_")));
    let out = Command::new(venv.join("bin").join(command))
        .args(args)
        .arg("--save_results")
        .arg(&zip_path)
        .arg("--no_warnings")
        .current_dir(dir)
        .env("MPLBACKEND", "Agg")
        .output()
        .expect("evo runs");
    assert!(
        out.status.success(),
        "{command} {args:?}: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let mut archive = zip::ZipArchive::new(std::fs::File::open(&zip_path).unwrap()).unwrap();
    let mut stats = String::new();
    archive.by_name("stats.json").unwrap().read_to_string(&mut stats).unwrap();
    let stats: Value = serde_json::from_str(&stats).unwrap();
    stats["rmse"].as_f64().unwrap_or_else(|| panic!("no rmse in {stats}"))
}

/// The RTE(5 s) frame delta: chained steps of W - 1 samples closest to 5 s
/// (kanodo::eval::steps_spanning, 111 for W = 10 at 200 Hz).
fn five_second_delta(summary: &Value) -> usize {
    let window = summary["window"].as_u64().unwrap() as f64;
    let rate = summary["rate_hz"].as_f64().unwrap();
    kanodo::eval::steps_spanning(5.0, (window - 1.0) / rate)
}

#[test]
fn evo_agrees_with_kanodos_ate_and_rte_on_v1_01_easy() {
    let Some(venv) = evo_venv() else {
        return common::skipped("EVO_VENV is not set to a venv with evo (scripts/test.sh makes one)");
    };
    let dir = tempfile::tempdir().unwrap();
    let mcap = common::converted_fixture(dir.path(), "V1_01_easy");
    ok(&["evaluate", s(&mcap), "--max-epochs", "2", "--quiet"]);
    let tum = dir.path().join("tum");
    ok(&["export", s(&mcap), "--tum", s(&tum)]);
    let summary = summary_json(&mcap);
    let delta = five_second_delta(&summary);
    assert_eq!(delta, 111);
    let delta = delta.to_string();

    println!("predictor  ATE evo      ATE kanodo   RTE(5 s) evo RTE(5 s) kanodo");
    for name in ["kan", "mlp", "zero"] {
        let entry = ["models", "baselines"]
            .iter()
            .flat_map(|key| summary[key].as_array().unwrap())
            .find(|e| e["name"] == name)
            .unwrap_or_else(|| panic!("{name} in the summary"));
        let chained = &entry["metrics"]["chained"];
        let (ate, rte) = (chained["ate_m"].as_f64().unwrap(), chained["rte_5s_m"].as_f64().unwrap());
        let estimate = format!("{name}.tum");
        let evo_ate = evo_rmse(&venv, &tum, "evo_ape", &["tum", "groundtruth.tum", &estimate]);
        let evo_rte = evo_rmse(
            &venv,
            &tum,
            "evo_rpe",
            &["tum", "groundtruth.tum", &estimate, "--delta", &delta, "--delta_unit", "f", "--all_pairs"],
        );
        println!("{name:<10} {evo_ate:<12.6} {ate:<12.6} {evo_rte:<12.6} {rte:<12.6}");
        assert!((evo_ate - ate).abs() <= 1e-6, "{name}: evo_ape RMSE {evo_ate} vs ate_m {ate}");
        assert!((evo_rte - rte).abs() <= 1e-6, "{name}: evo_rpe RMSE {evo_rte} vs rte_5s_m {rte}");
    }
}

/// evo_ape of odometry's exported estimate, placed on the truth, against
/// the recording's own ground-truth file reproduces odometry's ATE: both
/// associate each pose with the ground truth nearest in time (kanodo within
/// half its period, evo within 10 ms), and the TUM file's 6 decimals round
/// the rest.
#[test]
fn evo_agrees_with_odometrys_ate_on_v1_01_easy() {
    let Some(venv) = evo_venv() else {
        return common::skipped("EVO_VENV is not set to a venv with evo (scripts/test.sh makes one)");
    };
    let dir = tempfile::tempdir().unwrap();
    let mcap = common::converted_fixture(dir.path(), "V1_01_easy");
    ok(&["odometry", s(&mcap)]);
    let tum = dir.path().join("tum");
    ok(&["export", s(&mcap), "--tum", s(&tum)]);
    let record = kanodo::log::read_metadata(&mcap, kanodo::results::layout::ODOMETRY_NAME).unwrap().unwrap();
    let summary: Value = serde_json::from_str(&record["json"]).unwrap();
    let rows = summary["judged"]["rows"].as_array().unwrap();
    let ate = rows.iter().find(|r| r["name"] == "kan_ekf").unwrap()["ate_m"].as_f64().unwrap();
    std::fs::copy(dir.path().join("V1_01_easy/groundtruth.tum"), tum.join("truth.tum")).unwrap();
    let evo_ate = evo_rmse(&venv, &tum, "evo_ape", &["tum", "truth.tum", "odometry.aligned.tum"]);
    println!("odometry ATE: evo {evo_ate:.4} m, kanodo {ate:.4} m");
    assert!((evo_ate - ate).abs() <= 0.01 * ate, "evo_ape {evo_ate} vs odometry's ate_m {ate}");
}
