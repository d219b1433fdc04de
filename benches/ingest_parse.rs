//! Ingest speed: parsing the real V1_01_easy IMU (29,120 rows) and TUM ground
//! truth (28,712 poses) must take well under 0.2 s in release, from a folder
//! and from an official-layout zip. With `--full`, also streams every frame
//! of a full-size synthetic recording (2 x 2,912 PNGs of 752x480) through
//! `Source::read_frame` and compares that with reading the zip file once.
//!
//! `cargo bench --bench ingest_parse [-- --full]`; exits 1 if a goal is missed.

#[path = "../tests/common/mod.rs"]
mod common;

use kanodo::ingest::{open, IngestOptions};
use std::io::Read;
use std::path::Path;
use std::time::{Duration, Instant};

const PARSE_GOAL: Duration = Duration::from_millis(200);
const RUNS: usize = 15;

/// Median and fastest of `RUNS` timed opens.
fn time_open(path: &Path, opts: &IngestOptions) -> (Duration, Duration, usize, usize) {
    let mut times = Vec::with_capacity(RUNS);
    let mut counts = (0, 0);
    for _ in 0..RUNS {
        let start = Instant::now();
        let (recording, _) = open(path, opts).expect("bench input opens");
        times.push(start.elapsed());
        counts = (recording.imu.len(), recording.ground_truth.len());
    }
    times.sort();
    (times[RUNS / 2], times[0], counts.0, counts.1)
}

fn main() {
    let full = std::env::args().any(|a| a == "--full");
    let tmp = tempfile::tempdir().expect("temp dir");
    let mut goals_met = true;

    for sequence in ["V1_01_easy", "V1_02_medium"] {
        let dir = kanodo::fixtures::materialize(sequence, tmp.path()).expect("bundled sequence");
        let tum = dir.join("groundtruth.tum");
        let opts = IngestOptions {
            ground_truth: tum.is_file().then_some(tum),
            skip_bad_rows: false,
            calibration: None,
        };
        let zip = tmp.path().join(format!("{sequence}.zip"));
        common::official_zip(&dir, &zip, false);
        for (kind, path) in [("folder", dir.as_path()), ("zip", zip.as_path())] {
            let (median, fastest, imu, gt) = time_open(path, &opts);
            let met = median < PARSE_GOAL;
            goals_met &= met;
            println!(
                "ingest {sequence} ({kind}): {imu} IMU + {gt} ground truth in {:.1} ms median, {:.1} ms fastest of {RUNS} (goal < {} ms: {})",
                median.as_secs_f64() * 1e3,
                fastest.as_secs_f64() * 1e3,
                PARSE_GOAL.as_millis(),
                if met { "met" } else { "MISSED" }
            );
        }
    }

    if full {
        stream_full_size_frames(tmp.path());
    }
    if !goals_met {
        std::process::exit(1);
    }
}

/// Frame streaming through the zip `Source` against one plain read of the zip.
fn stream_full_size_frames(tmp: &Path) {
    let start = Instant::now();
    let dir = common::synthetic_recording(tmp, 2912, 752, 480);
    let zip = tmp.join("full.zip");
    common::official_zip(&dir, &zip, true);
    std::fs::remove_dir_all(&dir).expect("removing the extracted copy");
    let zip_bytes = std::fs::metadata(&zip).expect("zip written").len();
    println!(
        "generated full-size zip: {:.0} MB in {:.1} s",
        zip_bytes as f64 / 1e6,
        start.elapsed().as_secs_f64()
    );

    let start = Instant::now();
    let mut file = std::fs::File::open(&zip).expect("zip opens");
    let mut buffer = vec![0u8; 1 << 20];
    while file.read(&mut buffer).expect("zip reads") > 0 {}
    let plain = start.elapsed();

    let start = Instant::now();
    let (recording, mut source) = open(&zip, &IngestOptions::default()).expect("full zip opens");
    let mut frame_bytes = 0usize;
    for camera in &recording.cameras {
        for frame in &camera.frames {
            frame_bytes += source.read_frame(&camera.name, frame).expect("frame reads").png.len();
        }
    }
    let streamed = start.elapsed();
    println!(
        "read zip once: {:.2} s ({:.0} MB/s); open + stream {} frames ({:.0} MB): {:.2} s ({:.0} MB/s); ratio {:.2}",
        plain.as_secs_f64(),
        zip_bytes as f64 / 1e6 / plain.as_secs_f64(),
        recording.cameras.iter().map(|c| c.frames.len()).sum::<usize>(),
        frame_bytes as f64 / 1e6,
        streamed.as_secs_f64(),
        zip_bytes as f64 / 1e6 / streamed.as_secs_f64(),
        plain.as_secs_f64() / streamed.as_secs_f64()
    );
}
