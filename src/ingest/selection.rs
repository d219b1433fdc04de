//! What `convert --streams / --no-images / --start / --end` keeps of a
//! recording. Times follow `mcap filter`: the start is inclusive, the end
//! exclusive, and a bare integer is an absolute log time in nanoseconds;
//! `12.5s` counts seconds from the recording's first sample instead.

use super::Recording;
use anyhow::{bail, ensure, Result};
use std::fmt;
use std::str::FromStr;

/// The streams of a EuRoC recording, as `--streams` names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stream {
    Imu,
    GroundTruth,
    Vicon,
    Leica,
    Cam0,
    Cam1,
}

impl Stream {
    pub const ALL: [Stream; 6] =
        [Stream::Imu, Stream::GroundTruth, Stream::Vicon, Stream::Leica, Stream::Cam0, Stream::Cam1];

    /// The name `--streams` takes.
    pub const fn name(self) -> &'static str {
        match self {
            Stream::Imu => "imu",
            Stream::GroundTruth => "groundtruth",
            Stream::Vicon => "vicon",
            Stream::Leica => "leica",
            Stream::Cam0 => "cam0",
            Stream::Cam1 => "cam1",
        }
    }

    /// The stream's folder under `mav0/`.
    pub const fn folder(self) -> &'static str {
        match self {
            Stream::Imu => "imu0",
            Stream::GroundTruth => "state_groundtruth_estimate0",
            Stream::Vicon => "vicon0",
            Stream::Leica => "leica0",
            Stream::Cam0 => "cam0",
            Stream::Cam1 => "cam1",
        }
    }

    pub const fn is_camera(self) -> bool {
        matches!(self, Stream::Cam0 | Stream::Cam1)
    }
}

/// Which streams `convert` keeps.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum StreamChoice {
    /// Every stream the recording has.
    #[default]
    Every,
    /// Every stream the recording has but the cameras (`--no-images`).
    WithoutImages,
    /// Exactly these (`--streams`); each must be in the recording.
    Only(Vec<Stream>),
}

impl StreamChoice {
    fn keeps(&self, stream: Stream) -> bool {
        match self {
            StreamChoice::Every => true,
            StreamChoice::WithoutImages => !stream.is_camera(),
            StreamChoice::Only(streams) => streams.contains(&stream),
        }
    }
}

/// How the recording's metadata records the choice: `imu,groundtruth`, or
/// `without images`.
impl fmt::Display for StreamChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StreamChoice::Every => f.write_str("any stream"),
            StreamChoice::WithoutImages => f.write_str("any stream but the cameras"),
            StreamChoice::Only(streams) => {
                let names: Vec<&str> = streams.iter().map(|s| s.name()).collect();
                f.write_str(&names.join(","))
            }
        }
    }
}

impl fmt::Display for Stream {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Stream {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<Self, String> {
        Stream::ALL.into_iter().find(|s| s.name() == text).ok_or_else(|| {
            let known: Vec<&str> = Stream::ALL.iter().map(|s| s.name()).collect();
            format!("unknown stream `{text}` (known: {})", known.join(", "))
        })
    }
}

/// One end of the time range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeBound {
    /// Nanoseconds after the recording's first sample (given as `12.5s`).
    FromFirstSample(i64),
    /// An absolute log time in nanoseconds.
    Absolute(i64),
}

impl TimeBound {
    fn resolve(self, first_t_ns: i64) -> i64 {
        match self {
            TimeBound::FromFirstSample(offset) => first_t_ns.saturating_add(offset),
            TimeBound::Absolute(t_ns) => t_ns,
        }
    }
}

/// The form `--start` / `--end` take, so the recording's metadata can say what was asked.
impl fmt::Display for TimeBound {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            TimeBound::FromFirstSample(ns) => {
                let fraction = format!("{:09}", ns.rem_euclid(1_000_000_000));
                let fraction = fraction.trim_end_matches('0');
                let seconds = ns.div_euclid(1_000_000_000);
                if fraction.is_empty() {
                    write!(f, "{seconds}s")
                } else {
                    write!(f, "{seconds}.{fraction}s")
                }
            }
            TimeBound::Absolute(ns) => write!(f, "@{ns}"),
        }
    }
}

impl FromStr for TimeBound {
    type Err = String;

    /// `12.5s` or `500ms` after the first sample, `@1403715273262142976`
    /// for an absolute log time in nanoseconds; a bare number has no unit
    /// and is refused, as `--history` refuses one.
    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let expected = || {
            format!("{text:?}: give a unit, e.g. 12.5s or 500ms after the first sample, or @1403715273262142976 for an absolute time in nanoseconds")
        };
        if let Some(ns) = text.strip_prefix('@') {
            return ns.parse::<i64>().map(TimeBound::Absolute).map_err(|_| expected());
        }
        let (number, scale) = match text.strip_suffix("ms") {
            Some(ms) => (ms, 1e6),
            None => (text.strip_suffix('s').ok_or_else(expected)?, 1e9),
        };
        match number.parse::<f64>() {
            Ok(v) if (0.0..1e18).contains(&(v * scale)) => {
                Ok(TimeBound::FromFirstSample((v * scale).round() as i64))
            }
            _ => Err(expected()),
        }
    }
}

/// What to keep of a recording; the default keeps everything.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Selection {
    pub streams: StreamChoice,
    /// Keep samples at or after this time.
    pub start: Option<TimeBound>,
    /// Keep samples before this time.
    pub end: Option<TimeBound>,
}

impl Selection {
    pub fn is_everything(&self) -> bool {
        *self == Selection::default()
    }

    fn keeps(&self, stream: Stream) -> bool {
        self.streams.keeps(stream)
    }

    /// Drops the streams and samples this selection leaves out of
    /// `recording`. A stream named in `--streams` that the recording lacks,
    /// an empty time range, or a selection that leaves no sample at all is
    /// an error saying what the recording has.
    pub(crate) fn apply(&self, recording: &mut Recording) -> Result<()> {
        if self.is_everything() {
            return Ok(());
        }
        if let StreamChoice::Only(streams) = &self.streams {
            for stream in streams {
                ensure!(
                    !recording.missing_streams.iter().any(|m| m == stream.folder()),
                    "--streams names {stream}, but {} has no mav0/{}/data.csv",
                    recording.sequence,
                    stream.folder()
                );
            }
        }
        let Some((first, last)) = recording.time_span() else {
            bail!("{} holds no samples", recording.sequence);
        };
        let start = self.start.map_or(i64::MIN, |b| b.resolve(first));
        let end = self.end.map_or(i64::MAX, |b| b.resolve(first));
        ensure!(start < end, "--start ({start} ns) must come before --end ({end} ns)");
        let within = |t: i64| start <= t && t < end;

        let keep_imu = self.keeps(Stream::Imu);
        recording.imu.retain(|s| keep_imu && within(s.t_ns));
        let keep_ground_truth = self.keeps(Stream::GroundTruth);
        recording.ground_truth.retain(|s| keep_ground_truth && within(s.t_ns));
        let keep_vicon = self.keeps(Stream::Vicon);
        recording.vicon.retain(|s| keep_vicon && within(s.t_ns));
        let keep_leica = self.keeps(Stream::Leica);
        recording.leica.retain(|s| keep_leica && within(s.t_ns));
        let camera_kept =
            |name: &str| Stream::ALL.iter().any(|s| s.is_camera() && s.folder() == name && self.keeps(*s));
        recording.cameras.retain(|c| camera_kept(&c.name));
        for camera in &mut recording.cameras {
            camera.frames.retain(|f| within(f.t_ns));
        }
        recording.camera_models.retain(|m| camera_kept(&m.camera));
        recording
            .missing_streams
            .retain(|folder| Stream::ALL.iter().any(|s| s.folder() == folder && self.keeps(*s)));

        if recording.time_span().is_none() {
            bail!(
                "the selection leaves nothing to convert: no sample of {} in [{start}, {end}) ns, while {} spans {first} to {last} ns",
                self.streams,
                recording.sequence
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_bounds_need_a_unit_or_an_at_for_absolute_nanoseconds() {
        assert_eq!("12.5s".parse(), Ok(TimeBound::FromFirstSample(12_500_000_000)));
        assert_eq!("0s".parse(), Ok(TimeBound::FromFirstSample(0)));
        assert_eq!("250ms".parse(), Ok(TimeBound::FromFirstSample(250_000_000)));
        assert_eq!("@1403715273262142976".parse(), Ok(TimeBound::Absolute(1_403_715_273_262_142_976)));
        for bad in ["12.5", "10", "1403715273262142976", "-1s", "s", "1e3", "tomorrow", "@1.5s"] {
            let err = bad.parse::<TimeBound>().unwrap_err();
            assert!(err.contains("give a unit, e.g. 12.5s or 500ms"), "{bad}: {err}");
        }
        // Displayed as given, for the recording's metadata.
        assert_eq!(TimeBound::FromFirstSample(12_500_000_000).to_string(), "12.5s");
        assert_eq!(TimeBound::FromFirstSample(3_000_000_000).to_string(), "3s");
        assert_eq!(TimeBound::Absolute(7).to_string(), "@7");
    }

    #[test]
    fn every_stream_parses_from_its_name() {
        for stream in Stream::ALL {
            assert_eq!(stream.name().parse(), Ok(stream));
        }
        assert!("imu0".parse::<Stream>().unwrap_err().contains("known: imu, groundtruth"));
    }
}
