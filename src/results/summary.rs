//! The summary of an evaluation: its JSON shape (the contract of
//! `kanodo summary --json`) and the table laid out like the study's Table 2,
//! with the baselines beside the models.

use super::columns::Column;
use super::names::{Fused, ModelKind, Predictor};
use crate::dataset::{Alignment, DatasetOptions, FeatureSet, Target};
use crate::eval::{AttitudeMetrics, Baseline, Integration, ModeMetrics};
use crate::fusion::{FilterInit, GyroBiasStart, GyroInput, HeldGyroBias, ImuNoiseModel, VelocityNoise};
use crate::protocol::Protocol;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Bumped when the summary layout changes incompatibly.
pub const SUMMARY_FORMAT: u32 = 1;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    pub format: u32,
    pub sequence: String,
    /// The windows' settings, stored as fields of the summary itself.
    #[serde(flatten)]
    pub windowing: Windowing,
    /// True when features or targets read the ground-truth attitude (as
    /// AirIO's network-only figures do): these are not full odometry.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub ground_truth_attitude: bool,
    pub splits: Splits,
    pub models: Vec<ModelSummary>,
    pub baselines: Vec<BaselineSummary>,
    /// The error-state EKF's rows (`--fuse ekf`): the IMU fused with each
    /// model's velocity, and with nothing (`imu_ekf`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub fused: Vec<FusedSummary>,
}

/// The dataset settings a summary records: those that shape its windows
/// (the stride does not, for test windows never overlap).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Windowing {
    /// How IMU samples were matched to ground truth (`protocol` in
    /// summaries written before the field was named for what it holds).
    #[serde(alias = "protocol")]
    pub alignment: Alignment,
    pub window: usize,
    pub rate_hz: u32,
    /// The model inputs (`raw`, the study's, unless `--features` said otherwise).
    #[serde(default)]
    pub features: FeatureSet,
    /// What the models predict (absent: world dp, the study's).
    #[serde(default, skip_serializing_if = "Target::is_world_dp")]
    pub target: Target,
    /// The `body-history` horizon in ms, for that feature set only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub history_ms: Option<u32>,
}

impl Windowing {
    pub fn of(options: &DatasetOptions) -> Windowing {
        Windowing {
            alignment: options.alignment,
            window: options.window,
            rate_hz: options.rate_hz,
            features: options.features,
            target: options.target,
            history_ms: options.features.has_history().then_some(options.history_ms),
        }
    }
}

/// What a summary's windows were built with, known before the recording
/// is read: results of other settings cannot stand in one table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowSettings {
    pub windowing: Windowing,
    /// Every window a test window (`--split all`), none trained on.
    pub whole_file: bool,
}

impl WindowSettings {
    /// Each setting of `self` that differs from `earlier`'s, as flags:
    /// `--window 20 instead of 10`.
    pub fn differences(&self, earlier: &WindowSettings) -> Vec<String> {
        let split = |whole: bool| if whole { "all" } else { "test" };
        let history = |h: Option<u32>| h.map_or("-".to_string(), |ms| format!("{ms}ms"));
        let (now, before) = (&self.windowing, &earlier.windowing);
        let pairs = [
            ("--alignment", now.alignment.to_string(), before.alignment.to_string()),
            ("--window", now.window.to_string(), before.window.to_string()),
            ("--rate", now.rate_hz.to_string(), before.rate_hz.to_string()),
            ("--features", now.features.to_string(), before.features.to_string()),
            ("--target", now.target.to_string(), before.target.to_string()),
            ("--history", history(now.history_ms), history(before.history_ms)),
            ("--split", split(self.whole_file).to_string(), split(earlier.whole_file).to_string()),
        ];
        pairs
            .into_iter()
            .filter(|(_, now, before)| now != before)
            .map(|(flag, now, before)| format!("{flag} {now} instead of {before}"))
            .collect()
    }
}

/// How a filter ran, the same for every seed.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FilterSummary {
    pub init: FilterInit,
    /// The IMU noise model of its propagation.
    pub imu_noise: ImuNoiseModel,
    /// The velocity updates' rate \[Hz\] (none for `imu_ekf`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub update_hz: Option<f64>,
    /// Where the velocity updates' measurement variance came from (none for `imu_ekf`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_noise: Option<VelocityNoise>,
    /// The mean measurement variance of the updates per body axis
    /// [(m/s)²] (the first seed's): the validation error times its
    /// inflation, or the mean of the variance head's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_variance: Option<[f64; 3]>,
    /// The still period at the start of the recording the biases came from \[s\].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub still_start_s: Option<f64>,
    /// Where the gyro bias started: the still start's mean, the model's
    /// training flights' (where this recording does not start still), or 0.
    pub gyro_bias_start: GyroBiasStart,
    /// Whether the accelerometer bias did (possible only where the attitude at rest is known).
    pub accel_bias_from_still: bool,
    /// The gyro rate the filter integrated (raw in files of older kanodos).
    #[serde(default = "raw_gyro")]
    pub gyro: GyroInput,
    /// The gyro-bias axes the velocity updates left alone (none in files
    /// of older kanodos).
    #[serde(default = "nothing_held")]
    pub hold_gyro_bias: HeldGyroBias,
}

fn nothing_held() -> HeldGyroBias {
    HeldGyroBias::Nothing
}

fn raw_gyro() -> GyroInput {
    GyroInput::Raw
}

/// One filter's row: its test metrics, attitude errors and, per seed, both.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FusedSummary {
    pub name: Fused,
    pub filter: FilterSummary,
    /// The mean over `seeds` when there are several.
    pub metrics: ModeMetrics,
    pub attitude: AttitudeMetrics,
    /// The mean normalised innovation squared of the velocity updates (3 for
    /// a consistent filter), the mean over seeds; absent without updates.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_nis: Option<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub seeds: Vec<FusedSeedRun>,
}

/// One seed's filter result.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FusedSeedRun {
    pub seed: u64,
    pub metrics: ModeMetrics,
    pub attitude: AttitudeMetrics,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_nis: Option<f64>,
}

impl FusedSummary {
    /// A metric over this filter's seeds (its single run when only one ran).
    pub fn spread(&self, pick: MetricPick) -> Option<Spread> {
        spread_over(&self.metrics, self.seeds.iter().map(|s| &s.metrics), pick)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Splits {
    pub train_windows: usize,
    pub val_windows: usize,
    pub test_windows: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ParamCounts {
    pub trainable: usize,
    pub pykan_equivalent: Option<usize>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrainingSummary {
    pub epochs: usize,
    pub best_epoch: usize,
    pub best_val_mse: f64,
    pub seconds: f64,
    /// False when the weights were loaded (`--weights`) rather than trained here.
    pub trained_here: bool,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ModelSummary {
    pub name: ModelKind,
    /// True for a row an evaluation kept from an earlier one of the same
    /// windows: this run did not train (or load) it. Not stored.
    #[serde(skip)]
    pub kept_from_earlier_run: bool,
    pub params: ParamCounts,
    /// The first seed's training.
    pub training: TrainingSummary,
    /// The mean over `seeds` when there are several.
    pub metrics: ModeMetrics,
    /// Every seed's own result, when more than one seed ran.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub seeds: Vec<SeedRun>,
    /// The whole protocol the row ran under: its windows, its training as
    /// the first seed's model records it (batch, epochs, patience, design,
    /// variance head, sparsity), every seed and the model. Per row, not per
    /// summary: a row kept from an earlier evaluation of the same windows
    /// may have trained otherwise. Absent in summaries of kanodo before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settings: Option<Protocol>,
    /// The recordings the model's file says it was trained or validated on
    /// that this file is (or is part of): its results here are in-sample.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub in_sample: Vec<String>,
}

/// One seed's training and test metrics.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SeedRun {
    pub seed: u64,
    pub metrics: ModeMetrics,
    pub training: TrainingSummary,
}

/// A metric over seeds: the mean and the population standard deviation
/// (0 for a single run or a deterministic baseline).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    pub mean: f64,
    pub std: f64,
}

impl Spread {
    fn of(values: &[f64]) -> Option<Spread> {
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let std = (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n).sqrt();
        Some(Spread { mean, std })
    }

    /// Lower is better: `Some(true)` when this interval lies wholly below
    /// `other`'s, `Some(false)` wholly above, `None` when they overlap.
    pub fn below(&self, other: &Spread) -> Option<bool> {
        if self.mean + self.std < other.mean - other.std {
            Some(true)
        } else if self.mean - self.std > other.mean + other.std {
            Some(false)
        } else {
            None
        }
    }

    /// "beats `rival` on `metric` (ours vs theirs)", or "does not beat", only
    /// when the intervals are apart (see [`Spread::below`]); the cells to
    /// `decimals` places.
    pub fn claim(&self, theirs: &Spread, rival: &str, metric: &str, decimals: usize) -> String {
        let word = match self.below(theirs) {
            Some(true) => "beats",
            Some(false) => "does not beat",
            None => "is not distinguishable from (intervals overlap)",
        };
        format!("{word} {rival} on {metric} ({} vs {})", self.cell(decimals), theirs.cell(decimals))
    }

    /// `mean±std` to `decimals` places, or the mean alone when the runs agree.
    pub fn cell(&self, decimals: usize) -> String {
        if self.std > 0.0 {
            format!("{:.*}±{:.*}", decimals, self.mean, decimals, self.std)
        } else {
            format!("{:.*}", decimals, self.mean)
        }
    }
}

impl ModelSummary {
    /// A metric over this model's seeds (its single run when only one seed ran).
    pub fn spread(&self, pick: MetricPick) -> Option<Spread> {
        spread_over(&self.metrics, self.seeds.iter().map(|s| &s.metrics), pick)
    }
}

/// A metric over the runs of several seeds, or the one run `single` when there are none.
fn spread_over<'a>(
    single: &ModeMetrics,
    seeds: impl ExactSizeIterator<Item = &'a ModeMetrics>,
    pick: MetricPick,
) -> Option<Spread> {
    if seeds.len() == 0 {
        return pick(single).map(|v| Spread { mean: v, std: 0.0 });
    }
    let values: Option<Vec<f64>> = seeds.map(pick).collect();
    Spread::of(&values?)
}

/// Picks one metric out of a predictor's metrics, if it has it.
pub type MetricPick = fn(&ModeMetrics) -> Option<f64>;

/// The headline metrics the verdicts compare, with their names.
const VERDICT_METRICS: [(&str, MetricPick); 3] = [
    ("dRMSE", |m| Some(m.chained.drmse_m)),
    ("RTE(1 s)", |m| m.chained.rte_1s_m),
    ("RTE(5 s)", |m| m.chained.rte_5s_m),
];

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct BaselineSummary {
    pub name: Baseline,
    pub metrics: ModeMetrics,
    /// What a reader must know to judge the row (e.g. missing biases).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

impl Summary {
    /// Every model, then every baseline, as the predictor its row names.
    pub fn predictors(&self) -> Vec<Predictor> {
        let models = self.models.iter().map(|m| Predictor::Model(m.name));
        let baselines = self.baselines.iter().map(|b| Predictor::Baseline(b.name));
        let fused = self.fused.iter().map(|f| Predictor::Fused(f.name));
        models.chain(baselines).chain(fused).collect()
    }

    /// The metrics of `predictor`'s row (the mean over seeds), if it has one.
    pub fn metrics_of(&self, predictor: Predictor) -> Option<&ModeMetrics> {
        match predictor {
            Predictor::Model(kind) => self.models.iter().find(|m| m.name == kind).map(|m| &m.metrics),
            Predictor::Baseline(b) => self.baselines.iter().find(|r| r.name == b).map(|r| &r.metrics),
            Predictor::Fused(f) => self.fused.iter().find(|r| r.name == f).map(|r| &r.metrics),
        }
    }

    /// Puts `model` in place of an earlier result of the same name, keeping
    /// the order models were first added in.
    pub fn upsert_model(&mut self, model: ModelSummary) {
        upsert(&mut self.models, model, |a, b| a.name == b.name);
    }

    /// Puts a filter's row in place of an earlier one of the same name.
    pub fn upsert_fused(&mut self, fused: FusedSummary) {
        upsert(&mut self.fused, fused, |a, b| a.name == b.name);
    }

    /// Whether both summaries describe the same windows, so their model rows
    /// can stand in one table.
    pub fn same_protocol(&self, other: &Summary) -> bool {
        self.sequence == other.sequence
            && self.window_settings() == other.window_settings()
            && self.splits == other.splits
    }

    /// The settings its windows were built with.
    pub fn window_settings(&self) -> WindowSettings {
        WindowSettings {
            windowing: self.windowing,
            whole_file: self.splits.train_windows == 0 && self.splits.val_windows == 0,
        }
    }

    /// The plain-text table: one row per model and baseline, Table 2's
    /// columns, for both integration modes, then a verdict sentence per model.
    pub fn table(&self) -> String {
        let mut out = self.table_header();
        let velocity = self
            .models
            .iter()
            .map(|m| &m.metrics)
            .chain(self.baselines.iter().map(|b| &b.metrics))
            .any(|m| m.velocity_rmse_mps.is_some());
        for (mode, integration) in [
            ("chained (kanodo default: windows end to start)", Integration::Chained),
            ("overlapping (the study's sum of every window)", Integration::Overlapping),
        ] {
            // Writing into a String cannot fail.
            let _ = writeln!(out, "\n{mode}");
            out.push_str(&self.mode_table(integration, velocity));
        }
        let _ = writeln!(out);
        out.push_str(&self.notes());
        out.push_str(&self.verdicts());
        let _ = write!(out, "{}", self.comparisons());
        let _ = write!(out, "{}", self.fused_table());
        out
    }

    /// The lines above the tables: the windows, the target, what the inputs read, the seeds.
    fn table_header(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "{}  alignment {}  W={} at {} Hz  features {}  windows train {} / val {} / test {}",
            self.sequence,
            self.windowing.alignment,
            self.windowing.window,
            self.windowing.rate_hz,
            self.windowing.features,
            self.splits.train_windows,
            self.splits.val_windows,
            self.splits.test_windows
        );
        if self.windowing.target != Target::WorldDp || self.windowing.history_ms.is_some() {
            let history = self.windowing.history_ms.map(|h| format!(", history {h} ms")).unwrap_or_default();
            let _ = writeln!(out, "target {}{history}", self.windowing.target.name());
        }
        if self.ground_truth_attitude {
            let _ = writeln!(
                out,
                "The inputs or targets use the ground-truth attitude (gravity direction in the body frame, body-to-world rotation), as AirIO's network-only figures do: this is not full odometry."
            );
        }
        let seeded = self.models.iter().map(|m| m.seeds.len()).max().unwrap_or(0);
        if seeded > 1 {
            let _ = writeln!(out, "Model rows: mean ± standard deviation over {seeded} seeds.");
        }
        out
    }

    /// One integration mode's table: a header, then a row per model and baseline.
    fn mode_table(&self, integration: Integration, velocity: bool) -> String {
        let mut out = String::new();
        let chained = integration == Integration::Chained;
        // AirIO's trajectory metrics exist for the chained trajectory only.
        let mut header = format!(
            "{:<16} {:>9} {:>15} {:>9} {:>9} {:>9} {:>9} {:>9}",
            Column::Row.header(),
            Column::Params.header(),
            Column::Drmse.header(),
            Column::Dmae.header(),
            Column::P50.header(),
            Column::P90.header(),
            Column::Final.header(),
            Column::ValMse.header()
        );
        if chained {
            let _ = write!(
                header,
                " {:>13} {:>13} {:>13}",
                Column::Ate.header(),
                Column::Rte1s.header(),
                Column::Rte5s.header()
            );
            if velocity {
                let _ = write!(header, " {:>13}", Column::Velocity.header());
            }
        }
        let _ = writeln!(out, "{header}");
        let rows = self
            .models
            .iter()
            .map(|m| (m.name.name(), Some(m), &m.metrics))
            .chain(self.baselines.iter().map(|b| (b.name.name(), None, &b.metrics)));
        for (name, model, metrics) in rows {
            let m = metrics.of(integration);
            // A model's cells spread over its seeds; a baseline's are points.
            let spread = |pick: MetricPick| match model {
                Some(model) => model.spread(pick),
                None => pick(metrics).map(|v| Spread { mean: v, std: 0.0 }),
            };
            let step = if chained {
                spread(|m| Some(m.chained.drmse_m))
            } else {
                spread(|m| Some(m.overlapping.drmse_m))
            };
            let spreads = [
                step,
                spread(|m| m.chained.ate_m),
                spread(|m| m.chained.rte_1s_m),
                spread(|m| m.chained.rte_5s_m),
                spread(|m| m.velocity_rmse_mps),
            ];
            let params = model.map(|m| m.params.trainable);
            let val = model.map(|m| m.training.best_val_mse);
            let cell = |s: Option<Spread>, decimals| s.map_or("-".to_string(), |s| s.cell(decimals));
            let params = params.map_or("-".to_string(), |p| p.to_string());
            let val = val.map_or("-".to_string(), |v| format!("{v:.3}"));
            let mut row = format!(
                "{:<16} {:>9} {:>15} {:>9.4} {:>9.3} {:>9.3} {:>9.3} {:>9}",
                name,
                params,
                cell(spreads[0], 4),
                m.dmae_m,
                m.p50_m,
                m.p90_m,
                m.final_m,
                val
            );
            if chained {
                let _ = write!(
                    row,
                    " {:>13} {:>13} {:>13}",
                    cell(spreads[1], 3),
                    cell(spreads[2], 3),
                    cell(spreads[3], 3)
                );
                if velocity {
                    let _ = write!(row, " {:>13}", cell(spreads[4], 3));
                }
            }
            let _ = writeln!(out, "{row}");
        }
        out
    }

    /// How each model trained, what each baseline's note says, and pykan's parameter counts.
    fn notes(&self) -> String {
        let mut out = String::new();
        for model in &self.models {
            let t = &model.training;
            let how = match (model.kept_from_earlier_run, t.trained_here) {
                (true, _) => "kept from an earlier evaluation of this file",
                (false, true) => "trained here",
                (false, false) if model.in_sample.is_empty() => "loaded from a saved model",
                (false, false) => {
                    "loaded from a saved model trained or validated on this recording: IN-SAMPLE"
                }
            };
            let _ = writeln!(
                out,
                "{}: {} epochs, best epoch {}, best validation MSE {:.4} (standardized; 1.0 = predicting the training mean), {:.1} s, {how}.",
                model.name, t.epochs, t.best_epoch, t.best_val_mse, t.seconds
            );
        }
        for baseline in &self.baselines {
            if let Some(note) = &baseline.note {
                let _ = writeln!(out, "{}: {note}", baseline.name);
            }
        }
        for model in &self.models {
            if let Some(p) = model.params.pykan_equivalent {
                let _ = writeln!(
                    out,
                    "{}: {} trainable parameters; pykan counts {} (it adds masks, knot grids and the unused symbolic branch).",
                    model.name, model.params.trainable, p
                );
            }
        }
        out
    }

    /// Whether each model beats zero motion on both step metrics, one sentence each.
    fn verdicts(&self) -> String {
        let mut out = String::new();
        if let Some(zero) = self.baselines.iter().find(|b| b.name == Baseline::Zero) {
            let z = &zero.metrics.chained;
            for model in &self.models {
                let m = &model.metrics.chained;
                let verdict = match (m.drmse_m < z.drmse_m, m.dmae_m < z.dmae_m) {
                    (true, true) => "beats zero motion",
                    (false, false) => "does not beat zero motion",
                    _ => "beats zero motion on only one of the two step metrics",
                };
                let over = if model.seeds.len() > 1 { " (means over seeds)" } else { "" };
                let _ = writeln!(
                    out,
                    "\n{} {verdict}: dRMSE {:.4} m and dMAE {:.4} m against {:.4} m and {:.4} m for predicting no movement, on the same test windows{over}.",
                    model.name, m.drmse_m, m.dmae_m, z.drmse_m, z.dmae_m
                );
            }
        }
        out
    }

    /// The filters' rows, and whether each fused model beats the IMU alone
    /// in the same filter and zero motion; empty without `--fuse`.
    fn fused_table(&self) -> String {
        let mut out = String::new();
        let Some(first) = self.fused.first() else { return out };
        let f = &first.filter;
        let start = match f.init {
            FilterInit::Truth => "from the true state at the first test sample".to_string(),
            FilterInit::Rest => "from rest (roll and pitch from the accelerometer, yaw 0, velocity 0; the path is placed on the true position and heading at the start for the metrics only)".to_string(),
            FilterInit::Auto => "from the network's first velocity and the first second's gravity direction (yaw 0; the path is placed on the true position and heading at the start for the metrics only)".to_string(),
            FilterInit::Given => "from the given velocity, roll and pitch (yaw 0)".to_string(),
        };
        let still = match (f.gyro_bias_start, f.still_start_s) {
            (GyroBiasStart::StillStart, Some(s)) => format!(
                "gyro bias{} from the {s:.2} s still start",
                if f.accel_bias_from_still { " and accelerometer bias" } else { "" }
            ),
            (GyroBiasStart::TrainingFlights, _) => match f.gyro {
                GyroInput::Raw => {
                    "gyro bias from the still starts of the model's training flights (this one \
                                   does not start still)"
                        .to_string()
                }
                GyroInput::Calibrated => {
                    "gyro bias from the calibration's (this one does not start still)".to_string()
                }
            },
            _ => "biases start at 0 (the recording does not start still)".to_string(),
        };
        let still = match f.hold_gyro_bias {
            HeldGyroBias::Nothing => still,
            held => format!("{still}, held by the velocity updates on axes {held}"),
        };
        let still = match f.gyro {
            GyroInput::Raw => still,
            GyroInput::Calibrated => {
                format!("the gyro corrected by the model's calibration (scale, misalignment, bias); {still}")
            }
        };
        let _ = writeln!(
            out,
            "\nfused with the IMU (error-state EKF, started {start}; {still}; no ground truth after the start)"
        );
        let _ = writeln!(
            out,
            "{:<16} {:>13} {:>13} {:>13} {:>13} {:>11} {:>9} {:>11} {:>7}",
            Column::Row.header(),
            Column::Ate.header(),
            Column::Rte1s.header(),
            Column::Rte5s.header(),
            Column::Velocity.header(),
            Column::Tilt.header(),
            Column::Yaw.header(),
            Column::YawDrift.header(),
            Column::Nis.header()
        );
        let cell = |s: Option<Spread>, decimals| s.map_or("-".to_string(), |s| s.cell(decimals));
        for row in &self.fused {
            let a = &row.attitude;
            let _ = writeln!(
                out,
                "{:<16} {:>13} {:>13} {:>13} {:>13} {:>11.2} {:>9.2} {:>11.2} {:>7}",
                row.name.name(),
                cell(row.spread(|m| m.chained.ate_m), 3),
                cell(row.spread(|m| m.chained.rte_1s_m), 3),
                cell(row.spread(|m| m.chained.rte_5s_m), 3),
                cell(row.spread(|m| m.velocity_rmse_mps), 3),
                a.roll_pitch_rmse_deg,
                a.yaw_rmse_deg,
                a.yaw_drift_deg_per_min,
                row.mean_nis.map_or("-".to_string(), |n| format!("{n:.2}"))
            );
        }
        let imu = self.fused.iter().find(|r| r.name == Fused::ImuOnly);
        let zero = self.baselines.iter().find(|b| b.name == Baseline::Zero);
        let ate: MetricPick = |m| m.chained.ate_m;
        let rte5: MetricPick = |m| m.chained.rte_5s_m;
        for row in self.fused.iter().filter(|r| r.name != Fused::ImuOnly) {
            let mut rivals: Vec<(String, &str, MetricPick, Option<Spread>)> = Vec::new();
            if let Some(imu) = imu {
                rivals.push((imu.name.to_string(), "ATE", ate, imu.spread(ate)));
                rivals.push((imu.name.to_string(), "RTE(5 s)", rte5, imu.spread(rte5)));
            }
            if let Some(zero) = zero {
                let point = rte5(&zero.metrics).map(|v| Spread { mean: v, std: 0.0 });
                rivals.push((zero.name.to_string(), "RTE(5 s)", rte5, point));
            }
            let lines: Vec<String> = rivals
                .into_iter()
                .filter_map(|(rival, metric, pick, theirs)| {
                    Some(row.spread(pick)?.claim(&theirs?, &rival, metric, 3))
                })
                .collect();
            if !lines.is_empty() {
                let _ = writeln!(out, "{}: {}.", row.name, lines.join("; "));
            }
        }
        out
    }

    /// One sentence per (model, rival) pair and headline metric: "beats"
    /// or "does not beat" only when the intervals (mean ± std over seeds;
    /// a point for a baseline or a single run) do not overlap.
    fn comparisons(&self) -> String {
        let mut out = String::new();
        let rivals: Vec<(&str, &ModeMetrics)> = self
            .baselines
            .iter()
            .filter(|b| matches!(b.name, Baseline::Zero | Baseline::Linear))
            .map(|b| (b.name.name(), &b.metrics))
            .collect();
        for model in &self.models {
            let mut lines = Vec::new();
            for (metric, pick) in VERDICT_METRICS {
                let Some(ours) = model.spread(pick) else { continue };
                let mut against: Vec<(String, Spread)> = rivals
                    .iter()
                    .filter_map(|(name, m)| pick(m).map(|v| (name.to_string(), Spread { mean: v, std: 0.0 })))
                    .collect();
                against.extend(
                    self.models
                        .iter()
                        .filter(|other| other.name != model.name)
                        .filter_map(|other| other.spread(pick).map(|s| (other.name.to_string(), s))),
                );
                for (rival, theirs) in against {
                    lines.push(ours.claim(&theirs, &rival, metric, 4));
                }
            }
            if !lines.is_empty() {
                let _ = writeln!(out, "{}: {}.", model.name, lines.join("; "));
            }
        }
        out
    }
}

/// Puts `row` in place of the first of `rows` that `same` matches, or after them.
fn upsert<T>(rows: &mut Vec<T>, row: T, same: impl Fn(&T, &T) -> bool) {
    match rows.iter_mut().find(|r| same(r, &row)) {
        Some(slot) => *slot = row,
        None => rows.push(row),
    }
}

/// One row of the study's Table 2 (V1_01_easy, W = 10), as published. Its
/// drift columns use the overlapping sum.
pub struct StudyRow {
    pub model: ModelKind,
    pub params: usize,
    pub drmse_m: f64,
    pub dmae_m: f64,
    pub p50_m: f64,
    pub p90_m: f64,
    pub final_m: f64,
}

/// The study's published Table 2, the reference kanodo's rows stand beside.
pub const STUDY_TABLE2: [StudyRow; 2] = [
    StudyRow {
        model: ModelKind::Mlp,
        params: 57_859,
        drmse_m: 0.023,
        dmae_m: 0.021,
        p50_m: 5.18,
        p90_m: 10.06,
        final_m: 17.23,
    },
    StudyRow {
        model: ModelKind::Kan,
        params: 8_444,
        drmse_m: 0.022,
        dmae_m: 0.019,
        p50_m: 3.22,
        p90_m: 6.96,
        final_m: 9.61,
    },
];

/// The study's rows next to kanodo's measured ones (overlapping mode, which
/// is how the study integrates), baselines included.
pub fn study_comparison(summary: &Summary) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Beside the study's Table 2 (overlapping integration, as the study does it; {} protocol):",
        summary.windowing.alignment
    );
    let _ = writeln!(
        out,
        "{:<24} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
        Column::Row.header(),
        Column::Params.header(),
        Column::Drmse.header(),
        Column::Dmae.header(),
        Column::P50.header(),
        Column::P90.header(),
        Column::Final.header()
    );
    for study in &STUDY_TABLE2 {
        let _ = writeln!(
            out,
            "{:<24} {:>9} {:>9.3} {:>9.3} {:>9.2} {:>9.2} {:>9.2}",
            format!("study {}", study.model),
            study.params,
            study.drmse_m,
            study.dmae_m,
            study.p50_m,
            study.p90_m,
            study.final_m
        );
        if let Some(ours) = summary.models.iter().find(|m| m.name == study.model) {
            let m = &ours.metrics.overlapping;
            let params = ours.params.pykan_equivalent.unwrap_or(ours.params.trainable);
            let _ = writeln!(
                out,
                "{:<24} {:>9} {:>9.3} {:>9.3} {:>9.2} {:>9.2} {:>9.2}",
                format!("kanodo {}", ours.name),
                params,
                m.drmse_m,
                m.dmae_m,
                m.p50_m,
                m.p90_m,
                m.final_m
            );
        }
    }
    for baseline in &summary.baselines {
        let m = &baseline.metrics.overlapping;
        let _ = writeln!(
            out,
            "{:<24} {:>9} {:>9.3} {:>9.3} {:>9.2} {:>9.2} {:>9.2}",
            Predictor::Baseline(baseline.name).label(),
            "-",
            m.drmse_m,
            m.dmae_m,
            m.p50_m,
            m.p90_m,
            m.final_m
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::Metrics;

    fn metrics(drmse_m: f64, dmae_m: f64) -> ModeMetrics {
        let m = Metrics {
            drmse_m,
            dmae_m,
            p50_m: 1.0,
            p90_m: 2.0,
            final_m: 3.0,
            ate_m: None,
            rte_1s_m: None,
            rte_5s_m: None,
        };
        ModeMetrics { chained: m, overlapping: m, velocity_rmse_mps: None, velocity_within_1sigma: None }
    }

    fn model(name: ModelKind, drmse: f64, dmae: f64, epochs: usize) -> ModelSummary {
        ModelSummary {
            name,
            kept_from_earlier_run: false,
            in_sample: Vec::new(),
            params: ParamCounts {
                trainable: 4_700,
                pykan_equivalent: (name == ModelKind::Kan).then_some(8_444),
            },
            training: TrainingSummary {
                epochs,
                best_epoch: 1,
                best_val_mse: 1.2,
                seconds: 3.0,
                trained_here: true,
            },
            metrics: metrics(drmse, dmae),
            seeds: Vec::new(),
            settings: None,
        }
    }

    fn summary() -> Summary {
        Summary {
            format: SUMMARY_FORMAT,
            sequence: "V1_01_easy".into(),
            windowing: Windowing {
                alignment: Alignment::Paper,
                window: 10,
                rate_hz: 200,
                features: FeatureSet::Raw,
                target: Target::WorldDp,
                history_ms: None,
            },
            ground_truth_attitude: false,
            splits: Splits { train_windows: 18_629, val_windows: 4_658, test_windows: 5_815 },
            models: vec![model(ModelKind::Mlp, 0.023, 0.021, 5), model(ModelKind::Kan, 0.020, 0.017, 7)],
            baselines: vec![BaselineSummary {
                name: Baseline::Zero,
                metrics: metrics(0.0215, 0.0179),
                note: None,
            }],
            fused: Vec::new(),
        }
    }

    #[test]
    fn upsert_replaces_by_name_and_keeps_order() {
        let mut s = summary();
        s.upsert_model(model(ModelKind::Mlp, 0.5, 0.5, 99));
        assert_eq!(s.models.iter().map(|m| m.name).collect::<Vec<_>>(), [ModelKind::Mlp, ModelKind::Kan]);
        assert_eq!(s.models[0].training.epochs, 99);
        let mut other = summary();
        other.windowing.alignment = Alignment::Sound;
        assert!(s.same_protocol(&summary()) && !s.same_protocol(&other));
    }

    #[test]
    fn table_states_plainly_which_model_beats_zero_motion() {
        let table = summary().table();
        assert!(table.contains("mlp does not beat zero motion"), "{table}");
        assert!(table.contains("kan beats zero motion"), "{table}");
        let mut s = summary();
        s.models[1] = model(ModelKind::Kan, 0.021, 0.0185, 1);
        assert!(s.table().contains("kan beats zero motion on only one"), "{}", s.table());
        assert!(table.contains("pykan counts 8444"), "{table}");
        assert!(table.contains("18629") && table.contains("0.0215"), "{table}");
    }

    /// The windowing is stored as the summary's own fields, in their
    /// order, and a summary that names the alignment `protocol` still reads.
    #[test]
    fn windowing_fields_stay_top_level_and_the_old_name_reads() {
        let json = serde_json::to_string(&summary()).unwrap();
        let at = |key: &str| json.find(&format!("\"{key}\":")).unwrap_or_else(|| panic!("{key}"));
        let order = ["sequence", "alignment", "window", "rate_hz", "features", "splits"].map(at);
        assert!(order.windows(2).all(|pair| pair[0] < pair[1]), "{json}");
        let older = json.replace("\"alignment\":", "\"protocol\":");
        let read: Summary = serde_json::from_str(&older).unwrap();
        assert_eq!(read.windowing.alignment, Alignment::Paper);
        assert_eq!(read, summary());
    }

    #[test]
    fn json_follows_the_published_schema() {
        let mut s = summary();
        s.baselines[0].note = Some("why".into());
        let mut protocol =
            Protocol { models: vec![ModelKind::Kan], seeds: vec![1, 2], ..Protocol::default() };
        protocol.training.sparsity = Some(0.001);
        protocol.training.max_epochs = Some(3);
        s.models[1].settings = Some(protocol);
        let value = serde_json::to_value(&s).unwrap();
        crate::schema_check::validate(&value, "summary.schema.json").unwrap();
        let mut broken = value.clone();
        broken["models"][0]["metrics"]["chained"].as_object_mut().unwrap().remove("p90_m");
        assert!(crate::schema_check::validate(&broken, "summary.schema.json").is_err());
    }

    #[test]
    fn study_comparison_puts_kanodo_rows_beside_the_study() {
        let text = study_comparison(&summary());
        let lines: Vec<&str> = text.lines().collect();
        let study = lines.iter().position(|l| l.starts_with("study kan")).unwrap();
        assert!(lines[study + 1].starts_with("kanodo kan") && lines[study + 1].contains("8444"), "{text}");
        assert!(text.contains("baseline zero"), "{text}");
        // The longest label, "baseline dead_reckoning", still leaves the columns aligned.
        let mut s = summary();
        s.baselines.push(BaselineSummary {
            name: Baseline::DeadReckoning,
            metrics: metrics(3.3, 2.5),
            note: None,
        });
        let text = study_comparison(&s);
        let header = text.lines().position(|l| l.starts_with("row")).unwrap();
        let widths: Vec<usize> = text.lines().skip(header).filter(|l| !l.is_empty()).map(str::len).collect();
        assert!(widths.len() > 5 && widths.iter().all(|&w| w == widths[0]), "{text}");
    }

    fn seeded(name: ModelKind, drmse: &[f64]) -> ModelSummary {
        let mut m = model(name, 0.0, 0.0, 1);
        m.seeds = drmse
            .iter()
            .enumerate()
            .map(|(i, &d)| SeedRun {
                seed: 42 + i as u64,
                metrics: metrics(d, d),
                training: m.training.clone(),
            })
            .collect();
        let all: Vec<ModeMetrics> = m.seeds.iter().map(|s| s.metrics).collect();
        m.metrics = ModeMetrics::mean(&all);
        m
    }

    #[test]
    fn a_claim_is_printed_only_when_the_seed_intervals_do_not_overlap() {
        let mut s = summary();
        // kan 0.010 ± 0.001, mlp 0.0205 ± 0.0015 (overlaps zero's 0.0215), linear 0.019.
        s.models = vec![seeded(ModelKind::Kan, &[0.009, 0.011]), seeded(ModelKind::Mlp, &[0.019, 0.022])];
        s.baselines.push(BaselineSummary {
            name: Baseline::Linear,
            metrics: metrics(0.019, 0.019),
            note: None,
        });
        let kan = s.models[0].spread(|m| Some(m.chained.drmse_m)).unwrap();
        assert!((kan.mean - 0.010).abs() < 1e-12 && (kan.std - 0.001).abs() < 1e-12);
        let table = s.table();
        assert!(table.contains("mean ± standard deviation over 2 seeds"), "{table}");
        assert!(table.contains("0.0100±0.0010"), "{table}");
        assert!(table.contains("kan: beats zero on dRMSE"), "{table}");
        assert!(table.contains("beats linear on dRMSE (0.0100±0.0010 vs 0.0190)"), "{table}");
        assert!(table.contains("beats mlp on dRMSE"), "{table}");
        assert!(
            table.contains("mlp: is not distinguishable from (intervals overlap) zero on dRMSE"),
            "{table}"
        );
        assert!(table.contains("is not distinguishable from (intervals overlap) linear on dRMSE"), "{table}");
        assert!(table.contains("does not beat kan on dRMSE"), "{table}");
        // The JSON keeps every seed.
        let json = serde_json::to_value(&s).unwrap();
        assert_eq!(json["models"][0]["seeds"].as_array().unwrap().len(), 2);
        crate::schema_check::validate(&json, "summary.schema.json").unwrap();
    }

    #[test]
    fn intervals_compare_only_when_apart() {
        let a = Spread { mean: 1.0, std: 0.1 };
        assert_eq!(a.below(&Spread { mean: 1.3, std: 0.1 }), Some(true));
        assert_eq!(a.below(&Spread { mean: 0.7, std: 0.1 }), Some(false));
        assert_eq!(a.below(&Spread { mean: 1.15, std: 0.1 }), None);
    }
}
