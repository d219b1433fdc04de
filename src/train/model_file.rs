//! A trained model as one JSON file: architecture, every tensor (weights,
//! knots, running statistics), scalers, window settings, training options
//! and the training report. Schema: `schemas/model.schema.json`.

use super::{predict_with_sigma, Design, SelectionRule, TrainOptions, TrainReport};
use crate::atomic;
use crate::dataset::{DatasetOptions, Scaler, Scalers, SplitPrediction, SplitWindows, CHANNELS};
use crate::models::{Architecture, Model, ModelKind, NamedTensor, Ridge};
use crate::recording::RecordingId;
use anyhow::{bail, ensure, Context, Result};
use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The model `kanodo odometry` runs without `--weights`.
const EMBEDDED_MODEL: &str = include_str!("../../models/euroc-imu0.json");
/// Where it lives in the repository, as errors name it.
pub const EMBEDDED_MODEL_PATH: &str = "models/euroc-imu0.json";

/// Bumped whenever the file layout changes incompatibly.
pub const MODEL_FORMAT_VERSION: u32 = 1;
const FORMAT_NAME: &str = "kanodo-model";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParameterCounts {
    /// Values that receive a gradient.
    pub trainable: usize,
    /// pykan's `sum(p.numel() for p in model.parameters())`, KAN only.
    pub pykan_equivalent: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ModelFile {
    format: String,
    format_version: u32,
    architecture: Architecture,
    parameter_counts: ParameterCounts,
    tensors: Vec<NamedTensor>,
    feature_scaler: Scaler,
    target_scaler: Scaler,
    dataset: DatasetOptions,
    training: TrainOptions,
    report: TrainReport,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    baselines: Option<StoredBaselines>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    provenance: Option<Provenance>,
    /// An ensemble's members after the first (see [`TrainedModel::members`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    members: Vec<MemberFile>,
}

/// One more member of an ensemble: the file's architecture with its own
/// weights and the scalers of the flights it trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct MemberFile {
    tensors: Vec<NamedTensor>,
    feature_scaler: Scaler,
    target_scaler: Scaler,
}

/// Where a model came from: the recordings it was trained and validated
/// on, by content, and the kanodo that trained it. `evaluate` and
/// `odometry` read it to mark results on those recordings in-sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    pub trained_on: Vec<RecordingId>,
    /// Held-out flights; empty where validation was each training file's tail.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub validated_on: Vec<RecordingId>,
    pub kanodo_version: String,
}

impl Provenance {
    pub fn new(trained_on: Vec<RecordingId>, validated_on: Vec<RecordingId>) -> Provenance {
        Provenance { trained_on, validated_on, kanodo_version: env!("CARGO_PKG_VERSION").to_string() }
    }

    /// The names of the recordings it learned from (trained or validated
    /// on) that `recording` is, or is a part of.
    pub fn in_sample(&self, recording: &RecordingId) -> Vec<String> {
        self.trained_on
            .iter()
            .chain(&self.validated_on)
            .filter(|id| id.overlaps(recording))
            .map(|id| id.name.clone())
            .collect()
    }
}

/// The baselines fitted on the model's own training windows, so a zero-shot
/// evaluation judges the model against the same training data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredBaselines {
    /// Ridge on the model's standardized features and targets.
    pub linear: Ridge,
    /// Mean dp of the training windows in m (the `mean` baseline).
    pub training_mean_dp: [f64; 3],
}

/// One network of an ensemble beside the first, with the scalers of the
/// flights its fold trained on.
pub struct EnsembleMember {
    pub model: Box<dyn Model<f32>>,
    pub scalers: Scalers,
}

/// A model with everything needed to apply it to new windows.
pub struct TrainedModel {
    pub model: Box<dyn Model<f32>>,
    pub scalers: Scalers,
    pub dataset: DatasetOptions,
    pub training: TrainOptions,
    pub report: TrainReport,
    pub baselines: Option<StoredBaselines>,
    /// The recordings it learned from (absent in files of older kanodos).
    pub provenance: Option<Provenance>,
    /// An ensemble of fold models (`SelectionRule::Ensemble`): its members
    /// after the first, which is `model` with `scalers`. It predicts their
    /// mean. Empty for one network.
    pub members: Vec<EnsembleMember>,
}

impl TrainedModel {
    /// An ensemble's counts are its members' summed: all of them run.
    pub fn parameter_counts(&self) -> ParameterCounts {
        let networks = 1 + self.members.len();
        ParameterCounts {
            trainable: networks * self.model.trainable_parameters(),
            pykan_equivalent: self.model.pykan_equivalent_parameters().map(|n| networks * n),
        }
    }

    /// Predicted displacement in m for each window.
    pub fn predict_dp(&mut self, windows: &SplitWindows) -> Result<Array2<f64>> {
        Ok(self.predict(windows)?.dp)
    }

    /// Predicted displacement in m for each window, and for velocity targets
    /// the velocity at each window's last sample (with its calibrated 1σ
    /// for a variance head).
    pub fn predict(&mut self, windows: &SplitWindows) -> Result<SplitPrediction> {
        self.check_feature_count(windows.features.ncols())?;
        windows.predict_with_sigma(|rows| self.predict_with_sigma(rows))
    }

    /// The physical targets and, with a variance head, their calibrated 1σ
    /// (see [`TrainReport::val_sigma_scale`]) for raw feature rows; for an
    /// ensemble, the members' mean and the 1σ of their mixture (see `ensemble_mean`).
    pub fn predict_with_sigma(
        &mut self,
        features: ArrayView2<f64>,
    ) -> Result<(Array2<f64>, Option<Array2<f64>>)> {
        let scale = self.report.val_sigma_scale;
        Ok(ensemble_mean(self.member_predictions(features)?, scale))
    }

    /// [`Self::predict_with_sigma`] with the variance head's own 1σ, before
    /// calibration: what a calibration on held-out windows scales.
    pub fn predict_with_head_sigma(
        &mut self,
        features: ArrayView2<f64>,
    ) -> Result<(Array2<f64>, Option<Array2<f64>>)> {
        Ok(ensemble_mean(self.member_predictions(features)?, None))
    }

    /// Each network's targets and head 1σ: one for a single model, every
    /// member's for an ensemble.
    fn member_predictions(&mut self, features: ArrayView2<f64>) -> Result<Vec<TargetsAndSigma>> {
        self.check_feature_count(features.ncols())?;
        let base = linear_base(&self.training, &self.baselines)?;
        let columns = self.training.input_columns.as_deref();
        let mut predictions =
            vec![predict_with_sigma(self.model.as_mut(), features, &self.scalers, base, columns)?];
        for member in &mut self.members {
            // Only direct networks form ensembles (from_json and the folds check it).
            predictions.push(predict_with_sigma(
                member.model.as_mut(),
                features,
                &member.scalers,
                None,
                columns,
            )?);
        }
        Ok(predictions)
    }

    /// The physical targets this model predicts for raw feature rows.
    pub fn predict_targets(&mut self, features: ArrayView2<f64>) -> Result<Array2<f64>> {
        Ok(self.predict_with_sigma(features)?.0)
    }

    /// Windows must carry the features the model was trained on (a pruned
    /// network takes some of them, `TrainOptions::input_columns`).
    fn check_feature_count(&self, found: usize) -> Result<()> {
        let expected = self.dataset.feature_count();
        ensure!(
            found == expected,
            "windows have {found} features but the model was trained on windows of {} samples ({expected} features)",
            self.dataset.window
        );
        Ok(())
    }

    pub fn to_json(&self) -> Result<String> {
        let file = ModelFile {
            format: FORMAT_NAME.to_string(),
            format_version: MODEL_FORMAT_VERSION,
            architecture: self.model.architecture(),
            parameter_counts: self.parameter_counts(),
            tensors: self.model.tensors(),
            feature_scaler: self.scalers.feature.clone(),
            target_scaler: self.scalers.target.clone(),
            dataset: self.dataset.clone(),
            training: self.training.clone(),
            report: self.report.clone(),
            baselines: self.baselines.clone(),
            provenance: self.provenance.clone(),
            members: self
                .members
                .iter()
                .map(|m| MemberFile {
                    tensors: m.model.tensors(),
                    feature_scaler: m.scalers.feature.clone(),
                    target_scaler: m.scalers.target.clone(),
                })
                .collect(),
        };
        Ok(serde_json::to_string(&file)?)
    }

    /// Parses a model file; `origin` names it in errors.
    pub fn from_json(text: &str, origin: &str) -> Result<TrainedModel> {
        let value: serde_json::Value = serde_json::from_str(text)
            .with_context(|| format!("{origin}: not valid JSON (corrupt model file?)"))?;
        match value.get("format") {
            Some(serde_json::Value::String(format)) if format == FORMAT_NAME => {}
            Some(other) => bail!(
                "{origin} is not a kanodo model file (its \"format\" is {other}, not \"{FORMAT_NAME}\")"
            ),
            None => bail!("{origin} is not a kanodo model file (it has no \"format\": \"{FORMAT_NAME}\")"),
        }
        let version = value.get("format_version").and_then(|v| v.as_u64());
        if version != Some(u64::from(MODEL_FORMAT_VERSION)) {
            bail!("{origin}: model format version {version:?}; this kanodo reads version {MODEL_FORMAT_VERSION}");
        }
        let file: ModelFile =
            serde_json::from_value(value).with_context(|| format!("{origin}: malformed model file"))?;
        check_before_building(&file.architecture, &file.tensors, origin)?;
        let mut model =
            file.architecture.build::<f32>(0).with_context(|| format!("{origin}: bad architecture"))?;
        model.load_tensors(&file.tensors).with_context(|| {
            format!("{origin}: tensors do not fit the {} architecture", file.architecture.name())
        })?;
        // Raw windows share one per-channel scaler; the other feature sets
        // (dataset::FeatureSet) scale each input column on its own.
        let feature_columns = file.feature_scaler.mean.len();
        // What a window carries; a pruned network takes some of it.
        let inputs = file.dataset.feature_count();
        let network_inputs = file.architecture.inputs();
        ensure!(
            (feature_columns == CHANNELS || feature_columns == inputs) && file.target_scaler.mean.len() == 3,
            "{origin}: scalers must have {CHANNELS} (or {inputs}, one per input) feature and 3 target columns"
        );
        match &file.training.input_columns {
            Some(columns) => ensure!(
                columns.len() == network_inputs && columns.iter().all(|&c| c < inputs),
                "{origin}: training.input_columns must name the network's {network_inputs} inputs among the {inputs} features"
            ),
            None => ensure!(
                network_inputs == inputs,
                "{origin}: the network takes {network_inputs} inputs, the windows have {inputs} features"
            ),
        }
        let outputs = file.architecture.outputs();
        let headed = file.training.variance_nll_weight.is_some();
        ensure!(
            outputs == if headed { 6 } else { 3 },
            "{origin}: the network has {outputs} outputs; a model {} a variance head has {}",
            if headed { "with" } else { "without" },
            if headed { 6 } else { 3 }
        );
        ensure!(
            file.training.design.is_direct() || file.baselines.is_some(),
            "{origin}: a linear-residual model file must store its linear baseline (baselines.linear)"
        );
        if let Some(b) = &file.baselines {
            ensure!(
                b.linear.inputs == inputs && b.linear.outputs == 3,
                "{origin}: the stored linear baseline takes {} features, the model {inputs}",
                b.linear.inputs
            );
        }
        let members = members_of(&file, origin)?;
        Ok(TrainedModel {
            model,
            scalers: Scalers { feature: file.feature_scaler, target: file.target_scaler },
            dataset: file.dataset,
            training: file.training,
            report: file.report,
            baselines: file.baselines,
            provenance: file.provenance,
            members,
        })
    }

    /// Writes the file whole or not at all (see [`crate::atomic`]).
    pub fn save(&self, path: &Path) -> Result<()> {
        let json = self.to_json()?;
        atomic::write_file(path, |w| Ok(w.write_all(json.as_bytes())?))
    }

    pub fn load(path: &Path) -> Result<TrainedModel> {
        let bytes = std::fs::read(path).with_context(|| format!("reading model file {}", path.display()))?;
        let kind = crate::log::kind_of_content(&bytes[..bytes.len().min(64)]);
        match String::from_utf8(bytes) {
            Ok(text) if text.trim_start().starts_with('{') => {
                Self::from_json(&text, &path.display().to_string())
            }
            _ => bail!("{} is not a kanodo model file (it is {kind})", path.display()),
        }
    }

    /// The model inside the binary: a body-velocity KAN trained on EuRoC's
    /// training flights by `scripts/pretrain.sh` (`models/euroc-imu0.json`,
    /// with its provenance).
    pub fn embedded() -> Result<TrainedModel> {
        Self::from_json(EMBEDDED_MODEL, EMBEDDED_MODEL_PATH)
    }

    /// Loads and checks that the file holds the expected kind of model.
    pub fn load_kind(path: &Path, kind: ModelKind) -> Result<TrainedModel> {
        let loaded = Self::load(path)?;
        let found = loaded.model.architecture().kind();
        ensure!(found == kind, "{}: holds a {found} model, expected {kind}", path.display());
        Ok(loaded)
    }
}

/// A network's physical targets and, with a variance head, their 1σ.
type TargetsAndSigma = (Array2<f64>, Option<Array2<f64>>);

/// The members' mean and, where every member has a variance head, the 1σ
/// of the equal mixture of their Gaussians (Lakshminarayanan et al. 2017):
/// σ² = mean(kσᵢ²) + mean((μᵢ - μ)²), each head's σ times the per-axis
/// scale `k` that calibrated the heads on the folds' held-out flights (none
/// before calibration), the second term the members' spread. One member
/// gives its own targets and kσ.
fn ensemble_mean(members: Vec<TargetsAndSigma>, scale: Option<[f64; 3]>) -> TargetsAndSigma {
    let mut members: Vec<TargetsAndSigma> =
        members.into_iter().map(|(targets, sigma)| (targets, sigma.map(|s| calibrated(s, scale)))).collect();
    if members.len() == 1 {
        // A single network, unchanged (its σ already scaled).
        return members.pop().expect("one member");
    }
    let n = members.len() as f64;
    let mean =
        members.iter().map(|(t, _)| t).fold(Array2::zeros(members[0].0.raw_dim()), |acc, t| acc + t) / n;
    let sigma = members.iter().map(|(_, s)| s.as_ref()).collect::<Option<Vec<_>>>().map(|sigmas| {
        let mut variance = Array2::<f64>::zeros(mean.raw_dim());
        for ((targets, _), sigma) in members.iter().zip(sigmas) {
            variance += &(sigma.mapv(|s| s * s) + (targets - &mean).mapv(|d| d * d));
        }
        (variance / n).mapv(f64::sqrt)
    });
    (mean, sigma)
}

/// The head's 1σ times the per-axis scale that calibrated it on held-out
/// windows (none for a model not yet calibrated).
fn calibrated(mut sigma: Array2<f64>, scale: Option<[f64; 3]>) -> Array2<f64> {
    if let Some(scale) = scale {
        for mut row in sigma.rows_mut() {
            for (v, k) in row.iter_mut().zip(scale) {
                *v *= k;
            }
        }
    }
    sigma
}

/// An ensemble's members after the first, each checked against the file's
/// own network (`origin` names the file in errors).
fn members_of(file: &ModelFile, origin: &str) -> Result<Vec<EnsembleMember>> {
    let ensemble = file.report.selection.as_ref().is_some_and(|s| s.rule == SelectionRule::Ensemble);
    ensure!(
        ensemble != file.members.is_empty(),
        "{origin}: {}",
        if ensemble {
            "report.selection says ensemble but the file holds no members"
        } else {
            "the file holds ensemble members but report.selection does not say ensemble"
        }
    );
    ensure!(
        file.members.is_empty() || file.training.design.is_direct(),
        "{origin}: an ensemble's members are direct networks, not {}",
        file.training.design
    );
    file.members
        .iter()
        .enumerate()
        .map(|(k, member)| {
            let which = || format!("{origin}: ensemble member {}", k + 2);
            check_before_building(&file.architecture, &member.tensors, origin)?;
            let mut model = file.architecture.build::<f32>(0).with_context(which)?;
            model.load_tensors(&member.tensors).with_context(which)?;
            let (feature, target) = (&member.feature_scaler, &member.target_scaler);
            ensure!(
                feature.mean.len() == file.feature_scaler.mean.len() && target.mean.len() == 3,
                "{}: its scalers must have the first member's {} feature and 3 target columns",
                which(),
                file.feature_scaler.mean.len()
            );
            Ok(EnsembleMember {
                model,
                scalers: Scalers { feature: feature.clone(), target: target.clone() },
            })
        })
        .collect()
}

/// The ridge a linear-residual model adds its network's output to.
fn linear_base<'a>(
    training: &TrainOptions,
    baselines: &'a Option<StoredBaselines>,
) -> Result<Option<&'a Ridge>> {
    match training.design {
        Design::Direct => Ok(None),
        // from_json and train_model guarantee the baselines of a residual model.
        Design::LinearResidual => {
            Ok(Some(&baselines.as_ref().context("a linear-residual model needs its linear baseline")?.linear))
        }
    }
}

/// What building the model would run out of memory on, checked first: each
/// layer of `architecture` may need no more parameters than the file stores
/// in all (building allocates every weight, so a corrupt width of 2^64 must
/// be an error, not an allocation). The rest of the architecture is checked
/// by the model's own constructor.
fn check_before_building(architecture: &Architecture, tensors: &[NamedTensor], origin: &str) -> Result<()> {
    let stored: usize = tensors.iter().map(|t| t.data.len()).sum();
    let (widths, per_edge) = match architecture {
        Architecture::Mlp(c) => {
            let widths =
                std::iter::once(c.inputs).chain(c.hidden.iter().copied()).chain([c.outputs]).collect();
            (widths, Some(1))
        }
        // Every KAN edge holds grid + order spline coefficients.
        Architecture::Kan(c) => (c.width.clone(), c.grid.checked_add(c.spline_order)),
    };
    for layer in widths.windows(2) {
        let needed = per_edge.and_then(|k| layer[0].checked_mul(layer[1])?.checked_mul(k));
        ensure!(
            needed.is_some_and(|n| n <= stored),
            "{origin}: a {} x {} layer of the {} architecture needs more parameters than the {stored} the file holds",
            layer[0],
            layer[1],
            architecture.name()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::{Kan, KanConfig, Mlp, MlpConfig};
    use crate::train::{tests::learnable_dataset, train, FoldChoice, FoldSelection, TrainingSet};

    fn trained(model: Box<dyn Model<f32>>) -> (TrainedModel, crate::dataset::Dataset) {
        let data = learnable_dataset(600, 4);
        let mut model = model;
        let training = TrainOptions {
            max_epochs: 2,
            batch_size: 32,
            ..TrainOptions::for_architecture(&model.architecture())
        };
        let report = train(model.as_mut(), TrainingSet::of(&data).unwrap(), &training, &mut |_| ()).unwrap();
        let t = TrainedModel {
            provenance: None,
            members: Vec::new(),
            model,
            scalers: data.scalers.clone().unwrap(),
            dataset: data.options.clone(),
            training,
            report,
            baselines: None,
        };
        (t, data)
    }

    #[test]
    fn model_file_round_trips_predictions_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let mlp =
            Mlp::<f32>::new(MlpConfig { inputs: 24, hidden: vec![8], ..MlpConfig::default() }, 1).unwrap();
        let kan = Kan::<f32>::new(KanConfig { width: vec![24, 3, 3], ..KanConfig::default() }, 1).unwrap();
        for model in [Box::new(mlp) as Box<dyn Model<f32>>, Box::new(kan)] {
            let (mut t, data) = trained(model);
            let kind = t.model.architecture().kind();
            let path = dir.path().join(format!("{kind}.json"));
            t.save(&path).unwrap();
            let mut back = TrainedModel::load_kind(&path, kind).unwrap();
            assert_eq!(back.predict_dp(&data.test).unwrap(), t.predict_dp(&data.test).unwrap());
            assert_eq!(back.report, t.report);
            assert_eq!(back.parameter_counts(), t.parameter_counts());
            let other = if kind == ModelKind::Mlp { ModelKind::Kan } else { ModelKind::Mlp };
            let err = TrainedModel::load_kind(&path, other).err().unwrap().to_string();
            assert!(err.contains("expected"), "{err}");
        }
    }

    #[test]
    fn an_ensemble_predicts_the_mixture_of_its_members() {
        let member = |mean: [f64; 2], sigma: Option<[f64; 2]>| {
            let targets = Array2::from_shape_vec((1, 3), vec![mean[0], mean[1], 0.0]).unwrap();
            (targets, sigma.map(|s| Array2::from_shape_vec((1, 3), vec![s[0], s[1], 1.0]).unwrap()))
        };
        // One member: its own targets and σ times the scale.
        let (t, sigma) = ensemble_mean(vec![member([1.0, 2.0], Some([0.5, 0.25]))], Some([2.0, 4.0, 1.0]));
        assert_eq!(t.row(0).to_vec(), [1.0, 2.0, 0.0]);
        assert_eq!(sigma.unwrap().row(0).to_vec(), [1.0, 1.0, 1.0]);
        // Two: the mean, and σ² = mean of the scaled σ² plus the spread,
        // by hand: axis 0 (1 + 3)/2 = 2, ((1² + 3²)/2 = 5) + ((1² + 1²)/2 = 1);
        // axis 1 with scale 2: (2² + 4²)/2 = 10 plus the spread of 0 and 4, 4.
        let (t, sigma) = ensemble_mean(
            vec![member([1.0, 0.0], Some([1.0, 1.0])), member([3.0, 4.0], Some([3.0, 2.0]))],
            Some([1.0, 2.0, 1.0]),
        );
        assert_eq!(t.row(0).to_vec(), [2.0, 2.0, 0.0]);
        let sigma = sigma.unwrap();
        assert!((sigma[[0, 0]] - 6f64.sqrt()).abs() < 1e-15, "{sigma}");
        assert!((sigma[[0, 1]] - 14f64.sqrt()).abs() < 1e-15, "{sigma}");
        assert_eq!(sigma[[0, 2]], 1.0);
        // A member without a head: no σ at all.
        let (_, sigma) =
            ensemble_mean(vec![member([1.0, 0.0], Some([1.0, 1.0])), member([3.0, 4.0], None)], None);
        assert!(sigma.is_none());
    }

    #[test]
    fn an_ensemble_file_round_trips_and_must_say_what_it_is() {
        let kan = |seed| {
            Kan::<f32>::new(KanConfig { width: vec![24, 3, 3], ..KanConfig::default() }, seed).unwrap()
        };
        let (mut first, data) = trained(Box::new(kan(1)));
        let (mut second, _) = trained(Box::new(kan(2)));
        second.scalers.feature.mean.iter_mut().for_each(|m| *m += 0.01);
        let alone = [first.predict_dp(&data.test).unwrap(), second.predict_dp(&data.test).unwrap()];
        let single = first.parameter_counts();
        first.report.selection = Some(FoldSelection {
            rule: SelectionRule::Ensemble,
            folds: (0..2)
                .map(|k| FoldChoice { held_out: vec![format!("f{k}")], best_epoch: 1, val_mse: 1.0 })
                .collect(),
        });
        first.members = vec![EnsembleMember { model: second.model, scalers: second.scalers }];
        let ensemble = first.predict_dp(&data.test).unwrap();
        assert_eq!(ensemble, (&alone[0] + &alone[1]) / 2.0);
        assert_ne!(alone[0], alone[1], "two different members");
        assert_eq!(first.parameter_counts().trainable, 2 * single.trainable);
        assert_eq!(first.parameter_counts().pykan_equivalent, single.pykan_equivalent.map(|n| 2 * n));
        let json = first.to_json().unwrap();
        let mut back = TrainedModel::from_json(&json, "e.json").unwrap();
        assert_eq!(back.predict_dp(&data.test).unwrap(), ensemble);
        let value: serde_json::Value = serde_json::from_str(&json).unwrap();
        crate::schema_check::validate(&value, "model.schema.json").unwrap();
        let refused = |edit: &dyn Fn(&mut serde_json::Value)| {
            let mut v = value.clone();
            edit(&mut v);
            format!("{:#}", TrainedModel::from_json(&v.to_string(), "e.json").err().unwrap())
        };
        let err = refused(&|v| v["report"]["selection"]["rule"] = serde_json::json!("refit-median-epoch"));
        assert!(err.contains("e.json") && err.contains("does not say ensemble"), "{err}");
        let err = refused(&|v| drop(v.as_object_mut().unwrap().remove("members")));
        assert!(err.contains("e.json") && err.contains("holds no members"), "{err}");
        let err = refused(&|v| v["training"]["design"] = serde_json::json!("linear-residual"));
        assert!(err.contains("e.json"), "{err}");
        let err = refused(&|v| v["members"][0]["feature_scaler"]["mean"] = serde_json::json!([0.0]));
        assert!(err.contains("e.json: ensemble member 2") && err.contains("scalers"), "{err}");
        let err = refused(&|v| v["members"][0]["tensors"][0]["shape"] = serde_json::json!([1]));
        assert!(err.contains("e.json: ensemble member 2"), "{err}");
    }

    #[test]
    fn wrong_version_corrupt_file_and_mismatched_tensors_are_clear_errors() {
        let (t, _) = trained(Box::new(
            Kan::<f32>::new(KanConfig { width: vec![24, 3], ..KanConfig::default() }, 1).unwrap(),
        ));
        let json = t.to_json().unwrap();
        let mut value: serde_json::Value = serde_json::from_str(&json).unwrap();
        value["format_version"] = serde_json::json!(99);
        let err = TrainedModel::from_json(&value.to_string(), "m.json").err().unwrap().to_string();
        assert!(err.contains("version Some(99)"), "{err}");
        let err = TrainedModel::from_json(&json[..json.len() / 2], "m.json").err().unwrap().to_string();
        assert!(err.contains("not valid JSON"), "{err}");
        let mut value: serde_json::Value = serde_json::from_str(&json).unwrap();
        value["architecture"]["width"] = serde_json::json!([24, 4]);
        let err = format!("{:#}", TrainedModel::from_json(&value.to_string(), "m.json").err().unwrap());
        assert!(err.contains("do not fit") && err.contains("shape"), "{err}");
        // Found by the property tests: building this allocated before anything was checked.
        let mut value: serde_json::Value = serde_json::from_str(&json).unwrap();
        value["architecture"]["width"] = serde_json::json!([24, u64::MAX]);
        let err = format!("{:#}", TrainedModel::from_json(&value.to_string(), "m.json").err().unwrap());
        assert!(err.contains("m.json") && err.contains("needs more parameters"), "{err}");
        let mut value: serde_json::Value = serde_json::from_str(&json).unwrap();
        value["architecture"]["noise_scale"] = serde_json::json!(-1);
        let err = format!("{:#}", TrainedModel::from_json(&value.to_string(), "m.json").err().unwrap());
        assert!(err.contains("m.json") && err.contains("noise_scale"), "{err}");
        let err = TrainedModel::from_json("{\"format\":\"other\"}", "m.json").err().unwrap().to_string();
        assert!(err.contains("not a kanodo model"), "{err}");
    }

    #[test]
    fn saved_files_conform_to_the_published_schema() {
        let mlp =
            Mlp::<f32>::new(MlpConfig { inputs: 24, hidden: vec![8], ..MlpConfig::default() }, 1).unwrap();
        let kan = Kan::<f32>::new(KanConfig { width: vec![24, 3, 3], ..KanConfig::default() }, 1).unwrap();
        for model in [Box::new(mlp) as Box<dyn Model<f32>>, Box::new(kan)] {
            let (t, _) = trained(model);
            let value: serde_json::Value = serde_json::from_str(&t.to_json().unwrap()).unwrap();
            crate::schema_check::validate(&value, "model.schema.json").unwrap();
            let mut broken = value.clone();
            broken["dataset"]["alignment"] = serde_json::json!("nearest");
            assert!(
                crate::schema_check::validate(&broken, "model.schema.json").is_err(),
                "the validator must reject a bad enum"
            );
            // Keywords beyond type and enum (bounds, array lengths) are enforced too.
            let mut wide = value.clone();
            match wide["architecture"]["kind"].as_str() {
                Some("mlp") => wide["architecture"]["dropout"] = serde_json::json!(1.0),
                _ => wide["architecture"]["width"] = serde_json::json!([24]),
            }
            assert!(
                crate::schema_check::validate(&wide, "model.schema.json").is_err(),
                "{}",
                wide["architecture"]
            );
        }
    }

    #[test]
    fn stored_baselines_round_trip_conform_and_must_fit_the_model() {
        let (mut t, _) = trained(Box::new(
            Kan::<f32>::new(KanConfig { width: vec![24, 3, 3], ..KanConfig::default() }, 1).unwrap(),
        ));
        let linear = Ridge { lambda: 2.0, inputs: 24, outputs: 3, weights: vec![0.5; 25 * 3], val_mse: 0.4 };
        t.baselines = Some(StoredBaselines { linear, training_mean_dp: [0.1, 0.2, 0.3] });
        let json = t.to_json().unwrap();
        let back = TrainedModel::from_json(&json, "m.json").unwrap();
        assert_eq!(back.baselines, t.baselines);
        let value: serde_json::Value = serde_json::from_str(&json).unwrap();
        crate::schema_check::validate(&value, "model.schema.json").unwrap();
        let mut wrong = value.clone();
        wrong["baselines"]["linear"]["inputs"] = serde_json::json!(60);
        let err = TrainedModel::from_json(&wrong.to_string(), "m.json").err().unwrap().to_string();
        assert!(err.contains("m.json") && err.contains("takes 60 features"), "{err}");
    }

    #[test]
    fn a_linear_residual_model_adds_its_stored_ridge_after_a_round_trip() {
        let (mut t, data) = trained(Box::new(
            Mlp::<f32>::new(MlpConfig { inputs: 24, hidden: vec![8], ..MlpConfig::default() }, 1).unwrap(),
        ));
        let direct = t.predict_dp(&data.test).unwrap();
        assert!(!t.to_json().unwrap().contains("\"design\""), "direct files keep the study's shape");
        let weights = (0..25 * 3).map(|i| f64::from(i % 7) / 20.0 - 0.15).collect();
        let linear = Ridge { lambda: 1.0, inputs: 24, outputs: 3, weights, val_mse: 0.5 };
        t.baselines = Some(StoredBaselines { linear: linear.clone(), training_mean_dp: [0.0; 3] });
        t.training.design = Design::LinearResidual;
        let residual = t.predict_dp(&data.test).unwrap();
        // Targets are dp here, so the difference is the ridge's standardized
        // prediction times the target scaler's std.
        let scalers = &t.scalers;
        let ridge = linear.predict(scalers.feature.transform(data.test.features.view()).view()).unwrap();
        for ((r, d), (l, std)) in residual
            .rows()
            .into_iter()
            .zip(direct.rows())
            .flat_map(|(r, d)| r.to_vec().into_iter().zip(d.to_vec()))
            .zip(ridge.iter().zip(scalers.target.std.iter().cycle()))
        {
            assert!((r - d - l * std).abs() < 1e-6, "{r} - {d} vs {}", l * std);
        }
        let json = t.to_json().unwrap();
        let value: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(value["training"]["design"], "linear-residual");
        crate::schema_check::validate(&value, "model.schema.json").unwrap();
        let mut back = TrainedModel::from_json(&json, "m.json").unwrap();
        assert_eq!(back.predict_dp(&data.test).unwrap(), residual);
        let mut orphan = value.clone();
        orphan.as_object_mut().unwrap().remove("baselines");
        let err = TrainedModel::from_json(&orphan.to_string(), "m.json").err().unwrap().to_string();
        assert!(err.contains("m.json") && err.contains("linear baseline"), "{err}");
    }
}
