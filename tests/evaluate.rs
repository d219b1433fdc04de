//! `kanodo evaluate` and `kanodo summary` end to end through the binary: the
//! sanity anchors on the real V1_01_easy, replacing annotations, zero-shot
//! weights, bad input that must leave the file untouched, and a process
//! killed mid-write that must leave a valid file behind.

mod common;

use common::{arg as s, converted_fixture, kanodo_fails as fails, kanodo_ok as ok, summary_json};

use kanodo::log::{read_recording, validate, LogWriter};
use serde_json::Value;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

fn metric(entry: &Value, mode: &str, name: &str) -> f64 {
    entry["metrics"][mode][name].as_f64().unwrap_or_else(|| panic!("{mode}.{name} in {entry}"))
}

fn named<'a>(list: &'a Value, name: &str) -> &'a Value {
    list.as_array().unwrap().iter().find(|e| e["name"] == name).unwrap_or_else(|| panic!("{name} in {list}"))
}

#[test]
fn paper_protocol_on_real_v1_01_easy_meets_the_sanity_anchors() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = converted_fixture(dir.path(), "V1_01_easy");
    let original = read_recording(&mcap).unwrap();
    let table =
        ok(&["evaluate", s(&mcap), "--model", "all", "--alignment", "paper", "--max-epochs", "2", "--quiet"]);
    assert!(table.contains("zero") && table.contains("dead_reckoning"), "{table}");

    let summary = summary_json(&mcap);
    assert_eq!(summary["sequence"], "V1_01_easy");
    assert_eq!(summary["alignment"], "paper");
    assert_eq!(summary["splits"]["train_windows"], 18_629);
    assert_eq!(summary["splits"]["val_windows"], 4_658);
    assert_eq!(summary["splits"]["test_windows"], 5_815);
    let zero = named(&summary["baselines"], "zero");
    use common::protocol_anchors::*;
    common::assert_anchor(metric(zero, "chained", "drmse_m"), ZERO_DRMSE_M, "zero dRMSE");
    common::assert_anchor(metric(zero, "chained", "dmae_m"), ZERO_DMAE_M, "zero dMAE");
    common::assert_anchor(
        metric(zero, "overlapping", "final_m"),
        ZERO_OVERLAPPING_FINAL_M,
        "zero overlapping final",
    );
    named(&summary["baselines"], "mean");
    named(&summary["baselines"], "dead_reckoning");
    let mlp = named(&summary["models"], "mlp");
    assert_eq!(mlp["params"]["trainable"], 57_859);
    let kan = named(&summary["models"], "kan");
    assert_eq!(kan["params"]["pykan_equivalent"], 8_444);
    assert_eq!(kan["training"]["epochs"], 2);
    for entry in [mlp, kan] {
        for mode in ["chained", "overlapping"] {
            for m in ["drmse_m", "dmae_m", "p50_m", "p90_m", "final_m"] {
                assert!(metric(entry, mode, m).is_finite());
            }
        }
    }

    // Evaluating one model again replaces its annotations, keeps the other's,
    // and leaves every original message as it was (`--protocol` is the
    // alignment's older, hidden spelling).
    let before = kanodo::log::info(&mcap).unwrap();
    ok(&["evaluate", s(&mcap), "--model", "kan", "--protocol", "paper", "--max-epochs", "1", "--quiet"]);
    let after = kanodo::log::info(&mcap).unwrap();
    let counts = |i: &kanodo::log::FileInfo| {
        i.channels.iter().map(|c| (c.topic.clone(), c.message_count)).collect::<Vec<_>>()
    };
    assert_eq!(counts(&before), counts(&after));
    let count = |topic: &str| after.channels.iter().find(|c| c.topic == topic).map(|c| c.message_count);
    assert_eq!(count("/kanodo/groundtruth/dp"), Some(5_815));
    assert_eq!(count("/kanodo/groundtruth/dp_train"), Some(18_629));
    assert_eq!(count("/kanodo/kan/dp_pred_val"), Some(4_658));
    assert_eq!(count("/kanodo/mlp/drift/chained"), Some(1 + 5_814 / 9 + 1));
    let again = read_recording(&mcap).unwrap();
    assert!(again.imu == original.imu && again.ground_truth == original.ground_truth, "originals changed");
    validate(&mcap).unwrap();
    let summary = summary_json(&mcap);
    assert_eq!(named(&summary["models"], "kan")["training"]["epochs"], 1);
    assert_eq!(named(&summary["models"], "mlp")["training"]["epochs"], 2);
    // The KAN's first-layer edge functions, for users and `kanodo report`.
    let panel = kanodo::log::read_attachment(&mcap, kanodo::results::layout::SPLINES_NAME)
        .unwrap()
        .expect("spline attachment");
    let panel: kanodo::results::SplinePanel = serde_json::from_slice(&panel).unwrap();
    assert_eq!(panel.inputs.len(), 60);
    assert!(panel
        .inputs
        .iter()
        .all(|i| i.edges.len() == 7 && i.edges.iter().all(|e| e.len() == panel.x.len())));
    assert!(panel.inputs.iter().all(|i| i.importance.is_finite() && i.importance > 0.0));
    assert_eq!((panel.inputs[13].label.channel.as_str(), panel.inputs[13].label.sample), ("gyro_y", 2));
    let text = ok(&["summary", s(&mcap)]);
    assert!(text.contains("zero motion"), "the table says how models compare with zero motion: {text}");
}

#[test]
fn saved_weights_evaluate_zero_shot_and_wrong_architecture_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = common::converted_synthetic(dir.path(), "train.mcap", 2, 16, 8);
    let weights = dir.path().join("kan.json");
    ok(&["evaluate", s(&mcap), "--model", "kan", "--max-epochs", "2", "--model-out", s(&weights), "--quiet"]);
    let trained = summary_json(&mcap);

    let copy = dir.path().join("zero_shot.mcap");
    ok(&[
        "evaluate",
        s(&mcap),
        "--model",
        "kan",
        "--weights",
        s(&weights),
        "--mcap-out",
        s(&copy),
        "--quiet",
    ]);
    let zero_shot = summary_json(&copy);
    let (a, b) = (named(&trained["models"], "kan"), named(&zero_shot["models"], "kan"));
    assert_eq!(a["metrics"], b["metrics"], "the saved model predicts what the trained one did");
    assert_eq!(b["training"]["trained_here"], false);

    let before = fs::read(&mcap).unwrap();
    let err = fails(&["evaluate", s(&mcap), "--model", "mlp", "--weights", s(&weights), "--quiet"]);
    assert!(err.contains("kan.json"), "{err}");
    assert_eq!(fs::read(&mcap).unwrap(), before, "file untouched");
}

#[test]
fn missing_ground_truth_too_few_samples_and_truncated_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    // The bundled V1_01_easy without --groundtruth has IMU only.
    let seq = kanodo::fixtures::materialize("V1_01_easy", dir.path()).unwrap();
    let imu_only = dir.path().join("imu_only.mcap");
    ok(&["convert", s(&seq), s(&imu_only), "--quiet"]);
    let before = fs::read(&imu_only).unwrap();
    let err = fails(&["evaluate", s(&imu_only), "--quiet"]);
    assert!(err.contains("ground truth") && err.contains("imu_only.mcap"), "{err}");
    assert_eq!(fs::read(&imu_only).unwrap(), before);

    // A handful of samples: not one window per split.
    let tiny = dir.path().join("tiny.mcap");
    let mut writer = LogWriter::create(&tiny).unwrap();
    for i in 0..12 {
        writer.write_imu(&common::synthetic_imu(i)).unwrap();
    }
    writer.end_stream().unwrap();
    for i in 0..12 {
        writer.write_ground_truth(&common::synthetic_ground_truth(i)).unwrap();
    }
    writer.finish().unwrap();
    let before = fs::read(&tiny).unwrap();
    let err = fails(&["evaluate", s(&tiny), "--quiet"]);
    assert!(err.contains("tiny.mcap") && err.contains("window"), "{err}");
    assert_eq!(fs::read(&tiny).unwrap(), before);

    let cut = dir.path().join("cut.mcap");
    fs::write(&cut, &before[..before.len() / 2]).unwrap();
    let err = fails(&["evaluate", s(&cut), "--quiet"]);
    assert!(err.contains("cut.mcap"), "{err}");
    assert_eq!(fs::read(&cut).unwrap(), &before[..before.len() / 2]);
}

/// Kills evaluate at several points of its run, including while it writes
/// the new file; every time the file must be the old one, whole, or the new
/// one, whole.
/// The temporary files beside `mcap` (`.NAME.kanodo-XXXXXX.partial`).
fn partials_of(mcap: &Path) -> Vec<PathBuf> {
    let prefix = format!(".{}.kanodo-", mcap.file_name().unwrap().to_string_lossy());
    fs::read_dir(mcap.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with(&prefix) && name.ends_with(".partial")
        })
        .collect()
}

/// Starts `kanodo ARGS` and returns it once it is writing `mcap`'s new
/// version: its temporary file holds at least `bytes`.
fn spawn_until_writing(args: &[&str], mcap: &Path, bytes: u64) -> std::process::Child {
    let mut child = Command::new(env!("CARGO_BIN_EXE_kanodo")).args(args).spawn().unwrap();
    loop {
        let written = partials_of(mcap).iter().filter_map(|p| fs::metadata(p).ok()).map(|m| m.len()).max();
        if written.is_some_and(|n| n >= bytes) {
            return child;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended ({status}) before it had written {bytes} bytes of its new file");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn killed_mid_write_leaves_a_valid_file() {
    let dir = tempfile::tempdir().unwrap();
    // Images make the rewrite long enough to be caught in the middle.
    let mcap = common::converted_synthetic(dir.path(), "big.mcap", 120, 752, 480);
    let original = fs::read(&mcap).unwrap();
    let args = ["evaluate", s(&mcap), "--model", "kan", "--max-epochs", "1", "--quiet"];

    // Killed while its new version is half written: the file is the old one,
    // byte for byte, and the temporary file is what the kill left.
    for share in [0.1, 0.5] {
        fs::write(&mcap, &original).unwrap();
        let mut child = spawn_until_writing(&args, &mcap, (original.len() as f64 * share) as u64);
        child.kill().unwrap();
        let status = child.wait().unwrap();
        assert!(!status.success(), "killed at {share} of the write, yet {status}");
        assert_eq!(fs::read(&mcap).unwrap(), original, "killed at {share} of the write");
        validate(&mcap).unwrap();
        assert_eq!(partials_of(&mcap).len(), 1, "the kill landed during the write");
    }
    // The next run on the file removes what the killed runs left, once it holds the lock.
    ok(&args);
    assert!(partials_of(&mcap).is_empty(), "the killed runs' temporary files outlived the next run");
    assert!(kanodo::log::read_metadata(&mcap, "kanodo.summary").unwrap().is_some());

    // Ctrl-C during the write is an error, not a kill: the file is unchanged
    // and the temporary file is removed.
    for share in [0.1, 0.5] {
        fs::write(&mcap, &original).unwrap();
        let mut child = spawn_until_writing(&args, &mcap, (original.len() as f64 * share) as u64);
        // SAFETY: sends SIGINT to our own child, whose pid we hold.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(1), "Ctrl-C at {share} of the write: {status}");
        assert_eq!(fs::read(&mcap).unwrap(), original, "interrupted run changed the file");
        assert!(partials_of(&mcap).is_empty(), "Ctrl-C left a temporary file");
    }
}

#[test]
fn demo_runs_the_whole_pipeline_on_the_bundled_recording() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("demo");
    let text = ok(&["demo", "--out", s(&out_dir), "--max-epochs", "1", "--quiet"]);
    for needle in ["wrote", "study mlp", "kanodo kan", "baseline zero", "chained"] {
        assert!(text.contains(needle), "demo output has {needle:?}:\n{text}");
    }
    let mcap = out_dir.join("V1_01_easy.mcap");
    validate(&mcap).unwrap();
    let summary = summary_json(&mcap);
    assert_eq!(summary["models"].as_array().unwrap().len(), 2);
}

/// A summary of another format is refused with the command that writes it
/// again, not misread.
#[test]
fn a_summary_of_another_format_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = common::converted_synthetic(dir.path(), "v.mcap", 2, 16, 8);
    ok(&["evaluate", s(&mcap), "--model", "kan", "--max-epochs", "1", "--quiet"]);
    let stored = summary_json(&mcap);
    let store = |summary: &serde_json::Value| {
        kanodo::results::store_document(&mcap, kanodo::results::layout::SUMMARY_NAME, 0, summary).unwrap()
    };
    let reads = kanodo::results::SUMMARY_FORMAT;
    // The format is read before the body: a newer layout fails as newer, however its body reads.
    let mut newer = serde_json::json!({"format": 99, "models": "another layout"});
    store(&newer);
    let err = fails(&["summary", s(&mcap)]);
    assert!(
        err.contains(&format!("summary format 99 was written by a newer kanodo (this kanodo reads {reads})")),
        "{err}"
    );
    newer = stored.clone();
    newer["format"] = 0.into();
    store(&newer);
    let err = fails(&["summary", s(&mcap)]);
    assert!(
        err.contains(&format!("summary format 0 (this kanodo reads {reads}); run evaluate again")),
        "{err}"
    );
    store(&stored);
    ok(&["summary", s(&mcap)]);
}
