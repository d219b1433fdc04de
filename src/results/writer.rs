//! Annotations from results: the plain values `eval` computed become the
//! topics, metadata and attachments of [`super::layout`], collected in the
//! order evaluate writes them and then written by `log::annotate`.

use super::document::add_document;
use super::layout::{
    self, model_attachment, Quantity, Truth, CHANNEL_IMPORTANCE_NAME, SPLINES_NAME, SUMMARY_NAME,
};
use super::names::{Fused, ModelKind, Predictor, Split};
use super::splines::SplinePanel;
use super::summary::Summary;
use crate::eval::{Assessment, Integration, Trajectory};
use crate::log::{self, Annotations};
use anyhow::Result;
use std::collections::BTreeMap;
use std::path::Path;

/// Identity orientation (x, y, z, w): the models estimate position only.
const NO_ROTATION: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

/// The timestamps of a recording's aligned samples, with the window length
/// that turns a window's first sample into the time its dp is known.
#[derive(Debug, Clone, Copy)]
pub struct Timeline<'a> {
    pub t_ns: &'a [i64],
    pub window: usize,
}

impl Timeline<'_> {
    /// Timestamp of the last sample of each window starting at `starts`.
    pub fn window_ends(&self, starts: &[usize]) -> Vec<i64> {
        let last = self.window - 1;
        // The dataset builds every window inside the aligned samples, so its
        // last sample s + W - 1 indexes `t_ns`.
        starts.iter().map(|&s| self.t_ns[s + last]).collect()
    }

    /// Timestamps of trajectory points, which are aligned-sample indices.
    fn at(&self, samples: &[usize]) -> Vec<i64> {
        samples.iter().map(|&i| self.t_ns[i]).collect()
    }

    /// The first sample's time, where file-wide results are stamped.
    fn start(&self) -> i64 {
        // A recording without aligned samples has no windows and never gets
        // this far (evaluate refuses it while building the windows).
        self.t_ns[0]
    }
}

fn series(times: &[i64], rows: &[[f64; 3]]) -> Vec<(i64, Vec<f64>)> {
    times.iter().zip(rows).map(|(&t, r)| (t, r.to_vec())).collect()
}

fn scalar_series(times: &[i64], values: &[f64]) -> Vec<(i64, Vec<f64>)> {
    times.iter().zip(values).map(|(&t, &v)| (t, vec![v])).collect()
}

/// What a filter writes beside a predictor's channels.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterChannels {
    /// The filter's attitude (x, y, z, w) at each chained trajectory point.
    pub attitudes: Vec<[f64; 4]>,
    /// The aligned samples of the velocity updates (every filter sample
    /// period for `imu_ekf`, which has none), where the rows below are.
    pub updates: Vec<usize>,
    pub position_sigma: Vec<[f64; 3]>,
    pub gyro_bias: Vec<[f64; 3]>,
    pub accel_bias: Vec<[f64; 3]>,
    /// `[roll/pitch, yaw]` error against the truth \[deg\].
    pub attitude_error_deg: Vec<[f64; 2]>,
}

/// The results of one evaluation, collected for one `log::annotate`.
pub struct ResultsWriter<'a> {
    ann: Annotations,
    timeline: Timeline<'a>,
}

impl<'a> ResultsWriter<'a> {
    pub fn new(timeline: Timeline<'a>) -> Self {
        Self { ann: Annotations::new(), timeline }
    }

    /// The true dp of a split's windows (starting at `starts`).
    pub fn truth_dp(&mut self, split: Split, starts: &[usize], dp: &[[f64; 3]]) {
        let ends = self.timeline.window_ends(starts);
        self.ann.scalars(&layout::truth_topic(Truth::Dp(split)), series(&ends, dp));
    }

    /// The true chain (the perfect prediction's trajectory, the truth of
    /// every chained trajectory): the reference line in 3D.
    pub fn truth_path(&mut self, chained: &Trajectory) {
        // A trajectory holds at least its anchor point (`TestWindows` refuses
        // an empty test split), so `times[0]` exists.
        let times = self.timeline.at(&chained.sample_indices);
        let path = chained.truth.iter().map(|&p| (p, NO_ROTATION)).collect();
        self.ann.path(&layout::truth_topic(Truth::Trajectory), log::frames::WORLD, times[0], path);
    }

    /// A predictor's test-split dp, step errors, drift per mode and its
    /// chained trajectory (poses, moving frame, path).
    pub fn predictor(&mut self, predictor: Predictor, test_starts: &[usize], assessment: &Assessment) {
        self.predictor_with_attitude(predictor, test_starts, assessment, None);
    }

    /// [`Self::predictor`], the poses carrying `attitudes` (x, y, z, w, one
    /// per chained trajectory point) instead of no rotation.
    fn predictor_with_attitude(
        &mut self,
        predictor: Predictor,
        test_starts: &[usize],
        assessment: &Assessment,
        attitudes: Option<&[[f64; 4]]>,
    ) {
        let topic = |q| layout::topic(predictor, q);
        let ends = self.timeline.window_ends(test_starts);
        self.ann.scalars(&topic(Quantity::DpPred(Split::Test)), series(&ends, &assessment.dp));
        self.ann.scalars(&topic(Quantity::DpError), scalar_series(&ends, &assessment.step_errors));
        if let Some(velocity) = &assessment.velocity {
            self.ann.scalars(&topic(Quantity::Velocity), series(&ends, velocity));
        }
        if let Some(sigma) = &assessment.velocity_sigma {
            self.ann.scalars(&topic(Quantity::VelocitySigma), series(&ends, sigma));
        }
        for integration in Integration::ALL {
            let trajectory = assessment.trajectory(integration);
            let times = self.timeline.at(&trajectory.sample_indices);
            self.ann
                .scalars(&topic(Quantity::Drift(integration)), scalar_series(&times, &trajectory.drift_m));
            if integration == Integration::Chained {
                self.chained_trajectory(predictor, &times, trajectory, attitudes);
            }
        }
    }

    /// A filter's results: those of every predictor, its poses with the
    /// filter's own attitude, and at each update its position 1σ, its bias
    /// estimates and its attitude error.
    pub fn filter(
        &mut self,
        fused: Fused,
        test_starts: &[usize],
        assessment: &Assessment,
        channels: &FilterChannels,
    ) {
        let predictor = Predictor::Fused(fused);
        self.predictor_with_attitude(predictor, test_starts, assessment, Some(&channels.attitudes));
        let times = self.timeline.at(&channels.updates);
        for (quantity, rows) in [
            (Quantity::PositionSigma, &channels.position_sigma),
            (Quantity::GyroBias, &channels.gyro_bias),
            (Quantity::AccelBias, &channels.accel_bias),
        ] {
            self.ann.scalars(&layout::topic(predictor, quantity), series(&times, rows));
        }
        let errors = times.iter().zip(&channels.attitude_error_deg).map(|(&t, e)| (t, e.to_vec())).collect();
        self.ann.scalars(&layout::topic(predictor, Quantity::AttitudeError), errors);
    }

    fn chained_trajectory(
        &mut self,
        predictor: Predictor,
        times: &[i64],
        trajectory: &Trajectory,
        attitudes: Option<&[[f64; 4]]>,
    ) {
        let world = log::frames::WORLD;
        let attitude = |i: usize| attitudes.map_or(NO_ROTATION, |a| a[i]);
        let poses: Vec<(i64, [f64; 3], [f64; 4])> = times
            .iter()
            .zip(&trajectory.estimated)
            .enumerate()
            .map(|(i, (&t, &p))| (t, p, attitude(i)))
            .collect();
        self.ann.poses(&layout::topic(predictor, Quantity::Pose), world, poses.clone());
        self.ann.transforms(&layout::topic(predictor, Quantity::Tf), world, &layout::frame(predictor), poses);
        // The whole path at the start of the test split, so a 3D view shows the
        // line from the moment playback reaches the test part (a trajectory
        // holds at least its anchor point, so `times[0]` exists).
        let path = trajectory.estimated.iter().enumerate().map(|(i, &p)| (p, attitude(i))).collect();
        self.ann.path(&layout::topic(predictor, Quantity::Trajectory), world, times[0], path);
    }

    /// A model's predicted dp on a split it learned from (starting at `starts`).
    pub fn model_dp(&mut self, kind: ModelKind, split: Split, starts: &[usize], dp: &[[f64; 3]]) {
        let ends = self.timeline.window_ends(starts);
        self.ann.scalars(&layout::topic(Predictor::Model(kind), Quantity::DpPred(split)), series(&ends, dp));
    }

    /// A model's first-layer edge functions: per input node one message whose
    /// data are its edge functions one after another (in a viewer, plot
    /// `.data[:]` against the index: `outputs` curves of `x.len()` points),
    /// the mean importance per row, and the panel as an attachment (for
    /// `kanodo report`).
    pub fn splines(&mut self, kind: ModelKind, panel: &SplinePanel) -> Result<()> {
        let t0 = self.timeline.start();
        for input in &panel.inputs {
            let topic = layout::topic(Predictor::Model(kind), Quantity::Spline(&input.label));
            self.ann.scalars(&topic, vec![(t0, input.edges.concat())]);
        }
        let importance: BTreeMap<String, String> =
            panel.channel_importance().into_iter().map(|(c, v)| (c, format!("{v:.6}"))).collect();
        self.ann.metadata(CHANNEL_IMPORTANCE_NAME, importance);
        self.ann.attachment(SPLINES_NAME, "application/json", t0, serde_json::to_vec(panel)?);
        Ok(())
    }

    /// The model file itself, as an attachment.
    pub fn model_file(&mut self, kind: ModelKind, json: String) {
        let t0 = self.timeline.start();
        self.ann.attachment(&model_attachment(kind), "application/json", t0, json.into_bytes());
    }

    /// The summary, as a JSON document and as its table in a log message.
    pub fn summary(&mut self, summary: &Summary) -> Result<()> {
        let t0 = self.timeline.start();
        add_document(&mut self.ann, SUMMARY_NAME, t0, summary)?;
        self.ann.log_text(&layout::summary_topic(), t0, "kanodo", &summary.table());
        Ok(())
    }

    /// Copies `input` to `output` with the topics of `replaced` dropped and these results added.
    pub fn write(mut self, input: &Path, output: &Path, replaced: layout::Replaced) -> Result<()> {
        for name in layout::replaced_records(replaced) {
            self.ann.drop_record(&name);
        }
        log::annotate(input, output, &layout::replaced_prefixes(replaced), &self.ann)
    }
}
