//! The MCAP stage through its public API: round trip, images, info, schemas,
//! corruption, and atomic annotation.

use foxglove::schemas::CompressedImage;
use foxglove::Decode;
use kanodo::log::{annotate, info, read_recording, topics, validate, Annotations, LogWriter};
use kanodo::recording::{
    GroundTruthSample, ImuSample, LensDistortion, PinholeCamera, PoseSample, PositionSample, SensorConfig,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const T0: i64 = 1_403_715_273_262_142_976;

/// Values chosen to catch any lossy step: non-round decimals, tiny, huge,
/// negative zero, a subnormal.
fn awkward(i: usize, k: usize) -> f64 {
    let value = pose_value(i, k);
    if (i + k).is_multiple_of(11) {
        -0.0
    } else {
        value
    }
}

/// Like `awkward` without negative zero: protobuf (proto3) omits a double
/// equal to 0.0, and -0.0 == 0.0, so a protobuf pose brings -0.0 back as
/// +0.0. CDR keeps it.
fn pose_value(i: usize, k: usize) -> f64 {
    match (i + k) % 7 {
        0 => 0.0,
        1 => f64::MIN_POSITIVE / 3.0,
        2 => 1e300 / (i as f64 + 1.0),
        _ => (i as f64 * 0.1 + k as f64 * 1e-9).sin() * 9.81,
    }
}

struct Streams {
    imu: Vec<ImuSample>,
    ground_truth: Vec<GroundTruthSample>,
    vicon: Vec<PoseSample>,
    leica: Vec<PositionSample>,
    frames: Vec<(String, i64, Vec<u8>)>,
    configs: Vec<SensorConfig>,
}

fn streams() -> Streams {
    let imu = (0..2000)
        .map(|i| ImuSample {
            t_ns: T0 + i as i64 * 5_000_000 + (i as i64 % 3),
            gyro: [awkward(i, 0), awkward(i, 1), awkward(i, 2)],
            accel: [awkward(i, 3), awkward(i, 4), awkward(i, 5)],
        })
        .collect();
    let ground_truth = (0..1000)
        .map(|i| GroundTruthSample {
            t_ns: T0 + i as i64 * 5_000_000 + 1,
            position: [pose_value(i, 0), pose_value(i, 2), pose_value(i, 4)],
            orientation_wxyz: [pose_value(i, 1), pose_value(i, 3), pose_value(i, 5), pose_value(i, 6)],
            // The first samples lack the estimator's extras, as a TUM source would.
            velocity: (i >= 10).then(|| [awkward(i, 6), awkward(i, 5), awkward(i, 4)]),
            gyro_bias: (i >= 10).then(|| [awkward(i, 3), awkward(i, 2), awkward(i, 1)]),
            accel_bias: (i >= 20).then(|| [awkward(i, 0), awkward(i, 6), awkward(i, 3)]),
        })
        .collect();
    let vicon = (0..100)
        .map(|i| PoseSample {
            t_ns: T0 + i * 10_000_000,
            position: [1.0, 2.0, 3.0],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
        })
        .collect();
    let leica =
        (0..50).map(|i| PositionSample { t_ns: T0 + i * 50_000_000, position: [4.0, 5.0, 6.0] }).collect();
    let frames = ["cam0", "cam1"]
        .iter()
        .flat_map(|camera| {
            (0..20).map(move |i| {
                (
                    camera.to_string(),
                    T0 + i * 50_000_000,
                    (0..(3000 + i as usize * 17)).map(|b| (b * 31 + i as usize) as u8).collect(),
                )
            })
        })
        .collect();
    let t_bs = [0.0, -1.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.2, 0.0, 0.0, 1.0, 0.3, 0.0, 0.0, 0.0, 1.0];
    let config = |name: &str, t_bs: Option<[f64; 16]>| SensorConfig {
        name: name.to_string(),
        yaml_text: format!("sensor_type: {name}\nrate_hz: 20\n"),
        fields: vec![
            ("sensor_type".to_string(), name.to_string()),
            ("rate_hz".to_string(), "20".to_string()),
        ],
        t_bs,
    };
    let configs = vec![
        config("body", None),
        config("imu0", Some(t_bs)),
        config("cam0", Some(t_bs)),
        config("cam1", Some(t_bs)),
    ];
    Streams { imu, ground_truth, vicon, leica, frames, configs }
}

fn write_recording(path: &Path, s: &Streams) -> kanodo::log::WriteStats {
    let mut w = LogWriter::create(path).unwrap();
    w.write_recording_info("V9_99_synthetic", &BTreeMap::from([("source".to_string(), "test".to_string())]))
        .unwrap();
    w.write_sensor_configs(&s.configs, T0).unwrap();
    let camera = PinholeCamera {
        camera: "cam0".to_string(),
        width: 752,
        height: 480,
        focal_px: [458.654, 457.296],
        principal_point_px: [367.215, 248.375],
        distortion: LensDistortion::RadialTangential([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]),
    };
    w.write_camera_calibration(&camera, T0).unwrap();
    for sample in &s.imu {
        w.write_imu(sample).unwrap();
    }
    w.end_stream().unwrap();
    for sample in &s.ground_truth {
        w.write_ground_truth(sample).unwrap();
    }
    w.end_stream().unwrap();
    for sample in &s.vicon {
        w.write_vicon(sample).unwrap();
    }
    for sample in &s.leica {
        w.write_leica(sample).unwrap();
    }
    w.end_stream().unwrap();
    for (camera, t_ns, png) in &s.frames {
        w.write_frame(camera, *t_ns, png, None).unwrap();
    }
    w.end_stream().unwrap();
    w.finish().unwrap()
}

fn bits<const N: usize>(v: [f64; N]) -> [u64; N] {
    v.map(f64::to_bits)
}

#[test]
fn round_trip_is_bit_identical_counted_and_validates() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let s = streams();
    let stats = write_recording(&path, &s);
    assert_eq!(stats.messages_per_topic[topics::IMU], 2000);
    assert_eq!(stats.messages_per_topic[topics::GROUND_TRUTH_POSE], 1000);
    assert_eq!(stats.messages_per_topic[topics::TF], 1000);
    assert_eq!(stats.messages_per_topic[topics::GROUND_TRUTH_VELOCITY], 990);
    assert_eq!(stats.messages_per_topic[topics::GROUND_TRUTH_ACCEL_BIAS], 980);
    assert_eq!(stats.messages_per_topic[topics::TF_STATIC], 1);
    assert_eq!(stats.messages_per_topic[topics::VICON_POSE], 100);
    assert_eq!(stats.messages_per_topic[topics::LEICA_POSITION], 50);
    assert_eq!(stats.messages_per_topic["/cam0/image_raw"], 20);
    assert_eq!(stats.bytes, std::fs::metadata(&path).unwrap().len());
    validate(&path).unwrap();

    let back = read_recording(&path).unwrap();
    assert_eq!(back.imu.len(), s.imu.len());
    for (a, b) in back.imu.iter().zip(&s.imu) {
        assert_eq!(a.t_ns, b.t_ns);
        assert_eq!((bits(a.gyro), bits(a.accel)), (bits(b.gyro), bits(b.accel)));
    }
    assert_eq!(back.ground_truth.len(), s.ground_truth.len());
    for (a, b) in back.ground_truth.iter().zip(&s.ground_truth) {
        assert_eq!(a.t_ns, b.t_ns);
        assert_eq!(
            (bits(a.position), bits(a.orientation_wxyz)),
            (bits(b.position), bits(b.orientation_wxyz))
        );
        assert_eq!(a.velocity.map(bits), b.velocity.map(bits));
        assert_eq!(a.gyro_bias.map(bits), b.gyro_bias.map(bits));
        assert_eq!(a.accel_bias.map(bits), b.accel_bias.map(bits));
    }
    assert_eq!(back.sequence.as_deref(), Some("V9_99_synthetic"));
    assert_eq!(
        back.metadata_names,
        ["recording", "sensor/body", "sensor/imu0", "sensor/cam0", "sensor/cam1"]
    );
}

/// Asserts that every chunk holding `channel` is compressed with
/// `compression` (`""` = stored) and that there is at least one.
fn assert_chunk_compression(summary: &mcap::Summary, channel: u16, compression: &str) {
    let chunks: Vec<&str> = summary
        .chunk_indexes
        .iter()
        .filter(|c| c.message_index_offsets.contains_key(&channel))
        .map(|c| c.compression.as_str())
        .collect();
    assert!(!chunks.is_empty(), "no chunk holds channel {channel}");
    assert!(
        chunks.iter().all(|c| *c == compression),
        "channel {channel}: chunks {chunks:?}, expected {compression:?}"
    );
}

/// Every message of the file as (topic, log time, publish time, sequence, bytes).
fn all_messages(path: &Path) -> Vec<(String, u64, u64, u32, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.channel.topic.clone(), m.log_time, m.publish_time, m.sequence, m.data.into_owned())
        })
        .collect()
}

#[test]
fn images_come_back_byte_identical_with_header_fields() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let s = streams();
    write_recording(&path, &s);
    let images: Vec<_> = all_messages(&path).into_iter().filter(|m| m.0.ends_with("/image_raw")).collect();
    assert_eq!(images.len(), s.frames.len());
    for ((topic, log_time, publish_time, _, data), (camera, t_ns, png)) in images.iter().zip(&s.frames) {
        assert_eq!(topic, &format!("/{camera}/image_raw"));
        assert_eq!((*log_time, *publish_time), (*t_ns as u64, *t_ns as u64));
        let image = CompressedImage::decode(&data[..]).unwrap();
        assert_eq!(&image.data[..], &png[..]);
        assert_eq!((image.format.as_str(), image.frame_id.as_str()), ("png", camera.as_str()));
        assert_eq!(image.timestamp.unwrap().total_nanos(), *t_ns as u64);
    }
}

#[test]
fn header_and_summary_follow_the_viewer_conventions() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    write_recording(&path, &streams());
    let bytes = std::fs::read(&path).unwrap();
    let header = mcap::read::LinearReader::new(&bytes).unwrap().next().unwrap().unwrap();
    match header {
        mcap::records::Record::Header(h) => {
            assert_eq!(h.profile, "");
            assert_eq!(h.library, format!("kanodo {}", env!("CARGO_PKG_VERSION")));
        }
        other => panic!("first record is {other:?}"),
    }
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(summary.chunk_indexes.iter().all(|c| !c.message_index_offsets.is_empty()));
    // end_stream keeps IMU and image messages in different chunks.
    let imu = summary.channels.values().find(|c| c.topic == topics::IMU).unwrap().id;
    let cam = summary.channels.values().find(|c| c.topic == "/cam0/image_raw").unwrap().id;
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|c| !(c.message_index_offsets.contains_key(&imu)
                && c.message_index_offsets.contains_key(&cam)))
    );
    assert_chunk_compression(&summary, imu, "zstd");
    assert_chunk_compression(&summary, cam, "");
    let schema =
        |topic: &str| summary.channels.values().find(|c| c.topic == topic).unwrap().schema.clone().unwrap();
    assert_eq!(
        (schema(topics::IMU).name.as_str(), schema(topics::IMU).encoding.as_str()),
        ("sensor_msgs/msg/Imu", "ros2msg")
    );
    assert_eq!(schema(topics::GROUND_TRUTH_POSE).name, "foxglove.PoseInFrame");
    assert_eq!(schema(topics::TF).name, "foxglove.FrameTransforms");
    assert_eq!(schema(topics::GROUND_TRUTH_VELOCITY).name, "std_msgs/msg/Float64MultiArray");
    assert_eq!(schema("/cam1/image_raw").name, "foxglove.CompressedImage");
}

#[test]
fn info_lists_channels_time_range_and_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let s = streams();
    write_recording(&path, &s);
    let mut ann = Annotations::new();
    ann.attachment("summary.json", "application/json", T0, b"{}".to_vec());
    annotate(&path, &path, &[], &ann).unwrap();
    let file_info = info(&path).unwrap();
    let imu = file_info.channels.iter().find(|c| c.topic == topics::IMU).unwrap();
    assert_eq!(
        (imu.schema_name.as_str(), imu.message_encoding.as_str(), imu.message_count),
        ("sensor_msgs/msg/Imu", "cdr", 2000)
    );
    let last = s.imu.last().unwrap().t_ns;
    assert_eq!(file_info.time_range_ns, Some((T0 as u64, last as u64)));
    assert_eq!(file_info.attachment_names, ["summary.json"]);
    let text = file_info.to_string();
    let pose_line = text.lines().find(|l| l.trim_start().starts_with("/groundtruth/pose ")).unwrap();
    let columns: Vec<&str> = pose_line.split_whitespace().collect();
    assert_eq!(columns, ["/groundtruth/pose", "foxglove.PoseInFrame", "protobuf", "1000"]);
    assert!(text.contains("1403715273.262142976 .. "), "{text}");
    assert!(
        text.contains("metadata:    recording, sensor/body, sensor/imu0, sensor/cam0, sensor/cam1"),
        "{text}"
    );
    assert!(text.contains("attachments: summary.json"), "{text}");
    let imu_line = text.lines().find(|l| l.trim_start().starts_with("/imu0 ")).unwrap();
    assert!(imu_line.trim_end().ends_with(" 2000"), "{imu_line}");
}

#[test]
fn truncated_or_corrupt_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    write_recording(&path, &streams());
    let bytes = std::fs::read(&path).unwrap();

    let truncated = dir.path().join("truncated.mcap");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let error = format!("{:#}", read_recording(&truncated).unwrap_err());
    assert!(error.contains("truncated.mcap") && error.contains("truncated"), "{error}");
    assert!(validate(&truncated).is_err());
    assert!(info(&truncated).is_err());

    // Flip a byte inside the first chunk's compressed data.
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let chunk = &summary.chunk_indexes[0];
    let mut corrupt = bytes.clone();
    let at = (chunk.chunk_start_offset + chunk.chunk_length - 8) as usize;
    corrupt[at] ^= 0xff;
    let corrupt_path = dir.path().join("corrupt.mcap");
    std::fs::write(&corrupt_path, &corrupt).unwrap();
    let error = format!("{:#}", validate(&corrupt_path).unwrap_err());
    assert!(error.contains("corrupt.mcap"), "{error}");
    let error = format!("{:#}", read_recording(&corrupt_path).unwrap_err());
    assert!(error.contains("corrupt.mcap"), "{error}");
}

fn annotations(tag: f64) -> Annotations {
    let mut ann = Annotations::new();
    let prefix = if tag < 10.0 { "/kanodo/mlp" } else { "/kanodo/kan" };
    ann.scalars(
        &format!("{prefix}/dp"),
        (0..30).map(|i| (T0 + i * 1_000_000, vec![tag, i as f64, -tag])).collect(),
    );
    ann.poses(
        &format!("{prefix}/pose"),
        "world",
        (0..30).map(|i| (T0 + i * 1_000_000, [tag, 0.0, i as f64], [0.0, 0.0, 0.0, 1.0])).collect(),
    );
    ann.path(
        &format!("{prefix}/path"),
        "world",
        T0,
        (0..30).map(|i| ([tag, i as f64, 0.0], [0.0, 0.0, 0.0, 1.0])).collect(),
    );
    ann.transforms(
        &format!("{prefix}/tf"),
        "world",
        &format!("{prefix}/body"),
        vec![(T0, [tag, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])],
    );
    ann.log_text(&format!("{prefix}/log"), T0, "kanodo", &format!("tag {tag}"));
    ann.attachment(
        &format!("{prefix}/summary.json"),
        "application/json",
        T0,
        format!("{{\"tag\": {tag}}}").into_bytes(),
    );
    ann.metadata(&format!("{prefix}/summary"), BTreeMap::from([("tag".to_string(), tag.to_string())]));
    ann
}

#[test]
fn annotate_replaces_by_prefix_and_keeps_originals_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    write_recording(&path, &streams());
    let original = all_messages(&path);
    let mlp = vec!["/kanodo/mlp/".to_string()];
    let kan = vec!["/kanodo/kan/".to_string()];

    annotate(&path, &path, &mlp, &annotations(1.0)).unwrap();
    annotate(&path, &path, &kan, &annotations(20.0)).unwrap();
    annotate(&path, &path, &mlp, &annotations(2.0)).unwrap();
    validate(&path).unwrap();

    let after = all_messages(&path);
    let originals: Vec<_> = after.iter().filter(|m| !m.0.starts_with("/kanodo/")).cloned().collect();
    assert_eq!(originals, original);
    let on = |topic: &str| after.iter().filter(|m| m.0 == topic).count();
    assert_eq!((on("/kanodo/mlp/dp"), on("/kanodo/kan/dp")), (30, 30));
    assert_eq!(
        (on("/kanodo/mlp/path"), on("/kanodo/mlp/path_points"), on("/kanodo/mlp/tf"), on("/kanodo/mlp/log")),
        (1, 1, 1, 1)
    );
    let dp: kanodo_cdr_check::Array =
        cdr::deserialize(&after.iter().find(|m| m.0 == "/kanodo/mlp/dp").unwrap().4).unwrap();
    assert_eq!(dp.data, [2.0, 0.0, -2.0]);

    let file_info = info(&path).unwrap();
    let mut attachments = file_info.attachment_names.clone();
    attachments.sort();
    assert_eq!(attachments, ["/kanodo/kan/summary.json", "/kanodo/mlp/summary.json"]);
    assert_eq!(file_info.metadata_names.iter().filter(|n| n.starts_with("/kanodo/")).count(), 2);
    // Copied chunks keep their compression: images stored, IMU zstd.
    let summary = mcap::Summary::read(&std::fs::read(&path).unwrap()).unwrap().unwrap();
    let channel_id = |topic: &str| summary.channels.values().find(|c| c.topic == topic).unwrap().id;
    assert_chunk_compression(&summary, channel_id(topics::IMU), "zstd");
    assert_chunk_compression(&summary, channel_id("/cam0/image_raw"), "");
    assert_chunk_compression(&summary, channel_id("/kanodo/mlp/dp"), "zstd");
    // The read-back path is unaffected.
    assert_eq!(read_recording(&path).unwrap().imu.len(), 2000);
    // Nothing but the file itself is left in the folder.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

/// Just enough of Float64MultiArray to check values that annotate wrote.
mod kanodo_cdr_check {
    #[derive(serde::Deserialize)]
    pub struct Dimension {
        pub _label: String,
        pub _size: u32,
        pub _stride: u32,
    }
    #[derive(serde::Deserialize)]
    pub struct Array {
        pub _dim: Vec<Dimension>,
        pub _data_offset: u32,
        pub data: Vec<f64>,
    }
}

#[test]
fn annotate_on_a_truncated_file_errors_and_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    write_recording(&path, &streams());
    let mut bytes = std::fs::read(&path).unwrap();
    bytes.truncate(bytes.len() - 100);
    std::fs::write(&path, &bytes).unwrap();
    let error = format!(
        "{:#}",
        annotate(&path, &path, &["/kanodo/mlp/".to_string()], &annotations(1.0)).unwrap_err()
    );
    assert!(error.contains("run.mcap"), "{error}");
    assert_eq!(std::fs::read(&path).unwrap(), bytes);
    let other = dir.path().join("other.mcap");
    assert!(annotate(&path, &other, &[], &annotations(1.0)).is_err());
    assert!(!other.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

/// `schemas/` holds exactly the schemas the writer and annotate put into files.
/// Run with `KANODO_BLESS_SCHEMAS=1` to rewrite the protobuf descriptors after
/// a foxglove upgrade (and review the diff).
#[test]
fn schemas_folder_equals_what_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    write_recording(&path, &streams());
    annotate(&path, &path, &[], &annotations(1.0)).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas");
    let bless = std::env::var_os("KANODO_BLESS_SCHEMAS").is_some();
    let mut expected_files: Vec<PathBuf> = Vec::new();
    for schema in summary.schemas.values() {
        let file = match schema.encoding.as_str() {
            "ros2msg" => root.join("ros2").join(format!("{}.msg", schema.name)),
            "protobuf" => root.join("foxglove").join(format!("{}.bin", schema.name)),
            other => panic!("unexpected schema encoding {other}"),
        };
        if bless && schema.encoding == "protobuf" {
            std::fs::write(&file, &schema.data).unwrap();
        }
        let on_disk = std::fs::read(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        assert!(
            on_disk == schema.data.as_ref(),
            "{} differs from the schema written for {}",
            file.display(),
            schema.name
        );
        expected_files.push(file);
    }
    expected_files.sort();
    expected_files.dedup();
    let mut on_disk = Vec::new();
    for sub in ["ros2/sensor_msgs/msg", "ros2/std_msgs/msg", "foxglove"] {
        for entry in std::fs::read_dir(root.join(sub)).unwrap() {
            let p = entry.unwrap().path();
            if p.extension().is_some_and(|e| e == "msg" || e == "bin") {
                on_disk.push(p);
            }
        }
    }
    on_disk.sort();
    assert_eq!(on_disk, expected_files, "schemas/ has files no written schema uses, or misses some");
}
