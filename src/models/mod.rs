//! The study's two models behind one small trait, so that the trainer, the
//! model file and the benchmark never name a concrete model. Models know
//! nothing of training: `train` (the trainer and the model file) builds on
//! this module, never the other way round.
//!
//! Models are generic over the float type: training runs in `f32` (twice the
//! SIMD lanes and half the memory traffic of `f64`, and what PyTorch uses),
//! while the finite-difference checks and the reference fixture run the very
//! same code in `f64`, where central differences are accurate to ~1e-8.

pub mod kan;
mod kan_sparsity;
mod kind;
pub mod layers;
pub mod linear;
pub mod mlp;

use anyhow::{bail, ensure, Result};
use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};

pub use kan::{Kan, KanConfig};
pub use kind::ModelKind;
pub use linear::Ridge;
pub use mlp::{Mlp, MlpConfig};

/// The float types the models run in.
pub trait Real: ndarray::NdFloat + num_traits::Float + Default + Send + Sync {
    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
    /// The logistic sigmoid 1 / (1 + e^-x). The KAN's silu branch takes one
    /// per edge input, so f32 (training) computes it in plain arithmetic that
    /// a loop over a slice turns into SIMD (`exp_f32`); f64 (the reference
    /// fixture, finite differences, reports) keeps libm's exp.
    fn sigmoid(self) -> Self;
    /// A whole number 0 <= self < 2^23 as u32, vectorizable for f32 (see
    /// `small_integer_bits`).
    fn small_index(self) -> u32;
}

impl Real for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    #[inline(always)]
    fn sigmoid(self) -> Self {
        1.0 / (1.0 + exp_f32(-self))
    }
    #[inline(always)]
    fn small_index(self) -> u32 {
        small_integer_bits(self)
    }
}

impl Real for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn sigmoid(self) -> Self {
        1.0 / (1.0 + (-self).exp())
    }
    #[inline(always)]
    fn small_index(self) -> u32 {
        self as u32
    }
}

/// e^x in f32 without a libm call or a branch, so that loops over slices
/// vectorize: Cephes' `expf` (x = n ln 2 + r with |r| <= ln 2 / 2, ln 2 in
/// two parts, a degree-7 polynomial for e^r, 2^n built in the exponent
/// bits), within 2 ulp of the exact value for x in [-87, 88]; x is clamped
/// to that range (e^-87 = 1.6e-38 and e^88 = 1.7e38 stay normal, and
/// 2^n with -125 <= n <= 127 is a normal power of two); NaN stays NaN.
#[inline(always)]
pub(crate) fn exp_f32(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E + 0.5).floor();
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = ((((1.987_569_1e-4 * r + 1.398_2e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 0.5;
    let e_r = p * r * r + r + 1.0;
    e_r * f32::from_bits(small_integer_bits(n + 127.0) << 23)
}

/// The integer n (0 <= n < 2^23, held exactly in an f32) as u32, in float
/// and bit operations: n + 2^23 has n as its mantissa bits. `as u32` would
/// be right too, but its saturating conversion kept 8 scalar instructions
/// where this compiles to vector ones.
#[inline(always)]
pub(crate) fn small_integer_bits(n: f32) -> u32 {
    (n + 8_388_608.0).to_bits() & 0x007f_ffff
}

/// Training mode uses batch statistics and dropout; evaluation uses running
/// statistics and no dropout (PyTorch's `train()` / `eval()`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Train,
    Eval,
}

/// One trainable tensor and its accumulated gradient, flat, for the optimiser.
pub struct Parameter<'a, F> {
    pub value: &'a mut [F],
    pub grad: &'a [F],
}

/// A named tensor of a model's state, as stored in the model file (f64, so
/// f32 weights round-trip exactly).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

impl NamedTensor {
    pub fn new<F: Real>(
        name: impl Into<String>,
        shape: &[usize],
        data: impl IntoIterator<Item = F>,
    ) -> NamedTensor {
        NamedTensor {
            name: name.into(),
            shape: shape.to_vec(),
            data: data.into_iter().map(Real::to_f64).collect(),
        }
    }
}

/// Finds tensor `name` of the given shape in `tensors` and copies it into `dst`.
pub(crate) fn load_tensor<F: Real>(
    tensors: &[NamedTensor],
    name: &str,
    shape: &[usize],
    dst: &mut [F],
) -> Result<()> {
    let Some(t) = tensors.iter().find(|t| t.name == name) else {
        bail!("model state has no tensor {name:?}");
    };
    ensure!(
        t.shape == shape && t.data.len() == dst.len(),
        "tensor {name:?} has shape {:?} with {} values; this architecture needs {shape:?}",
        t.shape,
        t.data.len()
    );
    for (d, s) in dst.iter_mut().zip(&t.data) {
        *d = F::from_f64(*s);
    }
    Ok(())
}

/// The architecture of a model, enough to rebuild it before loading weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Architecture {
    Mlp(MlpConfig),
    Kan(KanConfig),
}

impl Architecture {
    /// The study's architecture of `kind`, with the input layer sized for
    /// `inputs` features (6 channels x W samples; 60 for the study's W = 10).
    pub fn study(kind: ModelKind, inputs: usize) -> Architecture {
        match kind {
            ModelKind::Mlp => Architecture::Mlp(MlpConfig { inputs, ..MlpConfig::default() }),
            ModelKind::Kan => {
                let mut config = KanConfig::default();
                config.width[0] = inputs;
                Architecture::Kan(config)
            }
        }
    }

    /// The same architecture with a variance head: one log-variance output
    /// per target beside it (see [`mse_and_nll_loss`]).
    pub fn with_variance_head(mut self) -> Architecture {
        let targets = self.outputs();
        match &mut self {
            Architecture::Mlp(c) => c.outputs = 2 * targets,
            // `KanConfig::width` always holds the input and output layers.
            Architecture::Kan(c) => *c.width.last_mut().expect("a KAN has an output layer") = 2 * targets,
        }
        self
    }

    /// Values per sample the model outputs.
    pub fn outputs(&self) -> usize {
        match self {
            Architecture::Mlp(c) => c.outputs,
            Architecture::Kan(c) => c.width.last().copied().unwrap_or(0),
        }
    }

    pub fn kind(&self) -> ModelKind {
        match self {
            Architecture::Mlp(_) => ModelKind::Mlp,
            Architecture::Kan(_) => ModelKind::Kan,
        }
    }

    pub fn name(&self) -> &'static str {
        self.kind().name()
    }

    /// Features per sample the model takes.
    pub fn inputs(&self) -> usize {
        match self {
            Architecture::Mlp(c) => c.inputs,
            Architecture::Kan(c) => c.width[0],
        }
    }

    /// A freshly initialised model of this architecture.
    pub fn build<F: Real>(&self, seed: u64) -> Result<Box<dyn Model<F>>> {
        Ok(match self {
            Architecture::Mlp(c) => Box::new(Mlp::new(c.clone(), seed)?),
            Architecture::Kan(c) => Box::new(Kan::new(c.clone(), seed)?),
        })
    }
}

/// What the trainer, the model file and the benchmark need from a model.
pub trait Model<F: Real>: Send {
    fn architecture(&self) -> Architecture;

    /// Runs a batch (rows are samples) and keeps what `backward` needs.
    fn forward(&mut self, input: ArrayView2<F>, mode: Mode) -> Array2<F>;

    /// Back-propagates `grad_output` (d loss / d output of the last
    /// `forward`), adding parameter gradients to the accumulated ones.
    /// Returns d loss / d input when `want_input_grad`.
    fn backward(&mut self, grad_output: ArrayView2<F>, want_input_grad: bool) -> Option<Array2<F>>;

    fn zero_grad(&mut self);

    /// Adds λ times pykan's sparsity penalty of each forward's batch to the
    /// loss `backward` differentiates (KANs only: an MLP has no edges).
    fn set_sparsity(&mut self, _weight: f64) -> Result<()> {
        bail!("--sparsity regularises a KAN's edges; the {} has none", self.architecture().name())
    }

    /// λ times the sparsity penalty of the last forward's batch, for models
    /// that have one.
    fn sparsity_penalty(&self) -> Option<f64> {
        None
    }

    /// Trainable tensors in a fixed order, with their gradients.
    fn parameters(&mut self) -> Vec<Parameter<'_, F>>;

    /// Count of values that receive a gradient.
    fn trainable_parameters(&self) -> usize;

    /// What pykan's `sum(p.numel() for p in model.parameters())` would count
    /// for the same model (the study's 8,444), where that applies.
    fn pykan_equivalent_parameters(&self) -> Option<usize>;

    /// The learned one-dimensional functions of `layer` sampled at `xs`,
    /// (inputs, outputs, xs), for models that have such edges (the KAN).
    fn edge_functions(&self, _layer: usize, _xs: &[f64]) -> Option<ndarray::Array3<f64>> {
        None
    }

    /// Each edge's output for each row of `x` (samples, inputs), shaped
    /// (samples, inputs, outputs), for models that have such edges.
    fn edge_activations(&self, _layer: usize, _x: ArrayView2<f64>) -> Option<ndarray::Array3<f64>> {
        None
    }

    /// Full state (weights and non-trainable state such as knots and
    /// running statistics).
    fn tensors(&self) -> Vec<NamedTensor>;

    /// Restores state written by `tensors`; names and shapes must match.
    fn load_tensors(&mut self, tensors: &[NamedTensor]) -> Result<()>;
}

/// Mean squared error over all elements (PyTorch's `MSELoss`) and its
/// gradient with respect to `prediction`.
pub fn mse_loss<F: Real>(prediction: ArrayView2<F>, target: ArrayView2<F>) -> (F, Array2<F>) {
    let n = F::from_f64(prediction.len().max(1) as f64);
    let diff = &prediction - &target;
    let loss = diff.iter().fold(F::zero(), |acc, d| acc + *d * *d) / n;
    let grad = diff * (F::from_f64(2.0) / n);
    (loss, grad)
}

/// Log-variances are clamped to this magnitude (standardized units) in the
/// loss, so a wild output can neither overflow `exp` in f32 nor claim an
/// error of 1e-3 σ; the gradient is zero beyond it.
pub const LOG_VARIANCE_LIMIT: f64 = 12.0;

/// The loss of a network with a variance head: outputs (n, 2k) are k means
/// then k log-variances s for targets (n, k). It is the mean squared error
/// of the means plus `nll_weight` times the Gaussian negative log-likelihood
/// `0.5 (s + r² e^-s)` of the residuals r = y - μ, both averaged over the n k
/// values, with μ detached in the likelihood (TLIO's and AirIO's choice:
/// the means are learned by the point loss alone, so they are what a network
/// without the head learns, and the head learns how large their errors are).
/// Returns the loss and its gradient with respect to the outputs.
pub fn mse_and_nll_loss<F: Real>(
    prediction: ArrayView2<F>,
    target: ArrayView2<F>,
    nll_weight: F,
) -> (F, Array2<F>) {
    let k = target.ncols();
    debug_assert_eq!(prediction.ncols(), 2 * k, "k means and k log-variances");
    let n = F::from_f64(target.len().max(1) as f64);
    let half = F::from_f64(0.5);
    let limit = F::from_f64(LOG_VARIANCE_LIMIT);
    let mut grad = Array2::<F>::zeros(prediction.raw_dim());
    let mut loss = F::zero();
    for ((p, y), mut g) in prediction.rows().into_iter().zip(target.rows()).zip(grad.rows_mut()) {
        for axis in 0..k {
            let residual = y[axis] - p[axis];
            let raw = p[k + axis];
            let s = raw.max(-limit).min(limit);
            let precision = (-s).exp();
            loss = loss + residual * residual + nll_weight * half * (s + residual * residual * precision);
            g[axis] = F::from_f64(-2.0) * residual / n;
            if raw.abs() < limit {
                g[k + axis] = nll_weight * half * (F::one() - residual * residual * precision) / n;
            }
        }
    }
    (loss / n, grad)
}

#[cfg(test)]
pub(crate) mod gradcheck {
    //! Central finite differences in f64, shared by every layer's test.
    use super::{Mode, Model};
    use ndarray::{Array2, ArrayView2};

    /// Largest relative error between `analytic` and the central difference
    /// of `loss` with respect to each value of `values` (h = 1e-6).
    pub fn check(values: &mut [f64], analytic: &[f64], mut loss: impl FnMut(&[f64]) -> f64) -> f64 {
        assert_eq!(values.len(), analytic.len());
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for i in 0..values.len() {
            let orig = values[i];
            values[i] = orig + h;
            let up = loss(values);
            values[i] = orig - h;
            let down = loss(values);
            values[i] = orig;
            let numeric = (up - down) / (2.0 * h);
            let err = (numeric - analytic[i]).abs() / (numeric.abs().max(analytic[i].abs()).max(1e-4));
            worst = worst.max(err);
        }
        worst
    }

    /// A fixed projection of a layer's output to a scalar, so every output
    /// element gets a distinct gradient.
    pub fn projection(rows: usize, cols: usize) -> Array2<f64> {
        Array2::from_shape_fn((rows, cols), |(r, c)| ((r * 7 + c * 3) % 11) as f64 / 11.0 - 0.4)
    }

    pub fn project(out: ArrayView2<f64>, proj: &Array2<f64>) -> f64 {
        (&out * proj).sum()
    }

    /// Worst relative errors of a whole model's analytic gradients (input,
    /// then each trainable tensor in `parameters()` order, paired with the
    /// tensor's largest gradient magnitude) against central
    /// differences of a fixed projection of its training-mode output. Each
    /// loss evaluation runs on a fresh clone, so random state (dropout
    /// masks) replays identically.
    pub fn check_model<M: Model<f64> + Clone>(
        model: &M,
        x: &Array2<f64>,
        outputs: usize,
    ) -> (f64, Vec<(f64, f64)>) {
        let proj = projection(x.nrows(), outputs);
        let loss = |m: &M, x: &Array2<f64>| project(m.clone().forward(x.view(), Mode::Train).view(), &proj);
        let mut trained = model.clone();
        trained.forward(x.view(), Mode::Train);
        let dx = trained.backward(proj.view(), true).expect("input gradient was requested");
        let mut xv = x.iter().copied().collect::<Vec<_>>();
        let input_err = check(&mut xv, dx.as_slice().expect("fresh array"), |v| {
            loss(model, &Array2::from_shape_vec(x.raw_dim(), v.to_vec()).expect("same shape"))
        });
        let grads: Vec<Vec<f64>> = trained.parameters().iter().map(|p| p.grad.to_vec()).collect();
        let param_errs = grads
            .iter()
            .enumerate()
            .map(|(k, g)| {
                let mut probe = model.clone();
                let mut values = probe.parameters()[k].value.to_vec();
                let err = check(&mut values, g, |v| {
                    probe.parameters()[k].value.copy_from_slice(v);
                    loss(&probe, x)
                });
                (err, g.iter().fold(0.0f64, |m, v| m.max(v.abs())))
            })
            .collect();
        (input_err, param_errs)
    }

    /// Deterministic inputs spread over [-scale, scale].
    pub fn inputs(rows: usize, cols: usize, scale: f64) -> Array2<f64> {
        Array2::from_shape_fn((rows, cols), |(r, c)| {
            scale * (((r * 31 + c * 17 + 5) % 97) as f64 / 48.0 - 1.0)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `exp_f32` against f64's exp over its whole range, and at the clamp.
    #[test]
    fn exp_f32_is_within_two_ulp_of_the_exact_value() {
        let mut worst_ulps: f64 = 0.0;
        for k in 0..=1_750_000 {
            let x = -87.0 + k as f32 * 1e-4;
            let exact = f64::from(x).exp();
            let ulp = f64::from(f32::EPSILON) * exact;
            worst_ulps = worst_ulps.max((f64::from(exp_f32(x)) - exact).abs() / ulp);
        }
        assert!(worst_ulps <= 2.0, "{worst_ulps} ulp");
        assert_eq!(exp_f32(-1000.0), exp_f32(-87.0));
        assert!(exp_f32(1000.0).is_finite() && exp_f32(f32::NAN).is_nan());
        assert!((f32::sigmoid(0.0) - 0.5).abs() < 1e-7 && f32::sigmoid(-200.0) >= 0.0);
        for n in [0u32, 1, 11, 254, (1 << 23) - 1] {
            assert_eq!((n as f32).small_index(), n);
            assert_eq!((n as f64).small_index(), n);
        }
    }

    /// The means' gradient is that of their squared error alone (the
    /// likelihood sees them detached) and the log-variances' that of the
    /// likelihood: both checked against central differences of those terms.
    /// The point loss against the mean of the squared errors summed by
    /// hand, and its gradient against finite differences.
    #[test]
    fn mse_loss_is_the_mean_squared_error_and_its_gradient() {
        let (n, k) = (4, 3);
        let target = gradcheck::inputs(n, k, 1.5);
        let prediction =
            Array2::from_shape_fn((n, k), |(r, c)| target[[r, c]] + 0.25 * ((r * 3 + c) % 5) as f64 - 0.4);
        let (loss, grad) = mse_loss(prediction.view(), target.view());
        let mut squares = 0.0;
        for (p, y) in prediction.iter().zip(target.iter()) {
            squares += (p - y) * (p - y);
        }
        assert!((loss - squares / (n * k) as f64).abs() < 1e-15, "{loss}");
        let objective = |values: &[f64]| {
            let p = Array2::from_shape_vec((n, k), values.to_vec()).unwrap();
            p.iter().zip(target.iter()).map(|(p, y)| (p - y) * (p - y)).sum::<f64>() / (n * k) as f64
        };
        let mut values: Vec<f64> = prediction.iter().copied().collect();
        let worst = gradcheck::check(&mut values, grad.as_slice().unwrap(), objective);
        assert!(worst < 1e-6, "worst relative error {worst}");
    }

    #[test]
    fn mse_and_nll_gradients_match_finite_differences() {
        let (n, k) = (5, 3);
        let target = gradcheck::inputs(n, k, 1.5);
        let prediction = Array2::from_shape_fn((n, 2 * k), |(r, c)| {
            if c < k {
                target[[r, c]] + 0.3 * ((r * 5 + c) % 7) as f64 / 7.0 - 0.1
            } else {
                ((r * 3 + c) % 9) as f64 / 3.0 - 1.5
            }
        });
        let weight = 0.7;
        let (loss, grad) = mse_and_nll_loss(prediction.view(), target.view(), weight);
        let frozen = prediction.clone();
        // The objective whose gradient the loss claims: MSE of the live
        // means, plus the likelihood with the means frozen at `frozen`'s.
        let objective = |values: &[f64]| {
            let p = Array2::from_shape_vec((n, 2 * k), values.to_vec()).unwrap();
            let mut total = 0.0;
            for r in 0..n {
                for c in 0..k {
                    let live = target[[r, c]] - p[[r, c]];
                    let held = target[[r, c]] - frozen[[r, c]];
                    let s = p[[r, k + c]];
                    total += live * live + weight * 0.5 * (s + held * held * (-s).exp());
                }
            }
            total / (n * k) as f64
        };
        let mut values: Vec<f64> = prediction.iter().copied().collect();
        assert!((objective(&values) - loss).abs() < 1e-12);
        let worst = gradcheck::check(&mut values, grad.as_slice().unwrap(), objective);
        assert!(worst < 1e-6, "worst relative error {worst}");
        // The likelihood's minimum in s is the log of the squared residual.
        let r: f64 = 0.4;
        let at = |s: f64| {
            let p = ndarray::array![[0.0, s]];
            mse_and_nll_loss(p.view(), ndarray::array![[r]].view(), 1.0).1[[0, 1]]
        };
        assert!(
            at((r * r).ln()).abs() < 1e-12 && at((r * r).ln() - 0.5) < 0.0 && at((r * r).ln() + 0.5) > 0.0
        );
        // Beyond the clamp the log-variance gets no gradient.
        assert_eq!(at(LOG_VARIANCE_LIMIT + 1.0), 0.0);
    }

    #[test]
    fn a_variance_head_doubles_the_outputs_of_either_model() {
        for kind in ModelKind::ALL {
            let arch = Architecture::study(kind, 60);
            assert_eq!(arch.outputs(), 3);
            let headed = arch.with_variance_head();
            assert_eq!((headed.outputs(), headed.inputs()), (6, 60));
            let mut model = headed.build::<f64>(1).unwrap();
            assert_eq!(model.forward(gradcheck::inputs(4, 60, 1.0).view(), Mode::Eval).dim(), (4, 6));
        }
    }

    /// The model file's `kind` tag (serde's name of the variant) is the
    /// kind's one name, so a file and a command line never disagree.
    #[test]
    fn the_model_file_tag_is_the_kind_name() {
        for kind in ModelKind::ALL {
            let architecture = Architecture::study(kind, 60);
            assert_eq!(architecture.kind(), kind);
            let json = serde_json::to_value(&architecture).unwrap();
            assert_eq!(json["kind"], kind.name());
        }
    }
}
