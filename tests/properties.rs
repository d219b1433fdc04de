//! Property tests of every parser kanodo has, on hostile input: the EuRoC
//! CSV readers (IMU, ground truth), the TUM reader, sensor.yaml, the ROS 1
//! bag reader (with rosbags from ROSBAGS_VENV), the MCAP reader, the model
//! file loader. Each case mutates a real, valid input
//! (bit flips, truncation, zeroed or random byte ranges, length fields pointed
//! past the end, hostile values in a field) and checks the invariants: no
//! panic, no hang (each call has a deadline), no huge allocation (a length of
//! 2^60 would abort the process), and an error that names the file.
//!
//! `KANODO_PROPTEST_CASES` sets the cases per test (default 256, which keeps
//! the whole file well under a minute in CI); a failing case is shrunk and
//! printed by proptest. The cases come from a fixed seed, so CI runs the same
//! ones every time; `KANODO_PROPTEST_RANDOM=1` draws new ones (for long
//! hunting runs).

mod common;

use common::{arg as s, kanodo_ok as kanodo};

use kanodo::ingest::IngestOptions;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
use std::fs;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

/// The longest any one parse may take before the case counts as a hang.
const DEADLINE: Duration = Duration::from_secs(20);

fn cases() -> u32 {
    std::env::var("KANODO_PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(256)
}

fn runner() -> TestRunner {
    let config = Config { cases: cases(), failure_persistence: None, ..Config::default() };
    if std::env::var_os("KANODO_PROPTEST_RANDOM").is_some_and(|v| v == "1") {
        TestRunner::new(config)
    } else {
        TestRunner::new_with_rng(config, TestRng::deterministic_rng(RngAlgorithm::ChaCha))
    }
}

/// One change to a file's bytes; positions are fractions of its length, so
/// one strategy fits files of any size.
#[derive(Debug, Clone)]
enum Mutation {
    FlipBit {
        at: f64,
        bit: u8,
    },
    Truncate {
        at: f64,
    },
    Zero {
        at: f64,
        len: usize,
    },
    Overwrite {
        at: f64,
        bytes: Vec<u8>,
    },
    /// A little-endian u64 written over 8 bytes: what a corrupt length looks like.
    Length {
        at: f64,
        value: u64,
    },
    Duplicate {
        at: f64,
        len: usize,
    },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let at = 0.0..1.0f64;
    let length = prop_oneof![
        Just(1u64 << 60),
        Just(u64::MAX),
        Just(u64::MAX - 8),
        (1u64 << 20)..(1u64 << 32),
        0u64..64,
    ];
    prop_oneof![
        (at.clone(), 0..8u8).prop_map(|(at, bit)| Mutation::FlipBit { at, bit }),
        at.clone().prop_map(|at| Mutation::Truncate { at }),
        (at.clone(), 1..512usize).prop_map(|(at, len)| Mutation::Zero { at, len }),
        (at.clone(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(at, bytes)| Mutation::Overwrite { at, bytes }),
        (at.clone(), length).prop_map(|(at, value)| Mutation::Length { at, value }),
        (at, 1..256usize).prop_map(|(at, len)| Mutation::Duplicate { at, len }),
    ]
}

fn position(at: f64, len: usize) -> usize {
    ((at * len as f64) as usize).min(len.saturating_sub(1))
}

fn apply(bytes: &[u8], mutations: &[Mutation]) -> Vec<u8> {
    let mut out = bytes.to_vec();
    for m in mutations {
        if out.is_empty() {
            break;
        }
        let n = out.len();
        match m {
            Mutation::FlipBit { at, bit } => out[position(*at, n)] ^= 1 << bit,
            Mutation::Truncate { at } => out.truncate(position(*at, n)),
            Mutation::Zero { at, len } => {
                let start = position(*at, n);
                out[start..(start + len).min(n)].fill(0);
            }
            Mutation::Overwrite { at, bytes } => {
                let start = position(*at, n);
                let end = (start + bytes.len()).min(n);
                out[start..end].copy_from_slice(&bytes[..end - start]);
            }
            Mutation::Length { at, value } => {
                let start = position(*at, n);
                let end = (start + 8).min(n);
                out[start..end].copy_from_slice(&value.to_le_bytes()[..end - start]);
            }
            Mutation::Duplicate { at, len } => {
                let start = position(*at, n);
                let piece = out[start..(start + len).min(n)].to_vec();
                out.splice(start..start, piece);
            }
        }
    }
    out
}

/// Values a hostile or broken CSV/TUM/YAML field may hold.
fn hostile_field() -> impl Strategy<Value = String> {
    prop_oneof![
        Just(String::new()),
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just("1e999".to_string()),
        Just("99999999999999999999999999".to_string()),
        Just("-9223372036854775809".to_string()),
        Just("0x1f".to_string()),
        Just("1,2".to_string()),
        Just("\"".to_string()),
        Just("\r\n".to_string()),
        Just("\u{feff}1".to_string()),
        Just("1.5e-400".to_string()),
        Just("{a: [".to_string()),
        Just("*anchor".to_string()),
        "[ -~]{0,12}",
        any::<f64>().prop_map(|v| v.to_string()),
        any::<i64>().prop_map(|v| v.to_string()),
    ]
}

/// Replaces the `field`th token (split on `,` or whitespace) of line `line`.
fn replace_field(text: &str, line: f64, field: usize, value: &str) -> String {
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    let target = position(line, lines.len());
    let mut out = String::with_capacity(text.len() + value.len());
    for (i, l) in lines.iter().enumerate() {
        if i != target {
            out.push_str(l);
            continue;
        }
        let starts: Vec<usize> =
            std::iter::once(0).chain(l.match_indices([',', ' ', ':', '\t']).map(|(i, _)| i + 1)).collect();
        let start = starts[field % starts.len()];
        let end = l[start..].find([',', ' ', '\t', '\r', '\n']).map_or(l.len(), |e| start + e);
        out.push_str(&l[..start]);
        out.push_str(value);
        out.push_str(&l[end..]);
    }
    out
}

/// A hostile edit of a text file: byte mutations or a field replaced.
#[derive(Debug, Clone)]
enum TextEdit {
    Bytes(Vec<Mutation>),
    Field { line: f64, field: usize, value: String },
}

fn text_edit() -> impl Strategy<Value = TextEdit> {
    prop_oneof![
        prop::collection::vec(mutation(), 1..4).prop_map(TextEdit::Bytes),
        (0.0..1.0f64, 0..20usize, hostile_field()).prop_map(|(line, field, value)| TextEdit::Field {
            line,
            field,
            value
        }),
    ]
}

fn edit(original: &[u8], e: &TextEdit) -> Vec<u8> {
    match e {
        TextEdit::Bytes(mutations) => apply(original, mutations),
        TextEdit::Field { line, field, value } => {
            replace_field(&String::from_utf8_lossy(original), *line, *field, value).into_bytes()
        }
    }
}

/// Runs `parse` with a deadline; a panic or a hang fails the case.
fn guarded<T: Send + 'static>(
    what: &str,
    parse: impl FnOnce() -> T + Send + 'static,
) -> Result<T, TestCaseError> {
    let (send, receive) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = send.send(catch_unwind(AssertUnwindSafe(parse)));
    });
    match receive.recv_timeout(DEADLINE) {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(_)) => Err(TestCaseError::fail(format!("{what}: panicked"))),
        Err(_) => Err(TestCaseError::fail(format!("{what}: no answer in {DEADLINE:?} (a hang)"))),
    }
}

/// Checks that a failed parse names `file` in its error.
fn names_file<T>(result: anyhow::Result<T>, file: &str) -> Result<(), TestCaseError> {
    if let Err(e) = result {
        let message = format!("{e:#}");
        prop_assert!(message.contains(file), "the error does not name {file}: {message}");
        prop_assert!(!message.contains('\n'), "a multi-line error: {message}");
    }
    Ok(())
}

/// Mutates `inner` (relative to the recording folder) and opens the recording.
fn ingest_property(inner: &str, ground_truth: Option<&str>) {
    let dir = tempfile::tempdir().unwrap();
    let seq = common::synthetic_recording(dir.path(), 3, 16, 8);
    // A TUM ground truth beside the recording, from its own EuRoC CSV.
    let csv = fs::read_to_string(seq.join("mav0/state_groundtruth_estimate0/data.csv")).unwrap();
    let tum: String = csv
        .lines()
        .skip(1)
        .map(|row| {
            let v: Vec<&str> = row.split(',').collect();
            let t: i64 = v[0].parse().unwrap();
            format!(
                "{}.{:09} {} {} {} {} {} {} {}\n",
                t / 1_000_000_000,
                t % 1_000_000_000,
                v[1],
                v[2],
                v[3],
                v[5],
                v[6],
                v[7],
                v[4]
            )
        })
        .collect();
    fs::write(dir.path().join("gt.tum"), tum).unwrap();
    let file = match ground_truth {
        Some(name) => dir.path().join(name),
        None => seq.join(inner),
    };
    let original = fs::read(&file).unwrap();
    let options = IngestOptions {
        ground_truth: ground_truth.map(|n| dir.path().join(n)),
        skip_bad_rows: false,
        calibration: None,
    };
    kanodo::ingest::open(&seq, &options).expect("the unmutated recording opens");
    let file_name = file.file_name().unwrap().to_string_lossy().into_owned();
    runner()
        .run(&(text_edit(), any::<bool>()), |(e, skip_bad_rows)| {
            fs::write(&file, edit(&original, &e)).unwrap();
            let (seq, options) = (seq.clone(), IngestOptions { skip_bad_rows, ..options.clone() });
            let result = guarded(inner, move || kanodo::ingest::open(&seq, &options).map(|_| ()))?;
            names_file(result, &file_name)
        })
        .unwrap();
}

#[test]
fn imu_csv() {
    ingest_property("mav0/imu0/data.csv", None);
}

#[test]
fn ground_truth_csv() {
    ingest_property("mav0/state_groundtruth_estimate0/data.csv", None);
}

#[test]
fn tum_ground_truth() {
    ingest_property("gt.tum", Some("gt.tum"));
}

#[test]
fn sensor_yaml() {
    ingest_property("mav0/imu0/sensor.yaml", None);
}

#[test]
fn camera_index_and_body_yaml() {
    ingest_property("mav0/cam0/data.csv", None);
    ingest_property("mav0/body.yaml", None);
}

/// A converted and evaluated recording (every record kind kanodo writes:
/// chunks of each stream, metadata, attachments, the summary) and the KAN and
/// MLP model files.
fn evaluated(dir: &Path) -> (PathBuf, [PathBuf; 2]) {
    let mcap = common::converted_synthetic(dir, "v.mcap", 3, 16, 8);
    let models = ["mlp", "kan"].map(|m| dir.join(format!("{m}.json")));
    for (name, path) in ["mlp", "kan"].iter().zip(&models) {
        kanodo(&[
            "evaluate",
            s(&mcap),
            "--model",
            name,
            "--max-epochs",
            "1",
            "--model-out",
            s(path),
            "--quiet",
        ]);
    }
    (mcap, models)
}

#[test]
fn mcap_reader() {
    let dir = tempfile::tempdir().unwrap();
    let (mcap, _) = evaluated(dir.path());
    let original = fs::read(&mcap).unwrap();
    let mutated = dir.path().join("mutated.mcap");
    runner()
        .run(&prop::collection::vec(mutation(), 1..4), |mutations| {
            fs::write(&mutated, apply(&original, &mutations)).unwrap();
            let path = mutated.clone();
            let results = guarded("mcap", move || {
                [
                    kanodo::log::info(&path).map(|_| ()),
                    kanodo::log::read_recording(&path).map(|_| ()),
                    kanodo::results::stored_summary(&path).map(|_| ()),
                    kanodo::log::read_series(&path, "/kanodo/mlp/dp_pred").map(|_| ()),
                    kanodo::log::read_attachment(&path, "kanodo.kan.model.json").map(|_| ()),
                    kanodo::log::read_images(&path).map(|_| ()),
                    kanodo::log::validate(&path),
                ]
            })?;
            for result in results {
                names_file(result, "mutated.mcap")?;
            }
            Ok(())
        })
        .unwrap();
    assert!(peak_resident_bytes() < 1 << 30, "peak RSS {} bytes", peak_resident_bytes());
}

/// A ROS 1 bag written by rosbags (two seconds of every EuRoC topic),
/// mutated, opened and every frame read.
#[test]
fn ros1_bag_reader() {
    let Some(venv) = common::rosbags_venv() else { return };
    let dir = tempfile::tempdir().unwrap();
    let asl = common::asl_with_every_stream(dir.path());
    let bag = dir.path().join("short.bag");
    common::asl_to_bag(&venv, &asl, &bag, &["--seconds", "2"]);
    let original = fs::read(&bag).unwrap();
    let mutated = dir.path().join("mutated.bag");
    runner()
        .run(&prop::collection::vec(mutation(), 1..4), |mutations| {
            fs::write(&mutated, apply(&original, &mutations)).unwrap();
            let path = mutated.clone();
            let result = guarded("bag", move || {
                let (recording, mut source) = kanodo::ingest::open(&path, &IngestOptions::default())?;
                for camera in &recording.cameras {
                    for frame in &camera.frames {
                        source.read_frame(&camera.name, frame)?;
                    }
                }
                anyhow::Ok(())
            })?;
            names_file(result, "mutated.bag")
        })
        .unwrap();
}

/// This process's peak resident set (VmHWM).
fn peak_resident_bytes() -> u64 {
    let status = fs::read_to_string("/proc/self/status").unwrap();
    let line = status.lines().find(|l| l.starts_with("VmHWM:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse::<u64>().unwrap() * 1024
}

/// Hostile values for a JSON leaf: wrong types, huge and negative sizes,
/// numbers JSON cannot hold (NaN and infinities come back as strings or overflow).
fn hostile_json() -> impl Strategy<Value = serde_json::Value> {
    use serde_json::json;
    prop_oneof![
        Just(json!(null)),
        Just(json!("NaN")),
        Just(json!(-1)),
        Just(json!(0)),
        Just(json!(u64::MAX)),
        Just(json!(1u64 << 40)),
        Just(json!(1e300)),
        Just(json!([])),
        Just(json!([1u64 << 40, 3])),
        Just(json!([60, 1u64 << 33, 3])),
        Just(json!({})),
        Just(json!("x")),
        any::<f64>().prop_map(|v| json!(v)),
        any::<i32>().prop_map(|v| json!(v)),
    ]
}

/// Every path to a leaf or array of `value`.
fn paths(value: &serde_json::Value, prefix: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    match value {
        serde_json::Value::Object(map) => {
            for (k, v) in map {
                prefix.push(k.clone());
                out.push(prefix.clone());
                paths(v, prefix, out);
                prefix.pop();
            }
        }
        // Short arrays (shapes, widths) element by element; long ones (data) as a whole.
        serde_json::Value::Array(items) if items.len() <= 8 => {
            for (i, v) in items.iter().enumerate() {
                prefix.push(i.to_string());
                out.push(prefix.clone());
                paths(v, prefix, out);
                prefix.pop();
            }
        }
        _ => {}
    }
}

fn replace_at(value: &mut serde_json::Value, path: &[String], new: serde_json::Value) {
    let mut target = value;
    for key in path {
        target = match target {
            serde_json::Value::Object(map) => map.get_mut(key).unwrap(),
            serde_json::Value::Array(items) => &mut items[key.parse::<usize>().unwrap()],
            _ => unreachable!("paths only lead through objects and arrays"),
        };
    }
    *target = new;
}

#[test]
fn model_files() {
    let dir = tempfile::tempdir().unwrap();
    let (_, models) = evaluated(dir.path());
    for model in &models {
        let text = fs::read_to_string(model).unwrap();
        let value: serde_json::Value = serde_json::from_str(&text).unwrap();
        let mut all = Vec::new();
        paths(&value, &mut Vec::new(), &mut all);
        let edit_strategy = prop_oneof![
            (0..all.len(), hostile_json()).prop_map(|(i, v)| (Some((i, v)), Vec::new())),
            prop::collection::vec(mutation(), 1..4).prop_map(|m| (None, m)),
        ];
        runner()
            .run(&edit_strategy, |(json_edit, mutations)| {
                let text = match json_edit {
                    Some((i, new)) => {
                        let mut edited = value.clone();
                        replace_at(&mut edited, &all[i], new);
                        edited.to_string()
                    }
                    None => String::from_utf8_lossy(&apply(text.as_bytes(), &mutations)).into_owned(),
                };
                let result = guarded("model", move || {
                    kanodo::train::TrainedModel::from_json(&text, "m.json").map(|_| ())
                })?;
                names_file(result, "m.json")
            })
            .unwrap();
    }
}
