//! The typed names of a result: which model, which predictor, which split.
//! Each name is spelled once: splits and predictors here, model kinds in
//! `models` (which builds them), baselines and integration modes in `eval`
//! (which computes them); every file, topic and table reads it from these
//! types.

use crate::eval::Baseline;
pub use crate::fusion::Fused;
pub use crate::models::ModelKind;

/// Anything that predicts a window's dp: a trained model, a baseline, or
/// the EKF fusing the IMU with a model (or with nothing).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Predictor {
    Model(ModelKind),
    Baseline(Baseline),
    Fused(Fused),
}

impl Predictor {
    /// The name in summaries, tables, exported file names and topics.
    pub fn name(self) -> &'static str {
        match self {
            Predictor::Model(kind) => kind.name(),
            Predictor::Baseline(baseline) => baseline.name(),
            Predictor::Fused(fused) => fused.name(),
        }
    }

    /// How tables and figures label it: a model by its name, a baseline as
    /// `baseline <name>`.
    pub fn label(self) -> String {
        match self {
            Predictor::Model(kind) => kind.name().to_string(),
            Predictor::Baseline(baseline) => format!("baseline {}", baseline.name()),
            Predictor::Fused(fused) => format!("filter {}", fused.name()),
        }
    }

    /// The splits whose dp it is run on and written for: a model on every
    /// split (so plots show how it fits what it learned from), a baseline on
    /// the test split only.
    pub fn dp_splits(self) -> &'static [Split] {
        match self {
            Predictor::Model(_) => &Split::ALL,
            Predictor::Baseline(_) | Predictor::Fused(_) => &[Split::Test],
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
