//! `cargo bench --bench convert`: conversion speed and memory against their
//! references, each measured in the same run.
//!
//! 1. The real V1_01_easy IMU + ground truth (no images): seconds, goal well
//!    under one second.
//! 2. A full-size synthetic recording (2 x 2,912 PNG frames of 752x480, about
//!    1.2 GB zipped, generated once into target/bench-data): conversion time
//!    against the copy floor, `cp zip new && sync new`, in the same run, runs
//!    interleaved (goal: convert within 1.5x of it; convert also syncs its
//!    output before the rename), beside `cat zip > /dev/null`; and the
//!    converter's peak resident memory (goal: under 200 MB).
//!
//! 3. The same recording as a ROS 1 bag written by rosbags
//!    (scripts/asl_to_bag.py; raw mono8 frames, about 2.1 GB), when
//!    ROSBAGS_VENV names a venv with rosbags: the same comparison with
//!    `cp bag new && sync new` (goal 1.5x) and peak memory (goal 200 MB).
//!
//! Set KANODO_BENCH_FRAMES to use fewer frames per camera for a quick look,
//! KANODO_BENCH_RUNS for the number of interleaved runs (default 3).

#[path = "../tests/common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn kanodo_binary() -> PathBuf {
    // Benches build in release; the binary sits beside the bench's deps folder.
    let exe = std::env::current_exe().expect("bench executable path");
    let dir = exe.parent().and_then(Path::parent).expect("target/release");
    let bin = dir.join("kanodo");
    assert!(bin.is_file(), "build the binary first: cargo build --release ({})", bin.display());
    bin
}

/// Runs a command, returning (seconds, peak RSS in MB of that child alone:
/// wait4's usage, so no earlier child, such as the bag's Python writer,
/// counts).
// wait4 below reaps the child, which clippy cannot see.
#[allow(clippy::zombie_processes)]
fn timed(cmd: &mut Command) -> (f64, f64) {
    let started = Instant::now();
    let child = cmd.spawn().expect("command starts");
    let mut status = 0;
    // SAFETY: wait4 writes only the status and the zeroed rusage we pass, for
    // this one child, which nothing else waits for.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let pid = unsafe { libc::wait4(child.id() as libc::pid_t, &mut status, 0, &mut usage) };
    let seconds = started.elapsed().as_secs_f64();
    let succeeded = pid > 0 && libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0;
    assert!(succeeded, "{cmd:?} failed");
    (seconds, usage.ru_maxrss as f64 / 1024.0)
}

fn sorted(values: &[f64]) -> Vec<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v
}

/// Median and range of repeated measurements.
fn spread(values: &[f64]) -> String {
    let v = sorted(values);
    format!("median {:.2} (range {:.2}-{:.2}, {} runs)", v[v.len() / 2], v[0], v[v.len() - 1], v.len())
}

fn main() {
    let bin = kanodo_binary();
    let work = Path::new(env!("CARGO_MANIFEST_DIR")).join("target").join("bench-data");
    std::fs::create_dir_all(&work).expect("bench folder");

    // 1. Real IMU + ground truth.
    let real = kanodo::fixtures::materialize("V1_01_easy", &work).expect("bundled V1_01_easy");
    let out = work.join("V1_01_easy.mcap");
    let tum = real.join("groundtruth.tum");
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let (s, _) = timed(
            Command::new(&bin)
                .args(["convert", "--quiet"])
                .arg(&real)
                .arg(&out)
                .arg("--groundtruth")
                .arg(&tum)
                .stdout(std::process::Stdio::null()),
        );
        best = best.min(s);
    }
    println!("real V1_01_easy IMU+GT convert: {best:.3} s (best of 5, whole process; goal < 1 s)");

    // 2. Full-size synthetic recording with images.
    let frames: usize =
        std::env::var("KANODO_BENCH_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(2912);
    let zip = work.join(format!("synthetic_{frames}.zip"));
    if !zip.is_file() {
        println!("generating {} frames per camera into {} (once)...", frames, zip.display());
        let seq_dir = work.join(format!("synthetic_{frames}"));
        let seq = common::synthetic_recording(&seq_dir, frames, 752, 480);
        common::official_zip(&seq, &zip, false);
        std::fs::remove_dir_all(&seq_dir).expect("remove generated folder");
    }
    let runs: usize =
        std::env::var("KANODO_BENCH_RUNS").ok().and_then(|v| v.parse().ok()).unwrap_or(3).max(1);
    println!("synthetic zip: {frames} frames per camera");
    against_copy(&bin, &zip, &work, runs);

    // 3. The same recording as a ROS 1 bag, written by rosbags.
    let Some(venv) = std::env::var_os("ROSBAGS_VENV") else {
        println!("bag: skipped (set ROSBAGS_VENV to a venv with rosbags, as scripts/test.sh makes)");
        return;
    };
    let bag = work.join(format!("synthetic_{frames}.bag"));
    if !bag.is_file() {
        println!("writing {} with rosbags (once)...", bag.display());
        let seq_dir = work.join(format!("synthetic_{frames}"));
        let seq = common::synthetic_recording(&seq_dir, frames, 752, 480);
        common::asl_to_bag(Path::new(&venv), &seq, &bag, &[]);
        std::fs::remove_dir_all(&seq_dir).expect("remove generated folder");
    }
    println!("synthetic bag: {frames} frames per camera");
    against_copy(&bin, &bag, &work, runs);
}

/// Converts `input` `runs` times, each beside `cat input` and the copy
/// floor `cp input new && sync new`, and prints the times, the ratio and
/// the converter's peak memory.
fn against_copy(bin: &Path, input: &Path, work: &Path, runs: usize) {
    let input_bytes = std::fs::metadata(input).expect("bench input").len() as f64;
    let copy = work.join("synthetic_copy");
    let out = work.join("synthetic.mcap");
    let (mut cat, mut floor, mut conv, mut ratios) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut rss_mb: f64 = 0.0;
    for _ in 0..runs {
        let (cat_s, _) =
            timed(Command::new("sh").arg("-c").arg(format!("cat '{}' > /dev/null", input.display())));
        // The floor of any converter that writes the bytes out once and makes
        // them durable: the same size copied into a new file and synced.
        let (copy_s, _) = timed(Command::new("sh").arg("-c").arg(format!(
            "cp '{}' '{}' && sync '{}'",
            input.display(),
            copy.display(),
            copy.display()
        )));
        std::fs::remove_file(&copy).expect("remove the copy");
        let (conv_s, rss) = timed(
            Command::new(bin)
                .args(["convert", "--quiet"])
                .arg(input)
                .arg(&out)
                .stdout(std::process::Stdio::null()),
        );
        std::fs::remove_file(&out).expect("remove the output");
        rss_mb = rss_mb.max(rss);
        cat.push(cat_s);
        floor.push(copy_s);
        conv.push(conv_s);
        ratios.push(conv_s / copy_s);
    }
    let mb = input_bytes / 1e6;
    println!("input: {} ({mb:.0} MB)", input.display());
    println!("cat input > /dev/null:    {} s", spread(&cat));
    println!("cp input new && sync new: {} s", spread(&floor));
    println!("kanodo convert:           {} s", spread(&conv));
    println!("convert / (cp + sync), same run: {} (goal <= 1.5)", spread(&ratios));
    println!("convert throughput: {:.0} MB/s (median run)", mb / sorted(&conv)[runs / 2]);
    println!("peak memory of convert: {rss_mb:.0} MB (goal < 200 MB)");
}
