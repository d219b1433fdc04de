//! MCAP files: writing a recording's typed streams, reading them back through
//! the summary's indexes, describing a file, and annotating it atomically.
//!
//! Encodings follow what both Foxglove and Rerun understand (checked by
//! `tests/viewers.rs` and `tests/foxglove_decode.rs`): IMU and plain float vectors as ROS 2 messages in CDR,
//! poses, frame trees, images and logs as Foxglove protobuf messages. Every
//! schema written into a file also lives in `schemas/` at the crate root.
//!
//! ```no_run
//! # fn main() -> anyhow::Result<()> {
//! use kanodo::log::{read_recording, LogWriter};
//! use kanodo::recording::ImuSample;
//! let path = std::path::Path::new("out.mcap");
//! let mut writer = LogWriter::create(path)?;
//! writer.write_imu(&ImuSample { t_ns: 1_403_715_273_262_142_976, gyro: [0.0; 3], accel: [0.0, 0.0, 9.81] })?;
//! writer.end_stream()?;
//! let stats = writer.finish()?;
//! println!("{} messages", stats.messages());
//! let back = read_recording(path)?;
//! assert_eq!(back.imu.len(), 1);
//! # Ok(())
//! # }
//! ```
//!
//! Log time, publish time and the message's own stamp are always the sample's
//! integer nanosecond timestamp.

mod annotate;
mod decompress;
mod foreign;
mod info;
mod json;
mod reader;
mod schemas;
mod sink;
mod writer;

pub use annotate::{annotate, Annotations};
pub use foreign::{
    read_imu_recording_from, read_recording_from, Candidate, Encoding, ImuToBody, ImuType, InputTopics,
    PoseType,
};
pub use info::{info, ChannelInfo, FileInfo};
pub use reader::{
    kind_of_content, read_attachment, read_images, read_messages, read_metadata, read_pose_attitudes,
    read_poses, read_recording, read_series, read_series_of, validate, LoggedFrame, LoggedRecording,
    StampedPose,
};
pub use writer::{LogWriter, WriteStats};

/// Topic names written by [`LogWriter`] and read back by [`read_recording`].
pub mod topics {
    pub const IMU: &str = "/imu0";
    pub const GROUND_TRUTH_POSE: &str = "/groundtruth/pose";
    pub const GROUND_TRUTH_VELOCITY: &str = "/groundtruth/velocity";
    pub const GROUND_TRUTH_GYRO_BIAS: &str = "/groundtruth/gyro_bias";
    pub const GROUND_TRUTH_ACCEL_BIAS: &str = "/groundtruth/accel_bias";
    pub const TF: &str = "/tf";
    pub const TF_STATIC: &str = "/tf_static";
    pub const VICON_POSE: &str = "/vicon0/pose";
    pub const LEICA_POSITION: &str = "/leica0/position";
}

/// Frame names of the frame tree.
pub mod frames {
    /// The ground-truth world frame R.
    pub const WORLD: &str = "world";
    /// The body frame B of the vehicle.
    pub const BODY: &str = "body";
    /// The IMU's sensor frame S, also the `frame_id` of IMU messages.
    pub const IMU: &str = "imu0";
}

/// [`Annotations::path`] writes a path's points on its topic followed by this suffix.
pub const PATH_POINTS_SUFFIX: &str = "_points";

/// Camera topics are `/<camera>` followed by this suffix.
pub const IMAGE_TOPIC_SUFFIX: &str = "/image_raw";
/// A camera's calibration topic is `/<camera>` followed by this suffix.
pub const CAMERA_CALIBRATION_TOPIC_SUFFIX: &str = "/camera_info";

/// Name of the metadata record that [`LogWriter::write_recording_info`] writes.
pub const RECORDING_METADATA: &str = "recording";
/// Prefix of the metadata records that [`LogWriter::write_sensor_configs`] writes.
pub const SENSOR_METADATA_PREFIX: &str = "sensor/";
