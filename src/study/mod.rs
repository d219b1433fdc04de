//! The study's stage between the metrics (`eval`) and the results
//! documents (`results`): everything a command computes from recordings and
//! models before anything is written, so the commands in `pipeline` only
//! take locks, call this and write. It writes nothing. It reads the
//! recordings and model files of commands that take many of them (the
//! training files of `train` and `prune`, a model file per seed, a fused
//! file's filter metadata), one at a time as it needs them, rather than
//! have the wiring hold every flight in memory at once.
//!
//! - `prepare`: one recording's windows, with what the metrics need;
//! - `baselines`: zero motion, the training mean, dead reckoning, ridge;
//! - `models`: a model trained with the protocol's settings, or loaded;
//! - `seeds`: the models of every seed, and their rows' aggregate;
//! - `summary`: the evaluation's summary assembled and merged with the file's;
//! - `splines`: a KAN's first-layer edge functions, for the spline panel;
//! - `fuse`: the error-state EKF fed each model's velocity (`--fuse ekf`);
//! - `ablation`: one cell of `ablate`'s grid;
//! - `pooled`: one model trained on many recordings (`train`);
//! - `augment`: noisy copies of the training flights (`train --augment`);
//! - `folds`: K folds of whole flights (`train --cross-validate`), and the refit they choose;
//! - `prune`: a KAN cut to its most important inputs and retrained.

pub(crate) mod ablation;
pub(crate) mod augment;
pub mod baselines;
pub(crate) mod folds;
pub mod fuse;
pub mod models;
pub mod odometry;
pub mod pooled;
pub(crate) mod prepare;
pub mod prune;
pub(crate) mod seeds;
pub(crate) mod splines;
pub(crate) mod summary;
