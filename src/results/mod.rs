//! The results of an evaluation and where they live in an MCAP. This module
//! owns the names (model kinds, predictors, splits, input labels), the
//! layout (one function from a predictor and a quantity to a topic, plus the
//! metadata and attachment names), the summary and spline panel types, and
//! the JSON-document form. Evaluate (and crosseval, which runs evaluate)
//! writes through its [`ResultsWriter`], ablate stores its grid as one of its
//! documents; `summary`, `report` and `export` read through its reader
//! functions, so no other module spells a topic or a predictor name. The
//! reports of `train`, `prune` (`training`) and `crosseval` (`crosseval`)
//! live here too, each with its table.

pub mod ablation;
mod columns;
pub mod crosseval;
mod document;
mod edges;
mod inputs;
pub mod layout;
mod names;
pub mod odometry;
mod reader;
mod splines;
mod summary;
pub mod training;
mod writer;

pub use columns::Column;
pub use document::{read_versioned, store_document, Versioned};
pub use inputs::{input_labels, InputGroup, InputLabel, CHANNEL_NAMES};
pub use names::{Fused, ModelKind, Predictor, Split};
pub use reader::{evaluated_summary, stored_splines, stored_summary};
pub use splines::{SplineInput, SplinePanel};
pub use summary::{
    study_comparison, BaselineSummary, FilterSummary, FusedSeedRun, FusedSummary, MetricPick, ModelSummary,
    ParamCounts, SeedRun, Splits, Spread, Summary, TrainingSummary, WindowSettings, Windowing,
    SUMMARY_FORMAT,
};
pub use writer::{FilterChannels, ResultsWriter, Timeline};
