//! The typed names of a result: which model, which predictor, which split.
//! Each name is spelled once: splits and predictors here, model kinds in
//! `models` (which builds them), baselines and integration modes in `eval`
//! (which computes them); every file, topic and table reads it from these
//! types.

use crate::eval::Baseline;
pub use crate::models::ModelKind;
use anyhow::{bail, Result};

/// Anything that predicts a window's dp: a trained model or a baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Predictor {
    Model(ModelKind),
    Baseline(Baseline),
}

impl Predictor {
    /// The name in summaries, tables, exported file names and topics.
    pub fn name(self) -> &'static str {
        match self {
            Predictor::Model(kind) => kind.name(),
            Predictor::Baseline(baseline) => baseline.name(),
        }
    }

    /// The predictor a summary row names: a model row's name is a model kind,
    /// a baseline row's a baseline.
    pub fn of_row(name: &str, model: bool) -> Result<Predictor> {
        if model {
            return Ok(Predictor::Model(name.parse()?));
        }
        match Baseline::ALL.into_iter().find(|b| b.name() == name) {
            Some(baseline) => Ok(Predictor::Baseline(baseline)),
            None => {
                bail!("unknown baseline {name:?} (known: {})", Baseline::ALL.map(|b| b.name()).join(", "))
            }
        }
    }

    /// Whether it is a trained model (models are also run on the training
    /// and validation windows, and have a model file).
    pub fn is_model(self) -> bool {
        matches!(self, Predictor::Model(_))
    }
}

/// The window splits of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];
    /// The splits a model learns from, whose dp evaluate also writes.
    pub const FITTED: [Split; 2] = [Split::Train, Split::Val];

    /// The name of its exported table and of its topic suffix.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_rows_name_their_predictors() {
        assert_eq!(Predictor::of_row("kan", true).unwrap(), Predictor::Model(ModelKind::Kan));
        for baseline in Baseline::ALL {
            let predictor = Predictor::of_row(baseline.name(), false).unwrap();
            assert_eq!(predictor, Predictor::Baseline(baseline));
            assert_eq!(predictor.name(), baseline.name());
            assert!(!predictor.is_model());
        }
        assert!(Predictor::of_row("kan", false).is_err(), "kan is no baseline");
        assert!(Predictor::of_row("zero", true).is_err(), "zero is no model");
    }
}
