//! The study's MLP: 60 -> 256 -> 128 -> 64 -> 3, each hidden layer followed
//! by BatchNorm, ReLU and Dropout(0.1).

use super::layers::{BatchNorm1d, Linear, ReluDropout};
use super::{Architecture, Mode, Model, NamedTensor, Parameter, Real};
use anyhow::{ensure, Result};
use ndarray::{Array2, ArrayView2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MlpConfig {
    pub inputs: usize,
    pub hidden: Vec<usize>,
    pub outputs: usize,
    pub dropout: f64,
    pub batchnorm_momentum: f64,
    pub batchnorm_eps: f64,
}

impl Default for MlpConfig {
    /// The study's network for W = 10.
    fn default() -> Self {
        MlpConfig {
            inputs: 60,
            hidden: vec![256, 128, 64],
            outputs: 3,
            dropout: 0.1,
            batchnorm_momentum: 0.1,
            batchnorm_eps: 1e-5,
        }
    }
}

#[derive(Debug, Clone)]
struct HiddenBlock<F> {
    linear: Linear<F>,
    norm: BatchNorm1d<F>,
    activation: ReluDropout<F>,
}

#[derive(Debug, Clone)]
pub struct Mlp<F> {
    config: MlpConfig,
    blocks: Vec<HiddenBlock<F>>,
    head: Linear<F>,
    /// Draws the dropout masks; part of the model so a clone replays them.
    dropout_rng: ChaCha8Rng,
}

impl<F: Real> Mlp<F> {
    pub fn new(config: MlpConfig, seed: u64) -> Result<Mlp<F>> {
        ensure!(config.inputs > 0 && config.outputs > 0, "MLP needs at least one input and one output");
        ensure!((0.0..1.0).contains(&config.dropout), "dropout must be in [0, 1), got {}", config.dropout);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut width = config.inputs;
        let mut blocks = Vec::new();
        for &h in &config.hidden {
            ensure!(h > 0, "MLP hidden widths must be positive");
            blocks.push(HiddenBlock {
                linear: Linear::new(width, h, &mut rng),
                norm: BatchNorm1d::new(h, config.batchnorm_momentum, config.batchnorm_eps),
                activation: ReluDropout::new(config.dropout),
            });
            width = h;
        }
        let head = Linear::new(width, config.outputs, &mut rng);
        let dropout_rng = ChaCha8Rng::seed_from_u64(seed ^ 0xD50F_0F7D);
        Ok(Mlp { config, blocks, head, dropout_rng })
    }

    /// Training-mode forward with the given dropout factors per hidden
    /// layer instead of random ones: how the reference fixture replays
    /// PyTorch's masks.
    pub fn forward_with_dropout_masks(&mut self, input: ArrayView2<F>, masks: &[Array2<F>]) -> Array2<F> {
        assert_eq!(masks.len(), self.blocks.len(), "one dropout mask per hidden layer");
        self.run(input, Mode::Train, Some(masks))
    }

    fn run(&mut self, input: ArrayView2<F>, mode: Mode, masks: Option<&[Array2<F>]>) -> Array2<F> {
        let train = mode == Mode::Train;
        let mut x = input.to_owned();
        for (l, block) in self.blocks.iter_mut().enumerate() {
            let h = block.linear.forward(x.view());
            let h = block.norm.forward(h.view(), train);
            let drawn;
            let dropout = match (train, masks) {
                (false, _) => None,
                (true, Some(m)) => Some(&m[l]),
                (true, None) => {
                    drawn = block.activation.draw_dropout_mask(h.dim(), &mut self.dropout_rng);
                    Some(&drawn)
                }
            };
            x = block.activation.forward(h.view(), dropout);
        }
        self.head.forward(x.view())
    }
}

impl<F: Real> Model<F> for Mlp<F> {
    fn architecture(&self) -> Architecture {
        Architecture::Mlp(self.config.clone())
    }

    fn forward(&mut self, input: ArrayView2<F>, mode: Mode) -> Array2<F> {
        self.run(input, mode, None)
    }

    fn backward(&mut self, grad_output: ArrayView2<F>, want_input_grad: bool) -> Option<Array2<F>> {
        let n_blocks = self.blocks.len();
        let mut grad = self.head.backward(grad_output, n_blocks > 0 || want_input_grad);
        for (l, block) in self.blocks.iter_mut().enumerate().rev() {
            // The head asked for an input gradient because blocks follow.
            let g = grad.take().expect("input gradient requested for every layer above the first");
            let g = block.activation.backward(g.view());
            let g = block.norm.backward(g.view());
            grad = block.linear.backward(g.view(), l > 0 || want_input_grad);
        }
        grad
    }

    fn zero_grad(&mut self) {
        self.head.zero_grad();
        for b in &mut self.blocks {
            b.linear.zero_grad();
            b.norm.zero_grad();
        }
    }

    fn parameters(&mut self) -> Vec<Parameter<'_, F>> {
        let mut out = Vec::new();
        for b in &mut self.blocks {
            out.extend(b.linear.parameters());
            out.extend(b.norm.parameters());
        }
        out.extend(self.head.parameters());
        out
    }

    fn trainable_parameters(&self) -> usize {
        let hidden: usize =
            self.blocks.iter().map(|b| b.linear.trainable_parameters() + b.norm.trainable_parameters()).sum();
        hidden + self.head.trainable_parameters()
    }

    fn pykan_equivalent_parameters(&self) -> Option<usize> {
        None
    }

    /// Names follow PyTorch's `nn.Sequential` of the reference script:
    /// blocks of (Linear, BatchNorm1d, ReLU, Dropout) at indices 4l, 4l+1.
    fn tensors(&self) -> Vec<NamedTensor> {
        let mut out = Vec::new();
        for (l, b) in self.blocks.iter().enumerate() {
            out.extend(b.linear.tensors(&format!("net.{}", 4 * l)));
            out.extend(b.norm.tensors(&format!("net.{}", 4 * l + 1)));
        }
        out.extend(self.head.tensors(&format!("net.{}", 4 * self.blocks.len())));
        out
    }

    fn load_tensors(&mut self, tensors: &[NamedTensor]) -> Result<()> {
        for (l, b) in self.blocks.iter_mut().enumerate() {
            b.linear.load_tensors(tensors, &format!("net.{}", 4 * l))?;
            b.norm.load_tensors(tensors, &format!("net.{}", 4 * l + 1))?;
        }
        let head = format!("net.{}", 4 * self.blocks.len());
        self.head.load_tensors(tensors, &head)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::gradcheck::{check_model, inputs};

    #[test]
    fn study_mlp_has_57859_trainable_parameters() {
        let mlp = Mlp::<f32>::new(MlpConfig::default(), 42).unwrap();
        assert_eq!(mlp.trainable_parameters(), 57_859);
        let total: usize = Mlp::<f32>::new(MlpConfig::default(), 42)
            .unwrap()
            .parameters()
            .iter()
            .map(|p| p.value.len())
            .sum();
        assert_eq!(total, 57_859);
        assert_eq!(mlp.pykan_equivalent_parameters(), None);
    }

    #[test]
    fn whole_mlp_backward_matches_finite_differences_in_training_mode() {
        let config = MlpConfig { inputs: 6, hidden: vec![5, 4], outputs: 3, ..MlpConfig::default() };
        let (input_err, param_errs) =
            check_model(&Mlp::<f64>::new(config, 7).unwrap(), &inputs(8, 6, 1.0), 3);
        assert!(input_err < 1e-5, "input grad {input_err}");
        assert_eq!(param_errs.len(), 10, "weight, bias, gamma, beta per block; weight, bias of the head");
        for (k, (err, _)) in param_errs.iter().enumerate() {
            assert!(*err < 1e-5, "parameter {k} grad {err}");
        }
    }
}
