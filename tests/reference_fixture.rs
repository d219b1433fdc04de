//! kanodo's models against the reference libraries: the fixtures in
//! `fixtures/reference/` were written by `scripts/reference/make_reference.py`
//! with pykan 0.2.8 and PyTorch (float64). Forward outputs, every parameter
//! gradient and the input gradient must match to 1e-5 relative.

use kanodo::models::{mse_loss, Kan, KanConfig, Mlp, MlpConfig, Mode, Model, NamedTensor};
use ndarray::Array2;
use serde::Deserialize;
use std::path::Path;

#[derive(Deserialize)]
struct Fixture {
    library: String,
    tensors: Vec<NamedTensor>,
    #[serde(default)]
    dropout_masks: Vec<NamedTensor>,
    input: NamedTensor,
    target: NamedTensor,
    output: NamedTensor,
    loss: f64,
    parameter_grads: Vec<NamedTensor>,
    input_grad: NamedTensor,
    #[serde(default)]
    eval_output_after_train_forward: Option<NamedTensor>,
    parameter_count: usize,
}

fn load(name: &str) -> Fixture {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/reference").join(format!("{name}.json"));
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn matrix(t: &NamedTensor) -> Array2<f64> {
    Array2::from_shape_vec((t.shape[0], t.shape[1]), t.data.clone()).unwrap()
}

/// Each value within 1e-5 of the reference, relative to its magnitude (or
/// to 1e-3 of the tensor's largest magnitude, for values near zero), with
/// an absolute floor of 1e-12 for tensors that are zero up to rounding (the
/// bias of a Linear layer followed by BatchNorm has gradient exactly 0).
fn assert_close(what: &str, got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        let tol = (1e-5 * w.abs().max(1e-3 * scale)).max(1e-12);
        assert!((g - w).abs() <= tol, "{what}[{k}]: kanodo {g} vs reference {w}");
    }
}

fn check_gradients(model: &mut dyn Model<f64>, fixture: &Fixture, output: &Array2<f64>) {
    let (loss, grad) = mse_loss(output.view(), matrix(&fixture.target).view());
    assert_close("loss", &[loss], &[fixture.loss]);
    model.zero_grad();
    let input_grad = model.backward(grad.view(), true).unwrap();
    assert_close("input grad", input_grad.as_slice().unwrap(), &fixture.input_grad.data);
    let params = model.parameters();
    assert_eq!(params.len(), fixture.parameter_grads.len(), "one reference gradient per trainable tensor");
    for (p, reference) in params.iter().zip(&fixture.parameter_grads) {
        assert_close(&format!("grad {}", reference.name), p.grad, &reference.data);
    }
}

#[test]
fn kan_matches_pykan_forward_and_gradients() {
    let fixture = load("kan");
    assert!(fixture.library.contains("pykan"), "{}", fixture.library);
    let mut kan = Kan::<f64>::new(KanConfig::default(), 0).unwrap();
    kan.load_tensors(&fixture.tensors).unwrap();
    assert_eq!(kan.pykan_equivalent_parameters(), Some(fixture.parameter_count));
    let out = kan.forward(matrix(&fixture.input).view(), Mode::Train);
    assert_close("output", out.as_slice().unwrap(), &fixture.output.data);
    check_gradients(&mut kan, &fixture, &out);
}

#[test]
fn mlp_matches_pytorch_forward_gradients_and_running_statistics() {
    let fixture = load("mlp");
    assert!(fixture.library.contains("torch"), "{}", fixture.library);
    let mut mlp = Mlp::<f64>::new(MlpConfig::default(), 0).unwrap();
    mlp.load_tensors(&fixture.tensors).unwrap();
    assert_eq!(mlp.trainable_parameters(), fixture.parameter_count);
    let masks: Vec<Array2<f64>> = fixture.dropout_masks.iter().map(matrix).collect();
    let out = mlp.forward_with_dropout_masks(matrix(&fixture.input).view(), &masks);
    assert_close("train-mode output", out.as_slice().unwrap(), &fixture.output.data);
    check_gradients(&mut mlp, &fixture, &out);
    // The training forward updated BatchNorm's running statistics as PyTorch's did.
    let eval = mlp.forward(matrix(&fixture.input).view(), Mode::Eval);
    let reference = fixture.eval_output_after_train_forward.as_ref().unwrap();
    assert_close("eval-mode output", eval.as_slice().unwrap(), &reference.data);
}
