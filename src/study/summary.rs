//! An evaluation's summary assembled: the windows it was built from, the
//! baselines' rows, and the rows of an earlier evaluation of the same
//! windows carried over, so evaluating one model keeps the others'.

use super::baselines::baseline_rows;
use super::prepare::Prepared;
use crate::eval::{Assessment, Baseline};
use crate::results::layout::Replaced;
use crate::results::{ModelKind, Splits, Summary, SUMMARY_FORMAT};

/// The summary of `prepared`'s windows with its `baselines`' rows and no
/// model row yet.
pub(crate) fn summary_of(prepared: &Prepared, baselines: &[(Baseline, Assessment)]) -> Summary {
    let options = &prepared.data.options;
    Summary {
        format: SUMMARY_FORMAT,
        sequence: prepared.sequence.clone(),
        protocol: options.alignment,
        window: options.window,
        rate_hz: options.rate_hz,
        features: options.features,
        target: options.target,
        history_ms: options.features.has_history().then_some(options.history_ms),
        ground_truth_attitude: options.features.needs_attitude() || !options.target.is_world_dp(),
        splits: Splits {
            train_windows: prepared.data.train.len(),
            val_windows: prepared.data.val.len(),
            test_windows: prepared.data.test.len(),
        },
        models: Vec::new(),
        baselines: baseline_rows(prepared, baselines),
        fused: Vec::new(),
    }
}

/// Carries the rows of `earlier`, the file's summary before this
/// evaluation of `models`, into `summary`, and says which of the file's
/// results this evaluation replaces. Earlier models stay when they were
/// evaluated on the same windows; otherwise their annotations go too. So do
/// earlier filters of the models not evaluated now (the IMU-only one is a
/// baseline, replaced).
pub(crate) fn carry_over<'a>(
    summary: &mut Summary,
    earlier: Option<Summary>,
    models: &'a [ModelKind],
) -> Replaced<'a> {
    match earlier {
        Some(old) if old.same_protocol(summary) => {
            summary.models = old.models;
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
