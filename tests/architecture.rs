//! The module layering a newcomer reads from the folder tree, checked on the
//! source itself: no module imports another that imports it back.
//!
//! A module counts together with its submodules: when `models::saved` used
//! `train` and `train` used `models`, `models` and `train` formed a cycle
//! (the one this test found before the model file moved to `train`). A
//! module's use of its own ancestors or descendants is not an edge (a
//! `mod.rs` re-exporting its children, a child using its parent's items).
//! Paths through re-exports (`pub use x::Name` in a `mod.rs`) are followed to
//! the module that defines the name. Test-only code (`#[cfg(test)]` items) is
//! left out: a unit test may reach anywhere.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::Path;

/// A module path below the crate root: `["log", "reader"]`.
type ModulePath = Vec<String>;

/// One use of another module, with the text that made it (for the failure message).
#[derive(Debug, Clone)]
struct Import {
    from: ModulePath,
    to: ModulePath,
    via: String,
}

/// A source file split for reading: its code with every comment and literal
/// blanked (same byte offsets, so braces and `crate::` inside a string are
/// not read as code), and the string literals it holds, both without the
/// items marked `#[cfg(test)]`.
struct Source {
    code: String,
    strings: Vec<String>,
}

impl Source {
    fn parse(text: &str) -> Source {
        let (blanked, literals) = blank(text);
        let tests = test_items(&blanked);
        let kept = |at: usize| !tests.iter().any(|r| r.contains(&at));
        let mut code = blanked.into_bytes();
        for range in &tests {
            code[range.clone()].fill(b' ');
        }
        Source {
            // Only ASCII bytes were written over whole characters: still UTF-8.
            code: String::from_utf8(code).expect("blanking keeps UTF-8"),
            strings: literals.into_iter().filter(|r| kept(r.start)).map(|r| text[r].to_string()).collect(),
        }
    }
}

/// `text` with comments and the contents of string and char literals replaced
/// by spaces (newlines kept), and the byte ranges of the string literals'
/// contents.
fn blank(text: &str) -> (String, Vec<std::ops::Range<usize>>) {
    let bytes = text.as_bytes();
    let mut out = bytes.to_vec();
    let mut strings = Vec::new();
    let blank_range = |out: &mut Vec<u8>, from: usize, to: usize| {
        for b in &mut out[from..to] {
            if *b != b'\n' {
                *b = b' ';
            }
        }
    };
    let mut i = 0;
    while i < bytes.len() {
        let next = bytes.get(i + 1).copied();
        let after_ident = i > 0 && (bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_');
        match bytes[i] {
            b'/' if next == Some(b'/') => {
                let end = text[i..].find('\n').map_or(bytes.len(), |n| i + n);
                blank_range(&mut out, i, end);
                i = end;
            }
            b'/' if next == Some(b'*') => {
                let (mut depth, mut j) = (0, i);
                while j < bytes.len() {
                    if bytes[j..].starts_with(b"/*") {
                        depth += 1;
                        j += 2;
                    } else if bytes[j..].starts_with(b"*/") {
                        depth -= 1;
                        j += 2;
                        if depth == 0 {
                            break;
                        }
                    } else {
                        j += 1;
                    }
                }
                blank_range(&mut out, i, j);
                i = j;
            }
            b'r' if !after_ident && matches!(next, Some(b'"' | b'#')) => {
                let hashes = bytes[i + 1..].iter().take_while(|&&b| b == b'#').count();
                let open = i + 1 + hashes;
                if bytes.get(open) != Some(&b'"') {
                    i += 1;
                    continue;
                }
                let closing = format!("\"{}", "#".repeat(hashes));
                let end = text[open + 1..].find(&closing).map_or(bytes.len(), |n| open + 1 + n);
                strings.push(open + 1..end);
                blank_range(&mut out, open + 1, end);
                i = (end + closing.len()).min(bytes.len());
            }
            b'"' => {
                let mut j = i + 1;
                while j < bytes.len() && bytes[j] != b'"' {
                    j += if bytes[j] == b'\\' { 2 } else { 1 };
                }
                let end = j.min(bytes.len());
                strings.push(i + 1..end);
                blank_range(&mut out, i + 1, end);
                i = end + 1;
            }
            // A char literal ('x', '\n', '{', 'é'), not a lifetime ('a).
            b'\'' => {
                let end = if next == Some(b'\\') {
                    text[i + 2..].find('\'').map(|n| i + 2 + n)
                } else {
                    let width = text[i + 1..].chars().next().map_or(1, char::len_utf8);
                    (bytes.get(i + 1 + width) == Some(&b'\'')).then_some(i + 1 + width)
                };
                match end {
                    Some(end) => {
                        blank_range(&mut out, i + 1, end);
                        i = end + 1;
                    }
                    None => i += 1,
                }
            }
            _ => i += 1,
        }
    }
    // Only ASCII spaces replaced whole comments and literal contents.
    (String::from_utf8(out).expect("blanking keeps UTF-8"), strings)
}

fn is_ident(c: Option<&char>) -> bool {
    c.is_some_and(|c| c.is_alphanumeric() || *c == '_')
}

/// Byte ranges of the items marked `#[cfg(test)]` in blanked code (a
/// `mod tests { ... }`, a helper function, a `use`).
fn test_items(code: &str) -> Vec<std::ops::Range<usize>> {
    let mut ranges = Vec::new();
    let mut from = 0;
    while let Some(found) = code[from..].find("#[cfg(test)]") {
        let start = from + found;
        let mut depth = 0usize;
        let mut end = code.len();
        for (k, b) in code.bytes().enumerate().skip(start) {
            match b {
                b'{' => depth += 1,
                b'}' => {
                    depth = depth.saturating_sub(1);
                    if depth == 0 {
                        end = k + 1;
                        break;
                    }
                }
                b';' if depth == 0 => {
                    end = k + 1;
                    break;
                }
                _ => {}
            }
        }
        ranges.push(start..end);
        from = end;
    }
    ranges
}

/// Every module below `src/` (the binary as `["main"]`), parsed.
fn sources(src: &Path) -> BTreeMap<ModulePath, Source> {
    let mut found = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in fs::read_dir(&dir).expect("src/ is readable") {
            let path = entry.expect("src/ entries are readable").path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let relative = path.strip_prefix(src).expect("walked from src/").with_extension("");
            let mut module: ModulePath =
                relative.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
            match module.last().map(String::as_str) {
                Some("lib") if module.len() == 1 => module.clear(),
                Some("mod") => {
                    module.pop();
                }
                _ => {}
            }
            let text = fs::read_to_string(&path).expect("source files are UTF-8");
            found.insert(module, Source::parse(&text));
        }
    }
    found
}

/// The library's modules' code (the binary uses the library by its crate
/// name, a thin layer on top).
fn modules(src: &Path) -> BTreeMap<ModulePath, String> {
    sources(src).into_iter().filter(|(m, _)| m != &["main"]).map(|(m, s)| (m, s.code)).collect()
}

/// The paths a `use` tree names: `a::{b, c::{d, e}}` -> `a::b`, `a::c::d`, `a::c::e`.
fn expand_use_tree(tree: &str) -> Vec<String> {
    let tree = without_renames(tree);
    let Some(open) = tree.find('{') else {
        return vec![tree];
    };
    let prefix = &tree[..open];
    // The matching brace is the last one: a use tree has nothing after it.
    let inner = &tree[open + 1..tree.len().saturating_sub(1)];
    let mut parts = Vec::new();
    let mut depth = 0;
    let mut current = String::new();
    for c in inner.chars() {
        match c {
            ',' if depth == 0 => parts.push(std::mem::take(&mut current)),
            '{' => {
                depth += 1;
                current.push(c);
            }
            '}' => {
                depth -= 1;
                current.push(c);
            }
            _ => current.push(c),
        }
    }
    parts.push(current);
    parts.iter().filter(|p| !p.is_empty()).flat_map(|p| expand_use_tree(&format!("{prefix}{p}"))).collect()
}

/// A use tree without its renames (`x as y` -> `x`) and whitespace.
fn without_renames(tree: &str) -> String {
    let mut out = String::new();
    let mut words = tree.split_whitespace();
    while let Some(word) = words.next() {
        if word == "as" {
            // Drop the alias, keep what follows it (`,`, `}`).
            let alias = words.next().unwrap_or_default();
            out.push_str(alias.trim_start_matches(|c: char| c.is_alphanumeric() || c == '_'));
        } else {
            out.push_str(word);
        }
    }
    out
}

/// Every path the code names: `use` trees, and inline `crate::`/`super::` paths.
fn named_paths(code: &str) -> Vec<String> {
    let mut paths = Vec::new();
    let mut rest = code;
    while let Some(at) = rest.find("use ") {
        let before = rest[..at].chars().last();
        let after = &rest[at + 4..];
        rest = after;
        if is_ident(before.as_ref()) {
            continue;
        }
        let Some(end) = after.find(';') else { break };
        let tree = after[..end].trim();
        if tree.split("::").next().is_some_and(|head| head.chars().all(|c| c.is_alphanumeric() || c == '_')) {
            paths.extend(expand_use_tree(tree));
        }
    }
    for root in ["crate::", "super::"] {
        let mut rest = code;
        while let Some(at) = rest.find(root) {
            let before = rest[..at].chars().last();
            let after = &rest[at..];
            let end =
                after.find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':')).unwrap_or(after.len());
            if !is_ident(before.as_ref()) {
                paths.push(after[..end].trim_end_matches(':').to_string());
            }
            rest = &after[end..];
        }
    }
    paths
}

/// The module a path from `module` lands in, and what is left of the path;
/// `None` for a path into another crate.
fn resolve(
    modules: &BTreeMap<ModulePath, String>,
    module: &ModulePath,
    path: &str,
) -> Option<(ModulePath, Vec<String>)> {
    let segments: Vec<&str> = path.split("::").collect();
    let mut absolute: ModulePath = match segments[0] {
        "crate" => Vec::new(),
        "self" | "super" => module.clone(),
        // A bare path names a child of this module, or another crate.
        child => {
            let mut inner = module.clone();
            inner.push(child.to_string());
            if !modules.contains_key(&inner) {
                return None;
            }
            module.clone()
        }
    };
    for segment in &segments {
        match *segment {
            "crate" | "self" => {}
            "super" => {
                absolute.pop();
            }
            name => absolute.push(name.to_string()),
        }
    }
    let depth = (0..=absolute.len()).rev().find(|&n| modules.contains_key(&absolute[..n]))?;
    Some((absolute[..depth].to_vec(), absolute[depth..].to_vec()))
}

/// The module that defines `name` when `module` re-exports it (`pub use x::name`).
fn reexported_from(
    modules: &BTreeMap<ModulePath, String>,
    module: &ModulePath,
    name: &str,
) -> Option<ModulePath> {
    let code = &modules[module];
    for path in named_paths(code) {
        if path.rsplit("::").next() == Some(name) {
            let (target, _) = resolve(modules, module, &path)?;
            if target != *module {
                return Some(target);
            }
        }
    }
    None
}

fn imports(modules: &BTreeMap<ModulePath, String>) -> Vec<Import> {
    let mut out = Vec::new();
    for (module, code) in modules {
        for path in named_paths(code) {
            let Some((mut target, rest)) = resolve(modules, module, &path) else { continue };
            // Follow re-exports to the defining module (chains are short; the
            // bound only guards against a re-export cycle).
            for _ in 0..8 {
                let Some(item) = rest.first() else { break };
                match reexported_from(modules, &target, item) {
                    Some(defining) => target = defining,
                    None => break,
                }
            }
            out.push(Import { from: module.clone(), to: target, via: path });
        }
    }
    out
}

/// An import lifted to the two siblings under the modules' common ancestor;
/// `None` when one module contains the other.
fn lifted(import: &Import) -> Option<(ModulePath, ModulePath)> {
    let common = import.from.iter().zip(&import.to).take_while(|(a, b)| a == b).count();
    if common == import.from.len() || common == import.to.len() {
        return None;
    }
    Some((import.from[..=common].to_vec(), import.to[..=common].to_vec()))
}

fn name(module: &ModulePath) -> String {
    if module.is_empty() {
        "crate".to_string()
    } else {
        module.join("::")
    }
}

/// Every cycle between sibling modules, as the import lines that close it.
fn cycles(imports: &[Import]) -> Vec<String> {
    let mut edges: BTreeMap<ModulePath, BTreeMap<ModulePath, String>> = BTreeMap::new();
    for import in imports {
        if let Some((from, to)) = lifted(import) {
            edges
                .entry(from)
                .or_default()
                .entry(to)
                .or_insert_with(|| format!("{} uses {}", name(&import.from), import.via));
        }
    }
    let mut found = Vec::new();
    let mut reported = BTreeSet::new();
    for start in edges.keys() {
        // Depth-first search for a path back to `start`.
        let mut stack = vec![(start.clone(), vec![start.clone()])];
        let mut seen = BTreeSet::new();
        while let Some((at, trail)) = stack.pop() {
            for next in edges.get(&at).into_iter().flat_map(|e| e.keys()) {
                if next == start {
                    let members: BTreeSet<_> = trail.iter().cloned().collect();
                    if reported.insert(members) {
                        let mut closing = trail.clone();
                        closing.push(start.clone());
                        let evidence: Vec<String> =
                            closing.windows(2).map(|w| edges[&w[0]][&w[1]].clone()).collect();
                        found.push(format!(
                            "{}: {}",
                            closing.iter().map(name).collect::<Vec<_>>().join(" -> "),
                            evidence.join("; ")
                        ));
                    }
                } else if seen.insert(next.clone()) {
                    let mut longer = trail.clone();
                    longer.push(next.clone());
                    stack.push((next.clone(), longer));
                }
            }
        }
    }
    found
}

fn src() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

fn library_imports() -> Vec<Import> {
    imports(&modules(&src()))
}

#[test]
fn no_module_imports_one_that_imports_it_back() {
    let found = cycles(&library_imports());
    assert!(found.is_empty(), "import cycles between modules:\n{}", found.join("\n"));
}

/// The checker itself: it must see the edges the source has, or the test above
/// could pass on a parser that finds nothing.
#[test]
fn the_checker_finds_real_imports_and_cycles() {
    let all = library_imports();
    let has = |from: &str, to: &str| all.iter().any(|i| name(&i.from) == from && name(&i.to) == to);
    assert!(has("pipeline::convert", "ingest"), "convert reads the EuRoC recording through ingest");
    assert!(has("pipeline::evaluate", "study::prepare"), "evaluate prepares windows through the study stage");
    assert!(has("study::prepare", "dataset"), "the study builds windows through dataset");
    assert!(has("atomic", "interrupt"), "inline crate:: paths count");

    let fake = |from: &[&str], to: &[&str]| Import {
        from: from.iter().map(|s| s.to_string()).collect(),
        to: to.iter().map(|s| s.to_string()).collect(),
        via: format!("crate::{}", to.join("::")),
    };
    let cyclic = [fake(&["models", "saved"], &["train"]), fake(&["train"], &["models"])];
    assert_eq!(cycles(&cyclic).len(), 1, "a submodule's import counts for its parent");
    let parent_and_child = [fake(&["log"], &["log", "reader"]), fake(&["log", "reader"], &["log"])];
    assert!(cycles(&parent_and_child).is_empty(), "a mod.rs and its own children are one module");
    let three = [fake(&["a"], &["b"]), fake(&["b"], &["c"]), fake(&["c", "d"], &["a"])];
    assert_eq!(cycles(&three).len(), 1, "longer cycles are found too");
}

#[test]
fn parsing_skips_comments_literals_and_test_items() {
    let text = "use crate::a; use crate::log as l; use crate::x::{y as z, w}; // use crate::b;\nlet s = \"crate::c {\"; let c = '{'; let r = r#\"x\"y\"#;\n#[cfg(test)]\nmod tests { use crate::d; fn f() { let t = \"/kanodo/t\"; } }\nfn g<'a>() -> &'a str { crate::e::f(); \"/kanodo/g\" }";
    let source = Source::parse(text);
    let paths: BTreeSet<String> = named_paths(&source.code).into_iter().collect();
    let expected: BTreeSet<String> =
        ["crate::a", "crate::log", "crate::x", "crate::x::y", "crate::x::w", "crate::e::f"]
            .map(String::from)
            .into();
    assert_eq!(paths, expected);
    assert_eq!(source.strings, ["crate::c {", "x\"y", "/kanodo/g"]);
}

/// The modules whose non-test code holds a string literal that `matches`.
fn modules_spelling(matches: impl Fn(&str) -> bool) -> BTreeMap<String, Vec<String>> {
    let mut found: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for (module, source) in sources(&src()) {
        for literal in source.strings.iter().filter(|s| matches(s)) {
            found.entry(name(&module)).or_default().push(literal.clone());
        }
    }
    found
}

/// Topic, metadata and attachment names of the results are spelled in the
/// `results` module only: a second spelling elsewhere is how a reader and a
/// writer drift apart.
#[test]
fn result_names_are_spelled_only_in_results() {
    let spelled = modules_spelling(|s| s.starts_with("/kanodo") || s.starts_with("kanodo."));
    let elsewhere: Vec<_> = spelled
        .iter()
        .filter(|(module, _)| *module != "results" && !module.starts_with("results::"))
        .collect();
    assert!(!spelled.is_empty(), "the results module names its topics");
    assert!(elsewhere.is_empty(), "result names spelled outside src/results/: {elsewhere:?}");
}

/// Each model and baseline name is spelled by one module, its definition.
#[test]
fn predictor_names_are_spelled_once() {
    let models = kanodo::models::ModelKind::ALL.map(|k| k.name());
    let baselines = kanodo::eval::Baseline::ALL.map(|b| b.name());
    for predictor in models.into_iter().chain(baselines) {
        let spelled = modules_spelling(|s| s == predictor);
        assert_eq!(spelled.len(), 1, "{predictor:?} is spelled in {:?}", spelled.keys().collect::<Vec<_>>());
    }
    // A fused row's name is built from its model's (`ModelKind::fused_name`).
    for fused in kanodo::results::Fused::ALL {
        let spelled = modules_spelling(|s| s == fused.name());
        let expected = usize::from(fused.model().is_none());
        assert_eq!(spelled.len(), expected, "{fused} is spelled in {:?}", spelled.keys().collect::<Vec<_>>());
    }
    // Nor inside a longer literal ("kan_ekf", "--model kan"), where an exact
    // match would not see it: a model's name as a word of any literal is
    // its definition's alone. The results layout's attachment names are
    // exempt: they are a file format's, and stay as written whatever the
    // model comes to be called.
    for model in models {
        let within = modules_spelling(|s| {
            s != model && s.split(|c: char| !c.is_ascii_alphanumeric()).any(|w| w == model)
        });
        let elsewhere: Vec<_> = within.iter().filter(|(module, _)| *module != "results::layout").collect();
        assert!(elsewhere.is_empty(), "{model:?} spelled inside literals: {elsewhere:?}");
    }
}

/// Every top-level module of the library, ranked: the support modules that
/// any stage may use (interrupts, atomic writes, the bundled fixtures, the
/// name macros), then the stages in docs/ARCHITECTURE.md's data-flow order
/// ("How the code is laid out", with `progress`, the training bar, after
/// `train`), then `pipeline`, which wires them per command, and `bench`,
/// which times the pipeline. A module never imports one ranked after it.
const LAYERS: [&str; 19] = [
    "interrupt",
    "atomic",
    "fixtures",
    "named",
    "recording",
    "ingest",
    "log",
    "dataset",
    "models",
    "train",
    "progress",
    "protocol",
    "fusion",
    "eval",
    "results",
    "study",
    "plots",
    "pipeline",
    "bench",
];

/// Imports that go against the data flow: a module importing a later one,
/// and `ingest` importing any of `log` (the writer reads what ingest
/// produces, never the other way). A module missing from [`LAYERS`] is
/// reported too, so the ranking cannot leave one out.
fn against_the_flow(imports: &[Import]) -> Vec<String> {
    let rank = |module: &ModulePath| module.first().and_then(|top| LAYERS.iter().position(|s| s == top));
    imports
        .iter()
        .filter(|i| i.from.first() != i.to.first())
        .filter_map(|i| match (rank(&i.from), rank(&i.to)) {
            (Some(from), Some(to)) if to > from || (LAYERS[from] == "ingest" && LAYERS[to] == "log") => {
                Some(format!("{} uses {}", name(&i.from), i.via))
            }
            (Some(_), Some(_)) => None,
            _ => Some(format!("{} uses {}, and one of them is not ranked in LAYERS", name(&i.from), i.via)),
        })
        .collect()
}

#[test]
fn every_module_is_ranked() {
    let unranked: Vec<String> = modules(&src())
        .keys()
        .filter_map(|m| m.first())
        .filter(|top| {
            !LAYERS.contains(&top.as_str()) && top.as_str() != "lib" && top.as_str() != "schema_check"
        })
        .cloned()
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    assert!(unranked.is_empty(), "modules missing from LAYERS: {unranked:?}");
}

#[test]
fn stages_import_only_the_stages_before_them_and_never_pipeline() {
    let found = against_the_flow(&library_imports());
    assert!(found.is_empty(), "imports against the data flow:\n{}", found.join("\n"));
}

#[test]
fn the_layer_check_finds_a_stage_reading_a_later_one() {
    let fake = |from: &[&str], to: &[&str]| Import {
        from: from.iter().map(|s| s.to_string()).collect(),
        to: to.iter().map(|s| s.to_string()).collect(),
        via: format!("crate::{}", to.join("::")),
    };
    let found = against_the_flow(&[
        fake(&["eval", "odometry"], &["pipeline", "evaluate"]),
        fake(&["ingest", "source"], &["log", "sink"]),
        fake(&["dataset"], &["results"]),
        fake(&["results"], &["dataset"]),
        fake(&["pipeline", "evaluate"], &["results"]),
        fake(&["study", "seeds"], &["pipeline", "evaluate"]),
        fake(&["results", "summary"], &["study", "summary"]),
        fake(&["study", "prepare"], &["results"]),
        fake(&["unranked"], &["dataset"]),
    ]);
    assert_eq!(found.len(), 6, "{found:?}");
    assert!(found.last().unwrap().contains("not ranked"), "{found:?}");
}

/// The modules outside `models` whose code names a model kind's own items
/// (`ModelKind::Mlp`, `Architecture::Mlp`, `Mlp::new`, `MlpConfig`, ...): the
/// places a new model kind has to be taught, besides its own file in
/// `src/models/` and its row of `model_kinds!`. docs/ARCHITECTURE.md lists
/// them; a new place fails here until it is listed there too.
#[test]
fn a_new_model_kind_touches_the_places_the_docs_list() {
    let naming_a_kind = |code: &str| {
        code.split(|c: char| !c.is_ascii_alphanumeric() && c != '_')
            .any(|word| matches!(word, "Mlp" | "Kan" | "MlpConfig" | "KanConfig"))
    };
    let places: Vec<String> = sources(&src())
        .into_iter()
        .filter(|(module, _)| module.first().is_some_and(|top| top != "models"))
        .filter(|(_, source)| naming_a_kind(&source.code))
        .map(|(module, _)| name(&module))
        .collect();
    let docs =
        fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/ARCHITECTURE.md")).unwrap();
    let listed = docs
        .lines()
        .find_map(|l| l.strip_prefix("A new model kind is taught in: "))
        .expect("docs/ARCHITECTURE.md lists where a new model kind is taught");
    let listed: Vec<String> =
        listed.trim_end_matches('.').split(", ").map(|m| m.trim_matches('`').to_string()).collect();
    assert_eq!(places, listed, "the modules naming a model kind against docs/ARCHITECTURE.md's list");
}
