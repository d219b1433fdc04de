//! Progress bars that appear only for a person watching: hidden when stderr is
//! not a terminal (CI, pipes, tests) or when the user asked for `--quiet`.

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quiet_bars_are_hidden_and_templates_parse() {
        assert!(bar(10, "frames", true).is_hidden());
        // Tests never run on a terminal, so parse the template here.
        assert!(ProgressStyle::with_template(&template("frames")).is_ok());
    }
}
