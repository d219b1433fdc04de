//! `kanodo ablate`: the study's sampling-rate x window-size ablation. Every
//! (rate, W, model) cell is trained and evaluated on the same protocol with
//! the baselines of its own windows. Finished cells are stored in a JSON
//! state file beside the MCAP as they complete, so an interrupted run resumes;
//! the finished grid also goes into the MCAP for `kanodo report`.

use super::evaluate::{
    baseline_predictions, baseline_summary, obtain_model, prepare_recording, EvalSplit, EvaluateOptions,
};
use crate::atomic::AtomicOutput;
use crate::dataset::{Alignment, DatasetOptions, FeatureSet};
use crate::eval::{self, ModeMetrics};
use crate::log::{self, Annotations};
use crate::plots::{self, Heatmap};
use crate::report::BaselineSummary;
use anyhow::{ensure, Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Name of the metadata record and attachment holding the ablation.
pub const ABLATION_NAME: &str = "kanodo.ablation";
/// Bumped when the ablation JSON changes incompatibly.
pub const ABLATION_FORMAT: u32 = 1;

pub struct AblateOptions {
    pub input: PathBuf,
    pub rates: Vec<u32>,
    pub windows: Vec<usize>,
    pub models: Vec<String>,
    /// Where the state JSON and heat maps go; default `<input stem>.ablation/` beside the MCAP.
    pub out_dir: Option<PathBuf>,
    pub settings: AblationSettings,
    pub quiet: bool,
}

/// Everything besides the grid that decides a cell's numbers: a stored cell
/// is reused only when these are equal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AblationSettings {
    pub alignment: Alignment,
    #[serde(default)]
    pub features: FeatureSet,
    pub batch_size: Option<usize>,
    pub max_epochs: Option<usize>,
    pub seed: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AblationCell {
    pub rate_hz: u32,
    pub window: usize,
    pub model: String,
    pub test_windows: usize,
    pub epochs: usize,
    pub seconds: f64,
    pub metrics: ModeMetrics,
    /// The baselines on this cell's test windows.
    pub baselines: Vec<BaselineSummary>,
}

impl AblationCell {
    fn key(&self) -> (u32, usize, &str) {
        (self.rate_hz, self.window, &self.model)
    }

    fn baseline(&self, name: &str) -> Option<&ModeMetrics> {
        self.baselines.iter().find(|b| b.name == name).map(|b| &b.metrics)
    }
}

/// The ablation as stored (state file, MCAP attachment, `--json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ablation {
    pub format: u32,
    pub sequence: String,
    pub settings: AblationSettings,
    pub rates: Vec<u32>,
    pub windows: Vec<usize>,
    pub models: Vec<String>,
    /// Sorted by rate, window, then model order.
    pub cells: Vec<AblationCell>,
}

/// What one heat map shows, read off a cell.
pub struct HeatmapMetric {
    pub name: &'static str,
    pub title: &'static str,
    pub value: fn(&AblationCell) -> Option<f64>,
}

fn ratio(a: f64, b: f64) -> Option<f64> {
    (b > 0.0).then_some(a / b)
}

/// The heat maps drawn per model: the study's dRMSE, the chained final drift,
/// and dRMSE relative to zero motion (below 1 beats it).
pub const HEATMAP_METRICS: [HeatmapMetric; 3] = [
    HeatmapMetric { name: "drmse", title: "dRMSE [m]", value: |c| Some(c.metrics.chained.drmse_m) },
    HeatmapMetric {
        name: "final_chained",
        title: "final drift, chained [m]",
        value: |c| Some(c.metrics.chained.final_m),
    },
    HeatmapMetric {
        name: "drmse_vs_zero",
        title: "dRMSE / zero-motion dRMSE",
        value: |c| ratio(c.metrics.chained.drmse_m, c.baseline("zero")?.chained.drmse_m),
    },
];

impl Ablation {
    fn cell(&self, rate: u32, window: usize, model: &str) -> Option<&AblationCell> {
        self.cells.iter().find(|c| c.key() == (rate, window, model))
    }

    /// One heat map per model and metric: rows are rates, columns windows.
    pub fn heatmaps(&self) -> Vec<(String, Heatmap)> {
        let mut out = Vec::new();
        for model in &self.models {
            for metric in &HEATMAP_METRICS {
                let values = self
                    .rates
                    .iter()
                    .map(|&r| {
                        self.windows.iter().map(|&w| self.cell(r, w, model).and_then(metric.value)).collect()
                    })
                    .collect();
                out.push((
                    format!("ablation_{model}_{}", metric.name),
                    Heatmap {
                        title: format!("{} {model}: {} (rows Hz, columns W)", self.sequence, metric.title),
                        rows: self.rates.iter().map(|r| format!("{r} Hz")).collect(),
                        columns: self.windows.iter().map(|w| format!("W={w}")).collect(),
                        values,
                    },
                ));
            }
        }
        out
    }

    /// One line per cell with the baselines of its windows.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let s = &self.settings;
        // Writing into a String cannot fail.
        let _ = writeln!(
            out,
            "{} ablation  protocol {:?}  features {:?}  seed {}  max epochs {}",
            self.sequence,
            s.alignment,
            s.features,
            s.seed,
            s.max_epochs.map_or("default".to_string(), |e| e.to_string())
        );
        let _ = writeln!(
            out,
            "{:>5} {:>4} {:<5} {:>6} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "Hz",
            "W",
            "model",
            "test",
            "epochs",
            "dRMSE m",
            "zero",
            "mean",
            "final ch",
            "zero ch",
            "final ov",
            "zero ov"
        );
        for c in &self.cells {
            let zero = c.baseline("zero");
            let mean = c.baseline("mean");
            let pick = |m: Option<&ModeMetrics>, f: fn(&ModeMetrics) -> f64| m.map_or(f64::NAN, f);
            let _ = writeln!(
                out,
                "{:>5} {:>4} {:<5} {:>6} {:>6} {:>9.4} {:>9.4} {:>9.4} {:>9.3} {:>9.3} {:>9.3} {:>9.3}",
                c.rate_hz,
                c.window,
                c.model,
                c.test_windows,
                c.epochs,
                c.metrics.chained.drmse_m,
                pick(zero, |m| m.chained.drmse_m),
                pick(mean, |m| m.chained.drmse_m),
                c.metrics.chained.final_m,
                pick(zero, |m| m.chained.final_m),
                c.metrics.overlapping.final_m,
                pick(zero, |m| m.overlapping.final_m),
            );
        }
        let beats = self
            .cells
            .iter()
            .filter(|c| c.baseline("zero").is_some_and(|z| c.metrics.chained.drmse_m < z.chained.drmse_m))
            .count();
        let _ = writeln!(out, "\n{beats} of {} cells beat zero motion on dRMSE.", self.cells.len());
        out
    }
}

/// The state file of an ablation of `input` in `dir`.
fn state_path(dir: &Path) -> PathBuf {
    dir.join("ablation.json")
}

pub fn default_out_dir(input: &Path) -> PathBuf {
    let stem =
        input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "recording".into());
    input.with_file_name(format!("{stem}.ablation"))
}

/// Cells finished by an earlier run with the same settings, if any.
fn resume(path: &Path, settings: &AblationSettings) -> Result<Vec<AblationCell>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let stored: Ablation = serde_json::from_str(&text).with_context(|| {
        format!("{} is not an ablation state file (delete it to start over)", path.display())
    })?;
    if stored.format != ABLATION_FORMAT || &stored.settings != settings {
        return Ok(Vec::new());
    }
    Ok(stored.cells)
}

fn write_json(path: &Path, ablation: &Ablation) -> Result<()> {
    let out = AtomicOutput::new(path)?;
    std::fs::write(out.temp_path(), serde_json::to_vec_pretty(ablation)?)
        .with_context(|| format!("writing {}", out.temp_path().display()))?;
    out.commit()
}

fn sort_cells(cells: &mut [AblationCell], models: &[String]) {
    let order = |m: &str| models.iter().position(|n| n == m).unwrap_or(usize::MAX);
    cells.sort_by_key(|c| (c.rate_hz, c.window, order(&c.model)));
}

/// Trains and evaluates one cell.
fn run_cell(
    logged: &log::LoggedRecording,
    opts: &AblateOptions,
    (rate_hz, window, model_name): (u32, usize, &str),
) -> Result<AblationCell> {
    let dataset = DatasetOptions {
        alignment: opts.settings.alignment,
        window,
        stride: 1,
        rate_hz,
        features: opts.settings.features,
        ..DatasetOptions::default()
    };
    let prepared = prepare_recording(logged, &opts.input, &dataset)
        .with_context(|| format!("cell {rate_hz} Hz, W={window}"))?;
    let mut baselines = Vec::new();
    for (name, dp) in baseline_predictions(&prepared)? {
        baselines.push(baseline_summary(&prepared, name, &dp)?);
    }
    let train_opts = EvaluateOptions {
        input: opts.input.clone(),
        output: None,
        models: vec![model_name.to_string()],
        weights: None,
        save_model: None,
        dataset,
        split: EvalSplit::Test,
        batch_size: opts.settings.batch_size,
        max_epochs: opts.settings.max_epochs,
        seeds: vec![opts.settings.seed],
        // The bar over cells is the only one drawn.
        quiet: true,
    };
    let (mut model, _) = obtain_model(model_name, &prepared, &train_opts)
        .with_context(|| format!("training {model_name} for {rate_hz} Hz, W={window}"))?;
    let dp = eval::rows_from_array(model.predict_dp(&prepared.data.test)?.view())?;
    Ok(AblationCell {
        rate_hz,
        window,
        model: model_name.to_string(),
        test_windows: prepared.data.test.len(),
        epochs: model.report.epochs_run,
        seconds: model.report.seconds,
        metrics: eval::evaluate(&prepared.test_windows()?, &dp)?,
        baselines,
    })
}

/// Runs (or resumes) the grid, writes the state JSON and heat maps into the
/// output folder and the result into the MCAP.
pub fn ablate(opts: &AblateOptions) -> Result<Ablation> {
    ensure!(
        !opts.rates.is_empty() && !opts.windows.is_empty(),
        "the grid needs at least one rate and one window"
    );
    ensure!(!opts.models.is_empty(), "no model selected");
    let out_dir = opts.out_dir.clone().unwrap_or_else(|| default_out_dir(&opts.input));
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let state = state_path(&out_dir);
    let logged = log::read_recording(&opts.input)?;
    let sequence = logged.sequence.clone().unwrap_or_else(|| {
        opts.input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    });
    let mut ablation = Ablation {
        format: ABLATION_FORMAT,
        sequence,
        settings: opts.settings.clone(),
        rates: opts.rates.clone(),
        windows: opts.windows.clone(),
        models: opts.models.clone(),
        cells: Vec::new(),
    };
    let done = resume(&state, &opts.settings)?;
    let mut pending = Vec::new();
    for &rate in &opts.rates {
        for &window in &opts.windows {
            for model in &opts.models {
                match done.iter().find(|c| c.key() == (rate, window, model.as_str())) {
                    Some(cell) => ablation.cells.push(cell.clone()),
                    None => pending.push((rate, window, model.as_str())),
                }
            }
        }
    }
    // Cells outside this grid stay in the state file for a later, larger run.
    let kept: Vec<AblationCell> =
        done.into_iter().filter(|c| !ablation.cells.iter().any(|k| k.key() == c.key())).collect();
    let bar = crate::progress::bar((ablation.cells.len() + pending.len()) as u64, "cells", opts.quiet);
    bar.set_position(ablation.cells.len() as u64);
    let shared = Mutex::new(ablation);
    let save = |cell: AblationCell| -> Result<()> {
        // A poisoned lock means another cell panicked; its error ends the run anyway.
        let mut guard = shared.lock().map_err(|_| anyhow::anyhow!("a cell panicked"))?;
        let ablation = &mut *guard;
        ablation.cells.push(cell);
        let mut stored = ablation.clone();
        stored.cells.extend(kept.iter().cloned());
        sort_cells(&mut stored.cells, &ablation.models);
        write_json(&state, &stored)
    };
    pending.par_iter().try_for_each(|&cell| -> Result<()> {
        crate::interrupt::check()?;
        let result = run_cell(&logged, opts, cell)?;
        save(result)?;
        bar.inc(1);
        Ok(())
    })?;
    bar.finish_and_clear();
    let mut ablation = shared.into_inner().map_err(|_| anyhow::anyhow!("a cell panicked"))?;
    sort_cells(&mut ablation.cells, &opts.models);
    for (name, heatmap) in ablation.heatmaps() {
        plots::heatmap(&heatmap, &out_dir.join(name))?;
    }
    store_in_recording(&opts.input, &ablation, logged.imu.first().map_or(0, |s| s.t_ns))?;
    Ok(ablation)
}

fn store_in_recording(path: &Path, ablation: &Ablation, t0: i64) -> Result<()> {
    let mut ann = Annotations::new();
    ann.json_document(ABLATION_NAME, t0, ablation)?;
    // No topics are replaced: the ablation lives in metadata and an attachment.
    log::annotate(path, path, &[], &ann)
}

/// The ablation stored in a file by an earlier `kanodo ablate`, if any.
pub fn stored_ablation(path: &Path) -> Result<Option<Ablation>> {
    let Some(ablation) = log::read_json_document::<Ablation>(path, ABLATION_NAME)? else {
        return Ok(None);
    };
    ensure!(
        ablation.format == ABLATION_FORMAT,
        "{}: ablation format {} (this kanodo reads {ABLATION_FORMAT}); run ablate again",
        path.display(),
        ablation.format
    );
    Ok(Some(ablation))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::Metrics;

    fn cell(rate: u32, window: usize, model: &str, drmse: f64, zero: f64) -> AblationCell {
        let m = |d| Metrics {
            drmse_m: d,
            dmae_m: d,
            p50_m: d,
            p90_m: d,
            final_m: d,
            ate_m: None,
            rte_1s_m: None,
            rte_5s_m: None,
        };
        let mode = |d| ModeMetrics { chained: m(d), overlapping: m(d), velocity_rmse_mps: None };
        AblationCell {
            rate_hz: rate,
            window,
            model: model.into(),
            test_windows: 10,
            epochs: 1,
            seconds: 0.0,
            metrics: mode(drmse),
            baselines: vec![BaselineSummary { name: "zero".into(), metrics: mode(zero), note: None }],
        }
    }

    #[test]
    fn heatmaps_put_rates_in_rows_windows_in_columns_and_leave_missing_cells_empty() {
        let ablation = Ablation {
            format: ABLATION_FORMAT,
            sequence: "s".into(),
            settings: AblationSettings {
                alignment: Alignment::Sound,
                features: FeatureSet::Raw,
                batch_size: None,
                max_epochs: None,
                seed: 1,
            },
            rates: vec![25, 50],
            windows: vec![5, 10],
            models: vec!["kan".into()],
            cells: vec![cell(25, 10, "kan", 0.5, 1.0), cell(50, 5, "kan", 3.0, 2.0)],
        };
        let maps = ablation.heatmaps();
        assert_eq!(maps.len(), HEATMAP_METRICS.len());
        let (name, vs_zero) = &maps[2];
        assert_eq!(name, "ablation_kan_drmse_vs_zero");
        assert_eq!(vs_zero.values, vec![vec![None, Some(0.5)], vec![Some(1.5), None]]);
        assert!(ablation.table().contains("1 of 2 cells beat zero motion"));
    }
}
