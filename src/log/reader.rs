//! Reading MCAP files back: the summary first, then only the chunks that hold
//! the wanted channels, through positioned reads of the file (no mapping, so
//! a file truncated by another process is an error, not a SIGBUS).

use super::decompress::{Lz4Chunks, ZstdChunks};
use super::schemas::{pose_parts, xyzw_to_wxyz, RosFloat64MultiArray, RosImu};
use super::{topics, IMAGE_TOPIC_SUFFIX, RECORDING_METADATA};
use crate::recording::{GroundTruthSample, ImuSample};
use anyhow::{bail, Context, Result};
use foxglove::schemas::{CompressedImage, PoseInFrame, PosesInFrame};
use foxglove::Decode;
use mcap::records::MessageHeader;
use mcap::sans_io::indexed_reader::{IndexedReadEvent, IndexedReader, IndexedReaderOptions, ReadOrder};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use mcap::Channel;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// The streams `evaluate` needs, read back from a file [`super::LogWriter`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedRecording {
    pub imu: Vec<ImuSample>,
    /// Poses joined by timestamp with velocity and biases where present.
    pub ground_truth: Vec<GroundTruthSample>,
    /// From the `recording` metadata record, when the file has one.
    pub sequence: Option<String>,
    /// Names of all metadata records, in file order.
    pub metadata_names: Vec<String>,
}

/// The longest record any reader here accepts, so a corrupt length field is
/// an error instead of a huge allocation. No record of a sound file is longer
/// than the file, except one inside a chunk that compresses extremely well,
/// which the 1 GiB floor covers (our chunks hold a few MB).
fn record_length_limit(file_size: u64) -> usize {
    usize::try_from(file_size).unwrap_or(usize::MAX).max(1 << 30)
}

/// The mcap crate's error, with its sources, as one line: a parse error's
/// source is a multi-line, coloured trace of the fields being read, which
/// would break the one-line error the command prints.
fn one_line(error: mcap::McapError) -> anyhow::Error {
    let mut parts = vec![error.to_string()];
    let mut source = std::error::Error::source(&error);
    while let Some(inner) = source {
        parts.push(flatten(&inner.to_string()));
        source = inner.source();
    }
    anyhow::anyhow!("{}", parts.join(": "))
}

/// `text` without ANSI colour sequences, blank or decorative lines and
/// source locations (`at file:line`), its lines joined by spaces.
fn flatten(text: &str) -> String {
    let mut plain = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // An ANSI colour sequence ends with its first letter.
            chars.by_ref().find(char::is_ascii_alphabetic);
        } else {
            plain.push(c);
        }
    }
    let lines: Vec<&str> = plain
        .lines()
        .map(|line| line.trim().trim_start_matches(|c: char| c.is_ascii_digit() || c == ':').trim())
        .filter(|line| !line.is_empty() && !line.starts_with("at ") && !line.contains('━'))
        .collect();
    lines.join(" ")
}

/// An open MCAP file with its summary parsed.
pub(super) struct McapFile {
    file: File,
    size: u64,
    pub path: PathBuf,
    pub summary: mcap::Summary,
}

/// What a file's first bytes say it is, for errors that meet a file of
/// the wrong kind: `an MCAP file`, `a zip archive`, `JSON text`, ...
pub fn kind_of_content(start: &[u8]) -> &'static str {
    const KINDS: [(&[u8], &str); 6] = [
        (mcap::MAGIC, "an MCAP file"),
        (b"PK\x03\x04", "a zip archive"),
        (b"#ROSBAG", "a ROS 1 bag"),
        (b"\x89PNG", "a PNG image"),
        (b"\x28\xb5\x2f\xfd", "a zstd-compressed file"),
        (b"SQLite format 3", "an SQLite database (a rosbag2 .db3?)"),
    ];
    if let Some((_, kind)) = KINDS.iter().find(|(magic, _)| start.starts_with(magic)) {
        return kind;
    }
    match std::str::from_utf8(start) {
        // A prefix may end inside a multi-byte character.
        Err(e) if e.valid_up_to() + 4 < start.len() => "binary data",
        _ if start.trim_ascii_start().first().is_some_and(|&b| b == b'{' || b == b'[') => "JSON text",
        _ if start.is_empty() => "an empty file",
        _ => "text",
    }
}

/// Fails, naming what the file is instead, unless it starts with MCAP's magic.
fn refuse_other_formats(file: &mut File, path: &Path) -> Result<()> {
    let mut start = Vec::with_capacity(64);
    file.by_ref().take(64).read_to_end(&mut start).with_context(|| format!("reading {}", path.display()))?;
    file.rewind().with_context(|| format!("seeking in {}", path.display()))?;
    if !start.starts_with(mcap::MAGIC) {
        bail!("{} is not an MCAP file (it is {})", path.display(), kind_of_content(&start));
    }
    Ok(())
}

impl McapFile {
    pub fn open(path: &Path) -> Result<Self> {
        let mut file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
        refuse_other_formats(&mut file, path)?;
        let size = file.metadata().with_context(|| format!("reading the size of {}", path.display()))?.len();
        let mut reader = SummaryReader::new_with_options(
            SummaryReaderOptions::default()
                .with_file_size(size)
                .with_record_length_limit(record_length_limit(size)),
        );
        while let Some(event) = reader.next_event() {
            match event.map_err(one_line).with_context(|| {
                format!("{} is not a complete MCAP file (truncated or corrupt)", path.display())
            })? {
                SummaryReadEvent::ReadRequest(need) => {
                    let read = file
                        .read(reader.insert(need))
                        .with_context(|| format!("reading {}", path.display()))?;
                    reader.notify_read(read);
                }
                SummaryReadEvent::SeekRequest(to) => {
                    let position = file.seek(to).with_context(|| format!("seeking in {}", path.display()))?;
                    reader.notify_seeked(position);
                }
            }
        }
        let Some(summary) = reader.finish() else {
            bail!("{} has no MCAP summary section (was it written to the end?)", path.display());
        };
        Ok(Self { file, size, path: path.to_path_buf(), summary })
    }

    /// Reads `length` bytes at `offset`, which must lie inside the file (a
    /// corrupt index must not make us allocate what the file cannot hold).
    pub fn read_at(&mut self, offset: u64, length: usize, buffer: &mut Vec<u8>) -> Result<()> {
        if offset.checked_add(length as u64).is_none_or(|end| end > self.size) {
            bail!(
                "{}: a record of {length} bytes at offset {offset} would end past the end of the file ({} bytes; truncated or corrupt)",
                self.path.display(),
                self.size
            );
        }
        buffer.resize(length, 0);
        self.file
            .seek(SeekFrom::Start(offset))
            .with_context(|| format!("seeking in {}", self.path.display()))?;
        self.file.read_exact(buffer).with_context(|| {
            format!("{} ends inside a record at offset {offset} (truncated)", self.path.display())
        })
    }

    /// Calls `visit` for every message in file order, of the channels whose
    /// topic is in `topics` (all channels when `None`), decompressing only the
    /// chunks whose message index names one of them. `visit` also gets the
    /// number of chunks read so far, which changes exactly when a message
    /// comes from the next chunk (chunks are loaded one at a time in file
    /// order). Returns the number of chunks read.
    pub fn for_each_message(
        &mut self,
        topics: Option<&[&str]>,
        mut visit: impl FnMut(&Channel<'static>, &MessageHeader, &[u8], usize) -> Result<()>,
    ) -> Result<usize> {
        let mut options = IndexedReaderOptions::new()
            .with_order(ReadOrder::File)
            .with_record_length_limit(record_length_limit(self.size));
        // Guard for mcap 0.26.0 (`sans_io/indexed_reader.rs` tests
        // `channel_ids.is_empty()`): an `include_topics` filter that matches
        // no channel is taken as no filter, and every message of the file
        // comes back. So the wanted topics are checked against the summary
        // first, and every message is checked again below. Drop both once
        // the crate returns nothing for such a filter (the test
        // `a_filter_matching_no_channel_reads_nothing` will say so).
        let wanted: Option<BTreeSet<&str>> = topics.map(|topics| topics.iter().copied().collect());
        if let Some(wanted) = &wanted {
            if !self.summary.channels.values().any(|channel| wanted.contains(channel.topic.as_str())) {
                return Ok(0);
            }
            options = options.include_topics(wanted.iter().copied());
        }
        let mut reader = IndexedReader::new_with_options(&self.summary, options)
            .map_err(one_line)
            .with_context(|| format!("indexing the chunks of {}", self.path.display()))?;
        reader.add_decompressor(ZstdChunks::default()).map_err(one_line)?;
        reader.add_decompressor(Lz4Chunks::default()).map_err(one_line)?;
        let mut buffer = Vec::new();
        let mut chunks_read = 0;
        while let Some(event) = reader.next_event() {
            match event
                .map_err(one_line)
                .with_context(|| format!("reading messages of {}", self.path.display()))?
            {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    self.read_at(offset, length, &mut buffer)?;
                    reader.insert_chunk_record_data(offset, &buffer).map_err(one_line).with_context(
                        || format!("decompressing the chunk at offset {offset} of {}", self.path.display()),
                    )?;
                    chunks_read += 1;
                }
                IndexedReadEvent::Message { header, data } => {
                    let channel = self.summary.channels.get(&header.channel_id).with_context(|| {
                        format!(
                            "{}: message on channel {} that the summary does not list",
                            self.path.display(),
                            header.channel_id
                        )
                    })?;
                    if wanted.as_ref().is_none_or(|wanted| wanted.contains(channel.topic.as_str())) {
                        visit(channel, &header, data, chunks_read)?;
                    }
                }
            }
        }
        Ok(chunks_read)
    }

    /// Names of the metadata records, in file order.
    pub fn metadata_names(&self) -> Vec<String> {
        let mut indexes: Vec<_> = self.summary.metadata_indexes.iter().collect();
        indexes.sort_by_key(|index| index.offset);
        indexes.iter().map(|index| index.name.clone()).collect()
    }

    /// Reads one metadata record through its index.
    pub fn metadata(&mut self, index: &mcap::records::MetadataIndex) -> Result<mcap::records::Metadata> {
        match self.indexed_record(index.offset, index.length, "metadata")? {
            mcap::records::Record::Metadata(metadata) => Ok(metadata),
            _ => bail!(
                "{}: the metadata index at offset {} points at another record",
                self.path.display(),
                index.offset
            ),
        }
    }

    /// Reads one attachment record through its index.
    pub fn attachment(
        &mut self,
        index: &mcap::records::AttachmentIndex,
    ) -> Result<mcap::Attachment<'static>> {
        match self.indexed_record(index.offset, index.length, "attachment")? {
            mcap::records::Record::Attachment { header, data, .. } => Ok(mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name,
                media_type: header.media_type,
                data: std::borrow::Cow::Owned(data.into_owned()),
            }),
            _ => bail!(
                "{}: the attachment index at offset {} points at another record",
                self.path.display(),
                index.offset
            ),
        }
    }

    /// The library field of the Header record, which follows the magic.
    pub fn header_library(&mut self) -> Result<String> {
        let mut prefix = Vec::new();
        self.read_at(mcap::MAGIC.len() as u64, 9, &mut prefix)?;
        // read_at filled exactly 9 bytes: the opcode, then the u64 body length.
        let body_length = u64::from_le_bytes(prefix[1..9].try_into().expect("8 bytes"));
        if prefix[0] != mcap::records::op::HEADER || body_length > 1 << 20 {
            bail!("{} does not start with an MCAP header record", self.path.display());
        }
        match self.indexed_record(mcap::MAGIC.len() as u64, 9 + body_length, "header")? {
            mcap::records::Record::Header(header) => Ok(header.library),
            _ => bail!("{} does not start with an MCAP header record", self.path.display()),
        }
    }

    fn indexed_record(
        &mut self,
        offset: u64,
        length: u64,
        what: &str,
    ) -> Result<mcap::records::Record<'static>> {
        // Opcode (1 byte) and record length (8 bytes) precede the body.
        let length = usize::try_from(length).context("record longer than memory")?;
        if length < 9 {
            bail!("{}: {what} index at offset {offset} has length {length}", self.path.display());
        }
        let mut buffer = Vec::new();
        self.read_at(offset, length, &mut buffer)?;
        let record = mcap::parse_record(buffer[0], &buffer[9..]).map_err(one_line).with_context(|| {
            format!("parsing the {what} record at offset {offset} of {}", self.path.display())
        })?;
        Ok(record.into_owned())
    }
}

/// Reads IMU and ground truth back, bit-identical to what was written.
pub fn read_recording(path: &Path) -> Result<LoggedRecording> {
    let mut file = McapFile::open(path)?;
    let mut imu = Vec::new();
    let mut poses = Vec::new();
    let mut vectors: HashMap<&'static str, BTreeMap<i64, [f64; 3]>> = HashMap::new();
    let wanted = [
        topics::IMU,
        topics::GROUND_TRUTH_POSE,
        topics::GROUND_TRUTH_VELOCITY,
        topics::GROUND_TRUTH_GYRO_BIAS,
        topics::GROUND_TRUTH_ACCEL_BIAS,
    ];
    let display = path.display().to_string();
    file.for_each_message(Some(&wanted), |channel, header, data, _| {
        let t_ns = i64::try_from(header.log_time)
            .with_context(|| format!("{display}: log time {} beyond i64", header.log_time))?;
        let context = || format!("{display}: decoding the message on {} at {t_ns} ns", channel.topic);
        match channel.topic.as_str() {
            topics::IMU => {
                let message: RosImu = cdr::deserialize(data).with_context(context)?;
                imu.push(ImuSample {
                    t_ns,
                    gyro: message.angular_velocity.to_array(),
                    accel: message.linear_acceleration.to_array(),
                });
            }
            topics::GROUND_TRUTH_POSE => {
                let message = PoseInFrame::decode(data).with_context(context)?;
                let (position, orientation) = pose_parts(message.pose.as_ref()).with_context(context)?;
                poses.push((t_ns, position, orientation));
            }
            topic => {
                let message: RosFloat64MultiArray = cdr::deserialize(data).with_context(context)?;
                let vector: [f64; 3] = message.data.as_slice().try_into().with_context(|| {
                    format!("{}: expected 3 values, found {}", context(), message.data.len())
                })?;
                // `wanted` lists every topic that reaches this arm.
                let key = wanted.iter().find(|w| **w == topic).expect("topic is one of the wanted ones");
                vectors.entry(key).or_default().insert(t_ns, vector);
            }
        }
        Ok(())
    })?;
    let lookup = |topic: &str, t_ns: i64| vectors.get(topic).and_then(|m| m.get(&t_ns)).copied();
    let ground_truth = poses
        .into_iter()
        .map(|(t_ns, position, orientation)| GroundTruthSample {
            t_ns,
            position,
            orientation_wxyz: xyzw_to_wxyz(orientation),
            velocity: lookup(topics::GROUND_TRUTH_VELOCITY, t_ns),
            gyro_bias: lookup(topics::GROUND_TRUTH_GYRO_BIAS, t_ns),
            accel_bias: lookup(topics::GROUND_TRUTH_ACCEL_BIAS, t_ns),
        })
        .collect();
    let sequence =
        match file.summary.metadata_indexes.iter().find(|index| index.name == RECORDING_METADATA).cloned() {
            Some(index) => file.metadata(&index)?.metadata.get("sequence").cloned(),
            None => None,
        };
    Ok(LoggedRecording { imu, ground_truth, sequence, metadata_names: file.metadata_names() })
}

/// What metadata and attachment indexes share: a name and where the record is.
pub(super) trait NamedRecordIndex: Clone {
    fn name(&self) -> &str;
    fn offset(&self) -> u64;
}

impl NamedRecordIndex for mcap::records::MetadataIndex {
    fn name(&self) -> &str {
        &self.name
    }
    fn offset(&self) -> u64 {
        self.offset
    }
}

impl NamedRecordIndex for mcap::records::AttachmentIndex {
    fn name(&self) -> &str {
        &self.name
    }
    fn offset(&self) -> u64 {
        self.offset
    }
}

/// The index of the last record called `name` in the file, if any.
pub(super) fn last_named<T: NamedRecordIndex>(indexes: &[T], name: &str) -> Option<T> {
    indexes.iter().filter(|index| index.name() == name).max_by_key(|index| index.offset()).cloned()
}

/// The indexes whose names are not in `replaced`, in file order.
pub(super) fn kept_in_file_order<T: NamedRecordIndex>(indexes: &[T], replaced: &BTreeSet<&str>) -> Vec<T> {
    let mut kept: Vec<T> = indexes.iter().filter(|index| !replaced.contains(index.name())).cloned().collect();
    kept.sort_by_key(|index| index.offset());
    kept
}

/// The key/value pairs of the last metadata record called `name`, if any.
pub fn read_metadata(path: &Path, name: &str) -> Result<Option<BTreeMap<String, String>>> {
    let mut file = McapFile::open(path)?;
    match last_named(&file.summary.metadata_indexes, name) {
        Some(index) => Ok(Some(file.metadata(&index)?.metadata)),
        None => Ok(None),
    }
}

/// The bytes of the last attachment called `name`, if any.
pub fn read_attachment(path: &Path, name: &str) -> Result<Option<Vec<u8>>> {
    let mut file = McapFile::open(path)?;
    match last_named(&file.summary.attachment_indexes, name) {
        Some(index) => Ok(Some(file.attachment(&index)?.data.into_owned())),
        None => Ok(None),
    }
}

/// A topic's messages as (log time in ns, values).
pub type Series = Vec<(i64, Vec<f64>)>;

/// The messages of one annotation topic as (log time, values): a
/// Float64MultiArray gives its data, a PoseInFrame its position, a
/// PosesInFrame (a path) one entry per pose at the message's time.
pub fn read_series(path: &Path, topic: &str) -> Result<Series> {
    Ok(read_series_of(path, &[topic])?.remove(topic).unwrap_or_default())
}

/// Every message on `topic` as stored: its log time and its bytes, in file
/// order (what a comparison of two files' channels byte for byte reads).
pub fn read_messages(path: &Path, topic: &str) -> Result<Vec<(u64, Vec<u8>)>> {
    let mut file = McapFile::open(path)?;
    let mut out = Vec::new();
    file.for_each_message(Some(&[topic]), |_, header, data, _| {
        out.push((header.log_time, data.to_vec()));
        Ok(())
    })?;
    Ok(out)
}

/// A pose at a time: log time \[ns\], position \[m\] and orientation (x, y, z, w).
pub type StampedPose = (i64, [f64; 3], [f64; 4]);

/// Every `foxglove.PoseInFrame` on `topic`.
pub fn read_poses(path: &Path, topic: &str) -> Result<Vec<StampedPose>> {
    let mut file = McapFile::open(path)?;
    let display = path.display().to_string();
    let mut out = Vec::new();
    file.for_each_message(Some(&[topic]), |channel, header, data, _| {
        let t_ns = i64::try_from(header.log_time)
            .with_context(|| format!("{display}: log time {} beyond i64", header.log_time))?;
        let context = || format!("{display}: decoding the pose on {} at {t_ns} ns", channel.topic);
        let message = PoseInFrame::decode(data).with_context(context)?;
        let (position, orientation) = pose_parts(message.pose.as_ref()).with_context(context)?;
        out.push((t_ns, position, orientation));
        Ok(())
    })?;
    Ok(out)
}

/// The orientation (x, y, z, w) of every `foxglove.PoseInFrame` on `topic`, with its log time.
pub fn read_pose_attitudes(path: &Path, topic: &str) -> Result<Vec<(i64, [f64; 4])>> {
    Ok(read_poses(path, topic)?.into_iter().map(|(t, _, q)| (t, q)).collect())
}

/// [`read_series`] of several topics in one pass over the file, by topic (a
/// topic without messages is absent).
pub fn read_series_of(path: &Path, topics: &[&str]) -> Result<BTreeMap<String, Series>> {
    let mut file = McapFile::open(path)?;
    let display = path.display().to_string();
    let mut out: BTreeMap<String, Series> = BTreeMap::new();
    file.for_each_message(Some(topics), |channel, header, data, _| {
        let topic = channel.topic.as_str();
        let t_ns = i64::try_from(header.log_time)
            .with_context(|| format!("{display}: log time {} beyond i64", header.log_time))?;
        let context = || format!("{display}: decoding the message on {topic} at {t_ns} ns");
        let series = out.entry(channel.topic.clone()).or_default();
        let schema = channel.schema.as_ref().map_or("", |s| s.name.as_str());
        match schema {
            "foxglove.PoseInFrame" => {
                let message = PoseInFrame::decode(data).with_context(context)?;
                let (position, _) = pose_parts(message.pose.as_ref()).with_context(context)?;
                series.push((t_ns, position.to_vec()));
            }
            "foxglove.PosesInFrame" => {
                let message = PosesInFrame::decode(data).with_context(context)?;
                for pose in &message.poses {
                    series.push((t_ns, pose_parts(Some(pose)).with_context(context)?.0.to_vec()));
                }
            }
            _ => {
                let message: RosFloat64MultiArray = cdr::deserialize(data).with_context(context)?;
                series.push((t_ns, message.data));
            }
        }
        Ok(())
    })?;
    Ok(out)
}

/// One camera frame read back from a file, with the PNG bytes as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedFrame {
    /// `cam0` or `cam1`: the topic `/<camera>/image_raw` without decoration.
    pub camera: String,
    pub t_ns: i64,
    pub png: Vec<u8>,
}

/// Reads every camera frame back (all in memory: for tests and small files).
pub fn read_images(path: &Path) -> Result<Vec<LoggedFrame>> {
    let mut file = McapFile::open(path)?;
    let image_topics: Vec<String> = file
        .summary
        .channels
        .values()
        .filter(|c| c.topic.ends_with(IMAGE_TOPIC_SUFFIX))
        .map(|c| c.topic.clone())
        .collect();
    let wanted: Vec<&str> = image_topics.iter().map(String::as_str).collect();
    let mut frames = Vec::new();
    let display = path.display().to_string();
    file.for_each_message(Some(&wanted), |channel, header, data, _| {
        let image = CompressedImage::decode(data).with_context(|| {
            format!("{display}: decoding the image on {} at {} ns", channel.topic, header.log_time)
        })?;
        let camera = channel.topic.trim_start_matches('/').trim_end_matches(IMAGE_TOPIC_SUFFIX).to_string();
        let t_ns = i64::try_from(header.log_time)
            .with_context(|| format!("{display}: log time {} beyond i64", header.log_time))?;
        frames.push(LoggedFrame { camera, t_ns, png: image.data.to_vec() });
        Ok(())
    })?;
    Ok(frames)
}

/// Checks the whole file: structure, every chunk CRC, the data-section CRC and
/// the summary CRC.
pub fn validate(path: &Path) -> Result<()> {
    let mut file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    refuse_other_formats(&mut file, path)?;
    let size = file.metadata().with_context(|| format!("reading the size of {}", path.display()))?.len();
    let options = LinearReaderOptions::default()
        .with_record_length_limit(record_length_limit(size))
        .with_validate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true)
        .with_check_finishes_after_end_magic(true);
    let mut reader = LinearReader::new_with_options(options);
    reader.add_decompressor(ZstdChunks::default()).map_err(one_line)?;
    reader.add_decompressor(Lz4Chunks::default()).map_err(one_line)?;
    let mut footer_seen = false;
    while let Some(event) = reader.next_event() {
        match event.map_err(one_line).with_context(|| format!("{} fails validation", path.display()))? {
            LinearReadEvent::ReadRequest(need) => {
                let read =
                    file.read(reader.insert(need)).with_context(|| format!("reading {}", path.display()))?;
                reader.notify_read(read);
            }
            LinearReadEvent::Record { opcode, .. } => footer_seen |= opcode == mcap::records::op::FOOTER,
        }
    }
    if !footer_seen {
        bail!("{} fails validation: no footer record", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::LogWriter;

    #[test]
    fn reading_imu_touches_only_the_chunks_that_hold_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let mut writer = LogWriter::create(&path).unwrap();
        let imu = |i: i64| ImuSample { t_ns: 1_000_000_000 + i, gyro: [0.0; 3], accel: [0.0; 3] };
        for i in 0..100 {
            writer.write_imu(&imu(i)).unwrap();
        }
        writer.end_stream().unwrap();
        // Several image chunks (4 MB each) interleaved in time with the IMU.
        let frame = vec![7u8; 1 << 20];
        for i in 0..12 {
            writer.write_frame("cam0", 1_000_000_000 + i * 10, &frame, None).unwrap();
        }
        writer.end_stream().unwrap();
        for i in 100..200 {
            writer.write_imu(&imu(i)).unwrap();
        }
        writer.finish().unwrap();

        let mut file = McapFile::open(&path).unwrap();
        let total_chunks = file.summary.chunk_indexes.len();
        assert!(total_chunks >= 4, "{total_chunks} chunks");
        let mut imu_messages = 0;
        let chunks_read = file.for_each_message(Some(&[topics::IMU]), |_, _, _, _| {
            imu_messages += 1;
            Ok(())
        });
        assert_eq!((chunks_read.unwrap(), imu_messages), (2, 200));
        assert_eq!(read_recording(&path).unwrap().imu.len(), 200);
    }

    /// A file with camera frames only: none of `read_recording`'s topics.
    fn frames_only(path: &Path) {
        let mut writer = LogWriter::create(path).unwrap();
        for i in 0..3 {
            writer.write_frame("cam0", 1_000_000_000 + i * 10, &[7u8; 64], None).unwrap();
        }
        writer.finish().unwrap();
    }

    #[test]
    fn mcap_0_26_takes_a_filter_matching_no_channel_as_no_filter() {
        // The upstream behaviour the guard in `for_each_message` covers. When
        // this fails, the crate is fixed: remove the guard and this test.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("frames.mcap");
        frames_only(&path);
        let bytes = std::fs::read(&path).unwrap();
        let file = McapFile::open(&path).unwrap();
        let options = IndexedReaderOptions::new().include_topics(["/nowhere"]);
        let mut reader = IndexedReader::new_with_options(&file.summary, options).unwrap();
        let mut messages = 0;
        while let Some(event) = reader.next_event() {
            match event.unwrap() {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    let start = usize::try_from(offset).unwrap();
                    reader.insert_chunk_record_data(offset, &bytes[start..start + length]).unwrap();
                }
                IndexedReadEvent::Message { .. } => messages += 1,
            }
        }
        assert_eq!(messages, 3, "mcap 0.26.0 returns every message for such a filter");
    }

    #[test]
    fn a_filter_matching_no_channel_reads_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("frames.mcap");
        frames_only(&path);
        let mut file = McapFile::open(&path).unwrap();
        let mut visited = 0;
        let chunks = file.for_each_message(Some(&["/nowhere"]), |_, _, _, _| {
            visited += 1;
            Ok(())
        });
        assert_eq!((chunks.unwrap(), visited), (0, 0), "no chunk read, no message visited");
        // The failure this guards against: every message reaching the
        // ground-truth arm and being decoded as a Float64MultiArray.
        let recording = read_recording(&path).unwrap();
        assert!(recording.imu.is_empty() && recording.ground_truth.is_empty());
        assert!(read_series_of(&path, &["/kanodo/kan/dp_pred"]).unwrap().is_empty());
    }

    #[test]
    fn lz4_chunks_of_another_writer_are_read() {
        // Files other tools wrote (ROS 2, Foxglove) may hold lz4 chunks. This
        // one's chunk is a liblz4 frame of two linked blocks, written by the
        // `mcap` Python package (scripts/lz4_fixture.py).
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/lz4/series.mcap");
        let file = McapFile::open(&path).unwrap();
        assert!(file.summary.chunk_indexes.iter().all(|chunk| chunk.compression == "lz4"));
        let series = read_series_of(&path, &["/series"]).unwrap();
        let expected: Vec<_> = (0..1200).map(|i| (5 + i as i64, vec![i as f64, -2.0])).collect();
        assert_eq!(series["/series"], expected);
        validate(&path).unwrap();
    }

    #[test]
    fn a_filter_matching_some_topics_visits_only_those() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mixed.mcap");
        let mut writer = LogWriter::create(&path).unwrap();
        writer.write_imu(&ImuSample { t_ns: 1_000_000_000, gyro: [0.0; 3], accel: [0.0; 3] }).unwrap();
        writer.write_frame("cam0", 1_000_000_001, &[7u8; 64], None).unwrap();
        writer.finish().unwrap();
        let mut file = McapFile::open(&path).unwrap();
        let mut topics_seen = Vec::new();
        file.for_each_message(Some(&[topics::IMU, "/nowhere"]), |channel, _, _, _| {
            topics_seen.push(channel.topic.clone());
            Ok(())
        })
        .unwrap();
        assert_eq!(topics_seen, [topics::IMU]);
    }

    #[test]
    fn a_record_said_to_end_past_the_file_is_refused_before_allocating() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("small.mcap");
        let mut writer = LogWriter::create(&path).unwrap();
        writer.write_imu(&ImuSample { t_ns: 1, gyro: [0.0; 3], accel: [0.0; 3] }).unwrap();
        writer.finish().unwrap();
        let mut file = McapFile::open(&path).unwrap();
        let mut buffer = Vec::new();
        let err = format!("{:#}", file.read_at(16, 512 << 20, &mut buffer).unwrap_err());
        assert!(err.contains("small.mcap") && err.contains("past the end of the file"), "{err}");
        assert_eq!(buffer.capacity(), 0, "nothing allocated");
        assert!(file.read_at(u64::MAX - 4, 8, &mut buffer).is_err(), "an offset near 2^64 does not wrap");
    }

    #[test]
    fn parse_errors_of_the_mcap_crate_become_one_line() {
        // A channel record cut inside its topic string, as the property
        // tests found in a mutated summary: the crate's text is a
        // multi-line, coloured trace of the fields being parsed.
        let garbage = [1, 0, 2, 0, 0xff, 0xff, 0, 0];
        let error = || mcap::parse_record(mcap::records::op::CHANNEL, &garbage).unwrap_err();
        let message = format!("{:#}", anyhow::Error::from(error()));
        assert!(message.contains('\n'), "the crate's own message: {message}");
        let flat = one_line(error()).to_string();
        assert!(!flat.contains('\n') && !flat.contains('\u{1b}') && !flat.contains('━'), "{flat}");
        assert!(flat.contains("Channel"), "what was being parsed stays: {flat}");
    }
}
