//! Ingest: a EuRoC MAV recording (official ASL zip, extracted folder, or
//! ROS 1 bag) into the typed streams of [`crate::recording`].
//!
//! Only the small text files (CSV, YAML) are read up front; camera frames
//! stay in the [`Source`] and are read one at a time with
//! [`Source::read_frame`], so memory does not grow with the recording.
//!
//! ```no_run
//! use kanodo::ingest::{open, IngestOptions};
//! let (recording, mut source) = open("V1_01_easy.zip".as_ref(), &IngestOptions::default())?;
//! for camera in &recording.cameras {
//!     for frame in &camera.frames {
//!         let frame = source.read_frame(&camera.name, frame)?;
//!         assert!(!frame.png.is_empty());
//!     }
//! }
//! # anyhow::Ok(())
//! ```

mod bag;
mod cleanup;
mod selection;
mod sensor_yaml;
mod source;
mod streams;
mod table;

pub use selection::{Selection, Stream, StreamChoice, TimeBound};
pub use source::{Frame, Source};

use crate::recording::{
    CameraStream, FrameLocation, FrameRef, GroundTruthSample, ImuSample, PinholeCamera, PoseSample,
    PositionSample, SampledImuNoise, SensorConfig,
};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use streams::Parsed;
use table::TextFile;

/// Choices the user makes about how a recording is read.
#[derive(Debug, Clone, Default)]
pub struct IngestOptions {
    /// A TUM or EuRoC ground-truth CSV that supplies or replaces the
    /// recording's own `state_groundtruth_estimate0` (format auto-detected).
    pub ground_truth: Option<PathBuf>,
    /// Skip rows holding NaN or infinite values (counted in
    /// [`StreamCleanup::bad_rows_skipped`]) instead of failing. Malformed
    /// rows are an error either way.
    pub skip_bad_rows: bool,
    /// A folder of `sensor.yaml` files in the ASL layout (`imu0/sensor.yaml`,
    /// `cam0/sensor.yaml`, `body.yaml`, under a `mav0/` or not) that
    /// replaces the recording's own: a bag has none.
    pub calibration: Option<PathBuf>,
}

/// What was repaired in one stream while reading it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamCleanup {
    /// `imu0`, `state_groundtruth_estimate0`, `vicon0`, `leica0`, `cam0`, `cam1`.
    pub stream: String,
    /// Samples stamped earlier than a sample before them in the file.
    pub reordered: usize,
    /// Samples whose stamp repeated an earlier one (the first is kept).
    pub duplicates_dropped: usize,
    /// Rows skipped for NaN/inf values (only with `skip_bad_rows`).
    pub bad_rows_skipped: usize,
}

impl StreamCleanup {
    /// True when the stream was read as it was, nothing repaired or skipped.
    pub fn is_clean(&self) -> bool {
        self.reordered == 0 && self.duplicates_dropped == 0 && self.bad_rows_skipped == 0
    }
}

/// Every stream of one recording, sorted by time, frames by reference.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// Folder name or zip stem, e.g. `V1_01_easy`.
    pub sequence: String,
    pub imu: Vec<ImuSample>,
    /// Empty when the recording has none and no override was given.
    pub ground_truth: Vec<GroundTruthSample>,
    pub vicon: Vec<PoseSample>,
    pub leica: Vec<PositionSample>,
    /// `cam0`, `cam1`, for those that have a `data.csv`.
    pub cameras: Vec<CameraStream>,
    /// `body` (from `mav0/body.yaml`) first, then every `mav0/*/sensor.yaml` by folder name.
    pub sensors: Vec<SensorConfig>,
    /// The pinhole model of each camera whose sensor.yaml has intrinsics.
    pub camera_models: Vec<PinholeCamera>,
    /// The noise model and rate from `imu0/sensor.yaml`, when it has them.
    pub imu_noise: Option<SampledImuNoise>,
    /// Optional streams this recording lacks (folder names), in [`Stream::ALL`] order.
    pub missing_streams: Vec<String>,
    /// One entry per stream read, in the order they were read.
    pub cleanup: Vec<StreamCleanup>,
}

const CAMERAS: [&str; 2] = [Stream::Cam0.folder(), Stream::Cam1.folder()];

impl Recording {
    /// The first and last timestamp over every stream, `None` when all are empty.
    pub fn time_span(&self) -> Option<(i64, i64)> {
        let ends = [
            self.imu.first().zip(self.imu.last()).map(|(a, b)| (a.t_ns, b.t_ns)),
            self.ground_truth.first().zip(self.ground_truth.last()).map(|(a, b)| (a.t_ns, b.t_ns)),
            self.vicon.first().zip(self.vicon.last()).map(|(a, b)| (a.t_ns, b.t_ns)),
            self.leica.first().zip(self.leica.last()).map(|(a, b)| (a.t_ns, b.t_ns)),
        ];
        let frames =
            self.cameras.iter().map(|c| c.frames.first().zip(c.frames.last()).map(|(a, b)| (a.t_ns, b.t_ns)));
        ends.into_iter().chain(frames).flatten().reduce(|(a0, a1), (b0, b1)| (a0.min(b0), a1.max(b1)))
    }
}

/// Opens a EuRoC recording: a zip (with `mav0/` at its root or inside one top
/// folder) or a folder. Returns the parsed streams and the source that serves
/// the camera frames.
pub fn open(path: &Path, opts: &IngestOptions) -> Result<(Recording, Source)> {
    open_selected(path, opts, &Selection::default())
}

/// [`open`], keeping only the streams and time range of `selection`.
pub fn open_selected(
    path: &Path,
    opts: &IngestOptions,
    selection: &Selection,
) -> Result<(Recording, Source)> {
    let mut source = Source::open(path)?;
    let mut recording =
        if source.is_bag() { read_bag(&source, opts)? } else { read_recording(&mut source, opts)? };
    selection.apply(&mut recording)?;
    Ok((recording, source))
}

const GROUND_TRUTH_STREAM: &str = Stream::GroundTruth.folder();

fn read_recording(source: &mut Source, opts: &IngestOptions) -> Result<Recording> {
    let mut cleanup = Vec::new();
    let skip = opts.skip_bad_rows;

    let imu_path = stream_csv(IMU_FOLDER);
    let imu_path = imu_path.as_str();
    let Some(imu_text) = load(source, imu_path)? else {
        bail!("{}: missing {imu_path} (the IMU stream is required)", source.path().display());
    };
    type Parser<T> = fn(&TextFile, bool) -> Result<Parsed<T>>;
    let (ground_truth_text, ground_truth_parser): (_, Parser<GroundTruthSample>) = match &opts.ground_truth {
        Some(path) => (Some(load_ground_truth_file(path)?), streams::parse_ground_truth_file),
        None => (load(source, &stream_csv(GROUND_TRUTH_STREAM))?, streams::parse_euroc_ground_truth),
    };
    let vicon_text = load(source, &stream_csv(Stream::Vicon.folder()))?;
    let leica_text = load(source, &stream_csv(Stream::Leica.folder()))?;

    // The files are independent and reading them from a zip is sequential,
    // but parsing them concurrently shortens open() on a multi-core machine.
    let (imu, (ground_truth, (vicon, leica))) = rayon::join(
        || streams::parse_imu(&imu_text.file(), skip),
        || {
            rayon::join(
                || parse_loaded(&ground_truth_text, ground_truth_parser, skip),
                || {
                    rayon::join(
                        || parse_loaded(&vicon_text, streams::parse_vicon, skip),
                        || parse_loaded(&leica_text, streams::parse_leica, skip),
                    )
                },
            )
        },
    );
    let imu = imu?;
    if imu.samples.is_empty() {
        bail!("{}: no IMU samples", imu_text.label);
    }
    let imu = sorted(IMU_FOLDER, imu, |s| s.t_ns, &mut cleanup);
    let ground_truth = ground_truth?.map(|p| sorted(GROUND_TRUTH_STREAM, p, |s| s.t_ns, &mut cleanup));
    let vicon = vicon?.map(|p| sorted(Stream::Vicon.folder(), p, |s| s.t_ns, &mut cleanup));
    let leica = leica?.map(|p| sorted(Stream::Leica.folder(), p, |s| s.t_ns, &mut cleanup));

    let mut cameras = Vec::new();
    for camera in CAMERAS {
        if let Some(stream) = read_camera(source, camera, &mut cleanup)? {
            cameras.push(stream);
        }
    }

    let calibration = match &opts.calibration {
        Some(folder) => read_calibration(&mut Source::open(folder)?)?,
        None => read_calibration(source)?,
    };
    let streams = ReadStreams { imu, ground_truth, vicon, leica, cameras, cleanup };
    Ok(streams.into_recording(source.sequence_name(), calibration))
}

/// A ROS 1 bag's streams, with the ground truth and calibration it lacks
/// from the options.
fn read_bag(source: &Source, opts: &IngestOptions) -> Result<Recording> {
    let label = source.path().display().to_string();
    let read = bag::read(source.path())?;
    let imu_topic = bag::topic_of(Stream::Imu).context("the IMU has a topic")?;
    if !read.has(Stream::Imu) {
        bail!(
            "{label}: no {imu_topic} topic (the IMU stream is required); the bag has: {}",
            if read.topics.is_empty() { "no topics".to_string() } else { read.topics.join(", ") }
        );
    }
    if read.imu.is_empty() {
        bail!("{label}: no messages on {imu_topic}");
    }
    let has: Vec<Stream> = Stream::ALL.into_iter().filter(|s| read.has(*s)).collect();
    let mut cleanup = Vec::new();
    let imu = sorted(IMU_FOLDER, Parsed { samples: read.imu, bad_rows_skipped: 0 }, |s| s.t_ns, &mut cleanup);
    let ground_truth = match &opts.ground_truth {
        Some(path) => {
            let loaded = load_ground_truth_file(path)?;
            let parsed = streams::parse_ground_truth_file(&loaded.file(), opts.skip_bad_rows)?;
            Some(sorted(GROUND_TRUTH_STREAM, parsed, |s| s.t_ns, &mut cleanup))
        }
        None => None,
    };
    let vicon = has.contains(&Stream::Vicon).then_some(Parsed { samples: read.vicon, bad_rows_skipped: 0 });
    let vicon = vicon.map(|p| sorted(Stream::Vicon.folder(), p, |s| s.t_ns, &mut cleanup));
    let leica = has.contains(&Stream::Leica).then_some(Parsed { samples: read.leica, bad_rows_skipped: 0 });
    let leica = leica.map(|p| sorted(Stream::Leica.folder(), p, |s| s.t_ns, &mut cleanup));
    let mut cameras = Vec::new();
    let mut images = read.images;
    for camera in [Stream::Cam0, Stream::Cam1] {
        if !has.contains(&camera) {
            continue;
        }
        let frames = match images.iter().position(|(stream, _)| *stream == camera) {
            Some(index) => images.swap_remove(index).1,
            None => Vec::new(),
        };
        let frames = frames
            .into_iter()
            .map(|i| FrameRef { t_ns: i.t_ns, location: FrameLocation::Bag(i.pixels) })
            .collect();
        let frames = sorted(
            camera.folder(),
            Parsed { samples: frames, bad_rows_skipped: 0 },
            |f| f.t_ns,
            &mut cleanup,
        );
        cameras.push(CameraStream { name: camera.folder().to_string(), frames });
    }
    let calibration = match &opts.calibration {
        Some(folder) => read_calibration(&mut Source::open(folder)?)?,
        None => Calibration::default(),
    };
    let streams = ReadStreams { imu, ground_truth, vicon, leica, cameras, cleanup };
    Ok(streams.into_recording(source.sequence_name(), calibration))
}

/// The streams of either layout as read, `None` for one the recording lacks.
struct ReadStreams {
    imu: Vec<ImuSample>,
    ground_truth: Option<Vec<GroundTruthSample>>,
    vicon: Option<Vec<PoseSample>>,
    leica: Option<Vec<PositionSample>>,
    cameras: Vec<CameraStream>,
    cleanup: Vec<StreamCleanup>,
}

impl ReadStreams {
    fn into_recording(self, sequence: String, calibration: Calibration) -> Recording {
        let present = |stream: Stream| match stream {
            Stream::Imu => true,
            Stream::GroundTruth => self.ground_truth.is_some(),
            Stream::Vicon => self.vicon.is_some(),
            Stream::Leica => self.leica.is_some(),
            Stream::Cam0 | Stream::Cam1 => self.cameras.iter().any(|c| c.name == stream.folder()),
        };
        let missing_streams =
            Stream::ALL.into_iter().filter(|s| !present(*s)).map(|s| s.folder().to_string()).collect();
        let Calibration { sensors, camera_models, imu_noise } = calibration;
        Recording {
            sequence,
            imu: self.imu,
            ground_truth: self.ground_truth.unwrap_or_default(),
            vicon: self.vicon.unwrap_or_default(),
            leica: self.leica.unwrap_or_default(),
            cameras: self.cameras,
            sensors,
            camera_models,
            imu_noise,
            missing_streams,
            cleanup: self.cleanup,
        }
    }
}

/// What the `sensor.yaml` files of a recording say.
#[derive(Default)]
struct Calibration {
    sensors: Vec<SensorConfig>,
    camera_models: Vec<PinholeCamera>,
    imu_noise: Option<SampledImuNoise>,
}

fn read_calibration(source: &mut Source) -> Result<Calibration> {
    let parsed = read_sensors(source)?;
    let mut calibration = Calibration::default();
    for sensor in &parsed {
        let name = sensor.config.name.as_str();
        if CAMERAS.contains(&name) {
            calibration.camera_models.extend(sensor.pinhole_camera()?);
        } else if name == IMU_FOLDER {
            calibration.imu_noise = sensor.imu_noise()?;
        }
    }
    calibration.sensors = parsed.into_iter().map(|sensor| sensor.config).collect();
    Ok(calibration)
}

/// The `--groundtruth` file, TUM or EuRoC CSV.
fn load_ground_truth_file(path: &Path) -> Result<Loaded> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading ground truth {}", path.display()))?;
    Ok(Loaded { label: path.display().to_string(), text })
}

/// Sorts a parsed stream and records what was repaired.
fn sorted<T>(
    stream: &str,
    parsed: Parsed<T>,
    t_ns: impl Fn(&T) -> i64,
    cleanup: &mut Vec<StreamCleanup>,
) -> Vec<T> {
    let mut samples = parsed.samples;
    let repair = cleanup::sort_and_dedupe(&mut samples, t_ns);
    cleanup.push(StreamCleanup {
        stream: stream.to_string(),
        reordered: repair.reordered,
        duplicates_dropped: repair.duplicates_dropped,
        bad_rows_skipped: parsed.bad_rows_skipped,
    });
    samples
}

/// A text file read from the recording, or the ground-truth override.
struct Loaded {
    label: String,
    text: String,
}

impl Loaded {
    fn file(&self) -> TextFile<'_> {
        TextFile { label: &self.label, text: &self.text }
    }
}

/// Reads `inner` from the recording, `None` when it lacks the file.
fn load(source: &mut Source, inner: &str) -> Result<Option<Loaded>> {
    Ok(source.read_text(inner)?.map(|text| Loaded { label: source.describe(inner), text }))
}

fn stream_csv(stream: &str) -> String {
    format!("mav0/{stream}/data.csv")
}

fn parse_loaded<T>(
    loaded: &Option<Loaded>,
    parse: fn(&TextFile, bool) -> Result<Parsed<T>>,
    skip_bad_rows: bool,
) -> Result<Option<Parsed<T>>> {
    loaded.as_ref().map(|loaded| parse(&loaded.file(), skip_bad_rows)).transpose()
}

/// A camera's frame index from `camN/data.csv`; a camera folder without one
/// (only `sensor.yaml`, as in the bundled V1_01_easy) counts as missing.
/// Every listed frame is checked to exist now, so a conversion fails before
/// it has spent minutes streaming frames.
fn read_camera(
    source: &mut Source,
    camera: &str,
    cleanup: &mut Vec<StreamCleanup>,
) -> Result<Option<CameraStream>> {
    let Some(listing) = load(source, &stream_csv(camera))? else {
        return Ok(None);
    };
    let frames = streams::parse_camera_index(&listing.file())?;
    let frames = sorted(camera, Parsed { samples: frames, bad_rows_skipped: 0 }, |f| f.t_ns, cleanup);
    source.check_frames_exist(camera, &frames)?;
    Ok(Some(CameraStream { name: camera.to_string(), frames }))
}

/// The IMU's folder, whose sensor.yaml holds the noise densities.
const IMU_FOLDER: &str = Stream::Imu.folder();

/// Where the config called `name` lives: `mav0/body.yaml` for `body`,
/// `mav0/<name>/sensor.yaml` otherwise.
fn sensor_yaml_path(name: &str) -> String {
    match name {
        "body" => "mav0/body.yaml".to_string(),
        folder => format!("mav0/{folder}/sensor.yaml"),
    }
}

/// `mav0/body.yaml` as `body`, then every `mav0/<folder>/sensor.yaml`.
fn read_sensors(source: &mut Source) -> Result<Vec<sensor_yaml::ParsedSensor>> {
    let mut files = vec![("body".to_string(), sensor_yaml_path("body"))];
    for folder in source.mav0_folders()? {
        let path = sensor_yaml_path(&folder);
        files.push((folder, path));
    }
    let mut sensors = Vec::new();
    for (name, path) in files {
        if let Some(text) = source.read_text(&path)? {
            sensors.push(sensor_yaml::parse_sensor_config(&name, &source.describe(&path), text)?);
        }
    }
    Ok(sensors)
}
