//! The viewer-compatibility check: a converted recording (IMU, ground truth,
//! Vicon, both cameras and their calibrations, frame tree), then the same file with evaluate's
//! annotations, goes through the real Rerun CLI, whose log
//! must hold no error and whose chunks must carry the archetype each channel
//! should become (scripts/viewer_check.sh holds the expectations).
//!
//! Needs RERUN_VENV pointing at a virtual environment with `rerun-sdk` and
//! `mcap` (scripts/test.sh makes one); without it the test says so and passes,
//! so `cargo test` works offline, while under CI=true it fails.

mod common;

use common::kanodo_ok as kanodo;

use std::path::{Path, PathBuf};
use std::process::Command;

/// EuRoC's imu0/sensor.yaml noise model, which the synthetic recordings'
/// sensor.yaml leaves out, for `odometry --imu-noise`.
const EUROC_IMU_NOISE: &str = "1.6968e-04,2.0e-3,1.9393e-05,3.0e-3";

fn rerun_venv() -> Option<PathBuf> {
    let venv = PathBuf::from(std::env::var_os("RERUN_VENV")?);
    venv.join("bin").join("rerun").is_file().then_some(venv)
}

/// Runs the check script on `mcap`, asserts the archetypes it reported, and
/// returns its report.
fn viewer_check(venv: &Path, mcap: &Path, archetypes: &[&str]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts").join("viewer_check.sh");
    let out = Command::new("bash").arg(script).arg(mcap).env("RERUN_VENV", venv).output().expect("bash runs");
    let report = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "viewer check failed:\n{report}");
    for archetype in archetypes {
        assert!(report.contains(&format!("-> {archetype}")), "{archetype} not reported:\n{report}");
    }
    report
}

#[test]
fn converted_recording_reads_in_rerun_as_the_expected_archetypes() {
    let Some(venv) = rerun_venv() else {
        return common::skipped(
            "RERUN_VENV is not set to a venv with rerun-sdk and mcap (scripts/test.sh makes one)",
        );
    };
    let dir = tempfile::tempdir().unwrap();
    let mcap = common::converted_synthetic(dir.path(), "viewer.mcap", 4, 32, 24);
    let report =
        viewer_check(&venv, &mcap, &["Scalars", "InstancePoses3D", "Transform3D", "EncodedImage", "Pinhole"]);
    for camera in ["cam0", "cam1"] {
        let placed =
            format!("ok   /{camera}/image_raw on the image plane [{camera}_image_plane] of its Pinhole");
        assert!(report.contains(&placed), "{placed} not reported:\n{report}");
    }
    // The channels evaluate and odometry add: dp and drift series, poses,
    // transforms, paths, point clouds and the summary logs.
    kanodo(&["evaluate", mcap.to_str().unwrap(), "--model", "all", "--max-epochs", "1", "--quiet"]);
    kanodo(&["odometry", mcap.to_str().unwrap(), "--imu-noise", EUROC_IMU_NOISE]);
    viewer_check(
        &venv,
        &mcap,
        &["Scalars", "InstancePoses3D", "Transform3D", "EncodedImage", "Pinhole", "Points3D", "TextLog"],
    );

    // The shipped blueprint builds with this Rerun.
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("viewers").join("rerun_view.py");
    let rbl = dir.path().join("viewer.rbl");
    let out = Command::new(venv.join("bin").join("python"))
        .arg(script)
        .arg(&mcap)
        .arg("--save")
        .arg(&rbl)
        .env("RERUN_ANALYTICS", "0")
        .output()
        .expect("python runs");
    assert!(out.status.success(), "rerun_view.py --save: {}", String::from_utf8_lossy(&out.stderr));
    assert!(std::fs::metadata(&rbl).unwrap().len() > 1000);

    // A recording with an IMU and nothing else, after odometry.
    let imu_only = odometry_without_truth(dir.path());
    viewer_check(&venv, &imu_only, &["Scalars", "InstancePoses3D", "Transform3D", "Points3D", "TextLog"]);
}

/// A synthetic recording converted with its IMU (and calibration) alone,
/// then given odometry.
fn odometry_without_truth(dir: &Path) -> PathBuf {
    let seq = common::synthetic_recording(dir, 0, 8, 8);
    let mcap = dir.join("imu_only.mcap");
    kanodo(&["convert", seq.to_str().unwrap(), mcap.to_str().unwrap(), "--streams", "imu", "--quiet"]);
    kanodo(&["odometry", mcap.to_str().unwrap(), "--imu-noise", EUROC_IMU_NOISE]);
    mcap
}

/// Every topic the shipped Foxglove layout refers to is one that convert or
/// evaluate writes, so renaming a topic cannot silently empty a panel.
#[test]
fn foxglove_layout_names_only_topics_the_files_have() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = evaluated_recording(dir.path());
    let info = kanodo::log::info(&mcap).unwrap();
    let topics: Vec<&str> = info.channels.iter().map(|c| c.topic.as_str()).collect();
    let referenced = foxglove_layout_topics();
    assert!(referenced.len() > 10, "{referenced:?}");
    for topic in &referenced {
        assert!(
            topics.contains(&topic.as_str()),
            "layout refers to {topic}, which the file lacks: {topics:?}"
        );
    }
    // On a recording without ground truth the odometry's panels still fill:
    // every estimate topic the layout names is in the file.
    let imu_only = odometry_without_truth(dir.path());
    let info = kanodo::log::info(&imu_only).unwrap();
    let estimate: Vec<String> = kanodo::results::layout::odometry_topics(false, true);
    let shown: Vec<&String> = referenced.iter().filter(|t| estimate.contains(t)).collect();
    assert!(shown.len() >= 5, "the layout shows too little of the odometry: {shown:?}");
    for topic in shown {
        assert!(info.channels.iter().any(|c| &c.topic == topic), "{topic} missing without ground truth");
    }
}

/// A synthetic recording converted, evaluated with every model (one
/// epoch), and given odometry.
fn evaluated_recording(dir: &Path) -> PathBuf {
    let mcap = common::converted_synthetic(dir, "layout.mcap", 4, 32, 24);
    kanodo(&["evaluate", mcap.to_str().unwrap(), "--model", "all", "--max-epochs", "1", "--quiet"]);
    kanodo(&["odometry", mcap.to_str().unwrap(), "--imu-noise", EUROC_IMU_NOISE]);
    mcap
}

/// Every topic the shipped Foxglove layout refers to.
fn foxglove_layout_topics() -> Vec<String> {
    let layout_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("viewers").join("foxglove-layout.json");
    let layout: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(layout_path).unwrap()).unwrap();
    let mut referenced = Vec::new();
    for panel in layout["configById"].as_object().unwrap().values() {
        if let Some(shown) = panel["topics"].as_object() {
            referenced.extend(shown.keys().cloned());
        }
        for path in panel["paths"].as_array().into_iter().flatten() {
            // A message path: the topic, then `.field[index]`.
            let value = path["value"].as_str().unwrap();
            referenced.push(value.split('.').next().unwrap().to_string());
        }
        for key in ["imageTopic", "calibrationTopic", "topicToRender"] {
            let topic = panel["imageMode"][key].as_str().or(panel[key].as_str());
            referenced.extend(topic.map(str::to_string));
        }
    }
    referenced
}

/// The result-topic patterns of the shipped Rerun blueprint: its string
/// constants that start with `/kanodo/`.
fn rerun_patterns() -> Vec<String> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("viewers").join("rerun_view.py");
    std::fs::read_to_string(script)
        .unwrap()
        .lines()
        .filter_map(|line| {
            let (_, value) = line.split_once(" = \"/kanodo/")?;
            Some(format!("/kanodo/{}", value.strip_suffix('"')?))
        })
        .collect()
}

/// rerun_view.py's pattern semantics: `*` is one path segment, `**` any number.
fn pattern_matches(pattern: &str, topic: &str) -> bool {
    match pattern.split_once('*') {
        None => pattern == topic,
        Some((head, rest)) => {
            let Some(tail) = topic.strip_prefix(head) else { return false };
            let (any_depth, rest) = match rest.strip_prefix('*') {
                Some(rest) => (true, rest),
                None => (false, rest),
            };
            (0..=tail.len())
                .filter(|&n| tail.is_char_boundary(n))
                .any(|n| (any_depth || !tail[..n].contains('/')) && pattern_matches(rest, &tail[n..]))
        }
    }
}

/// Patterns, topics and whether the one matches the other.
const PATTERN_CASES: [(&str, &str, bool); 5] = [
    ("/kanodo/*/dp_pred", "/kanodo/kan/dp_pred", true),
    ("/kanodo/*/dp_pred", "/kanodo/baseline/zero/dp_pred", false),
    ("/kanodo/**/drift/chained", "/kanodo/baseline/zero/drift/chained", true),
    ("/kanodo/**/drift/chained", "/kanodo/kan/drift/overlapping", false),
    ("/kanodo/groundtruth/dp", "/kanodo/groundtruth/dp_train", false),
];

/// The test's matcher agrees with `pattern_regex` of `viewers/rerun_view.py`
/// itself (its source run by the system Python: the function needs only `re`).
#[test]
fn the_pattern_semantics_are_those_of_the_blueprint_script() {
    for (pattern, topic, expected) in PATTERN_CASES {
        assert_eq!(pattern_matches(pattern, topic), expected, "{pattern} on {topic}");
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("viewers").join("rerun_view.py");
    let cases: Vec<String> = PATTERN_CASES.iter().map(|(p, t, _)| format!("({p:?}, {t:?})")).collect();
    let program = format!(
        "import ast, re, sys\n\
         tree = ast.parse(open(sys.argv[1]).read())\n\
         [f] = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == 'pattern_regex']\n\
         scope = {{'re': re}}\n\
         exec(compile(ast.Module(body=[f], type_ignores=[]), 'rerun_view.py', 'exec'), scope)\n\
         for p, t in [{}]: print(bool(scope['pattern_regex'](p).match(t)))\n",
        cases.join(", ")
    );
    let out = match Command::new("python3").arg("-c").arg(&program).arg(&script).output() {
        Ok(out) => out,
        Err(err) => return common::skipped(&format!("no python3 to run rerun_view.py's patterns ({err})")),
    };
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let python: Vec<bool> = String::from_utf8_lossy(&out.stdout).lines().map(|l| l == "True").collect();
    let expected: Vec<bool> = PATTERN_CASES.iter().map(|c| c.2).collect();
    assert_eq!(python, expected, "rerun_view.py's pattern_regex on {cases:?}");
}

/// The results layout lists exactly the result topics evaluate writes, and
/// both viewers name only topics of that layout: renaming a topic in
/// `kanodo::results` fails here rather than emptying a panel or a view.
#[test]
fn viewer_files_name_only_topics_of_the_results_layout() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = evaluated_recording(dir.path());
    let summary = kanodo::results::stored_summary(&mcap).unwrap().unwrap();
    let panel = kanodo::results::stored_splines(&mcap).unwrap();
    assert!(panel.is_some(), "the KAN's spline panel");
    let mut layout = kanodo::results::layout::evaluated_topics(&summary, panel.as_ref()).unwrap();
    layout.extend(kanodo::results::layout::odometry_topics(true, true));
    layout.sort();
    let info = kanodo::log::info(&mcap).unwrap();
    let mut written: Vec<String> =
        info.channels.iter().map(|c| c.topic.clone()).filter(|t| t.starts_with("/kanodo/")).collect();
    written.sort();
    assert_eq!(written, layout, "evaluate and odometry wrote other result topics than the layout lists");

    let foxglove: Vec<String> =
        foxglove_layout_topics().into_iter().filter(|t| t.starts_with("/kanodo/")).collect();
    assert!(foxglove.len() > 10, "{foxglove:?}");
    for topic in &foxglove {
        assert!(
            layout.contains(topic),
            "the Foxglove layout refers to {topic}, which the results layout lacks"
        );
    }
    let patterns = rerun_patterns();
    assert_eq!(patterns.len(), 7, "{patterns:?}");
    for pattern in &patterns {
        assert!(
            layout.iter().any(|topic| pattern_matches(pattern, topic)),
            "rerun_view.py's {pattern} matches no topic of the results layout: {layout:?}"
        );
    }
}
