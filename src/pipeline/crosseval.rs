//! `kanodo crosseval`: train on one recording, apply the trained models
//! zero-shot to others. The models carry the training recording's scalers, so
//! the test recordings are standardised as the training one was (evaluate
//! with `weights` does exactly that); each test file gets evaluate's
//! annotations.

use super::evaluate::{evaluate, EvalSplit, EvaluateOptions};
use crate::atomic::{check_output, OutputKind};
use crate::protocol::{model_file_path, Protocol};
use crate::results::crosseval::CrossEval;
use crate::results::ModelKind;
use crate::study::models::ModelSource;
use anyhow::{ensure, Result};
use std::path::{Path, PathBuf};

pub struct CrossEvalOptions {
    pub train: PathBuf,
    pub tests: Vec<PathBuf>,
    /// Where the trained models are saved; default beside the training file.
    pub model_dir: Option<PathBuf>,
    /// How the models are trained and tested; one training per seed (the
    /// tables show the mean ± std).
    pub protocol: Protocol,
    /// Let an evaluation remove a file's results made on other windows.
    pub replace: bool,
    pub quiet: bool,
}

/// `<train stem>.<model>.json` in `dir`, by the one naming rule of model files.
fn model_path(dir: &Path, train: &Path, model: ModelKind) -> PathBuf {
    let name = train.file_name().map_or_else(|| "train".into(), |n| n.to_os_string());
    model_file_path(&dir.join(name), Some(model), None)
}

pub fn crosseval(opts: &CrossEvalOptions) -> Result<CrossEval> {
    let models = &opts.protocol.models;
    ensure!(!models.is_empty(), "no model selected");
    ensure!(!opts.tests.is_empty(), "no test recording given (--test FILE ...)");
    let dir = match &opts.model_dir {
        Some(d) => d.clone(),
        None => opts.train.parent().map(Path::to_path_buf).unwrap_or_default(),
    };
    check_output(&dir, OutputKind::Folder, &[])?;
    let inputs: Vec<&Path> =
        std::iter::once(opts.train.as_path()).chain(opts.tests.iter().map(PathBuf::as_path)).collect();
    for &model in models {
        check_output(&model_path(&dir, &opts.train, model), OutputKind::File, &inputs)?;
    }
    let run = |input: &Path, model: ModelKind, source: ModelSource, model_out: Option<PathBuf>| {
        evaluate(&EvaluateOptions {
            input: input.to_path_buf(),
            output: None,
            protocol: Protocol { models: vec![model], ..opts.protocol.clone() },
            source,
            model_out,
            split: EvalSplit::Test,
            fuse: None,
            topics: Default::default(),
            replace: opts.replace,
            quiet: opts.quiet,
        })
    };
    let mut train = None;
    for &model in models {
        let model_out = Some(model_path(&dir, &opts.train, model));
        train = Some(run(&opts.train, model, ModelSource::Train, model_out)?);
    }
    let mut tests = Vec::new();
    for test in &opts.tests {
        let mut summary = None;
        for &model in models {
            let path = model_path(&dir, &opts.train, model);
            summary = Some(run(test, model, ModelSource::Load(path), None)?);
        }
        // `models` is non-empty (checked above), so each loop ran at least once.
        tests.extend(summary);
    }
    Ok(CrossEval { train: train.expect("models is non-empty"), tests })
}
