//! The first-layer edge functions of a model that has them (the KAN),
//! sampled on a grid and ranked by importance over the windows the model
//! learned from, with each input's effect through the whole model and the
//! rotor drag of the same windows: the spline panel `evaluate` stores and
//! `report` draws.

use super::prepare::Prepared;
use crate::dataset::Target;
use crate::eval;
use crate::results::{input_labels, SplineInput, SplinePanel};
use crate::train::TrainedModel;
use anyhow::{ensure, Context, Result};

/// Points of the spline grid, over the standardized inputs' usual range.
const SPLINE_GRID_POINTS: usize = 121;
const SPLINE_GRID_RANGE: f64 = 3.0;
/// Training windows used for the importance scores (evenly spaced).
const IMPORTANCE_WINDOWS: usize = 2_000;

/// The first-layer edge functions of a model that has them (the KAN), one
/// per input, each labelled with what the feature layout says it is.
pub(crate) fn spline_panel(model: &mut TrainedModel, prepared: &Prepared) -> Result<Option<SplinePanel>> {
    let x: Vec<f64> = (0..SPLINE_GRID_POINTS)
        .map(|n| -SPLINE_GRID_RANGE + 2.0 * SPLINE_GRID_RANGE * n as f64 / (SPLINE_GRID_POINTS - 1) as f64)
        .collect();
    let Some(curves) = model.model.edge_functions(0, &x) else {
        return Ok(None);
    };
    // Importance over the windows the model learned from, or, for a file it
    // only tests on, over those.
    let data = &prepared.data;
    let seen = if data.train.is_empty() { &data.test } else { &data.train };
    let columns = model.training.input_columns.as_deref();
    let train =
        crate::train::network_columns(model.scalers.feature.transform_f32(seen.features.view()), columns);
    let step = (train.nrows() / IMPORTANCE_WINDOWS).max(1);
    let sampled = train.slice(ndarray::s![..;step, ..]).mapv(f64::from);
    let sampled_rows = seen.features.slice(ndarray::s![..;step, ..]);
    let activations = model
        .model
        .edge_activations(0, sampled.view())
        .context("the model's first layer does not take these windows' features")?;
    let (inputs, outputs, _) = curves.dim();
    let all_labels = input_labels(data.options.features, data.options.window);
    let labels = match columns {
        Some(columns) => columns.iter().filter_map(|&c| all_labels.get(c).cloned()).collect(),
        None => all_labels,
    };
    ensure!(
        labels.len() == inputs,
        "the model's first layer takes {inputs} inputs, but {} features over W = {} make {}",
        data.options.features.name(),
        data.options.window,
        labels.len()
    );
    let inputs = labels
        .into_iter()
        .enumerate()
        .map(|(i, label)| {
            // Mean |phi| of each edge over the sampled windows; the node's
            // importance is their sum.
            let edge_importance: Vec<f64> = (0..outputs)
                .map(|o| {
                    activations.slice(ndarray::s![.., i, o]).iter().map(|v| v.abs()).sum::<f64>()
                        / sampled.nrows() as f64
                })
                .collect();
            SplineInput {
                input: i,
                label,
                importance: edge_importance.iter().sum(),
                edge_importance,
                edges: (0..outputs).map(|o| curves.slice(ndarray::s![i, o, ..]).to_vec()).collect(),
            }
        })
        .collect();
    let network_inputs: Vec<usize> = match columns {
        Some(columns) => columns.to_vec(),
        None => (0..data.options.feature_count()).collect(),
    };
    let responses = eval::input_responses(sampled_rows, &network_inputs, |rows| model.predict_targets(rows))?;
    let drag = match data.options.target {
        Target::BodyVelocity => data
            .options
            .layout()
            .mean_body_accel(sampled_rows)
            .map(|force| eval::drag_fit(force.view(), seen.target.slice(ndarray::s![..;step, ..]))),
        Target::WorldDp => None,
    };
    Ok(Some(SplinePanel { window: data.options.window, x, inputs, responses, drag }))
}
