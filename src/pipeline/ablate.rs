//! `kanodo ablate`: the study's sampling-rate x window-size ablation. Every
//! (rate, W, model) cell is trained and evaluated on the same protocol with
//! the baselines of its own windows.
//!
//! A cell is the unit of work and of resumption: each finished cell is
//! stored as its own file in `<results>/cells/`, and a cell whose file holds
//! a result for the same settings is not trained again. That makes a grid
//! shardable: `--shard K/N` runs only the K-th of N shares of the cells into
//! the results folder (on as many machines as there are shards, e.g. a Slurm
//! job array), and `--merge DIR FILE` then writes the table, the heat maps and
//! the MCAP copy from the stored cells exactly as a single run would, through
//! the same code.

use crate::atomic;
use crate::eval::Baseline;
use crate::log;
use crate::plots::{self, Heatmap};
use crate::protocol::{Protocol, Requested, Setting};
use crate::results::ablation::{
    Ablation, AblationCell, AblationSettings, CellKey, Grid, StoredCell, ABLATION_FORMAT, CELL_FORMAT,
    GRID_DOCUMENT,
};
use crate::results::layout::ABLATION_NAME;
use crate::results::store_document;
use crate::study::ablation::run_cell;
use anyhow::{bail, ensure, Context, Result};
use rayon::prelude::*;
use serde::Serialize;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::str::FromStr;

pub struct AblateOptions {
    pub input: PathBuf,
    pub rates: Vec<u32>,
    pub windows: Vec<usize>,
    /// The models of the grid and how every cell trains (its rate and
    /// window are the grid's).
    pub protocol: Protocol,
    /// Where the cells, result JSON and heat maps go; default `<input stem>.ablation/` beside the MCAP.
    pub out_dir: Option<PathBuf>,
    pub quiet: bool,
}

/// One share of a grid's cells: shard `index` of `count`, 1-based as
/// `--shard 2/4` and Slurm's `--array=1-4` task ids say it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// A contiguous block of the grid-ordered cells, sizes differing by at
    /// most one. Neighbouring cells differ in model first, so every shard of
    /// a large grid gets a mix of the (differently costly) models.
    pub fn share(self, cells: usize) -> Range<usize> {
        (self.index - 1) * cells / self.count..self.index * cells / self.count
    }
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let parsed =
            text.split_once('/').and_then(|(k, n)| Some((k.trim().parse().ok()?, n.trim().parse().ok()?)));
        match parsed {
            Some((index, count)) if index >= 1 && index <= count => Ok(Shard { index, count }),
            _ => Err(format!("shard must be K/N with 1 <= K <= N, got {text:?}")),
        }
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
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
        value: |c| ratio(c.metrics.chained.drmse_m, c.baseline(Baseline::Zero)?.chained.drmse_m),
    },
];

/// One heat map per model and metric of `ablation`: rows are rates, columns windows.
pub fn heatmaps(ablation: &Ablation) -> Vec<(String, Heatmap)> {
    let mut out = Vec::new();
    for &model in &ablation.grid.models {
        for metric in &HEATMAP_METRICS {
            let values = ablation
                .grid
                .rates
                .iter()
                .map(|&r| {
                    ablation
                        .grid
                        .windows
                        .iter()
                        .map(|&w| ablation.cell(r, w, model).and_then(metric.value))
                        .collect()
                })
                .collect();
            out.push((
                format!("ablation_{model}_{}", metric.name),
                Heatmap {
                    title: format!(
                        "{} {model}: {} (rows Hz, columns W)",
                        ablation.grid.sequence, metric.title
                    ),
                    rows: ablation.grid.rates.iter().map(|r| format!("{r} Hz")).collect(),
                    columns: ablation.grid.windows.iter().map(|w| format!("W={w}")).collect(),
                    values,
                },
            ));
        }
    }
    out
}

/// The result file of a finished ablation in its results folder.
fn result_path(dir: &Path) -> PathBuf {
    dir.join("ablation.json")
}

fn grid_path(dir: &Path) -> PathBuf {
    dir.join("grid.json")
}

fn cell_path(dir: &Path, key: &CellKey) -> PathBuf {
    dir.join("cells").join(key.file_name())
}

pub fn default_out_dir(input: &Path) -> PathBuf {
    let stem =
        input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "recording".into());
    input.with_file_name(format!("{stem}.ablation"))
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let json = serde_json::to_vec_pretty(value)?;
    atomic::write_file(path, |w| Ok(w.write_all(&json)?))
}

/// The grid stored in `path` (format first, then the body).
fn read_grid(path: &Path) -> Result<Grid> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    GRID_DOCUMENT.parse(&text, &path.display().to_string())
}

/// The stored result of `key` in `dir`, if there is one run under the
/// protocol `settings` give the cell.
fn stored_cell(dir: &Path, key: &CellKey, settings: &AblationSettings) -> Result<Option<AblationCell>> {
    let path = cell_path(dir, key);
    if !path.exists() {
        return Ok(None);
    }
    let Some(stored) = StoredCell::read(&path)? else {
        return Ok(None);
    };
    ensure!(stored.cell.key == *key, "{} holds cell {} instead of {key}", path.display(), stored.cell.key);
    Ok((stored.protocol == settings.cell_protocol(key)).then_some(stored.cell))
}

impl AblateOptions {
    /// Refuses, before any file is read or folder made, a grid that cannot
    /// run: no rate or window, a rate kanodo cannot decimate to, a window
    /// too short, no model, settings an ablation cell cannot train with;
    /// and a results folder that cannot be made. Returns the folder.
    fn checked_out_dir(&self) -> Result<PathBuf> {
        ensure!(
            !self.rates.is_empty() && !self.windows.is_empty(),
            "the grid needs at least one rate and one window"
        );
        for &rate in &self.rates {
            crate::protocol::parse_rate(&rate.to_string()).map_err(|e| anyhow::anyhow!("--rates: {e}"))?;
        }
        if let Some(&short) = self.windows.iter().find(|&&w| w < 2) {
            bail!("--windows must be at least 2, got {short}");
        }
        ensure!(!self.protocol.models.is_empty(), "no model selected");
        AblationSettings::of(&self.protocol)?;
        let dir = self.out_dir.clone().unwrap_or_else(|| default_out_dir(&self.input));
        atomic::check_output(&dir, atomic::OutputKind::Folder, &[&self.input])?;
        Ok(dir)
    }
}

/// The grid of `opts` (checked) on the recording `logged`.
fn grid_of(opts: &AblateOptions, logged: &log::LoggedRecording) -> Result<Grid> {
    let sequence = logged.sequence.clone().unwrap_or_else(|| {
        opts.input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    });
    Ok(Grid {
        format: ABLATION_FORMAT,
        sequence,
        settings: AblationSettings::of(&opts.protocol)?,
        rates: opts.rates.clone(),
        windows: opts.windows.clone(),
        models: opts.protocol.models.clone(),
    })
}

/// Runs the cells of `keys` that `dir` holds no result of yet, each stored
/// in `dir/cells/` as soon as it finishes; returns all of them in `keys` order.
fn run_cells(
    logged: &log::LoggedRecording,
    opts: &AblateOptions,
    grid: &Grid,
    dir: &Path,
    keys: &[CellKey],
) -> Result<Vec<AblationCell>> {
    let settings = &grid.settings;
    let cells_dir = dir.join("cells");
    std::fs::create_dir_all(&cells_dir).with_context(|| format!("creating {}", cells_dir.display()))?;
    let stored: Vec<Option<AblationCell>> =
        keys.iter().map(|k| stored_cell(dir, k, settings)).collect::<Result<_>>()?;
    let bar = crate::progress::bar(keys.len() as u64, "cells", opts.quiet);
    bar.set_position(stored.iter().flatten().count() as u64);
    let cells = keys
        .par_iter()
        .zip(stored)
        .map(|(key, stored)| -> Result<AblationCell> {
            if let Some(cell) = stored {
                return Ok(cell);
            }
            crate::interrupt::check()?;
            let protocol = settings.cell_protocol(key);
            let cell = run_cell(logged, &opts.input, &protocol, key)?;
            let record = StoredCell { format: CELL_FORMAT, protocol, cell };
            write_json(&cell_path(dir, key), &record)?;
            bar.inc(1);
            Ok(record.cell)
        })
        .collect::<Result<Vec<_>>>()?;
    bar.finish_and_clear();
    Ok(cells)
}

/// Runs (or resumes) the whole grid, then writes the result JSON and heat
/// maps into the results folder and the ablation into the MCAP.
/// Refuses the settings `ablate` does not use that were given on its
/// command line: the grid's own rates and windows, what its cells never
/// train with, and with `merging`, every setting (the shards' are the grid's).
pub fn refuse_unused_settings(requested: &Requested, merging: bool) -> Result<()> {
    if merging {
        let why = "is not used with --merge: the grid's settings are the shards'";
        return requested.refuse("ablate", &Setting::ALL, why);
    }
    requested.refuse("ablate", &[Setting::Rate], "is not used: the grid's rates are --rates")?;
    requested.refuse(
        "ablate",
        &[Setting::VarianceHead, Setting::Sparsity, Setting::Augment],
        "is not used: ablation cells train without it (use train or evaluate)",
    )?;
    requested.refuse("ablate", &[Setting::Window], "is not used: the grid's windows are --windows")
}

pub fn ablate(opts: &AblateOptions) -> Result<Ablation> {
    let dir = opts.checked_out_dir()?;
    // Held from reading the recording until the result is renamed into it.
    let _writing = crate::atomic::lock_destination(&opts.input)?;
    let logged = log::read_recording(&opts.input)?;
    let grid = grid_of(opts, &logged)?;
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    // This run's grid replaces an earlier one; cells of other grids stay in
    // cells/ for a later run that includes them.
    write_json(&grid_path(&dir), &grid)?;
    let cells = run_cells(&logged, opts, &grid, &dir, &grid.keys())?;
    let ablation = Ablation { grid, cells };
    publish(&ablation, &dir, &opts.input, &logged)?;
    Ok(ablation)
}

/// Runs (or resumes) shard `shard` of the grid into the results folder and
/// returns the shard's cells; the MCAP is left alone (shards may run at the
/// same time), `merge` writes it once all shards are done.
pub fn ablate_shard(opts: &AblateOptions, shard: Shard) -> Result<Ablation> {
    let dir = opts.checked_out_dir()?;
    let logged = log::read_recording(&opts.input)?;
    let grid = grid_of(opts, &logged)?;
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let grid_file = grid_path(&dir);
    if grid_file.exists() {
        let existing = read_grid(&grid_file)?;
        ensure!(
            existing == grid,
            "{} holds another grid or settings than this shard's: give the shards of one grid a results folder of their own",
            grid_file.display()
        );
    } else {
        // Every shard of a grid writes the same content, so a race is harmless.
        write_json(&grid_file, &grid)?;
    }
    let keys = grid.keys();
    let cells = run_cells(&logged, opts, &grid, &dir, &keys[shard.share(keys.len())])?;
    Ok(Ablation { grid, cells })
}

/// Assembles the ablation in `dir` from its grid and stored cells and writes
/// what a single `ablate` run writes: the result JSON and heat maps in `dir`
/// and the ablation in the MCAP `recording`.
pub fn merge(dir: &Path, recording: &Path) -> Result<Ablation> {
    let grid_file = grid_path(dir);
    ensure!(
        grid_file.exists(),
        "{} does not exist: run the shards into this folder first",
        grid_file.display()
    );
    let grid = read_grid(&grid_file)?;
    let keys = grid.keys();
    let mut cells = Vec::with_capacity(keys.len());
    let mut missing = Vec::new();
    for key in &keys {
        match stored_cell(dir, key, &grid.settings)? {
            Some(cell) => cells.push(cell),
            None => missing.push(key.to_string()),
        }
    }
    if !missing.is_empty() {
        bail!(
            "{} lacks {} of {} cells ({}): run the remaining shards first",
            dir.display(),
            missing.len(),
            keys.len(),
            missing.join("; ")
        );
    }
    // Held from reading the recording until the merged result is renamed into it.
    let _writing = crate::atomic::lock_destination(recording)?;
    let logged = log::read_recording(recording)?;
    let ablation = Ablation { grid, cells };
    publish(&ablation, dir, recording, &logged)?;
    Ok(ablation)
}

/// The outputs of a complete ablation, the same for a single run and a merge.
fn publish(ablation: &Ablation, dir: &Path, recording: &Path, logged: &log::LoggedRecording) -> Result<()> {
    write_json(&result_path(dir), ablation)?;
    for (name, heatmap) in heatmaps(ablation) {
        plots::heatmap(&heatmap, &dir.join(name))?;
    }
    // The ablation lives in metadata and an attachment; no topic changes.
    store_document(recording, ABLATION_NAME, logged.imu.first().map_or(0, |s| s.t_ns), ablation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{Metrics, ModeMetrics};
    use crate::results::{BaselineSummary, ModelKind};

    #[test]
    fn ablate_refuses_the_settings_it_does_not_use_and_merge_refuses_all() {
        let given = |settings: &[Setting]| Requested {
            protocol: Protocol::default(),
            given: settings.iter().copied().collect(),
        };
        assert!(refuse_unused_settings(&given(&[Setting::Seeds, Setting::MaxEpochs]), false).is_ok());
        for (setting, flag) in [
            (Setting::Rate, "--rate"),
            (Setting::Window, "--window"),
            (Setting::VarianceHead, "--variance-head"),
        ] {
            let err = refuse_unused_settings(&given(&[setting]), false).unwrap_err().to_string();
            assert!(err.starts_with(&format!("ablate: {flag} is not used")), "{err}");
        }
        let err = refuse_unused_settings(&given(&[Setting::Seeds]), true).unwrap_err().to_string();
        assert!(err.contains("--seeds is not used with --merge"), "{err}");
        assert!(refuse_unused_settings(&given(&[]), true).is_ok());
    }

    fn cell(rate: u32, window: usize, model: ModelKind, drmse: f64, zero: f64) -> AblationCell {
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
        let mode = |d| ModeMetrics {
            chained: m(d),
            overlapping: m(d),
            velocity_rmse_mps: None,
            velocity_within_1sigma: None,
        };
        AblationCell {
            key: CellKey { rate_hz: rate, window, model },
            test_windows: 10,
            epochs: 1,
            seconds: 0.0,
            metrics: mode(drmse),
            baselines: vec![BaselineSummary { name: Baseline::Zero, metrics: mode(zero), note: None }],
        }
    }

    fn grid(rates: Vec<u32>, windows: Vec<usize>, models: Vec<ModelKind>) -> Grid {
        Grid {
            format: ABLATION_FORMAT,
            sequence: "s".into(),
            settings: AblationSettings::of(&Protocol { seeds: vec![1], ..Protocol::default() }).unwrap(),
            rates,
            windows,
            models,
        }
    }

    #[test]
    fn heatmaps_put_rates_in_rows_windows_in_columns_and_leave_missing_cells_empty() {
        let ablation = Ablation {
            grid: grid(vec![25, 50], vec![5, 10], vec![ModelKind::Kan]),
            cells: vec![cell(25, 10, ModelKind::Kan, 0.5, 1.0), cell(50, 5, ModelKind::Kan, 3.0, 2.0)],
        };
        let maps = heatmaps(&ablation);
        assert_eq!(maps.len(), HEATMAP_METRICS.len());
        let (name, vs_zero) = &maps[2];
        assert_eq!(name, "ablation_kan_drmse_vs_zero");
        assert_eq!(vs_zero.values, vec![vec![None, Some(0.5)], vec![Some(1.5), None]]);
        assert!(ablation.table().contains("1 of 2 cells beat zero motion"));
    }

    #[test]
    fn shards_cover_every_cell_once_in_near_equal_blocks() {
        for cells in [0, 1, 4, 7, 32] {
            for count in 1..=9 {
                let shares: Vec<Range<usize>> =
                    (1..=count).map(|index| Shard { index, count }.share(cells)).collect();
                assert_eq!(shares[0].start, 0);
                assert_eq!(shares[count - 1].end, cells);
                assert!(shares.windows(2).all(|w| w[0].end == w[1].start), "{cells} cells, {count} shards");
                let (min, max) = (cells / count, cells.div_ceil(count));
                assert!(shares.iter().all(|s| (min..=max).contains(&s.len())), "{cells}/{count}: {shares:?}");
            }
        }
        let keys = grid(vec![50], vec![5, 10], vec![ModelKind::Mlp, ModelKind::Kan]).keys();
        let first = &keys[Shard { index: 1, count: 2 }.share(keys.len())];
        assert_eq!(first.iter().map(|k| k.model).collect::<Vec<_>>(), [ModelKind::Mlp, ModelKind::Kan]);
    }

    #[test]
    fn shard_arguments_are_one_based_k_of_n() {
        assert_eq!("2/4".parse::<Shard>(), Ok(Shard { index: 2, count: 4 }));
        for bad in ["0/4", "5/4", "1", "a/2", "1/0", ""] {
            assert!(bad.parse::<Shard>().is_err(), "{bad:?} accepted");
        }
    }

    /// A cell file is this run's only when it was run under the same whole
    /// protocol: one stored under other seeds or another target is run again.
    #[test]
    fn a_cell_stored_under_other_settings_is_not_taken_as_this_runs() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("cells")).unwrap();
        let settings_of = |protocol: Protocol| AblationSettings::of(&protocol).unwrap();
        let this_run = settings_of(Protocol { seeds: vec![1, 2], ..Protocol::default() });
        let key = CellKey { rate_hz: 50, window: 5, model: ModelKind::Kan };
        let store = |protocol: Protocol| {
            let record =
                StoredCell { format: CELL_FORMAT, protocol, cell: cell(50, 5, ModelKind::Kan, 0.5, 1.0) };
            write_json(&cell_path(dir.path(), &key), &record).unwrap();
        };

        store(this_run.cell_protocol(&key));
        assert!(stored_cell(dir.path(), &key, &this_run).unwrap().is_some(), "the same protocol is reused");

        let other_seeds = settings_of(Protocol { seeds: vec![1], ..Protocol::default() });
        store(other_seeds.cell_protocol(&key));
        assert_eq!(stored_cell(dir.path(), &key, &this_run).unwrap(), None, "other seeds");

        let mut velocity = Protocol { seeds: vec![1, 2], ..Protocol::default() };
        velocity.dataset.target = crate::dataset::Target::BodyVelocity;
        store(settings_of(velocity).cell_protocol(&key));
        assert_eq!(stored_cell(dir.path(), &key, &this_run).unwrap(), None, "another target");

        // A cell of the same settings but another grid position is not this one either.
        let elsewhere = CellKey { window: 10, ..key.clone() };
        store(this_run.cell_protocol(&elsewhere));
        assert_eq!(stored_cell(dir.path(), &key, &this_run).unwrap(), None, "another window");

        // A cell file of format 1 (keyed by the settings alone) is run again.
        let old = serde_json::json!({"format": 1, "settings": this_run, "cell": cell(50, 5, ModelKind::Kan, 0.5, 1.0)});
        write_json(&cell_path(dir.path(), &key), &old).unwrap();
        assert_eq!(stored_cell(dir.path(), &key, &this_run).unwrap(), None, "format 1");
    }

    #[test]
    fn cells_keep_the_flat_json_layout_of_format_1() {
        let json = serde_json::to_value(cell(25, 10, ModelKind::Kan, 0.5, 1.0)).unwrap();
        assert_eq!((json["rate_hz"].as_u64(), json["window"].as_u64()), (Some(25), Some(10)));
        assert_eq!(json["model"], "kan");
        let ablation = Ablation { grid: grid(vec![25], vec![10], vec![ModelKind::Kan]), cells: vec![] };
        let json = serde_json::to_value(&ablation).unwrap();
        assert_eq!(json["format"], ABLATION_FORMAT);
        assert_eq!(json["rates"][0], 25);
    }
}
