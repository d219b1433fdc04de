//! `LogWriter`: a recording's typed streams into an indexed MCAP file.

use super::schemas::{
    float64_array, foxglove_pose, foxglove_time, ros_time, wxyz_to_xyzw, RosHeader, RosImu, RosQuaternion,
    RosVector3, FLOAT64_MULTI_ARRAY_SCHEMA, IMU_SCHEMA, NO_ORIENTATION_COVARIANCE,
};
use super::sink::{ChunkCompression, McapSink};
use super::{
    frames, topics, CAMERA_CALIBRATION_TOPIC_SUFFIX, IMAGE_TOPIC_SUFFIX, RECORDING_METADATA,
    SENSOR_METADATA_PREFIX,
};
use crate::recording::FileSpan;
use crate::recording::{
    GroundTruthSample, ImuSample, LensDistortion, PinholeCamera, PoseSample, PositionSample, SampledImuNoise,
    SensorConfig,
};
use anyhow::{bail, Context, Result};
use foxglove::schemas::{
    CameraCalibration, CompressedImage, FrameTransform, FrameTransforms, PoseInFrame, Quaternion, Vector3,
};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use std::collections::BTreeMap;
use std::path::Path;

/// Streams typed samples into an MCAP file. Each `write_*` appends one sample;
/// call [`LogWriter::end_stream`] between streams so each stream's chunks stay
/// separate, and [`LogWriter::finish`] to write the summary.
pub struct LogWriter {
    sink: McapSink,
    /// The IMU message with everything that never changes filled in once.
    imu_message: RosImu,
    image_topics: BTreeMap<String, String>,
}

/// What [`LogWriter::finish`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteStats {
    /// Messages per topic.
    pub messages_per_topic: BTreeMap<String, u64>,
    /// Size of the finished file.
    pub bytes: u64,
}

impl WriteStats {
    /// All messages written.
    pub fn messages(&self) -> u64 {
        self.messages_per_topic.values().sum()
    }
}

impl LogWriter {
    /// Creates (or truncates) the MCAP file at `path`; the caller handles
    /// writing to a temporary file and renaming.
    pub fn create(path: &Path) -> Result<Self> {
        Ok(Self {
            sink: McapSink::create(path)?,
            imu_message: RosImu {
                header: RosHeader { stamp: ros_time(0)?, frame_id: frames::IMU.to_string() },
                // EuRoC's IMU has no orientation estimate.
                orientation: RosQuaternion::IDENTITY,
                orientation_covariance: NO_ORIENTATION_COVARIANCE,
                angular_velocity: RosVector3::from_array([0.0; 3]),
                angular_velocity_covariance: [0.0; 9],
                linear_acceleration: RosVector3::from_array([0.0; 3]),
                linear_acceleration_covariance: [0.0; 9],
            },
            image_topics: BTreeMap::new(),
        })
    }

    /// Gives every later `/imu0` message the per-sample noise of `noise` as
    /// diagonal angular-velocity and linear-acceleration covariances (zero,
    /// ROS's "unknown", until then).
    pub fn set_imu_noise(&mut self, noise: &SampledImuNoise) {
        self.imu_message.angular_velocity_covariance = diagonal(noise.gyro_variance());
        self.imu_message.linear_acceleration_covariance = diagonal(noise.accel_variance());
    }

    /// `/imu0` as `sensor_msgs/msg/Imu`, frame `imu0`, stamp = log time.
    pub fn write_imu(&mut self, sample: &ImuSample) -> Result<()> {
        self.imu_message.header.stamp = ros_time(sample.t_ns)?;
        self.imu_message.angular_velocity = RosVector3::from_array(sample.gyro);
        self.imu_message.linear_acceleration = RosVector3::from_array(sample.accel);
        self.sink.write_cdr(topics::IMU, sample.t_ns, &IMU_SCHEMA, &self.imu_message)
    }

    /// The body pose in the world frame as `/groundtruth/pose` and as the
    /// `/tf` transform world -> body, plus velocity and biases as
    /// Float64MultiArray [x, y, z] when the sample has them.
    pub fn write_ground_truth(&mut self, sample: &GroundTruthSample) -> Result<()> {
        let orientation = wxyz_to_xyzw(sample.orientation_wxyz);
        self.write_pose(topics::GROUND_TRUTH_POSE, sample.t_ns, sample.position, orientation)?;
        let transform =
            frame_transform(sample.t_ns, frames::WORLD, frames::BODY, sample.position, orientation)?;
        self.sink.write_protobuf(
            topics::TF,
            sample.t_ns,
            &FrameTransforms { transforms: vec![transform] },
        )?;
        let vectors = [
            (topics::GROUND_TRUTH_VELOCITY, sample.velocity),
            (topics::GROUND_TRUTH_GYRO_BIAS, sample.gyro_bias),
            (topics::GROUND_TRUTH_ACCEL_BIAS, sample.accel_bias),
        ];
        for (topic, vector) in vectors {
            if let Some(v) = vector {
                self.sink.write_cdr(
                    topic,
                    sample.t_ns,
                    &FLOAT64_MULTI_ARRAY_SCHEMA,
                    &float64_array(v.to_vec())?,
                )?;
            }
        }
        Ok(())
    }

    /// `/vicon0/pose` as PoseInFrame in the world frame.
    pub fn write_vicon(&mut self, sample: &PoseSample) -> Result<()> {
        self.write_pose(
            topics::VICON_POSE,
            sample.t_ns,
            sample.position,
            wxyz_to_xyzw(sample.orientation_wxyz),
        )
    }

    /// `/leica0/position` as PoseInFrame in the world frame. A laser tracker
    /// measures no orientation; the pose carries the identity so both viewers
    /// can place it, and readers must ignore it.
    pub fn write_leica(&mut self, sample: &PositionSample) -> Result<()> {
        self.write_pose(topics::LEICA_POSITION, sample.t_ns, sample.position, [0.0, 0.0, 0.0, 1.0])
    }

    fn write_pose(
        &mut self,
        topic: &str,
        t_ns: i64,
        position: [f64; 3],
        orientation_xyzw: [f64; 4],
    ) -> Result<()> {
        let message = PoseInFrame {
            timestamp: Some(foxglove_time(t_ns)?),
            frame_id: frames::WORLD.to_string(),
            pose: Some(foxglove_pose(position, orientation_xyzw)),
        };
        self.sink.write_protobuf(topic, t_ns, &message)
    }

    /// `/<camera>/image_raw` as CompressedImage, format png, frame `<camera>`;
    /// the PNG bytes go in as given, never re-encoded. `span` says where they
    /// sit verbatim in a file, so they can be copied from there file to file
    /// (see `McapSink::write_protobuf_with_bytes`).
    pub fn write_frame(
        &mut self,
        camera: &str,
        t_ns: i64,
        png: &[u8],
        span: Option<&FileSpan>,
    ) -> Result<()> {
        if !self.image_topics.contains_key(camera) {
            let topic = format!("/{camera}{IMAGE_TOPIC_SUFFIX}");
            // PNG is compressed already: zstd would cost 2-3x the time to save ~5%.
            self.sink.set_topic_compression(&topic, ChunkCompression::Stored);
            self.image_topics.insert(camera.to_string(), topic);
        }
        // Inserted just above when it was missing.
        let topic = self.image_topics.get(camera).expect("image topic present");
        let header = CompressedImage {
            timestamp: Some(foxglove_time(t_ns)?),
            frame_id: camera.to_string(),
            data: Default::default(),
            format: "png".to_string(),
        };
        // Field 2 of foxglove.CompressedImage is `data`.
        self.sink.write_protobuf_with_bytes(topic, t_ns, &header, 2, png, span)
    }

    /// `/<camera>/camera_info` as CameraCalibration at `t_ns`, in the
    /// camera's frame of `/tf_static`: K from the intrinsics, radial-tangential
    /// distortion as `plumb_bob` (k1, k2, p1, p2, k3 = 0), equidistant as
    /// `kannala_brandt`, R the identity and P = [K | 0] (a monocular camera).
    pub fn write_camera_calibration(&mut self, camera: &PinholeCamera, t_ns: i64) -> Result<()> {
        let [fx, fy] = camera.focal_px;
        let [cx, cy] = camera.principal_point_px;
        let (distortion_model, d) = match camera.distortion {
            LensDistortion::RadialTangential([k1, k2, p1, p2]) => ("plumb_bob", vec![k1, k2, p1, p2, 0.0]),
            LensDistortion::Equidistant(k) => ("kannala_brandt", k.to_vec()),
        };
        let message = CameraCalibration {
            timestamp: Some(foxglove_time(t_ns)?),
            frame_id: camera.camera.clone(),
            width: camera.width,
            height: camera.height,
            distortion_model: distortion_model.to_string(),
            d,
            k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        };
        let topic = format!("/{}{CAMERA_CALIBRATION_TOPIC_SUFFIX}", camera.camera);
        self.sink.write_protobuf(&topic, t_ns, &message)
    }

    /// One metadata record per config (`sensor/<name>`: the yaml text under
    /// `yaml` plus the parsed fields), and the static frame tree on
    /// `/tf_static` at `t_ns`: body -> each sensor with a T_BS.
    pub fn write_sensor_configs(&mut self, configs: &[SensorConfig], t_ns: i64) -> Result<()> {
        let mut transforms = Vec::new();
        for config in configs {
            let mut metadata = BTreeMap::new();
            for (key, value) in &config.fields {
                if key == "yaml" {
                    bail!("sensor config {}: a field named `yaml` would hide the verbatim text", config.name);
                }
                metadata.insert(key.clone(), value.clone());
            }
            metadata.insert("yaml".to_string(), config.yaml_text.clone());
            let name = format!("{SENSOR_METADATA_PREFIX}{}", config.name);
            self.sink.write_metadata(&mcap::records::Metadata { name, metadata })?;
            if let (Some(t_bs), true) = (config.t_bs, config.name != frames::BODY) {
                let (translation, rotation) =
                    split_transform(&t_bs).with_context(|| format!("T_BS of {}", config.name))?;
                transforms.push(frame_transform(t_ns, frames::BODY, &config.name, translation, rotation)?);
            }
        }
        if !transforms.is_empty() {
            self.sink.write_protobuf(topics::TF_STATIC, t_ns, &FrameTransforms { transforms })?;
        }
        Ok(())
    }

    /// The `recording` metadata record: the sequence name plus any other
    /// facts the caller wants kept (source, tool version).
    pub fn write_recording_info(&mut self, sequence: &str, extra: &BTreeMap<String, String>) -> Result<()> {
        let mut metadata = extra.clone();
        metadata.insert("sequence".to_string(), sequence.to_string());
        self.sink.write_metadata(&mcap::records::Metadata { name: RECORDING_METADATA.to_string(), metadata })
    }

    /// Closes the current chunk, so the next stream starts its own chunks
    /// and readers of one stream never decompress another's.
    pub fn end_stream(&mut self) -> Result<()> {
        self.sink.end_chunk()
    }

    /// Writes the summary (statistics, indexes, CRCs) and closes the file.
    pub fn finish(self) -> Result<WriteStats> {
        let path = self.sink.path().to_path_buf();
        let finished = self.sink.finish()?;
        let bytes = finished
            .output
            .metadata()
            .with_context(|| format!("reading the size of {}", path.display()))?
            .len();
        Ok(WriteStats { messages_per_topic: finished.messages_per_topic, bytes })
    }
}

/// A 3x3 row-major matrix with `value` on the diagonal.
fn diagonal(value: f64) -> [f64; 9] {
    [value, 0.0, 0.0, 0.0, value, 0.0, 0.0, 0.0, value]
}

pub(super) fn frame_transform(
    t_ns: i64,
    parent: &str,
    child: &str,
    translation: [f64; 3],
    rotation_xyzw: [f64; 4],
) -> Result<FrameTransform> {
    Ok(FrameTransform {
        timestamp: Some(foxglove_time(t_ns)?),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(Vector3 { x: translation[0], y: translation[1], z: translation[2] }),
        rotation: Some(Quaternion {
            x: rotation_xyzw[0],
            y: rotation_xyzw[1],
            z: rotation_xyzw[2],
            w: rotation_xyzw[3],
        }),
    })
}

/// Translation and x-first quaternion of a row-major 4x4 rigid transform.
/// Calibrated rotations are orthonormal only to a few decimals, so the
/// nearest rotation is taken.
fn split_transform(t: &[f64; 16]) -> Result<([f64; 3], [f64; 4])> {
    if t.iter().any(|v| !v.is_finite()) {
        bail!("transform has a non-finite entry");
    }
    let m = Matrix3::new(t[0], t[1], t[2], t[4], t[5], t[6], t[8], t[9], t[10]);
    if m.determinant() <= 0.0 {
        bail!("transform's rotation part has determinant {} (not a rotation)", m.determinant());
    }
    let rotation = Rotation3::from_matrix_eps(&m, 1e-12, 100, Rotation3::identity());
    let q = UnitQuaternion::from_rotation_matrix(&rotation);
    Ok(([t[3], t[7], t[11]], [q.i, q.j, q.k, q.w]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_transform_recovers_a_rotation_about_z() {
        let (c, s) = (0.0_f64, 1.0_f64); // 90 degrees
        let t = [c, -s, 0.0, 1.0, s, c, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0, 0.0, 0.0, 0.0, 1.0];
        let (translation, q) = split_transform(&t).unwrap();
        assert_eq!(translation, [1.0, 2.0, 3.0]);
        let half = std::f64::consts::FRAC_1_SQRT_2;
        for (got, want) in q.iter().zip([0.0, 0.0, half, half]) {
            assert!((got - want).abs() < 1e-12, "{q:?}");
        }
        let mut mirrored = t;
        mirrored[10] = -1.0;
        assert!(split_transform(&mirrored).is_err());
    }
}
