//! `cargo bench --bench evaluate_memory`: `evaluate` on the full-size
//! synthetic recording (both cameras, 2 x 2,912 frames of 752x480, about
//! 1.2 GB; shared with the convert bench in target/bench-data) stays small in
//! memory. Prints the peak resident set of the evaluate process against the
//! 300 MB goal, beside convert's on the same file, and checks from the file's
//! chunk indexes that image chunks are never decompressed: they are stored
//! uncompressed, and no chunk mixes images with the IMU or ground truth that
//! evaluate reads, so reading those never touches an image chunk.
//!
//! KANODO_BENCH_FRAMES sets fewer frames per camera for a quick look.

#[path = "../tests/common/mod.rs"]
mod common;

use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use std::fs::File;
use std::io::{Read, Seek};
use std::os::unix::process::ExitStatusExt as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

const GOAL_MB: f64 = 300.0;

fn kanodo_binary() -> PathBuf {
    // Benches build in release; the binary sits beside the bench's deps folder.
    let exe = std::env::current_exe().expect("bench executable path");
    let bin = exe.parent().and_then(Path::parent).expect("target/release").join("kanodo");
    assert!(bin.is_file(), "build the binary first: cargo build --release ({})", bin.display());
    bin
}

/// Runs kanodo with `args`; returns its seconds and its own peak RSS in MB
/// (wait4's rusage of that child alone).
// wait4 reaps the child; Child::wait would only fail after it.
#[allow(clippy::zombie_processes)]
fn run(bin: &Path, args: &[&str]) -> (f64, f64) {
    let started = Instant::now();
    let child =
        Command::new(bin).args(args).stdout(std::process::Stdio::null()).spawn().expect("kanodo starts");
    let mut status = 0;
    // SAFETY: wait4 writes the exit status and the usage into the two
    // locals we pass, for the child we just spawned.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let waited = unsafe { libc::wait4(child.id() as libc::pid_t, &mut status, 0, &mut usage) };
    assert_eq!(waited, child.id() as libc::pid_t, "wait4 on kanodo {args:?}");
    let status = std::process::ExitStatus::from_raw(status);
    assert!(status.success(), "kanodo {args:?}: {status}");
    (started.elapsed().as_secs_f64(), usage.ru_maxrss as f64 / 1024.0)
}

/// The file's summary, read the way kanodo reads it (positioned reads, no mapping).
fn summary(path: &Path) -> mcap::Summary {
    let mut file = File::open(path).expect("open mcap");
    let size = file.metadata().expect("size").len();
    let mut reader = SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
    while let Some(event) = reader.next_event() {
        match event.expect("a valid summary") {
            SummaryReadEvent::ReadRequest(need) => {
                let read = file.read(reader.insert(need)).expect("read");
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let position = file.seek(to).expect("seek");
                reader.notify_seeked(position);
            }
        }
    }
    reader.finish().expect("an MCAP summary")
}

/// (image chunks, other chunks); panics if an image chunk is compressed or
/// shares a chunk with another stream.
fn check_image_chunks(path: &Path) -> (usize, usize) {
    let summary = summary(path);
    let is_image = |id: &u16| summary.channels[id].topic.ends_with("/image_raw");
    let (mut images, mut others) = (0, 0);
    for chunk in &summary.chunk_indexes {
        let channels: Vec<&u16> = chunk.message_index_offsets.keys().collect();
        if channels.iter().any(|id| is_image(id)) {
            assert!(
                channels.iter().all(|id| is_image(id)),
                "a chunk at {} mixes images with other streams",
                chunk.chunk_start_offset
            );
            assert_eq!(
                chunk.compression, "",
                "the image chunk at {} is compressed",
                chunk.chunk_start_offset
            );
            images += 1;
        } else {
            others += 1;
        }
    }
    assert!(images > 0, "{} holds no image chunks", path.display());
    (images, others)
}

fn main() {
    let bin = kanodo_binary();
    let work = Path::new(env!("CARGO_MANIFEST_DIR")).join("target").join("bench-data");
    std::fs::create_dir_all(&work).expect("bench folder");
    let frames: usize =
        std::env::var("KANODO_BENCH_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(2912);
    let zip = common::synthetic_zip(&work, frames);
    let mcap = work.join(format!("evaluate_memory_{frames}.mcap"));
    let (mcap_s, zip_s) = (mcap.to_str().expect("UTF-8 path"), zip.to_str().expect("UTF-8 path"));

    let (convert_s, convert_mb) = run(&bin, &["convert", "--quiet", zip_s, mcap_s]);
    let bytes = std::fs::metadata(&mcap).expect("converted file").len();
    let (images, others) = check_image_chunks(&mcap);
    println!("recording: {frames} frames per camera, {:.0} MB converted ({images} stored image chunks, {others} others)", bytes as f64 / 1e6);
    println!("convert:  {convert_s:.1} s, peak RSS {convert_mb:.0} MB");

    for model in ["mlp", "kan"] {
        let args = ["evaluate", "--quiet", mcap_s, "--model", model, "--max-epochs", "1"];
        let (seconds, peak_mb) = run(&bin, &args);
        println!(
            "evaluate --model {model} --max-epochs 1: {seconds:.1} s, peak RSS {peak_mb:.0} MB = {:.2} of the {GOAL_MB:.0} MB goal",
            peak_mb / GOAL_MB
        );
    }
    let (images_after, _) = check_image_chunks(&mcap);
    assert_eq!(images_after, images, "evaluate kept the image chunks as they were");
    std::fs::remove_file(&mcap).expect("remove the bench's mcap");
}
