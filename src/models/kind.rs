//! The models kanodo trains, by kind: the one place their names are spelled.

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

crate::named::spelled_by_name!(ModelKind, "model");
