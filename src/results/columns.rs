//! The column headers of every table kanodo prints (evaluate and summary,
//! crosseval, ablate, the report), each with its metric's unit, defined
//! once so that a metric reads the same wherever it appears.

use crate::eval::Integration;

/// One column of a results table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Column {
    /// The row: a model, baseline or filter.
    Row,
    Sequence,
    Params,
    /// Test windows.
    TestWindows,
    Epochs,
    Drmse,
    Dmae,
    P50,
    P90,
    Final,
    ValMse,
    Ate,
    Rte1s,
    Rte5s,
    Velocity,
    Tilt,
    Yaw,
    YawDrift,
    Nis,
}

impl Column {
    /// The header: the metric's name and its unit.
    pub fn header(self) -> &'static str {
        match self {
            Column::Row => "row",
            Column::Sequence => "sequence",
            Column::Params => "params",
            Column::TestWindows => "test",
            Column::Epochs => "epochs",
            Column::Drmse => "dRMSE m",
            Column::Dmae => "dMAE m",
            Column::P50 => "P50 m",
            Column::P90 => "P90 m",
            Column::Final => "final m",
            Column::ValMse => "val MSE",
            Column::Ate => "ATE m",
            Column::Rte1s => "RTE1s m",
            Column::Rte5s => "RTE5s m",
            Column::Velocity => "vel m/s",
            Column::Tilt => "tilt deg",
            Column::Yaw => "yaw deg",
            Column::YawDrift => "yaw deg/min",
            Column::Nis => "NIS",
        }
    }

    /// A drift column of one integration mode, in a table that shows both:
    /// `P50 m chained`, `final m overlapping`.
    pub fn of_mode(self, mode: Integration) -> String {
        format!("{} {}", self.header(), mode.name())
    }

    /// Another row's value of this column beside a row's own, as ablate
    /// puts a baseline beside each cell: `zero dRMSE m`.
    pub fn of_row(self, row: &str) -> String {
        format!("{row} {}", self.header())
    }

    /// Both: another row's drift column of one mode (`zero final m chained`).
    pub fn of_row_in_mode(self, row: &str, mode: Integration) -> String {
        format!("{row} {}", self.of_mode(mode))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_metric_header_carries_its_unit() {
        let metrics = [
            Column::Drmse,
            Column::Dmae,
            Column::P50,
            Column::P90,
            Column::Final,
            Column::Ate,
            Column::Rte1s,
            Column::Rte5s,
        ];
        for column in metrics {
            assert!(column.header().ends_with(" m"), "{column:?}: {}", column.header());
        }
        assert_eq!(Column::Final.of_mode(Integration::Overlapping), "final m overlapping");
        assert_eq!(Column::Drmse.of_row("zero"), "zero dRMSE m");
        assert_eq!(Column::Final.of_row_in_mode("zero", Integration::Chained), "zero final m chained");
    }
}
