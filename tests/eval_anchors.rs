//! The eval stage on the real bundled EuRoC sequences, through the real
//! ingest and dataset stages with the study's paper-compatible alignment
//! (each IMU sample takes the nearest ground-truth row, unbounded) and split
//! (last 20% of samples, W = 10, stride 1). The anchors are the protocol
//! check's (`common::protocol_anchors`: the study's window counts, zero
//! motion's and perfect predictions' figures), and figures computed here
//! straight from the positions, by a path of their own.

mod common;

use common::assert_near;
use kanodo::dataset::{self, Alignment, DatasetOptions};
use kanodo::eval::{
    assess, dead_reckoning, rows_from_array, trajectory, zero_motion, Integration, TestWindows,
};
use kanodo::ingest::{self, IngestOptions};
use kanodo::recording::{GroundTruthSample, ImuSample};

const WINDOW: usize = 10;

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
    let tum = root.join("groundtruth.tum");
    let opts =
        IngestOptions { ground_truth: tum.is_file().then_some(tum), skip_bad_rows: false, calibration: None };
    let (recording, _) = ingest::open(&root, &opts).unwrap();
    let options = DatasetOptions { alignment: Alignment::Paper, window: WINDOW, ..DatasetOptions::default() };
    let data = dataset::build(&recording.imu, &recording.ground_truth, &options).unwrap();
    TestSplit {
        imu: data.aligned.imu(),
        aligned: data.aligned.ground_truth(),
        positions: data.aligned.positions(),
        starts: data.test.start.clone(),
        dp_true: rows_from_array(data.test.dp.view()).unwrap(),
    }
}

#[test]
fn v1_01_easy_reproduces_the_protocol_anchors() {
    let split = test_split("V1_01_easy");
    assert_eq!(split.imu.len(), 29_120);
    assert_eq!(split.starts.len(), 5_815);
    let windows = TestWindows::new(&split.starts, &split.positions, &split.dp_true, WINDOW, 200).unwrap();

    use common::protocol_anchors::*;
    let zero = assess(&windows, zero_motion(&windows), None).unwrap().metrics;
    common::assert_anchor(zero.chained.drmse_m, ZERO_DRMSE_M, "zero dRMSE");
    common::assert_anchor(zero.chained.dmae_m, ZERO_DMAE_M, "zero dMAE");
    common::assert_anchor(zero.overlapping.final_m, ZERO_OVERLAPPING_FINAL_M, "zero overlapping final");
    // The same two straight from the windows' true displacements.
    let norms: Vec<f64> = split.dp_true.iter().map(|d| d.iter().map(|v| v * v).sum::<f64>().sqrt()).collect();
    let n = norms.len() as f64;
    assert_near(
        zero.chained.drmse_m,
        (norms.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
        1e-12,
        "zero dRMSE",
    );
    assert_near(zero.chained.dmae_m, norms.iter().sum::<f64>() / n, 1e-12, "zero dMAE");

    let perfect = assess(&windows, split.dp_true.clone(), None).unwrap().metrics;
    assert!(perfect.chained.final_m < 1e-9 && perfect.chained.p90_m < 1e-9, "{perfect:?}");
    common::assert_anchor(
        perfect.overlapping.final_m,
        PERFECT_OVERLAPPING_FINAL_M,
        "perfect overlapping final",
    );
    common::assert_anchor(perfect.overlapping.p90_m, PERFECT_OVERLAPPING_P90_M, "perfect overlapping P90");

    let chained = trajectory(&windows, &split.dp_true, Integration::Chained).unwrap();
    // 5,815 windows at stride 9: windows 0, 9, ..., 5814, plus the anchor.
    assert_eq!(chained.sample_indices.len(), 1 + 647);

    // AirIO's metrics: perfect predictions score zero; predicting no motion
    // scores the RMS of the true position offsets from the start (ATE) and of
    // the true displacements over 111 chained steps of 45 ms (RTE 5 s),
    // computed here straight from the positions at the chained samples.
    assert!(perfect.chained.ate_m.unwrap() < 1e-12 && perfect.chained.rte_5s_m.unwrap() < 1e-12);
    let at = |k: usize| split.positions[chained.sample_indices[k]];
    let norm2 = |a: [f64; 3], b: [f64; 3]| (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>();
    let points = chained.sample_indices.len();
    let ate = ((0..points).map(|k| norm2(at(k), at(0))).sum::<f64>() / points as f64).sqrt();
    let rte5 =
        ((0..points - 111).map(|k| norm2(at(k + 111), at(k))).sum::<f64>() / (points - 111) as f64).sqrt();
    assert_near(zero.chained.ate_m.unwrap(), ate, 1e-12, "zero ATE");
    assert_near(zero.chained.rte_5s_m.unwrap(), rte5, 1e-12, "zero RTE(5 s)");
    assert!(zero.overlapping.ate_m.is_none() && zero.overlapping.rte_5s_m.is_none());
    eprintln!("V1_01_easy test split, zero motion: ATE {ate:.3} m, RTE(5 s) {rte5:.3} m");
}

#[test]
fn v1_02_medium_dead_reckoning_with_true_biases_beats_zero_motion_per_window() {
    let split = test_split("V1_02_medium");
    let windows = TestWindows::new(&split.starts, &split.positions, &split.dp_true, WINDOW, 200).unwrap();
    let zero = assess(&windows, zero_motion(&windows), None).unwrap().metrics;
    let dp = dead_reckoning(&windows, &split.imu, &split.aligned).unwrap();
    let reckoned = assess(&windows, dp, None).unwrap().metrics;
    // With V1_02_medium's estimated biases, strapdown from the true state at
    // the first test sample errs per window far less than never moving;
    // without them its velocity runs away and it errs more.
    assert!(reckoned.chained.drmse_m < zero.chained.drmse_m / 3.0, "{reckoned:?} against {zero:?}");
    let unbiased: Vec<GroundTruthSample> =
        split.aligned.iter().map(|g| GroundTruthSample { gyro_bias: None, accel_bias: None, ..*g }).collect();
    let raw =
        assess(&windows, dead_reckoning(&windows, &split.imu, &unbiased).unwrap(), None).unwrap().metrics;
    assert!(raw.chained.drmse_m > zero.chained.drmse_m, "{raw:?} against {zero:?}");
}
