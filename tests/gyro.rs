//! The learned gyro calibration on real flights, judged as TinyGC-Net is:
//! the gyro integrated alone from the first true attitude, the whole
//! flight's orientation RMSE against the truth, beside the raw gyro and the
//! raw gyro less the flight's own still-start bias. Calibrations are fitted
//! on other flights only.

mod common;

use kanodo::dataset::{AlignedSeries, DatasetOptions};
use kanodo::eval::orientation_rmse_deg;
use kanodo::fusion::run::still_start;
use kanodo::train::gyro::{fit, gyro_only_attitudes, GyroCalibration};
use std::path::Path;

/// A converted flight's IMU samples that have ground truth, at 200 Hz.
fn aligned(mcap: &Path) -> AlignedSeries {
    let logged = kanodo::log::read_recording(mcap).unwrap();
    kanodo::dataset::build(&logged.imu, &logged.ground_truth, &DatasetOptions::default()).unwrap().aligned
}

/// Whole-flight orientation RMSE [deg] of the gyro alone: raw, raw less the
/// still start's bias (`None` where the flight does not start still),
/// calibrated, and calibrated less the still start's bias on the corrected rate.
struct GyroOnly {
    raw: f64,
    still_start: Option<f64>,
    calibrated: f64,
    calibrated_still_start: Option<f64>,
}

fn gyro_only(flight: &AlignedSeries, calibration: &GyroCalibration) -> GyroOnly {
    let truth: Vec<_> = flight.rows.iter().map(|r| r.truth.attitude()).collect();
    let error = |c: &GyroCalibration, bias: &[f64; 3]| {
        orientation_rmse_deg(&gyro_only_attitudes(flight, 0, c, bias), &truth)
    };
    let still: Option<[f64; 3]> = still_start(flight, 200, flight.len()).map(|s| s.gyro_bias.into());
    GyroOnly {
        raw: error(&GyroCalibration::IDENTITY, &[0.0; 3]),
        still_start: still.map(|b| error(&GyroCalibration::IDENTITY, &b)),
        calibrated: error(calibration, &[0.0; 3]),
        calibrated_still_start: still.map(|b| error(calibration, &calibration.apply(&b))),
    }
}

fn print_row(name: &str, e: &GyroOnly) {
    let or_dash = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    eprintln!(
        "{name:<16} raw {:>7.2}  still start {:>6}  calibrated {:>6.2}  calibrated + still start {:>6}",
        e.raw,
        or_dash(e.still_start),
        e.calibrated,
        or_dash(e.calibrated_still_start)
    );
}

#[test]
fn a_calibration_fitted_on_one_flight_carries_to_another() {
    let dir = tempfile::tempdir().unwrap();
    let v1_01 = aligned(&common::converted_fixture(dir.path(), "V1_01_easy"));
    let v1_02 = aligned(&common::converted_fixture(dir.path(), "V1_02_medium"));
    let fitted = fit(&[&v1_02], &["V1_02_medium".to_string()], 200).unwrap();
    // The 3x3 explains what a bias alone leaves of the 1 s increments.
    assert!(fitted.rms_fitted_deg < fitted.rms_bias_only_deg, "{fitted:?}");
    assert!(fitted.rms_fitted_deg < 0.5, "{fitted:?}");
    let e = gyro_only(&v1_01, &fitted.calibration);
    print_row("V1_01_easy", &e);
    // The raw gyro's bias turns the attitude by tens of degrees; the
    // calibration's, learned on another flight of the same IMU, removes
    // most of it without any still start.
    assert!(e.raw > 50.0, "raw {}", e.raw);
    assert!(e.calibrated < 0.2 * e.raw, "calibrated {} raw {}", e.calibrated, e.raw);
    // Where the flight starts still, the still start's bias is the better
    // one, and the 3x3 (within 0.2% of the identity for EuRoC's ADIS16448)
    // neither helps nor harms it by more than a tenth.
    let (still, both) = (e.still_start.unwrap(), e.calibrated_still_start.unwrap());
    assert!((both - still).abs() < 0.1 * still, "calibrated + still start {both}, still start {still}");
}

/// The table of docs/FILTER.md: each training flight of the standard split
/// with a calibration fitted on the other five, and the test flights here
/// with one fitted on all six.
#[test]
fn every_euroc_flight_against_a_calibration_fitted_on_others() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/euroc");
    if !data.join("MH_01_easy/mav0").is_dir() {
        return common::skipped(&format!("{} is missing, so the gyro table was not made", data.display()));
    }
    let dir = tempfile::tempdir().unwrap();
    let convert = |name: &str| aligned(&common::converted_sequence(&data.join(name), dir.path()));
    let training =
        ["MH_01_easy", "MH_03_medium", "MH_05_difficult", "V1_02_medium", "V2_01_easy", "V2_03_difficult"];
    let flights: Vec<AlignedSeries> = training.iter().map(|n| convert(n)).collect();
    let names: Vec<String> = training.iter().map(|n| n.to_string()).collect();
    for (k, name) in training.iter().enumerate() {
        let others: Vec<&AlignedSeries> =
            flights.iter().enumerate().filter(|(j, _)| *j != k).map(|(_, f)| f).collect();
        let fitted = fit(&others, &names, 200).unwrap();
        let e = gyro_only(&flights[k], &fitted.calibration);
        print_row(name, &e);
        // Fitted on the others, the calibration's bias keeps every flight
        // within 12 degrees, where the raw gyro's is off by over 100.
        assert!(e.raw > 80.0 && e.calibrated < 12.0, "{name}: raw {} calibrated {}", e.raw, e.calibrated);
    }
    let every: Vec<&AlignedSeries> = flights.iter().collect();
    let fitted = fit(&every, &names, 200).unwrap();
    eprintln!(
        "fitted on all six: {} windows, increments {:.3} deg RMS with a bias alone, {:.3} with the 3x3",
        fitted.windows, fitted.rms_bias_only_deg, fitted.rms_fitted_deg
    );
    for name in ["V1_01_easy", "MH_04_difficult"] {
        let e = gyro_only(&convert(name), &fitted.calibration);
        print_row(name, &e);
        assert!(e.calibrated < 12.0, "{name}: calibrated {}", e.calibrated);
    }
}
