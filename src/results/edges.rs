//! The KAN's kept edges as `report` writes them: each first-layer edge with
//! the simplest polynomial that describes it, each input's effect on the
//! prediction, and that effect beside the rotor drag the ground truth shows
//! (see `eval::drag_fit`). pykan's `auto_symbolic` fits a library of forms to
//! every edge; the polynomials up to a cubic are the part of that library a
//! drag edge, a line, needs, and an R² says how well each fits.

use super::splines::SplinePanel;
use crate::eval::LineFit;
use nalgebra::{DMatrix, DVector};
use std::fmt::Write as _;

/// An edge counts as a simple form from this R² on.
const SIMPLE_R2: f64 = 0.99;
/// The highest polynomial degree tried.
const MAX_DEGREE: usize = 3;
/// Rows of the edge table.
const EDGES_SHOWN: usize = 16;
/// Rows of the input-effect table.
const INPUTS_SHOWN: usize = 16;
const AXES: [&str; 3] = ["x", "y", "z"];

/// A polynomial fitted by least squares, lowest power first.
#[derive(Debug, Clone, PartialEq)]
pub struct PolynomialFit {
    pub coefficients: Vec<f64>,
    pub r2: f64,
}

impl PolynomialFit {
    /// The least-squares polynomial of `degree` through (x, y); `None` where
    /// the points cannot determine it.
    pub fn of(x: &[f64], y: &[f64], degree: usize) -> Option<PolynomialFit> {
        if x.len() != y.len() || x.len() <= degree {
            return None;
        }
        let design = DMatrix::from_fn(x.len(), degree + 1, |i, p| x[i].powi(p as i32));
        let target = DVector::from_column_slice(y);
        let coefficients = design.clone().svd(true, true).solve(&target, 1e-12).ok()?;
        let residual = (&design * &coefficients - &target).norm_squared();
        let mean = target.mean();
        let total: f64 = y.iter().map(|v| (v - mean).powi(2)).sum();
        let r2 = if total > 0.0 { 1.0 - residual / total } else { 1.0 };
        Some(PolynomialFit { coefficients: coefficients.iter().copied().collect(), r2 })
    }

    /// The lowest degree (1 to 3) whose R² reaches [`SIMPLE_R2`], or the
    /// cubic where none does (the caller says it is not simple).
    pub fn simplest(x: &[f64], y: &[f64]) -> Option<PolynomialFit> {
        let mut best = None;
        for degree in 1..=MAX_DEGREE {
            let fit = PolynomialFit::of(x, y, degree)?;
            let simple = fit.r2 >= SIMPLE_R2;
            best = Some(fit);
            if simple {
                break;
            }
        }
        best
    }

    pub fn is_simple(&self) -> bool {
        self.r2 >= SIMPLE_R2
    }

    /// `0.41x − 0.02`, `0.1x² + 0.41x`: the highest power first, terms that
    /// round to zero left out.
    pub fn formula(&self) -> String {
        let mut out = String::new();
        for (power, &c) in self.coefficients.iter().enumerate().rev() {
            let text = format!("{:.3}", c.abs());
            if text.trim_start_matches(['0', '.']).is_empty() {
                continue;
            }
            let sign = match (out.is_empty(), c < 0.0) {
                (true, true) => "−",
                (true, false) => "",
                (false, true) => " − ",
                (false, false) => " + ",
            };
            let term = match power {
                0 => String::new(),
                1 => "x".to_string(),
                2 => "x²".to_string(),
                _ => "x³".to_string(),
            };
            let _ = write!(out, "{sign}{text}{term}");
        }
        if out.is_empty() {
            "0".to_string()
        } else {
            out
        }
    }
}

impl SplinePanel {
    /// report.md's sections on the kept edges, the inputs' effects and the
    /// rotor drag; empty for a panel written before they were stored.
    pub fn edges_markdown(&self) -> String {
        let mut md = String::new();
        if self.inputs.iter().all(|i| i.edge_importance.is_empty()) {
            return md;
        }
        self.write_edges(&mut md);
        if self.responses.len() == self.inputs.len() {
            self.write_effects(&mut md);
            self.write_drag(&mut md);
        }
        md
    }

    fn write_edges(&self, md: &mut String) {
        let total: usize = self.inputs.iter().map(|i| i.edge_importance.len()).sum();
        // Each kept edge with its simplest form, fitted once.
        let mut edges: Vec<(usize, usize, f64, Option<PolynomialFit>)> = self
            .inputs
            .iter()
            .enumerate()
            .flat_map(|(i, input)| input.edge_importance.iter().enumerate().map(move |(o, &m)| (i, o, m)))
            .filter(|e| e.2 > 0.0)
            .map(|(i, o, m)| (i, o, m, PolynomialFit::simplest(&self.x, &self.inputs[i].edges[o])))
            .collect();
        edges.sort_by(|a, b| b.2.total_cmp(&a.2));
        let simple = edges.iter().filter(|e| e.3.as_ref().is_some_and(PolynomialFit::is_simple)).count();
        // Writing into a String cannot fail.
        let _ = writeln!(
            md,
            "## KAN first-layer edges\n\n{} of {total} edges kept ({} inputs); {simple} of them are a line, \
             a quadratic or a cubic to R² ≥ {SIMPLE_R2} over x in [{:.0}, {:.0}] (standardized input). The \
             {} with the largest mean |φ| over the windows:\n",
            edges.len(),
            self.inputs.len(),
            self.x.first().copied().unwrap_or_default(),
            self.x.last().copied().unwrap_or_default(),
            edges.len().min(EDGES_SHOWN),
        );
        let _ = writeln!(md, "| edge | mean abs φ | form | R² |\n|---|---|---|---|");
        for (i, o, importance, fit) in edges.iter().take(EDGES_SHOWN) {
            let (form, r2) = match fit {
                Some(fit) if fit.is_simple() => (fit.formula(), fit.r2),
                Some(fit) => ("not a simple form".to_string(), fit.r2),
                None => ("-".to_string(), f64::NAN),
            };
            let _ =
                writeln!(md, "| {} → node {o} | {importance:.3} | {form} | {r2:.3} |", self.inputs[*i].label);
        }
        md.push('\n');
    }

    /// Each input's line through its response: the output axis it moves
    /// most, the slope and how straight.
    fn write_effects(&self, md: &mut String) {
        let mut order: Vec<usize> = (0..self.inputs.len()).collect();
        order.sort_by(|&a, &b| self.inputs[b].importance.total_cmp(&self.inputs[a].importance));
        let _ = writeln!(
            md,
            "## Each input's effect on the prediction\n\nOne input swept over its 2-98% range on these \
             windows, the others at their means, through the whole model (physical units: the output's per \
             the input's); the output axis it moves most, with the line through it:\n"
        );
        let _ = writeln!(md, "| input | output axis | slope | R² of a line |\n|---|---|---|---|");
        for i in order.into_iter().take(INPUTS_SHOWN) {
            let response = &self.responses[i];
            let Some((axis, fit)) = response
                .targets
                .iter()
                .enumerate()
                .filter_map(|(axis, y)| Some((axis, LineFit::of(&response.x, y)?, range(y))))
                .max_by(|a, b| a.2.total_cmp(&b.2))
                .map(|(axis, fit, _)| (axis, fit))
            else {
                continue;
            };
            let _ = writeln!(
                md,
                "| {} | {} | {:.4} | {:.3} |",
                self.inputs[i].label, AXES[axis], fit.slope, fit.r2
            );
        }
        md.push('\n');
    }

    /// The model's summed slope over its inputs of each body axis's
    /// accelerometer against the ground truth's drag on that axis.
    fn write_drag(&self, md: &mut String) {
        let Some(drag) = &self.drag else {
            return;
        };
        let _ = writeln!(
            md,
            "## Rotor drag: the model against the ground truth\n\nFrom the ground truth of the same {} windows, \
             the mean body-frame specific force against the true body velocity, f = −k v + c, per axis (rotor \
             drag makes it a line across the thrust axis, x in EuRoC's IMU frame), and the least-squares slope \
             dv/df. Beside it, the model's dv/df: the sum of the slopes of every input of that axis's \
             accelerometer (window samples and history blocks) on the same velocity axis.\n",
            drag.windows
        );
        let _ = writeln!(
            md,
            "| body axis | k from the truth [1/s] | R² | truth dv/df [s] | model Σ dv/df [s] | model inputs |\n\
             |---|---|---|---|---|---|"
        );
        for (axis, fit) in drag.axes.iter().enumerate() {
            let Some(fit) = fit else {
                continue;
            };
            let suffix = format!("accel_{}", AXES[axis]);
            let slopes: Vec<f64> = self
                .inputs
                .iter()
                .zip(&self.responses)
                .filter(|(input, _)| input.label.channel.ends_with(&suffix))
                .filter_map(|(_, r)| Some(LineFit::of(&r.x, r.targets.get(axis)?)?.slope))
                .collect();
            let model = if slopes.is_empty() {
                "-".to_string()
            } else {
                format!("{:.3}", slopes.iter().sum::<f64>())
            };
            let _ = writeln!(
                md,
                "| {} | {:.3} | {:.3} | {:.3} | {model} | {} |",
                AXES[axis],
                fit.coefficient_per_s,
                fit.r2,
                fit.velocity_per_force,
                slopes.len()
            );
        }
        md.push('\n');
    }
}

fn range(y: &[f64]) -> f64 {
    let (lo, hi) = y.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    hi - lo
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{AxisDrag, DragFit, InputResponse};
    use crate::results::inputs::{InputGroup, InputLabel};
    use crate::results::splines::SplineInput;

    fn grid() -> Vec<f64> {
        (0..41).map(|n| -2.0 + 0.1 * n as f64).collect()
    }

    #[test]
    fn the_simplest_polynomial_is_found_and_written_out() {
        let x = grid();
        let line =
            PolynomialFit::simplest(&x, &x.iter().map(|v| 0.5 * v - 0.25).collect::<Vec<_>>()).unwrap();
        assert_eq!(line.coefficients.len(), 2);
        assert!(line.is_simple() && (line.r2 - 1.0).abs() < 1e-12);
        assert_eq!(line.formula(), "0.500x − 0.250");
        let square = PolynomialFit::simplest(&x, &x.iter().map(|v| v * v).collect::<Vec<_>>()).unwrap();
        assert_eq!((square.coefficients.len(), square.formula().as_str()), (3, "1.000x²"));
        // A sine over several periods is none of them.
        let wave =
            PolynomialFit::simplest(&x, &x.iter().map(|v| (4.0 * v).sin()).collect::<Vec<_>>()).unwrap();
        assert!(!wave.is_simple() && wave.coefficients.len() == 4, "{wave:?}");
        assert!(PolynomialFit::of(&[1.0, 2.0], &[1.0, 2.0], 3).is_none());
    }

    fn input(channel: &str, sample: usize, edges: Vec<Vec<f64>>, edge_importance: Vec<f64>) -> SplineInput {
        let label = InputLabel { channel: channel.to_string(), sample, group: InputGroup::History };
        SplineInput { input: sample, label, importance: edge_importance.iter().sum(), edges, edge_importance }
    }

    #[test]
    fn the_report_lists_kept_edges_and_sums_an_axis_slopes_against_the_drag() {
        let x = grid();
        let line: Vec<f64> = x.iter().map(|v| -0.3 * v).collect();
        let wave: Vec<f64> = x.iter().map(|v| (4.0 * v).sin()).collect();
        let zero = vec![0.0; x.len()];
        let inputs = vec![
            input("history_accel_y", 0, vec![line.clone(), zero.clone()], vec![0.6, 0.0]),
            input("history_accel_y", 1, vec![wave, line], vec![0.2, 0.4]),
            input("up_z", 0, vec![zero.clone(), zero], vec![0.0, 0.0]),
        ];
        // Velocity y falls by 1.5 per unit of either accel_y input.
        let response = |column: usize| InputResponse {
            column,
            x: vec![0.0, 1.0, 2.0],
            targets: vec![vec![0.0; 3], vec![0.0, -1.5, -3.0], vec![0.0; 3]],
        };
        let drag = AxisDrag { coefficient_per_s: 0.35, r2: 0.6, velocity_per_force: -2.0 };
        let panel = SplinePanel {
            window: 1,
            x,
            inputs,
            responses: (0..3).map(response).collect(),
            drag: Some(DragFit { windows: 100, axes: [None, Some(drag), None] }),
        };
        let md = panel.edges_markdown();
        assert!(md.contains("3 of 6 edges kept (3 inputs); 2 of them are a line"), "{md}");
        // Ordered by importance, the pruned edges left out.
        let first = md.find("history_accel_y block 0 → node 0 | 0.600 | −0.300x | 1.000").expect(&md);
        let second = md.find("history_accel_y block 1 → node 1 | 0.400").expect(&md);
        assert!(first < second && md.contains("| not a simple form |"), "{md}");
        assert!(!md.contains("up_z → node"), "{md}");
        assert!(md.contains("| history_accel_y block 0 | y | -1.5000 | 1.000 |"), "{md}");
        // Two accel_y inputs of slope -1.5 each against the truth's -2.
        assert!(md.contains("| y | 0.350 | 0.600 | -2.000 | -3.000 | 2 |"), "{md}");
        // A panel from before the edges were stored has no such section.
        let old = SplinePanel {
            inputs: panel
                .inputs
                .iter()
                .cloned()
                .map(|i| SplineInput { edge_importance: vec![], ..i })
                .collect(),
            ..panel
        };
        assert_eq!(old.edges_markdown(), "");
    }
}
