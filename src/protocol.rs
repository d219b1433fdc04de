//! The settings of a run, as one value: how a recording's windows are built
//! (alignment, rate, window, features, target, history), how the models
//! train (batch, epochs, patience, design), on which seeds, and which models.
//! Every command that trains or evaluates takes them as [`ProtocolArgs`], the
//! same flags with the same defaults; a model file carries the protocol it
//! was trained with (its `dataset` and `training` fields), from which
//! `evaluate --weights` takes it.
//!
//! A new setting is a field of [`Protocol`] (or of the [`DatasetOptions`] or
//! [`TrainOverrides`] it holds), a flag of [`ProtocolArgs`] and a row of the
//! `settings!` table; the compiler then names every match that has to say
//! what the setting is called, what its value is and how a model file
//! records it, and a test checks the table against the flags.

use crate::dataset::{Alignment, DatasetOptions, FeatureSet, Target, SUPPORTED_RATES_HZ};
use crate::models::ModelKind;
use crate::train::{self, Design, TrainOptions, TrainedModel};
use anyhow::{bail, Result};
use clap::builder::TypedValueParser as _;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// What a command line may change of the study's training options; `None`
/// keeps the study's value ([`TrainOptions::for_architecture`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TrainOverrides {
    pub batch_size: Option<usize>,
    pub max_epochs: Option<usize>,
    /// Epochs without a validation gain before training stops.
    pub patience: Option<usize>,
    pub design: Design,
    /// Train a variance head beside the velocity (`--variance-head`).
    pub variance_head: bool,
    /// λ of the KAN's sparsity penalty (`--sparsity`).
    pub sparsity: Option<f64>,
    /// Noisy copies of each training flight's windows (`--augment`, see
    /// `study::augment`); 0: none.
    #[serde(default, skip_serializing_if = "train::is_zero")]
    pub augment: u32,
}

impl TrainOverrides {
    /// `options` with these overrides applied.
    pub fn apply(&self, mut options: TrainOptions) -> TrainOptions {
        options.design = self.design;
        options.variance_nll_weight = self.variance_head.then_some(train::VARIANCE_NLL_WEIGHT);
        options.sparsity = self.sparsity;
        options.augment_copies = self.augment;
        if let Some(b) = self.batch_size {
            options.batch_size = b;
        }
        if let Some(e) = self.max_epochs {
            options.max_epochs = e;
        }
        if let Some(p) = self.patience {
            options.early_stop_patience = p;
        }
        options
    }
}

/// Every setting of a run; serialised, it is what an ablation cell's file
/// is keyed by (a stored cell is reused only for an equal protocol).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Protocol {
    /// How the windows are built (and so which model inputs and targets).
    pub dataset: DatasetOptions,
    pub training: TrainOverrides,
    /// One training (or one saved model) per seed.
    pub seeds: Vec<u64>,
    pub models: Vec<ModelKind>,
}

impl Default for Protocol {
    /// The study's protocol with kanodo's sound alignment, every model, seed 42.
    fn default() -> Self {
        Protocol {
            dataset: DatasetOptions::default(),
            training: TrainOverrides::default(),
            seeds: vec![train::STUDY_SEED],
            models: ModelKind::ALL.to_vec(),
        }
    }
}

impl Protocol {
    /// The protocol a model was trained with, as its file records it.
    pub fn of_model(model: &TrainedModel) -> Protocol {
        let t = &model.training;
        Protocol {
            dataset: model.dataset.clone(),
            training: TrainOverrides {
                batch_size: Some(t.batch_size),
                max_epochs: Some(t.max_epochs),
                patience: Some(t.early_stop_patience),
                design: t.design,
                variance_head: t.variance_nll_weight.is_some(),
                sparsity: t.sparsity,
                augment: t.augment_copies,
            },
            seeds: vec![t.seed],
            models: vec![model.model.architecture().kind()],
        }
    }

    /// Refuses `--augment` for `command`, which trains on one recording's
    /// split (or not at all): only `train` adds noisy copies of its flights.
    pub fn refuse_augmentation(&self, command: &str) -> Result<()> {
        if self.training.augment > 0 {
            bail!("{command}: --augment is not used: only kanodo train adds noisy copies of its training flights");
        }
        Ok(())
    }

    /// The one model of a command that writes one.
    pub fn one_model(&self, command: &str) -> Result<ModelKind> {
        match self.models[..] {
            [kind] => Ok(kind),
            _ => bail!("{command} writes one model: {}", ModelKind::pick_one()),
        }
    }

    /// The value of `setting` as its flag takes it.
    pub fn shown(&self, setting: Setting) -> String {
        let or_study = |value: Option<usize>, study: usize| value.unwrap_or(study).to_string();
        let d = &self.dataset;
        match setting {
            Setting::Model if self.models == ModelKind::ALL => "all".to_string(),
            Setting::Model => names(&self.models),
            Setting::Alignment => d.alignment.to_string(),
            Setting::Window => d.window.to_string(),
            Setting::Rate => d.rate_hz.to_string(),
            Setting::Features => d.features.to_string(),
            Setting::Target => d.target.to_string(),
            Setting::History => format!("{}ms", d.history_ms),
            Setting::BatchSize => or_study(self.training.batch_size, train::STUDY_BATCH_SIZE),
            Setting::MaxEpochs => or_study(self.training.max_epochs, train::STUDY_MAX_EPOCHS),
            Setting::Patience => or_study(self.training.patience, train::STUDY_PATIENCE),
            Setting::Design => self.training.design.to_string(),
            Setting::VarianceHead => self.training.variance_head.to_string(),
            Setting::Sparsity => self.training.sparsity.unwrap_or(0.0).to_string(),
            Setting::Augment => self.training.augment.to_string(),
            Setting::Seeds => names(&self.seeds),
        }
    }
}

fn names<T: std::fmt::Display>(values: &[T]) -> String {
    values.iter().map(T::to_string).collect::<Vec<_>>().join(",")
}

/// Declares [`Setting`] from one table: each setting, whether it says how
/// training goes (`training`) or what the windows and models are (`data`),
/// and the fields of [`ProtocolArgs`] that set it (clap's ids are the field
/// names; a test checks each is one). `ALL`, `TRAINING` and the ids all
/// come from the table, so a new setting is one row, and a setting cannot
/// drop out of the lists the `--weights` contradiction check reads.
macro_rules! settings {
    ($($variant:ident: $group:ident [$($id:literal),+]),+ $(,)?) => {
        /// One setting of a [`Protocol`], as the command line names it.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
        pub enum Setting {
            $($variant),+
        }

        impl Setting {
            pub const ALL: [Setting; [$(Setting::$variant),+].len()] = [$(Setting::$variant),+];

            /// How training goes, as opposed to what the windows and models are.
            pub const TRAINING: [Setting; Setting::count_training()] = {
                let mut training = [Setting::ALL[0]; Setting::count_training()];
                let (mut k, mut n) = (0, 0);
                while k < Setting::ALL.len() {
                    if Setting::ALL[k].is_training() {
                        training[n] = Setting::ALL[k];
                        n += 1;
                    }
                    k += 1;
                }
                training
            };

            const fn is_training(self) -> bool {
                match self {
                    $(Setting::$variant => settings!(@training $group)),+
                }
            }

            const fn count_training() -> usize {
                let (mut k, mut n) = (0, 0);
                while k < Setting::ALL.len() {
                    if Setting::ALL[k].is_training() {
                        n += 1;
                    }
                    k += 1;
                }
                n
            }

            /// The ids of [`ProtocolArgs`]' fields that set it.
            fn arg_ids(self) -> &'static [&'static str] {
                match self {
                    $(Setting::$variant => &[$($id),+]),+
                }
            }
        }
    };
    (@training training) => { true };
    (@training data) => { false };
}

settings! {
    Model: data ["model"],
    Alignment: data ["alignment"],
    Window: data ["window"],
    Rate: data ["rate"],
    Features: data ["features"],
    Target: data ["target"],
    History: data ["history"],
    BatchSize: training ["batch_size"],
    MaxEpochs: training ["max_epochs"],
    Patience: training ["patience"],
    Design: training ["design"],
    VarianceHead: training ["variance_head"],
    Sparsity: training ["sparsity"],
    Augment: training ["augment"],
    Seeds: data ["seed", "seeds"],
}

impl Setting {
    /// The flag, as errors name it: clap's long name of the setting's last
    /// field (`batch_size` is `--batch-size`, `seeds` is `--seeds`).
    pub fn flag(self) -> String {
        // `arg_ids` names at least one field for every setting.
        let id = self.arg_ids().last().expect("every setting has a field");
        format!("--{}", id.replace('_', "-"))
    }
}

/// `--model`: one kind, or all of them; the values are `ModelKind`'s names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelChoice {
    One(ModelKind),
    All,
}

impl clap::ValueEnum for ModelChoice {
    fn value_variants<'a>() -> &'a [Self] {
        static VARIANTS: std::sync::LazyLock<Vec<ModelChoice>> = std::sync::LazyLock::new(|| {
            ModelKind::ALL.iter().map(|&kind| ModelChoice::One(kind)).chain([ModelChoice::All]).collect()
        });
        &VARIANTS
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(match self {
            ModelChoice::One(kind) => kind.name(),
            ModelChoice::All => "all",
        }))
    }
}

/// `--history`'s default, [`crate::dataset::DEFAULT_HISTORY_MS`] as the flag spells it.
const HISTORY_DEFAULT: &str = "1s";

/// `--model` of a command that writes one model: required, and only a
/// model's name (not `all`).
pub fn one_model(arg: clap::Arg) -> clap::Arg {
    let names = ModelKind::ALL.map(|kind| kind.name());
    let parser = clap::builder::PossibleValuesParser::new(names)
        .try_map(|name| name.parse::<ModelKind>().map(ModelChoice::One));
    arg.help("The model to train (train writes one model file)")
        .required(true)
        .default_value(None::<&str>)
        .value_parser(parser)
}

/// Parses a duration such as `1s`, `1.5s` or `500ms` into milliseconds.
fn parse_history(text: &str) -> Result<u32, String> {
    let (number, scale) = if let Some(ms) = text.strip_suffix("ms") {
        (ms, 1.0)
    } else if let Some(s) = text.strip_suffix('s') {
        (s, 1000.0)
    } else {
        return Err(format!("{text:?}: give a unit, e.g. 1s or 500ms"));
    };
    let value: f64 = number.trim().parse().map_err(|_| format!("{text:?} is not a duration"))?;
    let ms = value * scale;
    if !(1.0..=60_000.0).contains(&ms) {
        return Err(format!("{text:?}: the history must be between 1 ms and 60 s"));
    }
    Ok(ms.round() as u32)
}

/// A sparsity λ: a finite number >= 0.
fn parse_sparsity(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("expected a number >= 0, e.g. 0.001, got {text:?}")),
    }
}

/// A count with a lower bound, every one refused in the same words
/// (`invalid value '0' for '--patience <N>': must be at least 1`).
pub fn at_least(min: usize) -> impl clap::builder::TypedValueParser<Value = usize> {
    move |text: &str| -> Result<usize, String> {
        let value: usize = text.trim().parse().map_err(|_| format!("{text:?} is not a whole number"))?;
        if value < min {
            return Err(format!("must be at least {min}"));
        }
        Ok(value)
    }
}

/// A sampling rate in Hz, one of [`SUPPORTED_RATES_HZ`].
pub fn parse_rate(text: &str) -> Result<u32, String> {
    let rate: u32 = text.parse().map_err(|_| format!("{text:?} is not a rate in Hz"))?;
    if SUPPORTED_RATES_HZ.contains(&rate) {
        Ok(rate)
    } else {
        Err(format!("{rate} Hz: the rates are {}", names(&SUPPORTED_RATES_HZ)))
    }
}

/// The flags of a [`Protocol`], flattened into every command that trains or
/// evaluates. Defaults are the study's (with kanodo's sound alignment).
#[derive(clap::Args, Debug, Clone)]
#[command(next_help_heading = "Protocol")]
pub struct ProtocolArgs {
    /// The models: one of them, or all (mlp then kan).
    #[arg(long, value_enum, value_name = "MODEL", default_value_t = ModelChoice::All)]
    pub model: ModelChoice,
    /// How IMU samples are matched to ground truth.
    #[arg(long, value_enum, value_name = "ALIGNMENT", default_value_t = Alignment::Sound, alias = "protocol")]
    pub alignment: Alignment,
    /// Samples per window (W).
    #[arg(long, value_name = "W", default_value_t = crate::dataset::STUDY_WINDOW, value_parser = at_least(2))]
    pub window: usize,
    /// IMU sampling rate after decimation, in Hz: 25, 50, 100 or 200.
    #[arg(long, value_name = "HZ", value_parser = parse_rate, default_value_t = crate::dataset::NATIVE_IMU_RATE_HZ)]
    pub rate: u32,
    /// What a window carries (raw is the study's input).
    #[arg(long, value_enum, value_name = "SET", default_value_t = FeatureSet::Raw)]
    pub features: FeatureSet,
    /// What the models predict (world-dp is the study's target).
    #[arg(long, value_enum, value_name = "TARGET", default_value_t = Target::WorldDp)]
    pub target: Target,
    /// Past horizon of body-history features, e.g. 1s or 500ms.
    #[arg(long, value_name = "DURATION", value_parser = parse_history, default_value = HISTORY_DEFAULT)]
    pub history: u32,
    /// Windows per training batch (the study does not say).
    #[arg(long, value_name = "N", default_value_t = train::STUDY_BATCH_SIZE, value_parser = at_least(train::MIN_BATCH_SIZE))]
    pub batch_size: usize,
    /// Most training epochs; training stops earlier after --patience epochs without a gain.
    #[arg(long, value_name = "N", default_value_t = train::STUDY_MAX_EPOCHS, value_parser = at_least(1))]
    pub max_epochs: usize,
    /// Epochs without a 1e-5 validation gain before training stops and keeps the best epoch's
    /// weights; recorded in the model file.
    #[arg(long, value_name = "N", default_value_t = train::STUDY_PATIENCE, value_parser = at_least(1))]
    pub patience: usize,
    /// What the network outputs: the target itself (the study), or the residual of the ridge
    /// baseline.
    #[arg(long, value_enum, value_name = "DESIGN", default_value_t = Design::Direct)]
    pub design: Design,
    /// Also predict each velocity's 1σ per axis (a log-variance head trained with a Gaussian
    /// likelihood beside the point loss, calibrated on the validation windows); needs
    /// --target body-velocity.
    #[arg(long)]
    pub variance_head: bool,
    /// λ of pykan's sparsity penalty on the KAN's edges (L1 of each edge's activation scale plus
    /// twice its row and column entropies, as MultKAN.fit's lamb), e.g. 0.001; KAN only.
    #[arg(long, value_name = "λ", value_parser = parse_sparsity)]
    pub sparsity: Option<f64>,
    /// Noisy copies of each training flight added to its training windows (train only): each
    /// with constant gyro and accelerometer bias offsets drawn within imu0/sensor.yaml's bias
    /// random walk over the flight's length, and white noise at its noise densities (TLIO's and
    /// AirIO's augmentation). Validation windows stay clean.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub augment: u32,
    /// Seed of the weights and the batch order.
    #[arg(long, value_name = "N", default_value_t = train::STUDY_SEED)]
    pub seed: u64,
    /// Train once per seed (e.g. 42,43,44,45,46): tables show mean ± std.
    #[arg(long, value_name = "N,N,...", value_delimiter = ',', conflicts_with = "seed")]
    pub seeds: Option<Vec<u64>>,
}

impl ProtocolArgs {
    /// The protocol these flags give, and which of them were given; `matches`
    /// are the command's own (clap's for the subcommand these were parsed from).
    pub fn requested(&self, matches: &clap::ArgMatches) -> Requested {
        let given = Setting::ALL
            .into_iter()
            .filter(|setting| {
                setting
                    .arg_ids()
                    .iter()
                    .any(|id| matches.value_source(id) == Some(clap::parser::ValueSource::CommandLine))
            })
            .collect::<BTreeSet<_>>();
        // Training values the user did not give stay the study's (None), so
        // what a run records does not depend on the flags' defaults.
        let pick = |setting: Setting, value: usize| given.contains(&setting).then_some(value);
        let protocol = Protocol {
            dataset: DatasetOptions {
                alignment: self.alignment,
                window: self.window,
                stride: 1,
                rate_hz: self.rate,
                features: self.features,
                target: self.target,
                history_ms: self.history,
            },
            training: TrainOverrides {
                batch_size: pick(Setting::BatchSize, self.batch_size),
                max_epochs: pick(Setting::MaxEpochs, self.max_epochs),
                patience: pick(Setting::Patience, self.patience),
                design: self.design,
                variance_head: self.variance_head,
                sparsity: self.sparsity,
                augment: self.augment,
            },
            seeds: self.seeds.clone().unwrap_or_else(|| vec![self.seed]),
            models: match self.model {
                ModelChoice::One(kind) => vec![kind],
                ModelChoice::All => ModelKind::ALL.to_vec(),
            },
        };
        Requested { protocol, given }
    }
}

/// A protocol from the command line, and which of its settings were given
/// there (the rest are defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct Requested {
    pub protocol: Protocol,
    pub given: BTreeSet<Setting>,
}

impl Requested {
    /// A protocol whose settings all were given (or none matter).
    pub fn exactly(protocol: Protocol) -> Requested {
        Requested { protocol, given: BTreeSet::new() }
    }

    /// An error naming the first of `settings` that was given, for a command
    /// that cannot honour them; `why` completes "`command`: `--flag` ...".
    pub fn refuse(&self, command: &str, settings: &[Setting], why: &str) -> Result<()> {
        match settings.iter().find(|s| self.given.contains(s)) {
            Some(setting) => bail!("{command}: {} {why}", setting.flag()),
            None => Ok(()),
        }
    }

    /// The protocol of the model file `path` (for several seeds, the first
    /// seed's `STEM.seedN.json`), for `command`: every window and model
    /// setting is the file's, a given flag that says otherwise is an error
    /// naming both values, and training flags are refused (nothing trains).
    pub fn from_model_file(&self, command: &str, path: &Path) -> Result<Protocol> {
        self.refuse(
            command,
            &Setting::TRAINING,
            &format!("is not used with --weights: {} is not trained again", path.display()),
        )?;
        let seeds = &self.protocol.seeds;
        let first = seeded_path(path, seeds[0], seeds.len());
        let model = TrainedModel::load(&first)?;
        let mut stored = Protocol::of_model(&model);
        // Several seeds name several files; one seed is the file's own.
        let compared = Setting::ALL.into_iter().filter(|s| *s != Setting::Seeds || seeds.len() == 1);
        for setting in compared.filter(|s| self.given.contains(s)) {
            let (asked, recorded) = (self.protocol.shown(setting), stored.shown(setting));
            if asked != recorded {
                bail!(
                    "{command}: {flag} {asked} contradicts {}, trained with {flag} {recorded} (leave the flag out to use the file's)",
                    first.display(),
                    flag = setting.flag()
                );
            }
        }
        stored.seeds = seeds.clone();
        if !self.given.contains(&Setting::Seeds) {
            stored.seeds = vec![model.training.seed];
        }
        Ok(stored)
    }
}

/// The one naming rule of the model files a run writes from `path`:
/// `.<model>` goes before `.json` when `model` is given (a run writing
/// several models, or a name kanodo makes from a recording), `.seed<N>`
/// when `seed` is (a run training several seeds): `kan.json`,
/// `V1_01_easy.kan.json`, `V1_01_easy.kan.seed43.json`.
pub fn model_file_path(path: &Path, model: Option<ModelKind>, seed: Option<u64>) -> PathBuf {
    if model.is_none() && seed.is_none() {
        return path.to_path_buf();
    }
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let model = model.map(|kind| format!(".{kind}")).unwrap_or_default();
    let seed = seed.map(|seed| format!(".seed{seed}")).unwrap_or_default();
    path.with_file_name(format!("{stem}{model}{seed}.json"))
}

/// The model file of one seed of one model: `path` itself for a single
/// seed, else `<stem>.seed<N>.json` beside it (what `train --seeds` writes).
pub fn seeded_path(path: &Path, seed: u64, seeds: usize) -> PathBuf {
    if seeds <= 1 {
        return path.to_path_buf();
    }
    model_file_path(path, None, Some(seed))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::Architecture;

    #[test]
    fn the_history_flags_default_is_the_datasets() {
        assert_eq!(parse_history(HISTORY_DEFAULT), Ok(crate::dataset::DEFAULT_HISTORY_MS));
    }

    #[test]
    fn overrides_change_only_what_they_name() {
        let study = TrainOptions::for_architecture(&Architecture::study(ModelKind::Kan, 60));
        let none = TrainOverrides::default();
        assert_eq!(none.apply(study.clone()), study);
        let some = TrainOverrides {
            batch_size: Some(7),
            max_epochs: Some(3),
            patience: Some(2),
            design: Design::LinearResidual,
            variance_head: true,
            sparsity: Some(0.01),
            augment: 2,
        };
        let changed = some.apply(study.clone());
        assert_eq!(
            (changed.batch_size, changed.max_epochs, changed.early_stop_patience, changed.design),
            (7, 3, 2, Design::LinearResidual)
        );
        assert_eq!(
            TrainOptions {
                batch_size: 7,
                max_epochs: 3,
                early_stop_patience: 2,
                design: Design::LinearResidual,
                variance_nll_weight: Some(train::VARIANCE_NLL_WEIGHT),
                sparsity: Some(0.01),
                augment_copies: 2,
                ..study
            },
            changed
        );
    }

    /// Every setting's flag is a long option clap really has.
    #[test]
    fn each_setting_names_a_flag_of_the_protocol_args() {
        use clap::Args;
        let command = ProtocolArgs::augment_args(clap::Command::new("kanodo"));
        let longs: Vec<String> =
            command.get_arguments().filter_map(|a| a.get_long().map(|l| format!("--{l}"))).collect();
        for setting in Setting::ALL {
            assert!(longs.contains(&setting.flag()), "{setting:?}: {} among {longs:?}", setting.flag());
        }
        // Every field of the protocol's arguments is some setting's, once.
        let mut ids: Vec<&str> = Setting::ALL.iter().flat_map(|s| s.arg_ids().iter().copied()).collect();
        ids.sort_unstable();
        let mut fields: Vec<&str> = command.get_arguments().map(|a| a.get_id().as_str()).collect();
        fields.sort_unstable();
        assert_eq!(ids, fields, "the settings table against ProtocolArgs' fields");
        assert_eq!(
            Setting::TRAINING,
            [
                Setting::BatchSize,
                Setting::MaxEpochs,
                Setting::Patience,
                Setting::Design,
                Setting::VarianceHead,
                Setting::Sparsity,
                Setting::Augment
            ]
        );
        assert_eq!(Setting::Alignment.flag(), "--alignment");
        assert_eq!(Setting::BatchSize.flag(), "--batch-size");
    }

    #[test]
    fn one_seed_keeps_the_path_and_several_get_their_own_files() {
        let path = Path::new("dir/kan.json");
        assert_eq!(seeded_path(path, 42, 1), path);
        assert_eq!(seeded_path(path, 43, 5), Path::new("dir/kan.seed43.json"));
        let run = Path::new("dir/V1_01_easy.mcap");
        assert_eq!(model_file_path(run, Some(ModelKind::Kan), None), Path::new("dir/V1_01_easy.kan.json"));
        assert_eq!(
            model_file_path(run, Some(ModelKind::Mlp), Some(43)),
            Path::new("dir/V1_01_easy.mlp.seed43.json")
        );
    }
}
