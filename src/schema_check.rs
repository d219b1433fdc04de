//! Test-only validation of kanodo's published JSON Schemas
//! (`schemas/model.schema.json`, `schemas/summary.schema.json`) with a
//! maintained validator, so every keyword they use (`minimum`, `minItems`,
//! `exclusiveMaximum`, ...) is enforced, not just the ones a hand-written
//! checker happened to know. The unit tests use it as `crate::schema_check`
//! and the integration tests include this same file (`tests/common`).

use std::path::Path;

/// A validator for `schemas/<name>`, the schema itself checked against the
/// JSON Schema meta-schema. Test helper: a missing or broken schema fails
/// the test loudly.
pub fn validator(name: &str) -> jsonschema::Validator {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas").join(name);
    let schema: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("schema file")).expect("schema is JSON");
    jsonschema::meta::validate(&schema).unwrap_or_else(|e| panic!("{name} is not a valid JSON Schema: {e}"));
    jsonschema::draft202012::new(&schema).unwrap_or_else(|e| panic!("{name} is not a valid schema: {e}"))
}

/// Every way `value` breaks `validator`'s schema, with its JSON path.
pub fn violations(validator: &jsonschema::Validator, value: &serde_json::Value) -> Vec<String> {
    validator.iter_errors(value).map(|e| format!("{}: {e}", e.instance_path())).collect()
}

/// Validates `value` against `schemas/<name>`; the error lists every
/// violation.
pub fn validate(value: &serde_json::Value, name: &str) -> Result<(), String> {
    let errors = violations(&validator(name), value);
    if errors.is_empty() {
        Ok(())
    } else {
        Err(format!("{name}: {}", errors.join("; ")))
    }
}
