//! Ingest end to end: the real bundled sequences through a folder and through
//! official-layout zips, a synthetic recording with PNG frames, and one test
//! per kind of bad input asserting its message.

mod common;

use common::{
    official_zip, synthetic_counts, synthetic_frame_t_ns, synthetic_ground_truth, synthetic_imu,
    synthetic_png, synthetic_recording, synthetic_vicon, SYNTHETIC_SEQUENCE,
};
use kanodo::ingest::{open, IngestOptions, Recording, Source};
use kanodo::recording::{FrameLocation, FrameRef};
use std::fs;
use std::path::{Path, PathBuf};
use tempfile::TempDir;

fn open_ok(path: &Path, opts: &IngestOptions) -> (Recording, Source) {
    open(path, opts).unwrap_or_else(|e| panic!("opening {}: {e:#}", path.display()))
}

/// The full error chain as the CLI prints it; it must be one line.
fn open_err(path: &Path, opts: &IngestOptions) -> String {
    let message = match open(path, opts) {
        Ok(_) => panic!("{} opened although it is bad", path.display()),
        Err(e) => format!("{e:#}"),
    };
    assert!(!message.contains('\n'), "error spans several lines: {message}");
    message
}

fn tum_override(sequence_dir: &Path) -> IngestOptions {
    IngestOptions {
        ground_truth: Some(sequence_dir.join("groundtruth.tum")),
        skip_bad_rows: false,
        calibration: None,
    }
}

/// Every IMU row read back independently (csv crate, `#` as comment) so the
/// ingest splitter, CRLF handling and float parsing are checked against it.
fn imu_rows_from_csv_crate(path: &Path) -> Vec<(i64, Vec<f64>)> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .from_path(path)
        .unwrap();
    reader
        .records()
        .map(|record| {
            let record = record.unwrap();
            let t_ns = record[0].parse().unwrap();
            (t_ns, record.iter().skip(1).map(|v| v.parse().unwrap()).collect())
        })
        .collect()
}

fn assert_imu_matches_file(recording: &Recording, sequence_dir: &Path) {
    let expected = imu_rows_from_csv_crate(&sequence_dir.join("mav0/imu0/data.csv"));
    assert_eq!(recording.imu.len(), expected.len());
    for (sample, (t_ns, values)) in recording.imu.iter().zip(&expected) {
        assert_eq!(sample.t_ns, *t_ns);
        let got: Vec<u64> = sample.gyro.iter().chain(&sample.accel).map(|v| v.to_bits()).collect();
        let want: Vec<u64> = values.iter().map(|v| v.to_bits()).collect();
        assert_eq!(got, want, "IMU row at {t_ns} differs");
    }
}

/// Opens `sequence_dir` as a folder and through both official zip layouts
/// and checks that all three give the same recording.
fn open_three_ways(sequence_dir: &Path, tmp: &Path, opts: &IngestOptions) -> Recording {
    let (from_folder, _) = open_ok(sequence_dir, opts);
    let name = sequence_dir.file_name().unwrap().to_string_lossy().into_owned();
    for top_folder in [false, true] {
        let zip_dir = tmp.join(format!("zip_top_{top_folder}"));
        fs::create_dir_all(&zip_dir).unwrap();
        let zip_path = zip_dir.join(format!("{name}.zip"));
        official_zip(sequence_dir, &zip_path, top_folder);
        let (from_zip, source) = open_ok(&zip_path, opts);
        assert_eq!(source.path(), zip_path);
        assert!(from_zip == from_folder, "zip (top folder: {top_folder}) differs from the folder");
    }
    from_folder
}

#[test]
fn real_v1_01_easy_with_tum_ground_truth_through_folder_and_zips() {
    let tmp = TempDir::new().unwrap();
    let sequence_dir = kanodo::fixtures::materialize("V1_01_easy", tmp.path()).unwrap();
    let recording = open_three_ways(&sequence_dir, tmp.path(), &tum_override(&sequence_dir));

    assert_eq!(recording.sequence, "V1_01_easy");
    assert_eq!(recording.imu.len(), 29_120);
    assert_eq!(recording.ground_truth.len(), 28_712);
    assert_imu_matches_file(&recording, &sequence_dir);
    // First and last TUM lines: `1403715274.30214 0.878612 2.142470 0.947262 -0.828459 -0.058956 -0.553641 0.060514`
    let first = recording.ground_truth[0];
    assert_eq!(first.t_ns, 1_403_715_274_302_140_000);
    assert_eq!(first.position, [0.878612, 2.142470, 0.947262]);
    assert_eq!(first.orientation_wxyz, [0.060514, -0.828459, -0.058956, -0.553641]);
    assert_eq!(recording.ground_truth.last().unwrap().t_ns, 1_403_715_417_857_140_000);

    // The camera folders hold only sensor.yaml, so they count as missing.
    assert_eq!(recording.missing_streams, ["vicon0", "leica0", "cam0", "cam1"]);
    assert!(recording.cameras.is_empty());
    let names: Vec<&str> = recording.sensors.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["body", "cam0", "cam1", "imu0", "state_groundtruth_estimate0"]);
    let cam0 = &recording.sensors[1];
    assert_eq!(cam0.t_bs.unwrap()[3], -0.0216401454975);
    assert_eq!(cam0.yaml_text, fs::read_to_string(sequence_dir.join("mav0/cam0/sensor.yaml")).unwrap());
    assert!(recording.cleanup.iter().all(|c| c.is_clean()), "{:?}", recording.cleanup);
}

#[test]
fn real_v1_01_easy_without_override_has_no_ground_truth() {
    let tmp = TempDir::new().unwrap();
    let sequence_dir = kanodo::fixtures::materialize("V1_01_easy", tmp.path()).unwrap();
    let (recording, _) = open_ok(&sequence_dir, &IngestOptions::default());
    assert!(recording.ground_truth.is_empty());
    assert_eq!(recording.missing_streams[0], "state_groundtruth_estimate0");
}

#[test]
fn real_v1_02_medium_through_folder_and_zips() {
    let tmp = TempDir::new().unwrap();
    let sequence_dir = kanodo::fixtures::materialize("V1_02_medium", tmp.path()).unwrap();
    let recording = open_three_ways(&sequence_dir, tmp.path(), &IngestOptions::default());
    assert_eq!(recording.sequence, "V1_02_medium");
    assert_eq!(recording.imu.len(), 17_100);
    assert_eq!(recording.ground_truth.len(), 16_702);
    assert_imu_matches_file(&recording, &sequence_dir);
    // `1403715524907143168,0.515356,1.996773,0.971104,0.161996,0.789985,-0.205376,0.554528,-0.002276,...`
    let first = recording.ground_truth[0];
    assert_eq!(first.t_ns, 1_403_715_524_907_143_168);
    assert_eq!(first.orientation_wxyz, [0.161996, 0.789985, -0.205376, 0.554528]);
    assert_eq!(first.velocity, Some([-0.002276, -0.009616, -0.005214]));
    assert_eq!(first.accel_bias, Some([-0.013337, 0.103464, 0.093086]));
}

#[test]
fn euroc_csv_given_as_ground_truth_override_is_detected() {
    let tmp = TempDir::new().unwrap();
    let sequence_dir = kanodo::fixtures::materialize("V1_02_medium", tmp.path()).unwrap();
    let csv = tmp.path().join("gt.csv");
    fs::rename(sequence_dir.join("mav0/state_groundtruth_estimate0/data.csv"), &csv).unwrap();
    let (without, _) = open_ok(&sequence_dir, &IngestOptions::default());
    assert!(without.ground_truth.is_empty());
    let opts = IngestOptions { ground_truth: Some(csv), skip_bad_rows: false, calibration: None };
    let (with, _) = open_ok(&sequence_dir, &opts);
    assert_eq!(with.ground_truth.len(), 16_702);
    assert!(with.ground_truth[0].gyro_bias.is_some());
    assert!(!with.missing_streams.contains(&"state_groundtruth_estimate0".to_string()));
}

fn small_synthetic(tmp: &Path, frames: usize) -> PathBuf {
    synthetic_recording(tmp, frames, 64, 48)
}

/// A frameless synthetic recording for the CSV and YAML cases; the folder
/// lives as long as the returned `TempDir`.
fn synthetic_without_frames() -> (TempDir, PathBuf) {
    let tmp = TempDir::new().unwrap();
    let sequence_dir = small_synthetic(tmp.path(), 0);
    (tmp, sequence_dir)
}

fn assert_synthetic_streams(recording: &Recording, frames: usize) {
    let counts = synthetic_counts(frames);
    assert_eq!(recording.sequence, SYNTHETIC_SEQUENCE);
    assert_eq!(recording.imu, (0..counts.imu).map(synthetic_imu).collect::<Vec<_>>());
    assert_eq!(
        recording.ground_truth,
        (0..counts.ground_truth).map(synthetic_ground_truth).collect::<Vec<_>>()
    );
    assert_eq!(recording.vicon, (0..counts.vicon).map(synthetic_vicon).collect::<Vec<_>>());
    assert_eq!(recording.missing_streams, ["leica0"]);
    let names: Vec<&str> = recording.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["cam0", "cam1"]);
    for camera in &recording.cameras {
        let stamps: Vec<i64> = camera.frames.iter().map(|f| f.t_ns).collect();
        assert_eq!(stamps, (0..frames).map(synthetic_frame_t_ns).collect::<Vec<_>>());
    }
    let sensors: Vec<(&str, bool)> =
        recording.sensors.iter().map(|s| (s.name.as_str(), s.t_bs.is_some())).collect();
    assert_eq!(
        sensors,
        [
            ("body", false),
            ("cam0", true),
            ("cam1", true),
            ("imu0", true),
            ("state_groundtruth_estimate0", true),
            ("vicon0", true)
        ]
    );
}

#[test]
fn synthetic_recording_reads_back_exactly_with_byte_identical_frames() {
    let tmp = TempDir::new().unwrap();
    let frames = 5;
    let sequence_dir = small_synthetic(tmp.path(), frames);
    let zip_path = tmp.path().join("synthetic.zip");
    official_zip(&sequence_dir, &zip_path, true);
    for path in [sequence_dir.as_path(), zip_path.as_path()] {
        let (mut recording, mut source) = open_ok(path, &IngestOptions::default());
        recording.sequence = SYNTHETIC_SEQUENCE.to_string();
        assert_synthetic_streams(&recording, frames);
        for (camera_index, camera) in recording.cameras.iter().enumerate() {
            for (frame_index, frame) in camera.frames.iter().enumerate() {
                let bytes = source.read_frame(&camera.name, frame).unwrap().png;
                assert!(
                    bytes == synthetic_png(camera_index, frame_index, 64, 48),
                    "{} {:?}",
                    camera.name,
                    frame.location
                );
            }
        }
    }
}

#[test]
fn synthetic_frames_are_deterministic_and_full_size_ones_are_about_200_kb() {
    assert_eq!(synthetic_png(1, 7, 32, 16), synthetic_png(1, 7, 32, 16));
    assert_ne!(synthetic_png(0, 7, 32, 16), synthetic_png(1, 7, 32, 16));
    for frame_index in [0, 1500, 2911] {
        let size = synthetic_png(0, frame_index, 752, 480).len();
        assert!((180_000..=230_000).contains(&size), "frame {frame_index} is {size} bytes");
    }
}

/// Replaces line `line` (1-based) of a text file.
fn edit_line(path: &Path, line: usize, edit: impl FnOnce(&str) -> String) {
    let text = fs::read_to_string(path).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines[line - 1] = edit(&lines[line - 1]);
    fs::write(path, lines.join("\n") + "\n").unwrap();
}

/// Sets field `field` (0-based) of a CSV line.
fn set_field(line: &str, field: usize, value: &str) -> String {
    let mut fields: Vec<&str> = line.split(',').collect();
    fields[field] = value;
    fields.join(",")
}

#[test]
fn malformed_csv_row_names_file_line_and_field() {
    let (_tmp, sequence_dir) = synthetic_without_frames();
    let imu_csv = sequence_dir.join("mav0/imu0/data.csv");
    let original = fs::read_to_string(&imu_csv).unwrap();
    edit_line(&imu_csv, 5, |l| set_field(l, 3, "0.07x"));
    let message = open_err(&sequence_dir, &IngestOptions::default());
    assert_eq!(
        message,
        format!("{} line 5, field `w_RS_S_z [rad s^-1]`: `0.07x` is not a number", imu_csv.display())
    );

    fs::write(&imu_csv, &original).unwrap();
    edit_line(&imu_csv, 6, |l| l.rsplit_once(',').unwrap().0.to_string());
    let message = open_err(&sequence_dir, &IngestOptions::default());
    assert!(message.ends_with("line 6: expected 7 fields (timestamp [ns], w_RS_S_x [rad s^-1], w_RS_S_y [rad s^-1], w_RS_S_z [rad s^-1], a_RS_S_x [m s^-2], a_RS_S_y [m s^-2], a_RS_S_z [m s^-2]), found 6"), "{message}");
}

#[test]
fn imu_with_only_a_header_is_an_error() {
    let (_tmp, sequence_dir) = synthetic_without_frames();
    let imu_csv = sequence_dir.join("mav0/imu0/data.csv");
    fs::write(&imu_csv, "#timestamp [ns],w_RS_S_x [rad s^-1]\r\n").unwrap();
    let message = open_err(&sequence_dir, &IngestOptions::default());
    assert_eq!(message, format!("{}: no IMU samples", imu_csv.display()));
}

#[test]
fn bad_timestamp_names_its_column() {
    let (_tmp, sequence_dir) = synthetic_without_frames();
    let gt_csv = sequence_dir.join("mav0/state_groundtruth_estimate0/data.csv");
    edit_line(&gt_csv, 3, |l| set_field(l, 0, "14037152.5"));
    let message = open_err(&sequence_dir, &IngestOptions::default());
    assert_eq!(
        message,
        format!(
            "{} line 3, field `timestamp`: `14037152.5` is not an integer timestamp in nanoseconds",
            gt_csv.display()
        )
    );
}

#[test]
fn nan_or_inf_is_an_error_unless_skip_bad_rows() {
    let (_tmp, sequence_dir) = synthetic_without_frames();
    let imu_csv = sequence_dir.join("mav0/imu0/data.csv");
    edit_line(&imu_csv, 4, |l| set_field(l, 5, "NaN"));
    edit_line(&imu_csv, 9, |l| set_field(l, 1, "-inf"));
    let message = open_err(&sequence_dir, &IngestOptions::default());
    assert_eq!(
        message,
        format!(
            "{} line 4, field `a_RS_S_y [m s^-2]`: `NaN` is not finite (skip such rows with --skip-bad-rows)",
            imu_csv.display()
        )
    );

    let skip = IngestOptions { ground_truth: None, skip_bad_rows: true, calibration: None };
    let (recording, _) = open_ok(&sequence_dir, &skip);
    // Lines 4 and 9 are samples 2 and 7 (line 1 is the header).
    let expected: Vec<_> =
        (0..synthetic_counts(0).imu).filter(|i| *i != 2 && *i != 7).map(synthetic_imu).collect();
    assert_eq!(recording.imu, expected);
    let imu_cleanup = recording.cleanup.iter().find(|c| c.stream == "imu0").unwrap();
    assert_eq!(
        (imu_cleanup.bad_rows_skipped, imu_cleanup.reordered, imu_cleanup.duplicates_dropped),
        (2, 0, 0)
    );
}

#[test]
fn out_of_order_and_duplicate_stamps_are_sorted_keeping_the_first() {
    let (_tmp, sequence_dir) = synthetic_without_frames();
    let imu_csv = sequence_dir.join("mav0/imu0/data.csv");
    let text = fs::read_to_string(&imu_csv).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines.swap(4, 5);
    let repeated_with_other_values = set_field(&lines[10], 1, "123.0");
    lines.insert(11, repeated_with_other_values);
    fs::write(&imu_csv, lines.join("\n")).unwrap();

    let (recording, _) = open_ok(&sequence_dir, &IngestOptions::default());
    assert_eq!(recording.imu, (0..synthetic_counts(0).imu).map(synthetic_imu).collect::<Vec<_>>());
    let imu_cleanup = recording.cleanup.iter().find(|c| c.stream == "imu0").unwrap();
    assert_eq!(
        (imu_cleanup.reordered, imu_cleanup.duplicates_dropped, imu_cleanup.bad_rows_skipped),
        (1, 1, 0)
    );
    assert!(recording.cleanup.iter().filter(|c| c.stream != "imu0").all(|c| c.is_clean()));
}

#[test]
fn truncated_zip_is_an_error() {
    let tmp = TempDir::new().unwrap();
    let sequence_dir = small_synthetic(tmp.path(), 2);
    let zip_path = tmp.path().join("cut.zip");
    official_zip(&sequence_dir, &zip_path, false);
    let bytes = fs::read(&zip_path).unwrap();
    fs::write(&zip_path, &bytes[..bytes.len() / 2]).unwrap();
    let message = open_err(&zip_path, &IngestOptions::default());
    assert!(
        message.starts_with(&format!(
            "{}: not a readable zip archive (truncated or corrupt)",
            zip_path.display()
        )),
        "{message}"
    );
}

#[test]
fn corrupt_zip_entry_is_an_error_naming_the_entry() {
    let tmp = TempDir::new().unwrap();
    let sequence_dir = small_synthetic(tmp.path(), 2);
    let zip_path = tmp.path().join("corrupt.zip");
    official_zip(&sequence_dir, &zip_path, true);
    let (start, length) = {
        let mut archive = zip::ZipArchive::new(fs::File::open(&zip_path).unwrap()).unwrap();
        let entry = archive.by_name(&format!("{SYNTHETIC_SEQUENCE}/mav0/imu0/data.csv")).unwrap();
        (entry.data_start() as usize, entry.compressed_size() as usize)
    };
    let mut bytes = fs::read(&zip_path).unwrap();
    for byte in &mut bytes[start + length / 3..start + length / 3 + 64] {
        *byte ^= 0x5a;
    }
    fs::write(&zip_path, &bytes).unwrap();
    let message = open_err(&zip_path, &IngestOptions::default());
    let entry = format!("{}:{SYNTHETIC_SEQUENCE}/mav0/imu0/data.csv", zip_path.display());
    assert!(message.contains(&entry), "{message}");
}

#[test]
fn missing_imu_is_an_error() {
    let (_tmp, sequence_dir) = synthetic_without_frames();
    fs::remove_file(sequence_dir.join("mav0/imu0/data.csv")).unwrap();
    let message = open_err(&sequence_dir, &IngestOptions::default());
    assert_eq!(
        message,
        format!("{}: missing mav0/imu0/data.csv (the IMU stream is required)", sequence_dir.display())
    );
}

#[test]
fn not_a_recording_is_an_error() {
    let tmp = TempDir::new().unwrap();
    let message = open_err(tmp.path(), &IngestOptions::default());
    assert!(
        message.ends_with("no mav0/ folder (expected the EuRoC ASL layout, mav0/imu0/data.csv ...)"),
        "{message}"
    );
    let absent = tmp.path().join("absent.zip");
    let message = open_err(&absent, &IngestOptions::default());
    assert!(message.starts_with(&format!("opening {}", absent.display())), "{message}");
}

#[test]
fn missing_png_listed_in_data_csv_is_an_error() {
    let tmp = TempDir::new().unwrap();
    let sequence_dir = small_synthetic(tmp.path(), 3);
    let gone = format!("{}.png", synthetic_frame_t_ns(1));

    // Vanishing after open: read_frame names camera and file.
    let (_, mut source) = open_ok(&sequence_dir, &IngestOptions::default());
    fs::remove_file(sequence_dir.join("mav0/cam1/data").join(&gone)).unwrap();
    let gone_frame = FrameRef { t_ns: synthetic_frame_t_ns(1), location: FrameLocation::File(gone.clone()) };
    let message = format!("{:#}", source.read_frame("cam1", &gone_frame).unwrap_err());
    assert!(
        message.starts_with(&format!("cam1: frame {gone} listed in cam1/data.csv is missing")),
        "{message}"
    );

    // Absent at open, in a folder and in a zip: caught before any frame is read.
    let message = open_err(&sequence_dir, &IngestOptions::default());
    assert!(
        message.starts_with(&format!("cam1: frame {gone} listed in cam1/data.csv is missing")),
        "{message}"
    );
    let zip_path = tmp.path().join("holey.zip");
    official_zip(&sequence_dir, &zip_path, false);
    let message = open_err(&zip_path, &IngestOptions::default());
    let inner = format!("{}:mav0/cam1/data/{gone}", zip_path.display());
    assert!(message.contains(&inner), "{message}");
}

#[test]
fn unreadable_yaml_is_an_error() {
    let (_tmp, sequence_dir) = synthetic_without_frames();
    let yaml = sequence_dir.join("mav0/cam0/sensor.yaml");
    fs::write(&yaml, "sensor_type: camera\nT_BS: [1.0, 2.0\nrate_hz: 20\n").unwrap();
    let message = open_err(&sequence_dir, &IngestOptions::default());
    assert!(message.starts_with(&format!("{}: unreadable YAML: ", yaml.display())), "{message}");
    assert!(message.contains("line 3"), "{message}");
}
