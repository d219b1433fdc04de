//! A real file size limit (RLIMIT_FSIZE, what `ulimit -f` sets) hit in the
//! middle of `convert` and of `evaluate`: a one-line error, a failure exit (not
//! a kill by SIGXFSZ), no temporary file left, the old file byte-identical.
//! A full disk (ENOSPC) is tested on a real small tmpfs, mounted in a user
//! and mount namespace (`unshare -rm`) where the system allows one.

mod common;

use common::arg as s;

use std::fs;
use std::os::unix::process::CommandExt as _;
use std::path::Path;
use std::process::{Command, Output};

/// Runs kanodo with files capped at `file_size_limit` bytes (RLIMIT_FSIZE).
fn kanodo_with_file_size_limit(args: &[&str], file_size_limit: Option<u64>) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_kanodo"));
    command.args(args);
    if let Some(bytes) = file_size_limit {
        // SAFETY: setrlimit is async-signal-safe and touches only the child.
        unsafe {
            command.pre_exec(move || {
                let limit = libc::rlimit { rlim_cur: bytes, rlim_max: bytes };
                if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) == 0 {
                    Ok(())
                } else {
                    Err(std::io::Error::last_os_error())
                }
            });
        }
    }
    command.output().expect("the kanodo binary runs")
}

fn ok(args: &[&str]) {
    let out = kanodo_with_file_size_limit(args, None);
    assert!(out.status.success(), "kanodo {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
}

/// Runs `args` with files capped at half of `target`'s size, so the rewrite
/// fails midway, and checks what is left.
fn fails_cleanly_at_half_size(args: &[&str], target: &Path) {
    let dir = target.parent().unwrap();
    let before = fs::read(target).unwrap();
    let limit = before.len() as u64 / 2;
    let out = kanodo_with_file_size_limit(args, Some(limit));
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(
        out.status.code(),
        Some(1),
        "kanodo {args:?} under a {limit}-byte limit: {:?}: {err}",
        out.status
    );
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(err.starts_with("kanodo: error: ") && err.contains("File too large"), "{err}");
    let name = target.file_name().unwrap().to_string_lossy();
    assert!(err.contains(&format!(".{name}.kanodo-")), "the error names the file: {err}");
    assert!(fs::read(target).unwrap() == before, "kanodo {args:?} changed {}", target.display());
    let left: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".partial") || n.ends_with(".kanodo-lock"))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn convert_and_evaluate_past_a_file_size_limit_leave_the_old_file_as_it_was() {
    let dir = tempfile::tempdir().unwrap();
    // Frames of a real size, so the limit falls inside the image chunks.
    let seq = common::synthetic_recording(dir.path(), 20, 752, 480);
    let mcap = dir.path().join("v.mcap");
    ok(&["convert", s(&seq), s(&mcap), "--quiet"]);
    fails_cleanly_at_half_size(&["convert", s(&seq), s(&mcap), "--quiet"], &mcap);

    ok(&["evaluate", s(&mcap), "--model", "mlp", "--max-epochs", "1", "--quiet"]);
    fails_cleanly_at_half_size(
        &["evaluate", s(&mcap), "--model", "kan", "--max-epochs", "1", "--quiet"],
        &mcap,
    );
    kanodo::log::validate(&mcap).unwrap();
}

/// Runs `script` in a new user and mount namespace, where it may mount a
/// tmpfs; `None` when this system does not allow that (a container without
/// user namespaces), so the full-disk test can say it did not run.
fn in_mount_namespace(script: &str) -> Option<Output> {
    let probe = Command::new("unshare").args(["-rm", "true"]).output().ok()?;
    if !probe.status.success() {
        return None;
    }
    Some(Command::new("unshare").args(["-rm", "sh", "-c", script]).output().expect("unshare runs"))
}

#[test]
fn a_full_disk_in_the_middle_of_convert_and_evaluate_leaves_the_old_file_as_it_was() {
    let dir = tempfile::tempdir().unwrap();
    let seq = common::synthetic_recording(dir.path(), 20, 752, 480);
    let mcap = dir.path().join("v.mcap");
    ok(&["convert", s(&seq), s(&mcap), "--quiet"]);
    ok(&["evaluate", s(&mcap), "--model", "mlp", "--max-epochs", "1", "--quiet"]);
    let size = fs::metadata(&mcap).unwrap().len();
    let disk = dir.path().join("disk");
    fs::create_dir(&disk).unwrap();
    let bin = env!("CARGO_BIN_EXE_kanodo");
    // Room for the old file and half of a new one.
    let script = format!(
        "set -e; mount -t tmpfs -o size={room} tmpfs {disk}; cp {mcap} {disk}/v.mcap
         for command in 'convert {seq} {disk}/v.mcap' 'evaluate {disk}/v.mcap --model kan --max-epochs 1'; do
           if {bin} $command --quiet 2> {disk}/err; then echo \"$command: succeeded\"; fi
           cat {disk}/err; cmp {mcap} {disk}/v.mcap && echo \"$command: unchanged\"
         done
         ls -a {disk}",
        room = size + size / 2,
        disk = s(&disk),
        mcap = s(&mcap),
        seq = s(&seq),
    );
    let Some(out) = in_mount_namespace(&script) else {
        return common::skipped("this system allows no mount namespace (unshare -rm) for a small tmpfs");
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{text}{err}");
    let errors: Vec<&str> = text.lines().filter(|l| l.starts_with("kanodo: error: ")).collect();
    assert_eq!(errors.len(), 2, "two one-line errors: {text}");
    assert!(
        errors.iter().all(|e| e.contains("No space left on device") && e.contains("v.mcap.kanodo-")),
        "{text}"
    );
    assert!(!text.contains("succeeded"), "{text}");
    assert_eq!(text.matches("unchanged").count(), 2, "{text}");
    let listing: Vec<&str> =
        text.lines().filter(|l| l.starts_with('.') || l.ends_with("mcap") || *l == "err").collect();
    assert_eq!(listing, [".", "..", "err", "v.mcap"], "no partial file, no lock file: {text}");
}
