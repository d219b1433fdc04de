//! Writing results back into a recording: a copy of the file with one set of
//! topics replaced, renamed over the destination only once complete.

use super::reader::{kept_in_file_order, McapFile};
use super::schemas::{float64_array, foxglove_pose, foxglove_time, log_time, FLOAT64_MULTI_ARRAY_SCHEMA};
use super::sink::{ChunkCompression, McapSink};
use super::writer::frame_transform;
use super::PATH_POINTS_SUFFIX;
use crate::atomic::AtomicOutput;
use crate::interrupt;
use anyhow::{bail, Context, Result};
use foxglove::schemas::{
    log::Level, packed_element_field::NumericType, FrameTransforms, Log, PackedElementField, PointCloud,
    PoseInFrame, PosesInFrame,
};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

type Position = [f64; 3];
/// x-first quaternion, as Foxglove stores it.
type OrientationXyzw = [f64; 4];

#[derive(Debug, Clone, PartialEq)]
enum Annotation {
    Scalars {
        topic: String,
        samples: Vec<(i64, Vec<f64>)>,
    },
    Poses {
        topic: String,
        frame_id: String,
        poses: Vec<(i64, Position, OrientationXyzw)>,
    },
    Path {
        topic: String,
        frame_id: String,
        t_ns: i64,
        poses: Vec<(Position, OrientationXyzw)>,
    },
    Transforms {
        topic: String,
        parent: String,
        child: String,
        transforms: Vec<(i64, Position, OrientationXyzw)>,
    },
    LogText {
        topic: String,
        t_ns: i64,
        name: String,
        text: String,
    },
}

#[derive(Debug, Clone, PartialEq)]
struct PendingAttachment {
    name: String,
    media_type: String,
    t_ns: i64,
    data: Vec<u8>,
}

/// Results to add to a file, collected first and written by [`annotate`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Annotations {
    messages: Vec<Annotation>,
    attachments: Vec<PendingAttachment>,
    metadata: Vec<mcap::records::Metadata>,
    /// Names of attachments and metadata records of the file to drop.
    dropped_records: BTreeSet<String>,
}

impl Annotations {
    pub fn new() -> Self {
        Self::default()
    }

    /// One `std_msgs/msg/Float64MultiArray` per sample (plottable series).
    pub fn scalars(&mut self, topic: &str, samples: Vec<(i64, Vec<f64>)>) {
        self.messages.push(Annotation::Scalars { topic: topic.to_string(), samples });
    }

    /// One `foxglove.PoseInFrame` per sample.
    pub fn poses(&mut self, topic: &str, frame_id: &str, poses: Vec<(i64, Position, OrientationXyzw)>) {
        self.messages.push(Annotation::Poses {
            topic: topic.to_string(),
            frame_id: frame_id.to_string(),
            poses,
        });
    }

    /// A whole trajectory at `t_ns`: one `foxglove.PosesInFrame` on `topic`,
    /// and the positions as a `foxglove.PointCloud` (x, y, z float32) on
    /// `<topic>` + [`PATH_POINTS_SUFFIX`], which Rerun draws as points without any setup.
    pub fn path(&mut self, topic: &str, frame_id: &str, t_ns: i64, poses: Vec<(Position, OrientationXyzw)>) {
        self.messages.push(Annotation::Path {
            topic: topic.to_string(),
            frame_id: frame_id.to_string(),
            t_ns,
            poses,
        });
    }

    /// One `foxglove.FrameTransforms` (parent -> child) per sample.
    pub fn transforms(
        &mut self,
        topic: &str,
        parent: &str,
        child: &str,
        transforms: Vec<(i64, Position, OrientationXyzw)>,
    ) {
        self.messages.push(Annotation::Transforms {
            topic: topic.to_string(),
            parent: parent.to_string(),
            child: child.to_string(),
            transforms,
        });
    }

    /// One `foxglove.Log` message at info level.
    pub fn log_text(&mut self, topic: &str, t_ns: i64, name: &str, text: &str) {
        self.messages.push(Annotation::LogText {
            topic: topic.to_string(),
            t_ns,
            name: name.to_string(),
            text: text.to_string(),
        });
    }

    /// An attachment; one of the same name already in the file is replaced.
    pub fn attachment(&mut self, name: &str, media_type: &str, t_ns: i64, data: Vec<u8>) {
        self.attachments.push(PendingAttachment {
            name: name.to_string(),
            media_type: media_type.to_string(),
            t_ns,
            data,
        });
    }

    /// Drops the file's attachment and metadata record of this name, if any
    /// (the record of results whose topics are replaced).
    pub fn drop_record(&mut self, name: &str) {
        self.dropped_records.insert(name.to_string());
    }

    /// A metadata record; one of the same name already in the file is replaced.
    pub fn metadata(&mut self, name: &str, map: BTreeMap<String, String>) {
        self.metadata.push(mcap::records::Metadata { name: name.to_string(), metadata: map });
    }

    /// Writes every message annotation through `sink`, each on its own chunks.
    fn write_messages(&self, sink: &mut McapSink) -> Result<()> {
        for annotation in &self.messages {
            match annotation {
                Annotation::Scalars { topic, samples } => {
                    for (t_ns, values) in samples {
                        interrupt::check()?;
                        sink.write_cdr(
                            topic,
                            *t_ns,
                            &FLOAT64_MULTI_ARRAY_SCHEMA,
                            &float64_array(values.clone())?,
                        )?;
                    }
                }
                Annotation::Poses { topic, frame_id, poses } => {
                    for (t_ns, position, orientation) in poses {
                        interrupt::check()?;
                        let message = PoseInFrame {
                            timestamp: Some(foxglove_time(*t_ns)?),
                            frame_id: frame_id.clone(),
                            pose: Some(foxglove_pose(*position, *orientation)),
                        };
                        sink.write_protobuf(topic, *t_ns, &message)?;
                    }
                }
                Annotation::Path { topic, frame_id, t_ns, poses } => {
                    interrupt::check()?;
                    let timestamp = Some(foxglove_time(*t_ns)?);
                    let path = PosesInFrame {
                        timestamp,
                        frame_id: frame_id.clone(),
                        poses: poses.iter().map(|(p, q)| foxglove_pose(*p, *q)).collect(),
                    };
                    sink.write_protobuf(topic, *t_ns, &path)?;
                    sink.write_protobuf(
                        &format!("{topic}{PATH_POINTS_SUFFIX}"),
                        *t_ns,
                        &point_cloud(timestamp, frame_id, poses),
                    )?;
                }
                Annotation::Transforms { topic, parent, child, transforms } => {
                    for (t_ns, translation, rotation) in transforms {
                        interrupt::check()?;
                        let message = FrameTransforms {
                            transforms: vec![frame_transform(*t_ns, parent, child, *translation, *rotation)?],
                        };
                        sink.write_protobuf(topic, *t_ns, &message)?;
                    }
                }
                Annotation::LogText { topic, t_ns, name, text } => {
                    interrupt::check()?;
                    let message = Log {
                        timestamp: Some(foxglove_time(*t_ns)?),
                        level: Level::Info as i32,
                        message: text.clone(),
                        name: name.clone(),
                        file: String::new(),
                        line: 0,
                    };
                    sink.write_protobuf(topic, *t_ns, &message)?;
                }
            }
            sink.end_chunk()?;
        }
        Ok(())
    }
}

/// Positions as packed little-endian float32 x, y, z; float32 is what
/// viewers draw and is precise to well under a millimetre at room scale.
fn point_cloud(
    timestamp: Option<foxglove::schemas::Timestamp>,
    frame_id: &str,
    poses: &[(Position, OrientationXyzw)],
) -> PointCloud {
    let mut data = Vec::with_capacity(poses.len() * 12);
    for (position, _) in poses {
        for value in position {
            data.extend_from_slice(&(*value as f32).to_le_bytes());
        }
    }
    let field = |name: &str, offset| PackedElementField {
        name: name.to_string(),
        offset,
        r#type: NumericType::Float32 as i32,
    };
    PointCloud {
        timestamp,
        frame_id: frame_id.to_string(),
        pose: Some(foxglove_pose([0.0; 3], [0.0, 0.0, 0.0, 1.0])),
        point_stride: 12,
        fields: vec![field("x", 0), field("y", 4), field("z", 8)],
        data: data.into(),
    }
}

/// Copies `input` to `output` (which may be the same path) with every message
/// on a topic starting with one of `replace_prefixes`, and every attachment
/// and metadata record named like a new or dropped one, dropped, then adds
/// `annotations`.
/// Kept messages keep their bytes, timestamps, sequence numbers, channel and
/// schema ids, and their chunk grouping.
///
/// Atomic: the copy is written to a temporary file beside `output` and renamed
/// over it only when complete and synced; on any error or Ctrl-C (polled
/// between messages) the temporary file is deleted and nothing changes.
pub fn annotate(
    input: &Path,
    output: &Path,
    replace_prefixes: &[String],
    annotations: &Annotations,
) -> Result<()> {
    let mut source = McapFile::open(input)?;
    let destination = AtomicOutput::new(output)?;
    let mut sink = McapSink::create(destination.temp_path())?;
    let replaced = |topic: &str| replace_prefixes.iter().any(|prefix| topic.starts_with(prefix.as_str()));
    copy_channels(&source, &mut sink, &replaced)?;
    copy_records(&mut source, &mut sink, annotations)?;
    copy_messages(&mut source, &mut sink, &replaced)?;
    write_annotations(&mut sink, annotations)?;
    interrupt::check()?;
    drop(sink.finish()?);
    destination.commit()
}

/// The source's schemas and channels not `replaced`, under their original
/// ids; copied image channels stay stored, everything else zstd.
fn copy_channels(source: &McapFile, sink: &mut McapSink, replaced: &dyn Fn(&str) -> bool) -> Result<()> {
    let input = &source.path;
    let mut kept_channels: Vec<_> =
        source.summary.channels.values().filter(|c| !replaced(&c.topic)).cloned().collect();
    kept_channels.sort_by_key(|c| c.id);
    for channel in &kept_channels {
        let (schema_id, compression) = match &channel.schema {
            Some(schema) => (
                sink.add_schema_with_id(schema.id, &schema.name, &schema.encoding, &schema.data)
                    .with_context(|| format!("copying schema {} of {}", schema.name, input.display()))?,
                ChunkCompression::for_schema(&schema.name),
            ),
            None => (0, ChunkCompression::Zstd),
        };
        sink.add_channel_with_id(
            channel.id,
            schema_id,
            &channel.topic,
            &channel.message_encoding,
            &channel.metadata,
            compression,
        )
        .with_context(|| format!("copying channel {} of {}", channel.topic, input.display()))?;
    }
    Ok(())
}

/// The source's metadata records and attachments, in file order, but those
/// the annotations write anew or drop.
fn copy_records(source: &mut McapFile, sink: &mut McapSink, annotations: &Annotations) -> Result<()> {
    let dropped = annotations.dropped_records.iter().map(String::as_str);
    let new_metadata: BTreeSet<&str> =
        annotations.metadata.iter().map(|m| m.name.as_str()).chain(dropped.clone()).collect();
    for index in &kept_in_file_order(&source.summary.metadata_indexes, &new_metadata) {
        interrupt::check()?;
        let metadata = source.metadata(index)?;
        sink.write_metadata(&metadata).with_context(|| format!("copying metadata {}", index.name))?;
    }
    let new_attachments: BTreeSet<&str> =
        annotations.attachments.iter().map(|a| a.name.as_str()).chain(dropped).collect();
    for index in &kept_in_file_order(&source.summary.attachment_indexes, &new_attachments) {
        interrupt::check()?;
        let attachment = source.attachment(index)?;
        sink.attach(&attachment).with_context(|| format!("copying attachment {}", index.name))?;
    }
    Ok(())
}

/// Every message not `replaced`, byte for byte in the source's chunk
/// grouping (so streams stay in separate chunks); refuses a file whose
/// chunk indexes reach fewer messages than its statistics count.
fn copy_messages(source: &mut McapFile, sink: &mut McapSink, replaced: &dyn Fn(&str) -> bool) -> Result<()> {
    let mut seen_messages = 0u64;
    let mut current_chunk = 0;
    source.for_each_message(None, |channel, header, data, chunk| {
        interrupt::check()?;
        seen_messages += 1;
        if replaced(&channel.topic) {
            return Ok(());
        }
        if chunk != current_chunk {
            sink.end_chunk()?;
            current_chunk = chunk;
        }
        sink.write_copied_message(header, data)
            .with_context(|| format!("copying a message on {}", channel.topic))
    })?;
    let indexed_messages = source.summary.stats.as_ref().map_or(0, |stats| stats.message_count);
    if seen_messages != indexed_messages {
        bail!("{}: its statistics count {indexed_messages} messages but its chunk indexes reach {seen_messages}; annotate needs a fully indexed file", source.path.display());
    }
    sink.end_chunk()
}

/// The annotations' messages, metadata records and attachments.
fn write_annotations(sink: &mut McapSink, annotations: &Annotations) -> Result<()> {
    annotations.write_messages(sink)?;
    for metadata in &annotations.metadata {
        sink.write_metadata(metadata).with_context(|| format!("writing metadata {}", metadata.name))?;
    }
    for attachment in &annotations.attachments {
        let time = log_time(attachment.t_ns).with_context(|| format!("attachment {}", attachment.name))?;
        let record = mcap::Attachment {
            log_time: time,
            create_time: time,
            name: attachment.name.clone(),
            media_type: attachment.media_type.clone(),
            data: std::borrow::Cow::Borrowed(&attachment.data),
        };
        sink.attach(&record).with_context(|| format!("writing attachment {}", attachment.name))?;
    }
    Ok(())
}
