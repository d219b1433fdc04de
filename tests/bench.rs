//! `kanodo bench --json` through the binary: the `models` array keeps its
//! layout, and the whole commands on the bundled V1_01_easy are timed.

use serde_json::Value;
use std::process::Command;

#[test]
fn bench_json_keeps_models_and_adds_convert_and_evaluate_end_to_end() {
    let out = Command::new(env!("CARGO_BIN_EXE_kanodo"))
        .args(["bench", "--json", "--epochs", "1", "--max-epochs", "1"])
        .env_remove("KANODO_REFERENCE_PYTHON")
        .output()
        .expect("the kanodo binary runs");
    assert!(out.status.success(), "bench failed: {}", String::from_utf8_lossy(&out.stderr));
    let json: Value = serde_json::from_slice(&out.stdout).unwrap();
    let models = json["models"].as_array().unwrap();
    let configs: Vec<(&str, u64)> =
        models.iter().map(|m| (m["name"].as_str().unwrap(), m["batch_size"].as_u64().unwrap())).collect();
    assert_eq!(configs, [("mlp", 64), ("mlp", 256), ("kan", 64), ("kan", 256)]);
    for m in models {
        let keys: Vec<&String> = m.as_object().unwrap().keys().collect();
        assert_eq!(keys, ["batch_size", "epoch_seconds", "name"], "a models row changed layout");
        assert!(m["epoch_seconds"].as_f64().unwrap() > 0.0);
    }
    let commands = json["commands"].as_array().unwrap();
    let names: Vec<&str> = commands.iter().map(|c| c["command"].as_str().unwrap()).collect();
    assert_eq!(names, ["convert", "evaluate"]);
    for c in commands {
        assert_eq!(c["recording"], "V1_01_easy");
        assert!(c["seconds"].as_f64().unwrap() > 0.0, "{c}");
        // Any real process holds at least a few MB; a zeroed rusage would not.
        assert!(c["peak_rss_mb"].as_f64().unwrap() > 2.0, "{c}");
    }
    let convert = &commands[0];
    // The bundled V1_01_easy's IMU and ground truth CSVs are several MB.
    assert!(convert["input_mb"].as_f64().unwrap() > 1.0, "{convert}");
    let throughput = convert["throughput_mb_s"].as_f64().unwrap();
    let expected = convert["input_mb"].as_f64().unwrap() / convert["seconds"].as_f64().unwrap();
    assert!((throughput - expected).abs() < 1e-9 * expected, "{convert}");
    assert!(commands[1].get("throughput_mb_s").is_none());
    // The KAN epoch's FLOP rate against the reference product's, both measured.
    let arithmetic = &json["arithmetic"];
    assert_eq!(arithmetic["batch_size"], 64);
    for key in ["reference_gflops", "kan_epoch_gflop", "kan_gflops", "fraction"] {
        assert!(arithmetic[key].as_f64().unwrap() > 0.0, "{arithmetic}");
    }
}
