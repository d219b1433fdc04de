//! The KAN's input importance is labelled from the feature layout: with
//! `--features attitude` the up direction, and with `--features
//! body-history` the history block means too, get importance rows, spline
//! topics and report rows of their own instead of being counted into (or
//! left out beside) the IMU channels of the window.

mod common;

use common::{arg, kanodo_ok};
use kanodo::results::layout::{self, Quantity, CHANNEL_IMPORTANCE_NAME};
use kanodo::results::{InputGroup, ModelKind, Predictor, SplinePanel, CHANNEL_NAMES};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const WINDOW: usize = 10;

/// A synthetic recording evaluated with one KAN epoch on `features`.
fn evaluated(dir: &Path, features: &str) -> PathBuf {
    let seq = common::synthetic_recording(dir, 40, 16, 8);
    let mcap = dir.join(format!("{features}.mcap"));
    kanodo_ok(&["convert", arg(&seq), arg(&mcap), "--no-images", "--quiet"]);
    kanodo_ok(&[
        "evaluate",
        arg(&mcap),
        "--model",
        "kan",
        "--features",
        features,
        "--max-epochs",
        "1",
        "--quiet",
    ]);
    mcap
}

fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// Checks that every input of `panel` is counted in its own row only: the
/// stored importance of each row is the mean over exactly the inputs that
/// carry its name, `expected` lists the rows and how many inputs each has,
/// and every input has its spline topic in the file.
fn assert_rows(mcap: &Path, panel: &SplinePanel, expected: &[(String, usize)]) {
    let stored: BTreeMap<String, String> =
        kanodo::log::read_metadata(mcap, CHANNEL_IMPORTANCE_NAME).unwrap().unwrap();
    let mut names: Vec<&String> = stored.keys().collect();
    names.sort();
    let mut wanted: Vec<&String> = expected.iter().map(|(n, _)| n).collect();
    wanted.sort();
    assert_eq!(names, wanted, "one importance row per kind of input");
    for (row, count) in expected {
        let of: Vec<f64> =
            panel.inputs.iter().filter(|i| &i.label.channel == row).map(|i| i.importance).collect();
        assert_eq!(of.len(), *count, "inputs in row {row}");
        assert_eq!(stored[row], format!("{:.6}", mean(&of)), "row {row}");
    }
    let topics: Vec<String> =
        kanodo::log::info(mcap).unwrap().channels.into_iter().map(|c| c.topic).collect();
    for input in &panel.inputs {
        let topic = layout::topic(Predictor::Model(ModelKind::Kan), Quantity::Spline(&input.label));
        assert!(topics.contains(&topic), "no spline topic {topic} for input {}", input.input);
    }
}

fn window_rows() -> Vec<(String, usize)> {
    CHANNEL_NAMES.iter().map(|c| (c.to_string(), WINDOW)).collect()
}

fn up_rows() -> Vec<(String, usize)> {
    ["up_x", "up_y", "up_z"].iter().map(|c| (c.to_string(), 1)).collect()
}

#[test]
fn attitude_up_inputs_have_importance_rows_of_their_own() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = evaluated(dir.path(), "attitude");
    let panel = kanodo::results::stored_splines(&mcap).unwrap().expect("the KAN's spline panel");
    assert_eq!(panel.inputs.len(), 6 * WINDOW + 3, "every input has its own entry");
    let up: Vec<(&str, InputGroup)> =
        panel.inputs[6 * WINDOW..].iter().map(|i| (i.label.channel.as_str(), i.label.group)).collect();
    assert_eq!(up, [("up_x", InputGroup::Up), ("up_y", InputGroup::Up), ("up_z", InputGroup::Up)]);
    let mut rows = window_rows();
    rows.extend(up_rows());
    assert_rows(&mcap, &panel, &rows);

    // report.md's importance table shows the up rows beside the channels.
    let out = dir.path().join("report");
    kanodo_ok(&["report", arg(&mcap), "--out", arg(&out)]);
    let markdown = std::fs::read_to_string(out.join("report.md")).unwrap();
    for (row, _) in &rows {
        assert!(markdown.contains(&format!("| {row} | ")), "report.md lacks the {row} row:\n{markdown}");
    }
}

#[test]
fn body_history_block_means_have_importance_rows_of_their_own() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = evaluated(dir.path(), "body-history");
    let panel = kanodo::results::stored_splines(&mcap).unwrap().expect("the KAN's spline panel");
    let blocks = kanodo::dataset::HISTORY_BLOCKS;
    assert_eq!(panel.inputs.len(), 6 * WINDOW + 6 * blocks + 3);
    let history = &panel.inputs[6 * WINDOW..6 * WINDOW + 6 * blocks];
    assert!(history.iter().all(|i| i.label.group == InputGroup::History), "{history:?}");
    let mut rows = window_rows();
    rows.extend(CHANNEL_NAMES.iter().map(|c| (format!("history_{c}"), blocks)));
    rows.extend(up_rows());
    assert_rows(&mcap, &panel, &rows);
}
