//! One protocol from the flags to the model file, tried as a new user would:
//! `train` says which flag it needs, `evaluate --weights` takes everything
//! else from the model file (and names both values when a flag contradicts
//! it), and `ablate` honours the target, history and seeds it is given.

mod common;

use common::{
    arg as s, converted_fixture, kanodo_fails, kanodo_fails_in_one_line as fails, kanodo_ok as ok,
    summary_json,
};
use serde_json::Value;
use std::path::PathBuf;
use std::sync::OnceLock;

const BODY: [&str; 6] = ["--features", "body-history", "--target", "body-velocity", "--history", "500ms"];

struct Setup {
    _dir: tempfile::TempDir,
    mcap: PathBuf,
    /// A KAN trained with [`BODY`], W = 10 at 100 Hz.
    model: PathBuf,
}

/// V1_01_easy converted once, and a body-velocity KAN trained on it.
fn setup() -> &'static Setup {
    static SETUP: OnceLock<Setup> = OnceLock::new();
    SETUP.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let mcap = converted_fixture(dir.path(), "V1_01_easy");
        let model = dir.path().join("kan.json");
        let mut args =
            vec!["train", "--model", "kan", "--model-out", s(&model), "--rate", "100", "--max-epochs", "1"];
        args.extend(BODY);
        args.extend([s(&mcap), "--quiet"]);
        ok(&args);
        Setup { _dir: dir, mcap, model }
    })
}

#[test]
fn train_without_a_model_names_the_flag_its_help_requires() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.json");
    let err = kanodo_fails(&["train", "--model-out", s(&out), s(&setup().mcap)]);
    assert!(err.contains("--model <MODEL>") && err.contains("required"), "{err}");
    let help = ok(&["train", "--help"]);
    let model_help =
        help.lines().skip_while(|l| !l.trim_start().starts_with("--model <")).nth(1).unwrap_or("");
    assert!(model_help.contains("The model to train"), "{help}");
    assert!(help.contains("[possible values: mlp, kan]"), "train offers only what it can write: {help}");
    assert!(!out.exists(), "nothing written");
}

#[test]
fn evaluate_with_weights_needs_no_other_flag() {
    let setup = setup();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tested.mcap");
    ok(&[
        "evaluate",
        "--weights",
        s(&setup.model),
        "--split",
        "all",
        s(&setup.mcap),
        "--mcap-out",
        s(&out),
        "--quiet",
    ]);
    let summary = summary_json(&out);
    assert_eq!(summary["models"][0]["name"], "kan");
    assert_eq!(summary["features"], "body-history");
    assert_eq!(summary["target"], "body-velocity");
    assert_eq!(summary["history_ms"], 500);
    assert_eq!(summary["rate_hz"], 100);
    assert_eq!(summary["models"][0]["training"]["trained_here"], false);
    // The row records the whole protocol it ran under, as the model file gave it.
    let settings = &summary["models"][0]["settings"];
    assert_eq!(settings["dataset"]["features"], "body-history");
    assert_eq!(settings["dataset"]["history_ms"], 500);
    assert_eq!(settings["training"]["max_epochs"], 1);
    assert_eq!(settings["seeds"], serde_json::json!([42]));
    assert_eq!(settings["models"], serde_json::json!(["kan"]));
}

#[test]
fn a_flag_that_contradicts_the_model_file_is_an_error_naming_both_values() {
    let setup = setup();
    let before = std::fs::read(&setup.mcap).unwrap();
    let weights = ["evaluate", "--weights", s(&setup.model), "--split", "all", s(&setup.mcap)];
    let with = |extra: &[&'static str]| [&weights[..], extra].concat();
    let err = fails(&with(&["--features", "raw"]));
    assert!(err.contains("--features raw contradicts") && err.contains("--features body-history"), "{err}");
    let err = fails(&with(&["--model", "mlp"]));
    assert!(err.contains("--model mlp contradicts") && err.contains("--model kan"), "{err}");
    let err = fails(&with(&["--rate", "200"]));
    assert!(err.contains("--rate 200 contradicts") && err.contains("--rate 100"), "{err}");
    let err = fails(&with(&["--max-epochs", "3"]));
    assert!(err.contains("evaluate: --max-epochs is not used with --weights"), "{err}");
    // Given as the file says, a flag is no contradiction.
    let mut same =
        with(&["--features", "body-history", "--model", "kan", "--rate", "100", "--history", "0.5s"]);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("same.mcap");
    same.extend(["--mcap-out", s(&out), "--quiet"]);
    ok(&same);
    assert_eq!(std::fs::read(&setup.mcap).unwrap(), before, "the failed runs left the file alone");
}

#[test]
fn ablate_runs_body_velocity_cells_with_two_seeds() {
    let setup = setup();
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("v.mcap");
    std::fs::copy(&setup.mcap, &mcap).unwrap();
    let results = dir.path().join("grid");
    let mut args = vec!["ablate", s(&mcap), "--rates", "50", "--windows", "10", "--model", "kan"];
    args.extend(["--target", "body-velocity", "--features", "body-history", "--history", "500ms"]);
    args.extend(["--seeds", "1,2", "--max-epochs", "1", "--out", s(&results), "--quiet"]);
    let table = ok(&args);
    let header = table.lines().next().unwrap();
    assert!(header.contains("features body-history (history 500 ms)"), "{header}");
    assert!(header.contains("target body-velocity") && header.contains("seeds 1,2"), "{header}");
    let ablation: Value = serde_json::from_str(&ok(&[&args[..], &["--json"]].concat())).unwrap();
    let settings = &ablation["settings"];
    assert_eq!(settings["target"], "body-velocity");
    assert_eq!(settings["history_ms"], 500);
    assert_eq!(settings["seeds"], serde_json::json!([1, 2]));
    let cell = &ablation["cells"][0];
    assert!(cell["metrics"]["velocity_rmse_mps"].as_f64().is_some_and(f64::is_finite), "{cell}");
    // The cell is the mean over both seeds, not the first seed's run.
    let first_only = dir.path().join("seed1");
    let mut one = args.clone();
    let at = one.iter().position(|a| *a == "1,2").unwrap();
    one[at - 1] = "--seed";
    one[at] = "1";
    let out = one.iter().position(|a| *a == s(&results)).unwrap();
    one[out] = s(&first_only);
    one.push("--json");
    let seed1: Value = serde_json::from_str(&ok(&one)).unwrap();
    assert_ne!(seed1["cells"][0]["metrics"], cell["metrics"], "two seeds average two trainings");
    // The grid's axes are --rates and --windows: --rate is refused, not dropped.
    let err = fails(&["ablate", s(&mcap), "--rate", "50", "--quiet"]);
    assert!(err.contains("ablate: --rate is not used"), "{err}");
}
