//! The models kanodo trains, by kind: the one place their names are spelled.

/// Declares [`ModelKind`] from one list of (variant, name), so that every
/// name derived from a model's (its row fused with the IMU, say) is built
/// from that one spelling.
macro_rules! model_kinds {
    ($($variant:ident => $name:literal),+ $(,)?) => {
        /// The models kanodo trains.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
        pub enum ModelKind {
            $($variant),+
        }

        impl ModelKind {
            /// Every model, in the order `--model all` trains them.
            pub const ALL: [ModelKind; [$(ModelKind::$variant),+].len()] = [$(ModelKind::$variant),+];

            /// The name on the command line, in summaries, topics and file names.
            pub fn name(self) -> &'static str {
                match self {
                    $(ModelKind::$variant => $name),+
                }
            }

            /// The name of its velocity fused with the IMU by the EKF (`<name>_ekf`).
            pub fn fused_name(self) -> &'static str {
                match self {
                    $(ModelKind::$variant => concat!($name, "_ekf")),+
                }
            }
        }
    };
}

model_kinds! {
    Mlp => "mlp",
    Kan => "kan",
}

impl ModelKind {
    /// How to name one model on the command line, for errors about commands that take one.
    pub fn pick_one() -> String {
        let flags: Vec<String> = ModelKind::ALL.iter().map(|k| format!("--model {}", k.name())).collect();
        format!("pick it with {}", flags.join(" or "))
    }
}

crate::named::spelled_by_name!(ModelKind, "model");
