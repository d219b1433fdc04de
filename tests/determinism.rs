//! The same command twice gives the same results: every annotation message
//! byte for byte, the summary's numbers, the stored model files; only the
//! training times may differ.

mod common;

use common::{arg as s, kanodo_ok as kanodo};

use serde_json::Value;
use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

/// Every message on a `/kanodo/` topic: (topic, log time, sequence) -> bytes.
fn annotation_messages(path: &Path) -> BTreeMap<(String, u64, u32), Vec<u8>> {
    let bytes = fs::read(path).unwrap();
    let mut out = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        if message.channel.topic.starts_with("/kanodo/") {
            let key = (message.channel.topic.clone(), message.log_time, message.sequence);
            assert!(out.insert(key, message.data.into_owned()).is_none(), "one message per key");
        }
    }
    out
}

/// `value` with every field named like a duration (`seconds`) set to null.
fn without_timings(mut value: Value) -> Value {
    fn strip(value: &mut Value) {
        match value {
            Value::Object(map) => {
                for (key, inner) in map.iter_mut() {
                    if key.contains("seconds") {
                        *inner = Value::Null;
                    } else {
                        strip(inner);
                    }
                }
            }
            Value::Array(items) => items.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut value);
    value
}

fn document(path: &Path, name: &str) -> Value {
    let bytes = kanodo::log::read_attachment(path, name).unwrap().unwrap_or_else(|| panic!("{name}"));
    without_timings(serde_json::from_slice(&bytes).unwrap())
}

#[test]
fn evaluating_twice_gives_identical_annotations_and_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let seq = common::synthetic_recording(dir.path(), 40, 16, 8);
    let runs = ["a.mcap", "b.mcap"].map(|name| dir.path().join(name));
    for mcap in &runs {
        kanodo(&["convert", s(&seq), s(mcap), "--quiet"]);
        kanodo(&["evaluate", s(mcap), "--model", "all", "--max-epochs", "3", "--quiet"]);
    }
    let [a, b] = &runs;
    let (messages_a, messages_b) = (annotation_messages(a), annotation_messages(b));
    assert!(messages_a.len() > 1000, "{} annotation messages", messages_a.len());
    let keys = |m: &BTreeMap<(String, u64, u32), Vec<u8>>| m.keys().cloned().collect::<Vec<_>>();
    assert_eq!(keys(&messages_a), keys(&messages_b), "the same topics, times and sequence numbers");
    // The summary's log text prints the training seconds; everything else must match.
    let differing: Vec<&(String, u64, u32)> = messages_a
        .iter()
        .filter(|(key, data)| messages_b[*key] != **data && key.0 != "/kanodo/summary")
        .map(|(key, _)| key)
        .collect();
    assert!(differing.is_empty(), "{} messages differ, first {:?}", differing.len(), differing.first());
    for name in [
        "kanodo.summary.json",
        "kanodo.mlp.model.json",
        "kanodo.kan.model.json",
        kanodo::results::layout::SPLINES_NAME,
    ] {
        assert_eq!(document(a, name), document(b, name), "{name} differs beyond timings");
    }
}
