//! An evaluated file read by Foxglove's own decoders: `tests/foxglove/
//! decode_check.mjs` (Node, with @mcap/core, @mcap/support,
//! @foxglove/rosmsg, @foxglove/rosmsg2-serialization and protobufjs pinned
//! in `tests/foxglove/package-lock.json`) decodes every message of every
//! channel, checks its fields against its schema, and resolves every message
//! path of `viewers/foxglove-layout.json`.
//!
//! Needs `node` and the packages (`scripts/test.sh` runs `npm ci`); without
//! them the test says so and passes, except under CI=true, where it fails.

mod common;

use common::{arg, kanodo_ok};

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn manifest_dir() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The check script, when node and its packages are installed.
fn decode_check_script() -> Option<PathBuf> {
    let folder = manifest_dir().join("tests").join("foxglove");
    let node_runs = Command::new("node").arg("--version").output().is_ok_and(|o| o.status.success());
    let installed = folder.join("node_modules").join("@mcap").join("core").is_dir();
    (node_runs && installed).then(|| folder.join("decode_check.mjs"))
}

fn decode_check(script: &Path, mcap: &Path, layout: &Path) -> (Output, String) {
    let out = Command::new("node").arg(script).arg(mcap).arg(layout).output().expect("node runs");
    let report = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out, report)
}

#[test]
fn foxglove_decoders_read_every_message_and_every_layout_path() {
    let Some(script) = decode_check_script() else {
        return common::skipped(
            "it needs node and `npm ci --prefix tests/foxglove` (scripts/test.sh does both)",
        );
    };
    let dir = tempfile::tempdir().unwrap();
    let mcap = common::converted_synthetic(dir.path(), "foxglove.mcap", 4, 32, 24);
    kanodo_ok(&["evaluate", arg(&mcap), "--model", "all", "--max-epochs", "1", "--quiet"]);
    // And odometry's channels, which the layout plots too (the synthetic
    // sensor.yaml has no random walks: EuRoC's noise model is given).
    kanodo_ok(&["odometry", arg(&mcap), "--imu-noise", "1.6968e-04,2.0e-3,1.9393e-05,3.0e-3"]);
    let layout = manifest_dir().join("viewers").join("foxglove-layout.json");

    let (out, report) = decode_check(&script, &mcap, &layout);
    assert!(out.status.success(), "Foxglove's decoders found problems:\n{report}");
    for schema in [
        "sensor_msgs/msg/Imu",
        "std_msgs/msg/Float64MultiArray",
        "foxglove.PoseInFrame",
        "foxglove.PosesInFrame",
        "foxglove.FrameTransforms",
        "foxglove.CompressedImage",
        "foxglove.CameraCalibration",
        "foxglove.PointCloud",
        "foxglove.Log",
    ] {
        assert!(report.contains(&format!("({schema}): ")), "no channel of {schema} checked:\n{report}");
    }
    assert!(report.contains("message paths checked"), "{report}");

    // The check can fail: a plot series past the end of dp's three values
    // resolves to nothing.
    let text = std::fs::read_to_string(&layout).unwrap();
    let broken = text.replacen("/kanodo/kan/dp_pred.data[0]", "/kanodo/kan/dp_pred.data[3]", 1);
    assert_ne!(text, broken, "the layout plots /kanodo/kan/dp_pred.data[0]");
    let broken_layout = dir.path().join("broken-layout.json");
    std::fs::write(&broken_layout, broken).unwrap();
    let (out, report) = decode_check(&script, &mcap, &broken_layout);
    assert!(!out.status.success(), "{report}");
    assert!(
        report.contains("layout path /kanodo/kan/dp_pred.data[3] gives undefined, not a number"),
        "{report}"
    );
}
