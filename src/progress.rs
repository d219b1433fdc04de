//! Progress bars that appear only for a person watching: hidden when stderr is
//! not a terminal (CI, pipes, tests) or when the user asked for `--quiet`.

use crate::train::EpochProgress;
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;

/// Whether progress output should be drawn at all.
pub fn visible(quiet: bool) -> bool {
    !quiet && std::io::stderr().is_terminal()
}

/// A bar over `len` items of `unit` (frames, epochs, cells) with rate and ETA.
pub fn bar(len: u64, unit: &str, quiet: bool) -> ProgressBar {
    if !visible(quiet) {
        return ProgressBar::hidden();
    }
    let style = ProgressStyle::with_template(&template(unit))
        // The template is a literal checked by the test below; it cannot fail at run time.
        .expect("valid progress template")
        .progress_chars("=> ");
    ProgressBar::new(len).with_style(style)
}

fn template(unit: &str) -> String {
    format!("{{spinner}} {{msg}} [{{bar:30}}] {{pos}}/{{len}} {unit} {{per_sec}} ETA {{eta}}")
}

const EPOCH_TEMPLATE: &str = "{prefix} epoch {pos}/{len} {msg} [{elapsed_precise}]";

/// One model's training line (epoch, losses, best epoch, learning rate),
/// fed by `train::train`'s callback and cleared when dropped.
pub struct EpochBar {
    bar: ProgressBar,
}

impl EpochBar {
    pub fn new(model: &str, quiet: bool) -> EpochBar {
        if !visible(quiet) {
            return EpochBar { bar: ProgressBar::hidden() };
        }
        // The template is a constant checked by the test below; it cannot fail at run time.
        let style = ProgressStyle::with_template(EPOCH_TEMPLATE).expect("valid epoch template");
        // The length is the epoch cap, which the first epoch's progress brings.
        let bar = ProgressBar::new(0).with_style(style).with_prefix(model.to_string());
        EpochBar { bar }
    }

    /// Shows where training stands after `p.epoch`.
    pub fn show(&self, p: &EpochProgress) {
        self.bar.set_length(p.max_epochs as u64);
        self.bar.set_position(p.epoch as u64);
        let validation = match p.val_mse {
            Some(val) => format!("val {val:.4} (best {:.4} @ {})", p.best_val_mse, p.best_epoch),
            None => "refit, no validation".to_string(),
        };
        self.bar.set_message(format!("train {:.4} {validation} lr {:.1e}", p.train_mse, p.learning_rate));
    }
}

impl Drop for EpochBar {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quiet_bars_are_hidden_and_templates_parse() {
        assert!(bar(10, "frames", true).is_hidden());
        // Tests never run on a terminal, so parse the template here.
        assert!(ProgressStyle::with_template(&template("frames")).is_ok());
        assert!(EpochBar::new("kan", true).bar.is_hidden());
        assert!(ProgressStyle::with_template(EPOCH_TEMPLATE).is_ok());
    }
}
