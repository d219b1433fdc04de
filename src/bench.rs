//! Seconds per training epoch of each model on data of the study's size,
//! and, when a Python with torch and pykan is found, the same measurement
//! of the PyTorch MLP and pykan KAN from `scripts/reference/bench_reference.py`
//! in the same run, so the ratios compare like with like.
//!
//! The Python is `$KANODO_REFERENCE_PYTHON` if set, else `venv/bin/python`
//! in the crate folder (what `scripts/reference/setup.sh` creates).
//!
//! Beside the epochs, whole commands on the bundled V1_01_easy, each run as
//! a child process of the kanodo binary and timed with its peak resident
//! memory: `convert` (with its throughput) and `evaluate` end to end. A
//! command added to the pipeline gets a [`TimedCommand`] variant.

use crate::dataset::{self, DatasetOptions, SplitPlan, Target};
use crate::fusion::{FilterInit, FusionSettings};
use crate::models::{Architecture, KanConfig, MlpConfig, ModelKind};
use crate::protocol::TrainOverrides;
use crate::study::fuse::{run_over, Trust};
use crate::study::models::train_model;
use crate::study::pooled::pooled_parts;
use crate::study::prepare::fit_baselines;
use crate::train::{time_epochs, TrainOptions, TrainingSet, STUDY_SEED};
use anyhow::{bail, Context, Result};
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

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
    /// The kanodo binary whose commands are timed end to end; `None` skips them.
    pub kanodo_binary: Option<PathBuf>,
    /// Cap on the training epochs of the timed `evaluate` (`None`: full training).
    pub evaluate_max_epochs: Option<usize>,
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
            kanodo_binary: None,
            evaluate_max_epochs: None,
            euroc_dir: crate::fixtures::euroc_dir(),
        }
    }
}

/// The commands timed end to end, in the order they run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimedCommand {
    /// `kanodo convert` of the bundled recording (IMU and ground truth).
    Convert,
    /// `kanodo evaluate --model all` on the converted file: train both
    /// models, predict, baselines, annotate the file.
    Evaluate,
}

/// One command run as a child process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandRow {
    pub command: TimedCommand,
    pub recording: String,
    /// Wall-clock seconds of the whole process.
    pub seconds: f64,
    /// Peak resident memory of the process.
    pub peak_rss_mb: f64,
    /// Bytes read, for commands whose speed is a throughput (convert).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_mb: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub throughput_mb_s: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchRow {
    /// `mlp` or `kan`; the same names in both lists.
    pub name: String,
    pub batch_size: usize,
    pub epoch_seconds: f64,
}

/// The machine's reference FLOP rate and the KAN epoch's share of it, in
/// the same run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArithmeticRate {
    /// f32 GFLOP/s of a square matrix product through ndarray's
    /// `general_mat_mul` on the calling thread: the products and the thread
    /// a KAN training pass runs on (median of its timed repeats).
    pub reference_gflops: f64,
    /// Side of the reference product's matrices.
    pub reference_size: usize,
    /// The KAN epoch the fraction is of (the smallest batch size benched).
    pub batch_size: usize,
    /// Dense-formulation FLOPs of that epoch (`KanConfig::training_flops_per_sample`
    /// times the rows), in GFLOP.
    pub kan_epoch_gflop: f64,
    pub kan_gflops: f64,
    /// kan_gflops / reference_gflops.
    pub fraction: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    pub models: Vec<BenchRow>,
    /// Empty when no reference Python was found.
    pub reference: Vec<BenchRow>,
    /// Whole commands on the bundled recording; empty when not run.
    #[serde(default)]
    pub commands: Vec<CommandRow>,
    /// Training the KAN on the standard split's training sequences, against
    /// the 60 s goal; absent without EuRoC data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub standard_split_training: Option<TrainingBench>,
    /// The KAN epoch against the machine's matrix-product rate.
    pub arithmetic: ArithmeticRate,
    /// The KAN-fused error-state EKF over a whole bundled sequence, against the 1 s goal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub filter: Option<FilterBench>,
    /// `kanodo odometry`'s network and filter over the whole bundled
    /// V1_01_easy with the embedded model, against the 0.3 s goal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub odometry: Option<OdometryBench>,
    /// The epoch goals this run measured, met or missed (`BenchReport::speed_goals`).
    #[serde(default)]
    pub goals: Vec<GoalRow>,
}

/// Odometry's cost, the part that a live stream would pay per sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OdometryBench {
    pub sequence: String,
    /// IMU samples propagated and the seconds of recording they span.
    pub samples: usize,
    pub recording_seconds: f64,
    /// Velocity updates, each one network evaluation and one EKF update.
    pub updates: usize,
    /// The fastest of `ODOMETRY_RUNS` runs (network, filter and the IMU
    /// alone beside it; reading and writing the file excluded).
    pub seconds: f64,
    /// `seconds` per update: the latency a live 200 Hz stream pays every
    /// 50 ms, its 9 propagations included \[ms\].
    pub per_update_ms: f64,
    /// Recording seconds per second of compute.
    pub real_time_factor: f64,
    /// `seconds` over the 0.3 s goal.
    pub budget_ratio: f64,
}

/// The goal for odometry over V1_01_easy \[s\]: 500x real time.
const ODOMETRY_BUDGET_S: f64 = 0.3;
/// Timed runs of odometry; the fastest is reported.
const ODOMETRY_RUNS: usize = 3;

/// Times `kanodo odometry`'s estimate over the bundled V1_01_easy with the
/// embedded model and an auto start, as the command runs it.
pub fn bench_odometry() -> Result<OdometryBench> {
    use crate::study::odometry::{estimate, OdometryOptions};
    let dir = tempfile::tempdir().context("creating a folder for the odometry benchmark")?;
    let sequence = crate::pipeline::demo::DEMO_SEQUENCE;
    let folder = crate::fixtures::materialize(sequence, dir.path())?;
    let (recording, _) = crate::ingest::open(&folder, &crate::ingest::IngestOptions::default())?;
    let mut model = crate::train::TrainedModel::embedded()?;
    let series = crate::dataset::imu_only(&recording.imu, &model.dataset)?;
    let options = OdometryOptions {
        init: crate::fusion::FilterInit::Auto,
        given: None,
        noise: crate::fusion::ekf::EUROC_NOISE,
        gyro: None,
        hold_gyro_bias: crate::fusion::run::DEFAULT_HELD_GYRO_BIAS,
    };
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..ODOMETRY_RUNS {
        let started = std::time::Instant::now();
        let run = estimate(&series, &mut model, &options)?;
        best = best.min(started.elapsed().as_secs_f64());
        last = Some(run);
    }
    // ODOMETRY_RUNS is at least one.
    let run = last.context("no odometry run")?.run;
    let samples = series.samples.len() - run.first;
    let recording_seconds =
        (series.samples[series.samples.len() - 1].t_ns - series.samples[run.first].t_ns) as f64 * 1e-9;
    Ok(OdometryBench {
        sequence: sequence.to_string(),
        samples,
        recording_seconds,
        updates: run.updates.len(),
        seconds: best,
        per_update_ms: 1e3 * best / run.updates.len().max(1) as f64,
        real_time_factor: recording_seconds / best,
        budget_ratio: best / ODOMETRY_BUDGET_S,
    })
}

/// The batch size the epoch goals are stated at.
const GOAL_BATCH: usize = 64;

/// The epoch speed goals, each a ratio taken within one run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpeedGoal {
    /// pykan's epoch / kanodo's KAN epoch at batch 64: at least 40.
    KanEpochVsPykan,
    /// PyTorch's epoch / kanodo's MLP epoch at batch 64: at least 5.
    MlpEpochVsPytorch,
    /// The KAN epoch's FLOP rate / the reference product's: at least 0.3.
    KanFlopFraction,
}

impl SpeedGoal {
    fn target(self) -> f64 {
        match self {
            SpeedGoal::KanEpochVsPykan => 40.0,
            SpeedGoal::MlpEpochVsPytorch => 5.0,
            SpeedGoal::KanFlopFraction => 0.3,
        }
    }

    fn describe(self) -> &'static str {
        match self {
            SpeedGoal::KanEpochVsPykan => "KAN epoch at batch 64, times faster than pykan's",
            SpeedGoal::MlpEpochVsPytorch => "MLP epoch at batch 64, times faster than PyTorch's",
            SpeedGoal::KanFlopFraction => "KAN epoch's share of the reference FLOP rate",
        }
    }
}

/// One goal as measured: `measured / target` says by how much it is met
/// (>= 1) or missed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalRow {
    pub goal: SpeedGoal,
    pub measured: f64,
    pub target: f64,
    pub met: bool,
}

impl GoalRow {
    fn new(goal: SpeedGoal, measured: f64) -> GoalRow {
        GoalRow { goal, measured, target: goal.target(), met: measured >= goal.target() }
    }
}

impl BenchReport {
    /// The goals this report has the figures for: the FLOP share always,
    /// the ratios where the reference ran at batch 64.
    pub fn speed_goals(&self) -> Vec<GoalRow> {
        let ratio = |kind: ModelKind| {
            self.speedups()
                .into_iter()
                .find(|(n, b, _)| n == kind.name() && *b == GOAL_BATCH)
                .map(|(_, _, r)| r)
        };
        let mut goals = Vec::new();
        if let Some(r) = ratio(ModelKind::Kan) {
            goals.push(GoalRow::new(SpeedGoal::KanEpochVsPykan, r));
        }
        if let Some(r) = ratio(ModelKind::Mlp) {
            goals.push(GoalRow::new(SpeedGoal::MlpEpochVsPytorch, r));
        }
        goals.push(GoalRow::new(SpeedGoal::KanFlopFraction, self.arithmetic.fraction));
        goals
    }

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
        let a = &self.arithmetic;
        writeln!(
            f,
            "KAN epoch at batch {}: {:.3} GFLOP in {:.1} GFLOP/s, {:.1}% of the {:.1} GFLOP/s of an f32 {n}x{n}x{n} product",
            a.batch_size,
            a.kan_epoch_gflop,
            a.kan_gflops,
            100.0 * a.fraction,
            a.reference_gflops,
            n = a.reference_size
        )?;
        for g in &self.goals {
            let verdict = if g.met { "met" } else { "missed" };
            writeln!(
                f,
                "goal: {} {:.3} against >= {}: {verdict} ({:.2} of the goal)",
                g.goal.describe(),
                g.measured,
                g.target,
                g.measured / g.target
            )?;
        }
        if !self.commands.is_empty() {
            writeln!(
                f,
                "\n{:<9} {:<11} {:>9} {:>9} {:>10}",
                "command", "recording", "seconds", "peak MB", "MB/s"
            )?;
        }
        for c in &self.commands {
            let throughput = c.throughput_mb_s.map_or("-".to_string(), |t| format!("{t:.0}"));
            let name = serde_json::to_value(c.command).ok().and_then(|v| v.as_str().map(str::to_string));
            writeln!(
                f,
                "{:<9} {:<11} {:>9.3} {:>9.1} {:>10}",
                name.unwrap_or_default(),
                c.recording,
                c.seconds,
                c.peak_rss_mb,
                throughput
            )?;
        }
        if let Some(t) = &self.filter {
            writeln!(
                f,
                "EKF with the KAN over all of {} ({} samples, {} updates): {:.3} s, {:.2}x the 1 s goal",
                t.sequence, t.samples, t.updates, t.seconds, t.budget_ratio
            )?;
        }
        if let Some(t) = &self.odometry {
            writeln!(
                f,
                "odometry (embedded KAN + EKF) over all of {} ({} samples, {:.1} s, {} updates): {:.3} s, {:.3} ms per update, {:.0}x real time, {:.2}x the 0.3 s goal",
                t.sequence, t.samples, t.recording_seconds, t.updates, t.seconds, t.per_update_ms, t.real_time_factor, t.budget_ratio
            )?;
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
    let mut arithmetic = None;
    for architecture in &architectures {
        for &batch_size in &options.batch_sizes {
            let mut model = architecture.build::<f32>(42)?;
            let training = TrainOptions { batch_size, ..TrainOptions::for_architecture(architecture) };
            let mut seconds = time_epochs(model.as_mut(), x.view(), y.view(), &training, options.epochs + 1);
            seconds.remove(0); // warm-up: first-touch allocations and caches
            let epoch_seconds = median(&mut seconds);
            if let (Architecture::Kan(config), None) = (architecture, &arithmetic) {
                let kan_epoch_gflop = config.training_flops_per_sample() * options.rows as f64 / 1e9;
                arithmetic = Some((batch_size, kan_epoch_gflop, kan_epoch_gflop / epoch_seconds));
            }
            models.push(BenchRow { name: architecture.name().to_string(), batch_size, epoch_seconds });
        }
    }
    let (batch_size, kan_epoch_gflop, kan_gflops) =
        arithmetic.context("bench needs at least one batch size")?;
    let reference_gflops = matrix_product_gflops(REFERENCE_SIZE);
    let arithmetic = ArithmeticRate {
        reference_gflops,
        reference_size: REFERENCE_SIZE,
        batch_size,
        kan_epoch_gflop,
        kan_gflops,
        fraction: kan_gflops / reference_gflops,
    };
    let reference = match &options.reference_python {
        Some(python) => run_reference(python, options)?,
        None => Vec::new(),
    };
    let commands = match &options.kanodo_binary {
        Some(binary) => time_commands(binary, options.evaluate_max_epochs)?,
        None => Vec::new(),
    };
    let standard_split_training = match &options.euroc_dir {
        Some(dir) => bench_standard_training(dir)?,
        None => None,
    };
    let filter = Some(bench_filter()?);
    let odometry = Some(bench_odometry()?);
    let mut report = BenchReport {
        models,
        reference,
        commands,
        standard_split_training,
        arithmetic,
        filter,
        odometry,
        goals: Vec::new(),
    };
    report.goals = report.speed_goals();
    Ok(report)
}

/// Side of the reference product: 3 x 256 KB of f32 fits the L2 caches of
/// current x86 cores, so this is the rate of the kernel, not of memory.
const REFERENCE_SIZE: usize = 256;

/// Median f32 GFLOP/s of 9 timed `n x n x n` products (after one warm-up)
/// through ndarray's `general_mat_mul` on the calling thread.
fn matrix_product_gflops(n: usize) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let a = Array2::<f32>::from_shape_simple_fn((n, n), || rng.gen_range(-1.0..1.0));
    let b = Array2::<f32>::from_shape_simple_fn((n, n), || rng.gen_range(-1.0..1.0));
    let mut c = Array2::<f32>::zeros((n, n));
    let flops = 2.0 * (n * n * n) as f64;
    let mut rates: Vec<f64> = (0..10)
        .map(|_| {
            let started = Instant::now();
            ndarray::linalg::general_mat_mul(1.0, &a, &b, 0.0, &mut c);
            flops / started.elapsed().as_secs_f64() / 1e9
        })
        .skip(1)
        .collect();
    median(&mut rates)
}

/// The bundled recording the commands run on.
const COMMAND_RECORDING: &str = "V1_01_easy";

/// Runs `convert`, then `evaluate`, of the bundled recording in a temporary folder.
fn time_commands(binary: &Path, evaluate_max_epochs: Option<usize>) -> Result<Vec<CommandRow>> {
    let dir = tempfile::tempdir().context("creating a folder for the timed commands")?;
    let sequence = crate::fixtures::materialize(COMMAND_RECORDING, dir.path())?;
    let input_bytes = folder_bytes(&sequence)?;
    let mcap = dir.path().join(format!("{COMMAND_RECORDING}.mcap"));
    let mut convert = Command::new(binary);
    convert.args(["--quiet", "convert"]).arg(&sequence).arg(&mcap);
    convert.arg("--groundtruth").arg(sequence.join("groundtruth.tum"));
    let (seconds, peak_rss_mb) = run_measured(&mut convert)?;
    let input_mb = input_bytes as f64 / 1e6;
    let mut rows = vec![CommandRow {
        command: TimedCommand::Convert,
        recording: COMMAND_RECORDING.into(),
        seconds,
        peak_rss_mb,
        input_mb: Some(input_mb),
        throughput_mb_s: Some(input_mb / seconds),
    }];
    let mut evaluate = Command::new(binary);
    evaluate.args(["--quiet", "evaluate", "--model", "all"]).arg(&mcap);
    if let Some(epochs) = evaluate_max_epochs {
        evaluate.args(["--max-epochs", &epochs.to_string()]);
    }
    let (seconds, peak_rss_mb) = run_measured(&mut evaluate)?;
    rows.push(CommandRow {
        command: TimedCommand::Evaluate,
        recording: COMMAND_RECORDING.into(),
        seconds,
        peak_rss_mb,
        input_mb: None,
        throughput_mb_s: None,
    });
    Ok(rows)
}

fn folder_bytes(dir: &Path) -> Result<u64> {
    let mut total = 0;
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let entry = entry?;
        let meta = entry.metadata()?;
        total += if meta.is_dir() { folder_bytes(&entry.path())? } else { meta.len() };
    }
    Ok(total)
}

/// Runs a command to its end: (wall seconds, its own peak RSS in MB, from
/// `wait4`, which reports the resources of exactly that child).
fn run_measured(command: &mut Command) -> Result<(f64, f64)> {
    let started = Instant::now();
    // stderr is the user's: a failing command says why there.
    let child = command
        .stdout(std::process::Stdio::null())
        .spawn()
        .with_context(|| format!("starting {command:?}"))?;
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: wait4 writes only into the two out-parameters we own; `pid` is
    // our unreaped child (the Child handle is never waited on).
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let waited = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    let seconds = started.elapsed().as_secs_f64();
    if waited != pid {
        bail!("waiting for {command:?}: {}", std::io::Error::last_os_error());
    }
    if !(libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0) {
        bail!("{command:?} failed (its message is above)");
    }
    // Linux reports ru_maxrss in KiB.
    Ok((seconds, usage.ru_maxrss as f64 / 1024.0))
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

// The stage benchmarks: training on the standard split and the filter over
// a whole recording, set up here from the stages' own functions.

/// The standard EuRoC split's training sequences (Brossard et al. 2020).
pub const STANDARD_TRAIN_SEQUENCES: [&str; 6] =
    ["MH_01_easy", "MH_03_medium", "MH_05_difficult", "V1_02_medium", "V2_01_easy", "V2_03_difficult"];
/// Epochs `scripts/standard_split.sh` trains for by default.
pub const STANDARD_MAX_EPOCHS: usize = 30;
/// The goal for training the KAN on every training sequence, in s.
pub const TRAINING_BUDGET_S: f64 = 60.0;

/// What `kanodo bench` reports for training the KAN on the standard split.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainingBench {
    pub sequences: Vec<String>,
    pub train_windows: usize,
    pub epochs: usize,
    /// Wall time of the training (scalers, linear baseline, epochs) in s.
    pub seconds: f64,
    /// `seconds / TRAINING_BUDGET_S`: below 1 meets the goal.
    pub budget_ratio: f64,
}

/// Trains the KAN (body-history, body-velocity, `STANDARD_MAX_EPOCHS`) on the
/// standard split's training sequences found as EuRoC folders in
/// `data_dir`; `None` when none is there.
pub fn bench_standard_training(data_dir: &Path) -> Result<Option<TrainingBench>> {
    let options = DatasetOptions {
        features: crate::dataset::FeatureSet::BodyHistory,
        target: crate::dataset::Target::BodyVelocity,
        ..DatasetOptions::default()
    };
    let mut sequences = Vec::new();
    let mut parts = Vec::new();
    for name in STANDARD_TRAIN_SEQUENCES {
        let folder = data_dir.join(name);
        if !folder.join("mav0").is_dir() {
            continue;
        }
        let tum = folder.join("groundtruth.tum");
        let ingest = crate::ingest::IngestOptions {
            ground_truth: tum.is_file().then_some(tum),
            skip_bad_rows: false,
            calibration: None,
        };
        let (recording, _) = crate::ingest::open(&folder, &ingest)?;
        let data =
            dataset::build_split(&recording.imu, &recording.ground_truth, &options, SplitPlan::TrainWithTail)
                .with_context(|| format!("building windows from {}", folder.display()))?;
        sequences.push(name.to_string());
        parts.push((data.aligned, data.train, data.val));
    }
    if parts.is_empty() {
        return Ok(None);
    }
    let started = std::time::Instant::now();
    let (scalers, train, val) = pooled_parts(&parts, &options)?;
    let data =
        TrainingSet { train: &train, val: Some(&val), scalers: &scalers, window: options.window, base: None };
    let baselines = fit_baselines(data)?;
    // `scripts/standard_split.sh`'s defaults.
    let overrides = TrainOverrides { max_epochs: Some(STANDARD_MAX_EPOCHS), ..TrainOverrides::default() };
    let model = train_model(ModelKind::Kan, data, &options, overrides, &baselines, STUDY_SEED, true)?;
    let seconds = started.elapsed().as_secs_f64();
    Ok(Some(TrainingBench {
        sequences,
        train_windows: train.len(),
        epochs: model.report.epochs_run,
        seconds,
        budget_ratio: seconds / TRAINING_BUDGET_S,
    }))
}

/// The filter on a whole recording, timed: `kanodo bench`'s figure.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FilterBench {
    pub sequence: String,
    /// IMU samples propagated.
    pub samples: usize,
    /// Velocity updates, each one network evaluation.
    pub updates: usize,
    pub seconds: f64,
    /// `seconds` over the 1 s goal.
    pub budget_ratio: f64,
}

/// The goal for the filter over a whole sequence \[s\].
const FILTER_BUDGET_S: f64 = 1.0;
/// The bundled sequence the filter is timed on.
const FILTER_BENCH_SEQUENCE: &str = "V1_01_easy";

/// Times the KAN-fused filter over all of the bundled V1_01_easy. The KAN is
/// trained for one epoch on the same file first: its weights do not change
/// the cost, which is the propagation, the updates and one network
/// evaluation per update.
pub fn bench_filter() -> Result<FilterBench> {
    let dir = tempfile::tempdir().context("creating a folder for the filter benchmark")?;
    let folder = crate::fixtures::materialize(FILTER_BENCH_SEQUENCE, dir.path())?;
    let tum = folder.join("groundtruth.tum");
    let ingest = crate::ingest::IngestOptions { ground_truth: Some(tum), ..Default::default() };
    let (recording, _) = crate::ingest::open(&folder, &ingest)?;
    let options = DatasetOptions {
        features: crate::dataset::FeatureSet::BodyHistory,
        target: Target::BodyVelocity,
        ..DatasetOptions::default()
    };
    let data =
        dataset::build_split(&recording.imu, &recording.ground_truth, &options, SplitPlan::TrainWithTail)?;
    let training = TrainingSet::of(&data)?;
    let baselines = fit_baselines(training)?;
    let overrides = TrainOverrides { max_epochs: Some(1), ..TrainOverrides::default() };
    let mut model = train_model(ModelKind::Kan, training, &options, overrides, &baselines, STUDY_SEED, true)?;
    let mse = model.report.val_velocity_mse.context("a velocity model records its validation error")?;
    let settings = FusionSettings {
        init: FilterInit::Truth,
        noise: crate::fusion::ekf::EUROC_NOISE,
        gyro_bias_prior: None,
        gyro_calibration: None,
        hold_gyro_bias: crate::fusion::run::DEFAULT_HELD_GYRO_BIAS,
    };
    let started = std::time::Instant::now();
    let (run, _) = run_over(&data, &data.train, &settings, Some((&mut model, Trust::Constant(mse))), None)?;
    let seconds = started.elapsed().as_secs_f64();
    Ok(FilterBench {
        sequence: FILTER_BENCH_SEQUENCE.to_string(),
        samples: run.states.len(),
        updates: run.updates.len(),
        seconds,
        budget_ratio: seconds / FILTER_BUDGET_S,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_training_bench_needs_euroc_folders() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(bench_standard_training(dir.path()).unwrap(), None);
    }

    #[test]
    fn bench_times_both_models_and_serialises_as_documented() {
        let options = BenchOptions {
            rows: 300,
            features: 12,
            batch_sizes: vec![64],
            epochs: 1,
            reference_python: None,
            kanodo_binary: None,
            evaluate_max_epochs: None,
            euroc_dir: None,
        };
        let report = run_bench(&options).unwrap();
        let names: Vec<_> = report.models.iter().map(|m| (m.name.as_str(), m.batch_size)).collect();
        assert_eq!(names, [("mlp", 64), ("kan", 64)]);
        assert!(report.models.iter().all(|m| m.epoch_seconds > 0.0));
        let json = serde_json::to_value(&report).unwrap();
        assert_eq!(json["models"][1]["name"], "kan");
        assert!(json["models"][0]["epoch_seconds"].is_f64() && json["reference"].is_array());
        assert_eq!(json["commands"], serde_json::json!([]), "no binary given, no commands timed");
        // The filter over the bundled V1_01_easy: one update every 10 of its ~28,500 samples.
        let filter = report.filter.as_ref().unwrap();
        assert!(filter.samples > 28_000 && filter.updates > 2_800 && filter.seconds > 0.0, "{filter:?}");
        assert!(report.to_string().contains("EKF with the KAN over all of V1_01_easy"));
        // Odometry over the same recording: one update every 10 of its 28,921 samples from its first velocity.
        let odometry = report.odometry.as_ref().unwrap();
        assert_eq!((odometry.samples, odometry.updates), (28_921, 2_892), "{odometry:?}");
        assert!((odometry.per_update_ms - 1e3 * odometry.seconds / 2_892.0).abs() < 1e-9);
        assert!((odometry.real_time_factor * odometry.seconds - odometry.recording_seconds).abs() < 1e-6);
        assert!(report.to_string().contains("odometry (embedded KAN + EKF) over all of V1_01_easy"));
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
        let a = &with_ref.arithmetic;
        assert_eq!((a.batch_size, a.reference_size), (64, 256));
        // [12, 7, 5, 3]: 12*9*7*2*2 + 7*9*5*2*3 + 5*9*3*2*3 = 3,024 + 1,890 + 810 FLOPs a row.
        assert!((a.kan_epoch_gflop - 5_724.0 * 300.0 / 1e9).abs() < 1e-12, "{a:?}");
        assert!((a.kan_gflops - a.kan_epoch_gflop / with_ref.models[1].epoch_seconds).abs() < 1e-9);
        assert!(a.reference_gflops > 0.0 && (a.fraction - a.kan_gflops / a.reference_gflops).abs() < 1e-12);
        assert!(with_ref.to_string().contains("GFLOP/s of an f32 256x256x256 product"));
        // Without a reference only the FLOP share is judged; with pykan 20x slower, 20 < 40 is a miss.
        assert_eq!(json["goals"][0]["goal"], "kan_flop_fraction");
        let goals = with_ref.speed_goals();
        assert_eq!(goals[0].goal, SpeedGoal::KanEpochVsPykan);
        assert!((goals[0].measured - 20.0).abs() < 1e-9 && !goals[0].met && goals[0].target == 40.0);
        assert_eq!(goals.len(), 2, "no MLP reference, no MLP goal");
        let twice = BenchReport { goals, ..with_ref };
        assert!(twice.to_string().contains("against >= 40: missed (0.50 of the goal)"), "{twice}");
    }
}
