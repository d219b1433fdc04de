//! ROS 1 bags (format 2.0), the other form EuRoC publishes each sequence in,
//! read into the same typed streams as the ASL layout.
//!
//! Written here rather than taken from crates.io: the one maintained Rust
//! reader (`rosbag` 0.6) maps the whole file (a bag truncated while it is
//! read would be a SIGBUS, which kanodo's readers rule out) and links the C
//! bzip2 and lz4 libraries for compressions EuRoC's bags do not use. This
//! reader streams: one pass over the records, seeking past the pixels of
//! every image (only their place in the file is kept), so memory holds the
//! IMU and pose streams and nothing of the images; [`read_pixels`] reads
//! one frame's pixels later, when it is written.
//!
//! A bag is records of `header_len: u32, header, data_len: u32, data`; the
//! header is fields of `field_len: u32, name=value`, its `op` the record's
//! kind. Messages sit in chunk records, connections (topic, type) in the
//! chunks and again in the index section at the end, which is not needed.
//! Messages are ROS 1 serialization: little-endian, unpadded, strings and
//! arrays prefixed with a u32 length.

use super::selection::Stream;
use crate::recording::{BagPixels, ImuSample, PoseSample, PositionSample};
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, ErrorKind, Read};
use std::os::unix::fs::FileExt;
use std::path::Path;

/// What every bag of format 2.0 starts with.
pub(crate) const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

/// The longest record header or non-image message read into memory: a
/// corrupt length must be an error, not an allocation of gigabytes.
/// Connection headers (with their message definitions) hold a few kB.
const MAX_SMALL_RECORD: u32 = 16 << 20;

/// Whether `path` starts like a ROS 1 bag.
pub(crate) fn is_bag(path: &Path) -> bool {
    let mut start = [0u8; MAGIC.len()];
    File::open(path).and_then(|mut file| file.read_exact(&mut start)).is_ok() && start == MAGIC
}

/// The record kinds of bag format 2.0, by their `op` header field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Op {
    MessageData,
    BagHeader,
    IndexData,
    Chunk,
    ChunkInfo,
    Connection,
}

impl Op {
    fn from_byte(op: u8) -> Option<Op> {
        match op {
            0x02 => Some(Op::MessageData),
            0x03 => Some(Op::BagHeader),
            0x04 => Some(Op::IndexData),
            0x05 => Some(Op::Chunk),
            0x06 => Some(Op::ChunkInfo),
            0x07 => Some(Op::Connection),
            _ => None,
        }
    }
}

/// The message types kanodo reads, as a connection's `type` names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum MessageType {
    Imu,
    Image,
    TransformStamped,
    PointStamped,
}

impl MessageType {
    const fn name(self) -> &'static str {
        match self {
            MessageType::Imu => "sensor_msgs/Imu",
            MessageType::Image => "sensor_msgs/Image",
            MessageType::TransformStamped => "geometry_msgs/TransformStamped",
            MessageType::PointStamped => "geometry_msgs/PointStamped",
        }
    }
}

/// EuRoC's topics, the stream each feeds, and the type the dataset gives it.
const TOPICS: [(&str, Stream, MessageType); 5] = [
    ("/imu0", Stream::Imu, MessageType::Imu),
    ("/cam0/image_raw", Stream::Cam0, MessageType::Image),
    ("/cam1/image_raw", Stream::Cam1, MessageType::Image),
    ("/vicon/firefly_sbx/firefly_sbx", Stream::Vicon, MessageType::TransformStamped),
    ("/leica/position", Stream::Leica, MessageType::PointStamped),
];

/// The bag topic a stream comes from.
pub(crate) fn topic_of(stream: Stream) -> Option<&'static str> {
    TOPICS.iter().find(|(_, s, _)| *s == stream).map(|(topic, _, _)| *topic)
}

/// One image message: its stamp and where its pixels are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct BagImage {
    pub t_ns: i64,
    pub pixels: BagPixels,
}

/// The streams of one bag, in bag order (not yet sorted).
#[derive(Debug, Default)]
pub(crate) struct BagStreams {
    pub imu: Vec<ImuSample>,
    pub vicon: Vec<PoseSample>,
    pub leica: Vec<PositionSample>,
    /// Per camera stream, its images.
    pub images: Vec<(Stream, Vec<BagImage>)>,
    /// Every topic of the bag, sorted, for messages.
    pub topics: Vec<String>,
}

impl BagStreams {
    /// Whether the bag has a connection on `stream`'s topic.
    pub fn has(&self, stream: Stream) -> bool {
        topic_of(stream).is_some_and(|topic| self.topics.iter().any(|t| t == topic))
    }
}

/// A connection: a topic with its message type, and what kanodo makes of it.
struct Connection {
    topic: String,
    /// `None` for a topic kanodo does not read.
    stream: Option<(Stream, MessageType)>,
}

/// The bag being read, with the position of the next byte, so every error
/// names the offset where the bag stops making sense.
struct Cursor {
    file: BufReader<File>,
    position: u64,
    size: u64,
    label: String,
}

impl Cursor {
    fn corrupt<T>(&self, at: u64, what: std::fmt::Arguments) -> Result<T> {
        bail!("{}: truncated or corrupt bag at offset {at}: {what}", self.label)
    }

    fn read_exact(&mut self, buffer: &mut [u8]) -> Result<()> {
        let at = self.position;
        if at + buffer.len() as u64 > self.size {
            return self.corrupt(
                at,
                format_args!("{} bytes needed, the file ends after {}", buffer.len(), self.size - at),
            );
        }
        match self.file.read_exact(buffer) {
            Ok(()) => {
                self.position += buffer.len() as u64;
                Ok(())
            }
            Err(e) if e.kind() == ErrorKind::UnexpectedEof => {
                self.corrupt(at, format_args!("the file ended while it was read (truncated meanwhile?)"))
            }
            Err(e) => Err(e).with_context(|| format!("reading {} at offset {at}", self.label)),
        }
    }

    fn u32(&mut self) -> Result<u32> {
        let mut bytes = [0u8; 4];
        self.read_exact(&mut bytes)?;
        Ok(u32::from_le_bytes(bytes))
    }

    /// A length-prefixed block no longer than `limit` nor than what is left
    /// before `end`, read into `buffer`.
    fn block(&mut self, end: u64, limit: u32, what: &str, buffer: &mut Vec<u8>) -> Result<()> {
        let at = self.position;
        let length = self.u32()?;
        if u64::from(length) > end.saturating_sub(self.position) || length > limit {
            return self
                .corrupt(at, format_args!("a {what} of {length} bytes, past its end at offset {end}"));
        }
        buffer.resize(length as usize, 0);
        self.read_exact(buffer)
    }

    fn skip(&mut self, length: u64) -> Result<()> {
        let to = self.position + length;
        if to > self.size {
            return self.corrupt(
                self.position,
                format_args!("{length} bytes to skip, the file ends at {}", self.size),
            );
        }
        self.file.seek_relative(length as i64).with_context(|| format!("seeking in {}", self.label))?;
        self.position = to;
        Ok(())
    }
}

/// One record's header fields, `name=value` each.
struct Header<'a> {
    fields: Vec<(&'a [u8], &'a [u8])>,
}

impl<'a> Header<'a> {
    fn parse(bytes: &'a [u8]) -> Option<Header<'a>> {
        let mut fields = Vec::new();
        let mut rest = bytes;
        while !rest.is_empty() {
            let length = u32::from_le_bytes(rest.get(..4)?.try_into().ok()?) as usize;
            let field = rest.get(4..4 + length)?;
            let equals = field.iter().position(|b| *b == b'=')?;
            fields.push((&field[..equals], &field[equals + 1..]));
            rest = &rest[4 + length..];
        }
        Some(Header { fields })
    }

    fn get(&self, name: &str) -> Option<&'a [u8]> {
        self.fields.iter().find(|(n, _)| *n == name.as_bytes()).map(|(_, value)| *value)
    }

    fn u32(&self, name: &str) -> Option<u32> {
        Some(u32::from_le_bytes(self.get(name)?.try_into().ok()?))
    }

    fn text(&self, name: &str) -> Option<String> {
        std::str::from_utf8(self.get(name)?).ok().map(str::to_string)
    }
}

/// Reads every record of the bag at `path` and keeps the messages of
/// EuRoC's topics. IMU stamps that go backwards are an error naming the
/// message; the other streams are sorted by the caller, as ASL files are.
pub(crate) fn read(path: &Path) -> Result<BagStreams> {
    let label = path.display().to_string();
    let file = File::open(path).with_context(|| format!("opening {label}"))?;
    let size = file.metadata().with_context(|| format!("reading the size of {label}"))?.len();
    let mut cursor = Cursor { file: BufReader::with_capacity(1 << 20, file), position: 0, size, label };
    let mut magic = [0u8; MAGIC.len()];
    cursor.read_exact(&mut magic)?;
    if magic != MAGIC {
        bail!("{}: not a ROS 1 bag of format 2.0 (it does not start with `#ROSBAG V2.0`)", cursor.label);
    }
    let mut reader =
        BagReader { connections: HashMap::new(), streams: BagStreams::default(), imu_messages: 0 };
    let mut header = Vec::new();
    let mut data = Vec::new();
    while cursor.position < size {
        reader.record(&mut cursor, size, &mut header, &mut data)?;
    }
    let mut streams = reader.streams;
    let mut topics: Vec<String> = reader.connections.into_values().map(|c| c.topic).collect();
    topics.sort();
    topics.dedup();
    streams.topics = topics;
    Ok(streams)
}

struct BagReader {
    connections: HashMap<u32, Connection>,
    streams: BagStreams,
    imu_messages: usize,
}

/// Where a record starts, where its data starts, and the data's length.
#[derive(Clone, Copy)]
struct RecordAt {
    start: u64,
    data_at: u64,
    data_length: u64,
}

impl BagReader {
    /// Reads the record at the cursor, which must end by `end` (the file's
    /// end, or its chunk's).
    fn record(
        &mut self,
        cursor: &mut Cursor,
        end: u64,
        header: &mut Vec<u8>,
        data: &mut Vec<u8>,
    ) -> Result<()> {
        let start = cursor.position;
        cursor.block(end, MAX_SMALL_RECORD, "record header", header)?;
        let Some(fields) = Header::parse(header) else {
            return cursor.corrupt(start, format_args!("a record header that is not name=value fields"));
        };
        let Some(op) = fields.get("op").and_then(|op| op.first().copied()).and_then(Op::from_byte) else {
            return cursor.corrupt(start, format_args!("a record without a known `op`"));
        };
        let data_at = cursor.position;
        let data_length = u64::from(cursor.u32()?);
        if data_length > end.saturating_sub(cursor.position) {
            return cursor.corrupt(
                data_at,
                format_args!("record data of {data_length} bytes, past its end at offset {end}"),
            );
        }
        let data_end = cursor.position + data_length;
        match op {
            Op::Chunk => {
                let compression = fields.text("compression").unwrap_or_default();
                if compression != "none" {
                    bail!(
                        "{}: the chunk at offset {start} is `{compression}`-compressed; kanodo reads uncompressed bags (as EuRoC publishes them): `rosbag decompress` makes one",
                        cursor.label
                    );
                }
                while cursor.position < data_end {
                    self.record(cursor, data_end, header, data)?;
                }
            }
            Op::Connection => {
                self.connection(cursor, &fields, RecordAt { start, data_at, data_length }, data)?
            }
            Op::MessageData => {
                self.message_data(cursor, &fields, RecordAt { start, data_at, data_length }, data)?
            }
            Op::BagHeader | Op::IndexData | Op::ChunkInfo => {}
        }
        if cursor.position > data_end {
            return cursor.corrupt(start, format_args!("a record whose contents run past its data length"));
        }
        cursor.skip(data_end - cursor.position)
    }

    /// A connection record: a topic and its message type, checked against
    /// EuRoC's where kanodo reads the topic.
    fn connection(
        &mut self,
        cursor: &mut Cursor,
        fields: &Header,
        at: RecordAt,
        data: &mut Vec<u8>,
    ) -> Result<()> {
        let RecordAt { start, data_at, data_length } = at;
        let (Some(id), Some(topic)) = (fields.u32("conn"), fields.text("topic")) else {
            return cursor.corrupt(start, format_args!("a connection record without `conn` and `topic`"));
        };
        if data_length > u64::from(MAX_SMALL_RECORD) {
            return cursor.corrupt(data_at, format_args!("a connection header of {data_length} bytes"));
        }
        data.resize(data_length as usize, 0);
        cursor.read_exact(data)?;
        let Some(kind) = Header::parse(data).and_then(|h| h.text("type")) else {
            return cursor.corrupt(data_at, format_args!("a connection on {topic} without a `type`"));
        };
        let stream = match TOPICS.iter().find(|(t, _, _)| *t == topic) {
            Some((_, stream, expected)) if expected.name() == kind => Some((*stream, *expected)),
            Some((_, _, expected)) => bail!(
                "{}: {topic} is {kind}, but EuRoC's {topic} is {} (connection record at offset {start})",
                cursor.label,
                expected.name()
            ),
            None => None,
        };
        self.connections.insert(id, Connection { topic, stream });
        Ok(())
    }

    /// A message record: decoded where its connection's topic is one kanodo
    /// reads, skipped otherwise.
    fn message_data(
        &mut self,
        cursor: &mut Cursor,
        fields: &Header,
        at: RecordAt,
        data: &mut Vec<u8>,
    ) -> Result<()> {
        let RecordAt { start, data_length, .. } = at;
        let Some(id) = fields.u32("conn") else {
            return cursor.corrupt(start, format_args!("a message record without `conn`"));
        };
        let Some(connection) = self.connections.get(&id) else {
            return cursor.corrupt(
                start,
                format_args!("a message on connection {id}, which no record before it defines"),
            );
        };
        if let Some((stream, kind)) = connection.stream {
            let topic = connection.topic.clone();
            self.message(cursor, data_length, stream, kind, &topic, data)
                .with_context(|| format!("{}: the {topic} message at offset {start}", cursor.label))?;
        }
        Ok(())
    }

    /// Decodes one message of a topic kanodo reads; leaves the cursor
    /// inside the message when it skips (image pixels).
    fn message(
        &mut self,
        cursor: &mut Cursor,
        length: u64,
        stream: Stream,
        kind: MessageType,
        topic: &str,
        data: &mut Vec<u8>,
    ) -> Result<()> {
        if kind == MessageType::Image {
            return self.image(cursor, length, stream, data);
        }
        if length > u64::from(MAX_SMALL_RECORD) {
            bail!("{length} bytes, more than a {} has", kind.name());
        }
        data.resize(length as usize, 0);
        cursor.read_exact(data)?;
        let mut fields = Ros1 { bytes: data, at: 0 };
        let t_ns = fields.header_stamp()?;
        match kind {
            MessageType::Imu => {
                let _orientation = fields.f64s::<4>()?;
                let _covariance = fields.f64s::<9>()?;
                let gyro = fields.f64s::<3>()?;
                let _covariance = fields.f64s::<9>()?;
                let accel = fields.f64s::<3>()?;
                let _covariance = fields.f64s::<9>()?;
                fields.finish()?;
                if let Some(previous) = self.streams.imu.last().map(|s| s.t_ns).filter(|p| t_ns < *p) {
                    bail!(
                        "IMU stamps go backwards: message {} of {topic} is stamped {t_ns} ns, before the {previous} ns of the one before it",
                        self.imu_messages
                    );
                }
                self.imu_messages += 1;
                self.streams.imu.push(ImuSample { t_ns, gyro, accel });
            }
            MessageType::TransformStamped => {
                let _child_frame_id = fields.string()?;
                let position = fields.f64s::<3>()?;
                let [x, y, z, w] = fields.f64s::<4>()?;
                fields.finish()?;
                self.streams.vicon.push(PoseSample { t_ns, position, orientation_wxyz: [w, x, y, z] });
            }
            MessageType::PointStamped => {
                let position = fields.f64s::<3>()?;
                fields.finish()?;
                self.streams.leica.push(PositionSample { t_ns, position });
            }
            // Returned above, before the pixels were read.
            MessageType::Image => unreachable!("images are read by `image`"),
        }
        Ok(())
    }

    /// An image message: its header and encoding read and checked (mono8,
    /// the pixel count its size and step give), its pixels only located in
    /// the bag, for the frames to be encoded later.
    fn image(&mut self, cursor: &mut Cursor, length: u64, stream: Stream, data: &mut Vec<u8>) -> Result<()> {
        let message_at = cursor.position;
        // Everything before the pixels: a header (with its frame id) and an
        // encoding, which are short; the pixels are skipped.
        let prefix = length.min(4096) as usize;
        data.resize(prefix, 0);
        cursor.read_exact(data)?;
        let mut fields = Ros1 { bytes: data, at: 0 };
        let image = fields.image_prefix()?;
        let pixel_bytes = u64::from(image.height) * u64::from(image.step);
        if u64::from(image.data_length) != pixel_bytes || image.step < image.width {
            bail!(
                "{} pixel bytes for {}x{} with a row step of {}",
                image.data_length,
                image.width,
                image.height,
                image.step
            );
        }
        if image.encoding != "mono8" {
            bail!("encoding `{}`; kanodo reads EuRoC's mono8 images", image.encoding);
        }
        if fields.at as u64 + pixel_bytes != length {
            bail!("{length} bytes, but its fields and pixels take {}", fields.at as u64 + pixel_bytes);
        }
        let pixels = BagPixels {
            offset: message_at + fields.at as u64,
            width: image.width,
            height: image.height,
            step: image.step,
        };
        let index = match self.streams.images.iter().position(|(s, _)| *s == stream) {
            Some(index) => index,
            None => {
                self.streams.images.push((stream, Vec::new()));
                self.streams.images.len() - 1
            }
        };
        self.streams.images[index].1.push(BagImage { t_ns: image.t_ns, pixels });
        Ok(())
    }
}

/// The fields of a sensor_msgs/Image before its pixels.
struct ImagePrefix {
    t_ns: i64,
    height: u32,
    width: u32,
    encoding: String,
    step: u32,
    data_length: u32,
}

/// ROS 1 serialization of one message, read field by field.
struct Ros1<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Ros1<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8]> {
        match self.bytes.get(self.at..self.at.saturating_add(n)) {
            Some(bytes) => {
                self.at += n;
                Ok(bytes)
            }
            None => bail!("the message ends at byte {} inside a field of {n} bytes", self.bytes.len()),
        }
    }

    fn u32(&mut self) -> Result<u32> {
        // take(4) returned exactly 4 bytes.
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }

    fn f64s<const N: usize>(&mut self) -> Result<[f64; N]> {
        let mut values = [0.0; N];
        for value in &mut values {
            // take(8) returned exactly 8 bytes.
            *value = f64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes"));
        }
        Ok(values)
    }

    fn string(&mut self) -> Result<String> {
        let length = self.u32()? as usize;
        let bytes = self.take(length)?;
        String::from_utf8(bytes.to_vec()).map_err(|_| anyhow::anyhow!("a string field that is not UTF-8"))
    }

    /// std_msgs/Header (seq, stamp, frame_id): the stamp in nanoseconds.
    fn header_stamp(&mut self) -> Result<i64> {
        let _seq = self.u32()?;
        let seconds = self.u32()?;
        let nanoseconds = self.u32()?;
        if nanoseconds >= 1_000_000_000 {
            bail!("a stamp with {nanoseconds} nanoseconds");
        }
        let _frame_id = self.string()?;
        Ok(i64::from(seconds) * 1_000_000_000 + i64::from(nanoseconds))
    }

    fn image_prefix(&mut self) -> Result<ImagePrefix> {
        let t_ns = self.header_stamp()?;
        let height = self.u32()?;
        let width = self.u32()?;
        let encoding = self.string()?;
        let _is_bigendian = self.take(1)?;
        let step = self.u32()?;
        let data_length = self.u32()?;
        Ok(ImagePrefix { t_ns, height, width, encoding, step, data_length })
    }

    fn finish(&self) -> Result<()> {
        if self.at != self.bytes.len() {
            bail!("{} bytes left after its last field", self.bytes.len() - self.at);
        }
        Ok(())
    }
}

/// One image's pixels, `width` bytes per row (any row padding dropped).
/// A positioned read, so several threads can read images of one open file.
pub(crate) fn read_pixels(file: &File, label: &str, pixels: &BagPixels) -> Result<Vec<u8>> {
    let (width, height, step) = (pixels.width as usize, pixels.height as usize, pixels.step as usize);
    let mut rows = vec![0u8; height * step];
    file.read_exact_at(&mut rows, pixels.offset).with_context(|| {
        format!("{label}: reading the image at offset {} (truncated meanwhile?)", pixels.offset)
    })?;
    if step == width {
        return Ok(rows);
    }
    Ok(rows.chunks_exact(step).flat_map(|row| &row[..width]).copied().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_fields_split_at_the_first_equals_sign() {
        let mut bytes = Vec::new();
        for field in [&b"op=\x07"[..], b"topic=/a=b"] {
            bytes.extend((field.len() as u32).to_le_bytes());
            bytes.extend(field);
        }
        let header = Header::parse(&bytes).unwrap();
        assert_eq!(header.get("op"), Some(&b"\x07"[..]));
        assert_eq!(header.text("topic").as_deref(), Some("/a=b"));
        assert!(Header::parse(&bytes[..bytes.len() - 1]).is_none(), "a field cut short");
    }

    #[test]
    fn every_euroc_stream_but_ground_truth_has_a_topic() {
        for stream in Stream::ALL {
            assert_eq!(topic_of(stream).is_some(), stream != Stream::GroundTruth, "{stream}");
        }
    }
}
