//! The models kanodo trains, by kind: the one place their names are spelled.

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
}
