//! Write-speed benchmark of `kanodo::log::LogWriter`, and a sample file for
//! `scripts/viewer_check.sh`.
//!
//! ```text
//! cargo run --release --example log_write_bench -- DIR
//! scripts/viewer_check.sh DIR/sample.mcap
//! ```
//! Prints IMU messages/s, image payload MB/s (752x480-sized incompressible
//! frames, as PNG frames are), and the speed of plainly writing the same bytes.

use anyhow::{Context, Result};
use kanodo::log::{annotate, Annotations, LogWriter};
use kanodo::recording::{GroundTruthSample, ImuSample, SensorConfig};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

const T0: i64 = 1_403_715_273_262_142_976;
const IMU_SAMPLES: i64 = 500_000;
const FRAMES_PER_CAMERA: i64 = 300;
/// About the size of one EuRoC 752x480 PNG.
const FRAME_BYTES: usize = 360_000;

/// Incompressible bytes (xorshift), behind a PNG signature.
fn frame_payload(seed: u64) -> Vec<u8> {
    let mut state = seed * 2 + 1;
    let mut bytes = b"\x89PNG\r\n\x1a\n".to_vec();
    while bytes.len() < FRAME_BYTES {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        bytes.extend_from_slice(&state.to_le_bytes());
    }
    bytes
}

fn imu(i: i64) -> ImuSample {
    let x = i as f64 * 1e-3;
    ImuSample { t_ns: T0 + i * 5_000_000, gyro: [x.sin(), x.cos(), 0.1], accel: [0.2, x.sin(), 9.81] }
}

fn ground_truth(i: i64) -> GroundTruthSample {
    let x = i as f64 * 1e-2;
    let half = x * 0.5;
    GroundTruthSample {
        t_ns: T0 + i * 5_000_000,
        position: [x.cos(), x.sin(), 1.0],
        orientation_wxyz: [half.cos(), 0.0, 0.0, half.sin()],
        velocity: Some([-x.sin(), x.cos(), 0.0]),
        gyro_bias: Some([1e-3, -2e-3, 3e-3]),
        accel_bias: Some([-0.02, 0.1, 0.05]),
    }
}

fn bench_imu(dir: &Path) -> Result<()> {
    let path = dir.join("imu.mcap");
    let start = Instant::now();
    let mut writer = LogWriter::create(&path)?;
    for i in 0..IMU_SAMPLES {
        writer.write_imu(&imu(i))?;
    }
    let stats = writer.finish()?;
    let seconds = start.elapsed().as_secs_f64();
    println!(
        "IMU: {IMU_SAMPLES} messages in {seconds:.3} s = {:.0} messages/s ({} bytes)",
        IMU_SAMPLES as f64 / seconds,
        stats.bytes
    );
    Ok(())
}

fn bench_images(dir: &Path) -> Result<()> {
    let payloads: Vec<Vec<u8>> = (0..24).map(frame_payload).collect();
    let total = (2 * FRAMES_PER_CAMERA) as f64 * FRAME_BYTES as f64 / 1e6;

    let plain = dir.join("plain.bin");
    let start = Instant::now();
    let mut file = std::io::BufWriter::new(std::fs::File::create(&plain)?);
    for i in 0..2 * FRAMES_PER_CAMERA {
        file.write_all(&payloads[i as usize % payloads.len()])?;
    }
    file.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    let plain_seconds = start.elapsed().as_secs_f64();

    let path = dir.join("images.mcap");
    let start = Instant::now();
    let mut writer = LogWriter::create(&path)?;
    for camera in ["cam0", "cam1"] {
        for i in 0..FRAMES_PER_CAMERA {
            writer.write_frame(camera, T0 + i * 50_000_000, &payloads[i as usize % payloads.len()], None)?;
        }
        writer.end_stream()?;
    }
    let stats = writer.finish()?;
    std::fs::File::open(&path)?.sync_all()?;
    let seconds = start.elapsed().as_secs_f64();
    println!(
        "images: {total:.0} MB in {seconds:.3} s = {:.0} MB/s through LogWriter ({} bytes); plain buffered write of the same bytes {:.0} MB/s",
        total / seconds,
        stats.bytes,
        total / plain_seconds
    );
    Ok(())
}

/// A small file with every channel kind, annotated like `evaluate` does.
fn sample_file(dir: &Path) -> Result<()> {
    let path = dir.join("sample.mcap");
    let mut writer = LogWriter::create(&path)?;
    writer.write_recording_info("sample", &BTreeMap::new())?;
    let t_bs = [0.0, -1.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.2, 0.0, 0.0, 1.0, 0.3, 0.0, 0.0, 0.0, 1.0];
    let configs: Vec<SensorConfig> = ["imu0", "cam0", "cam1"]
        .iter()
        .map(|name| SensorConfig {
            name: name.to_string(),
            yaml_text: format!("sensor: {name}\n"),
            fields: vec![],
            t_bs: Some(t_bs),
        })
        .collect();
    writer.write_sensor_configs(&configs, T0)?;
    for i in 0..400 {
        writer.write_imu(&imu(i))?;
    }
    writer.end_stream()?;
    for i in 0..400 {
        writer.write_ground_truth(&ground_truth(i))?;
    }
    writer.end_stream()?;
    for i in 0..20 {
        writer.write_vicon(&kanodo::recording::PoseSample {
            t_ns: T0 + i * 100_000_000,
            position: [0.0, 0.0, 1.0],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
        })?;
    }
    writer.end_stream()?;
    let png = frame_payload(1);
    for i in 0..4 {
        writer.write_frame("cam0", T0 + i * 500_000_000, &png, None)?;
    }
    writer.finish()?;

    let mut ann = Annotations::new();
    let model = "/kanodo/kan";
    ann.scalars(
        &format!("{model}/dp"),
        (0..40).map(|i| (T0 + i * 50_000_000, vec![0.01 * i as f64, 0.0, -0.01])).collect(),
    );
    let poses: Vec<_> =
        (0..40).map(|i| ground_truth(i * 10)).map(|g| (g.t_ns, g.position, [0.0, 0.0, 0.0, 1.0])).collect();
    ann.poses(&format!("{model}/pose"), "world", poses.clone());
    ann.transforms(&format!("{model}/tf"), "world", "kan_body", poses.clone());
    ann.path(&format!("{model}/trajectory"), "world", T0, poses.iter().map(|(_, p, q)| (*p, *q)).collect());
    ann.log_text("/kanodo/summary", T0, "kanodo", "kan: dRMSE 0.02 m");
    ann.attachment("kanodo/summary.json", "application/json", T0, b"{\"ok\": true}".to_vec());
    ann.metadata("kanodo/summary", BTreeMap::from([("kan.drmse_m".to_string(), "0.02".to_string())]));
    annotate(&path, &path, &[format!("{model}/")], &ann)?;
    println!("sample file with every channel kind: {}", path.display());
    Ok(())
}

fn main() -> Result<()> {
    let dir = std::env::args().nth(1).context("usage: log_write_bench DIR")?;
    let dir = Path::new(&dir);
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    bench_imu(dir)?;
    bench_images(dir)?;
    sample_file(dir)
}
