//! What `kanodo crosseval` reports: the training recording's own test split,
//! then each recording the models were applied to zero-shot.

use super::columns::Column;
use super::summary::Summary;
use crate::eval::Integration;
use std::fmt::Write as _;

/// The training recording's own test split, then each zero-shot recording.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CrossEval {
    pub train: Summary,
    pub tests: Vec<Summary>,
}

impl CrossEval {
    /// Every metric of every model and baseline, per sequence.
    pub fn table(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = writeln!(
            out,
            "trained on {} (alignment {}, W={} at {} Hz); the first block is its own test split, the rest zero-shot",
            self.train.sequence, self.train.windowing.alignment, self.train.windowing.window, self.train.windowing.rate_hz
        );
        let _ = writeln!(
            out,
            "{:<16} {:<16} {:>6} {:>15} {:>8} {:>15} {:>15} {:>17} {:>19} {:>19} {:>21}",
            Column::Sequence.header(),
            Column::Row.header(),
            Column::TestWindows.header(),
            Column::Drmse.header(),
            Column::Dmae.header(),
            Column::P50.of_mode(Integration::Chained),
            Column::P90.of_mode(Integration::Chained),
            Column::Final.of_mode(Integration::Chained),
            Column::P50.of_mode(Integration::Overlapping),
            Column::P90.of_mode(Integration::Overlapping),
            Column::Final.of_mode(Integration::Overlapping)
        );
        for summary in std::iter::once(&self.train).chain(&self.tests) {
            // A model's dRMSE is mean ± std over its seeds when several ran.
            let rows = summary
                .models
                .iter()
                .map(|m| {
                    let spread = m.spread(|m| Some(m.chained.drmse_m));
                    let drmse = spread.map_or(String::new(), |s| s.cell(4));
                    (m.name.name(), &m.metrics, drmse)
                })
                .chain(
                    summary
                        .baselines
                        .iter()
                        .map(|b| (b.name.name(), &b.metrics, format!("{:.4}", b.metrics.chained.drmse_m))),
                );
            for (name, m, drmse) in rows {
                let (c, o) = (&m.chained, &m.overlapping);
                let _ = writeln!(
                    out,
                    "{:<16} {:<16} {:>6} {:>15} {:>8.4} {:>15.3} {:>15.3} {:>17.3} {:>19.3} {:>19.3} {:>21.3}",
                    summary.sequence,
                    name,
                    summary.splits.test_windows,
                    drmse,
                    c.dmae_m,
                    c.p50_m,
                    c.p90_m,
                    c.final_m,
                    o.p50_m,
                    o.p90_m,
                    o.final_m
                );
            }
        }
        out
    }
}
