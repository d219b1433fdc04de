//! The KAN's first-layer edge functions as evaluate stores them (the
//! `SPLINES_NAME` attachment) and `report` draws them.

use super::inputs::{InputGroup, InputLabel};
use crate::eval::{DragFit, InputResponse};
use serde::{Deserialize, Serialize};

/// The KAN's first-layer edge functions sampled on a grid, with how much each
/// input node contributes, so the study's interpretability claim (which IMU
/// channels and which window positions the KAN relies on) can be looked at.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SplinePanel {
    /// Samples per window (each input's label says what it is).
    pub window: usize,
    /// Grid in standardized input units (the layer's own input).
    pub x: Vec<f64>,
    pub inputs: Vec<SplineInput>,
    /// Each input's partial-dependence curve through the whole predictor,
    /// in physical units, in `inputs` order (older files have none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub responses: Vec<InputResponse>,
    /// Rotor drag fitted from the ground truth of the same windows, for
    /// body-velocity models on IMU-frame windows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drag: Option<DragFit>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SplineInput {
    pub input: usize,
    #[serde(flatten)]
    pub label: InputLabel,
    /// Mean |phi(x)| over the training windows, summed over the node's edges:
    /// how much this input moves the next layer.
    pub importance: f64,
    /// Mean |phi(x)| of each edge, one per output node of the layer (0 for
    /// a pruned edge; older files have none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub edge_importance: Vec<f64>,
    /// phi on `x`, one row per output node of the layer.
    pub edges: Vec<Vec<f64>>,
}

impl SplinePanel {
    /// Mean importance per row (IMU channel, history channel or up
    /// component) over its positions, in input order.
    pub fn channel_importance(&self) -> Vec<(String, f64)> {
        let mut rows: Vec<(String, f64, usize)> = Vec::new();
        for input in &self.inputs {
            match rows.iter_mut().find(|(name, _, _)| *name == input.label.channel) {
                Some((_, sum, count)) => {
                    *sum += input.importance;
                    *count += 1;
                }
                None => rows.push((input.label.channel.clone(), input.importance, 1)),
            }
        }
        rows.into_iter().map(|(name, sum, count)| (name, sum / count as f64)).collect()
    }

    /// Mean importance per window position over its channels (locality
    /// preference); history and up inputs are not window positions.
    pub fn importance_by_sample(&self) -> Vec<f64> {
        (0..self.window)
            .map(|s| {
                let of: Vec<f64> = self
                    .inputs
                    .iter()
                    .filter(|i| i.label.group == InputGroup::Window && i.label.sample == s)
                    .map(|i| i.importance)
                    .collect();
                of.iter().sum::<f64>() / of.len().max(1) as f64
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::FeatureSet;
    use crate::results::inputs::input_labels;

    fn panel(features: FeatureSet) -> SplinePanel {
        let inputs = input_labels(features, 2)
            .into_iter()
            .enumerate()
            .map(|(input, label)| SplineInput {
                input,
                label,
                importance: input as f64,
                edge_importance: Vec::new(),
                edges: vec![vec![0.0]],
            })
            .collect();
        SplinePanel { window: 2, x: vec![0.0], inputs, responses: Vec::new(), drag: None }
    }

    #[test]
    fn up_inputs_get_rows_of_their_own_and_stay_out_of_the_gyro_rows() {
        let rows = panel(FeatureSet::Attitude).channel_importance();
        let names: Vec<&str> = rows.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            ["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z", "up_x", "up_y", "up_z"]
        );
        // gyro_x is inputs 0 and 6; up_x is input 12 alone.
        assert_eq!(rows[0].1, 3.0);
        assert_eq!(rows[6].1, 12.0);
        assert_eq!(panel(FeatureSet::Attitude).importance_by_sample(), [2.5, 8.5]);
    }

    #[test]
    fn the_study_inputs_serialize_as_before() {
        let json = serde_json::to_string(&panel(FeatureSet::Raw).inputs[7]).unwrap();
        assert_eq!(json, r#"{"input":7,"channel":"gyro_y","sample":1,"importance":7.0,"edges":[[0.0]]}"#);
        let up = serde_json::to_value(&panel(FeatureSet::Attitude).inputs[12]).unwrap();
        assert_eq!(up["group"], "up");
        let back: SplineInput = serde_json::from_value(up).unwrap();
        assert_eq!(back.label.group, InputGroup::Up);
    }
}
