//! The study's commands end to end through the binary on the bundled real
//! recordings: ablate (and its resume), crosseval zero-shot, and report
//! (files exist, figures are real images, numbers match the summary).

mod common;

use common::{arg as s, converted_fixture as real_mcap, kanodo, kanodo_ok as ok};
use serde_json::Value;
use std::fs;
use std::path::Path;

fn assert_png(path: &Path) {
    let decoder = png::Decoder::new(std::io::BufReader::new(fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut pixels).unwrap();
    assert!(info.width > 100 && info.height > 100, "{} is {}x{}", path.display(), info.width, info.height);
    // Not a blank canvas: some pixels are not white.
    assert!(pixels.iter().any(|&p| p < 200), "{} is blank", path.display());
}

fn assert_svg(path: &Path) {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        text.contains("<svg") && (text.contains("<path") || text.contains("<polyline")),
        "{} has no paths",
        path.display()
    );
}

fn assert_figure(dir: &Path, stem: &str) {
    assert_svg(&dir.join(format!("{stem}.svg")));
    assert_png(&dir.join(format!("{stem}.png")));
}

#[test]
fn ablate_resumes_and_report_draws_what_the_file_holds() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = real_mcap(dir.path(), "V1_01_easy");
    ok(&["evaluate", s(&mcap), "--max-epochs", "1", "--quiet"]);
    let grid =
        ["ablate", s(&mcap), "--rates", "50", "--windows", "5,10", "--max-epochs", "1", "--quiet", "--json"];
    let first: Value = serde_json::from_str(&ok(&grid)).unwrap();
    let cells = first["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 4, "2 windows x 2 models");
    assert_eq!((cells[0]["window"].as_u64(), cells[0]["model"].as_str()), (Some(5), Some("mlp")));
    // zero, mean, dead_reckoning and linear.
    assert!(cells.iter().all(|c| c["baselines"].as_array().unwrap().len() == 4), "baselines per cell");
    let out_dir = dir.path().join("V1_01_easy.ablation");
    assert_figure(&out_dir, "ablation_kan_drmse_vs_zero");
    // A second run with the same options trains nothing: the cells, their
    // measured training seconds included, come back from the state file.
    let second: Value = serde_json::from_str(&ok(&grid)).unwrap();
    assert_eq!(first, second);

    let report_dir = dir.path().join("report");
    ok(&["report", s(&mcap), "--out", s(&report_dir)]);
    for stem in [
        "figure1_top_view",
        "figure1_drift_chained",
        "figure1_drift_overlapping",
        "dp_error_histogram",
        "kan_splines",
        "ablation_mlp_drmse",
    ] {
        assert_figure(&report_dir, stem);
    }
    // The trajectories come from the file's topics: the top view holds lines
    // of hundreds of points (one per chained window), not just axes.
    let top = fs::read_to_string(report_dir.join("figure1_top_view.svg")).unwrap();
    let longest =
        top.split("points=\"").skip(1).map(|p| p.split('"').next().unwrap_or("").split(' ').count()).max();
    assert!(longest.unwrap_or(0) > 500, "longest line has {longest:?} points");
    let md = fs::read_to_string(report_dir.join("report.md")).unwrap();
    assert!(md.contains("![top view](figure1_top_view.svg)"), "{md}");
    let summary: Value = serde_json::from_str(&ok(&["summary", s(&mcap), "--json"])).unwrap();
    for mode in ["chained", "overlapping"] {
        let section = md.split(&format!("## Table 2, {mode} integration")).nth(1).unwrap();
        let rows = summary["models"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| (m["name"].as_str().unwrap().to_string(), m));
        let baselines = summary["baselines"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| (format!("baseline {}", b["name"].as_str().unwrap()), b));
        for (label, entry) in rows.chain(baselines) {
            let line = section
                .lines()
                .find(|l| l.starts_with(&format!("| {label} |")))
                .unwrap_or_else(|| panic!("{label} row"));
            let numbers: Vec<f64> = line.split('|').skip(3).filter_map(|c| c.trim().parse().ok()).collect();
            let metrics = &entry["metrics"][mode];
            let want: Vec<f64> = ["drmse_m", "dmae_m", "p50_m", "p90_m", "final_m"]
                .iter()
                .map(|k| metrics[k].as_f64().unwrap())
                .collect();
            assert_eq!(numbers.len(), want.len(), "{line}");
            for (got, want) in numbers.iter().zip(&want) {
                assert!((got - want).abs() <= 5e-5, "{label} {mode}: {got} vs {want}");
            }
        }
    }
}

#[test]
fn crosseval_applies_the_training_models_zero_shot() {
    let dir = tempfile::tempdir().unwrap();
    let train = real_mcap(dir.path(), "V1_01_easy");
    let test = real_mcap(dir.path(), "V1_02_medium");
    let table = ok(&["crosseval", "--train", s(&train), "--test", s(&test), "--max-epochs", "2", "--quiet"]);
    for row in ["mlp", "kan", "zero", "mean", "dead_reckoning"] {
        assert!(
            table.lines().any(|l| l.starts_with("V1_02_medium") && l.split_whitespace().nth(1) == Some(row)),
            "{row} on V1_02_medium in\n{table}"
        );
    }
    let summary: Value = serde_json::from_str(&ok(&["summary", s(&test), "--json"])).unwrap();
    let models = summary["models"].as_array().unwrap();
    assert_eq!(models.len(), 2);
    assert!(
        models.iter().all(|m| m["training"]["trained_here"] == false),
        "zero-shot models are loaded, not trained"
    );
    assert!(dir.path().join("V1_01_easy.kan.json").exists());
}

#[test]
fn attitude_models_load_zero_shot_and_refuse_windows_of_another_feature_set() {
    let dir = tempfile::tempdir().unwrap();
    let train = real_mcap(dir.path(), "V1_01_easy");
    let test = real_mcap(dir.path(), "V1_02_medium");
    let common = [
        "--features",
        "attitude",
        "--window",
        "5",
        "--rate",
        "50",
        "--max-epochs",
        "1",
        "--model",
        "kan",
        "--quiet",
    ];
    let mut args = vec!["crosseval", "--train", s(&train), "--test", s(&test)];
    args.extend(common);
    ok(&args);
    let model: Value =
        serde_json::from_str(&fs::read_to_string(dir.path().join("V1_01_easy.kan.json")).unwrap()).unwrap();
    assert_eq!(model["dataset"]["features"], "attitude");
    assert_eq!(
        model["feature_scaler"]["mean"].as_array().unwrap().len(),
        5 * 6 + 3,
        "one scale per input column"
    );
    let weights = dir.path().join("V1_01_easy.kan.json");
    // The model file says how its windows are built: no other flag is needed.
    ok(&["evaluate", s(&test), "--weights", s(&weights), "--quiet"]);
    let summary: Value = serde_json::from_str(&ok(&["summary", s(&test), "--json"])).unwrap();
    assert_eq!((summary["features"].as_str(), summary["window"].as_u64()), (Some("attitude"), Some(5)));
    let out = kanodo(&["evaluate", s(&test), "--weights", s(&weights), "--features", "raw", "--quiet"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--features raw contradicts") && err.contains("--features attitude"), "{err}");
}
