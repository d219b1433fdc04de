//! The eval stage on the real bundled EuRoC sequences, with the study's
//! paper-compatible alignment (each IMU sample takes the nearest ground-truth
//! row, unbounded) and split (last 20% of samples, W = 10, stride 1). The
//! anchors are PROTOCOL.md's "What checking against the real data showed".
//!
//! The files are parsed minimally here so this test pins the eval stage alone.

use kanodo::eval::{dead_reckoning, evaluate, trajectory, zero_motion, Integration, TestWindows};
use kanodo::recording::{GroundTruthSample, ImuSample};
use std::path::Path;

const WINDOW: usize = 10;

fn numbers(line: &str, separator: char) -> Vec<f64> {
    line.split(separator)
        .filter(|field| !field.trim().is_empty())
        .map(|field| field.trim().parse().unwrap())
        .collect()
}

/// Seconds with a decimal fraction (TUM) to exact nanoseconds.
fn seconds_to_ns(text: &str) -> i64 {
    let (whole, fraction) = text.split_once('.').unwrap_or((text, ""));
    let padded = format!("{fraction:0<9}");
    whole.parse::<i64>().unwrap() * 1_000_000_000 + padded[..9].parse::<i64>().unwrap()
}

fn data_lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|line| !line.starts_with('#') && !line.trim().is_empty())
        .map(str::to_owned)
        .collect()
}

fn read_imu(sequence: &Path) -> Vec<ImuSample> {
    data_lines(&sequence.join("mav0/imu0/data.csv"))
        .iter()
        .map(|line| {
            let t_ns = line.split(',').next().unwrap().trim().parse().unwrap();
            let v = numbers(line, ',');
            ImuSample { t_ns, gyro: [v[1], v[2], v[3]], accel: [v[4], v[5], v[6]] }
        })
        .collect()
}

fn read_ground_truth(sequence: &Path) -> Vec<GroundTruthSample> {
    let tum = sequence.join("groundtruth.tum");
    if tum.is_file() {
        return data_lines(&tum)
            .iter()
            .map(|line| {
                let v = numbers(line, ' ');
                GroundTruthSample {
                    t_ns: seconds_to_ns(line.split(' ').next().unwrap()),
                    position: [v[1], v[2], v[3]],
                    orientation_wxyz: [v[7], v[4], v[5], v[6]],
                    velocity: None,
                    gyro_bias: None,
                    accel_bias: None,
                }
            })
            .collect();
    }
    data_lines(&sequence.join("mav0/state_groundtruth_estimate0/data.csv"))
        .iter()
        .map(|line| {
            let t_ns = line.split(',').next().unwrap().trim().parse().unwrap();
            let v = numbers(line, ',');
            GroundTruthSample {
                t_ns,
                position: [v[1], v[2], v[3]],
                orientation_wxyz: [v[4], v[5], v[6], v[7]],
                velocity: Some([v[8], v[9], v[10]]),
                gyro_bias: Some([v[11], v[12], v[13]]),
                accel_bias: Some([v[14], v[15], v[16]]),
            }
        })
        .collect()
}

/// The paper alignment: nearest ground-truth row for every IMU sample.
fn nearest_rows(imu: &[ImuSample], ground_truth: &[GroundTruthSample]) -> Vec<GroundTruthSample> {
    imu.iter()
        .map(|sample| {
            let after = ground_truth.partition_point(|row| row.t_ns < sample.t_ns);
            let candidates = [after.saturating_sub(1), after.min(ground_truth.len() - 1)];
            let best =
                candidates.into_iter().min_by_key(|&i| (ground_truth[i].t_ns - sample.t_ns).abs()).unwrap();
            ground_truth[best]
        })
        .collect()
}

struct TestSplit {
    imu: Vec<ImuSample>,
    aligned: Vec<GroundTruthSample>,
    positions: Vec<[f64; 3]>,
    starts: Vec<usize>,
    dp_true: Vec<[f64; 3]>,
}

fn test_split(sequence: &str) -> TestSplit {
    let dir = tempfile::tempdir().unwrap();
    let root = kanodo::fixtures::materialize(sequence, dir.path()).unwrap();
    let imu = read_imu(&root);
    let aligned = nearest_rows(&imu, &read_ground_truth(&root));
    let positions: Vec<[f64; 3]> = aligned.iter().map(|row| row.position).collect();
    let test_begin = imu.len() * 8 / 10;
    let starts: Vec<usize> = (test_begin..=imu.len() - WINDOW).collect();
    let dp_true = starts
        .iter()
        .map(|&s| {
            let (a, b) = (positions[s], positions[s + WINDOW - 1]);
            [b[0] - a[0], b[1] - a[1], b[2] - a[2]]
        })
        .collect();
    TestSplit { imu, aligned, positions, starts, dp_true }
}

fn assert_near(actual: f64, expected: f64, tolerance: f64, what: &str) {
    assert!((actual - expected).abs() <= tolerance, "{what}: {actual} vs {expected}");
}

#[test]
fn v1_01_easy_reproduces_the_protocol_anchors() {
    let split = test_split("V1_01_easy");
    assert_eq!(split.imu.len(), 29_120);
    assert_eq!(split.starts.len(), 5_815);
    let windows = TestWindows::new(&split.starts, &split.positions, &split.dp_true, WINDOW).unwrap();

    let zero = evaluate(&windows, &zero_motion(&windows)).unwrap();
    assert_near(zero.chained.drmse_m, 0.0215, 5e-5, "zero dRMSE");
    assert_near(zero.chained.dmae_m, 0.0179, 5e-5, "zero dMAE");
    assert_near(zero.overlapping.final_m, 1.375, 5e-4, "zero overlapping final");

    let perfect = evaluate(&windows, &split.dp_true).unwrap();
    assert!(perfect.chained.final_m < 1e-9 && perfect.chained.p90_m < 1e-9, "{perfect:?}");
    assert_near(perfect.overlapping.final_m, 11.13, 5e-3, "perfect overlapping final");
    assert_near(perfect.overlapping.p90_m, 19.46, 1e-2, "perfect overlapping P90");

    let chained = trajectory(&windows, &split.dp_true, Integration::Chained).unwrap();
    // 5,815 windows at stride 9: windows 0, 9, ..., 5814, plus the anchor.
    assert_eq!(chained.sample_indices.len(), 1 + 647);
}

#[test]
fn v1_02_medium_dead_reckoning_with_true_biases_beats_zero_motion_per_window() {
    let split = test_split("V1_02_medium");
    let windows = TestWindows::new(&split.starts, &split.positions, &split.dp_true, WINDOW).unwrap();
    let zero = evaluate(&windows, &zero_motion(&windows)).unwrap();
    let dp = dead_reckoning(&windows, &split.imu, &split.aligned).unwrap();
    let reckoned = evaluate(&windows, &dp).unwrap();
    // Cross-checked against an independent numpy integration of the same scheme.
    assert_near(zero.chained.drmse_m, 0.0425, 5e-5, "zero dRMSE");
    assert_near(reckoned.chained.drmse_m, 0.0114, 5e-5, "dead-reckoning dRMSE");
    assert_near(reckoned.chained.final_m, 1.964, 5e-3, "dead-reckoning chained final");
}
