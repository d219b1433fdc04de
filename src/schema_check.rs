//! A small JSON Schema checker for tests: kanodo's published schemas
//! (`schemas/model.schema.json`, `schemas/summary.schema.json`) use only the
//! keywords below, and a full validator crate would be a heavy dependency for
//! two test assertions.

use anyhow::{bail, ensure, Result};
use std::path::Path;

/// Loads `schemas/<name>` from the crate root.
pub(crate) fn load(name: &str) -> serde_json::Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas").join(name);
    // Test helper: a missing or broken schema file should fail the test loudly.
    serde_json::from_str(&std::fs::read_to_string(&path).expect("schema file")).expect("schema is JSON")
}

/// Checks `value` against the subset of JSON Schema that kanodo's schemas
/// (`schemas/*.schema.json`) use (type, const, enum, required,
/// additionalProperties: false, properties, items, oneOf, $ref).
pub(crate) fn conforms(
    value: &serde_json::Value,
    schema: &serde_json::Value,
    root: &serde_json::Value,
    path: &str,
) -> Result<()> {
    use serde_json::Value;
    if let Some(r) = schema.get("$ref").and_then(Value::as_str) {
        let name = r.trim_start_matches("#/$defs/");
        return conforms(value, &root["$defs"][name], root, path);
    }
    if let Some(options) = schema.get("oneOf").and_then(Value::as_array) {
        let matching = options.iter().filter(|o| conforms(value, o, root, path).is_ok()).count();
        ensure!(matching == 1, "{path}: matches {matching} of the oneOf branches");
        return Ok(());
    }
    if let Some(c) = schema.get("const") {
        ensure!(value == c, "{path}: {value} is not {c}");
    }
    if let Some(options) = schema.get("enum").and_then(Value::as_array) {
        ensure!(options.contains(value), "{path}: {value} not in {options:?}");
    }
    let type_ok = |t: &str| match t {
        "object" => value.is_object(),
        "array" => value.is_array(),
        "string" => value.is_string(),
        "integer" => value.is_u64() || value.is_i64(),
        "number" => value.is_number(),
        "null" => value.is_null(),
        "boolean" => value.is_boolean(),
        other => panic!("schema type {other} not handled by this checker"),
    };
    match schema.get("type") {
        Some(Value::String(t)) => ensure!(type_ok(t), "{path}: {value} is not {t}"),
        Some(Value::Array(ts)) => {
            ensure!(ts.iter().any(|t| type_ok(t.as_str().unwrap())), "{path}: type")
        }
        _ => {}
    }
    if let (Some(obj), Some(props)) = (value.as_object(), schema.get("properties").and_then(Value::as_object))
    {
        for key in schema["required"].as_array().into_iter().flatten() {
            ensure!(obj.contains_key(key.as_str().unwrap()), "{path}: missing {key}");
        }
        for (key, v) in obj {
            let Some(sub) = props.get(key) else { bail!("{path}: unexpected property {key}") };
            conforms(v, sub, root, &format!("{path}.{key}"))?;
        }
    }
    if let (Some(items), Some(sub)) = (value.as_array(), schema.get("items")) {
        for (k, v) in items.iter().enumerate() {
            conforms(v, sub, root, &format!("{path}[{k}]"))?;
        }
    }
    Ok(())
}
