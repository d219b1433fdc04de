//! The ablation document: the grid of (sampling rate, window, model) cells,
//! the settings every cell ran with, each cell's metrics beside its
//! baselines, and its table. `kanodo ablate` stores it in the MCAP (as a
//! document), in its results folder (`ablation.json`, `grid.json`, one file
//! per cell) and prints it; `report` reads it back. Every form carries
//! [`ABLATION_FORMAT`], read before the rest of the document.

use super::columns::Column;
use super::document::{format_of, read_versioned, Versioned};
use super::layout::ABLATION_NAME;
use super::names::ModelKind;
use super::summary::BaselineSummary;
use crate::dataset::{Alignment, DatasetOptions, FeatureSet, Target};
use crate::eval::{Baseline, Integration, ModeMetrics};
use crate::protocol::{Protocol, TrainOverrides};
use crate::train::Design;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// Bumped when the ablation JSON changes incompatibly.
pub const ABLATION_FORMAT: u32 = 1;

/// Bumped when a cell file changes: format 2 keys a cell by its whole
/// [`Protocol`]. A cell file of another format is run again and replaced.
pub const CELL_FORMAT: u32 = 2;

/// Everything besides the grid that decides a cell's numbers: a stored cell
/// is reused only when these are equal. The fields added after format 1's
/// first layout are left out at their defaults, so earlier documents read
/// (and match) as before.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AblationSettings {
    pub alignment: Alignment,
    #[serde(default)]
    pub features: FeatureSet,
    #[serde(default, skip_serializing_if = "Target::is_world_dp")]
    pub target: Target,
    /// The `body-history` horizon in ms.
    #[serde(
        default = "crate::dataset::default_history_ms",
        skip_serializing_if = "crate::dataset::is_default_history_ms"
    )]
    pub history_ms: u32,
    pub batch_size: Option<usize>,
    pub max_epochs: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patience: Option<usize>,
    #[serde(default, skip_serializing_if = "Design::is_direct")]
    pub design: Design,
    /// The first (or only) seed.
    pub seed: u64,
    /// Every seed when there are several: a cell's metrics are their mean.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub seeds: Vec<u64>,
}

impl AblationSettings {
    /// The settings of `protocol` (whose rate and window the grid replaces).
    pub fn of(protocol: &Protocol) -> Result<AblationSettings> {
        let (d, t) = (&protocol.dataset, &protocol.training);
        let (&seed, _) = protocol.seeds.split_first().context("no seed given")?;
        Ok(AblationSettings {
            alignment: d.alignment,
            features: d.features,
            target: d.target,
            history_ms: d.history_ms,
            batch_size: t.batch_size,
            max_epochs: t.max_epochs,
            patience: t.patience,
            design: t.design,
            seed,
            seeds: if protocol.seeds.len() > 1 { protocol.seeds.clone() } else { Vec::new() },
        })
    }

    /// Everything one cell runs with: these settings at the cell's rate,
    /// window and model. A stored cell is this run's only when its protocol
    /// is equal.
    pub fn cell_protocol(&self, key: &CellKey) -> Protocol {
        Protocol {
            dataset: self.dataset(key.rate_hz, key.window),
            training: self.overrides(),
            seeds: self.all_seeds(),
            models: vec![key.model],
        }
    }

    /// How every cell trains (without a variance head or a sparsity
    /// penalty: ablate refuses those flags).
    fn overrides(&self) -> TrainOverrides {
        TrainOverrides {
            batch_size: self.batch_size,
            max_epochs: self.max_epochs,
            patience: self.patience,
            design: self.design,
            ..TrainOverrides::default()
        }
    }

    /// Every seed a cell trains with.
    pub fn all_seeds(&self) -> Vec<u64> {
        if self.seeds.is_empty() {
            vec![self.seed]
        } else {
            self.seeds.clone()
        }
    }

    /// The windows of a cell at `rate_hz` and `window`.
    fn dataset(&self, rate_hz: u32, window: usize) -> DatasetOptions {
        DatasetOptions {
            alignment: self.alignment,
            window,
            stride: 1,
            rate_hz,
            features: self.features,
            target: self.target,
            history_ms: self.history_ms,
        }
    }
}

/// What names one cell of the grid. Every grid dimension is a field here
/// (and in the cell's file name), so a new dimension such as a seed sweep is
/// one more field.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CellKey {
    pub rate_hz: u32,
    pub window: usize,
    pub model: ModelKind,
}

impl CellKey {
    /// The cell's file in `<results>/cells/`.
    pub fn file_name(&self) -> String {
        format!("{}hz_w{}_{}.json", self.rate_hz, self.window, self.model)
    }
}

impl std::fmt::Display for CellKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} Hz, W={}, {}", self.rate_hz, self.window, self.model)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AblationCell {
    #[serde(flatten)]
    pub key: CellKey,
    pub test_windows: usize,
    pub epochs: usize,
    pub seconds: f64,
    pub metrics: ModeMetrics,
    /// The baselines on this cell's test windows.
    pub baselines: Vec<BaselineSummary>,
}

impl AblationCell {
    /// This cell's metrics of `baseline`, if it was assessed.
    pub fn baseline(&self, baseline: Baseline) -> Option<&ModeMetrics> {
        self.baselines.iter().find(|b| b.name == baseline).map(|b| &b.metrics)
    }
}

/// The grid and what it was run with: everything of an ablation but its
/// cells. Stored as `<results>/grid.json`, from which `--merge` knows what
/// the shards were asked to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    pub format: u32,
    pub sequence: String,
    pub settings: AblationSettings,
    pub rates: Vec<u32>,
    pub windows: Vec<usize>,
    pub models: Vec<ModelKind>,
}

impl Grid {
    /// Every cell, sorted by rate, window, then model order: the order of
    /// the table and of the shards' shares.
    pub fn keys(&self) -> Vec<CellKey> {
        let mut keys = Vec::new();
        for &rate_hz in &self.rates {
            for &window in &self.windows {
                for &model in &self.models {
                    keys.push(CellKey { rate_hz, window, model });
                }
            }
        }
        keys
    }
}

/// The ablation as stored (result file, MCAP attachment, `--json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ablation {
    #[serde(flatten)]
    pub grid: Grid,
    /// Sorted as [`Grid::keys`].
    pub cells: Vec<AblationCell>,
}

impl Ablation {
    /// The cell of `rate`, `window` and `model`, if the ablation has it.
    pub fn cell(&self, rate: u32, window: usize, model: ModelKind) -> Option<&AblationCell> {
        self.cells.iter().find(|c| c.key.rate_hz == rate && c.key.window == window && c.key.model == model)
    }

    /// One line per cell with the baselines of its windows.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let s = &self.grid.settings;
        // Writing into a String cannot fail.
        let seeds = s.all_seeds().iter().map(u64::to_string).collect::<Vec<_>>().join(",");
        let _ = write!(
            out,
            "{} ablation  alignment {}  features {}",
            self.grid.sequence, s.alignment, s.features
        );
        if s.features.has_history() {
            let _ = write!(out, " (history {} ms)", s.history_ms);
        }
        let _ = writeln!(
            out,
            "  target {}  design {}  seed{} {seeds}  max epochs {}",
            s.target,
            s.design,
            if s.seeds.is_empty() { "" } else { "s" },
            s.max_epochs.map_or("default".to_string(), |e| e.to_string())
        );
        let _ = writeln!(
            out,
            "{:>5} {:>4} {:<5} {:>6} {:>6} {:>9} {:>14} {:>14} {:>17} {:>22} {:>21} {:>26}",
            "Hz",
            "W",
            "model",
            Column::TestWindows.header(),
            Column::Epochs.header(),
            Column::Drmse.header(),
            Column::Drmse.of_row(Baseline::Zero.name()),
            Column::Drmse.of_row(Baseline::Mean.name()),
            Column::Final.of_mode(Integration::Chained),
            Column::Final.of_row_in_mode(Baseline::Zero.name(), Integration::Chained),
            Column::Final.of_mode(Integration::Overlapping),
            Column::Final.of_row_in_mode(Baseline::Zero.name(), Integration::Overlapping)
        );
        for c in &self.cells {
            let zero = c.baseline(Baseline::Zero);
            let mean = c.baseline(Baseline::Mean);
            let pick = |m: Option<&ModeMetrics>, f: fn(&ModeMetrics) -> f64| m.map_or(f64::NAN, f);
            let _ = writeln!(
                out,
                "{:>5} {:>4} {:<5} {:>6} {:>6} {:>9.4} {:>14.4} {:>14.4} {:>17.3} {:>22.3} {:>21.3} {:>26.3}",
                c.key.rate_hz,
                c.key.window,
                c.key.model,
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
            .filter(|c| {
                c.baseline(Baseline::Zero).is_some_and(|z| c.metrics.chained.drmse_m < z.chained.drmse_m)
            })
            .count();
        let _ = writeln!(out, "\n{beats} of {} cells beat zero motion on dRMSE.", self.cells.len());
        out
    }
}

/// One finished cell as stored in `<results>/cells/`, with the whole
/// protocol it was run under (its rate, window and model among it), so a
/// cell is only reused for the same protocol.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredCell {
    pub format: u32,
    pub protocol: Protocol,
    pub cell: AblationCell,
}

/// The ablation as a document in the MCAP and `ablation.json`.
const ABLATION_DOCUMENT: Versioned =
    Versioned { name: ABLATION_NAME, what: "ablation", format: ABLATION_FORMAT, written_by: "ablate" };

/// A results folder's `grid.json`.
pub const GRID_DOCUMENT: Versioned =
    Versioned { name: ABLATION_NAME, what: "ablation grid", format: ABLATION_FORMAT, written_by: "ablate" };

/// The ablation stored in a file by an earlier `kanodo ablate`, if any.
pub fn stored_ablation(path: &Path) -> Result<Option<Ablation>> {
    read_versioned(path, &ABLATION_DOCUMENT)
}

impl StoredCell {
    /// The cell file at `path`; `None` when it is of another format (the
    /// cell is run again and the file replaced), read before its body.
    pub fn read(path: &Path) -> Result<Option<StoredCell>> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{} is not JSON (delete it to run the cell again)", path.display()))?;
        if format_of(&value) != Some(CELL_FORMAT.into()) {
            return Ok(None);
        }
        let cell = serde_json::from_value(value).with_context(|| {
            format!("{} is not an ablation cell (delete it to run the cell again)", path.display())
        })?;
        Ok(Some(cell))
    }
}
