//! One cell of `ablate`'s grid: its windows prepared, its baselines
//! assessed, and its model trained and assessed once per seed.

use super::baselines::{assess_baselines, baseline_rows};
use super::models::train_on;
use super::prepare::prepare_recording;
use crate::eval::ModeMetrics;
use crate::log;
use crate::protocol::Protocol;
use crate::results::ablation::{AblationCell, CellKey};
use anyhow::{Context, Result};
use std::path::Path;

/// Trains and evaluates the cell `key` under its `protocol`, once per seed
/// (its metrics are their mean).
pub(crate) fn run_cell(
    logged: &log::LoggedRecording,
    input: &Path,
    protocol: &Protocol,
    key: &CellKey,
) -> Result<AblationCell> {
    let prepared =
        prepare_recording(logged, input, &protocol.dataset).with_context(|| format!("cell {key}"))?;
    let baselines = baseline_rows(&prepared, &assess_baselines(&prepared)?);
    let (mut epochs, mut seconds, mut metrics) = (0, 0.0, Vec::new());
    for &seed in &protocol.seeds {
        // The bar over cells is the only one drawn.
        let mut model = train_on(key.model, &prepared, protocol.training, seed, true)
            .with_context(|| format!("training cell {key}, seed {seed}"))?;
        if metrics.is_empty() {
            epochs = model.report.epochs_run;
        }
        seconds += model.report.seconds;
        metrics.push(prepared.assess_model(&mut model)?.metrics);
    }
    Ok(AblationCell {
        key: key.clone(),
        test_windows: prepared.data.test.len(),
        epochs,
        seconds,
        metrics: ModeMetrics::mean(&metrics),
        baselines,
    })
}
