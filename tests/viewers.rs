//! The viewer-compatibility check: a converted recording (IMU, ground truth,
//! Vicon, both cameras, frame tree), then the same file with evaluate's
//! annotations, goes through the real Rerun CLI, whose log
//! must hold no error and whose chunks must carry the archetype each channel
//! should become (scripts/viewer_check.sh holds the expectations).
//!
//! Needs RERUN_VENV pointing at a virtual environment with `rerun-sdk` and
//! `mcap` (scripts/test.sh makes one); without it the test says so and passes,
//! so `cargo test` works offline, while CI always runs it.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn rerun_venv() -> Option<PathBuf> {
    let venv = PathBuf::from(std::env::var_os("RERUN_VENV")?);
    venv.join("bin").join("rerun").is_file().then_some(venv)
}

fn kanodo(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_kanodo")).args(args).output().expect("kanodo runs");
    assert!(out.status.success(), "kanodo {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// Runs the check script on `mcap` and asserts the archetypes it reported.
fn viewer_check(venv: &Path, mcap: &Path, archetypes: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts").join("viewer_check.sh");
    let out = Command::new("bash").arg(script).arg(mcap).env("RERUN_VENV", venv).output().expect("bash runs");
    let report = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "viewer check failed:\n{report}");
    for archetype in archetypes {
        assert!(report.contains(&format!("-> {archetype}")), "{archetype} not reported:\n{report}");
    }
}

#[test]
fn converted_recording_reads_in_rerun_as_the_expected_archetypes() {
    let Some(venv) = rerun_venv() else {
        eprintln!("skipped: set RERUN_VENV to a venv with rerun-sdk and mcap (scripts/test.sh does)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let seq = common::synthetic_recording(dir.path(), 4, 32, 24);
    let mcap = dir.path().join("viewer.mcap");
    kanodo(&["convert", seq.to_str().unwrap(), mcap.to_str().unwrap(), "--quiet"]);
    viewer_check(&venv, &mcap, &["Scalars", "InstancePoses3D", "Transform3D", "EncodedImage"]);
    // The channels evaluate adds: dp and drift series, poses, transforms,
    // paths, point clouds and the summary log.
    kanodo(&["evaluate", mcap.to_str().unwrap(), "--model", "all", "--max-epochs", "1", "--quiet"]);
    viewer_check(&venv, &mcap, &["Scalars", "InstancePoses3D", "Transform3D", "EncodedImage", "Points3D", "TextLog"]);
}
