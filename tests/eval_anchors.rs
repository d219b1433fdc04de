//! The eval stage on the real bundled EuRoC sequences, through the real
//! ingest and dataset stages with the study's paper-compatible alignment
//! (each IMU sample takes the nearest ground-truth row, unbounded) and split
//! (last 20% of samples, W = 10, stride 1). The anchors are PROTOCOL.md's
//! "What checking against the real data showed".

use kanodo::dataset::{self, Alignment, DatasetOptions};
use kanodo::eval::{
    dead_reckoning, evaluate, rows_from_array, trajectory, zero_motion, Integration, TestWindows,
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
    let opts = IngestOptions { ground_truth: tum.is_file().then_some(tum), skip_bad_rows: false };
    let (recording, _) = ingest::open(&root, &opts).unwrap();
    let options = DatasetOptions { alignment: Alignment::Paper, window: WINDOW, ..DatasetOptions::default() };
    let data = dataset::build(&recording.imu, &recording.ground_truth, &options).unwrap();
    let aligned = data.aligned.gt_index.iter().map(|&i| recording.ground_truth[i]).collect();
    TestSplit {
        imu: data.aligned.imu.clone(),
        aligned,
        positions: data.aligned.position.clone(),
        starts: data.test.start.clone(),
        dp_true: rows_from_array(data.test.dp.view()).unwrap(),
    }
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
