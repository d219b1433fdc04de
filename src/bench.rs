//! Seconds per training epoch of each model on data of the study's size,
//! and, when a Python with torch and pykan is found, the same measurement
//! of the PyTorch MLP and pykan KAN from `scripts/reference/bench_reference.py`
//! in the same run, so the ratios compare like with like.
//!
//! The Python is `$KANODO_REFERENCE_PYTHON` if set, else `venv/bin/python`
//! in the crate folder (what `scripts/reference/setup.sh` creates).

use crate::models::{Architecture, KanConfig, MlpConfig};
use crate::train::{time_epochs, TrainOptions};
use anyhow::{bail, Context, Result};
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::Command;

#[derive(Debug, Clone, PartialEq)]
pub struct BenchOptions {
    /// Training windows per epoch (the study's 18,629).
    pub rows: usize,
    /// Features per window (6 x W = 60).
    pub features: usize,
    pub batch_sizes: Vec<usize>,
    /// Timed epochs per configuration, after one warm-up epoch; the median is reported.
    pub epochs: usize,
    /// Python with torch and pykan; `None` skips the reference.
    pub reference_python: Option<PathBuf>,
    /// EuRoC folders for the learned-odometry training figure; `None` skips it.
    pub euroc_dir: Option<PathBuf>,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            rows: 18_629,
            features: 60,
            batch_sizes: vec![64, 256],
            epochs: 5,
            reference_python: reference_python(),
            euroc_dir: crate::fixtures::euroc_dir(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchRow {
    /// `mlp` or `kan`; the same names in both lists.
    pub name: String,
    pub batch_size: usize,
    pub epoch_seconds: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    pub models: Vec<BenchRow>,
    /// Empty when no reference Python was found.
    pub reference: Vec<BenchRow>,
    /// Training the KAN on the standard split's training sequences, against
    /// the 60 s goal; absent without EuRoC data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub standard_split_training: Option<crate::pipeline::train::TrainingBench>,
}

impl BenchReport {
    /// Reference seconds / kanodo seconds for each configuration both ran.
    pub fn speedups(&self) -> Vec<(String, usize, f64)> {
        self.models
            .iter()
            .filter_map(|m| {
                let r = self.reference.iter().find(|r| r.name == m.name && r.batch_size == m.batch_size)?;
                Some((m.name.clone(), m.batch_size, r.epoch_seconds / m.epoch_seconds))
            })
            .collect()
    }
}

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{:<6} {:>6} {:>12} {:>12} {:>9}", "model", "batch", "kanodo [s]", "ref [s]", "speedup")?;
        for m in &self.models {
            let r = self.reference.iter().find(|r| r.name == m.name && r.batch_size == m.batch_size);
            let (rs, ratio) = match r {
                Some(r) => {
                    (format!("{:.4}", r.epoch_seconds), format!("{:.1}x", r.epoch_seconds / m.epoch_seconds))
                }
                None => ("-".into(), "-".into()),
            };
            writeln!(
                f,
                "{:<6} {:>6} {:>12.4} {:>12} {:>9}",
                m.name, m.batch_size, m.epoch_seconds, rs, ratio
            )?;
        }
        if self.reference.is_empty() {
            writeln!(f, "(no reference: set KANODO_REFERENCE_PYTHON or run scripts/reference/setup.sh)")?;
        }
        if let Some(t) = &self.standard_split_training {
            writeln!(
                f,
                "KAN on {} ({} windows, {} epochs): {:.1} s, {:.2}x the 60 s goal",
                t.sequences.join(", "),
                t.train_windows,
                t.epochs,
                t.seconds,
                t.budget_ratio
            )?;
        }
        Ok(())
    }
}

/// `$KANODO_REFERENCE_PYTHON`, else the crate's `venv/bin/python` if present.
pub fn reference_python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("KANODO_REFERENCE_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let local = Path::new(env!("CARGO_MANIFEST_DIR")).join("venv").join("bin").join("python");
    local.is_file().then_some(local)
}

pub fn run_bench(options: &BenchOptions) -> Result<BenchReport> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let x =
        Array2::<f32>::from_shape_simple_fn((options.rows, options.features), || rng.gen_range(-2.0..2.0));
    let y = Array2::<f32>::from_shape_simple_fn((options.rows, 3), || rng.gen_range(-1.0..1.0));
    let architectures = [
        Architecture::Mlp(MlpConfig { inputs: options.features, ..MlpConfig::default() }),
        Architecture::Kan(KanConfig { width: vec![options.features, 7, 5, 3], ..KanConfig::default() }),
    ];
    let mut models = Vec::new();
    for architecture in &architectures {
        for &batch_size in &options.batch_sizes {
            let mut model = architecture.build::<f32>(42)?;
            let training = TrainOptions { batch_size, ..TrainOptions::for_architecture(architecture) };
            let mut seconds = time_epochs(model.as_mut(), x.view(), y.view(), &training, options.epochs + 1);
            seconds.remove(0); // warm-up: first-touch allocations and caches
            models.push(BenchRow {
                name: architecture.name().to_string(),
                batch_size,
                epoch_seconds: median(&mut seconds),
            });
        }
    }
    let reference = match &options.reference_python {
        Some(python) => run_reference(python, options)?,
        None => Vec::new(),
    };
    let standard_split_training = match &options.euroc_dir {
        Some(dir) => crate::pipeline::train::bench_standard_training(dir)?,
        None => None,
    };
    Ok(BenchReport { models, reference, standard_split_training })
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn run_reference(python: &Path, options: &BenchOptions) -> Result<Vec<BenchRow>> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/reference/bench_reference.py");
    let batches: Vec<String> = options.batch_sizes.iter().map(|b| b.to_string()).collect();
    let output = Command::new(python)
        .arg(&script)
        .args(["--rows", &options.rows.to_string(), "--features", &options.features.to_string()])
        .args(["--epochs", &options.epochs.to_string(), "--batch-sizes"])
        .args(&batches)
        .output()
        .with_context(|| {
            format!("running reference benchmark {} with {}", script.display(), python.display())
        })?;
    if !output.status.success() {
        bail!(
            "reference benchmark {} failed ({}): {}",
            script.display(),
            output.status,
            String::from_utf8_lossy(&output.stderr).lines().last().unwrap_or("")
        );
    }
    let stdout = String::from_utf8_lossy(&output.stdout);
    serde_json::from_str(stdout.trim())
        .with_context(|| format!("reference benchmark printed unexpected output: {stdout}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_times_both_models_and_serialises_as_documented() {
        let options = BenchOptions {
            rows: 300,
            features: 12,
            batch_sizes: vec![64],
            epochs: 1,
            reference_python: None,
            euroc_dir: None,
        };
        let report = run_bench(&options).unwrap();
        let names: Vec<_> = report.models.iter().map(|m| (m.name.as_str(), m.batch_size)).collect();
        assert_eq!(names, [("mlp", 64), ("kan", 64)]);
        assert!(report.models.iter().all(|m| m.epoch_seconds > 0.0));
        let json = serde_json::to_value(&report).unwrap();
        assert_eq!(json["models"][1]["name"], "kan");
        assert!(json["models"][0]["epoch_seconds"].is_f64() && json["reference"].is_array());
        let with_ref = BenchReport {
            reference: vec![BenchRow {
                name: "kan".into(),
                batch_size: 64,
                epoch_seconds: report.models[1].epoch_seconds * 20.0,
            }],
            ..report
        };
        let speedups = with_ref.speedups();
        assert_eq!(speedups.len(), 1);
        assert!((speedups[0].2 - 20.0).abs() < 1e-9);
        assert!(with_ref.to_string().contains("20.0x"));
    }
}
