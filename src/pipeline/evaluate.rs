//! `kanodo evaluate`: read IMU and ground truth back from the MCAP, then
//! (through `study`) build the windows, train or load each model once per
//! seed, assess every model, baseline and filter on the test split, and
//! write all of it back into the file with a summary.

use crate::atomic::{check_output, OutputKind};
use crate::dataset::SplitPlan;
use crate::eval::{self, Assessment, Baseline};
use crate::fusion::VelocityNoise;
use crate::log;
use crate::protocol::{model_file_path, Protocol};
use crate::recording::RecordingId;
use crate::results::{stored_summary, ModelKind, Predictor, ResultsWriter, Split, Summary};
use crate::study::fuse::{self, FuseOptions};
use crate::study::models::ModelSource;
use crate::study::prepare::{prepare_split, Prepared};
use crate::study::seeds::{model_summary, obtain_all, SeedModel};
use crate::study::splines::spline_panel;
use crate::study::summary::{
    carry_over, refuse_silent_removal, summary_of, window_settings_of, BuiltWindows,
};
use crate::train::Provenance;
use anyhow::{ensure, Context, Result};
use std::path::{Path, PathBuf};

pub struct EvaluateOptions {
    pub input: PathBuf,
    /// Write an annotated copy here instead of updating `input` in place.
    pub output: Option<PathBuf>,
    /// The windows, models, seeds and (when trained here) training.
    pub protocol: Protocol,
    /// Train each model here, or load it.
    pub source: ModelSource,
    /// Also save each seed's trained model here (one model).
    pub model_out: Option<PathBuf>,
    /// Which windows are the test: the study's tail, or the whole file.
    pub split: EvalSplit,
    /// `--fuse ekf`: each model's velocity fused with the IMU as well.
    pub fuse: Option<FuseOptions>,
    /// The IMU and ground-truth topics of a file kanodo did not write.
    pub topics: log::InputTopics,
    /// Remove the file's results of other models made on other windows
    /// (`--replace`), which evaluate otherwise refuses to do.
    pub replace: bool,
    pub quiet: bool,
}

/// What `evaluate` tests on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalSplit {
    /// The study's chronological split; models are trained on the rest.
    Test,
    /// The whole file is one test sequence; models come from `--weights`.
    All,
}

impl EvaluateOptions {
    /// The model file given with `--weights`, if any.
    fn loaded(&self) -> Option<&Path> {
        match &self.source {
            ModelSource::Load(path) => Some(path),
            ModelSource::Train => None,
        }
    }

    /// Where `--model-out` puts the model of `kind` trained with `seed`, by
    /// the one naming rule ([`model_file_path`]).
    fn model_out_path(&self, kind: ModelKind, seed: u64) -> Option<PathBuf> {
        let several_models = self.protocol.models.len() > 1;
        let several_seeds = self.protocol.seeds.len() > 1;
        let path = self.model_out.as_deref()?;
        Some(model_file_path(path, several_models.then_some(kind), several_seeds.then_some(seed)))
    }

    /// Refuses, before anything is read, outputs that cannot be written or
    /// would overwrite an input.
    fn check_outputs(&self) -> Result<()> {
        let output = self.output.as_deref().unwrap_or(&self.input);
        // Updating in place writes over the input on purpose; nothing else may.
        let mut inputs: Vec<&Path> = self.loaded().into_iter().collect();
        if self.output.is_some() {
            inputs.push(&self.input);
        }
        check_output(output, OutputKind::File, &inputs)?;
        inputs.extend([self.input.as_path(), output]);
        for &kind in &self.protocol.models {
            for &seed in &self.protocol.seeds {
                if let Some(path) = self.model_out_path(kind, seed) {
                    check_output(&path, OutputKind::File, &inputs)?;
                }
            }
        }
        Ok(())
    }

    /// How the file's windows are split, once the options are known to fit together.
    fn plan(&self) -> Result<SplitPlan> {
        let models = &self.protocol.models;
        ensure!(!models.is_empty(), "no model selected");
        ensure!(!self.protocol.seeds.is_empty(), "no seed given");
        ensure!(
            self.loaded().is_none() || models.len() == 1,
            "--weights holds one model: {}",
            ModelKind::pick_one()
        );
        match self.split {
            EvalSplit::Test => Ok(SplitPlan::Study),
            EvalSplit::All => {
                ensure!(
                    self.loaded().is_some(),
                    "--split all tests on the whole file: give the model with --weights"
                );
                Ok(SplitPlan::TestOnly)
            }
        }
    }
}

pub fn evaluate(opts: &EvaluateOptions) -> Result<Summary> {
    if opts.source == ModelSource::Train {
        opts.protocol.refuse_augmentation("evaluate")?;
    }
    let plan = opts.plan()?;
    opts.check_outputs()?;
    let output = opts.output.as_deref().unwrap_or(&opts.input);
    // Held from the first read to the rename, so a concurrent evaluate waits
    // and then merges with this one's results instead of dropping them.
    let _writing = crate::atomic::lock_destination(output)?;
    let noise = match &opts.fuse {
        Some(fuse) => {
            fuse::check(opts.protocol.dataset.target, fuse, plan == SplitPlan::TestOnly)?;
            ensure!(
                fuse.velocity_noise != Some(VelocityNoise::Head) || opts.protocol.training.variance_head,
                "--velocity-noise head needs a model with a variance head: add --variance-head{}",
                match opts.source {
                    ModelSource::Load(_) => " when training the model given to --weights",
                    ModelSource::Train => "",
                }
            );
            Some(fuse::imu_noise(&opts.input, fuse.imu_noise)?)
        }
        None => None,
    };
    let earlier = stored_summary(&opts.input)?;
    let settings = window_settings_of(&opts.protocol.dataset, plan);
    let refuse_removal = |built: Option<&BuiltWindows>| match &earlier {
        Some(earlier) => {
            refuse_silent_removal(&opts.input, earlier, &settings, built, &opts.protocol.models, opts.replace)
        }
        None => Ok(()),
    };
    refuse_removal(None)?;
    let recording =
        log::read_recording_from(&opts.input, &opts.topics, &crate::results::layout::results_prefix())?;
    let mut prepared = prepare_split(&recording, &opts.input, &opts.protocol.dataset, plan)?;
    refuse_removal(Some(&BuiltWindows { sequence: &prepared.sequence, splits: prepared.splits() }))?;
    // Every seed's model, loaded or trained, before any baseline: a loaded
    // model brings the baselines fitted on its own training windows.
    let mut runs = obtain_all(&prepared, &opts.protocol, &opts.source, opts.quiet)?;
    let recording_id = RecordingId::of(&prepared.sequence, &recording.imu);
    for run in runs.iter_mut().filter(|run| run.trained_here) {
        // Trained on this recording's first part and validated on the next.
        let here = vec![recording_id.clone()];
        run.model.provenance = Some(Provenance::new(here.clone(), here));
    }
    if let Some(path) = opts.loaded() {
        // One --weights model (checked above); its first seed's baselines stand for all.
        prepared.adopt_baselines(&runs[0].model, path, plan)?;
    }
    let baselines = crate::study::baselines::assess_baselines(&prepared)?;
    let mut writer = ResultsWriter::new(prepared.timeline());
    write_baselines(&mut writer, &prepared, &baselines)?;
    let mut summary = summary_of(&prepared, &baselines);
    let models = &opts.protocol.models;
    let replaced = carry_over(&mut summary, earlier, models);
    if let (Some(fuse), Some(noise)) = (&opts.fuse, noise) {
        let fused = fuse::fuse_all(&prepared, &mut runs, fuse, noise)?;
        for (name, assessment, channels) in &fused.annotated {
            writer.filter(*name, &prepared.data.test.start, assessment, channels);
        }
        for row in fused.rows {
            summary.upsert_fused(row);
        }
    }
    for &kind in models {
        let mut of_kind: Vec<&mut SeedModel> = runs.iter_mut().filter(|r| r.kind == kind).collect();
        let mut row = assess_seeds(&mut writer, &prepared, &mut of_kind, opts)?;
        row.in_sample = of_kind
            .first()
            .and_then(|run| run.model.provenance.as_ref())
            .map(|provenance| provenance.in_sample(&recording_id))
            .unwrap_or_default();
        if !row.in_sample.is_empty() && opts.loaded().is_some() {
            eprintln!(
                "kanodo: warning: the {kind} model was trained or validated on {} (the same IMU data as {}): its rows are in-sample",
                row.in_sample.join(", "),
                opts.input.display()
            );
        }
        summary.upsert_model(row);
    }
    writer.summary(&summary)?;
    writer.write(&opts.input, output, replaced)?;
    Ok(summary)
}

/// The true dp of every split with windows, the true chain (which every
/// chained trajectory, e.g. `chain`'s, is compared with) and each
/// baseline's results.
fn write_baselines(
    writer: &mut ResultsWriter,
    prepared: &Prepared,
    baselines: &[(Baseline, Assessment)],
) -> Result<()> {
    // Zero motion is always assessed; its chain's truth is the true chain
    // (any predictor's would do: the truth does not depend on the prediction).
    let (_, zero) =
        baselines.iter().find(|(b, _)| *b == Baseline::Zero).context("zero motion was not assessed")?;
    writer.truth_dp(Split::Test, &prepared.data.test.start, &prepared.dp_test);
    // True dp of the training and validation windows, beside the models' `dp_pred_train`/`_val`.
    for split in Split::FITTED {
        let windows = prepared.windows(split);
        if windows.is_empty() {
            continue;
        }
        writer.truth_dp(split, &windows.start, &eval::rows_from_array(windows.dp.view())?);
    }
    writer.truth_path(zero.trajectory(eval::Integration::Chained));
    for (baseline, assessment) in baselines {
        writer.predictor(Predictor::Baseline(*baseline), &prepared.data.test.start, assessment);
    }
    Ok(())
}

/// Assesses every seed's model of one kind (`runs`, non-empty), annotates
/// and attaches the first seed's, saves each with `--model-out`, and gives
/// the kind's summary row.
fn assess_seeds(
    writer: &mut ResultsWriter,
    prepared: &Prepared,
    runs: &mut [&mut SeedModel],
    opts: &EvaluateOptions,
) -> Result<crate::results::ModelSummary> {
    let mut seed_runs = Vec::new();
    for run in runs.iter_mut() {
        let assessment = prepared.assess_model(&mut run.model)?;
        if seed_runs.is_empty() {
            // The first seed's model is the one annotated and attached.
            write_model(writer, run.kind, prepared, &mut run.model, &assessment)?;
        }
        if let Some(path) = opts.model_out_path(run.kind, run.seed) {
            run.model.save(&path)?;
        }
        seed_runs.push(run.seed_run(&assessment));
    }
    let first = runs.first().context("no seed was run")?;
    Ok(model_summary(first, seed_runs))
}

/// Everything one model writes into the file: its test-split results, its
/// dp on the splits it learned from, its splines and the model file itself.
fn write_model(
    writer: &mut ResultsWriter,
    kind: ModelKind,
    prepared: &Prepared,
    model: &mut crate::train::TrainedModel,
    assessment: &Assessment,
) -> Result<()> {
    writer.predictor(Predictor::Model(kind), &prepared.data.test.start, assessment);
    // Predicted dp for the training and validation windows too, so a plot shows
    // how the model fits the data it learned from next to the test part.
    let fitted = Predictor::Model(kind).dp_splits().iter().filter(|&&s| s != Split::Test);
    for &split in fitted {
        let windows = prepared.windows(split);
        if windows.is_empty() {
            continue;
        }
        let dp = eval::rows_from_array(model.predict_dp(windows)?.view())?;
        writer.model_dp(kind, split, &windows.start, &dp);
    }
    if let Some(panel) = spline_panel(model, prepared)? {
        writer.splines(kind, &panel)?;
    }
    writer.model_file(kind, model.to_json()?);
    Ok(())
}
