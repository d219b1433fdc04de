//! No test passes without having run where CI runs it: a test that cannot
//! run here (a missing tool or data set) says so through
//! `common::skipped`, which fails under CI=true, and nowhere else.

use std::fs;
use std::path::Path;

/// Skips that are a user's explicit choice, not a missing tool: the file
/// and the text that marks them.
const CHOSEN_SKIPS: [(&str, &str); 1] = [("slurm.rs", "KANODO_SKIP_SLURM is set (CI never skips this test)")];

#[test]
fn every_skip_goes_through_the_one_that_fails_under_ci() {
    let tests = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests");
    let mut silent = Vec::new();
    for entry in fs::read_dir(&tests).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "rs") || path.file_name().is_some_and(|n| n == "skips.rs") {
            continue;
        }
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        for (number, line) in fs::read_to_string(&path).unwrap().lines().enumerate() {
            let printed = line.contains("eprintln!(") || line.contains("println!(");
            let chosen = CHOSEN_SKIPS.iter().any(|(file, text)| name == *file && line.contains(text));
            if printed && line.to_lowercase().contains("skip") && !chosen {
                silent.push(format!("tests/{name}:{}: {}", number + 1, line.trim()));
            }
        }
    }
    assert!(
        silent.is_empty(),
        "skips outside common::skipped, which CI would not catch:\n{}",
        silent.join("\n")
    );
}
