//! Test-only validation of kanodo's published JSON Schemas
//! (`schemas/model.schema.json`, `schemas/summary.schema.json`) with a
//! maintained validator, so every keyword they use (`minimum`, `minItems`,
//! `exclusiveMaximum`, ...) is enforced, not just the ones a hand-written
//! checker happened to know.

use anyhow::{anyhow, Result};
use std::path::Path;

/// Validates `value` against `schemas/<name>`; the error lists every
/// violation with its JSON path.
pub(crate) fn validate(value: &serde_json::Value, name: &str) -> Result<()> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas").join(name);
    // Test helper: a missing or broken schema file should fail the test loudly.
    let schema: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("schema file")).expect("schema is JSON");
    let validator =
        jsonschema::draft202012::new(&schema).map_err(|e| anyhow!("{name} is not a valid schema: {e}"))?;
    let errors: Vec<String> =
        validator.iter_errors(value).map(|e| format!("{}: {e}", e.instance_path())).collect();
    if errors.is_empty() {
        Ok(())
    } else {
        Err(anyhow!("{name}: {}", errors.join("; ")))
    }
}
