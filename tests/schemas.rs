//! The published JSON Schemas hold for the files kanodo really writes: a
//! model saved by `evaluate --model-out` and the `summary --json` of the
//! same run, checked with a maintained JSON Schema (2020-12) validator.

mod common;

use common::{arg as s, kanodo_ok as kanodo};

use serde_json::Value;

use common::schema_check::{validator, violations};

#[test]
fn saved_models_and_summaries_of_a_real_run_conform() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = common::converted_synthetic(dir.path(), "run.mcap", 2, 16, 8);
    let (model_schema, summary_schema) = (validator("model.schema.json"), validator("summary.schema.json"));
    for model in ["mlp", "kan"] {
        let weights = dir.path().join(format!("{model}.json"));
        kanodo(&[
            "evaluate",
            s(&mcap),
            "--model",
            model,
            "--max-epochs",
            "2",
            "--model-out",
            s(&weights),
            "--quiet",
        ]);
        let saved: Value = serde_json::from_str(&std::fs::read_to_string(&weights).unwrap()).unwrap();
        assert_eq!(violations(&model_schema, &saved), Vec::<String>::new(), "{model}.json");
    }
    let summary: Value = serde_json::from_str(&kanodo(&["summary", s(&mcap), "--json"])).unwrap();
    assert_eq!(violations(&summary_schema, &summary), Vec::<String>::new(), "summary --json");
    // The summary carries both models and AirIO's metrics on the chained trajectory.
    assert_eq!(summary["models"].as_array().map(Vec::len), Some(2), "{summary}");
    assert!(summary["models"][0]["metrics"]["chained"]["ate_m"].is_number(), "{summary}");

    let mut broken = summary.clone();
    broken["models"][0]["metrics"]["chained"]["ate_m"] = serde_json::json!(-1.0);
    assert!(!violations(&summary_schema, &broken).is_empty(), "a negative ATE must be rejected");
}
