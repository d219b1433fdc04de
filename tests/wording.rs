//! The README, the docs and the source comments speak to users and
//! maintainers: what the code does, why, and the command that reproduces a
//! figure. The project's own history (tracker numbers, work sessions, the
//! computer a figure was taken on, before-and-after accounts, branch names,
//! commit hashes) belongs in CHANGELOG.md and the git log, which this test
//! leaves alone. References to other projects' trackers ("Air-IO #15",
//! "rust-lang/rust#12345", "GitHub issue 123") are fine.
//!
//! Markdown is checked whole; a Rust file only in its comments, so string
//! literals the program prints and hex constants in code are never read.

use std::fs;
use std::path::{Path, PathBuf};

/// Phrases that only ever describe how or where the project's own work was
/// done. Matched lowercase, at word boundaries.
const BANNED_PHRASES: &[&str] = &[
    "this stop",
    "last stop",
    "that stop",
    "the stop",
    "previous stop",
    "next stop",
    "end of the stop",
    "end-of-stop",
    "session",
    "sessions",
    "agent",
    "agents",
    "sub-agent",
    "device machine",
    "this issue",
    "the issue",
    "issue's",
    "vm",
    "vms",
    "this machine",
    "idle machine",
    "quiet machine",
    "shared machine",
    "development machine",
    "load average",
    "other builds",
    "other developers",
    "this change",
    "this tree",
    "the tree before",
    "merged tree",
    "before the merge",
    "after the merge",
    "branch '",
    "earlier lane kernels",
];

/// One finding: the line (1-based) and what was found there.
#[derive(Debug, PartialEq)]
struct Finding {
    line: usize,
    what: String,
}

fn is_word_char(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Byte offsets of `needle` in `hay` that start and end at word boundaries.
fn word_matches(hay: &str, needle: &str) -> Vec<usize> {
    let mut found = Vec::new();
    let mut from = 0;
    while let Some(i) = hay[from..].find(needle) {
        let start = from + i;
        let end = start + needle.len();
        let before_ok = hay[..start].chars().next_back().is_none_or(|c| !is_word_char(c));
        let first_is_word = needle.chars().next().is_some_and(is_word_char);
        let last_is_word = needle.chars().next_back().is_some_and(is_word_char);
        let after_ok = hay[end..].chars().next().is_none_or(|c| !is_word_char(c));
        if (before_ok || !first_is_word) && (after_ok || !last_is_word) {
            found.push(start);
        }
        from = start + needle.chars().next().map_or(1, char::len_utf8);
    }
    found
}

/// The whitespace-separated token that ends just before byte `at`
/// (skipping the spaces between), in the original spelling.
fn token_before(text: &str, at: usize) -> &str {
    let head = text[..at].trim_end();
    let start = head.rfind(char::is_whitespace).map_or(0, |i| i + 1);
    &head[start..]
}

/// A token that names another project (an owner/repo, or a capitalised
/// name such as Air-IO or GitHub), whose tracker numbers are references.
fn names_another_project(token: &str) -> bool {
    let owner_repo = token.split_once('/').is_some_and(|(owner, repo)| {
        owner.ends_with(char::is_alphanumeric) && repo.starts_with(char::is_alphanumeric)
    });
    owner_repo || token.chars().any(char::is_uppercase)
}

/// Every banned wording in `text` (prose: a Markdown file, or the comments
/// of a Rust file laid out line for line). `hashes` also flags words that
/// look like commit hashes.
fn check_prose(text: &str, hashes: bool) -> Vec<Finding> {
    let lower = text.to_lowercase();
    // Lowercasing keeps every byte offset unless a letter changes its
    // length (rare outside ASCII); only then is the original spelling,
    // which tells another project's name, not consulted.
    let aligned = lower.len() == text.len();
    let line_of = |at: usize| lower[..at].matches('\n').count() + 1;
    let mut findings = Vec::new();

    for phrase in BANNED_PHRASES {
        for at in word_matches(&lower, phrase) {
            findings.push(Finding { line: line_of(at), what: format!("\"{phrase}\"") });
        }
    }

    // "issue 17", "issue-12", "issues 16", "issue #3", unless another
    // project's name stands right before it ("GitHub issue 123").
    for word in ["issue", "issues"] {
        for at in word_matches(&lower, word) {
            let rest = &lower[at + word.len()..];
            let rest = rest.strip_prefix([' ', '-', '_']).unwrap_or(rest);
            let rest = rest.strip_prefix('#').unwrap_or(rest);
            if rest.starts_with(|c: char| c.is_ascii_digit()) {
                let other = aligned && names_another_project(token_before(text, at));
                if !other {
                    findings.push(Finding { line: line_of(at), what: "an issue number".into() });
                }
            }
        }
    }

    // "#17" for one of the project's own issues: a '#' that starts a word
    // and is followed by a digit, unless another project's name precedes it
    // ("Air-IO #15"; "rust-lang/rust#12345" has no space before the '#').
    for (at, _) in lower.match_indices('#') {
        let starts_word = lower[..at].chars().next_back().is_none_or(|c| c.is_whitespace() || c == '(');
        let digit_after = lower[at + 1..].starts_with(|c: char| c.is_ascii_digit());
        if starts_word && digit_after && !(aligned && names_another_project(token_before(text, at))) {
            findings.push(Finding { line: line_of(at), what: "a tracker number (#N)".into() });
        }
    }

    // Words: "2-core", branch names such as i17d, commit hashes.
    let in_word = |c: char| c.is_alphanumeric() || c == '-';
    let mut words = Vec::new();
    let mut start = None;
    for (i, c) in lower.char_indices().chain([(lower.len(), ' ')]) {
        match (in_word(c), start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                words.push((s, &lower[s..i]));
                start = None;
            }
            _ => {}
        }
    }
    for (at, word) in words {
        if let Some(n) = word.strip_suffix("-core") {
            if !n.is_empty() && n.chars().all(|c| c.is_ascii_digit()) {
                findings.push(Finding { line: line_of(at), what: format!("\"{word}\"") });
            }
        }
        let b = word.as_bytes();
        if b.len() >= 3
            && b.len() <= 4
            && b[0] == b'i'
            && b[b.len() - 1].is_ascii_lowercase()
            && b[1..b.len() - 1].iter().all(u8::is_ascii_digit)
        {
            findings.push(Finding { line: line_of(at), what: format!("a branch name ({word})") });
        }
        if hashes
            && (7..=40).contains(&word.len())
            && word.chars().all(|c| c.is_ascii_hexdigit())
            && word.chars().any(|c| c.is_ascii_digit())
            && word.chars().any(|c| c.is_ascii_alphabetic())
        {
            findings.push(Finding { line: line_of(at), what: format!("a commit hash ({word})") });
        }
    }
    findings.sort_by_key(|f| f.line);
    findings
}

/// A Rust file's comments, each on its own line number, with code and
/// string literals blanked out (so offsets still give the right line).
fn rust_comments(source: &str) -> String {
    let chars: Vec<char> = source.chars().collect();
    let mut out = String::with_capacity(source.len());
    let mut i = 0;
    // Copies comment text, or blanks code while keeping its newlines.
    let keep = |out: &mut String, c: char| out.push(c);
    let blank = |out: &mut String, c: char| out.push(if c == '\n' { '\n' } else { ' ' });
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < chars.len() && chars[i] != '\n' {
                keep(&mut out, chars[i]);
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            let mut depth = 0;
            while i < chars.len() {
                if chars[i] == '/' && chars.get(i + 1) == Some(&'*') {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if chars[i] == '*' && chars.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    keep(&mut out, chars[i]);
                    i += 1;
                }
            }
        } else if c == 'r' && (next == Some('"') || next == Some('#')) && !is_ident_before(&chars, i) {
            // A raw string r"..." or r#"..."#: skip to its closing quote and hashes.
            let mut j = i + 1;
            let mut hashes = 0;
            while chars.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if chars.get(j) != Some(&'"') {
                blank(&mut out, c);
                i += 1;
                continue;
            }
            j += 1;
            while j < chars.len() {
                if chars[j] == '"' && (1..=hashes).all(|k| chars.get(j + k) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                j += 1;
            }
            for &ch in &chars[i..j.min(chars.len())] {
                blank(&mut out, ch);
            }
            i = j;
        } else if c == '"' {
            blank(&mut out, c);
            i += 1;
            while i < chars.len() && chars[i] != '"' {
                if chars[i] == '\\' {
                    blank(&mut out, chars[i]);
                    i += 1;
                }
                if i < chars.len() {
                    blank(&mut out, chars[i]);
                    i += 1;
                }
            }
            if i < chars.len() {
                blank(&mut out, chars[i]);
                i += 1;
            }
        } else if c == '\'' {
            // A char literal ('"', '\'', '\n') or a lifetime ('a).
            let end = if next == Some('\\') {
                (i + 2..chars.len().min(i + 12)).find(|&k| chars[k] == '\'')
            } else if chars.get(i + 2) == Some(&'\'') {
                Some(i + 2)
            } else {
                None
            };
            let stop = end.map_or(i + 1, |e| e + 1);
            for &ch in &chars[i..stop] {
                blank(&mut out, ch);
            }
            i = stop;
        } else {
            blank(&mut out, c);
            i += 1;
        }
    }
    out
}

/// Whether the character before `i` continues an identifier (so an `r`
/// there is part of a name such as `for`, not a raw string's prefix).
fn is_ident_before(chars: &[char], i: usize) -> bool {
    i > 0 && (chars[i - 1].is_alphanumeric() || chars[i - 1] == '_')
}

fn files_under(dir: &Path, ext: &str, into: &mut Vec<PathBuf>) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    let mut entries: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            files_under(&path, ext, into);
        } else if path.extension().is_some_and(|e| e == ext) {
            into.push(path);
        }
    }
}

/// Every finding in the tree's README, docs and source comments, as
/// `path:line: what` lines.
fn findings_in_tree(root: &Path) -> Vec<String> {
    let mut markdown = vec![root.join("README.md")];
    files_under(&root.join("docs"), "md", &mut markdown);
    let mut rust = Vec::new();
    files_under(&root.join("src"), "rs", &mut rust);
    let mut report = Vec::new();
    for (path, is_rust) in markdown.iter().map(|p| (p, false)).chain(rust.iter().map(|p| (p, true))) {
        let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
        let prose = if is_rust { rust_comments(&text) } else { text };
        let shown = path.strip_prefix(root).unwrap_or(path).display().to_string();
        for f in check_prose(&prose, true) {
            report.push(format!("{shown}:{}: {}", f.line, f.what));
        }
    }
    report
}

#[test]
fn readme_docs_and_comments_leave_the_project_history_to_the_changelog() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let findings = findings_in_tree(root);
    assert!(
        findings.is_empty(),
        "say what the code does and why, and the command behind a figure; the project's history \
         belongs in CHANGELOG.md:\n{}",
        findings.join("\n")
    );
}

#[test]
fn the_checker_flags_history_and_passes_plain_prose() {
    let bad = [
        "Measured for issue 17 on the shared tree.",
        "the issue-12 runs gave 1.45 s",
        "as issues 16 and 19 asked",
        "fixed in #17, see there",
        "At the end of this stop the build took 2:35.",
        "Last stop: median 32x.",
        "figures from the 2-core VM",
        "no gain while other agents kept both cores busy",
        "re-run in the same session",
        "no device machine was lent",
        "the threshold of the earlier lane kernels",
        "the issue's goal for training",
        "against 19135c6, the tree before",
        "built from branch i17d",
        "Merge branch 'log'",
        "on the idle machine before this change",
    ];
    for sentence in bad {
        assert!(!check_prose(sentence, true).is_empty(), "not flagged: {sentence:?}");
    }
    let good = [
        "The study's MLP and KAN are checked against pykan (Air-IO #15 explains its RTE).",
        "A guard for rust-lang/rust#12345, and GitHub issue 123 of the mcap crate.",
        "Early stopping ends training 80 epochs after the best; the daemons stop whatever happens.",
        "The machine hall flights, the machine's FLOP rate, and a Slurm machine per shard.",
        "The unused symbolic branch; no branch in the expf; an i16 sample; 1e-5 relative.",
        "`cargo bench --bench convert`: 0.107-0.122 s, goal well under 1 s.",
        "## 2 cores\n# 25.3 s\nSHA-256 330c25e4532c1f27853d0eeee06968d5c4c00c16be1187fdcfd909cfe060360c",
        "Timestamps such as 1403715273262142976 and 0x9e3779b9 are fine.",
    ];
    for sentence in good {
        assert_eq!(check_prose(sentence, true), vec![], "flagged: {sentence:?}");
    }
    let finding = &check_prose("fine\nstill fine\nthis stop was slow", true)[0];
    assert_eq!(finding.line, 3, "the line is reported");
    // A comment's slashes are no owner/repo: the number is still the project's.
    assert_eq!(check_prose("/// see issue 18", true).len(), 1);
    assert_eq!(check_prose("// fixed in #18", true).len(), 1);
}

#[test]
fn rust_files_are_read_only_in_their_comments() {
    let source = "let s = \"issue 17, this session\"; // issue 17 here\n\
                  let r = r#\"the 2-core VM\"#; let c = '\"'; let h = 0xdeadbeef1; /* last stop */\n\
                  fn f<'a>(x: &'a str) {} /// the 2-core VM\n";
    let comments = rust_comments(source);
    assert_eq!(comments.lines().count(), 3, "lines are kept: {comments:?}");
    let findings = check_prose(&comments, true);
    let lines: Vec<usize> = findings.iter().map(|f| f.line).collect();
    assert!(lines.contains(&1) && lines.contains(&2) && lines.contains(&3), "{findings:?}");
    assert!(!comments.contains("session"), "a string literal leaked into the prose: {comments:?}");
    assert!(!comments.contains("deadbeef"), "code leaked into the prose: {comments:?}");
    // The comments hold "issue 17", "last stop", "2-core" and "vm": four findings.
    assert_eq!(findings.len(), 4, "{findings:?}");
}
