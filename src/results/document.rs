//! JSON documents in an MCAP (the summary, the ablation): each stored twice,
//! as a metadata record `name` (key `json`), which readers list without
//! reading attachments, and as the attachment `<name>.json` for tools that
//! extract files. This module is the only one that writes or reads that form.

use crate::log::{self, Annotations};
use anyhow::{ensure, Context, Result};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// The metadata key the JSON is stored under.
const JSON_KEY: &str = "json";

/// Adds `document` as `name` to `ann`; one of the same name already in the file is replaced.
pub fn add_document<T: Serialize>(ann: &mut Annotations, name: &str, t_ns: i64, document: &T) -> Result<()> {
    let json = serde_json::to_string_pretty(document).with_context(|| format!("encoding {name}"))?;
    ann.metadata(name, BTreeMap::from([(JSON_KEY.to_string(), json.clone())]));
    ann.attachment(&format!("{name}.json"), "application/json", t_ns, json.into_bytes());
    Ok(())
}

/// Stores `document` as `name` in the file at `path`, leaving its topics alone.
pub fn store_document<T: Serialize>(path: &Path, name: &str, t_ns: i64, document: &T) -> Result<()> {
    let mut ann = Annotations::new();
    add_document(&mut ann, name, t_ns, document)?;
    log::annotate(path, path, &[], &ann)
}

/// The document `name` stored in the file at `path`, if it has one.
fn read_document<T: DeserializeOwned>(path: &Path, name: &str) -> Result<Option<T>> {
    let Some(record) = log::read_metadata(path, name)? else {
        return Ok(None);
    };
    let json = record
        .get(JSON_KEY)
        .with_context(|| format!("{}: metadata record {name} has no json field", path.display()))?;
    let document = serde_json::from_str(json)
        .with_context(|| format!("{}: the stored {name} is not readable", path.display()))?;
    Ok(Some(document))
}

/// What a document with a format number is and which command writes it.
pub struct Versioned<T> {
    /// The document's name in the file.
    pub name: &'static str,
    /// What it is, in the error: `summary`, `ablation`.
    pub what: &'static str,
    /// The format this kanodo reads, and where the document holds its own.
    pub format: u32,
    pub format_of: fn(&T) -> u32,
    /// The command that writes it again in this kanodo's format.
    pub written_by: &'static str,
}

/// The document `kind.name` stored in the file at `path`, if it has one,
/// refusing one of another format than this kanodo reads.
pub fn read_versioned<T: DeserializeOwned>(path: &Path, kind: &Versioned<T>) -> Result<Option<T>> {
    let Some(document) = read_document::<T>(path, kind.name)? else {
        return Ok(None);
    };
    let found = (kind.format_of)(&document);
    ensure!(
        found == kind.format,
        "{}: {} format {found} (this kanodo reads {}); run {} again",
        path.display(),
        kind.what,
        kind.format,
        kind.written_by
    );
    Ok(Some(document))
}
