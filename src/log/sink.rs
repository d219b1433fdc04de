//! The one place that turns typed messages into MCAP records: channels are
//! created on first use per topic, and one encode buffer is reused for every
//! message, so the per-message cost is a hash lookup, an encode and a copy.

use super::schemas::{log_time, SchemaSpec};
use anyhow::{Context, Result};
use mcap::records::MessageHeader;
use mcap::{WriteOptions, Writer};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Uncompressed chunk size: big enough for zstd to work well, small enough to
/// keep memory bounded and to let readers skip what they do not need.
const CHUNK_SIZE: u64 = 4 * 1024 * 1024;

/// The MCAP header's library field.
pub const LIBRARY: &str = concat!("kanodo ", env!("CARGO_PKG_VERSION"));

struct ChannelSlot {
    id: u16,
    next_sequence: u32,
}

pub struct McapSink {
    writer: Writer<BufWriter<File>>,
    channels: HashMap<String, ChannelSlot>,
    /// Reused for every message's encoding.
    buffer: Vec<u8>,
    path: PathBuf,
}

/// The finished file and what the writer counted.
pub struct Finished {
    pub file: File,
    pub summary: mcap::Summary,
}

impl McapSink {
    /// Starts an MCAP file on `file`; `path` is only used in error messages.
    pub fn new(file: File, path: &Path) -> Result<Self> {
        // The header profile stays empty: `ros2` would claim every channel is CDR.
        let options = WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(LIBRARY)
            .chunk_size(Some(CHUNK_SIZE))
            .emit_statistics(true)
            .emit_message_indexes(true)
            .emit_chunk_indexes(true)
            .emit_summary_offsets(true)
            .calculate_chunk_crcs(true)
            .calculate_data_section_crc(true)
            .calculate_summary_section_crc(true)
            .calculate_attachment_crcs(true);
        let writer = options
            .create(BufWriter::with_capacity(1 << 20, file))
            .with_context(|| format!("starting MCAP file {}", path.display()))?;
        Ok(Self {
            writer,
            channels: HashMap::new(),
            buffer: Vec::with_capacity(1 << 16),
            path: path.to_path_buf(),
        })
    }

    pub fn create(path: &Path) -> Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        Self::new(file, path)
    }

    /// The underlying writer, for copying records with their original ids.
    pub fn mcap(&mut self) -> &mut Writer<BufWriter<File>> {
        &mut self.writer
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Returns the slot of `topic`, adding schema and channel on first use.
    fn channel(
        &mut self,
        topic: &str,
        schema: impl FnOnce() -> Result<(String, String, Vec<u8>)>,
        message_encoding: &str,
    ) -> Result<&mut ChannelSlot> {
        if !self.channels.contains_key(topic) {
            let (name, encoding, data) = schema()?;
            let schema_id = self
                .writer
                .add_schema(&name, &encoding, &data)
                .with_context(|| format!("adding schema {name} to {}", self.path.display()))?;
            let id = self
                .writer
                .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())
                .with_context(|| format!("adding channel {topic} to {}", self.path.display()))?;
            self.channels.insert(
                topic.to_string(),
                ChannelSlot {
                    id,
                    next_sequence: 0,
                },
            );
        }
        // Inserted just above when it was missing.
        Ok(self.channels.get_mut(topic).expect("channel slot present"))
    }

    /// Writes `self.buffer` as one message on `topic`.
    fn write_buffer(
        &mut self,
        topic: &str,
        t_ns: i64,
        schema: impl FnOnce() -> Result<(String, String, Vec<u8>)>,
        message_encoding: &str,
    ) -> Result<()> {
        let time = log_time(t_ns).with_context(|| format!("message on {topic}"))?;
        let slot = self.channel(topic, schema, message_encoding)?;
        let header = MessageHeader {
            channel_id: slot.id,
            sequence: slot.next_sequence,
            log_time: time,
            publish_time: time,
        };
        slot.next_sequence = slot.next_sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(&header, &self.buffer)
            .with_context(|| {
                format!(
                    "writing a message on {topic} at {t_ns} ns to {}",
                    self.path.display()
                )
            })
    }

    /// Writes a Foxglove protobuf message.
    pub fn write_protobuf<T: foxglove::Encode>(
        &mut self,
        topic: &str,
        t_ns: i64,
        message: &T,
    ) -> Result<()> {
        self.encode_protobuf(topic, message)?;
        self.write_buffer(topic, t_ns, protobuf_schema::<T>, "protobuf")
    }

    /// Writes a Foxglove protobuf message whose bytes field `field_number` is
    /// left empty in `message` and appended here from `bytes`: protobuf
    /// accepts fields in any order, and this saves copying large payloads
    /// (images) into an owned `Bytes` first.
    pub fn write_protobuf_with_bytes<T: foxglove::Encode>(
        &mut self,
        topic: &str,
        t_ns: i64,
        message: &T,
        field_number: u32,
        bytes: &[u8],
    ) -> Result<()> {
        self.encode_protobuf(topic, message)?;
        append_bytes_field(&mut self.buffer, field_number, bytes);
        self.write_buffer(topic, t_ns, protobuf_schema::<T>, "protobuf")
    }

    fn encode_protobuf<T: foxglove::Encode>(&mut self, topic: &str, message: &T) -> Result<()> {
        self.buffer.clear();
        message
            .encode(&mut self.buffer)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("encoding a message on {topic}"))
    }

    /// Writes a ROS 2 message in CDR little-endian.
    pub fn write_cdr<T: serde::Serialize>(
        &mut self,
        topic: &str,
        t_ns: i64,
        spec: &SchemaSpec,
        message: &T,
    ) -> Result<()> {
        self.buffer.clear();
        cdr::serialize_into::<_, _, _, cdr::CdrLe>(&mut self.buffer, message, cdr::Infinite)
            .with_context(|| format!("encoding a message on {topic}"))?;
        let schema = || {
            Ok((
                spec.name.to_string(),
                spec.encoding.to_string(),
                spec.data.to_vec(),
            ))
        };
        self.write_buffer(topic, t_ns, schema, spec.message_encoding)
    }

    /// Closes the current chunk so the next messages start a new one.
    pub fn end_chunk(&mut self) -> Result<()> {
        self.writer
            .flush()
            .with_context(|| format!("closing a chunk of {}", self.path.display()))
    }

    /// Writes the summary and footer and flushes everything to the file.
    pub fn finish(mut self) -> Result<Finished> {
        let path = self.path.clone();
        let summary = self
            .writer
            .finish()
            .with_context(|| format!("finishing {}", path.display()))?;
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| format!("flushing {}", path.display()))?;
        Ok(Finished { file, summary })
    }
}

fn protobuf_schema<T: foxglove::Encode>() -> Result<(String, String, Vec<u8>)> {
    let schema = super::schemas::foxglove_schema::<T>()?;
    Ok((schema.name, schema.encoding, schema.data.into_owned()))
}

/// Appends a length-delimited protobuf field (wire type 2).
fn append_bytes_field(buffer: &mut Vec<u8>, field_number: u32, bytes: &[u8]) {
    push_varint(buffer, u64::from(field_number) << 3 | 2);
    push_varint(buffer, bytes.len() as u64);
    buffer.extend_from_slice(bytes);
}

fn push_varint(buffer: &mut Vec<u8>, mut value: u64) {
    while value >= 0x80 {
        buffer.push((value as u8) | 0x80);
        value >>= 7;
    }
    buffer.push(value as u8);
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::schemas::CompressedImage;
    use foxglove::Decode;

    #[test]
    fn appended_bytes_field_decodes_as_the_message_field() {
        let payload: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
        let message = CompressedImage {
            timestamp: None,
            frame_id: "cam0".into(),
            data: Default::default(),
            format: "png".into(),
        };
        let mut buffer = Vec::new();
        foxglove::Encode::encode(&message, &mut buffer).unwrap();
        append_bytes_field(&mut buffer, 2, &payload);
        let back = CompressedImage::decode(&buffer[..]).unwrap();
        assert_eq!(&back.data[..], &payload[..]);
        assert_eq!(back.frame_id, "cam0");
        assert_eq!(back.format, "png");
    }
}
