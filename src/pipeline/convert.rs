//! `kanodo convert`: a EuRoC recording (zip, folder or ROS 1 bag) into an indexed MCAP.

use crate::atomic::{check_output, AtomicOutput, OutputKind};
use crate::ingest::{self, Frame, IngestOptions, Recording, Selection, Source, StreamChoice};
use crate::interrupt;
use crate::log::{LogWriter, WriteStats};
use crate::progress;
use crate::recording::FrameRef;
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

/// Camera frames read (and for a bag, PNG-encoded in parallel) at a time.
const FRAMES_AT_ONCE: usize = 32;

pub struct ConvertOptions {
    pub input: PathBuf,
    pub output: PathBuf,
    pub ingest: IngestOptions,
    /// The streams and time range to write (everything by default).
    pub selection: Selection,
    pub quiet: bool,
}

/// What one conversion wrote, for the final line.
pub struct ConvertSummary {
    pub line: String,
}

pub fn convert(opts: &ConvertOptions) -> Result<ConvertSummary> {
    let started = Instant::now();
    let inputs = [Some(&opts.input), opts.ingest.ground_truth.as_ref(), opts.ingest.calibration.as_ref()];
    let inputs: Vec<&std::path::Path> = inputs.into_iter().flatten().map(PathBuf::as_path).collect();
    check_output(&opts.output, OutputKind::File, &inputs)?;
    let (recording, mut source) = ingest::open_selected(&opts.input, &opts.ingest, &opts.selection)?;
    let output = AtomicOutput::new(&opts.output)?;
    let mut writer = LogWriter::create(output.temp_path())?;
    write_streams(&mut writer, &recording, &recording_info(opts, &recording))?;
    interrupt::check()?;
    let image_bytes = write_frames(&mut writer, &recording, &mut source, opts.quiet)?;
    interrupt::check()?;
    let stats = writer.finish().with_context(|| format!("finishing {}", opts.output.display()))?;
    output.commit()?;
    Ok(ConvertSummary {
        line: summary_line(opts, &recording, &stats, image_bytes, started.elapsed().as_secs_f64()),
    })
}

/// The `recording` metadata record: where the data came from, what was
/// selected, and what `kanodo info` should say the file lacks (a bag has no
/// ground truth or sensor.yaml files of its own).
fn recording_info(opts: &ConvertOptions, recording: &Recording) -> BTreeMap<String, String> {
    let mut info = BTreeMap::new();
    info.insert("source".to_string(), opts.input.display().to_string());
    if let Some(gt) = &opts.ingest.ground_truth {
        info.insert("ground_truth".to_string(), gt.display().to_string());
    }
    let selection = &opts.selection;
    if selection.streams != StreamChoice::Every {
        info.insert("streams".to_string(), selection.streams.to_string());
    }
    for (key, bound) in [("start", &selection.start), ("end", &selection.end)] {
        if let Some(bound) = bound {
            info.insert(key.to_string(), bound.to_string());
        }
    }
    if let Some(calibration) = &opts.ingest.calibration {
        info.insert("calibration".to_string(), calibration.display().to_string());
    }
    let mut missing = recording.missing_streams.clone();
    if recording.sensors.is_empty() {
        missing.push("calibration (sensor.yaml)".to_string());
    }
    if !missing.is_empty() {
        info.insert("missing".to_string(), missing.join(", "));
    }
    info
}

/// Everything but the camera frames. Streams are written one after
/// another, each closing its chunk, so evaluate can later read IMU and
/// ground truth without touching image chunks. The static frame tree and
/// the camera calibrations hold for the whole recording: both viewers keep
/// the latest message of a topic (Rerun's latest-at, Foxglove's seek
/// backfill), so one at the first sample serves every frame.
fn write_streams(
    writer: &mut LogWriter,
    recording: &Recording,
    info: &BTreeMap<String, String>,
) -> Result<()> {
    // The selection leaves at least one sample (ingest checks).
    let (t0, _) = recording.time_span().context("the recording holds no samples")?;
    writer.write_recording_info(&recording.sequence, info)?;
    writer.write_sensor_configs(&recording.sensors, t0)?;
    for camera in &recording.camera_models {
        writer.write_camera_calibration(camera, t0)?;
    }
    writer.end_stream()?;
    if let Some(noise) = &recording.imu_noise {
        writer.set_imu_noise(noise);
    }
    for s in &recording.imu {
        writer.write_imu(s)?;
    }
    writer.end_stream()?;
    for s in &recording.ground_truth {
        writer.write_ground_truth(s)?;
    }
    writer.end_stream()?;
    for s in &recording.vicon {
        writer.write_vicon(s)?;
    }
    writer.end_stream()?;
    for s in &recording.leica {
        writer.write_leica(s)?;
    }
    writer.end_stream()
}

/// Every camera's frames, one stream per camera; the bytes of their images.
fn write_frames(
    writer: &mut LogWriter,
    recording: &Recording,
    source: &mut Source,
    quiet: bool,
) -> Result<u64> {
    let total_frames: usize = recording.cameras.iter().map(|c| c.frames.len()).sum();
    let bar = progress::bar(total_frames as u64, "frames", quiet);
    bar.set_message("images");
    let mut image_bytes: u64 = 0;
    for camera in &recording.cameras {
        // A bag's frames are PNG-encoded on every core, this many at a time,
        // the next batch while the last one is written: at most two batches
        // are held (a 752x480 frame and its PNG: under 1 MB).
        let mut read: Option<(&[FrameRef], Vec<Frame>)> = None;
        let mut write = |read: Option<(&[FrameRef], Vec<Frame>)>| -> Result<()> {
            for (frame, image) in read.into_iter().flat_map(|(refs, images)| refs.iter().zip(images)) {
                image_bytes += image.png.len() as u64;
                writer.write_frame(&camera.name, frame.t_ns, &image.png, image.span.as_ref())?;
                bar.inc(1);
            }
            Ok(())
        };
        for batch in camera.frames.chunks(FRAMES_AT_ONCE) {
            interrupt::check()?;
            let last = read.take();
            let (images, written) = rayon::join(|| source.read_frames(&camera.name, batch), || write(last));
            written?;
            read = Some((batch, images?));
        }
        write(read)?;
        writer.end_stream()?;
    }
    bar.finish_and_clear();
    Ok(image_bytes)
}

/// The line convert prints: the topics and counts written, the bytes and
/// time, and what was selected, missing or repaired.
fn summary_line(
    opts: &ConvertOptions,
    recording: &Recording,
    stats: &WriteStats,
    image_bytes: u64,
    seconds: f64,
) -> String {
    let mut line = format!("wrote {}: ", opts.output.display());
    let counts: Vec<String> =
        stats.messages_per_topic.iter().map(|(topic, n)| format!("{topic} {n}")).collect();
    line.push_str(&counts.join(", "));
    line.push_str(&format!("; {} bytes ({} of images) in {:.2} s", stats.bytes, image_bytes, seconds));
    if opts.selection.streams != StreamChoice::Every {
        line.push_str(&format!("; streams: {}", opts.selection.streams));
    }
    if !recording.missing_streams.is_empty() {
        line.push_str(&format!("; missing: {}", recording.missing_streams.join(", ")));
    }
    for c in &recording.cleanup {
        if !c.is_clean() {
            line.push_str(&format!(
                "; {}: {} reordered, {} duplicate stamps dropped, {} bad rows skipped",
                c.stream, c.reordered, c.duplicates_dropped, c.bad_rows_skipped
            ));
        }
    }
    line
}
