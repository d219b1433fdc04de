//! What `kanodo crosseval` reports: the training recording's own test split,
//! then each recording the models were applied to zero-shot.

use super::summary::Summary;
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
            "trained on {} (protocol {}, W={} at {} Hz); the first block is its own test split, the rest zero-shot",
            self.train.sequence, self.train.protocol, self.train.window, self.train.rate_hz
        );
        let _ = writeln!(
            out,
            "{:<16} {:<16} {:>6} {:>15} {:>8} {:>8} {:>8} {:>9} {:>8} {:>8} {:>9}",
            "sequence",
            "row",
            "test",
            "dRMSE",
            "dMAE",
            "P50 ch",
            "P90 ch",
            "final ch",
            "P50 ov",
            "P90 ov",
            "final ov"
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
                    "{:<16} {:<16} {:>6} {:>15} {:>8.4} {:>8.3} {:>8.3} {:>9.3} {:>8.3} {:>8.3} {:>9.3}",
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
