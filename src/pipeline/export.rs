//! `kanodo export`: an evaluated MCAP's results as the files odometry tools
//! read, drawn only from what the file holds (the summary and the
//! annotation topics evaluate wrote):
//!
//! - `--tum DIR`: `groundtruth.tum` and one `<predictor>.tum` per model and
//!   baseline, the chained trajectory over the test split in evo's TUM
//!   format, so `evo_ape tum groundtruth.tum kan.tum` reproduces
//!   `metrics.chained.ate_m` (see `eval::odometry`).
//! - `--csv DIR`: `train.csv`, `val.csv`, `test.csv`, one row per window:
//!   its end time, the true dp and every predictor's dp (see docs/EVALUATING.md for
//!   the columns).
//!
//! Every file is written to a temporary file and renamed into place.

use crate::atomic;
use crate::eval::write_tum;
use crate::log;
use crate::recording::GroundTruthSample;
use crate::results::layout::{self, odometry_topic, OdometryChannel, Quantity, Truth};
use crate::results::odometry::stored_odometry;
use crate::results::{evaluated_summary, stored_summary, Predictor, Summary};
use anyhow::{bail, ensure, Context, Result};
use nalgebra::{Quaternion, UnitQuaternion};
use std::io::Write;
use std::path::{Path, PathBuf};

pub struct ExportOptions {
    /// An MCAP file `kanodo evaluate` has annotated.
    pub input: PathBuf,
    /// Folder for the TUM trajectories (created if missing).
    pub tum_dir: Option<PathBuf>,
    /// Folder for the per-split dp tables (created if missing).
    pub csv_dir: Option<PathBuf>,
}

/// The files one export wrote, in the order written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportOutput {
    pub files: Vec<PathBuf>,
}

/// File stem of the ground-truth trajectory and column prefix of the true dp.
pub const GROUND_TRUTH_NAME: &str = "groundtruth";

pub fn export(opts: &ExportOptions) -> Result<ExportOutput> {
    ensure!(
        opts.tum_dir.is_some() || opts.csv_dir.is_some(),
        "nothing to export: give --tum DIR or --csv DIR"
    );
    let input = &opts.input;
    for dir in opts.tum_dir.iter().chain(&opts.csv_dir) {
        atomic::check_output(dir, atomic::OutputKind::Folder, &[])?;
    }
    let odometry = stored_odometry(input)?;
    let summary = match (stored_summary(input)?, &odometry, &opts.tum_dir, &opts.csv_dir) {
        (Some(summary), ..) => summary,
        // A file odometry alone ran on: its estimate, as TUM, is all there is.
        (None, Some(_), Some(dir), None) => return Ok(ExportOutput { files: export_odometry(input, dir)? }),
        (None, ..) => evaluated_summary(input)?,
    };
    let predictors = summary.predictors();
    for (i, p) in predictors.iter().enumerate() {
        ensure!(
            p.name() != GROUND_TRUTH_NAME && !predictors[..i].contains(p),
            "{}: predictor name {:?} is used twice, so its exported files would collide",
            input.display(),
            p.name()
        );
    }
    let mut files = Vec::new();
    if let Some(dir) = &opts.tum_dir {
        files.extend(export_tum(input, &summary, &predictors, dir)?);
        if odometry.is_some() {
            files.extend(export_odometry(input, dir)?);
        }
    }
    if let Some(dir) = &opts.csv_dir {
        files.extend(export_csv(input, &summary, &predictors, dir)?);
    }
    Ok(ExportOutput { files })
}

/// File stem of odometry's estimate, in its own frame.
pub const ODOMETRY_NAME: &str = "odometry";

/// `odometry.tum`: the estimate in its own frame (the start's, yaw 0), and
/// where the file has ground truth `odometry.aligned.tum`, the estimate
/// placed on the truth's start position and heading.
fn export_odometry(input: &Path, dir: &Path) -> Result<Vec<PathBuf>> {
    create_dir(dir)?;
    let mut files = Vec::new();
    let estimate = log::read_poses(input, &odometry_topic(OdometryChannel::Pose))?;
    ensure!(!estimate.is_empty(), "{}: no odometry poses (run kanodo odometry on it again)", input.display());
    let aligned = log::read_poses(input, &odometry_topic(OdometryChannel::AlignedPose))?;
    let mut write = |name: String, note: &str, poses: &[crate::log::StampedPose]| -> Result<()> {
        let path = dir.join(format!("{name}.tum"));
        atomic::write_file(&path, |w| {
            writeln!(w, "# kanodo export of {}: {note}\n# timestamp tx ty tz qx qy qz qw", input.display())?;
            write_tum(w, poses)
        })?;
        files.push(path);
        Ok(())
    };
    write(
        ODOMETRY_NAME.to_string(),
        "odometry from the IMU alone, in its own frame (the start's, yaw 0)",
        &estimate,
    )?;
    if !aligned.is_empty() {
        write(
            format!("{ODOMETRY_NAME}.aligned"),
            "the odometry placed on the truth's start position and heading",
            &aligned,
        )?;
    }
    Ok(files)
}

fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))
}

/// An x, y, z series read back from one annotation topic: a chain's
/// positions or the dp of a split's windows.
struct Xyz {
    topic: String,
    points: Vec<(i64, [f64; 3])>,
}

/// Reads `topics` in one pass over the file, each as x, y, z rows, in the
/// order given; a topic without messages is an error.
fn read_xyz(input: &Path, topics: Vec<String>) -> Result<Vec<Xyz>> {
    let names: Vec<&str> = topics.iter().map(String::as_str).collect();
    let mut series = log::read_series_of(input, &names)?;
    topics
        .into_iter()
        .map(|topic| {
            let rows = series.remove(&topic).unwrap_or_default();
            ensure!(!rows.is_empty(), "{}: no messages on {topic} (evaluate it again)", input.display());
            let points = rows
                .into_iter()
                .map(|(t, v)| {
                    let xyz: [f64; 3] = v.as_slice().try_into().with_context(|| {
                        format!(
                            "{}: {topic} at {t} ns holds {} values, expected x, y, z",
                            input.display(),
                            v.len()
                        )
                    })?;
                    Ok((t, xyz))
                })
                .collect::<Result<Vec<_>>>()?;
            Ok(Xyz { topic, points })
        })
        .collect()
}

/// The true chain and every predictor's, read from the file and checked to
/// share their points' times, which increase.
struct Chains {
    truth: Xyz,
    estimates: Vec<Xyz>,
    times: Vec<i64>,
}

fn chains(input: &Path, predictors: &[Predictor]) -> Result<Chains> {
    // The true chain (one path message at the first point's time), then every predictor's.
    let topics = std::iter::once(layout::truth_topic(Truth::Trajectory))
        .chain(predictors.iter().map(|&p| layout::topic(p, Quantity::Pose)))
        .collect();
    let mut series = read_xyz(input, topics)?;
    let estimates = series.split_off(1);
    let truth = series.pop().context("read_xyz returns one series per topic")?;
    // Every predictor's chain has the same points; the first gives the times.
    let first = estimates.first().context("one series per predictor, and there is one")?;
    let times: Vec<i64> = first.points.iter().map(|(t, _)| *t).collect();
    // TUM readers (evo) expect increasing stamps; evaluate writes them so.
    if let Some(i) = times.windows(2).position(|pair| pair[1] <= pair[0]) {
        bail!(
            "{}: {} is not in increasing time order ({} ns after {} ns at point {}); evaluate the file again",
            input.display(),
            first.topic,
            times[i + 1],
            times[i],
            i + 1
        );
    }
    for estimate in &estimates {
        same_times(input, first, estimate)?;
    }
    ensure!(
        truth.points.len() == times.len(),
        "{}: {} holds {} points but {} holds {}",
        input.display(),
        truth.topic,
        truth.points.len(),
        first.topic,
        times.len()
    );
    Ok(Chains { truth, estimates, times })
}

fn export_tum(input: &Path, summary: &Summary, predictors: &[Predictor], dir: &Path) -> Result<Vec<PathBuf>> {
    create_dir(dir)?;
    ensure!(!predictors.is_empty(), "{}: the summary lists no model or baseline", input.display());
    let Chains { truth, estimates, times } = chains(input, predictors)?;
    let attitudes = attitudes_at(&log::read_recording(input)?.ground_truth, &times)
        .with_context(|| format!("{}: the ground-truth attitude", input.display()))?;
    let about = format!(
        "# kanodo export of {} ({}): chained trajectory over the test split, W = {} at {} Hz",
        input.display(),
        summary.sequence,
        summary.windowing.window,
        summary.windowing.rate_hz
    );
    let columns = "# timestamp tx ty tz qx qy qz qw";

    let mut files = Vec::new();
    let truth_positions: Vec<[f64; 3]> = truth.points.iter().map(|(_, p)| *p).collect();
    let mut write_trajectory =
        |name: &str, note: &str, positions: &[[f64; 3]], attitudes: &[[f64; 4]]| -> Result<()> {
            let poses: Vec<crate::log::StampedPose> =
                times.iter().zip(positions).zip(attitudes).map(|((&t, &p), &q)| (t, p, q)).collect();
            let path = dir.join(format!("{name}.tum"));
            atomic::write_file(&path, |w| {
                writeln!(w, "{about}\n# {name}: {note}\n{columns}")?;
                write_tum(w, &poses)
            })?;
            files.push(path);
            Ok(())
        };
    write_trajectory(
        GROUND_TRUTH_NAME,
        "the true position at each chained point, attitude from /groundtruth/pose (slerp at that time)",
        &truth_positions,
        &attitudes,
    )?;
    for (predictor, estimate) in predictors.iter().zip(&estimates) {
        let positions: Vec<[f64; 3]> = estimate.points.iter().map(|(_, p)| *p).collect();
        match predictor {
            Predictor::Fused(_) => {
                let own = filter_attitudes(input, *predictor, &times)?;
                write_trajectory(
                    predictor.name(),
                    "the filter's own path and attitude (no ground truth after its start)",
                    &positions,
                    &own,
                )?;
            }
            Predictor::Model(_) | Predictor::Baseline(_) => write_trajectory(
                predictor.name(),
                "positions from the chained dp; it predicts no attitude, so the attitude is the ground truth's at that time",
                &positions,
                &attitudes,
            )?,
        }
    }
    Ok(files)
}

/// A filter's attitude at each chained point, read from its pose topic.
fn filter_attitudes(input: &Path, predictor: Predictor, times: &[i64]) -> Result<Vec<[f64; 4]>> {
    let topic = layout::topic(predictor, Quantity::Pose);
    let poses = log::read_pose_attitudes(input, &topic)?;
    ensure!(
        poses.len() == times.len() && poses.iter().zip(times).all(|((t, _), want)| t == want),
        "{}: {topic} does not hold one pose per chained point; evaluate the file again",
        input.display()
    );
    Ok(poses.into_iter().map(|(_, q)| q).collect())
}

fn same_times(input: &Path, reference: &Xyz, other: &Xyz) -> Result<()> {
    let mismatch = reference.points.len() != other.points.len()
        || reference.points.iter().zip(&other.points).any(|(a, b)| a.0 != b.0);
    ensure!(
        !mismatch,
        "{}: {} and {} do not hold the same timestamps (an evaluation from another run?); evaluate the file again",
        input.display(),
        reference.topic,
        other.topic
    );
    Ok(())
}

/// The ground truth's attitude (x, y, z, w) at each time: slerp between the
/// two samples around it, the nearest end sample outside their span.
fn attitudes_at(ground_truth: &[GroundTruthSample], times: &[i64]) -> Result<Vec<[f64; 4]>> {
    ensure!(!ground_truth.is_empty(), "no ground-truth poses on {}", log::topics::GROUND_TRUTH_POSE);
    let unit = |g: &GroundTruthSample| {
        let [w, x, y, z] = g.orientation_wxyz;
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))
    };
    let xyzw = |q: UnitQuaternion<f64>| [q.i, q.j, q.k, q.w];
    Ok(times
        .iter()
        .map(|&t| {
            let after = ground_truth.partition_point(|g| g.t_ns < t);
            if after == 0 {
                return xyzw(unit(&ground_truth[0]));
            }
            if after == ground_truth.len() {
                return xyzw(unit(&ground_truth[after - 1]));
            }
            let (a, b) = (&ground_truth[after - 1], &ground_truth[after]);
            if b.t_ns == t {
                return xyzw(unit(b));
            }
            let fraction = (t - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
            // Opposite quaternions (no unique path) fall back to the earlier sample.
            xyzw(unit(a).try_slerp(&unit(b), fraction, 1e-9).unwrap_or_else(|| unit(a)))
        })
        .collect())
}

fn export_csv(input: &Path, summary: &Summary, predictors: &[Predictor], dir: &Path) -> Result<Vec<PathBuf>> {
    create_dir(dir)?;
    let mut files = Vec::new();
    // A whole-file evaluation (`--split all`) has test windows only.
    for split in layout::splits_of(summary) {
        let mut names = vec![GROUND_TRUTH_NAME];
        let mut topics = vec![layout::truth_topic(Truth::Dp(split))];
        for &p in predictors.iter().filter(|p| p.dp_splits().contains(&split)) {
            names.push(p.name());
            topics.push(layout::topic(p, Quantity::DpPred(split)));
        }
        let columns = read_xyz(input, topics)?;
        for other in &columns[1..] {
            same_times(input, &columns[0], other)?;
        }
        let path = dir.join(format!("{}.csv", split.name()));
        atomic::write_file(&path, |w| write_dp_table(w, &names, &columns))?;
        files.push(path);
    }
    Ok(files)
}

/// `window_end_ns,groundtruth_dp_x,groundtruth_dp_y,groundtruth_dp_z,<name>_dp_x,...`:
/// the time of each window's last sample (integer ns), then x, y, z of each
/// group, values printed so they read back as the same f64.
fn write_dp_table(w: &mut dyn Write, names: &[&str], columns: &[Xyz]) -> Result<()> {
    let mut table = csv::Writer::from_writer(w);
    let mut header = vec!["window_end_ns".to_string()];
    for name in names {
        header.extend(["x", "y", "z"].iter().map(|axis| format!("{name}_dp_{axis}")));
    }
    table.write_record(&header)?;
    for (row, (t_ns, _)) in columns[0].points.iter().enumerate() {
        let mut record = vec![t_ns.to_string()];
        for group in columns {
            record.extend(group.points[row].1.iter().map(f64::to_string));
        }
        table.write_record(&record)?;
    }
    table.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gt(t_ns: i64, wxyz: [f64; 4]) -> GroundTruthSample {
        GroundTruthSample {
            t_ns,
            position: [0.0; 3],
            orientation_wxyz: wxyz,
            velocity: None,
            gyro_bias: None,
            accel_bias: None,
        }
    }

    #[test]
    fn attitude_is_interpolated_between_the_samples_around_each_time() {
        let half = std::f64::consts::FRAC_1_SQRT_2;
        // Identity at 0 ns, 90 degrees about z at 100 ns.
        let samples = [gt(0, [1.0, 0.0, 0.0, 0.0]), gt(100, [half, 0.0, 0.0, half])];
        let q = attitudes_at(&samples, &[-5, 0, 50, 100, 200]).unwrap();
        assert_eq!(q[0], [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(q[1], [0.0, 0.0, 0.0, 1.0]);
        // Halfway: 45 degrees about z.
        let angle = std::f64::consts::FRAC_PI_8;
        assert!((q[2][2] - angle.sin()).abs() < 1e-12 && (q[2][3] - angle.cos()).abs() < 1e-12, "{:?}", q[2]);
        assert!((q[3][2] - half).abs() < 1e-12 && (q[4][3] - half).abs() < 1e-12);
    }

    #[test]
    fn dp_table_has_the_documented_columns_and_round_trips_values() {
        let columns = [
            Xyz { topic: "t".into(), points: vec![(5, [0.1, -2.0, 1e-17])] },
            Xyz { topic: "k".into(), points: vec![(5, [0.3, 0.0, 7.0])] },
        ];
        let mut out = Vec::new();
        write_dp_table(&mut out, &["groundtruth", "kan"], &columns).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "window_end_ns,groundtruth_dp_x,groundtruth_dp_y,groundtruth_dp_z,kan_dp_x,kan_dp_y,kan_dp_z\n\
             5,0.1,-2,0.00000000000000001,0.3,0,7\n"
        );
    }
}
