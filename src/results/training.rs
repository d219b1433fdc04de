//! What `kanodo train` reports: each file's windows and each seed's
//! training, or, with `--cross-validate`, each fold's held-out errors
//! beside the ridge's and the training mean's; and what `kanodo prune` kept.

use super::names::ModelKind;
use crate::train::SelectionRule;
use std::fmt::Write as _;
use std::path::PathBuf;

/// What each file contributed and what each seed's training gave.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrainOutcome {
    pub model: ModelKind,
    pub files: Vec<FileWindows>,
    pub runs: Vec<SeedOutcome>,
    /// Validation MSE (standardized) of the linear baseline fitted on the same windows.
    pub linear_val_mse: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FileWindows {
    pub path: PathBuf,
    pub train_windows: usize,
    pub val_windows: usize,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SeedOutcome {
    pub seed: u64,
    pub path: PathBuf,
    pub epochs: usize,
    pub best_val_mse: f64,
    pub seconds: f64,
}

impl TrainOutcome {
    pub fn table(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        for f in &self.files {
            let _ = writeln!(
                out,
                "{:<40} train {:>7}  val {:>6}",
                f.path.display(),
                f.train_windows,
                f.val_windows
            );
        }
        for r in &self.runs {
            let _ = writeln!(
                out,
                "{} seed {}: {} epochs, best validation MSE {:.4} (linear baseline {:.4}), {:.1} s -> {}",
                self.model,
                r.seed,
                r.epochs,
                r.best_val_mse,
                self.linear_val_mse,
                r.seconds,
                r.path.display()
            );
        }
        out
    }
}

/// What `train --cross-validate K` measured: for each fold of whole flights,
/// the models trained on the other flights, judged on the held-out ones;
/// and with `--model-out`, each seed's model the folds chose.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CrossValidation {
    pub model: ModelKind,
    pub folds: Vec<FoldOutcome>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub chosen: Vec<ChosenOutcome>,
}

/// One seed's model made of its folds by `rule`: trained on every flight
/// for the epochs its folds chose, or the ensemble of the fold models.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChosenOutcome {
    pub seed: u64,
    pub path: PathBuf,
    pub rule: SelectionRule,
    /// The epochs its networks trained, in all: a refit's run (the median
    /// of `fold_epochs`), an ensemble's members' summed.
    pub epochs: usize,
    /// The epoch each fold's early stopping kept, in fold order.
    pub fold_epochs: Vec<usize>,
    /// The folds' mean held-out MSE (standardized): what the refit is
    /// expected to score on a flight it has not seen.
    pub held_out_mse: f64,
    pub seconds: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FoldOutcome {
    /// The flights validated on, never trained on.
    pub held_out: Vec<PathBuf>,
    pub train_windows: usize,
    pub val_windows: usize,
    /// Per seed: epochs run, the selected epoch and its held-out MSE.
    pub runs: Vec<FoldRun>,
    /// Held-out MSE (standardized) of the ridge fitted on the same flights.
    pub linear_val_mse: f64,
    /// Held-out MSE (standardized) of predicting the training mean: what
    /// an MSE of 1 means on these flights.
    pub mean_val_mse: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FoldRun {
    pub seed: u64,
    pub epochs: usize,
    pub best_epoch: usize,
    pub val_mse: f64,
}

impl FoldOutcome {
    fn model_mse(&self) -> f64 {
        self.runs.iter().map(|r| r.val_mse).sum::<f64>() / self.runs.len().max(1) as f64
    }
}

impl CrossValidation {
    /// Held-out MSE over folds (each fold the mean of its seeds): the
    /// model's, the ridge's, the training mean's.
    pub fn means(&self) -> (f64, f64, f64) {
        let n = self.folds.len().max(1) as f64;
        let sum = |f: fn(&FoldOutcome) -> f64| self.folds.iter().map(f).sum::<f64>() / n;
        (sum(FoldOutcome::model_mse), sum(|f| f.linear_val_mse), sum(|f| f.mean_val_mse))
    }

    pub fn table(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        for (k, f) in self.folds.iter().enumerate() {
            let names: Vec<String> = f.held_out.iter().map(|p| p.display().to_string()).collect();
            let epochs: Vec<String> = f.runs.iter().map(|r| r.best_epoch.to_string()).collect();
            let _ = writeln!(
                out,
                "fold {}: held out {} ({} windows; trained on {}): {} {:.4}, linear {:.4}, mean {:.4}; selected epochs {}",
                k + 1,
                names.join(", "),
                f.val_windows,
                f.train_windows,
                self.model,
                f.model_mse(),
                f.linear_val_mse,
                f.mean_val_mse,
                epochs.join(",")
            );
        }
        let (model, linear, mean) = self.means();
        let _ = writeln!(
            out,
            "held-out MSE over {} folds (standardized, mean of seeds): {} {model:.4}, linear {linear:.4}, mean {mean:.4}",
            self.folds.len(),
            self.model
        );
        for r in &self.chosen {
            let epochs: Vec<String> = r.fold_epochs.iter().map(usize::to_string).collect();
            let made = match r.rule {
                SelectionRule::RefitMedianEpoch => format!(
                    "refit on every flight for {} epochs (the median of the folds' {})",
                    r.epochs,
                    epochs.join(",")
                ),
                SelectionRule::Ensemble => format!(
                    "the ensemble of the {} fold models (their selected epochs {})",
                    r.fold_epochs.len(),
                    epochs.join(",")
                ),
            };
            let _ = writeln!(
                out,
                "{} seed {}: {made}, held-out MSE {:.4} over the folds, {:.1} s -> {}",
                self.model,
                r.seed,
                r.held_out_mse,
                r.seconds,
                r.path.display()
            );
        }
        out
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct KeptInput {
    /// The feature column of a window.
    pub column: usize,
    pub label: String,
    pub score: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PruneOutcome {
    pub kept: Vec<KeptInput>,
    /// The score of the best input dropped (none when every input is kept):
    /// every kept input scores at least this.
    pub highest_dropped_score: Option<f64>,
    pub inputs_before: usize,
    /// Edges of every layer before pruning, and those kept.
    pub edges_before: usize,
    pub edges_kept: usize,
    /// Validation MSE (standardized) of the model, of the pruned network
    /// before retraining, and after.
    pub val_mse_before: f64,
    pub val_mse_pruned: f64,
    pub val_mse_after: f64,
    pub epochs: usize,
    /// Whether the retrained weights were kept: they are not where
    /// validation was better before retraining.
    pub retraining_kept: bool,
}

impl PruneOutcome {
    /// The kept inputs and the validation errors, `out` being where the pruned model went.
    pub fn table(&self, out_path: &std::path::Path) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let dropped = self
            .highest_dropped_score
            .map(|s| format!("; the highest dropped scores {s:.4}"))
            .unwrap_or_default();
        let _ = writeln!(
            out,
            "kept {} of {} inputs (pykan attribution score{dropped}):",
            self.kept.len(),
            self.inputs_before
        );
        for k in &self.kept {
            let _ = writeln!(out, "  {:<24} column {:>3}  score {:.4}", k.label, k.column, k.score);
        }
        let _ = writeln!(out, "kept {} of {} edges", self.edges_kept, self.edges_before);
        let _ = writeln!(
            out,
            "validation MSE (standardized): {:.4} before, {:.4} pruned, {:.4} after {} epochs of retraining{} -> {}",
            self.val_mse_before,
            self.val_mse_pruned,
            self.val_mse_after,
            self.epochs,
            if self.retraining_kept { "" } else { " (undone: validation was better before it)" },
            out_path.display()
        );
        out
    }
}
