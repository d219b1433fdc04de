//! Kolmogorov-Arnold network as pykan 0.2 defines it: every edge (i -> o)
//! of a layer is phi(x) = w_b[i,o] * silu(x) + w_s[i,o] * sum_m c[i,o,m] B_m(x)
//! with cubic B-splines B_m on knots stored per input node; a node sums its
//! incoming edges (pykan's node/subnode scale and bias are fixed at 1 and 0
//! and not trainable, so they are left out; no other biases are added).
//!
//! Speed comes from sparsity and layout, as in efficient-kan: a cubic spline
//! has only 4 non-zero bases at any x, so each input touches 5 weight rows
//! (silu + 4 bases). Before each forward the products w_s * c are folded into
//! one table of rows `[input][row][output, padded to 8 lanes]`, so the inner
//! loops are fixed-width multiply-adds the compiler vectorises, and the
//! reciprocals of all knot differences the Cox-de Boor recursion divides by
//! are precomputed per knot span. Samples are processed in fixed chunks on
//! rayon; chunk partial gradients are summed in chunk order, so results do
//! not depend on the number of threads.

use super::{load_tensor, Architecture, Mode, Model, NamedTensor, Parameter, Real};
use anyhow::{ensure, Result};
use ndarray::{Array2, ArrayView2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Cubic splines only: the sparse kernels are written for k + 1 = 4 bases.
pub const SPLINE_ORDER: usize = 3;
/// Output columns are padded to a multiple of this many lanes.
const LANES: usize = 8;
/// Samples per work unit; fixed so that reduction order is too.
const CHUNK: usize = 16;
/// Reciprocal knot differences per span: rounds r = 1..=3 of Cox-de Boor
/// use r of them each.
const RECIPROCALS: usize = 6;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KanConfig {
    /// Nodes per layer, input first: the study's [60, 7, 5, 3].
    pub width: Vec<usize>,
    /// Grid intervals G inside `grid_range`.
    pub grid: usize,
    /// Always 3 (cubic); stored so the file says what it holds.
    pub spline_order: usize,
    /// Initial uniform grid (pykan's default [-1, 1]); knots can later be
    /// replaced per input node with `Kan::set_knots`.
    pub grid_range: [f64; 2],
    /// Initial spline coefficients are U(-1/2, 1/2) * noise_scale / G, the
    /// spread of pykan's initial noise curves (pykan then least-squares fits
    /// them; drawing the coefficients directly gives the same scale).
    pub noise_scale: f64,
}

impl Default for KanConfig {
    /// The study's KAN with pykan's `MultKAN` defaults for what it leaves
    /// unsaid (`grid_range=[-1, 1]`, `noise_scale=0.3`).
    fn default() -> Self {
        KanConfig { width: vec![60, 7, 5, 3], grid: 5, spline_order: SPLINE_ORDER, grid_range: [-1.0, 1.0], noise_scale: 0.3 }
    }
}

/// What the forward pass keeps per (sample, input) for the backward pass.
#[derive(Debug, Clone, Copy, Default)]
struct InputCache<F> {
    /// First of the 4 spline rows touched (= knot span index).
    span: usize,
    basis: [F; 4],
    dbasis: [F; 4],
    silu: F,
    dsilu: F,
}

/// One KAN layer with `inputs x outputs` edges.
#[derive(Debug, Clone)]
pub struct KanLayer<F> {
    inputs: usize,
    outputs: usize,
    /// Knots per input node, (inputs, G + 2k + 1), strictly increasing.
    knots: Array2<F>,
    /// Spline coefficients c, (inputs, outputs, G + k), pykan's layout.
    coef: Vec<F>,
    /// w_b, (inputs, outputs).
    scale_base: Vec<F>,
    /// w_s, (inputs, outputs).
    scale_sp: Vec<F>,
    grad_coef: Vec<F>,
    grad_scale_base: Vec<F>,
    grad_scale_sp: Vec<F>,
    /// Two extra knots each side so the 4-basis recursion needs no edge cases.
    padded_knots: Vec<F>,
    /// Per (input, span): 1 / knot differences of Cox-de Boor.
    reciprocals: Vec<[F; RECIPROCALS]>,
    /// Folded weights: per input, row 0 = w_b, row 1 + m + 3 = w_s * c_m,
    /// other rows zero (bases outside the knot vector); `outputs` padded.
    folded: Vec<F>,
    cache: Vec<InputCache<F>>,
}

impl<F: Real> KanLayer<F> {
    fn new(inputs: usize, outputs: usize, config: &KanConfig, rng: &mut ChaCha8Rng) -> KanLayer<F> {
        let n_basis = config.grid + SPLINE_ORDER;
        let coef_bound = 0.5 * config.noise_scale / config.grid as f64;
        let coef = (0..inputs * outputs * n_basis).map(|_| F::from_f64(rng.gen_range(-coef_bound..=coef_bound))).collect();
        // pykan: scale_base = U(-1, 1) / sqrt(in), scale_sp = 1 / sqrt(in).
        let root = (inputs as f64).sqrt();
        let scale_base = (0..inputs * outputs).map(|_| F::from_f64(rng.gen_range(-1.0..=1.0) / root)).collect();
        let scale_sp = vec![F::from_f64(1.0 / root); inputs * outputs];
        let n_knots = config.grid + 2 * SPLINE_ORDER + 1;
        let [lo, hi] = config.grid_range;
        let h = (hi - lo) / config.grid as f64;
        let uniform: Vec<F> = (0..n_knots).map(|m| F::from_f64(lo + (m as f64 - SPLINE_ORDER as f64) * h)).collect();
        let mut layer = KanLayer {
            inputs,
            outputs,
            knots: Array2::from_shape_fn((inputs, n_knots), |(_, m)| uniform[m]),
            coef,
            scale_base,
            scale_sp,
            grad_coef: vec![F::zero(); inputs * outputs * n_basis],
            grad_scale_base: vec![F::zero(); inputs * outputs],
            grad_scale_sp: vec![F::zero(); inputs * outputs],
            padded_knots: Vec::new(),
            reciprocals: Vec::new(),
            folded: Vec::new(),
            cache: Vec::new(),
        };
        layer.derive_knot_tables();
        layer
    }

    fn n_knots(&self) -> usize {
        self.knots.ncols()
    }

    fn n_basis(&self) -> usize {
        self.n_knots() - SPLINE_ORDER - 1
    }

    /// Row 0 is silu; the 4 bases of span j use rows 1 + j .. 1 + j + 4.
    fn rows(&self) -> usize {
        1 + self.n_knots() + 2
    }

    fn padded_outputs(&self) -> usize {
        self.outputs.div_ceil(LANES) * LANES
    }

    /// Recomputes the padded knots and the reciprocal tables from `knots`.
    fn derive_knot_tables(&mut self) {
        let nk = self.n_knots();
        self.padded_knots.clear();
        self.reciprocals.clear();
        for t in self.knots.rows() {
            let (first_gap, last_gap) = (t[1] - t[0], t[nk - 1] - t[nk - 2]);
            let two = F::from_f64(2.0);
            self.padded_knots.extend([t[0] - two * first_gap, t[0] - first_gap]);
            self.padded_knots.extend(t.iter().copied());
            self.padded_knots.extend([t[nk - 1] + last_gap, t[nk - 1] + two * last_gap]);
        }
        let stride = nk + 4;
        for i in 0..self.inputs {
            // Knot `a` (may be -2..nk+2) of input i.
            let knot = |a: isize| self.padded_knots[i * stride + (a + 2) as usize];
            for j in 0..nk - 1 {
                let j = j as isize;
                let mut inv = [F::zero(); RECIPROCALS];
                for r in 1..=3isize {
                    for s in 0..r {
                        let idx = (r * (r - 1) / 2 + s) as usize;
                        inv[idx] = F::one() / (knot(j + s + 1) - knot(j + 1 - r + s));
                    }
                }
                self.reciprocals.push(inv);
            }
        }
    }

    /// Folds w_b and w_s * c into the padded row table used by both passes.
    fn fold_weights(&mut self) {
        let (rows, op, nb) = (self.rows(), self.padded_outputs(), self.n_basis());
        self.folded.clear();
        self.folded.resize(self.inputs * rows * op, F::zero());
        for i in 0..self.inputs {
            for o in 0..self.outputs {
                let edge = i * self.outputs + o;
                self.folded[(i * rows) * op + o] = self.scale_base[edge];
                for m in 0..nb {
                    self.folded[(i * rows + 1 + m + 3) * op + o] = self.scale_sp[edge] * self.coef[edge * nb + m];
                }
            }
        }
    }

    /// silu and the 4 cubic bases (with derivatives) at x for input i.
    fn evaluate(&self, i: usize, x: F) -> InputCache<F> {
        let sig = F::one() / (F::one() + (-x).exp());
        let mut c = InputCache {
            span: 0,
            basis: [F::zero(); 4],
            dbasis: [F::zero(); 4],
            silu: x * sig,
            dsilu: sig * (F::one() + x * (F::one() - sig)),
        };
        let nk = self.n_knots();
        let t = &self.padded_knots[i * (nk + 4) + 2..i * (nk + 4) + 2 + nk];
        // Outside [t_0, t_last) every basis is zero (pykan's half-open
        // indicator at degree 0); NaN lands here too.
        if !(x >= t[0] && x < t[nk - 1]) {
            return c;
        }
        let j = t.partition_point(|&k| k <= x) - 1;
        let p = &self.padded_knots[i * (nk + 4) + j..]; // p[2] = t_j
        let inv = &self.reciprocals[i * (nk - 1) + j];
        let left = [F::zero(), x - p[2], x - p[1], x - p[0]];
        let right = [F::zero(), p[3] - x, p[4] - x, p[5] - x];
        let mut n = [F::one(), F::zero(), F::zero(), F::zero()];
        let mut last_temps = [F::zero(); 3];
        for r in 1..=3 {
            let mut saved = F::zero();
            for s in 0..r {
                let temp = n[s] * inv[r * (r - 1) / 2 + s];
                if r == 3 {
                    last_temps[s] = temp;
                }
                n[s] = saved + right[s + 1] * temp;
                saved = left[r - s] * temp;
            }
            n[r] = saved;
        }
        // B'_m = 3 (B_{m,2} / (t_{m+3} - t_m) - B_{m+1,2} / (t_{m+4} - t_{m+1})).
        let three = F::from_f64(3.0);
        let [a, b, d] = last_temps;
        c.span = j;
        c.basis = n;
        c.dbasis = [-three * a, three * (a - b), three * (b - d), three * d];
        c
    }

    fn forward(&mut self, x: ArrayView2<F>) -> Array2<F> {
        assert_eq!(x.ncols(), self.inputs, "KAN layer input width");
        self.fold_weights();
        let (batch, rows, op) = (x.nrows(), self.rows(), self.padded_outputs());
        let mut cache = std::mem::take(&mut self.cache);
        cache.clear();
        cache.resize(batch * self.inputs, InputCache::default());
        let mut out = vec![F::zero(); batch * op];
        let this = &*self;
        cache.par_chunks_mut(CHUNK * this.inputs).zip(out.par_chunks_mut(CHUNK * op)).enumerate().for_each(
            |(chunk, (cache, out))| {
                for (s, (cache, acc)) in cache.chunks_mut(this.inputs).zip(out.chunks_mut(op)).enumerate() {
                    let row = x.row(chunk * CHUNK + s);
                    for (i, (slot, &xi)) in cache.iter_mut().zip(row.iter()).enumerate() {
                        let c = this.evaluate(i, xi);
                        let w = &this.folded[i * rows * op..(i + 1) * rows * op];
                        axpy(acc, c.silu, &w[..op]);
                        for q in 0..4 {
                            let r = 1 + c.span + q;
                            axpy(acc, c.basis[q], &w[r * op..(r + 1) * op]);
                        }
                        *slot = c;
                    }
                }
            },
        );
        self.cache = cache;
        Array2::from_shape_fn((batch, self.outputs), |(s, o)| out[s * op + o])
    }

    fn backward(&mut self, dy: ArrayView2<F>, want_input_grad: bool) -> Option<Array2<F>> {
        let (batch, rows, op, inputs) = (dy.nrows(), self.rows(), self.padded_outputs(), self.inputs);
        assert_eq!(self.cache.len(), batch * inputs, "backward without a matching forward");
        let mut grad_in = vec![F::zero(); if want_input_grad { batch * inputs } else { 0 }];
        let this = &*self;
        let n_chunks = batch.div_ceil(CHUNK);
        let partials: Vec<Vec<F>> = (0..n_chunks)
            .into_par_iter()
            .map(|chunk| {
                let mut dfolded = vec![F::zero(); inputs * rows * op];
                let mut dxs = Vec::new();
                let mut g = vec![F::zero(); op];
                for s in chunk * CHUNK..((chunk + 1) * CHUNK).min(batch) {
                    for (o, v) in g.iter_mut().take(this.outputs).enumerate() {
                        *v = dy[[s, o]];
                    }
                    for i in 0..inputs {
                        let c = &this.cache[s * inputs + i];
                        let base = i * rows * op;
                        axpy(&mut dfolded[base..base + op], c.silu, &g);
                        for q in 0..4 {
                            let r = base + (1 + c.span + q) * op;
                            axpy(&mut dfolded[r..r + op], c.basis[q], &g);
                        }
                        if want_input_grad {
                            let w = &this.folded[base..base + rows * op];
                            let mut d = c.dsilu * dot(&w[..op], &g);
                            for q in 0..4 {
                                let r = (1 + c.span + q) * op;
                                d += c.dbasis[q] * dot(&w[r..r + op], &g);
                            }
                            dxs.push(d);
                        }
                    }
                }
                dfolded.extend(dxs);
                dfolded
            })
            .collect();
        let table = inputs * rows * op;
        let mut dfolded = vec![F::zero(); table];
        for (chunk, part) in partials.iter().enumerate() {
            for (a, b) in dfolded.iter_mut().zip(&part[..table]) {
                *a += *b;
            }
            if want_input_grad {
                let start = chunk * CHUNK * inputs;
                grad_in[start..start + part.len() - table].copy_from_slice(&part[table..]);
            }
        }
        self.unfold_gradients(&dfolded);
        want_input_grad.then(|| Array2::from_shape_vec((batch, inputs), grad_in).expect("batch x inputs values"))
    }

    /// Chain rule from the folded rows back to w_b, w_s and c.
    fn unfold_gradients(&mut self, dfolded: &[F]) {
        let (rows, op, nb) = (self.rows(), self.padded_outputs(), self.n_basis());
        for i in 0..self.inputs {
            for o in 0..self.outputs {
                let edge = i * self.outputs + o;
                self.grad_scale_base[edge] += dfolded[(i * rows) * op + o];
                let mut d_scale_sp = F::zero();
                for m in 0..nb {
                    let d = dfolded[(i * rows + 1 + m + 3) * op + o];
                    self.grad_coef[edge * nb + m] += self.scale_sp[edge] * d;
                    d_scale_sp += self.coef[edge * nb + m] * d;
                }
                self.grad_scale_sp[edge] += d_scale_sp;
            }
        }
    }

    fn edges(&self) -> usize {
        self.inputs * self.outputs
    }
}

/// acc += a * w, in fixed-width lanes.
#[inline(always)]
fn axpy<F: Real>(acc: &mut [F], a: F, w: &[F]) {
    for (acc, w) in acc.chunks_exact_mut(LANES).zip(w.chunks_exact(LANES)) {
        for l in 0..LANES {
            acc[l] += a * w[l];
        }
    }
}

/// Dot product with a fixed summation order (lane-wise, then lanes in order).
#[inline(always)]
fn dot<F: Real>(a: &[F], b: &[F]) -> F {
    let mut lanes = [F::zero(); LANES];
    for (a, b) in a.chunks_exact(LANES).zip(b.chunks_exact(LANES)) {
        for l in 0..LANES {
            lanes[l] += a[l] * b[l];
        }
    }
    lanes.iter().fold(F::zero(), |s, v| s + *v)
}

/// The KAN model: layers applied in sequence, node sums passed on as they are.
#[derive(Debug, Clone)]
pub struct Kan<F> {
    config: KanConfig,
    layers: Vec<KanLayer<F>>,
}

impl<F: Real> Kan<F> {
    pub fn new(config: KanConfig, seed: u64) -> Result<Kan<F>> {
        ensure!(config.width.len() >= 2, "KAN width needs at least an input and an output layer: {:?}", config.width);
        ensure!(config.width.iter().all(|&w| w > 0), "KAN widths must be positive: {:?}", config.width);
        ensure!(config.spline_order == SPLINE_ORDER, "only cubic splines (k = 3) are implemented, got k = {}", config.spline_order);
        ensure!(config.grid >= 1, "KAN grid needs at least one interval");
        let [lo, hi] = config.grid_range;
        ensure!(lo.is_finite() && hi.is_finite() && lo < hi, "KAN grid range must be increasing and finite: [{lo}, {hi}]");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let layers = config.width.windows(2).map(|w| KanLayer::new(w[0], w[1], &config, &mut rng)).collect();
        Ok(Kan { config, layers })
    }

    /// Replaces the knots of input node `input` of layer `layer` (for a
    /// data-adaptive grid); they must be strictly increasing, G + 2k + 1 of them.
    pub fn set_knots(&mut self, layer: usize, input: usize, knots: &[f64]) -> Result<()> {
        ensure!(layer < self.layers.len(), "KAN has {} layers, no layer {layer}", self.layers.len());
        let l = &mut self.layers[layer];
        ensure!(input < l.inputs, "KAN layer {layer} has {} inputs, no input {input}", l.inputs);
        ensure!(knots.len() == l.n_knots(), "need {} knots, got {}", l.n_knots(), knots.len());
        ensure!(
            knots.windows(2).all(|w| w[0] < w[1]) && knots.iter().all(|k| k.is_finite()),
            "knots must be finite and strictly increasing: {knots:?}"
        );
        for (dst, &k) in l.knots.row_mut(input).iter_mut().zip(knots) {
            *dst = F::from_f64(k);
        }
        l.derive_knot_tables();
        Ok(())
    }

    pub fn knots(&self, layer: usize) -> ArrayView2<'_, F> {
        self.layers[layer].knots.view()
    }
}

impl<F: Real> Model<F> for Kan<F> {
    fn architecture(&self) -> Architecture {
        Architecture::Kan(self.config.clone())
    }

    /// A KAN has no mode-dependent layers.
    fn forward(&mut self, input: ArrayView2<F>, _mode: Mode) -> Array2<F> {
        let mut x = input.to_owned();
        for layer in &mut self.layers {
            x = layer.forward(x.view());
        }
        x
    }

    fn backward(&mut self, grad_output: ArrayView2<F>, want_input_grad: bool) -> Option<Array2<F>> {
        let mut grad = grad_output.to_owned();
        for (l, layer) in self.layers.iter_mut().enumerate().rev() {
            match layer.backward(grad.view(), l > 0 || want_input_grad) {
                Some(g) => grad = g,
                None => return None,
            }
        }
        Some(grad)
    }

    fn zero_grad(&mut self) {
        for l in &mut self.layers {
            l.grad_coef.fill(F::zero());
            l.grad_scale_base.fill(F::zero());
            l.grad_scale_sp.fill(F::zero());
        }
    }

    fn parameters(&mut self) -> Vec<Parameter<'_, F>> {
        let mut out = Vec::new();
        for l in &mut self.layers {
            out.push(Parameter { value: &mut l.coef, grad: &l.grad_coef });
            out.push(Parameter { value: &mut l.scale_base, grad: &l.grad_scale_base });
            out.push(Parameter { value: &mut l.scale_sp, grad: &l.grad_scale_sp });
        }
        out
    }

    /// Per edge: G + k coefficients, w_b and w_s (4,700 for the study's KAN).
    fn trainable_parameters(&self) -> usize {
        self.layers.iter().map(|l| l.edges() * (l.n_basis() + 2)).sum()
    }

    /// pykan also counts per edge a mask, 4 symbolic affine values and a
    /// symbolic mask, the knot grid of every input node, and node/subnode
    /// scale and bias per output node (8,444 for the study's KAN).
    fn pykan_equivalent_parameters(&self) -> Option<usize> {
        Some(self.layers.iter().map(|l| l.edges() * (l.n_basis() + 2 + 6) + l.inputs * l.n_knots() + 4 * l.outputs).sum())
    }

    /// Names follow pykan's `state_dict` (`act_fun.{l}.coef`, ...).
    fn tensors(&self) -> Vec<NamedTensor> {
        let mut out = Vec::new();
        for (l, layer) in self.layers.iter().enumerate() {
            let (i, o, nb) = (layer.inputs, layer.outputs, layer.n_basis());
            out.push(NamedTensor::new(format!("act_fun.{l}.grid"), &[i, layer.n_knots()], layer.knots.iter().copied()));
            out.push(NamedTensor::new(format!("act_fun.{l}.coef"), &[i, o, nb], layer.coef.iter().copied()));
            out.push(NamedTensor::new(format!("act_fun.{l}.scale_base"), &[i, o], layer.scale_base.iter().copied()));
            out.push(NamedTensor::new(format!("act_fun.{l}.scale_sp"), &[i, o], layer.scale_sp.iter().copied()));
        }
        out
    }

    fn load_tensors(&mut self, tensors: &[NamedTensor]) -> Result<()> {
        for (l, layer) in self.layers.iter_mut().enumerate() {
            let (i, o, nb, nk) = (layer.inputs, layer.outputs, layer.n_basis(), layer.n_knots());
            let mut knots = vec![F::zero(); i * nk];
            load_tensor(tensors, &format!("act_fun.{l}.grid"), &[i, nk], &mut knots)?;
            for row in knots.chunks(nk) {
                ensure!(row.windows(2).all(|w| w[0] < w[1]), "layer {l} knots are not strictly increasing");
            }
            layer.knots = Array2::from_shape_vec((i, nk), knots).expect("i * nk knots");
            load_tensor(tensors, &format!("act_fun.{l}.coef"), &[i, o, nb], &mut layer.coef)?;
            load_tensor(tensors, &format!("act_fun.{l}.scale_base"), &[i, o], &mut layer.scale_base)?;
            load_tensor(tensors, &format!("act_fun.{l}.scale_sp"), &[i, o], &mut layer.scale_sp)?;
            layer.derive_knot_tables();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::gradcheck::{check, inputs, project, projection};

    /// Plain Cox-de Boor recursion over the whole knot vector, as pykan's
    /// `B_batch` computes it: the independent reference for `evaluate`.
    fn cox_de_boor(t: &[f64], x: f64) -> Vec<f64> {
        let mut b: Vec<f64> = t.windows(2).map(|w| if x >= w[0] && x < w[1] { 1.0 } else { 0.0 }).collect();
        for k in 1..=SPLINE_ORDER {
            b = (0..b.len() - 1)
                .map(|m| {
                    (x - t[m]) / (t[m + k] - t[m]) * b[m] + (t[m + k + 1] - x) / (t[m + k + 1] - t[m + 1]) * b[m + 1]
                })
                .collect();
        }
        b
    }

    fn small_kan() -> Kan<f64> {
        let config = KanConfig { width: vec![4, 3, 2], ..KanConfig::default() };
        let mut kan = Kan::<f64>::new(config, 5).unwrap();
        // Non-uniform knots on one node, so the general recursion is exercised.
        kan.set_knots(0, 1, &[-2.5, -1.9, -1.0, -0.6, -0.1, 0.3, 0.45, 1.2, 1.6, 2.0, 2.9, 3.1]).unwrap();
        // Larger coefficients than the initial noise, so splines matter.
        for p in kan.parameters() {
            for (k, v) in p.value.iter_mut().enumerate() {
                *v += ((k * 37 % 13) as f64 / 13.0 - 0.5) * 0.8;
            }
        }
        kan
    }

    #[test]
    fn sparse_bases_and_derivatives_match_the_full_recursion() {
        let kan = small_kan();
        let layer = &kan.layers[0];
        for input in [0, 1] {
            let t: Vec<f64> = layer.knots.row(input).to_vec();
            for step in 0..400 {
                let x = -3.2 + step as f64 * 0.016;
                let full = cox_de_boor(&t, x);
                let c = layer.evaluate(input, x);
                let mut sparse = vec![0.0; full.len()];
                let mut dsparse = vec![0.0; full.len()];
                for q in 0..4 {
                    let m = c.span as isize + q as isize - 3;
                    if (0..full.len() as isize).contains(&m) {
                        sparse[m as usize] = c.basis[q];
                        dsparse[m as usize] = c.dbasis[q];
                    }
                }
                for m in 0..full.len() {
                    assert!((sparse[m] - full[m]).abs() < 1e-12, "B_{m}({x}) {} vs {}", sparse[m], full[m]);
                    let h = 1e-6;
                    let numeric = (cox_de_boor(&t, x + h)[m] - cox_de_boor(&t, x - h)[m]) / (2.0 * h);
                    assert!((dsparse[m] - numeric).abs() < 1e-5, "B'_{m}({x}) {} vs {numeric}", dsparse[m]);
                }
            }
        }
    }

    #[test]
    fn study_kan_counts_4700_trainable_and_8444_pykan_equivalent() {
        let mut kan = Kan::<f32>::new(KanConfig::default(), 42).unwrap();
        assert_eq!(kan.trainable_parameters(), 4_700);
        assert_eq!(kan.pykan_equivalent_parameters(), Some(8_444));
        assert_eq!(kan.parameters().iter().map(|p| p.value.len()).sum::<usize>(), 4_700);
        assert_eq!(kan.knots(0).dim(), (60, 12));
        assert!((kan.knots(0)[[3, 0]] - -2.2).abs() < 1e-6 && (kan.knots(0)[[3, 11]] - 2.2).abs() < 1e-6);
    }

    #[test]
    fn kan_backward_matches_finite_differences_for_every_parameter_and_the_input() {
        let kan = small_kan();
        // Inputs spread beyond the knots, so the silu-only region is covered too.
        let x = inputs(37, 4, 3.0);
        let proj = projection(37, 2);
        let loss = |m: &Kan<f64>, x: &Array2<f64>| project(m.clone().forward(x.view(), Mode::Train).view(), &proj);
        let mut trained = kan.clone();
        trained.forward(x.view(), Mode::Train);
        let dx = trained.backward(proj.view(), true).unwrap();
        let mut xv = x.clone().into_raw_vec_and_offset().0;
        let err = check(&mut xv, dx.as_slice().unwrap(), |v| loss(&kan, &Array2::from_shape_vec((37, 4), v.to_vec()).unwrap()));
        assert!(err < 1e-5, "input grad {err}");
        let grads: Vec<Vec<f64>> = trained.parameters().iter().map(|p| p.grad.to_vec()).collect();
        assert_eq!(grads.len(), 6, "coef, scale_base, scale_sp per layer");
        for (k, g) in grads.iter().enumerate() {
            assert!(g.iter().any(|v| v.abs() > 1e-3), "parameter {k} got no gradient");
            let mut probe = kan.clone();
            let mut values = probe.parameters()[k].value.to_vec();
            let err = check(&mut values, g, |v| {
                probe.parameters()[k].value.copy_from_slice(v);
                loss(&probe, &x)
            });
            assert!(err < 1e-6, "parameter {k} grad {err}");
        }
    }

    #[test]
    fn gradients_accumulate_until_zeroed() {
        let mut kan = small_kan();
        let x = inputs(5, 4, 1.0);
        let proj = projection(5, 2);
        kan.forward(x.view(), Mode::Train);
        kan.backward(proj.view(), false);
        let once: Vec<f64> = kan.parameters()[0].grad.to_vec();
        kan.forward(x.view(), Mode::Train);
        kan.backward(proj.view(), false);
        let twice: Vec<f64> = kan.parameters()[0].grad.to_vec();
        assert!(once.iter().zip(&twice).all(|(a, b)| (2.0 * a - b).abs() < 1e-12));
        kan.zero_grad();
        assert!(kan.parameters()[0].grad.iter().all(|&g| g == 0.0));
    }

    #[test]
    fn bad_knots_are_rejected() {
        let mut kan = small_kan();
        assert!(kan.set_knots(0, 0, &[0.0; 12]).is_err());
        assert!(kan.set_knots(0, 9, &[0.0; 12]).is_err());
        assert!(Kan::<f32>::new(KanConfig { spline_order: 2, ..KanConfig::default() }, 1).is_err());
    }
}
