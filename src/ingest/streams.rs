//! The EuRoC stream files and TUM ground truth, each parsed into its typed
//! samples. Column layouts follow the ASL dataset format.

use super::table::{
    first_data_line, for_each_row, parse_numeric, NumericRows, Separator, TableLayout, TextFile, TimeUnit,
};
use crate::recording::{FrameLocation, FrameRef, GroundTruthSample, ImuSample, PoseSample, PositionSample};
use anyhow::Result;

/// Samples of one stream plus the rows skipped for NaN/inf values.
pub(crate) struct Parsed<T> {
    pub samples: Vec<T>,
    pub bad_rows_skipped: usize,
}

impl<const N: usize> NumericRows<N> {
    fn into_samples<T>(self, sample: impl Fn(i64, &[f64; N]) -> T) -> Parsed<T> {
        Parsed {
            samples: self.rows.iter().map(|(t_ns, values)| sample(*t_ns, values)).collect(),
            bad_rows_skipped: self.non_finite_skipped,
        }
    }
}

const fn euroc_layout<'a>(default_columns: &'a [&'a str]) -> TableLayout<'a> {
    TableLayout { separator: Separator::Comma, time_unit: TimeUnit::Nanoseconds, default_columns }
}

const IMU: TableLayout = euroc_layout(&[
    "timestamp [ns]",
    "w_RS_S_x [rad s^-1]",
    "w_RS_S_y [rad s^-1]",
    "w_RS_S_z [rad s^-1]",
    "a_RS_S_x [m s^-2]",
    "a_RS_S_y [m s^-2]",
    "a_RS_S_z [m s^-2]",
]);

/// `state_groundtruth_estimate0` columns; the first eight are also vicon0's.
const GROUND_TRUTH_COLUMNS: [&str; 17] = [
    "timestamp",
    "p_RS_R_x [m]",
    "p_RS_R_y [m]",
    "p_RS_R_z [m]",
    "q_RS_w []",
    "q_RS_x []",
    "q_RS_y []",
    "q_RS_z []",
    "v_RS_R_x [m s^-1]",
    "v_RS_R_y [m s^-1]",
    "v_RS_R_z [m s^-1]",
    "b_w_RS_S_x [rad s^-1]",
    "b_w_RS_S_y [rad s^-1]",
    "b_w_RS_S_z [rad s^-1]",
    "b_a_RS_S_x [m s^-2]",
    "b_a_RS_S_y [m s^-2]",
    "b_a_RS_S_z [m s^-2]",
];

const GROUND_TRUTH: TableLayout = euroc_layout(&GROUND_TRUTH_COLUMNS);

const VICON: TableLayout = euroc_layout(GROUND_TRUTH_COLUMNS.split_at(8).0);

const LEICA: TableLayout = euroc_layout(&["timestamp [ns]", "p_RS_R_x [m]", "p_RS_R_y [m]", "p_RS_R_z [m]"]);

const CAMERA: TableLayout = euroc_layout(&["timestamp [ns]", "filename"]);

const TUM: TableLayout = TableLayout {
    separator: Separator::Whitespace,
    time_unit: TimeUnit::Seconds,
    default_columns: &["timestamp [s]", "tx", "ty", "tz", "qx", "qy", "qz", "qw"],
};

fn xyz(values: &[f64]) -> [f64; 3] {
    [values[0], values[1], values[2]]
}

/// `imu0/data.csv`: gyro then accel, sensor frame.
pub(crate) fn parse_imu(file: &TextFile, skip_bad_rows: bool) -> Result<Parsed<ImuSample>> {
    Ok(parse_numeric::<6>(file, &IMU, skip_bad_rows)?.into_samples(|t_ns, v| ImuSample {
        t_ns,
        gyro: xyz(&v[0..3]),
        accel: xyz(&v[3..6]),
    }))
}

/// `state_groundtruth_estimate0/data.csv`: pose, velocity and biases.
pub(crate) fn parse_euroc_ground_truth(
    file: &TextFile,
    skip_bad_rows: bool,
) -> Result<Parsed<GroundTruthSample>> {
    Ok(parse_numeric::<16>(file, &GROUND_TRUTH, skip_bad_rows)?.into_samples(|t_ns, v| GroundTruthSample {
        t_ns,
        position: xyz(&v[0..3]),
        orientation_wxyz: [v[3], v[4], v[5], v[6]],
        velocity: Some(xyz(&v[7..10])),
        gyro_bias: Some(xyz(&v[10..13])),
        accel_bias: Some(xyz(&v[13..16])),
    }))
}

/// A TUM trajectory (`t[s] x y z qx qy qz qw`): pose only, quaternion
/// reordered from x-first to EuRoC's w-first.
pub(crate) fn parse_tum_ground_truth(
    file: &TextFile,
    skip_bad_rows: bool,
) -> Result<Parsed<GroundTruthSample>> {
    Ok(parse_numeric::<7>(file, &TUM, skip_bad_rows)?.into_samples(|t_ns, v| GroundTruthSample {
        t_ns,
        position: xyz(&v[0..3]),
        orientation_wxyz: [v[6], v[3], v[4], v[5]],
        velocity: None,
        gyro_bias: None,
        accel_bias: None,
    }))
}

/// A ground-truth file given by the user: EuRoC CSV when its first data line
/// has commas, TUM otherwise.
pub(crate) fn parse_ground_truth_file(
    file: &TextFile,
    skip_bad_rows: bool,
) -> Result<Parsed<GroundTruthSample>> {
    match first_data_line(file.text) {
        Some(line) if line.contains(',') => parse_euroc_ground_truth(file, skip_bad_rows),
        _ => parse_tum_ground_truth(file, skip_bad_rows),
    }
}

/// `vicon0/data.csv`: motion-capture pose.
pub(crate) fn parse_vicon(file: &TextFile, skip_bad_rows: bool) -> Result<Parsed<PoseSample>> {
    Ok(parse_numeric::<7>(file, &VICON, skip_bad_rows)?.into_samples(|t_ns, v| PoseSample {
        t_ns,
        position: xyz(&v[0..3]),
        orientation_wxyz: [v[3], v[4], v[5], v[6]],
    }))
}

/// `leica0/data.csv`: laser-tracker position.
pub(crate) fn parse_leica(file: &TextFile, skip_bad_rows: bool) -> Result<Parsed<PositionSample>> {
    Ok(parse_numeric::<3>(file, &LEICA, skip_bad_rows)?
        .into_samples(|t_ns, v| PositionSample { t_ns, position: xyz(v) }))
}

/// `camN/data.csv`: timestamp and the frame's file name under `camN/data/`.
/// A name with a path separator or `..` is rejected so a listing can never
/// point outside its camera folder.
pub(crate) fn parse_camera_index(file: &TextFile) -> Result<Vec<FrameRef>> {
    let mut frames = Vec::new();
    for_each_row(file, &CAMERA, |mut row| {
        let t_ns = row.timestamp(TimeUnit::Nanoseconds)?;
        let file_name = row.text()?;
        if file_name.is_empty() || file_name == ".." || file_name == "." || file_name.contains(['/', '\\']) {
            row.reject_previous(format_args!("`{file_name}` is not a plain file name"))?;
        }
        let location = FrameLocation::File(file_name.to_string());
        row.finish()?;
        frames.push(FrameRef { t_ns, location });
        Ok(())
    })?;
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(text: &str) -> TextFile<'_> {
        TextFile { label: "gt", text }
    }

    #[test]
    fn tum_quaternion_becomes_w_first_and_time_exact() {
        let text = "# timestamp(s) tx ty tz qx qy qz qw\n1403715274.30214 0.878612 2.142470 0.947262 -0.828459 -0.058956 -0.553641 0.060514\n";
        let gt = parse_ground_truth_file(&file(text), false).unwrap().samples;
        assert_eq!(gt[0].t_ns, 1_403_715_274_302_140_000);
        assert_eq!(gt[0].position, [0.878612, 2.142470, 0.947262]);
        assert_eq!(gt[0].orientation_wxyz, [0.060514, -0.828459, -0.058956, -0.553641]);
        assert_eq!(gt[0].velocity, None);
    }

    #[test]
    fn euroc_ground_truth_csv_is_detected_by_its_commas() {
        let row = "1403715524907143168,0.515356,1.996773,0.971104,0.161996,0.789985,-0.205376,0.554528,-0.002276,-0.009616,-0.005214,-0.002153,0.020744,0.075806,-0.013337,0.103464,0.093086\n";
        let gt = parse_ground_truth_file(&file(row), false).unwrap().samples;
        assert_eq!(gt[0].t_ns, 1_403_715_524_907_143_168);
        assert_eq!(gt[0].orientation_wxyz, [0.161996, 0.789985, -0.205376, 0.554528]);
        assert_eq!(gt[0].velocity, Some([-0.002276, -0.009616, -0.005214]));
        assert_eq!(gt[0].gyro_bias, Some([-0.002153, 0.020744, 0.075806]));
        assert_eq!(gt[0].accel_bias, Some([-0.013337, 0.103464, 0.093086]));
    }

    #[test]
    fn camera_listing_rejects_paths() {
        let text = "#timestamp [ns],filename\n1,1.png\n2,../../etc/passwd\n";
        let err = parse_camera_index(&TextFile { label: "cam0/data.csv", text }).unwrap_err().to_string();
        assert_eq!(
            err,
            "cam0/data.csv line 3, field `filename`: `../../etc/passwd` is not a plain file name"
        );
    }
}
