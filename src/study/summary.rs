//! An evaluation's summary assembled: the windows it was built from, the
//! baselines' rows, and the rows of an earlier evaluation of the same
//! windows carried over, so evaluating one model keeps the others'.

use super::baselines::baseline_rows;
use super::prepare::Prepared;
use crate::dataset::{DatasetOptions, SplitPlan};
use crate::eval::{Assessment, Baseline};
use crate::results::layout::Replaced;
use crate::results::{ModelKind, Splits, Summary, WindowSettings, Windowing, SUMMARY_FORMAT};
use anyhow::{bail, Result};
use std::path::Path;

/// The summary of `prepared`'s windows with its `baselines`' rows and no
/// model row yet.
pub(crate) fn summary_of(prepared: &Prepared, baselines: &[(Baseline, Assessment)]) -> Summary {
    let options = &prepared.data.options;
    Summary {
        format: SUMMARY_FORMAT,
        sequence: prepared.sequence.clone(),
        windowing: Windowing::of(options),
        ground_truth_attitude: options.features.needs_attitude() || !options.target.is_world_dp(),
        splits: prepared.splits(),
        models: Vec::new(),
        baselines: baseline_rows(prepared, baselines),
        fused: Vec::new(),
    }
}

/// The window settings a run with `options` and `plan` gives its
/// summary (as [`summary_of`] records them), before the recording is read.
pub(crate) fn window_settings_of(options: &DatasetOptions, plan: SplitPlan) -> WindowSettings {
    WindowSettings { windowing: Windowing::of(options), whole_file: plan == SplitPlan::TestOnly }
}

/// The models whose results in `earlier` an evaluation of `models` would
/// remove: those it does not evaluate again (with their filters).
fn removed_models(earlier: &Summary, models: &[ModelKind]) -> Vec<ModelKind> {
    let mut removed: Vec<ModelKind> = earlier
        .models
        .iter()
        .map(|m| m.name)
        .chain(earlier.fused.iter().filter_map(|f| f.name.model()))
        .filter(|kind| !models.contains(kind))
        .collect();
    removed.sort_by_key(|kind| ModelKind::ALL.iter().position(|k| k == kind));
    removed.dedup();
    removed
}

/// The windows a run built, once the recording is read: its sequence and
/// the count of windows per split.
pub(crate) struct BuiltWindows<'a> {
    pub sequence: &'a str,
    pub splits: Splits,
}

/// Refuses an evaluation of `models` with `settings` on `file` whose
/// `earlier` results were made on other windows and hold models this one
/// does not evaluate: rows of other windows cannot stand in one table, so
/// those results would go, and only `--replace` lets them. Called before
/// any work with the settings alone, and again with the `built` windows
/// once the recording is read, before any training.
pub(crate) fn refuse_silent_removal(
    file: &Path,
    earlier: &Summary,
    settings: &WindowSettings,
    built: Option<&BuiltWindows>,
    models: &[ModelKind],
    replace: bool,
) -> Result<()> {
    let mut differences = settings.differences(&earlier.window_settings());
    if let Some(built) = built {
        if built.sequence != earlier.sequence || built.splits != earlier.splits {
            let counts = |s: &Splits| format!("{}/{}/{}", s.train_windows, s.val_windows, s.test_windows);
            differences.push(format!(
                "{} train/val/test windows {} instead of {} {}",
                built.sequence,
                counts(&built.splits),
                earlier.sequence,
                counts(&earlier.splits)
            ));
        }
    }
    let removed = removed_models(earlier, models);
    if replace || differences.is_empty() || removed.is_empty() {
        return Ok(());
    }
    let names: Vec<&str> = removed.iter().map(|kind| kind.name()).collect();
    bail!(
        "{}: its {} results were made on other windows than this evaluation's ({}), so evaluating would \
         remove them (channels, summary rows, model files); add --replace to let it, or evaluate with the \
         file's settings",
        file.display(),
        names.join(" and "),
        differences.join(", ")
    )
}

/// Carries the rows of `earlier`, the file's summary before this
/// evaluation of `models`, into `summary`, and says which of the file's
/// results this evaluation replaces. Earlier models stay when they were
/// evaluated on the same windows (marked as kept, not trained by this run);
/// otherwise their annotations go too ([`refuse_silent_removal`] has made
/// sure that was asked for). So do earlier filters of the models not
/// evaluated now (the IMU-only one is a baseline, replaced).
pub(crate) fn carry_over<'a>(
    summary: &mut Summary,
    earlier: Option<Summary>,
    models: &'a [ModelKind],
) -> Replaced<'a> {
    match earlier {
        Some(old) if old.same_protocol(summary) => {
            summary.models = old.models;
            for model in &mut summary.models {
                model.kept_from_earlier_run = true;
            }
            summary.fused = old
                .fused
                .into_iter()
                .filter(|f| f.name.model().is_some_and(|kind| !models.contains(&kind)))
                .collect();
            Replaced::Shared(models)
        }
        Some(_) => Replaced::Everything,
        None => Replaced::Shared(models),
    }
}
