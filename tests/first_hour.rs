//! What a newcomer meets in the first hour: a slip never costs an input or
//! another model's results, a bad output or flag is refused before any
//! work, errors read once, and `--help` lists only what a command honours.

mod common;

use common::{
    arg as s, converted_synthetic, kanodo, kanodo_fails_in_one_line, kanodo_ok, synthetic_recording,
};
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// Every file under `dir` with its size and modification time.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, (u64, SystemTime)> {
    let mut files = BTreeMap::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(at) = pending.pop() {
        for entry in fs::read_dir(&at).unwrap() {
            let entry = entry.unwrap();
            let meta = entry.metadata().unwrap();
            if meta.is_dir() {
                files.insert(entry.path(), (0, meta.modified().unwrap()));
                pending.push(entry.path());
            } else {
                files.insert(entry.path(), (meta.len(), meta.modified().unwrap()));
            }
        }
    }
    files
}

/// `args` as kanodo takes them.
fn as_strs(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

/// Runs kanodo, asserts it failed with exit status `code` and one error
/// line in kanodo's style, and returns that line.
fn fails_with(code: i32, args: &[&str]) -> String {
    let out = kanodo(args);
    let stderr = common::stderr(&out);
    assert_eq!(out.status.code(), Some(code), "kanodo {args:?}: {stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr}");
    assert!(stderr.starts_with("kanodo: error: "), "{stderr}");
    stderr
}

#[test]
fn an_output_that_is_any_input_is_refused_under_any_spelling_and_the_input_kept() {
    let dir = tempfile::tempdir().unwrap();
    let seq = synthetic_recording(dir.path(), 2, 16, 8);
    let gt = seq.join("mav0/state_groundtruth_estimate0/data.csv");
    let original = fs::read(&gt).unwrap();
    let hard = dir.path().join("gt-hard-link.csv");
    fs::hard_link(&gt, &hard).unwrap();
    let soft = dir.path().join("gt-symlink.csv");
    std::os::unix::fs::symlink(&gt, &soft).unwrap();
    let dotted = seq.join("mav0/./state_groundtruth_estimate0/../state_groundtruth_estimate0/data.csv");
    for output in [&gt, &hard, &soft, &dotted] {
        let err =
            kanodo_fails_in_one_line(&["convert", s(&seq), s(output), "--groundtruth", s(&gt), "--quiet"]);
        assert!(err.contains("refusing to write the output") && err.contains("over the input"), "{err}");
        assert_eq!(fs::read(&gt).unwrap(), original, "{output:?} replaced the ground truth");
    }
    let err = kanodo_fails_in_one_line(&["convert", s(&seq), s(&seq.join("mav0")), "--calibration", s(&seq)]);
    assert!(err.contains("is a folder"), "{err}");

    let a = converted_synthetic(dir.path(), "a.mcap", 2, 16, 8);
    let b = dir.path().join("b.mcap");
    fs::copy(&a, &b).unwrap();
    let model = dir.path().join("kan.json");
    kanodo_ok(&["train", s(&a), "--model", "kan", "--model-out", s(&model), "--max-epochs", "1", "--quiet"]);
    let a_bytes = fs::read(&a).unwrap();
    for args in [
        vec!["train", s(&a), "--model", "kan", "--model-out", s(&a)],
        vec!["train", s(&a), "--model", "kan", "--val-sequences", s(&b), "--model-out", s(&b)],
        vec!["evaluate", s(&a), "--mcap-out", s(&model), "--weights", s(&model), "--split", "all"],
        vec!["evaluate", s(&a), "--model", "kan", "--model-out", s(&a)],
        vec!["prune", s(&model), s(&a), "--model-out", s(&model)],
    ] {
        let err = kanodo_fails_in_one_line(&args);
        assert!(err.contains("over the input"), "{args:?}: {err}");
    }
    assert_eq!(fs::read(&a).unwrap(), a_bytes);
}

#[test]
fn re_evaluating_on_other_windows_names_what_it_would_remove_and_waits_for_replace() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = converted_synthetic(dir.path(), "e.mcap", 8, 16, 8);
    let quick = ["--max-epochs", "1", "--quiet"];
    let run = |extra: &[&str]| -> Vec<String> {
        let mut args = vec!["evaluate", s(&mcap)];
        args.extend(extra);
        args.extend(quick);
        args.into_iter().map(String::from).collect()
    };
    kanodo_ok(&as_strs(&run(&["--model", "all"])));
    let before = fs::read(&mcap).unwrap();

    let err = kanodo_fails_in_one_line(&as_strs(&run(&["--model", "kan", "--window", "20"])));
    assert!(err.contains("its mlp results were made on other windows"), "{err}");
    assert!(err.contains("--window 20 instead of 10") && err.contains("--replace"), "{err}");
    assert_eq!(fs::read(&mcap).unwrap(), before, "a refused evaluation changed the file");

    let table = kanodo_ok(&as_strs(&run(&["--model", "kan", "--window", "20", "--replace"])));
    assert!(table.contains("kan: 1 epochs") && table.contains("trained here"), "{table}");
    let info = kanodo::log::info(&mcap).unwrap();
    let mlp_topics: Vec<&str> =
        info.channels.iter().map(|c| c.topic.as_str()).filter(|t| t.starts_with("/kanodo/mlp")).collect();
    assert!(mlp_topics.is_empty(), "{mlp_topics:?}");
    assert!(!info.attachment_names.iter().any(|n| n.contains("mlp")), "{:?}", info.attachment_names);
    assert!(info.attachment_names.contains(&"kanodo.kan.model.json".to_string()));

    // A model evaluated on the same windows joins the kept one, which says it was not trained now.
    let table = kanodo_ok(&as_strs(&run(&["--model", "mlp", "--window", "20"])));
    let line =
        |model: &str| table.lines().find(|l| l.starts_with(&format!("{model}: "))).unwrap().to_string();
    assert!(line("kan").ends_with("kept from an earlier evaluation of this file."), "{table}");
    assert!(line("mlp").ends_with("trained here."), "{table}");
}

#[test]
fn the_next_run_on_a_target_removes_the_temporary_files_killed_runs_left() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = converted_synthetic(dir.path(), "e.mcap", 2, 16, 8);
    let leftover = dir.path().join(".e.mcap.kanodo-Xy12Ab.partial");
    fs::write(&leftover, vec![7u8; 2_500_000]).unwrap();
    let out = kanodo(&["evaluate", s(&mcap), "--model", "kan", "--max-epochs", "1", "--quiet"]);
    assert!(out.status.success(), "{}", common::stderr(&out));
    assert!(!leftover.exists());
    let stderr = common::stderr(&out);
    assert!(
        stderr.contains("removed 1 temporary file (2.5 MB) that interrupted runs left beside"),
        "{stderr}"
    );
}

#[test]
fn every_command_refuses_a_bad_output_before_it_reads_or_writes_anything() {
    let dir = tempfile::tempdir().unwrap();
    let seq = synthetic_recording(dir.path(), 2, 16, 8);
    let mcap = converted_synthetic(dir.path(), "a.mcap", 2, 16, 8);
    let model = dir.path().join("kan.json");
    kanodo_ok(&[
        "train",
        s(&mcap),
        "--model",
        "kan",
        "--model-out",
        s(&model),
        "--max-epochs",
        "1",
        "--quiet",
    ]);
    kanodo_ok(&["evaluate", s(&mcap), "--model", "kan", "--max-epochs", "1", "--quiet"]);
    let folder = dir.path().join("folder");
    fs::create_dir(&folder).unwrap();
    let file = dir.path().join("file.txt");
    fs::write(&file, b"keep").unwrap();
    let nowhere = dir.path().join("no-such-folder/out.mcap");
    let (is_folder, is_file) = ("is a folder: give the output a file name", "is a file, not a folder");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["convert", s(&seq), s(&folder)], is_folder),
        (vec!["convert", s(&seq), s(&nowhere)], "does not exist"),
        (vec!["evaluate", s(&mcap), "--mcap-out", s(&folder)], is_folder),
        (vec!["evaluate", s(&mcap), "--model", "kan", "--model-out", s(&folder)], is_folder),
        (vec!["train", s(&mcap), "--model", "kan", "--model-out", s(&folder)], is_folder),
        (vec!["prune", s(&model), s(&mcap), "--model-out", s(&folder)], is_folder),
        (vec!["crosseval", "--train", s(&mcap), "--test", s(&mcap), "--out", s(&file)], is_file),
        (vec!["ablate", s(&mcap), "--out", s(&file), "--rates", "200", "--windows", "5"], is_file),
        (vec!["report", s(&mcap), "--out", s(&file)], is_file),
        (vec!["export", s(&mcap), "--tum", s(&file)], is_file),
        (vec!["export", s(&mcap), "--csv", s(&file)], is_file),
        (vec!["demo", "--out", s(&file)], is_file),
    ];
    for (mut args, expected) in cases {
        args.push("--quiet");
        let before = snapshot(dir.path());
        let err = fails_with(1, &args);
        assert!(err.contains(expected), "{args:?}: {err}");
        assert_eq!(snapshot(dir.path()), before, "{args:?} wrote something before refusing");
    }
    // A grid refused for its rates leaves no results folder.
    let before = snapshot(dir.path());
    let err = fails_with(2, &["ablate", s(&mcap), "--rates", "150", "--quiet"]);
    assert!(err.contains("150 Hz: the rates are 25,50,100,200"), "{err}");
    assert_eq!(snapshot(dir.path()), before);
}

#[test]
fn errors_name_the_file_kind_and_bounds_in_one_wording_with_documented_exit_codes() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = converted_synthetic(dir.path(), "a.mcap", 2, 16, 8);
    let not_model = dir.path().join("notmodel.json");
    fs::write(&not_model, br#"{"a": 1}"#).unwrap();
    let csv = dir.path().join("table.mcap");
    fs::write(&csv, b"t,x\n1,2\n").unwrap();
    let weights = |w: &Path| {
        vec!["evaluate", s(&mcap), "--weights", s(w), "--split", "all"]
            .into_iter()
            .map(String::from)
            .collect::<Vec<_>>()
    };
    let err = fails_with(1, &weights(&not_model).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        err.contains("notmodel.json is not a kanodo model file (it has no \"format\": \"kanodo-model\")"),
        "{err}"
    );
    let err = fails_with(1, &as_strs(&weights(&mcap)));
    assert!(err.contains("a.mcap is not a kanodo model file (it is an MCAP file)"), "{err}");
    let err = fails_with(1, &["info", s(&csv)]);
    assert!(err.contains("table.mcap is not an MCAP file (it is text)"), "{err}");

    for (flag, min) in [("--max-epochs", 1), ("--patience", 1), ("--batch-size", 2), ("--window", 2)] {
        let err = fails_with(2, &["evaluate", s(&mcap), flag, "0"]);
        assert!(
            err.contains(&format!("for '{flag} <"))
                && err.contains(&format!("': must be at least {min} (see --help)")),
            "{err}"
        );
    }
    for bound in ["--start", "--end"] {
        let err = fails_with(2, &["convert", s(&mcap), "x.mcap", bound, "10"]);
        assert!(err.contains("\"10\": give a unit, e.g. 12.5s or 500ms"), "{err}");
    }
    let err = fails_with(2, &["evaluate", s(&mcap), "--history", "1"]);
    assert!(err.contains("give a unit"), "{err}");
    let err = fails_with(2, &["evaluate", s(&mcap), "--no-such-flag"]);
    assert!(err.contains("unexpected argument '--no-such-flag'"), "{err}");
    let err = fails_with(2, &["export", s(&mcap)]);
    assert!(err.contains("--tum <DIR>|--csv <DIR>"), "{err}");
    fails_with(1, &["summary", s(&dir.path().join("missing.mcap"))]);
}

/// Each flag `kanodo <command> --help` lists with a default, and the default.
fn listed_defaults(command: &str) -> Vec<(String, String)> {
    let help = kanodo_ok(&[command, "--help"]);
    let mut flag = None;
    let mut defaults = Vec::new();
    for line in help.lines().map(str::trim) {
        if let Some(rest) = line.strip_prefix("--").or_else(|| line.split_once(", --").map(|(_, r)| r)) {
            flag = rest.split_whitespace().next().map(|f| format!("--{f}"));
        } else if let Some(default) = line.strip_prefix("[default: ").and_then(|d| d.strip_suffix(']')) {
            defaults.extend(flag.take().map(|f| (f, default.to_string())));
        }
    }
    defaults
}

/// Every default a command's help lists is one it accepts: given
/// explicitly, each leads to the same error as none, about the missing
/// input, not a refusal of the flag (flags are checked before the input is
/// read, so a refusal would come first).
#[test]
fn every_default_that_help_lists_is_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let missing = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let (recording, mcap, other, model) =
        (missing("seq"), missing("in.mcap"), missing("in2.mcap"), missing("m.json"));
    let out = missing("out.mcap");
    let commands: Vec<(&str, Vec<&str>)> = vec![
        ("convert", vec![&recording, &out]),
        ("evaluate", vec![&mcap, "--model-out", &model]),
        ("train", vec![&mcap, "--model", "kan", "--model-out", &model]),
        ("ablate", vec![&mcap]),
        ("crosseval", vec!["--train", &mcap, "--test", &other]),
        ("prune", vec![&model, &mcap, "--model-out", &out]),
        ("report", vec![&mcap]),
        ("export", vec![&mcap, "--csv", &out]),
    ];
    let mut tried = 0;
    for (command, required) in &commands {
        let defaults = listed_defaults(command);
        for (flag, default) in defaults {
            let mut args = vec![*command];
            args.extend(required.iter().copied());
            args.extend([flag.as_str(), default.as_str(), "--quiet"]);
            let err = fails_with(1, &args);
            assert!(err.contains(dir.path().to_str().unwrap()), "{args:?} refused a listed default: {err}");
            tried += 1;
        }
    }
    assert!(tried > 40, "only {tried} defaults found: the help format changed?");
    // And a flag a command refuses is not listed.
    let help = kanodo_ok(&["ablate", "--help"]);
    for refused in ["--variance-head", "--sparsity", "--rate ", "--window ", "--augment"] {
        assert!(!help.contains(refused), "ablate --help lists {refused}");
    }
    // Only train lists --augment, which the commands that train on one
    // recording's split refuse.
    for command in ["evaluate", "crosseval"] {
        assert!(!kanodo_ok(&[command, "--help"]).contains("--augment"), "{command} --help lists --augment");
    }
    assert!(kanodo_ok(&["train", "--help"]).contains("--augment"));
}
