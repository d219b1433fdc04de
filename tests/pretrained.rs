//! The model inside the binary is what `scripts/pretrain.sh` trains from
//! the EuRoC training flights: regenerated from `../shared/data/euroc`, it
//! equals `models/euroc-imu0.json` in every weight and number, the training
//! seconds (a wall-clock time) aside.

mod common;

use std::path::Path;

/// The committed model, the path the binary embeds.
const COMMITTED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/euroc-imu0.json");

/// `value` without the fields that measure time rather than the model.
fn without_timings(mut value: serde_json::Value) -> serde_json::Value {
    value["report"].as_object_mut().expect("a model file has a report").remove("seconds");
    value
}

#[test]
fn the_embedded_model_is_what_the_pretraining_script_trains() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/euroc");
    if !data.join("MH_01_easy/mav0").is_dir() {
        return common::skipped(&format!(
            "{} is missing, so the embedded model was not retrained and compared (run the tests beside ../shared)",
            data.display()
        ));
    }
    let work = tempfile::tempdir().unwrap();
    let out = work.path().join("euroc-imu0.json");
    let status = std::process::Command::new("bash")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/pretrain.sh"))
        .arg(&data)
        .arg(&out)
        .env("KANODO", env!("CARGO_BIN_EXE_kanodo"))
        .env("WORK", work.path().join("flights"))
        .status()
        .unwrap();
    assert!(status.success(), "scripts/pretrain.sh failed");
    let read = |path: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    };
    let (fresh, committed) = (read(&out), read(Path::new(COMMITTED)));
    assert!(
        without_timings(fresh) == without_timings(committed),
        "scripts/pretrain.sh trained another model than models/euroc-imu0.json: run it again and commit the result"
    );
}

#[test]
fn the_embedded_model_adds_under_a_megabyte() {
    let bytes = std::fs::metadata(COMMITTED).unwrap().len();
    assert!(bytes < 1_000_000, "models/euroc-imu0.json is {bytes} bytes");
}
