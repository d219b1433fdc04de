//! Shared test harness: official-layout zips built from extracted sequences,
//! deterministic synthetic EuRoC recordings with real PNG frames, and
//! running the kanodo binary.
//!
//! Each integration test and bench includes this with `mod common;` and uses
//! only part of it; the rest would warn as unused in that crate.
#![allow(dead_code)]

use kanodo::recording::{GroundTruthSample, ImuSample, PoseSample};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipWriter};

/// Runs the kanodo binary of this build with `args`.
pub fn kanodo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kanodo")).args(args).output().expect("the kanodo binary runs")
}

/// Runs kanodo, asserts it succeeded, and returns its stdout.
pub fn kanodo_ok(args: &[&str]) -> String {
    let out = kanodo(args);
    assert!(out.status.success(), "kanodo {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// What a finished kanodo wrote to stderr.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Runs kanodo, asserts it failed with one error line, and returns it.
pub fn kanodo_fails_in_one_line(args: &[&str]) -> String {
    let stderr = kanodo_fails(args);
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr}");
    stderr
}

/// `kanodo summary --json` of an evaluated file.
pub fn summary_json(mcap: &Path) -> serde_json::Value {
    serde_json::from_str(&kanodo_ok(&["summary", arg(mcap), "--json"])).expect("summary --json is JSON")
}

/// Asserts `actual` is within `tolerance` of `expected`, naming `what`.
pub fn assert_near(actual: f64, expected: f64, tolerance: f64, what: &str) {
    assert!((actual - expected).abs() <= tolerance, "{what}: {actual} vs {expected}");
}

/// A temporary path as a command-line argument.
pub fn arg(path: &Path) -> &str {
    path.to_str().expect("temp paths are UTF-8")
}

/// Runs kanodo, asserts it failed, and returns its stderr.
pub fn kanodo_fails(args: &[&str]) -> String {
    let out = kanodo(args);
    assert!(!out.status.success(), "kanodo {args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A [`synthetic_recording`] converted to `dir/<file_name>`.
pub fn converted_synthetic(
    dir: &Path,
    file_name: &str,
    frames_per_camera: usize,
    width: u32,
    height: u32,
) -> PathBuf {
    let seq = synthetic_recording(dir, frames_per_camera, width, height);
    let mcap = dir.join(file_name);
    kanodo_ok(&["convert", arg(&seq), arg(&mcap), "--quiet"]);
    mcap
}

/// A bundled real sequence converted to MCAP into `dir` (see
/// [`converted_sequence`]).
pub fn converted_fixture(dir: &Path, sequence: &str) -> PathBuf {
    let seq = kanodo::fixtures::materialize(sequence, dir).unwrap();
    converted_sequence(&seq, dir)
}

/// An extracted EuRoC sequence folder converted to `dir/<folder name>.mcap`,
/// with the folder's TUM ground truth where it has one (V1_01_easy's ground
/// truth is TUM only).
pub fn converted_sequence(seq: &Path, dir: &Path) -> PathBuf {
    let name = seq.file_name().expect("a sequence folder has a name").to_string_lossy();
    let mcap = dir.join(format!("{name}.mcap"));
    let tum = seq.join("groundtruth.tum");
    let mut args = vec!["convert", arg(seq), arg(&mcap), "--quiet"];
    if tum.exists() {
        args.extend(["--groundtruth", arg(&tum)]);
    }
    kanodo_ok(&args);
    mcap
}

/// Builds a zip in the official ASL layout from an extracted sequence folder:
/// its `mav0/` tree at the archive root, or inside a top folder named after
/// the sequence when `top_folder`. Entries go in sorted order with fixed
/// times, so the zip is deterministic. PNGs are stored, other files
/// deflated: PNG is already compressed, deflating it again only costs time.
/// Files are copied through a stream, never held whole.
pub fn official_zip(sequence_dir: &Path, zip_path: &Path, top_folder: bool) {
    let mav0 = sequence_dir.join("mav0");
    assert!(mav0.is_dir(), "{} has no mav0/", mav0.display());
    let prefix = if top_folder {
        let name = sequence_dir.file_name().expect("sequence folder has a name");
        format!("{}/", name.to_string_lossy())
    } else {
        String::new()
    };
    let file = File::create(zip_path).unwrap_or_else(|e| panic!("creating {}: {e}", zip_path.display()));
    let mut zip = ZipWriter::new(BufWriter::new(file));
    if top_folder {
        zip.add_directory(prefix.as_str(), SimpleFileOptions::default()).expect("zip directory entry");
    }
    add_tree(&mut zip, &mav0, &format!("{prefix}mav0/"));
    zip.finish().expect("finishing zip").flush().expect("flushing zip");
}

fn add_tree<W: Write + std::io::Seek>(zip: &mut ZipWriter<W>, dir: &Path, inner: &str) {
    zip.add_directory(inner, SimpleFileOptions::default()).expect("zip directory entry");
    let mut entries: Vec<_> = fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("listing {}: {e}", dir.display()))
        .map(|entry| entry.expect("directory entry").path())
        .collect();
    entries.sort();
    for path in entries {
        let name = path.file_name().expect("listed entry has a name").to_string_lossy().into_owned();
        if path.is_dir() {
            add_tree(zip, &path, &format!("{inner}{name}/"));
            continue;
        }
        let method =
            if name.ends_with(".png") { CompressionMethod::Stored } else { CompressionMethod::Deflated };
        let options = SimpleFileOptions::default().compression_method(method).large_file(true);
        zip.start_file(format!("{inner}{name}"), options).expect("zip file entry");
        let mut file = File::open(&path).unwrap_or_else(|e| panic!("opening {}: {e}", path.display()));
        std::io::copy(&mut file, zip).unwrap_or_else(|e| panic!("zipping {}: {e}", path.display()));
    }
}

/// First timestamp of every synthetic stream (the real V1_01_easy's first IMU stamp).
pub const SYNTHETIC_T0_NS: i64 = 1_403_715_273_262_142_976;
/// Name of the folder `synthetic_recording` creates.
pub const SYNTHETIC_SEQUENCE: &str = "SYNTH_01_generated";
const IMU_PERIOD_NS: i64 = 5_000_000;
const CAMERA_PERIOD_NS: i64 = 50_000_000;
const VICON_PERIOD_NS: i64 = 10_000_000;
/// Angular rate of the synthetic circle [rad/s].
const YAW_RATE: f64 = 0.5;
const RADIUS: f64 = 1.5;
const GRAVITY: f64 = 9.81;

/// Row counts of a synthetic recording with `frames_per_camera` frames: IMU
/// covers the camera span plus a second either side, ground truth and vicon
/// the span without its first and last half second.
pub struct SyntheticCounts {
    pub imu: usize,
    pub ground_truth: usize,
    pub vicon: usize,
}

pub fn synthetic_counts(frames_per_camera: usize) -> SyntheticCounts {
    let imu = frames_per_camera * 10 + 400;
    SyntheticCounts { imu, ground_truth: imu - 200, vicon: imu / 2 - 100 }
}

fn seconds(t_ns: i64) -> f64 {
    (t_ns - SYNTHETIC_T0_NS) as f64 * 1e-9
}

/// Body pose on a level circle with a gentle bob, yawing with the motion.
fn pose_at(t_ns: i64) -> ([f64; 3], [f64; 4]) {
    let t = seconds(t_ns);
    let yaw = YAW_RATE * t;
    let position = [RADIUS * yaw.cos(), RADIUS * yaw.sin(), 1.0 + 0.1 * (2.0 * yaw).sin()];
    (position, [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()])
}

/// IMU sample `index` (200 Hz from `SYNTHETIC_T0_NS`): the specific force and
/// rate of the circle in `pose_at`, in the body frame (IMU T_BS is identity).
pub fn synthetic_imu(index: usize) -> ImuSample {
    let t_ns = SYNTHETIC_T0_NS + index as i64 * IMU_PERIOD_NS;
    let yaw = YAW_RATE * seconds(t_ns);
    let w2 = YAW_RATE * YAW_RATE;
    let world = [-RADIUS * w2 * yaw.cos(), -RADIUS * w2 * yaw.sin(), -0.4 * w2 * (2.0 * yaw).sin() + GRAVITY];
    let accel =
        [yaw.cos() * world[0] + yaw.sin() * world[1], -yaw.sin() * world[0] + yaw.cos() * world[1], world[2]];
    ImuSample { t_ns, gyro: [0.0, 0.0, YAW_RATE], accel }
}

/// Rounds to the 6 decimals of the real ground-truth and vicon files, so the
/// synthetic CSVs are as long as real ones (parse time scales with digits).
fn six_decimals<const N: usize>(values: [f64; N]) -> [f64; N] {
    values.map(|v| format!("{v:.6}").parse().expect("formatted f64 parses back"))
}

/// Ground-truth state `index` (200 Hz, from 1 s after `SYNTHETIC_T0_NS`).
pub fn synthetic_ground_truth(index: usize) -> GroundTruthSample {
    let t_ns = SYNTHETIC_T0_NS + (index as i64 + 200) * IMU_PERIOD_NS;
    let (position, orientation_wxyz) = pose_at(t_ns);
    let yaw = YAW_RATE * seconds(t_ns);
    let velocity =
        [-RADIUS * YAW_RATE * yaw.sin(), RADIUS * YAW_RATE * yaw.cos(), 0.2 * YAW_RATE * (2.0 * yaw).cos()];
    GroundTruthSample {
        t_ns,
        position: six_decimals(position),
        orientation_wxyz: six_decimals(orientation_wxyz),
        velocity: Some(six_decimals(velocity)),
        gyro_bias: Some([-0.002153, 0.020744, 0.075806]),
        accel_bias: Some([-0.013337, 0.103464, 0.093086]),
    }
}

/// Vicon pose `index` (100 Hz, from 1 s after `SYNTHETIC_T0_NS`).
pub fn synthetic_vicon(index: usize) -> PoseSample {
    let t_ns = SYNTHETIC_T0_NS + 1_000_000_000 + index as i64 * VICON_PERIOD_NS;
    let (position, orientation_wxyz) = pose_at(t_ns);
    PoseSample { t_ns, position: six_decimals(position), orientation_wxyz: six_decimals(orientation_wxyz) }
}

/// Timestamp of frame `index` (20 Hz, from 1 s after `SYNTHETIC_T0_NS`);
/// cam0 and cam1 are triggered together as on the real rig.
pub fn synthetic_frame_t_ns(index: usize) -> i64 {
    SYNTHETIC_T0_NS + 1_000_000_000 + index as i64 * CAMERA_PERIOD_NS
}

/// Writes a deterministic EuRoC-layout recording into `dir/SYNTH_01_generated`
/// and returns that folder: imu0, state_groundtruth_estimate0, vicon0 (CSV
/// with headers), cam0 and cam1 (`frames_per_camera` 8-bit grey PNGs of
/// `width` x `height` listed in data.csv), a sensor.yaml with T_BS in each
/// folder, and body.yaml. Frames are generated in parallel and written as
/// they are made, so a full-size benchmark recording (2 x 2,912 frames of
/// 752x480, about 200 KB each) never sits in memory.
pub fn synthetic_recording(dir: &Path, frames_per_camera: usize, width: u32, height: u32) -> PathBuf {
    let root = dir.join(SYNTHETIC_SEQUENCE);
    let mav0 = root.join("mav0");
    let counts = synthetic_counts(frames_per_camera);

    write_csv(
        &mav0.join("imu0"),
        "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]",
        (0..counts.imu).map(|i| {
            let s = synthetic_imu(i);
            format!("{},{}", s.t_ns, join(s.gyro.iter().chain(&s.accel)))
        }),
    );
    write_csv(
        &mav0.join("state_groundtruth_estimate0"),
        "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]",
        (0..counts.ground_truth).map(|i| {
            let s = synthetic_ground_truth(i);
            let estimates = [s.velocity, s.gyro_bias, s.accel_bias].map(|v| v.expect("synthetic ground truth has every estimate"));
            let values = s.position.iter().chain(&s.orientation_wxyz).chain(estimates.iter().flatten());
            format!("{},{}", s.t_ns, join(values))
        }),
    );
    write_csv(
        &mav0.join("vicon0"),
        "#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []",
        (0..counts.vicon).map(|i| {
            let s = synthetic_vicon(i);
            format!("{},{}", s.t_ns, join(s.position.iter().chain(&s.orientation_wxyz)))
        }),
    );
    for (camera_index, camera) in ["cam0", "cam1"].into_iter().enumerate() {
        let camera_dir = mav0.join(camera);
        write_csv(
            &camera_dir,
            "#timestamp [ns],filename",
            (0..frames_per_camera).map(|i| format!("{t},{t}.png", t = synthetic_frame_t_ns(i))),
        );
        let data_dir = camera_dir.join("data");
        fs::create_dir_all(&data_dir).expect("creating camera data folder");
        (0..frames_per_camera).into_par_iter().for_each(|i| {
            let png = synthetic_png(camera_index, i, width, height);
            let path = data_dir.join(format!("{}.png", synthetic_frame_t_ns(i)));
            fs::write(&path, png).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
        });
    }
    write_sensor_yamls(&mav0, width, height);
    root
}

fn join<'a>(values: impl Iterator<Item = &'a f64>) -> String {
    // `{}` prints the shortest text that parses back to the same f64.
    values.map(|v| v.to_string()).collect::<Vec<_>>().join(",")
}

fn write_csv(folder: &Path, header: &str, rows: impl Iterator<Item = String>) {
    fs::create_dir_all(folder).unwrap_or_else(|e| panic!("creating {}: {e}", folder.display()));
    let path = folder.join("data.csv");
    let mut out =
        BufWriter::new(File::create(&path).unwrap_or_else(|e| panic!("creating {}: {e}", path.display())));
    writeln!(out, "{header}").expect("writing csv header");
    for row in rows {
        writeln!(out, "{row}").expect("writing csv row");
    }
    out.flush().expect("flushing csv");
}

/// One frame: a smooth diagonal gradient whose brightness drifts with the
/// frame index, plus uniform noise of +-5 grey levels seeded by camera and
/// index. The noise sets the size: about 200 KB at 752x480 (fast PNG
/// compression), like a real EuRoC frame.
pub fn synthetic_png(camera_index: usize, frame_index: usize, width: u32, height: u32) -> Vec<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(((camera_index as u64) << 32) | frame_index as u64);
    let mut pixels = Vec::with_capacity((width * height) as usize);
    let drift = 20.0 * (frame_index as f64 * 0.1).sin();
    for y in 0..height {
        for x in 0..width {
            let gradient = 40.0 + drift + 160.0 * (x + y) as f64 / (width + height) as f64;
            let noisy = gradient + rng.gen_range(-5.0..=5.0);
            pixels.push(noisy.clamp(0.0, 255.0) as u8);
        }
    }
    let mut png = Vec::new();
    let mut encoder = png::Encoder::new(&mut png, width, height);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    let mut writer = encoder.write_header().expect("png header into a Vec");
    writer.write_image_data(&pixels).expect("png data into a Vec");
    writer.finish().expect("png end into a Vec");
    png
}

/// EuRoC's camera-model lines, the principal point at the image centre.
fn pinhole(width: u32, height: u32) -> String {
    format!(
        "camera_model: pinhole\nintrinsics: [458.654, 457.296, {}, {}] #fu, fv, cu, cv\ndistortion_model: radial-tangential\ndistortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n",
        f64::from(width) / 2.0,
        f64::from(height) / 2.0
    )
}

fn write_sensor_yamls(mav0: &Path, width: u32, height: u32) {
    let t_bs = |translation: [f64; 3]| {
        format!(
            "T_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, {},\n         0.0, 1.0, 0.0, {},\n         0.0, 0.0, 1.0, {},\n         0.0, 0.0, 0.0, 1.0]\n",
            translation[0], translation[1], translation[2]
        )
    };
    let files = [
        (
            "imu0",
            format!(
                "sensor_type: imu\ncomment: synthetic IMU\n{}rate_hz: 200\ngyroscope_noise_density: 1.6968e-04\naccelerometer_noise_density: 2.0000e-3\ngyroscope_random_walk: 1.9393e-05\naccelerometer_random_walk: 3.0000e-3\n",
                t_bs([0.0; 3])
            ),
        ),
        (
            "state_groundtruth_estimate0",
            format!("sensor_type: visual-inertial\ncomment: synthetic ground truth\n{}", t_bs([0.0; 3])),
        ),
        ("vicon0", format!("sensor_type: visual-inertial\ncomment: synthetic vicon\n{}", t_bs([0.07, 0.0, -0.02]))),
        (
            "cam0",
            format!("sensor_type: camera\ncomment: synthetic cam0\n{}rate_hz: 20\nresolution: [{width}, {height}]\n{}", t_bs([-0.02, -0.06, 0.01]), pinhole(width, height)),
        ),
        (
            "cam1",
            format!("sensor_type: camera\ncomment: synthetic cam1\n{}rate_hz: 20\nresolution: [{width}, {height}]\n{}", t_bs([-0.02, 0.05, 0.01]), pinhole(width, height)),
        ),
    ];
    for (folder, text) in files {
        let path = mav0.join(folder).join("sensor.yaml");
        fs::write(&path, text).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
    }
    fs::write(mav0.join("body.yaml"), "comment: synthetic MAV body\n").expect("writing body.yaml");
}

/// The full-size benchmark recording as an official zip in `work`
/// (`synthetic_<frames>.zip`, 2 x 2,912 frames is about 1.2 GB), generated
/// on first use and kept for later runs.
pub fn synthetic_zip(work: &Path, frames_per_camera: usize) -> PathBuf {
    let zip = work.join(format!("synthetic_{frames_per_camera}.zip"));
    if !zip.is_file() {
        println!("generating {frames_per_camera} frames per camera into {} (once)...", zip.display());
        let seq_dir = work.join(format!("synthetic_{frames_per_camera}"));
        let seq = synthetic_recording(&seq_dir, frames_per_camera, 752, 480);
        official_zip(&seq, &zip, false);
        fs::remove_dir_all(&seq_dir).expect("remove generated folder");
    }
    zip
}

/// The published schemas' validator, the same file the unit tests use.
#[path = "../../src/schema_check.rs"]
pub mod schema_check;

/// The figures the check of the study against the real data found on
/// V1_01_easy's test split (paper alignment, W = 10), as kanodo's
/// specification of the study's protocol states them, not as kanodo
/// computes them (docs/STUDY.md discusses them). Each is (value, half a unit
/// of its last digit), the precision it was stated to.
pub mod protocol_anchors {
    /// Zero motion's dRMSE and dMAE [m].
    pub const ZERO_DRMSE_M: (f64, f64) = (0.0215, 5e-5);
    pub const ZERO_DMAE_M: (f64, f64) = (0.0179, 5e-5);
    /// Zero motion's final drift under the study's overlapping sum [m].
    pub const ZERO_OVERLAPPING_FINAL_M: (f64, f64) = (1.38, 5e-3);
    /// Perfect predictions' final and P90 drift under the overlapping sum [m].
    pub const PERFECT_OVERLAPPING_FINAL_M: (f64, f64) = (11.1, 5e-2);
    pub const PERFECT_OVERLAPPING_P90_M: (f64, f64) = (19.5, 5e-2);
}

/// `actual` is `anchor`'s value to its stated precision.
pub fn assert_anchor(actual: f64, anchor: (f64, f64), what: &str) {
    // The tolerance is inclusive of the rounding edge (1.375 states as 1.38).
    assert_near(actual, anchor.0, anchor.1 * (1.0 + 1e-9), what);
}

/// Says in one line that a test cannot run here because `missing`, and
/// lets it pass; under CI=true (which .ci/run sets) it fails instead, so CI
/// never passes a test it did not run.
pub fn skipped(missing: &str) {
    assert!(std::env::var("CI").as_deref() != Ok("true"), "CI=true, but this test cannot run: {missing}");
    eprintln!("SKIPPED: {missing}");
}

/// The venv with `rosbags` (and numpy, Pillow) that scripts/test.sh makes,
/// from `ROSBAGS_VENV`; `None` when unset (see [`skipped`]).
pub fn rosbags_venv() -> Option<PathBuf> {
    let venv = std::env::var_os("ROSBAGS_VENV").map(PathBuf::from);
    if venv.is_none() {
        skipped("ROSBAGS_VENV is not set to a venv with rosbags (scripts/test.sh makes one)");
    }
    venv
}

/// The bundled V1_02_medium in `dir` with every stream a EuRoC bag can
/// have: its own IMU and ground truth, `vicon0` (the ground-truth poses,
/// verbatim), `leica0` (every other ground-truth position) and `cam0`/`cam1`
/// (small synthetic frames at 20 Hz over the whole recording).
pub fn asl_with_every_stream(dir: &Path) -> PathBuf {
    let seq = kanodo::fixtures::materialize("V1_02_medium", dir).unwrap();
    let mav0 = seq.join("mav0");
    let ground_truth = fs::read_to_string(mav0.join("state_groundtruth_estimate0/data.csv")).unwrap();
    let rows: Vec<Vec<&str>> = ground_truth
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
        .map(|l| l.split(',').collect())
        .collect();
    let vicon = rows.iter().map(|r| r[..8].join(","));
    write_csv(
        &mav0.join("vicon0"),
        "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []",
        vicon,
    );
    let leica = rows.iter().step_by(2).map(|r| r[..4].join(","));
    write_csv(&mav0.join("leica0"), "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m]", leica);
    let imu = fs::read_to_string(mav0.join("imu0/data.csv")).unwrap();
    let stamps: Vec<i64> = imu
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
        .map(|l| l.split(',').next().unwrap().trim().parse().unwrap())
        .step_by(10)
        .collect();
    for (camera_index, camera) in ["cam0", "cam1"].iter().enumerate() {
        let folder = mav0.join(camera);
        fs::create_dir_all(folder.join("data")).unwrap();
        for (frame_index, t_ns) in stamps.iter().enumerate() {
            fs::write(
                folder.join("data").join(format!("{t_ns}.png")),
                synthetic_png(camera_index, frame_index, 16, 8),
            )
            .unwrap();
        }
        write_csv(&folder, "#timestamp [ns],filename", stamps.iter().map(|t| format!("{t},{t}.png")));
    }
    seq
}

/// Runs scripts/asl_to_bag.py (rosbags' ROS 1 writer) on `asl` with `args`.
pub fn asl_to_bag(venv: &Path, asl: &Path, bag: &Path, args: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/asl_to_bag.py");
    let out = Command::new(venv.join("bin/python"))
        .arg(script)
        .arg(asl)
        .arg(bag)
        .args(args)
        .output()
        .expect("the venv's python runs");
    assert!(out.status.success(), "asl_to_bag.py: {}", String::from_utf8_lossy(&out.stderr));
}
