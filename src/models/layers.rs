//! The MLP's building blocks with PyTorch's semantics (Linear,
//! BatchNorm1d, ReLU, Dropout), each with its own backward pass.

use super::{load_tensor, NamedTensor, Parameter, Real};
use anyhow::Result;
use ndarray::linalg::general_mat_mul;
use ndarray::{Array1, Array2, ArrayView2, Axis};
use rand::{Rng, RngCore};
use rand_chacha::ChaCha8Rng;

/// y = x W^T + b, with W stored (out, in) as PyTorch does so that the
/// reference fixture's tensors load unchanged.
#[derive(Debug, Clone)]
pub struct Linear<F> {
    pub weight: Array2<F>,
    pub bias: Array1<F>,
    grad_weight: Array2<F>,
    grad_bias: Array1<F>,
    input: Array2<F>,
}

impl<F: Real> Linear<F> {
    /// PyTorch's default initialisation: U(-1/sqrt(in), 1/sqrt(in)) for
    /// weight and bias.
    pub fn new(inputs: usize, outputs: usize, rng: &mut ChaCha8Rng) -> Linear<F> {
        let bound = 1.0 / (inputs as f64).sqrt();
        let mut draw = || F::from_f64(rng.gen_range(-bound..bound));
        let weight = Array2::from_shape_simple_fn((outputs, inputs), &mut draw);
        let bias = Array1::from_shape_simple_fn(outputs, &mut draw);
        Linear {
            grad_weight: Array2::zeros(weight.raw_dim()),
            grad_bias: Array1::zeros(outputs),
            weight,
            bias,
            input: Array2::zeros((0, inputs)),
        }
    }

    pub fn forward(&mut self, x: ArrayView2<F>) -> Array2<F> {
        self.input = x.to_owned();
        let mut y = Array2::zeros((x.nrows(), self.weight.nrows()));
        y += &self.bias;
        general_mat_mul(F::one(), &x, &self.weight.t(), F::one(), &mut y);
        y
    }

    pub fn backward(&mut self, dy: ArrayView2<F>, want_input_grad: bool) -> Option<Array2<F>> {
        general_mat_mul(F::one(), &dy.t(), &self.input, F::one(), &mut self.grad_weight);
        self.grad_bias += &dy.sum_axis(Axis(0));
        want_input_grad.then(|| dy.dot(&self.weight))
    }

    pub fn zero_grad(&mut self) {
        self.grad_weight.fill(F::zero());
        self.grad_bias.fill(F::zero());
    }

    pub fn parameters(&mut self) -> [Parameter<'_, F>; 2] {
        [
            Parameter { value: slice_mut(&mut self.weight), grad: slice(&self.grad_weight) },
            Parameter {
                value: slice_mut1(&mut self.bias),
                grad: self.grad_bias.as_slice().expect(CONTIGUOUS),
            },
        ]
    }

    pub fn trainable_parameters(&self) -> usize {
        self.weight.len() + self.bias.len()
    }

    pub fn tensors(&self, prefix: &str) -> Vec<NamedTensor> {
        vec![
            NamedTensor::new(format!("{prefix}.weight"), self.weight.shape(), self.weight.iter().copied()),
            NamedTensor::new(format!("{prefix}.bias"), self.bias.shape(), self.bias.iter().copied()),
        ]
    }

    pub fn load_tensors(&mut self, tensors: &[NamedTensor], prefix: &str) -> Result<()> {
        let shape = self.weight.shape().to_vec();
        load_tensor(tensors, &format!("{prefix}.weight"), &shape, slice_mut(&mut self.weight))?;
        let n = self.bias.len();
        load_tensor(tensors, &format!("{prefix}.bias"), &[n], slice_mut1(&mut self.bias))
    }
}

const CONTIGUOUS: &str = "parameter arrays are created in standard layout and never re-strided";

fn slice<F>(a: &Array2<F>) -> &[F] {
    a.as_slice().expect(CONTIGUOUS)
}

fn slice_mut<F>(a: &mut Array2<F>) -> &mut [F] {
    a.as_slice_mut().expect(CONTIGUOUS)
}

fn slice_mut1<F>(a: &mut Array1<F>) -> &mut [F] {
    a.as_slice_mut().expect(CONTIGUOUS)
}

/// PyTorch's BatchNorm1d: batch statistics (biased variance) in training,
/// running statistics updated with the unbiased variance, momentum 0.1,
/// eps 1e-5.
#[derive(Debug, Clone)]
pub struct BatchNorm1d<F> {
    pub gamma: Array1<F>,
    pub beta: Array1<F>,
    pub running_mean: Array1<F>,
    pub running_var: Array1<F>,
    momentum: F,
    eps: F,
    grad_gamma: Array1<F>,
    grad_beta: Array1<F>,
    /// Normalised input of the last forward.
    x_hat: Array2<F>,
    /// 1/sqrt(var + eps) used by the last forward (batch or running).
    inv_std: Array1<F>,
    last_mode_train: bool,
}

impl<F: Real> BatchNorm1d<F> {
    pub fn new(features: usize, momentum: f64, eps: f64) -> BatchNorm1d<F> {
        BatchNorm1d {
            gamma: Array1::ones(features),
            beta: Array1::zeros(features),
            running_mean: Array1::zeros(features),
            running_var: Array1::ones(features),
            momentum: F::from_f64(momentum),
            eps: F::from_f64(eps),
            grad_gamma: Array1::zeros(features),
            grad_beta: Array1::zeros(features),
            x_hat: Array2::zeros((0, features)),
            inv_std: Array1::zeros(features),
            last_mode_train: false,
        }
    }

    pub fn forward(&mut self, x: ArrayView2<F>, train: bool) -> Array2<F> {
        let (n, c) = x.dim();
        let x = x.as_standard_layout();
        let xs = x.as_slice().expect("standard layout");
        let (mean, inv_std) = if train {
            let count = F::from_f64(n as f64);
            let mut mean = vec![F::zero(); c];
            for row in xs.chunks_exact(c) {
                mean.iter_mut().zip(row).for_each(|(m, &v)| *m += v);
            }
            mean.iter_mut().for_each(|m| *m /= count);
            let mut var = vec![F::zero(); c];
            for row in xs.chunks_exact(c) {
                var.iter_mut().zip(row).zip(&mean).for_each(|((s, &v), &m)| *s += (v - m) * (v - m));
            }
            var.iter_mut().for_each(|v| *v /= count);
            let unbiased = count / (count - F::one()).max(F::one());
            let m = self.momentum;
            for (k, (&bm, &bv)) in mean.iter().zip(&var).enumerate() {
                self.running_mean[k] = (F::one() - m) * self.running_mean[k] + m * bm;
                self.running_var[k] = (F::one() - m) * self.running_var[k] + m * bv * unbiased;
            }
            let inv_std: Vec<F> = var.iter().map(|&v| F::one() / (v + self.eps).sqrt()).collect();
            (mean, inv_std)
        } else {
            (
                self.running_mean.to_vec(),
                self.running_var.iter().map(|&v| F::one() / (v + self.eps).sqrt()).collect(),
            )
        };
        let gamma = self.gamma.as_slice().expect(CONTIGUOUS);
        let beta = self.beta.as_slice().expect(CONTIGUOUS);
        let mut x_hat = vec![F::zero(); n * c];
        let mut y = vec![F::zero(); n * c];
        for ((row, xh), yr) in xs.chunks_exact(c).zip(x_hat.chunks_exact_mut(c)).zip(y.chunks_exact_mut(c)) {
            for k in 0..c {
                let h = (row[k] - mean[k]) * inv_std[k];
                xh[k] = h;
                yr[k] = h * gamma[k] + beta[k];
            }
        }
        self.x_hat = Array2::from_shape_vec((n, c), x_hat).expect("n * c values");
        self.inv_std = Array1::from(inv_std);
        self.last_mode_train = train;
        Array2::from_shape_vec((n, c), y).expect("n * c values")
    }

    pub fn backward(&mut self, dy: ArrayView2<F>) -> Array2<F> {
        let (n, c) = dy.dim();
        let dy = dy.as_standard_layout();
        let dys = dy.as_slice().expect("standard layout");
        let xh = self.x_hat.as_slice().expect(CONTIGUOUS);
        let mut sum_dy = vec![F::zero(); c];
        let mut sum_dy_xhat = vec![F::zero(); c];
        for (d, h) in dys.chunks_exact(c).zip(xh.chunks_exact(c)) {
            for k in 0..c {
                sum_dy[k] += d[k];
                sum_dy_xhat[k] += d[k] * h[k];
            }
        }
        for k in 0..c {
            self.grad_gamma[k] += sum_dy_xhat[k];
            self.grad_beta[k] += sum_dy[k];
        }
        let scale: Vec<F> = (0..c).map(|k| self.gamma[k] * self.inv_std[k]).collect();
        let mut dx = vec![F::zero(); n * c];
        if self.last_mode_train {
            // Batch statistics depend on every input of the batch.
            let count = F::from_f64(n as f64);
            let mean_dy: Vec<F> = sum_dy.iter().map(|&v| v / count).collect();
            let mean_dy_xhat: Vec<F> = sum_dy_xhat.iter().map(|&v| v / count).collect();
            for ((out, d), h) in dx.chunks_exact_mut(c).zip(dys.chunks_exact(c)).zip(xh.chunks_exact(c)) {
                for k in 0..c {
                    out[k] = scale[k] * (d[k] - mean_dy[k] - h[k] * mean_dy_xhat[k]);
                }
            }
        } else {
            for (out, d) in dx.chunks_exact_mut(c).zip(dys.chunks_exact(c)) {
                for k in 0..c {
                    out[k] = scale[k] * d[k];
                }
            }
        }
        Array2::from_shape_vec((n, c), dx).expect("n * c values")
    }

    pub fn zero_grad(&mut self) {
        self.grad_gamma.fill(F::zero());
        self.grad_beta.fill(F::zero());
    }

    pub fn parameters(&mut self) -> [Parameter<'_, F>; 2] {
        [
            Parameter {
                value: slice_mut1(&mut self.gamma),
                grad: self.grad_gamma.as_slice().expect(CONTIGUOUS),
            },
            Parameter {
                value: slice_mut1(&mut self.beta),
                grad: self.grad_beta.as_slice().expect(CONTIGUOUS),
            },
        ]
    }

    pub fn trainable_parameters(&self) -> usize {
        self.gamma.len() + self.beta.len()
    }

    pub fn tensors(&self, prefix: &str) -> Vec<NamedTensor> {
        let n = [self.gamma.len()];
        vec![
            NamedTensor::new(format!("{prefix}.weight"), &n, self.gamma.iter().copied()),
            NamedTensor::new(format!("{prefix}.bias"), &n, self.beta.iter().copied()),
            NamedTensor::new(format!("{prefix}.running_mean"), &n, self.running_mean.iter().copied()),
            NamedTensor::new(format!("{prefix}.running_var"), &n, self.running_var.iter().copied()),
        ]
    }

    pub fn load_tensors(&mut self, tensors: &[NamedTensor], prefix: &str) -> Result<()> {
        let n = [self.gamma.len()];
        load_tensor(tensors, &format!("{prefix}.weight"), &n, slice_mut1(&mut self.gamma))?;
        load_tensor(tensors, &format!("{prefix}.bias"), &n, slice_mut1(&mut self.beta))?;
        load_tensor(tensors, &format!("{prefix}.running_mean"), &n, slice_mut1(&mut self.running_mean))?;
        load_tensor(tensors, &format!("{prefix}.running_var"), &n, slice_mut1(&mut self.running_var))
    }
}

/// ReLU followed by dropout, fused: both are an elementwise multiply by a
/// mask (0 or 1 for ReLU, 0 or 1/(1-p) for inverted dropout), so one pass
/// and one cached mask serve both.
#[derive(Debug, Clone)]
pub struct ReluDropout<F> {
    pub p: f64,
    mask: Array2<F>,
}

impl<F: Real> ReluDropout<F> {
    pub fn new(p: f64) -> ReluDropout<F> {
        ReluDropout { p, mask: Array2::zeros((0, 0)) }
    }

    /// Dropout factors with PyTorch's distribution: 0 with probability p,
    /// else 1/(1-p) (one 32-bit draw per value).
    pub fn draw_dropout_mask(&self, shape: (usize, usize), rng: &mut ChaCha8Rng) -> Array2<F> {
        let keep = F::from_f64(1.0 / (1.0 - self.p));
        let threshold = (self.p * 4_294_967_296.0) as u64;
        Array2::from_shape_simple_fn(shape, || {
            if u64::from(rng.next_u32()) < threshold {
                F::zero()
            } else {
                keep
            }
        })
    }

    /// ReLU, then multiplication by `dropout` when given (training).
    pub fn forward(&mut self, x: ArrayView2<F>, dropout: Option<&Array2<F>>) -> Array2<F> {
        let x = x.as_standard_layout();
        let xs = x.as_slice().expect("standard layout");
        let mut mask: Vec<F> = xs.iter().map(|&v| if v > F::zero() { F::one() } else { F::zero() }).collect();
        if let Some(d) = dropout {
            let d = d.as_slice().expect(CONTIGUOUS);
            mask.iter_mut().zip(d).for_each(|(m, &f)| *m *= f);
        }
        let y: Vec<F> = xs.iter().zip(&mask).map(|(&v, &m)| v * m).collect();
        self.mask = Array2::from_shape_vec(x.raw_dim(), mask).expect("same shape as x");
        Array2::from_shape_vec(x.raw_dim(), y).expect("same shape as x")
    }

    pub fn backward(&self, dy: ArrayView2<F>) -> Array2<F> {
        &dy * &self.mask
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::gradcheck::{check, inputs, project, projection};
    use rand::SeedableRng;

    const TOL: f64 = 1e-6;

    #[test]
    fn linear_backward_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut layer = Linear::<f64>::new(5, 4, &mut rng);
        let x = inputs(6, 5, 1.5);
        let proj = projection(6, 4);
        layer.zero_grad();
        layer.forward(x.view());
        let dx = layer.backward(proj.view(), true).unwrap();
        let probe = layer.clone();
        let mut xv = x.clone().into_raw_vec_and_offset().0;
        let err = check(&mut xv, dx.as_slice().unwrap(), |v| {
            let xi = Array2::from_shape_vec((6, 5), v.to_vec()).unwrap();
            project(probe.clone().forward(xi.view()).view(), &proj)
        });
        assert!(err < TOL, "input grad {err}");
        let mut w = layer.weight.clone().into_raw_vec_and_offset().0;
        let err = check(&mut w, layer.grad_weight.as_slice().unwrap(), |v| {
            let mut l = probe.clone();
            l.weight = Array2::from_shape_vec((4, 5), v.to_vec()).unwrap();
            project(l.forward(x.view()).view(), &proj)
        });
        assert!(err < TOL, "weight grad {err}");
        let mut b = layer.bias.to_vec();
        let err = check(&mut b, layer.grad_bias.as_slice().unwrap(), |v| {
            let mut l = probe.clone();
            l.bias = Array1::from(v.to_vec());
            project(l.forward(x.view()).view(), &proj)
        });
        assert!(err < TOL, "bias grad {err}");
    }

    #[test]
    fn batchnorm_backward_matches_finite_differences_in_both_modes() {
        let x = inputs(8, 3, 2.0);
        let proj = projection(8, 3);
        for train in [true, false] {
            let mut bn = BatchNorm1d::<f64>::new(3, 0.1, 1e-5);
            bn.gamma = Array1::from(vec![0.5, 1.5, -0.7]);
            bn.beta = Array1::from(vec![0.1, -0.2, 0.3]);
            bn.running_mean = Array1::from(vec![0.2, -0.1, 0.0]);
            bn.running_var = Array1::from(vec![0.5, 2.0, 1.0]);
            let probe = bn.clone();
            bn.forward(x.view(), train);
            let dx = bn.backward(proj.view());
            let mut xv = x.clone().into_raw_vec_and_offset().0;
            let err = check(&mut xv, dx.as_slice().unwrap(), |v| {
                let xi = Array2::from_shape_vec((8, 3), v.to_vec()).unwrap();
                project(probe.clone().forward(xi.view(), train).view(), &proj)
            });
            assert!(err < TOL, "input grad (train={train}) {err}");
            let mut g = probe.gamma.to_vec();
            let err = check(&mut g, bn.grad_gamma.as_slice().unwrap(), |v| {
                let mut l = probe.clone();
                l.gamma = Array1::from(v.to_vec());
                project(l.forward(x.view(), train).view(), &proj)
            });
            assert!(err < TOL, "gamma grad (train={train}) {err}");
            let mut b = probe.beta.to_vec();
            let err = check(&mut b, bn.grad_beta.as_slice().unwrap(), |v| {
                let mut l = probe.clone();
                l.beta = Array1::from(v.to_vec());
                project(l.forward(x.view(), train).view(), &proj)
            });
            assert!(err < TOL, "beta grad (train={train}) {err}");
        }
    }

    #[test]
    fn batchnorm_running_statistics_follow_pytorch() {
        let mut bn = BatchNorm1d::<f64>::new(1, 0.1, 1e-5);
        let x = Array2::from_shape_vec((4, 1), vec![1.0, 2.0, 3.0, 6.0]).unwrap();
        bn.forward(x.view(), true);
        // mean 3, unbiased var 14/3.
        assert!((bn.running_mean[0] - 0.3).abs() < 1e-12);
        assert!((bn.running_var[0] - (0.9 + 0.1 * 14.0 / 3.0)).abs() < 1e-12);
    }

    #[test]
    fn relu_and_dropout_with_a_fixed_mask_match_finite_differences() {
        // Inputs kept away from 0, where ReLU has no derivative.
        let x = inputs(6, 5, 1.0).mapv(|v| if v.abs() < 0.05 { 0.3 } else { v });
        let proj = projection(6, 5);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut layer = ReluDropout::<f64>::new(0.3);
        let mask = layer.draw_dropout_mask((6, 5), &mut rng);
        assert!(mask.iter().any(|&m| m == 0.0) && mask.iter().any(|&m| (m - 1.0 / 0.7).abs() < 1e-12));
        for dropout in [None, Some(&mask)] {
            layer.forward(x.view(), dropout);
            let dx = layer.backward(proj.view());
            let mut xv = x.clone().into_raw_vec_and_offset().0;
            let err = check(&mut xv, dx.as_slice().unwrap(), |v| {
                let xi = Array2::from_shape_vec((6, 5), v.to_vec()).unwrap();
                project(ReluDropout::new(0.3).forward(xi.view(), dropout).view(), &proj)
            });
            assert!(err < TOL, "relu/dropout grad {err}");
        }
    }
}
