//! The kanodo command line: parse flags, call into `kanodo::pipeline`, print
//! errors once with their context chain, pick the exit code.

use anyhow::Context as _;
use clap::{CommandFactory as _, FromArgMatches as _, Parser, Subcommand};
use kanodo::bench::{run_bench, BenchOptions};
use kanodo::fusion::{FilterInit, GyroInput, HeldGyroBias, ImuNoiseModel, VelocityNoise};
use kanodo::ingest::{IngestOptions, Selection, Stream, StreamChoice, TimeBound};
use kanodo::pipeline::ablate::{ablate, ablate_shard, merge, AblateOptions, Shard};
use kanodo::pipeline::convert::{convert, ConvertOptions};
use kanodo::pipeline::crosseval::{crosseval, CrossEvalOptions};
use kanodo::pipeline::demo::{run_demo, DemoOptions};
use kanodo::pipeline::evaluate::{evaluate, EvalSplit, EvaluateOptions};
use kanodo::pipeline::export::{export, ExportOptions};
use kanodo::pipeline::odometry::{odometry, OdometryCommand};
use kanodo::pipeline::prune::{prune, PruneOptions};
use kanodo::pipeline::study_report::{report, ReportOptions};
use kanodo::pipeline::train::{cross_validate, train_command, TrainCommandOptions};
use kanodo::protocol::{at_least, ProtocolArgs, Requested};
use kanodo::results::evaluated_summary;
use kanodo::study::fuse::{self, FuseOptions};
use kanodo::study::models::ModelSource;
use kanodo::study::prune::{KeepInputs, Pruning};
use kanodo::train::SelectionRule;
use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

/// What `kanodo --help` ends with: the environment a command reads.
const ENVIRONMENT: &str = "\
Environment:
  KANODO_FIXTURES  Folder of the bundled EuRoC sequences that demo and bench unpack [default: the
                   clone's fixtures/euroc, where the binary was built]
  EUROC_DIR        Folder of unpacked EuRoC sequences (MH_01_easy/mav0, ...) for bench's standard-split
                   training [default: ../shared/data/euroc beside the clone, when present]
  KANODO_REFERENCE_PYTHON
                   The Python with pykan and PyTorch that bench times beside kanodo [default: the
                   clone's venv/bin/python, when present]";

#[derive(Parser)]
#[command(
    name = "kanodo",
    version,
    about = "EuRoC to MCAP, MLP and KAN inertial odometry, results back in the MCAP",
    after_help = ENVIRONMENT
)]
struct Cli {
    /// No progress bars.
    #[arg(long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

/// `--no-wait`, on the commands that write (and so lock) a file.
#[derive(clap::Args)]
struct WaitArgs {
    /// Fail at once, instead of waiting, when another kanodo is writing the same file.
    #[arg(long)]
    no_wait: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Convert a EuRoC MAV recording (official ASL zip, extracted folder, or ROS 1 bag) into an indexed MCAP.
    Convert {
        /// The recording: `V1_01_easy.zip`, a folder holding `mav0/`, or `V1_01_easy.bag`.
        input: PathBuf,
        /// The MCAP file to write (replaced atomically when complete).
        output: PathBuf,
        /// Ground truth to use instead of (or where missing) state_groundtruth_estimate0: a TUM file or a EuRoC CSV.
        #[arg(long, value_name = "FILE")]
        groundtruth: Option<PathBuf>,
        /// The sensor.yaml files to use (a bag has none): a folder holding `mav0/`, or `mav0/` itself.
        #[arg(long, value_name = "DIR")]
        calibration: Option<PathBuf>,
        /// Skip rows holding NaN or infinite values (counted in the final line) instead of failing.
        #[arg(long)]
        skip_bad_rows: bool,
        /// Only these streams (comma-separated): imu, groundtruth, vicon, leica, cam0, cam1 [default: every one].
        #[arg(long, value_delimiter = ',', value_name = "STREAMS", conflicts_with = "no_images")]
        streams: Option<Vec<Stream>>,
        /// Every stream but the cameras.
        #[arg(long)]
        no_images: bool,
        /// Keep samples at or after this time: `12.5s` or `500ms` after the first sample, or
        /// `@1403715273262142976`, an absolute log time in nanoseconds.
        #[arg(long, value_name = "TIME", allow_hyphen_values = true)]
        start: Option<TimeBound>,
        /// Keep samples before this time: `12.5s` or `500ms` after the first sample, or
        /// `@1403715273262142976`, an absolute log time in nanoseconds.
        #[arg(long, value_name = "TIME", allow_hyphen_values = true)]
        end: Option<TimeBound>,
        #[command(flatten)]
        wait: WaitArgs,
    },
    /// Print what an MCAP file holds: channels, schemas, counts, time range, metadata, attachments.
    Info {
        /// Any MCAP file (read only).
        file: PathBuf,
    },
    /// Train (or load) models on a converted recording, predict dp, measure drift beside the
    /// baselines, and write everything back into the MCAP.
    #[command(mut_arg("augment", |a| a.hide(true)))]
    Evaluate(EvaluateArgs),
    /// A trajectory from the IMU alone: the model (the one inside kanodo, or --weights) fused with
    /// the IMU by the error-state EKF over the whole recording, written into the MCAP; where the
    /// file has ground truth, it only judges (ATE, RTE, tilt beside zero motion and the IMU alone).
    Odometry(OdometryArgs),
    /// Train one model on the windows of several recordings (one scaler, fitted on them) and save it.
    #[command(mut_arg("model", kanodo::protocol::one_model))]
    Train(TrainArgs),
    /// Train and evaluate every (sampling rate, window, model) cell, with baselines; resumable per
    /// cell, and shardable across machines (`--shard K/N`, then `--merge`).
    #[command(
        mut_arg("rate", |a| a.hide(true)),
        mut_arg("window", |a| a.hide(true)),
        mut_arg("variance_head", |a| a.hide(true)),
        mut_arg("sparsity", |a| a.hide(true)),
        mut_arg("augment", |a| a.hide(true))
    )]
    Ablate(AblateArgs),
    /// Train on one recording and evaluate zero-shot on others with its scalers.
    #[command(mut_arg("augment", |a| a.hide(true)))]
    Crosseval(CrossEvalArgs),
    /// Keep a trained KAN's most important inputs (pykan's attribution scores on its training
    /// windows), drop the others' edges, and retrain it briefly on the same files.
    Prune(PruneArgs),
    /// Figures (SVG and PNG) and report.md from what an evaluated MCAP holds.
    Report {
        /// A file `kanodo evaluate` has annotated (read only).
        file: PathBuf,
        /// Folder for report.md and the figures (created if missing).
        #[arg(long, value_name = "DIR", default_value = "report")]
        out: PathBuf,
        #[command(flatten)]
        wait: WaitArgs,
    },
    /// Write an evaluated file's chained trajectories as TUM files (for evo) and its dp per window as CSV.
    #[command(group(clap::ArgGroup::new("outputs").args(["tum", "csv"]).required(true).multiple(true)))]
    Export {
        /// A file `kanodo evaluate` has annotated (read only).
        file: PathBuf,
        /// Folder for groundtruth.tum and one <predictor>.tum per model and baseline.
        #[arg(long, value_name = "DIR")]
        tum: Option<PathBuf>,
        /// Folder for train.csv, val.csv and test.csv: window end time, true dp, each predictor's dp.
        #[arg(long, value_name = "DIR")]
        csv: Option<PathBuf>,
        #[command(flatten)]
        wait: WaitArgs,
    },
    /// Print the evaluation summary stored in an MCAP (the study's Table 2 layout).
    Summary {
        /// A file `kanodo evaluate` has annotated (read only).
        file: PathBuf,
        /// Machine-readable JSON instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// The whole pipeline on the bundled real V1_01_easy: convert, evaluate mlp and kan, summary.
    #[command(after_help = ENVIRONMENT, mut_arg("augment", |a| a.hide(true)))]
    Demo {
        /// Folder for the unpacked recording, the MCAP and the models.
        #[arg(long, value_name = "DIR", default_value = "demo-out")]
        out: PathBuf,
        #[command(flatten)]
        wait: WaitArgs,
        #[command(flatten)]
        protocol: ProtocolArgs,
    },
    /// Seconds per training epoch of each model at the study's size, beside PyTorch/pykan when
    /// available, and convert and evaluate end to end on the bundled V1_01_easy.
    #[command(after_help = ENVIRONMENT)]
    Bench {
        /// Print JSON: {"models": [...], "reference": [...], "commands": [...]}.
        #[arg(long)]
        json: bool,
        /// Timed epochs per configuration (median reported).
        #[arg(long, value_name = "N", default_value_t = 5, value_parser = at_least(1))]
        epochs: usize,
        /// Cap on the training epochs of the timed end-to-end evaluate [default: full training].
        #[arg(long, value_name = "N", value_parser = at_least(1))]
        max_epochs: Option<usize>,
    },
}

#[derive(clap::Args)]
struct AblateArgs {
    /// A file written by `kanodo convert`; the ablation is stored in it when the grid is complete.
    file: PathBuf,
    /// The grid's sampling rates in Hz (comma-separated; 25, 50, 100, 200).
    #[arg(long, value_name = "HZ,...", value_delimiter = ',', default_value = "25,50,100,200",
          value_parser = kanodo::protocol::parse_rate)]
    rates: Vec<u32>,
    /// The grid's window sizes W in samples (comma-separated).
    #[arg(long, value_name = "W,...", value_delimiter = ',', default_value = "5,10,20,50",
          value_parser = kanodo::protocol::at_least(2))]
    windows: Vec<usize>,
    /// Results folder: one file per finished cell, the result JSON and heat maps [default: FILE's
    /// stem + .ablation beside it].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Run only the K-th of N shares of the cells into the results folder (1 <= K <= N), leaving
    /// FILE alone; `--merge` writes the results once every shard is done.
    #[arg(long, value_name = "K/N", conflicts_with = "merge")]
    shard: Option<Shard>,
    /// Write the table, heat maps and FILE's copy of the ablation from the cells the shards stored
    /// in DIR (grid and settings come from DIR/grid.json).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["rates", "windows", "out"])]
    merge: Option<PathBuf>,
    /// Print the JSON instead of the table.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    wait: WaitArgs,
    #[command(flatten)]
    protocol: ProtocolArgs,
}

#[derive(clap::Args)]
struct CrossEvalArgs {
    /// The recording the models train on (its own test split is the first block of the table).
    #[arg(long, value_name = "FILE")]
    train: PathBuf,
    /// The recordings the trained models are tested on zero-shot (each annotated in place).
    #[arg(long, value_name = "FILE", num_args = 1.., required = true)]
    test: Vec<PathBuf>,
    /// Folder for the trained model files, <train stem>.<model>.json [default: beside --train].
    #[arg(long, value_name = "DIR", alias = "model-dir")]
    out: Option<PathBuf>,
    /// Remove a test file's results of other models made on other windows, which evaluate
    /// otherwise refuses to do.
    #[arg(long)]
    replace: bool,
    #[command(flatten)]
    wait: WaitArgs,
    #[command(flatten)]
    protocol: ProtocolArgs,
}

#[derive(clap::Args)]
struct TrainArgs {
    /// The training recordings (files written by `kanodo convert`).
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// The model file to write (with several --seeds: STEM.seedN.json beside it).
    #[arg(long, value_name = "MODEL.json", alias = "out", required_unless_present = "cross_validate")]
    model_out: Option<PathBuf>,
    /// Held-out validation flights, never trained on, that select the epoch (comma-separated or
    /// repeated) [default: the last 20% of each training file's windows].
    #[arg(long = "val-sequences", visible_alias = "val", value_delimiter = ',', value_name = "FILE")]
    val: Vec<PathBuf>,
    /// Select on K folds of whole training flights: each fold is held out in turn, trained on the
    /// others and early-stopped on it (K = the number of files: leave one flight out). Prints each
    /// fold's held-out MSE beside the ridge's; with --model-out, the folds then make the model
    /// (--fold-rule), so selection costs no training flight.
    #[arg(long, value_name = "K", conflicts_with = "val", value_parser = at_least(2))]
    cross_validate: Option<usize>,
    /// What the folds of --cross-validate make of --model-out.
    #[arg(long, value_name = "RULE", default_value_t)]
    fold_rule: SelectionRule,
    #[command(flatten)]
    wait: WaitArgs,
    #[command(flatten)]
    protocol: ProtocolArgs,
}

#[derive(clap::Args)]
struct PruneArgs {
    /// The KAN model file to prune (written by `kanodo train`).
    model: PathBuf,
    /// The training recordings the model was trained on, to score and retrain on.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// The pruned model file to write.
    #[arg(long, value_name = "PRUNED.json", alias = "out")]
    model_out: PathBuf,
    /// Held-out validation flights, as given to `kanodo train` [default: the last 20% of each
    /// training file's windows].
    #[arg(long = "val-sequences", value_delimiter = ',', value_name = "FILE")]
    val: Vec<PathBuf>,
    /// Inputs to keep, the highest scored.
    #[arg(long, default_value_t = 16, value_parser = at_least(1))]
    inputs: usize,
    /// Keep the inputs scored at least this instead of a count, as pykan's
    /// prune_input(threshold) (its default is 1e-2).
    #[arg(long, value_name = "SCORE", conflicts_with = "inputs")]
    input_threshold: Option<f64>,
    /// Also prune every edge of every layer scored below this, as pykan's prune_edge(threshold)
    /// (its default is 3e-2) [default: no edge is pruned].
    #[arg(long, value_name = "SCORE")]
    edge_threshold: Option<f64>,
    /// Epochs of retraining after pruning; the best on validation is kept.
    #[arg(long, default_value_t = 5, value_parser = at_least(1))]
    epochs: usize,
    #[command(flatten)]
    wait: WaitArgs,
}

impl PruneArgs {
    fn options(self, quiet: bool) -> PruneOptions {
        let pruning = Pruning {
            model: self.model,
            inputs: self.files,
            val: self.val,
            keep: match self.input_threshold {
                Some(score) => KeepInputs::ScoredAbove(score),
                None => KeepInputs::Count(self.inputs),
            },
            edge_threshold: self.edge_threshold,
            epochs: self.epochs,
            quiet,
        };
        PruneOptions { pruning, model_out: self.model_out }
    }
}

#[derive(clap::Args)]
struct EvaluateArgs {
    /// A file written by `kanodo convert`, or any MCAP with an IMU and a ground-truth pose
    /// topic (see --imu, --truth); updated in place unless --mcap-out is given.
    file: PathBuf,
    /// The IMU topic (sensor_msgs/msg/Imu in CDR, or JSON with angular_velocity and
    /// linear_acceleration), when the file has several or is not kanodo's.
    #[arg(long, value_name = "TOPIC")]
    imu: Option<String>,
    /// The ground-truth pose topic (geometry_msgs/msg/PoseStamped, TransformStamped,
    /// tf2_msgs/msg/TFMessage, nav_msgs/msg/Odometry, foxglove.PoseInFrame, FrameTransform or
    /// FrameTransforms), when the file has several or is not kanodo's.
    #[arg(long, value_name = "TOPIC")]
    truth: Option<String>,
    /// The child frame whose poses are the truth, on a topic of transforms that holds several.
    #[arg(long, value_name = "FRAME")]
    truth_frame: Option<String>,
    /// The IMU's pose in the body frame, in place of the file's /tf_static: x,y,z in m, then the
    /// quaternion qx,qy,qz,qw.
    #[arg(long, value_name = "X,Y,Z,QX,QY,QZ,QW", allow_hyphen_values = true)]
    imu_to_body: Option<kanodo::log::ImuToBody>,
    /// Apply a saved model instead of training (zero-shot). Its model, window, rate, alignment,
    /// features, target and history come from the file: a flag that says otherwise is an error.
    #[arg(long, value_name = "MODEL.json")]
    weights: Option<PathBuf>,
    /// Also write the trained model file here (with several models: STEM.<model>.json beside it;
    /// with several --seeds: STEM[.<model>].seedN.json).
    #[arg(long, value_name = "MODEL.json", alias = "save-model")]
    model_out: Option<PathBuf>,
    /// Which windows are tested: the study's test split, or the whole file (with --weights).
    #[arg(long, value_enum, default_value_t = SplitArg::Test)]
    split: SplitArg,
    /// Write the annotated MCAP here instead of updating FILE.
    #[arg(long, value_name = "FILE", alias = "out")]
    mcap_out: Option<PathBuf>,
    /// Also fuse each model's body velocity with the IMU in an error-state EKF that carries its
    /// own attitude (fed to the network), with no ground truth after the start; adds the
    /// rows <model>_ekf and imu_ekf (the IMU alone in the same filter). Needs --target
    /// body-velocity.
    #[arg(long, value_enum)]
    fuse: Option<FuseArg>,
    /// How the filter starts: from the true state at the first test sample; from rest (the
    /// recording's first second still; roll and pitch from the accelerometer, yaw 0, velocity 0);
    /// or auto (the network's first velocity and the first second's gravity direction, yaw 0).
    /// rest and auto need --split all. [default: truth]
    #[arg(long, value_name = "INIT", value_parser = evaluate_init(), requires = "fuse")]
    init: Option<FilterInit>,
    /// The IMU noise model, in place of the file's imu0/sensor.yaml: gyroscope and
    /// accelerometer noise densities, then their random walks (Kalibr's units).
    #[arg(long, value_name = "G,A,GW,AW", value_parser = fuse::parse_imu_noise, requires = "fuse")]
    imu_noise: Option<ImuNoiseModel>,
    /// The velocity updates' measurement variance: the model's validation error per axis
    /// (times its error's autocorrelation), or its variance head's σ² for each prediction
    /// (times the same). [default: head where the model has a variance head, else validation]
    #[arg(long, value_enum, requires = "fuse")]
    velocity_noise: Option<VelocityNoise>,
    /// The gyro the filter integrates: raw, or corrected by the model's calibration (a 3x3
    /// scale-and-misalignment matrix and a bias fitted on its training flights' ground-truth
    /// attitude). [default: calibrated where the model has a calibration, else raw]
    #[arg(long, value_enum, requires = "fuse")]
    gyro: Option<GyroInput>,
    /// The gyro-bias axes (body x, y, z) the velocity updates leave at the start's value: none
    /// (the standard filter), z, or xyz; a held axis keeps its uncertainty in the filter.
    /// [default: xyz, the choice of folds of the training flights (docs/FILTER.md)]
    #[arg(long, value_enum, value_name = "AXES", requires = "fuse")]
    hold_gyro_bias: Option<HeldGyroBias>,
    /// Remove the file's results of models not evaluated now when they were made on other
    /// windows (another --window, --rate, ...), which evaluate otherwise refuses to do.
    #[arg(long)]
    replace: bool,
    #[command(flatten)]
    wait: WaitArgs,
    #[command(flatten)]
    protocol: ProtocolArgs,
}

/// `evaluate --init`: the starts that need no values of their own.
fn evaluate_init() -> impl clap::builder::TypedValueParser<Value = FilterInit> {
    use clap::builder::TypedValueParser as _;
    let names = [FilterInit::Truth, FilterInit::Rest, FilterInit::Auto].map(FilterInit::name);
    clap::builder::PossibleValuesParser::new(names).try_map(|name| name.parse::<FilterInit>())
}

#[derive(clap::Args)]
struct OdometryArgs {
    /// An MCAP with an IMU: a file written by `kanodo convert` (with or without ground truth), a
    /// ROS 2 recording (sensor_msgs/msg/Imu) or a Foxglove one (JSON IMU; see --imu); updated in
    /// place unless --mcap-out is given.
    file: PathBuf,
    /// The model file (a body-velocity model from `kanodo train`) [default: the model inside kanodo,
    /// trained on EuRoC's training flights: models/euroc-imu0.json].
    #[arg(long, value_name = "MODEL.json")]
    weights: Option<PathBuf>,
    /// How the filter starts: auto (the network's first velocity and the first second's gravity
    /// direction, yaw 0), rest (the first second still), or velocity=VX,VY,VZ,roll=DEG,pitch=DEG
    /// (the body velocity in m/s and the attitude, yaw 0).
    #[arg(long, value_name = "INIT", default_value = "auto", allow_hyphen_values = true)]
    init: kanodo::study::odometry::StartChoice,
    /// The IMU noise model, in place of the file's imu0/sensor.yaml: gyroscope and
    /// accelerometer noise densities, then their random walks (Kalibr's units).
    #[arg(long, value_name = "G,A,GW,AW", value_parser = fuse::parse_imu_noise)]
    imu_noise: Option<ImuNoiseModel>,
    /// The gyro the filter integrates: raw, or corrected by the model's calibration.
    /// [default: calibrated where the model has a calibration, else raw]
    #[arg(long, value_enum)]
    gyro: Option<GyroInput>,
    /// The gyro-bias axes (body x, y, z) the velocity updates leave at the start's value: none,
    /// z, or xyz.
    #[arg(long, value_enum, value_name = "AXES", default_value_t = kanodo::fusion::run::DEFAULT_HELD_GYRO_BIAS)]
    hold_gyro_bias: HeldGyroBias,
    /// The IMU topic, when the file has several or is not kanodo's.
    #[arg(long, value_name = "TOPIC")]
    imu: Option<String>,
    /// The ground-truth pose topic that judges the estimate, when the file has several.
    #[arg(long, value_name = "TOPIC")]
    truth: Option<String>,
    /// The child frame whose poses are the truth, on a topic of transforms that holds several.
    #[arg(long, value_name = "FRAME")]
    truth_frame: Option<String>,
    /// The IMU's pose in the body frame, in place of the file's /tf_static: x,y,z in m, then the
    /// quaternion qx,qy,qz,qw (an IMU whose axes differ from the body's).
    #[arg(long, value_name = "X,Y,Z,QX,QY,QZ,QW", allow_hyphen_values = true)]
    imu_to_body: Option<kanodo::log::ImuToBody>,
    /// Write the annotated MCAP here instead of updating FILE.
    #[arg(long, value_name = "FILE")]
    mcap_out: Option<PathBuf>,
    #[command(flatten)]
    wait: WaitArgs,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum SplitArg {
    /// The study's chronological split; models train on the rest of the file.
    Test,
    /// The whole file is the test sequence (needs --weights).
    All,
}

/// The filters `--fuse` can run.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum FuseArg {
    /// The 15-state error-state EKF (AirIO's filter).
    Ekf,
}

impl EvaluateArgs {
    fn options(self, requested: &Requested, quiet: bool) -> anyhow::Result<EvaluateOptions> {
        let protocol = match &self.weights {
            Some(path) => requested.from_model_file("evaluate", path)?,
            None => requested.protocol.clone(),
        };
        Ok(EvaluateOptions {
            protocol,
            split: match self.split {
                SplitArg::Test => EvalSplit::Test,
                SplitArg::All => EvalSplit::All,
            },
            source: match self.weights {
                Some(path) => ModelSource::Load(path),
                None => ModelSource::Train,
            },
            input: self.file,
            output: self.mcap_out,
            model_out: self.model_out,
            fuse: self.fuse.map(|FuseArg::Ekf| FuseOptions {
                init: self.init.unwrap_or(FilterInit::Truth),
                imu_noise: self.imu_noise,
                velocity_noise: self.velocity_noise,
                gyro: self.gyro,
                hold_gyro_bias: self.hold_gyro_bias.unwrap_or(kanodo::fusion::run::DEFAULT_HELD_GYRO_BIAS),
            }),
            topics: kanodo::log::InputTopics {
                imu: self.imu,
                truth: self.truth,
                truth_frame: self.truth_frame,
                imu_to_body: self.imu_to_body,
            },
            replace: self.replace,
            quiet,
        })
    }
}

impl Command {
    /// Whether a write should fail at once when another kanodo holds the file.
    fn no_wait(&self) -> bool {
        match self {
            Command::Convert { wait, .. }
            | Command::Report { wait, .. }
            | Command::Export { wait, .. }
            | Command::Demo { wait, .. }
            | Command::Evaluate(EvaluateArgs { wait, .. })
            | Command::Odometry(OdometryArgs { wait, .. })
            | Command::Train(TrainArgs { wait, .. })
            | Command::Prune(PruneArgs { wait, .. })
            | Command::Ablate(AblateArgs { wait, .. })
            | Command::Crosseval(CrossEvalArgs { wait, .. }) => wait.no_wait,
            Command::Info { .. } | Command::Summary { .. } | Command::Bench { .. } => false,
        }
    }
}

/// Runs the command `cli` holds; `matches` are the subcommand's, which say
/// which protocol flags were given.
fn run(cli: Cli, matches: &clap::ArgMatches) -> anyhow::Result<()> {
    kanodo::interrupt::install_handler();
    kanodo::atomic::fail_writes_past_size_limit();
    kanodo::atomic::set_wait_for_other_writers(!cli.command.no_wait());
    match cli.command {
        Command::Convert {
            input,
            output,
            groundtruth,
            calibration,
            skip_bad_rows,
            streams,
            no_images,
            start,
            end,
            wait: _,
        } => {
            let streams = match (no_images, streams) {
                (true, _) => StreamChoice::WithoutImages,
                (false, Some(streams)) => StreamChoice::Only(streams),
                (false, None) => StreamChoice::Every,
            };
            let opts = ConvertOptions {
                input,
                output,
                ingest: IngestOptions { ground_truth: groundtruth, skip_bad_rows, calibration },
                selection: Selection { streams, start, end },
                quiet: cli.quiet,
            };
            emit(&convert(&opts)?.line)?;
        }
        Command::Info { file } => {
            let info = kanodo::log::info(&file)?;
            emit(&info.without_candidates_under(&kanodo::results::layout::results_prefix()).to_string())?
        }
        Command::Evaluate(args) => {
            let requested = args.protocol.requested(matches);
            emit(&evaluate(&args.options(&requested, cli.quiet)?)?.table())?
        }
        Command::Odometry(args) => {
            let opts = OdometryCommand {
                input: args.file,
                output: args.mcap_out,
                weights: args.weights,
                init: args.init.init,
                given: args.init.given,
                imu_noise: args.imu_noise,
                gyro: args.gyro,
                hold_gyro_bias: args.hold_gyro_bias,
                topics: kanodo::log::InputTopics {
                    imu: args.imu,
                    truth: args.truth,
                    truth_frame: args.truth_frame,
                    imu_to_body: args.imu_to_body,
                },
            };
            emit(&odometry(&opts)?.table())?;
        }
        Command::Train(args) => run_train(args, matches, cli.quiet)?,
        Command::Ablate(args) => run_ablate(args, matches, cli.quiet)?,
        Command::Prune(args) => {
            let opts = args.options(cli.quiet);
            emit(&prune(&opts)?.table(&opts.model_out))?;
        }
        Command::Crosseval(args) => {
            let opts = CrossEvalOptions {
                train: args.train,
                tests: args.test,
                model_dir: args.out,
                protocol: args.protocol.requested(matches).protocol,
                replace: args.replace,
                quiet: cli.quiet,
            };
            emit(&crosseval(&opts)?.table())?;
        }
        Command::Report { file, out, wait: _ } => {
            let written = report(&ReportOptions { input: file, out_dir: out })?;
            emit(&format!("wrote {} and {} figures", written.markdown.display(), written.figures.len()))?;
        }
        Command::Export { file, tum, csv, wait: _ } => {
            let written = export(&ExportOptions { input: file, tum_dir: tum, csv_dir: csv })?;
            let names: Vec<String> = written.files.iter().map(|f| f.display().to_string()).collect();
            emit(&format!("wrote {}", names.join(", ")))?;
        }
        Command::Summary { file, json } => {
            let summary = evaluated_summary(&file)?;
            if json {
                emit(&serde_json::to_string_pretty(&summary)?)?;
            } else {
                emit(&summary.table())?;
            }
        }
        Command::Demo { out, protocol, wait: _ } => {
            let opts = DemoOptions { out, protocol: protocol.requested(matches).protocol, quiet: cli.quiet };
            emit(&run_demo(&opts)?)?;
        }
        Command::Bench { json, epochs, max_epochs } => {
            let report = run_bench(&BenchOptions {
                epochs,
                kanodo_binary: Some(std::env::current_exe().context("locating the kanodo binary")?),
                evaluate_max_epochs: max_epochs,
                ..BenchOptions::default()
            })?;
            if json {
                emit(&serde_json::to_string_pretty(&report)?)?;
            } else {
                emit(&report.to_string())?;
            }
        }
    }
    Ok(())
}

/// `kanodo train`: one model file per seed, or the folds' figures.
fn run_train(args: TrainArgs, matches: &clap::ArgMatches, quiet: bool) -> anyhow::Result<()> {
    let opts = TrainCommandOptions {
        inputs: args.files,
        val: args.val,
        protocol: args.protocol.requested(matches).protocol,
        // Absent only with --cross-validate (clap enforces it).
        out: args.model_out,
        fold_rule: args.fold_rule,
        quiet,
    };
    match args.cross_validate {
        Some(folds) => emit(&cross_validate(&opts, folds)?.table())?,
        None => emit(&train_command(&opts)?.table())?,
    }
    Ok(())
}

/// `kanodo ablate`: the whole grid, one shard of it, or the merge of the shards.
fn run_ablate(args: AblateArgs, matches: &clap::ArgMatches, quiet: bool) -> anyhow::Result<()> {
    let requested = args.protocol.requested(matches);
    kanodo::pipeline::ablate::refuse_unused_settings(&requested, args.merge.is_some())?;
    let opts = AblateOptions {
        input: args.file.clone(),
        rates: args.rates,
        windows: args.windows,
        protocol: requested.protocol.clone(),
        out_dir: args.out,
        quiet,
    };
    let ablation = match (&args.merge, args.shard) {
        (Some(dir), _) => merge(dir, &args.file)?,
        (None, Some(shard)) => ablate_shard(&opts, shard)?,
        (None, None) => ablate(&opts)?,
    };
    emit(&if args.json { serde_json::to_string_pretty(&ablation)? } else { ablation.table() })?;
    Ok(())
}

/// Prints `text` with one trailing newline; a closed stdout is an error the
/// caller maps to a quiet exit (println! would panic instead).
fn emit(text: &str) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_all(text.trim_end_matches('\n').as_bytes())?;
    out.write_all(b"\n")?;
    out.flush()
}

/// Exit status of a command line clap refuses (a usage error).
const USAGE_ERROR: u8 = 2;

/// Every error on one line with kanodo's prefix: clap's usage errors
/// (exit 2) as kanodo's own failed runs (exit 1).
fn usage_error(err: &clap::Error) -> ExitCode {
    use clap::error::ErrorKind;
    if matches!(
        err.kind(),
        ErrorKind::DisplayHelp
            | ErrorKind::DisplayVersion
            | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
    ) {
        err.exit();
    }
    // clap's message comes first, up to a blank line; its usage and tips
    // follow, and `--help` says the rest.
    let rendered = err.render().to_string();
    let message: Vec<&str> = rendered.lines().map(str::trim).take_while(|line| !line.is_empty()).collect();
    let message = message.join(" ");
    let message = message.strip_prefix("error: ").unwrap_or(&message);
    eprintln!("kanodo: error: {message} (see --help)");
    ExitCode::from(USAGE_ERROR)
}

fn main() -> ExitCode {
    let matches = match Cli::command().try_get_matches() {
        Ok(matches) => matches,
        Err(err) => return usage_error(&err),
    };
    let cli = match Cli::from_arg_matches(&matches) {
        Ok(cli) => cli,
        Err(err) => return usage_error(&err),
    };
    let command_matches = matches.subcommand().map_or(&matches, |(_, sub)| sub);
    match run(cli, command_matches) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            // A closed pipe (`kanodo info x | head`) is the reader's choice, not a failure.
            if err.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) {
                return ExitCode::SUCCESS;
            }
            eprintln!("kanodo: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every visible argument of `command` and its subcommands with no help
    /// text, as `kanodo <subcommand> --<flag>`.
    fn undocumented(command: &clap::Command, path: &str, out: &mut Vec<String>) {
        for arg in command.get_arguments().filter(|a| !a.is_hide_set()) {
            let documented = arg.get_help().is_some_and(|h| !h.to_string().trim().is_empty());
            if !documented {
                let name = arg.get_long().map_or_else(|| format!("<{}>", arg.get_id()), |l| format!("--{l}"));
                out.push(format!("{path} {name}"));
            }
        }
        for sub in command.get_subcommands().filter(|s| s.get_name() != "help") {
            if sub.get_about().is_none() {
                out.push(format!("{path} {} (no about)", sub.get_name()));
            }
            undocumented(sub, &format!("{path} {}", sub.get_name()), out);
        }
    }

    #[test]
    fn every_option_and_argument_has_help_text() {
        let mut command = Cli::command();
        command.build();
        let mut missing = Vec::new();
        undocumented(&command, "kanodo", &mut missing);
        assert!(missing.is_empty(), "no help text: {missing:?}");
    }

    #[test]
    fn the_checker_finds_an_option_without_help() {
        let command = clap::Command::new("x")
            .arg(clap::Arg::new("documented").long("documented").help("Does this."))
            .subcommand(
                clap::Command::new("sub").about("A command.").arg(clap::Arg::new("bare").long("bare")),
            );
        let mut missing = Vec::new();
        undocumented(&command, "x", &mut missing);
        assert_eq!(missing, ["x sub --bare"]);
    }

    #[test]
    fn defaults_are_shown_by_clap_not_written_as_prose() {
        let mut command = Cli::command();
        command.build();
        let mut prose = Vec::new();
        for sub in command.get_subcommands() {
            for arg in sub.get_arguments() {
                let help = arg.get_help().map(|h| h.to_string()).unwrap_or_default().to_lowercase();
                // An option whose default clap could show says it in clap's form or not at all.
                if help.contains("(default") || help.starts_with("default") {
                    prose.push(format!("{} --{}", sub.get_name(), arg.get_id()));
                }
            }
        }
        assert!(prose.is_empty(), "defaults in prose: {prose:?}");
    }

    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn only_commands_that_write_take_no_wait() {
        let command = Cli::command();
        let takes = |name: &str| {
            command.find_subcommand(name).is_some_and(|s| s.get_arguments().any(|a| a.get_id() == "no_wait"))
        };
        for reader in ["info", "summary"] {
            assert!(!takes(reader), "{reader} never locks a file");
        }
        for writer in
            ["convert", "evaluate", "odometry", "train", "ablate", "crosseval", "report", "export", "demo"]
        {
            assert!(takes(writer), "{writer} writes files");
        }
    }
}
