//! The one place that turns typed messages into MCAP records.
//!
//! The records are written here rather than through `mcap::Writer`, because
//! that writer fixes one compression for all chunks, and images need another
//! than the rest: PNG bytes do not compress (zstd saves ~5% at 2-3x the time),
//! IMU, ground truth and poses shrink ~3x. Each channel says how its chunks are
//! stored ([`ChunkCompression`]); a chunk only ever holds messages of one kind.
//!
//! Messages are encoded straight into the open chunk's buffer, so the
//! per-message cost is a hash lookup, an encode and no allocation; a stored
//! chunk's CRC is computed once and reused for the data-section CRC.
//!
//! Everything `mcap::Writer` gave is kept: empty profile, library field,
//! message indexes after each chunk, chunk, metadata and attachment indexes,
//! statistics, summary offsets and every CRC (chunk, attachment, data section,
//! summary).
//!
//! The sink writes into any [`SinkTarget`]: a file for the commands, a
//! `Vec<u8>` for tests that read the bytes straight back.

use super::schemas::{log_time, SchemaSpec};
use crate::recording::FileSpan;
use anyhow::{bail, Context, Result};
use binrw::{BinWrite, Endian};
use mcap::records::{self, op, MessageHeader, MessageIndexEntry};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Cursor, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// Uncompressed chunk size: big enough for zstd to work well, small enough to
/// keep memory bounded and to let readers skip what they do not need.
const CHUNK_SIZE: usize = 4 * 1024 * 1024;

/// Room for the message that takes a chunk past [`CHUNK_SIZE`] (a camera
/// frame is ~0.2 MB), so the chunk buffer does not double to 8 MiB.
const CHUNK_SLACK: usize = 1024 * 1024;

/// The MCAP header's library field.
pub const LIBRARY: &str = concat!("kanodo ", env!("CARGO_PKG_VERSION"));

/// Schemas whose messages carry an already-compressed payload (PNG, JPEG,
/// H.264), which zstd cannot shrink.
const PRECOMPRESSED_SCHEMAS: &[&str] = &["foxglove.CompressedImage", "foxglove.CompressedVideo"];

/// How the chunks of a channel are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChunkCompression {
    /// zstd: for ordinary messages, which shrink about 3x.
    Zstd,
    /// As they are: for payloads that are compressed already.
    Stored,
}

impl ChunkCompression {
    /// The Chunk record's `compression` field.
    fn name(self) -> &'static str {
        match self {
            ChunkCompression::Zstd => "zstd",
            ChunkCompression::Stored => "",
        }
    }

    /// [`ChunkCompression::Stored`] for the schemas of already-compressed
    /// payloads (`foxglove.CompressedImage`, ...), zstd for everything else.
    pub fn for_schema(schema_name: &str) -> Self {
        if PRECOMPRESSED_SCHEMAS.contains(&schema_name) {
            ChunkCompression::Stored
        } else {
            ChunkCompression::Zstd
        }
    }
}

struct ChannelSlot {
    record: records::Channel,
    compression: ChunkCompression,
    next_sequence: u32,
    message_count: u64,
    /// This channel's messages in the open chunk; emptied (capacity kept)
    /// when the chunk is written.
    index: Vec<MessageIndexEntry>,
}

#[derive(PartialEq, Eq, Hash)]
struct SchemaContent {
    name: String,
    encoding: String,
    data: Vec<u8>,
}

/// Bytes written between two requests to the kernel to start writing them
/// to disk (see [`Output::start_writeback`]).
const WRITEBACK_STEP: u64 = 16 << 20;

/// Where a [`McapSink`] writes. Any `Write` would do but for one thing a
/// file can do that memory cannot: start its writeback early.
///
/// Stored payloads ([`FileSpan`]s) are appended with `std::io::copy`, which
/// copies file to file in the kernel (`copy_file_range`) when the target is a
/// [`File`], and reads and writes through memory otherwise.
pub trait SinkTarget: Write {
    /// Asks the system to start writing `length` bytes at `offset` to
    /// storage, without waiting for it; nothing to do for memory.
    fn start_writeback(&self, _offset: u64, _length: u64) {}
}

impl SinkTarget for Vec<u8> {}

impl SinkTarget for File {
    fn start_writeback(&self, offset: u64, length: u64) {
        #[cfg(target_os = "linux")]
        {
            use std::os::fd::AsRawFd;
            // SAFETY: a plain system call on a file descriptor we own; it
            // reads no memory of ours. A failure only means the data is
            // written later, at the fsync, so its result is not needed.
            unsafe {
                libc::sync_file_range(
                    self.as_raw_fd(),
                    offset as libc::off64_t,
                    length as libc::off64_t,
                    libc::SYNC_FILE_RANGE_WRITE,
                )
            };
        }
        #[cfg(not(target_os = "linux"))]
        let _ = (offset, length);
    }
}

/// The target, its write position, and the CRC of everything written since
/// the last [`Output::take_crc`].
struct Output<W: SinkTarget> {
    file: BufWriter<W>,
    position: u64,
    crc: crc32fast::Hasher,
    /// Offset up to which writeback has been started.
    writeback_from: u64,
}

impl<W: SinkTarget> Output<W> {
    fn new(target: W) -> Self {
        Output {
            file: BufWriter::with_capacity(1 << 20, target),
            position: 0,
            crc: crc32fast::Hasher::new(),
            writeback_from: 0,
        }
    }

    /// Asks the kernel to start writing what it holds of the file to disk,
    /// every [`WRITEBACK_STEP`] bytes, without waiting for it. Otherwise
    /// the whole output (a GB with images) sits dirty in the page cache until
    /// the fsync before the rename, which then writes all of it while
    /// nothing else runs; started early, the disk works while we convert.
    /// Durability is unchanged: the output is still synced before the rename.
    fn start_writeback(&mut self) {
        // Only what left the BufWriter has reached the kernel.
        let in_kernel = self.position - self.file.buffer().len() as u64;
        if in_kernel - self.writeback_from < WRITEBACK_STEP {
            return;
        }
        self.file.get_ref().start_writeback(self.writeback_from, in_kernel - self.writeback_from);
        self.writeback_from = in_kernel;
    }

    fn write(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.file.write_all(bytes)?;
        self.crc.update(bytes);
        self.position += bytes.len() as u64;
        Ok(())
    }

    /// Writes `bytes` whose CRC the caller has already computed in `hasher`,
    /// so large payloads are not read a second time.
    fn write_hashed(&mut self, bytes: &[u8], hasher: &crc32fast::Hasher) -> std::io::Result<()> {
        self.file.write_all(bytes)?;
        self.crc.combine(hasher);
        self.position += bytes.len() as u64;
        Ok(())
    }

    /// Appends the bytes of `span`, copied file to file by the kernel when
    /// the target is a file (`std::io::copy` uses `copy_file_range` there and
    /// falls back to read and write where the file systems cannot), so they
    /// never pass through our memory; their CRC is the one the reader checked.
    fn splice(&mut self, span: &FileSpan) -> std::io::Result<()> {
        self.file.flush()?;
        let mut source: &File = &span.file;
        source.seek(SeekFrom::Start(span.offset))?;
        let copied = std::io::copy(&mut source.take(span.length), self.file.get_mut())?;
        if copied != span.length {
            return Err(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                format!("the source file ended {} bytes early", span.length - copied),
            ));
        }
        self.crc.combine(&crc32fast::Hasher::new_with_initial_len(span.crc, span.length));
        self.position += span.length;
        Ok(())
    }

    /// Opcode and length of a record whose body follows.
    fn record_start(&mut self, opcode: u8, body_length: u64) -> std::io::Result<()> {
        let mut start = [0u8; 9];
        start[0] = opcode;
        start[1..].copy_from_slice(&body_length.to_le_bytes());
        self.write(&start)
    }

    fn record(&mut self, opcode: u8, body: &[u8]) -> std::io::Result<()> {
        self.record_start(opcode, body.len() as u64)?;
        self.write(body)
    }

    fn take_crc(&mut self) -> u32 {
        std::mem::take(&mut self.crc).finalize()
    }
}

/// Smallest payload spliced rather than copied into the chunk buffer: a
/// splice costs a system call, and holds its file open until the chunk is
/// written (for a folder input, one file per frame), so a chunk holds at
/// most (4 MiB + slack) / 64 KiB = 80 of them.
const MIN_SPLICE: u64 = 64 << 10;

/// A [`FileSpan`] that belongs in the open chunk's records after the first
/// `at` bytes of the buffer.
struct Splice {
    at: usize,
    span: FileSpan,
}

/// A stored chunk's records in write order: a range of the buffer with its
/// CRC, or a splice.
enum Piece<'a> {
    Buffer(std::ops::Range<usize>, crc32fast::Hasher),
    Splice(&'a FileSpan),
}

/// The chunk being filled: its records, uncompressed. In a stored chunk,
/// large payloads are [`Splice`]s: the records are `records` with each
/// splice's bytes inserted at its place.
struct OpenChunk {
    records: Vec<u8>,
    splices: Vec<Splice>,
    /// Bytes of all splices together.
    spliced_length: u64,
    compression: ChunkCompression,
    /// Smallest and largest log time in the chunk.
    bounds: Option<(u64, u64)>,
}

impl OpenChunk {
    /// Size of the records, splices included.
    fn len(&self) -> u64 {
        self.records.len() as u64 + self.spliced_length
    }

    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn clear(&mut self) {
        self.records.clear();
        self.splices.clear();
        self.spliced_length = 0;
        self.bounds = None;
    }

    /// The records in write order, each buffer range with its CRC, and the
    /// CRC of them all (the splices' checked CRCs combined, not re-read).
    fn pieces(&self) -> (Vec<Piece<'_>>, u32) {
        let mut pieces = Vec::with_capacity(2 * self.splices.len() + 1);
        let mut piece_start = 0;
        for splice in &self.splices {
            pieces.push(Piece::Buffer(piece_start..splice.at, crc32fast::Hasher::new()));
            pieces.push(Piece::Splice(&splice.span));
            piece_start = splice.at;
        }
        pieces.push(Piece::Buffer(piece_start..self.records.len(), crc32fast::Hasher::new()));
        let mut records_crc = crc32fast::Hasher::new();
        for piece in &mut pieces {
            match piece {
                Piece::Buffer(range, hasher) => {
                    hasher.update(&self.records[range.clone()]);
                    records_crc.combine(hasher);
                }
                Piece::Splice(span) => {
                    records_crc.combine(&crc32fast::Hasher::new_with_initial_len(span.crc, span.length))
                }
            }
        }
        (pieces, records_crc.finalize())
    }
}

/// One MessageIndex per channel in the chunk just written, in channel id
/// order, each channel's index emptied for the next chunk (its allocation
/// kept); returns where each starts.
fn write_message_indexes<W: SinkTarget>(
    out: &mut Output<W>,
    scratch: &mut Vec<u8>,
    channels: &mut [ChannelSlot],
) -> Result<BTreeMap<u16, u64>> {
    let mut in_chunk: Vec<usize> =
        (0..channels.len()).filter(|&slot| !channels[slot].index.is_empty()).collect();
    in_chunk.sort_by_key(|&slot| channels[slot].record.id);
    let mut message_index_offsets = BTreeMap::new();
    for slot in in_chunk {
        let channel = &mut channels[slot];
        let index = records::MessageIndex {
            channel_id: channel.record.id,
            records: std::mem::take(&mut channel.index),
        };
        message_index_offsets.insert(index.channel_id, out.position);
        encode_body(scratch, &index)?;
        out.record(op::MESSAGE_INDEX, scratch)?;
        channel.index = index.records;
        channel.index.clear();
    }
    Ok(message_index_offsets)
}

pub struct McapSink<W: SinkTarget = File> {
    out: Output<W>,
    path: PathBuf,
    chunk: OpenChunk,
    /// Compressed chunk bytes, reused for every chunk.
    compressed: Vec<u8>,
    zstd: zstd::bulk::Compressor<'static>,
    /// Record bodies other than messages, reused.
    scratch: Vec<u8>,
    channels: Vec<ChannelSlot>,
    channel_by_topic: HashMap<String, usize>,
    channel_by_id: HashMap<u16, usize>,
    /// How channels created later on a topic store their chunks.
    topic_compression: HashMap<String, ChunkCompression>,
    schemas: BTreeMap<u16, SchemaContent>,
    schema_by_content: HashMap<SchemaContent, u16>,
    next_schema_id: u16,
    next_channel_id: u16,
    bounds: Option<(u64, u64)>,
    chunk_indexes: Vec<records::ChunkIndex>,
    metadata_indexes: Vec<records::MetadataIndex>,
    attachment_indexes: Vec<records::AttachmentIndex>,
}

/// The finished target and what was written to it.
pub struct Finished<W> {
    pub output: W,
    /// Messages per topic, for topics with at least one message.
    pub messages_per_topic: BTreeMap<String, u64>,
}

/// Serialises an MCAP record body (little-endian, as the spec says) into
/// `buffer`, replacing what it held.
fn encode_body<T>(buffer: &mut Vec<u8>, value: &T) -> Result<()>
where
    T: for<'a> BinWrite<Args<'a> = ()>,
{
    buffer.clear();
    value.write_options(&mut Cursor::new(buffer), Endian::Little, ()).context("encoding an MCAP record")
}

/// A Schema record body: its header followed by the length-prefixed data.
fn encode_schema(buffer: &mut Vec<u8>, id: u16, schema: &SchemaContent) -> Result<()> {
    let header = records::SchemaHeader { id, name: schema.name.clone(), encoding: schema.encoding.clone() };
    encode_body(buffer, &header)?;
    buffer.extend_from_slice(&(schema.data.len() as u32).to_le_bytes());
    buffer.extend_from_slice(&schema.data);
    Ok(())
}

/// One record of `opcode` per item, each body serialised through `scratch`.
fn write_all_records<T, W: SinkTarget>(
    out: &mut Output<W>,
    scratch: &mut Vec<u8>,
    opcode: u8,
    items: &[T],
) -> Result<()>
where
    T: for<'a> BinWrite<Args<'a> = ()>,
{
    for item in items {
        encode_body(scratch, item)?;
        out.record(opcode, scratch)?;
    }
    Ok(())
}

fn extend_bounds(bounds: &mut Option<(u64, u64)>, time: u64) {
    *bounds = Some(match *bounds {
        None => (time, time),
        Some((start, end)) => (start.min(time), end.max(time)),
    });
}

impl McapSink<File> {
    pub fn create(path: &Path) -> Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        Self::new(file, path)
    }
}

impl<W: SinkTarget> McapSink<W> {
    /// Starts an MCAP file on `target`; `path` is only used in error messages.
    pub fn new(target: W, path: &Path) -> Result<Self> {
        let mut sink = Self {
            out: Output::new(target),
            path: path.to_path_buf(),
            chunk: OpenChunk {
                records: Vec::with_capacity(CHUNK_SIZE + CHUNK_SLACK),
                splices: Vec::new(),
                spliced_length: 0,
                compression: ChunkCompression::Zstd,
                bounds: None,
            },
            compressed: Vec::new(),
            // Level 0 is zstd's default level.
            zstd: zstd::bulk::Compressor::new(0).context("starting the zstd compressor")?,
            scratch: Vec::with_capacity(1 << 12),
            channels: Vec::new(),
            channel_by_topic: HashMap::new(),
            channel_by_id: HashMap::new(),
            topic_compression: HashMap::new(),
            schemas: BTreeMap::new(),
            schema_by_content: HashMap::new(),
            next_schema_id: 1,
            next_channel_id: 1,
            bounds: None,
            chunk_indexes: Vec::new(),
            metadata_indexes: Vec::new(),
            attachment_indexes: Vec::new(),
        };
        // The header profile stays empty: `ros2` would claim every channel is CDR.
        let header = records::Header { profile: String::new(), library: LIBRARY.to_string() };
        encode_body(&mut sink.scratch, &header)?;
        sink.out
            .write(mcap::MAGIC)
            .and_then(|()| sink.out.record(op::HEADER, &sink.scratch))
            .with_context(|| format!("starting MCAP file {}", path.display()))?;
        Ok(sink)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Sets how the chunks of `topic`'s channel are stored (zstd unless set),
    /// whether or not the channel exists yet.
    pub fn set_topic_compression(&mut self, topic: &str, compression: ChunkCompression) {
        self.topic_compression.insert(topic.to_string(), compression);
        if let Some(&slot) = self.channel_by_topic.get(topic) {
            self.channels[slot].compression = compression;
        }
    }

    /// Adds a schema under `id`, as a copied file had it. Adding the same
    /// content under the same id again is a no-op.
    pub fn add_schema_with_id(&mut self, id: u16, name: &str, encoding: &str, data: &[u8]) -> Result<u16> {
        let content =
            SchemaContent { name: name.to_string(), encoding: encoding.to_string(), data: data.to_vec() };
        match self.schemas.get(&id) {
            Some(existing) if *existing == content => Ok(id),
            Some(_) => {
                bail!("schema id {id} ({name}) is already used by another schema in {}", self.path.display())
            }
            None if id == 0 => bail!("schema {name}: id 0 means `no schema` in MCAP"),
            None => {
                self.insert_schema(id, content)?;
                Ok(id)
            }
        }
    }

    /// The id of a schema with this content, adding it on first use.
    fn schema_id(&mut self, content: SchemaContent) -> Result<u16> {
        if let Some(&id) = self.schema_by_content.get(&content) {
            return Ok(id);
        }
        let id = self.next_schema_id;
        if id == 0 {
            bail!("more than 65535 schemas in {}", self.path.display());
        }
        self.insert_schema(id, content)?;
        Ok(id)
    }

    fn insert_schema(&mut self, id: u16, content: SchemaContent) -> Result<()> {
        encode_schema(&mut self.scratch, id, &content)?;
        self.out
            .record(op::SCHEMA, &self.scratch)
            .with_context(|| format!("adding schema {} to {}", content.name, self.path.display()))?;
        self.next_schema_id = self.next_schema_id.max(id.wrapping_add(1));
        // A copied file may hold one content under two ids; new channels use the first.
        self.schema_by_content
            .entry(SchemaContent {
                name: content.name.clone(),
                encoding: content.encoding.clone(),
                data: content.data.clone(),
            })
            .or_insert(id);
        self.schemas.insert(id, content);
        Ok(())
    }

    /// Adds a channel under `id`, as a copied file had it.
    pub fn add_channel_with_id(
        &mut self,
        id: u16,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
        compression: ChunkCompression,
    ) -> Result<()> {
        if self.channel_by_id.contains_key(&id) {
            bail!("channel id {id} ({topic}) added twice to {}", self.path.display());
        }
        if schema_id != 0 && !self.schemas.contains_key(&schema_id) {
            bail!("channel {topic} names schema {schema_id}, which was never added");
        }
        let record = records::Channel {
            id,
            schema_id,
            topic: topic.to_string(),
            message_encoding: message_encoding.to_string(),
            metadata: metadata.clone(),
        };
        encode_body(&mut self.scratch, &record)?;
        self.out
            .record(op::CHANNEL, &self.scratch)
            .with_context(|| format!("adding channel {topic} to {}", self.path.display()))?;
        let slot = self.channels.len();
        self.channels.push(ChannelSlot {
            record,
            compression,
            next_sequence: 0,
            message_count: 0,
            index: Vec::new(),
        });
        self.channel_by_id.insert(id, slot);
        self.channel_by_topic.entry(topic.to_string()).or_insert(slot);
        self.next_channel_id = self.next_channel_id.max(id.wrapping_add(1));
        Ok(())
    }

    /// Returns the slot of `topic`, adding schema and channel on first use.
    fn channel(
        &mut self,
        topic: &str,
        schema: impl FnOnce() -> Result<(String, String, Vec<u8>)>,
        message_encoding: &str,
    ) -> Result<usize> {
        if let Some(&slot) = self.channel_by_topic.get(topic) {
            return Ok(slot);
        }
        let (name, encoding, data) = schema()?;
        let schema_id = self.schema_id(SchemaContent { name, encoding, data })?;
        let id = self.next_channel_id;
        if id == 0 || self.channel_by_id.contains_key(&id) {
            bail!("no channel id left for {topic} in {}", self.path.display());
        }
        let compression = self.topic_compression.get(topic).copied().unwrap_or(ChunkCompression::Zstd);
        self.add_channel_with_id(id, schema_id, topic, message_encoding, &BTreeMap::new(), compression)?;
        Ok(self.channels.len() - 1)
    }

    /// Appends one Message record to the open chunk, its data written by
    /// `encode` straight into the chunk buffer and ended by the bytes of
    /// `tail`, spliced in when the chunk is written. Starts a new chunk when
    /// the open one is full or stores its chunks differently.
    fn append_message(
        &mut self,
        slot: usize,
        header: MessageHeader,
        encode: impl FnOnce(&mut Vec<u8>) -> Result<()>,
        tail: Option<&FileSpan>,
    ) -> Result<()> {
        let compression = self.channels[slot].compression;
        let chunk = &self.chunk;
        if !chunk.is_empty() && (chunk.compression != compression || chunk.len() > CHUNK_SIZE as u64) {
            self.end_chunk()?;
        }
        let chunk = &mut self.chunk;
        chunk.compression = compression;
        let offset = chunk.len();
        let records = &mut chunk.records;
        let start = records.len();
        records.push(op::MESSAGE);
        records.extend_from_slice(&[0; 8]); // length, set below
        records.extend_from_slice(&header.channel_id.to_le_bytes());
        records.extend_from_slice(&header.sequence.to_le_bytes());
        records.extend_from_slice(&header.log_time.to_le_bytes());
        records.extend_from_slice(&header.publish_time.to_le_bytes());
        if let Err(e) = encode(records) {
            records.truncate(start);
            return Err(e);
        }
        let tail_length = tail.map_or(0, |span| span.length);
        let length = (records.len() - start - 9) as u64 + tail_length;
        records[start + 1..start + 9].copy_from_slice(&length.to_le_bytes());
        if let Some(span) = tail {
            chunk.splices.push(Splice { at: records.len(), span: span.clone() });
            chunk.spliced_length += tail_length;
        }
        extend_bounds(&mut chunk.bounds, header.log_time);
        extend_bounds(&mut self.bounds, header.log_time);
        let channel = &mut self.channels[slot];
        channel.message_count += 1;
        channel.index.push(MessageIndexEntry { log_time: header.log_time, offset });
        Ok(())
    }

    /// Writes a message on `topic` at `t_ns` (log and publish time), its data
    /// encoded by `encode`.
    fn write_message(
        &mut self,
        topic: &str,
        t_ns: i64,
        schema: impl FnOnce() -> Result<(String, String, Vec<u8>)>,
        message_encoding: &str,
        encode: impl FnOnce(&mut Vec<u8>) -> Result<()>,
        tail: Option<&FileSpan>,
    ) -> Result<()> {
        let time = log_time(t_ns).with_context(|| format!("message on {topic}"))?;
        let slot = self.channel(topic, schema, message_encoding)?;
        self.write_on_channel(slot, time, encode, tail)
    }

    /// [`McapSink::write_message`] on the channel in `slot`, at MCAP log
    /// (and publish) time `time`, with the next sequence number.
    fn write_on_channel(
        &mut self,
        slot: usize,
        time: u64,
        encode: impl FnOnce(&mut Vec<u8>) -> Result<()>,
        tail: Option<&FileSpan>,
    ) -> Result<()> {
        let channel = &mut self.channels[slot];
        let header = MessageHeader {
            channel_id: channel.record.id,
            sequence: channel.next_sequence,
            log_time: time,
            publish_time: time,
        };
        channel.next_sequence = channel.next_sequence.wrapping_add(1);
        self.append_message(slot, header, encode, tail).with_context(|| {
            let topic = &self.channels[slot].record.topic;
            format!("writing a message on {topic} at {time} ns to {}", self.path.display())
        })
    }

    /// Copies a message as it was, onto a channel added with
    /// [`McapSink::add_channel_with_id`].
    pub fn write_copied_message(&mut self, header: &MessageHeader, data: &[u8]) -> Result<()> {
        let Some(&slot) = self.channel_by_id.get(&header.channel_id) else {
            bail!("message {} names channel {}, which was never added", header.sequence, header.channel_id);
        };
        self.append_message(
            slot,
            *header,
            |records| {
                records.extend_from_slice(data);
                Ok(())
            },
            None,
        )
    }

    /// Writes a Foxglove protobuf message.
    pub fn write_protobuf<T: foxglove::Encode>(&mut self, topic: &str, t_ns: i64, message: &T) -> Result<()> {
        self.write_message(
            topic,
            t_ns,
            protobuf_schema::<T>,
            "protobuf",
            |records| encode_protobuf(records, topic, message),
            None,
        )
    }

    /// Writes a Foxglove protobuf message whose bytes field `field_number` is
    /// left empty in `message` and appended here from `bytes`: protobuf
    /// accepts fields in any order, and this saves copying large payloads
    /// (images) into an owned `Bytes` first. When `bytes` are also `span` of
    /// a file and the topic's chunks are stored, they are copied from that
    /// file when the chunk is written and never held in the chunk buffer.
    pub fn write_protobuf_with_bytes<T: foxglove::Encode>(
        &mut self,
        topic: &str,
        t_ns: i64,
        message: &T,
        field_number: u32,
        bytes: &[u8],
        span: Option<&FileSpan>,
    ) -> Result<()> {
        if let Some(span) = span {
            if span.length != bytes.len() as u64 {
                bail!("a payload of {} bytes on {topic} names a file span of {}", bytes.len(), span.length);
            }
        }
        let slot = self.channel(topic, protobuf_schema::<T>, "protobuf")?;
        let stored = self.channels[slot].compression == ChunkCompression::Stored;
        let tail = span.filter(|span| stored && span.length >= MIN_SPLICE);
        let time = log_time(t_ns).with_context(|| format!("message on {topic}"))?;
        self.write_on_channel(
            slot,
            time,
            |records| {
                encode_protobuf(records, topic, message)?;
                push_bytes_field_key(records, field_number, bytes.len());
                if tail.is_none() {
                    records.extend_from_slice(bytes);
                }
                Ok(())
            },
            tail,
        )
    }

    /// Writes a ROS 2 message in CDR little-endian.
    pub fn write_cdr<T: serde::Serialize>(
        &mut self,
        topic: &str,
        t_ns: i64,
        spec: &SchemaSpec,
        message: &T,
    ) -> Result<()> {
        let schema = || Ok((spec.name.to_string(), spec.encoding.to_string(), spec.data.to_vec()));
        let encode = |records: &mut Vec<u8>| {
            cdr::serialize_into::<_, _, _, cdr::CdrLe>(records, message, cdr::Infinite)
                .with_context(|| format!("encoding a message on {topic}"))
        };
        self.write_message(topic, t_ns, schema, spec.message_encoding, encode, None)
    }

    /// A Metadata record, outside any chunk.
    pub fn write_metadata(&mut self, metadata: &records::Metadata) -> Result<()> {
        let offset = self.out.position;
        encode_body(&mut self.scratch, metadata)?;
        self.out
            .record(op::METADATA, &self.scratch)
            .with_context(|| format!("writing metadata {} to {}", metadata.name, self.path.display()))?;
        self.metadata_indexes.push(records::MetadataIndex {
            offset,
            length: self.out.position - offset,
            name: metadata.name.clone(),
        });
        Ok(())
    }

    /// An Attachment record with its CRC, outside any chunk.
    pub fn attach(&mut self, attachment: &mcap::Attachment) -> Result<()> {
        let offset = self.out.position;
        let header = records::AttachmentHeader {
            log_time: attachment.log_time,
            create_time: attachment.create_time,
            name: attachment.name.clone(),
            media_type: attachment.media_type.clone(),
        };
        encode_body(&mut self.scratch, &header)?;
        let data: &[u8] = &attachment.data;
        self.scratch.extend_from_slice(&(data.len() as u64).to_le_bytes());
        // The attachment CRC covers every field before it.
        let mut crc = crc32fast::Hasher::new();
        crc.update(&self.scratch);
        crc.update(data);
        let crc = crc.finalize();
        let body_length = self.scratch.len() + data.len() + 4;
        let out = &mut self.out;
        out.record_start(op::ATTACHMENT, body_length as u64)
            .and_then(|()| out.write(&self.scratch))
            .and_then(|()| out.write(data))
            .and_then(|()| out.write(&crc.to_le_bytes()))
            .with_context(|| format!("writing attachment {} to {}", attachment.name, self.path.display()))?;
        self.attachment_indexes.push(records::AttachmentIndex {
            offset,
            length: self.out.position - offset,
            log_time: attachment.log_time,
            create_time: attachment.create_time,
            data_size: data.len() as u64,
            name: attachment.name.clone(),
            media_type: attachment.media_type.clone(),
        });
        Ok(())
    }

    /// Writes the open chunk, if it holds anything, followed by its message
    /// indexes, so the next messages start a new chunk.
    pub fn end_chunk(&mut self) -> Result<()> {
        if self.chunk.is_empty() {
            return Ok(());
        }
        self.write_chunk().with_context(|| format!("writing a chunk to {}", self.path.display()))
    }

    fn write_chunk(&mut self) -> Result<()> {
        let chunk_start = self.out.position;
        let chunk = &self.chunk;
        let records = &chunk.records;
        let (pieces, records_crc) = chunk.pieces();
        let compression = chunk.compression;
        let payload: &[u8] = match compression {
            ChunkCompression::Stored => records,
            ChunkCompression::Zstd => {
                // Only stored chunks take splices.
                debug_assert!(chunk.splices.is_empty());
                self.compressed.clear();
                self.compressed.reserve(zstd::zstd_safe::compress_bound(records.len()));
                self.zstd
                    .compress_to_buffer(records, &mut self.compressed)
                    .context("zstd-compressing a chunk")?;
                &self.compressed
            }
        };
        let payload_length = payload.len() as u64 + chunk.spliced_length;
        let (start_time, end_time) = chunk.bounds.unwrap_or((0, 0));
        let header = records::ChunkHeader {
            message_start_time: start_time,
            message_end_time: end_time,
            uncompressed_size: chunk.len(),
            uncompressed_crc: records_crc,
            compression: compression.name().to_string(),
            compressed_size: payload_length,
        };
        encode_body(&mut self.scratch, &header)?;
        let out = &mut self.out;
        out.record_start(op::CHUNK, self.scratch.len() as u64 + payload_length)?;
        out.write(&self.scratch)?;
        match compression {
            // Stored bytes are the records, whose pieces' CRCs are already known.
            ChunkCompression::Stored => {
                for piece in &pieces {
                    match piece {
                        Piece::Buffer(range, hasher) => out.write_hashed(&records[range.clone()], hasher)?,
                        Piece::Splice(span) => out.splice(span)?,
                    }
                }
            }
            ChunkCompression::Zstd => out.write(payload)?,
        }
        let chunk_length = out.position - chunk_start;
        let index_start = out.position;
        let message_index_offsets = write_message_indexes(out, &mut self.scratch, &mut self.channels)?;
        self.chunk_indexes.push(records::ChunkIndex {
            message_start_time: start_time,
            message_end_time: end_time,
            chunk_start_offset: chunk_start,
            chunk_length,
            message_index_offsets,
            message_index_length: self.out.position - index_start,
            compression: header.compression,
            compressed_size: header.compressed_size,
            uncompressed_size: header.uncompressed_size,
        });
        self.chunk.clear();
        self.out.start_writeback();
        Ok(())
    }

    /// Writes the last chunk, DataEnd, the summary (schemas, channels,
    /// statistics, chunk, attachment and metadata indexes, summary offsets)
    /// and the footer, and flushes everything to the file.
    pub fn finish(mut self) -> Result<Finished<W>> {
        self.end_chunk()?;
        let path = self.path.clone();
        self.write_summary().with_context(|| format!("finishing {}", path.display()))?;
        let output = self
            .out
            .file
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| format!("flushing {}", path.display()))?;
        let mut messages_per_topic = BTreeMap::new();
        for channel in self.channels.iter().filter(|c| c.message_count > 0) {
            *messages_per_topic.entry(channel.record.topic.clone()).or_insert(0) += channel.message_count;
        }
        Ok(Finished { output, messages_per_topic })
    }

    fn write_summary(&mut self) -> Result<()> {
        let data_section_crc = self.out.take_crc();
        encode_body(&mut self.scratch, &records::DataEnd { data_section_crc })?;
        self.out.record(op::DATA_END, &self.scratch)?;
        // The summary CRC starts here.
        self.out.take_crc();
        let summary_start = self.out.position;
        let mut groups = Vec::new();

        let mut group_start = self.out.position;
        for (&id, schema) in &self.schemas {
            encode_schema(&mut self.scratch, id, schema)?;
            self.out.record(op::SCHEMA, &self.scratch)?;
        }
        self.close_group(op::SCHEMA, &mut group_start, &mut groups);

        let mut by_id: Vec<&ChannelSlot> = self.channels.iter().collect();
        by_id.sort_by_key(|c| c.record.id);
        for channel in &by_id {
            encode_body(&mut self.scratch, &channel.record)?;
            self.out.record(op::CHANNEL, &self.scratch)?;
        }
        self.close_group(op::CHANNEL, &mut group_start, &mut groups);

        let (message_start_time, message_end_time) = self.bounds.unwrap_or((0, 0));
        let statistics = records::Statistics {
            message_count: self.channels.iter().map(|c| c.message_count).sum(),
            schema_count: self.schemas.len() as u16,
            channel_count: self.channels.len() as u32,
            attachment_count: self.attachment_indexes.len() as u32,
            metadata_count: self.metadata_indexes.len() as u32,
            chunk_count: self.chunk_indexes.len() as u32,
            message_start_time,
            message_end_time,
            channel_message_counts: self
                .channels
                .iter()
                .filter(|c| c.message_count > 0)
                .map(|c| (c.record.id, c.message_count))
                .collect(),
        };
        encode_body(&mut self.scratch, &statistics)?;
        self.out.record(op::STATISTICS, &self.scratch)?;
        self.close_group(op::STATISTICS, &mut group_start, &mut groups);

        write_all_records(&mut self.out, &mut self.scratch, op::CHUNK_INDEX, &self.chunk_indexes)?;
        self.close_group(op::CHUNK_INDEX, &mut group_start, &mut groups);
        write_all_records(&mut self.out, &mut self.scratch, op::ATTACHMENT_INDEX, &self.attachment_indexes)?;
        self.close_group(op::ATTACHMENT_INDEX, &mut group_start, &mut groups);
        write_all_records(&mut self.out, &mut self.scratch, op::METADATA_INDEX, &self.metadata_indexes)?;
        self.close_group(op::METADATA_INDEX, &mut group_start, &mut groups);

        let summary_offset_start = self.out.position;
        write_all_records(&mut self.out, &mut self.scratch, op::SUMMARY_OFFSET, &groups)?;
        // The summary CRC covers the footer up to the CRC field itself.
        self.out.record_start(op::FOOTER, 8 + 8 + 4)?;
        self.out.write(&summary_start.to_le_bytes())?;
        self.out.write(&summary_offset_start.to_le_bytes())?;
        let summary_crc = self.out.take_crc();
        self.out.write(&summary_crc.to_le_bytes())?;
        self.out.write(mcap::MAGIC)?;
        Ok(())
    }

    /// Ends a group of summary records of one opcode, noting its place for
    /// the Summary Offset records when it holds any.
    fn close_group(&self, opcode: u8, start: &mut u64, groups: &mut Vec<records::SummaryOffset>) {
        let end = self.out.position;
        if end > *start {
            groups.push(records::SummaryOffset {
                group_opcode: opcode,
                group_start: *start,
                group_length: end - *start,
            });
        }
        *start = end;
    }
}

fn protobuf_schema<T: foxglove::Encode>() -> Result<(String, String, Vec<u8>)> {
    let schema = super::schemas::foxglove_schema::<T>()?;
    Ok((schema.name, schema.encoding, schema.data.into_owned()))
}

fn encode_protobuf<T: foxglove::Encode>(buffer: &mut Vec<u8>, topic: &str, message: &T) -> Result<()> {
    message
        .encode(buffer)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("encoding a message on {topic}"))
}

/// Appends the key and length of a length-delimited protobuf field (wire
/// type 2) of `length` bytes; the bytes follow.
fn push_bytes_field_key(buffer: &mut Vec<u8>, field_number: u32, length: usize) {
    push_varint(buffer, u64::from(field_number) << 3 | 2);
    push_varint(buffer, length as u64);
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
    use std::sync::Arc;

    #[test]
    fn writeback_is_requested_as_the_file_grows_and_the_file_stays_valid() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.mcap");
        let mut sink = McapSink::create(&path).unwrap();
        sink.set_topic_compression("/cam0/image_raw", ChunkCompression::Stored);
        let frame = vec![7u8; 1 << 20];
        let header = CompressedImage {
            timestamp: None,
            frame_id: "cam0".into(),
            data: Default::default(),
            format: "png".into(),
        };
        for k in 0..40 {
            sink.write_protobuf_with_bytes("/cam0/image_raw", k, &header, 2, &frame, None).unwrap();
        }
        // 40 MB in 4 MiB chunks: writeback started at least twice (every 16 MiB).
        assert!(sink.out.writeback_from >= 2 * WRITEBACK_STEP, "{}", sink.out.writeback_from);
        assert!(sink.out.writeback_from <= sink.out.position);
        sink.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let count = mcap::MessageStream::new(&bytes).unwrap().collect::<Result<Vec<_>, _>>().unwrap().len();
        assert_eq!(count, 40);
    }

    /// Writes `frames` on a camera topic of `compression` into `target`,
    /// each payload given as bytes, or also as its span in `source` when
    /// `spliced`, and returns the finished target.
    fn write_frames<W: SinkTarget>(
        target: W,
        compression: ChunkCompression,
        frames: &[Vec<u8>],
        source: &Arc<File>,
        spliced: bool,
    ) -> Result<W> {
        let mut sink = McapSink::new(target, Path::new("frames.mcap"))?;
        sink.set_topic_compression("/cam0/image_raw", compression);
        sink.write_protobuf("/tf_static", 0, &CompressedImage::default())?;
        let header = CompressedImage { frame_id: "cam0".into(), format: "png".into(), ..Default::default() };
        let mut offset = 0;
        for (k, frame) in frames.iter().enumerate() {
            let crc = crc32fast::hash(frame);
            let span = FileSpan { file: Arc::clone(source), offset, length: frame.len() as u64, crc };
            offset += frame.len() as u64;
            let span = spliced.then_some(&span);
            sink.write_protobuf_with_bytes("/cam0/image_raw", k as i64, &header, 2, frame, span)?;
        }
        Ok(sink.finish()?.output)
    }

    #[test]
    fn payloads_copied_from_a_file_give_the_same_bytes_as_payloads_in_memory() {
        let dir = tempfile::tempdir().unwrap();
        // 30 frames of 0.3 MB (spliced) between small ones (copied): several
        // chunks, frames of differing bytes.
        let frame = |k: u32, size: u32| (0..size).map(|i| (i.wrapping_mul(k + 7) >> 3) as u8).collect();
        let frames: Vec<Vec<u8>> =
            (0..60u32).map(|k| frame(k, if k % 2 == 0 { 300_000 } else { 1_000 })).collect();
        let source_path = dir.path().join("frames.bin");
        std::fs::write(&source_path, frames.concat()).unwrap();
        let source = Arc::new(File::open(&source_path).unwrap());
        for compression in [ChunkCompression::Stored, ChunkCompression::Zstd] {
            let in_memory = dir.path().join("in_memory.mcap");
            let spliced = dir.path().join("spliced.mcap");
            let create = |path: &Path| File::create(path).unwrap();
            write_frames(create(&in_memory), compression, &frames, &source, false).unwrap();
            write_frames(create(&spliced), compression, &frames, &source, true).unwrap();
            let bytes = std::fs::read(&spliced).unwrap();
            assert!(bytes == std::fs::read(&in_memory).unwrap(), "{compression:?}: the files differ");
            crate::log::validate(&spliced).unwrap();
            // Spans copied into memory (read and write, no kernel copy) give the same bytes too.
            let copied = write_frames(Vec::new(), compression, &frames, &source, true).unwrap();
            assert!(copied == bytes, "{compression:?}: the sink in memory wrote other bytes");
        }
    }

    #[test]
    fn a_sink_into_memory_writes_the_records_and_indexes_the_mcap_crate_reads_back() {
        use crate::log::schemas::{RosFloat64MultiArray, RosMultiArrayLayout, FLOAT64_MULTI_ARRAY_SCHEMA};
        let mut sink = McapSink::new(Vec::new(), Path::new("memory.mcap")).unwrap();
        sink.set_topic_compression("/cam0/image_raw", ChunkCompression::Stored);
        let numbers = |k: i64| RosFloat64MultiArray {
            layout: RosMultiArrayLayout { dim: Vec::new(), data_offset: 0 },
            data: vec![k as f64; 3],
        };
        for k in 0..5 {
            sink.write_cdr("/numbers", 10 + k, &FLOAT64_MULTI_ARRAY_SCHEMA, &numbers(k)).unwrap();
        }
        sink.end_chunk().unwrap();
        let header = CompressedImage { frame_id: "cam0".into(), format: "png".into(), ..Default::default() };
        for k in 0..3u8 {
            sink.write_protobuf_with_bytes("/cam0/image_raw", 20 + i64::from(k), &header, 2, &[k; 100], None)
                .unwrap();
        }
        let metadata = records::Metadata {
            name: "kanodo".into(),
            metadata: BTreeMap::from([("sequence".to_string(), "V1_01_easy".to_string())]),
        };
        sink.write_metadata(&metadata).unwrap();
        let attachment = mcap::Attachment {
            log_time: 1,
            create_time: 2,
            name: "report.md".into(),
            media_type: "text/markdown".into(),
            data: std::borrow::Cow::Borrowed(b"# report"),
        };
        sink.attach(&attachment).unwrap();
        let finished = sink.finish().unwrap();
        assert_eq!(
            finished.messages_per_topic,
            BTreeMap::from([("/cam0/image_raw".to_string(), 3), ("/numbers".to_string(), 5)])
        );
        let bytes = finished.output;

        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary section");
        let stats = summary.stats.as_ref().unwrap();
        assert_eq!(
            (stats.message_count, stats.schema_count, stats.channel_count, stats.chunk_count),
            (8, 2, 2, 2)
        );
        assert_eq!((stats.attachment_count, stats.metadata_count), (1, 1));
        assert_eq!((stats.message_start_time, stats.message_end_time), (10, 22));
        let mut topics: Vec<&str> = summary.channels.values().map(|c| c.topic.as_str()).collect();
        topics.sort_unstable();
        assert_eq!(topics, ["/cam0/image_raw", "/numbers"]);
        let compressions: Vec<&str> = summary.chunk_indexes.iter().map(|c| c.compression.as_str()).collect();
        assert_eq!(compressions, ["zstd", ""]);
        // Every message index entry leads to its message, and the chunks hold nothing else.
        for index in &summary.chunk_indexes {
            let entries: Vec<_> =
                summary.read_message_indexes(&bytes, index).unwrap().into_values().flatten().collect();
            assert_eq!(entries.len(), summary.stream_chunk(&bytes, index).unwrap().count());
            for entry in entries {
                let message = summary.seek_message(&bytes, index, &entry).unwrap();
                assert_eq!(message.log_time, entry.log_time);
                match message.channel.topic.as_str() {
                    "/numbers" => {
                        let back: RosFloat64MultiArray = cdr::deserialize(&message.data).unwrap();
                        assert_eq!(back, numbers(entry.log_time as i64 - 10));
                    }
                    _ => {
                        let back = CompressedImage::decode(&message.data[..]).unwrap();
                        assert_eq!(&back.data[..], &[(entry.log_time - 20) as u8; 100]);
                    }
                }
            }
        }
        let back = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
        assert_eq!(back.metadata, metadata.metadata);
        let back = mcap::read::attachment(&bytes, &summary.attachment_indexes[0]).unwrap();
        assert_eq!((back.name.as_str(), &back.data[..]), ("report.md", &b"# report"[..]));
        // The whole file, CRCs included, passes the crate's checks.
        assert_eq!(mcap::MessageStream::new(&bytes).unwrap().filter(|m| m.is_ok()).count(), 8);
    }

    #[test]
    fn a_source_file_shorter_than_its_span_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let frames = vec![vec![1u8; 100_000], vec![2u8; 100_000]];
        let source_path = dir.path().join("frames.bin");
        // One byte short of the second frame.
        std::fs::write(&source_path, &frames.concat()[..199_999]).unwrap();
        let source = Arc::new(File::open(&source_path).unwrap());
        let error = write_frames(Vec::new(), ChunkCompression::Stored, &frames, &source, true).unwrap_err();
        let message = format!("{error:#}");
        assert!(
            message.contains("writing a chunk to frames.mcap") && message.contains("ended 1 bytes early"),
            "{message}"
        );
    }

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
        push_bytes_field_key(&mut buffer, 2, payload.len());
        buffer.extend_from_slice(&payload);
        let back = CompressedImage::decode(&buffer[..]).unwrap();
        assert_eq!(&back.data[..], &payload[..]);
        assert_eq!(back.frame_id, "cam0");
        assert_eq!(back.format, "png");
    }
}
