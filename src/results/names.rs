//! The typed names of a result: which model, which predictor, which split.
//! Each name is spelled once, here (baselines and integration modes in
//! `eval`, which computes them), and every file, topic and table reads it
//! from these types.

use crate::eval::Baseline;
use anyhow::{bail, Result};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;
use std::str::FromStr;

/// The models kanodo trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ModelKind {
    Mlp,
    Kan,
}

impl ModelKind {
    /// Every model, in the order `--model all` trains them.
    pub const ALL: [ModelKind; 2] = [ModelKind::Mlp, ModelKind::Kan];

    /// The name on the command line, in summaries, topics and file names.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Mlp => "mlp",
            ModelKind::Kan => "kan",
        }
    }
}

impl ModelKind {
    /// How to name one model on the command line, for errors about commands that take one.
    pub fn pick_one() -> String {
        let flags: Vec<String> = ModelKind::ALL.iter().map(|k| format!("--model {}", k.name())).collect();
        format!("pick it with {}", flags.join(" or "))
    }
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ModelKind {
    type Err = anyhow::Error;

    fn from_str(name: &str) -> Result<Self> {
        match ModelKind::ALL.into_iter().find(|kind| kind.name() == name) {
            Some(kind) => Ok(kind),
            None => {
                bail!("unknown model {name:?} (known: {})", ModelKind::ALL.map(ModelKind::name).join(", "))
            }
        }
    }
}

/// Stored as its name, so JSON reads like the command line.
impl Serialize for ModelKind {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for ModelKind {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> std::result::Result<Self, D::Error> {
        let name = String::deserialize(deserializer)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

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
    fn model_kinds_round_trip_through_their_names_and_json() {
        for kind in ModelKind::ALL {
            assert_eq!(kind.name().parse::<ModelKind>().unwrap(), kind);
            let json = serde_json::to_string(&kind).unwrap();
            assert_eq!(json, format!("\"{}\"", kind.name()));
            assert_eq!(serde_json::from_str::<ModelKind>(&json).unwrap(), kind);
        }
        let err = "transformer".parse::<ModelKind>().unwrap_err().to_string();
        assert!(err.contains("unknown model \"transformer\"") && err.contains("mlp, kan"), "{err}");
        assert!(serde_json::from_str::<ModelKind>("\"gru\"").is_err());
    }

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
