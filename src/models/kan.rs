//! Kolmogorov-Arnold network as pykan 0.2 defines it: every edge (i -> o)
//! of a layer is `phi(x) = w_b[i,o] * silu(x) + w_s[i,o] * sum_m c[i,o,m] B_m(x)`
//! with cubic B-splines B_m on knots stored per input node; a node sums its
//! incoming edges (pykan's node/subnode scale and bias are fixed at 1 and 0
//! and not trainable, so they are left out; no other biases are added).
//!
//! A layer is the product of a batch's features and the packed weights, as
//! efficient-kan writes it, but only over the features that are not zero:
//! of an input's 1 + G + k features (silu, then the G + k bases) at most 5
//! are non-zero at x, silu and the 4 bases of x's knot span (each one cubic
//! in u = x - t_span). So each (sample, input) is evaluated once into those
//! 5 values, and the weights are packed once per pass (w_b, then w_s * c_m;
//! each input's rows padded with zero rows around the bases, so a span's 4
//! bases always meet 4 consecutive rows, and each row padded to whole SIMD
//! lanes). The forward pass adds, per sample, feature times row into the
//! node sums; the backward pass adds, per sample in order, feature times the
//! nodes' gradient into each row's gradient (whence those of w_b, w_s and c)
//! and, where the input gradient is wanted, takes each row's dot product
//! with it. Against the dense products (`phi W`, `phi^T dy`, `dy W^T`) this
//! does 5 / (1 + G + k) of the arithmetic, with no zeros written or read.
//! Only large (evaluation) batches run on rayon, sample by sample, which has
//! no sums to reorder; training batches run on the calling thread, so no
//! sum depends on the number of threads. Both passes are compiled for AVX2
//! where the CPU has it (same operations in the same order, so the same bits
//! as the portable build; Rust never fuses a multiply and an add).

use super::{kan_sparsity, load_tensor, Architecture, Mode, Model, NamedTensor, Parameter, Real};
use anyhow::{ensure, Result};
use nalgebra::{Matrix4, Vector4};
use ndarray::{Array2, ArrayView2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Cubic splines only: the kernels are written for k + 1 = 4 bases per span.
pub const SPLINE_ORDER: usize = 3;
/// Samples per parallel work unit of a forward pass.
const CHUNK: usize = 32;
/// Basis evaluations per pass (batch x inputs) below which a forward pass
/// runs on the calling thread: waking another thread for every pass costs
/// more than a training-sized pass (a batch of 64 x 60 ran an epoch 2-3x
/// slower split across two of rayon's threads than on the calling thread),
/// while evaluation batches of 4,096 x 60 are large enough to pay for it.
const PARALLEL_MIN_EVALUATIONS: usize = 131_072;
/// Terms of a basis' cubic on a span: u^0, u^1, u^2, u^3.
const POWERS: usize = 4;
/// Cubic bases non-zero on one span.
const SPAN_BASES: usize = SPLINE_ORDER + 1;
/// f32 lanes of an AVX2 register: rows of `KanLayer::packed` are padded to
/// a multiple, so that every row operation is whole vectors.
const LANES: usize = 8;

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

impl KanConfig {
    /// Floating-point operations of one training sample (forward and
    /// backward) in the dense formulation that pykan's and efficient-kan's
    /// products compute: per layer `phi W` (2 in (1 + G + k) out), `phi^T dy`
    /// (the same) and, past the first layer, `dy W^T` (the same again).
    /// Basis evaluation, the optimiser and the loss are not counted. This is
    /// what pykan and efficient-kan compute, the numerator of the epoch's
    /// FLOP rate in `kanodo bench`; kanodo's layer skips the bases that are
    /// zero and does 5 / (1 + G + k) of it, so that rate is an effective one.
    pub fn training_flops_per_sample(&self) -> f64 {
        let features = 1 + self.grid + self.spline_order;
        self.width
            .windows(2)
            .enumerate()
            .map(|(l, w)| {
                let product = 2 * w[0] * features * w[1];
                product * if l == 0 { 2 } else { 3 }
            })
            .sum::<usize>() as f64
    }
}

impl Default for KanConfig {
    /// The study's KAN with pykan's `MultKAN` defaults for what it leaves
    /// unsaid (`grid_range=[-1, 1]`, `noise_scale=0.3`).
    fn default() -> Self {
        KanConfig {
            width: vec![60, 7, 5, 3],
            grid: 5,
            spline_order: SPLINE_ORDER,
            grid_range: [-1.0, 1.0],
            noise_scale: 0.3,
        }
    }
}

/// What the forward pass keeps per (sample, input) for the backward pass:
/// the edge input's non-zero features.
#[derive(Debug, Clone, Copy, Default)]
struct EdgeInput<F> {
    /// Knot span of x; `n_knots - 1` (an all-zero span) outside the knots.
    span: u32,
    /// x - t_span.
    u: F,
    silu: F,
    dsilu: F,
    /// The span's 4 cubics at x, B_{span-3+q} for q = 0..4 (those whose
    /// index is not one of the G + k meet zero rows of `packed`).
    basis: [F; SPAN_BASES],
}

/// Evenly spaced knots t_j = t_0 + j h: on every span the 4 non-zero bases
/// are the same 4 cubics of f = (x - t_j) / h, so they need no table.
#[derive(Debug, Clone, Copy)]
struct UniformGrid<F> {
    first: F,
    spacing: F,
    inverse_spacing: F,
    /// Knot intervals, G + 2k, as F: x is inside the knots where
    /// 0 <= (x - t_0) / h < intervals.
    intervals: F,
}

impl<F: Real> UniformGrid<F> {
    /// The grid of `knots` when every spacing is within 1e-5 of their mean
    /// (relative: f32 rounding of pykan's grid leaves about 1e-7).
    fn of(knots: &[F]) -> Option<UniformGrid<F>> {
        let t: Vec<f64> = knots.iter().map(|&k| k.to_f64()).collect();
        let intervals = t.len() - 1;
        let spacing = (t[intervals] - t[0]) / intervals as f64;
        t.windows(2).all(|w| ((w[1] - w[0]) - spacing).abs() <= 1e-5 * spacing).then(|| UniformGrid {
            first: knots[0],
            spacing: F::from_f64(spacing),
            inverse_spacing: F::from_f64(1.0 / spacing),
            intervals: F::from_f64(intervals as f64),
        })
    }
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
    /// Whether each edge is kept, (inputs, outputs): a pruned edge's
    /// parameters are 0 and stay 0 (pykan's `mask`, `prune_edge`).
    kept: Vec<bool>,
    grad_coef: Vec<F>,
    grad_scale_base: Vec<F>,
    grad_scale_sp: Vec<F>,
    /// Per (input, span, power, q): monomial coefficients in u of basis
    /// m = span - 3 + q on that span (q innermost, so the 4 bases are one
    /// 4-lane Horner step per power).
    basis_poly: Vec<[[F; SPAN_BASES]; POWERS]>,
    /// Per input: first knot and 1 / mean knot spacing, to find spans fast.
    span_guess: Vec<(F, F)>,
    /// Per input: its grid when the knots are evenly spaced (pykan's, unless
    /// a model file brings others), which `evaluate_lanes` computes in SIMD.
    uniform: Vec<Option<UniformGrid<F>>>,
    /// The weights each edge input's features meet, (inputs, rows_per_input,
    /// vectors): per input row 0 = w_b, row 1 + k + m = w_s * c_m, and zero
    /// rows around the bases (see `rows_per_input`); each row the outputs in
    /// `vectors` SIMD vectors, padded with zeros.
    packed: Vec<[F; LANES]>,
    /// The backward pass's gradient of `packed`, kept to reuse its allocation.
    dpacked: Vec<[F; LANES]>,
    /// The last forward's input, for the sparsity penalty's input scale.
    input: Array2<F>,
    /// The last forward's features, (batch, inputs).
    cache: Vec<EdgeInput<F>>,
}

impl<F: Real> KanLayer<F> {
    fn new(inputs: usize, outputs: usize, config: &KanConfig, rng: &mut ChaCha8Rng) -> KanLayer<F> {
        let n_basis = config.grid + SPLINE_ORDER;
        let coef_bound = 0.5 * config.noise_scale / config.grid as f64;
        let coef = (0..inputs * outputs * n_basis)
            .map(|_| F::from_f64(rng.gen_range(-coef_bound..=coef_bound)))
            .collect();
        // pykan: scale_base = U(-1, 1) / sqrt(in), scale_sp = 1 / sqrt(in).
        let root = (inputs as f64).sqrt();
        let scale_base =
            (0..inputs * outputs).map(|_| F::from_f64(rng.gen_range(-1.0..=1.0) / root)).collect();
        let scale_sp = vec![F::from_f64(1.0 / root); inputs * outputs];
        let n_knots = config.grid + 2 * SPLINE_ORDER + 1;
        let [lo, hi] = config.grid_range;
        let h = (hi - lo) / config.grid as f64;
        let uniform: Vec<F> =
            (0..n_knots).map(|m| F::from_f64(lo + (m as f64 - SPLINE_ORDER as f64) * h)).collect();
        let mut layer = KanLayer {
            inputs,
            outputs,
            knots: Array2::from_shape_fn((inputs, n_knots), |(_, m)| uniform[m]),
            coef,
            scale_base,
            scale_sp,
            kept: vec![true; inputs * outputs],
            grad_coef: vec![F::zero(); inputs * outputs * n_basis],
            grad_scale_base: vec![F::zero(); inputs * outputs],
            grad_scale_sp: vec![F::zero(); inputs * outputs],
            basis_poly: Vec::new(),
            span_guess: Vec::new(),
            uniform: Vec::new(),
            packed: Vec::new(),
            dpacked: Vec::new(),
            input: Array2::zeros((0, inputs)),
            cache: Vec::new(),
        };
        layer.derive_basis_polynomials();
        layer
    }

    fn n_knots(&self) -> usize {
        self.knots.ncols()
    }

    fn n_basis(&self) -> usize {
        self.n_knots() - SPLINE_ORDER - 1
    }

    /// Spans between knots, plus one all-zero span for x outside them.
    fn spans(&self) -> usize {
        self.n_knots()
    }

    /// Rows of `packed` per input: w_b, k zero rows, the G + k bases' and
    /// k + 1 zero rows, so that the q-th basis of span j meets row 1 + j + q
    /// on every span, the outside one included, with no branch to drop the
    /// bases beyond the ends (they meet zeros).
    fn rows_per_input(&self) -> usize {
        basis_row(self.n_basis()) + SPAN_BASES
    }

    /// SIMD vectors of `LANES` outputs in a row of `packed`.
    fn vectors(&self) -> usize {
        self.outputs.div_ceil(LANES)
    }

    /// Input i's rows of `packed`.
    fn weights(&self, i: usize) -> &[[F; LANES]] {
        let block = self.rows_per_input() * self.vectors();
        &self.packed[i * block..(i + 1) * block]
    }

    /// Computes `basis_poly` from `knots`: the 4 bases of each span are
    /// evaluated (Cox-de Boor, f64) at 4 interior points and interpolated.
    fn derive_basis_polynomials(&mut self) {
        let nk = self.n_knots();
        self.basis_poly.clear();
        self.span_guess = self
            .knots
            .rows()
            .into_iter()
            .map(|t| (t[0], F::from_f64((nk - 1) as f64) / (t[nk - 1] - t[0])))
            .collect();
        self.uniform = self.knots.rows().into_iter().map(|t| UniformGrid::of(t.as_slice()?)).collect();
        for t in self.knots.rows() {
            let t: Vec<f64> = t.iter().map(|&k| Real::to_f64(k)).collect();
            for j in 0..nk - 1 {
                let h = t[j + 1] - t[j];
                let points: [f64; 4] = std::array::from_fn(|k| h * (k as f64 + 0.5) / 4.0);
                let vandermonde = Matrix4::from_fn(|r, c| points[r].powi(c as i32));
                let lu = vandermonde.lu();
                let values: Vec<[f64; 4]> = points.iter().map(|u| span_bases(&t, j, t[j] + u)).collect();
                let mut poly = [[F::zero(); SPAN_BASES]; POWERS];
                for q in 0..SPAN_BASES {
                    let rhs = Vector4::from_fn(|r, _| values[r][q]);
                    // Four distinct points: the Vandermonde matrix is invertible.
                    let c = lu.solve(&rhs).expect("distinct interpolation points");
                    for (d, row) in poly.iter_mut().enumerate() {
                        row[q] = F::from_f64(c[d]);
                    }
                }
                self.basis_poly.push(poly);
            }
            self.basis_poly.push([[F::zero(); SPAN_BASES]; POWERS]);
        }
    }

    /// Writes w_b and w_s * c into `packed`, one multiply per weight.
    fn pack_weights(&mut self) {
        let (nb, vectors) = (self.n_basis(), self.vectors());
        let block = self.rows_per_input() * vectors;
        // Only the weights' places are written: the padding stays zero.
        if self.packed.len() != self.inputs * block {
            self.packed = vec![[F::zero(); LANES]; self.inputs * block];
        }
        for (i, rows) in self.packed.chunks_mut(block).enumerate() {
            for o in 0..self.outputs {
                let edge = i * self.outputs + o;
                let (v, lane) = (o / LANES, o % LANES);
                rows[v][lane] = self.scale_base[edge];
                let w_s = self.scale_sp[edge];
                for m in 0..nb {
                    rows[basis_row(m) * vectors + v][lane] = w_s * self.coef[edge * nb + m];
                }
            }
        }
    }

    /// Knot span, u, silu, dsilu and the span's 4 bases of input i at x,
    /// given x's sigmoid.
    #[inline(always)]
    fn evaluate(&self, i: usize, x: F, sigmoid: F) -> EdgeInput<F> {
        let nk = self.n_knots();
        let t = &self.knots.as_slice().expect("knots are kept in standard layout")[i * nk..(i + 1) * nk];
        // Outside [t_0, t_last) every basis is zero (pykan's half-open
        // indicator at degree 0); NaN lands here too.
        let (span, u) = if x >= t[0] && x < t[nk - 1] {
            // Guess from the mean knot spacing (exact for pykan's uniform
            // grid), then step to the span with t_j <= x < t_{j+1}.
            let (t0, inv_spacing) = self.span_guess[i];
            // x >= t0 here, so the product is >= 0 (or NaN-free); `as`
            // saturates, unlike num-traits' checked cast, which cost 5% of an epoch.
            let guess = Real::to_f64((x - t0) * inv_spacing) as usize;
            let mut j = guess.min(nk - 2);
            while j > 0 && x < t[j] {
                j -= 1;
            }
            while j < nk - 2 && x >= t[j + 1] {
                j += 1;
            }
            (j, x - t[j])
        } else {
            (nk - 1, F::zero())
        };
        // The outside span's polynomials are zero, so are its bases.
        let p = &self.basis_poly[i * self.spans() + span];
        let basis = std::array::from_fn(|q| p[0][q] + u * (p[1][q] + u * (p[2][q] + u * p[3][q])));
        let dsilu = sigmoid * (F::one() + x * (F::one() - sigmoid));
        // At most G + 2k + 1 spans: far below u32::MAX.
        EdgeInput { span: span as u32, u, silu: x * sigmoid, dsilu, basis }
    }

    /// `evaluate` of `LANES` samples of input i at once. On a uniform grid
    /// in plain arithmetic over the lanes, which compiles to SIMD: the span
    /// from (x - t_0) / h, and the uniform cubic B-spline's 4 pieces in its
    /// fraction f (within rounding of the table's cubics in u = f h); on
    /// other grids sample by sample.
    #[inline(always)]
    fn evaluate_lanes(&self, i: usize, x: &[F; LANES]) -> [EdgeInput<F>; LANES] {
        let Some(grid) = self.uniform[i] else {
            return std::array::from_fn(|l| self.evaluate(i, x[l], x[l].sigmoid()));
        };
        let (zero, one, sixth) = (F::zero(), F::one(), F::from_f64(1.0 / 6.0));
        let (three, four, six) = (F::from_f64(3.0), F::from_f64(4.0), F::from_f64(6.0));
        let outside = (self.n_knots() - 1) as u32;
        let mut out = [EdgeInput::default(); LANES];
        for (e, &x) in out.iter_mut().zip(x) {
            let sigmoid = x.sigmoid();
            let t = (x - grid.first) * grid.inverse_spacing;
            // Outside [t_0, t_last) every basis is zero; NaN lands here too.
            let inside = t >= zero && t < grid.intervals;
            let whole = t.floor();
            let f = if inside { t - whole } else { zero };
            let g = one - f;
            let f2 = f * f;
            let f3 = f2 * f;
            let basis = [
                g * g * g * sixth,
                (three * f3 - six * f2 + four) * sixth,
                (three * (f2 - f3) + three * f + one) * sixth,
                f3 * sixth,
            ];
            *e = EdgeInput {
                // 0 <= whole < G + 2k inside.
                span: if inside { whole.small_index() } else { outside },
                u: f * grid.spacing,
                silu: x * sigmoid,
                dsilu: sigmoid * (one + x * (one - sigmoid)),
                basis: if inside { basis } else { [zero; SPAN_BASES] },
            };
        }
        out
    }

    /// d B_{span-3+q} / dx at the cached point, q = 0..4.
    #[inline(always)]
    fn basis_slopes(&self, i: usize, c: &EdgeInput<F>) -> [F; SPAN_BASES] {
        let p = &self.basis_poly[i * self.spans() + c.span as usize];
        let (two, three) = (F::from_f64(2.0), F::from_f64(3.0));
        std::array::from_fn(|q| p[1][q] + c.u * (two * p[2][q] + three * c.u * p[3][q]))
    }

    /// The forward pass, compiled for AVX2 where the CPU has it (the same
    /// bits as the portable build).
    fn forward(&mut self, x: ArrayView2<F>) -> Array2<F> {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { self.forward_avx2(x) };
        }
        self.forward_portable(x)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn forward_avx2(&mut self, x: ArrayView2<F>) -> Array2<F> {
        self.forward_portable(x)
    }

    #[inline(always)]
    fn forward_portable(&mut self, x: ArrayView2<F>) -> Array2<F> {
        assert_eq!(x.ncols(), self.inputs, "KAN layer input width");
        self.pack_weights();
        let x = x.as_standard_layout();
        let xs = x.as_slice().expect("as_standard_layout gives standard layout");
        let (batch, inputs, outputs) = (x.nrows(), self.inputs, self.outputs);
        let mut cache = std::mem::take(&mut self.cache);
        cache.clear();
        cache.resize(batch * inputs, EdgeInput::default());
        let mut out = Array2::zeros((batch, outputs));
        let sums = out.as_slice_mut().expect("created in standard layout");
        match self.vectors() {
            1 => self.forward_batch(OneVector, xs, sums, &mut cache),
            n => self.forward_batch(Vectors(n), xs, sums, &mut cache),
        }
        self.cache = cache;
        self.input = x.into_owned();
        out
    }

    /// `forward_rows` over the batch: on rayon in chunks of samples where
    /// that pays, else on the calling thread.
    #[inline(always)]
    fn forward_batch<R: RowVectors>(&self, width: R, x: &[F], sums: &mut [F], cache: &mut [EdgeInput<F>]) {
        let (inputs, outputs) = (self.inputs, self.outputs);
        if worth_parallel(x.len() / inputs, inputs) {
            x.par_chunks(CHUNK * inputs)
                .zip(sums.par_chunks_mut(CHUNK * outputs))
                .zip(cache.par_chunks_mut(CHUNK * inputs))
                .for_each(|((x, sums), cache)| self.forward_rows(width, x, sums, cache));
        } else {
            self.forward_rows(width, x, sums, cache);
        }
    }

    /// Samples `x` (rows of `inputs`) through the layer: each edge input's
    /// features into `cache`, input by input and `LANES` samples at a time
    /// (`evaluate_lanes`), then each node's sum of its edges, w_b silu plus
    /// the span's 4 bases times their rows of `packed`, into `sums`. The 5
    /// terms go into 5 accumulators (5 sum chains through the inputs, not one
    /// chain through memory: that was 2.5 times slower), added at the end.
    #[inline(always)]
    fn forward_rows<R: RowVectors>(&self, width: R, x: &[F], sums: &mut [F], cache: &mut [EdgeInput<F>]) {
        let (inputs, n) = (self.inputs, width.count());
        let block = self.rows_per_input() * n;
        let batch = x.len() / inputs;
        // Input by input: x's columns, each padded to whole lanes (reading
        // 8 values gathered just before as one vector stalled the load).
        let padded = batch.div_ceil(LANES) * LANES;
        let mut columns = vec![F::zero(); inputs * padded];
        for (s, row) in x.chunks_exact(inputs).enumerate() {
            for (i, &x) in row.iter().enumerate() {
                columns[i * padded + s] = x;
            }
        }
        for (i, column) in columns.chunks_exact(padded).enumerate() {
            for (first, xs) in column.chunks_exact(LANES).enumerate().map(|(k, xs)| (k * LANES, xs)) {
                let xs = xs.try_into().expect("chunks of LANES");
                let lanes = LANES.min(batch - first);
                for (l, e) in self.evaluate_lanes(i, xs).into_iter().take(lanes).enumerate() {
                    cache[(first + l) * inputs + i] = e;
                }
            }
        }
        for (sums, cache) in sums.chunks_mut(self.outputs).zip(cache.chunks(inputs)) {
            for (v, sums) in sums.chunks_mut(LANES).enumerate().take(n) {
                let mut terms = [[F::zero(); LANES]; 1 + SPAN_BASES];
                for (w, e) in self.packed.chunks_exact(block).zip(cache) {
                    let first = first_row(e.span) * n + v;
                    add_scaled(&mut terms[0], e.silu, &w[v]);
                    for q in 0..SPAN_BASES {
                        add_scaled(&mut terms[1 + q], e.basis[q], &w[first + q * n]);
                    }
                }
                let [a, b, c, d, e] = terms;
                for (lane, sum) in sums.iter_mut().enumerate() {
                    *sum = ((a[lane] + b[lane]) + (c[lane] + d[lane])) + e[lane];
                }
            }
        }
    }

    /// Each edge's output on the last forward's batch, (batch, inputs,
    /// outputs), from the cached features and `packed`.
    fn last_edge_outputs(&self) -> ndarray::Array3<F> {
        let (inputs, vectors) = (self.inputs, self.vectors());
        ndarray::Array3::from_shape_fn((self.input.nrows(), inputs, self.outputs), |(s, i, o)| {
            let e = &self.cache[s * inputs + i];
            let w = self.weights(i);
            let (v, lane) = (o / LANES, o % LANES);
            let first = first_row(e.span) * vectors + v;
            e.basis
                .iter()
                .enumerate()
                .fold(e.silu * w[v][lane], |sum, (q, &b)| sum + b * w[first + q * vectors][lane])
        })
    }

    /// pykan's sparsity penalty of the last forward's batch (see `kan_sparsity`).
    fn penalty(&self) -> kan_sparsity::Penalty<F> {
        kan_sparsity::penalty(self.input.view(), &self.last_edge_outputs())
    }

    /// The backward pass, compiled for AVX2 where the CPU has it (the same
    /// bits as the portable build).
    fn backward(&mut self, dy: ArrayView2<F>, want_input_grad: bool, sparsity: F) -> Option<Array2<F>> {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { self.backward_avx2(dy, want_input_grad, sparsity) };
        }
        self.backward_portable(dy, want_input_grad, sparsity)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn backward_avx2(
        &mut self,
        dy: ArrayView2<F>,
        want_input_grad: bool,
        sparsity: F,
    ) -> Option<Array2<F>> {
        self.backward_portable(dy, want_input_grad, sparsity)
    }

    /// Per sample and edge input, in sample order (so no sum depends on the
    /// thread count): the gradient g of its edges' outputs (the nodes'
    /// gradient, plus with `sparsity` λ > 0 λ times the penalty's) is added
    /// to its 5 rows of `packed`'s gradient, feature times g, and, where the
    /// input gradient is wanted, each feature's gradient g . row goes
    /// through dsilu and the bases' slopes into the input's. The penalty's
    /// gradient through the input's std is added last.
    #[inline(always)]
    fn backward_portable(
        &mut self,
        dy: ArrayView2<F>,
        want_input_grad: bool,
        sparsity: F,
    ) -> Option<Array2<F>> {
        let (batch, inputs) = (dy.nrows(), self.inputs);
        assert_eq!(self.cache.len(), batch * inputs, "backward without a matching forward");
        let penalty = (sparsity > F::zero()).then(|| self.penalty());
        let mut dpacked = std::mem::take(&mut self.dpacked);
        dpacked.clear();
        dpacked.resize(self.packed.len(), [F::zero(); LANES]);
        let mut dx = vec![F::zero(); if want_input_grad { batch * inputs } else { 0 }];
        let edge_gradient = penalty.as_ref().map(|p| (sparsity, &p.d_edge));
        match self.vectors() {
            1 => self.backward_rows(OneVector, dy, edge_gradient, &mut dpacked, &mut dx),
            n => self.backward_rows(Vectors(n), dy, edge_gradient, &mut dpacked, &mut dx),
        }
        self.add_parameter_gradients(&dpacked);
        self.dpacked = dpacked;
        self.hold_pruned_edges();
        if !want_input_grad {
            return None;
        }
        let mut dx = Array2::from_shape_vec((batch, inputs), dx).expect("batch x inputs gradients");
        if let Some(p) = &penalty {
            dx.scaled_add(sparsity, &p.d_input);
        }
        Some(dx)
    }

    /// Sample by sample in order (so no sum depends on the thread count),
    /// each edge input's gradient g of its edges' outputs: the nodes' `dy`,
    /// plus λ times the penalty's `d_edge` where `edge_gradient` is (λ,
    /// d_edge). Feature times g is added to its 5 rows of `dpacked`; where
    /// `dx` is not empty, g . (dsilu w_b + sum_q slope_q row_q) is the
    /// input's gradient (the rows combined vector by vector, then one dot
    /// product: 5 dot products chained lane by lane were a third of the pass).
    #[inline(always)]
    fn backward_rows<R: RowVectors>(
        &self,
        width: R,
        dy: ArrayView2<F>,
        edge_gradient: Option<(F, &ndarray::Array3<F>)>,
        dpacked: &mut [[F; LANES]],
        dx: &mut [F],
    ) {
        let (inputs, outputs, n) = (self.inputs, self.outputs, width.count());
        let block = self.rows_per_input() * n;
        let mut g = vec![[F::zero(); LANES]; n];
        let fill = |g: &mut [[F; LANES]], s: usize, i: usize| {
            for o in 0..outputs {
                let d_edge = edge_gradient.map_or(F::zero(), |(sparsity, d)| sparsity * d[[s, i, o]]);
                g[o / LANES][o % LANES] = dy[[s, o]] + d_edge;
            }
        };
        for (s, cache) in self.cache.chunks_exact(inputs).enumerate() {
            if edge_gradient.is_none() {
                fill(&mut g, s, 0);
            }
            for (i, ((e, w), d)) in cache
                .iter()
                .zip(self.packed.chunks_exact(block))
                .zip(dpacked.chunks_exact_mut(block))
                .enumerate()
            {
                if edge_gradient.is_some() {
                    fill(&mut g, s, i);
                }
                let first = first_row(e.span) * n;
                for (v, g) in g.iter().enumerate() {
                    add_scaled(&mut d[v], e.silu, g);
                    for q in 0..SPAN_BASES {
                        add_scaled(&mut d[first + q * n + v], e.basis[q], g);
                    }
                }
                if let Some(dx) = dx.get_mut(s * inputs + i) {
                    let slopes = self.basis_slopes(i, e);
                    let mut sum = F::zero();
                    for (v, g) in g.iter().enumerate() {
                        let mut combined = [F::zero(); LANES];
                        add_scaled(&mut combined, e.dsilu, &w[v]);
                        for q in 0..SPAN_BASES {
                            add_scaled(&mut combined, slopes[q], &w[first + q * n + v]);
                        }
                        sum += lane_sum(mul_lanes(g, &combined));
                    }
                    *dx = sum;
                }
            }
        }
    }

    /// Chain rule from the packed weights to w_b, w_s and c.
    fn add_parameter_gradients(&mut self, dpacked: &[[F; LANES]]) {
        let (nb, vectors) = (self.n_basis(), self.vectors());
        for (i, d) in dpacked.chunks(self.rows_per_input() * vectors).enumerate() {
            for o in 0..self.outputs {
                let edge = i * self.outputs + o;
                let (v, lane) = (o / LANES, o % LANES);
                self.grad_scale_base[edge] += d[v][lane];
                let w_s = self.scale_sp[edge];
                let mut d_scale_sp = F::zero();
                for m in 0..nb {
                    let d = d[basis_row(m) * vectors + v][lane];
                    self.grad_coef[edge * nb + m] += w_s * d;
                    d_scale_sp += self.coef[edge * nb + m] * d;
                }
                self.grad_scale_sp[edge] += d_scale_sp;
            }
        }
    }

    /// phi(x) of edge (input i -> output o), evaluated directly from the
    /// knots and coefficients (the reference form, not the matrix fast path),
    /// so what is shown to users is checked against the forward pass.
    fn edge_value(&self, i: usize, o: usize, x: f64) -> f64 {
        self.edge_value_on(&self.knots_f64(i), i, o, x)
    }

    fn knots_f64(&self, i: usize) -> Vec<f64> {
        self.knots.row(i).iter().map(|&k| Real::to_f64(k)).collect()
    }

    /// [`Self::edge_value`] with input i's knots `t` already converted.
    fn edge_value_on(&self, t: &[f64], i: usize, o: usize, x: f64) -> f64 {
        let nk = t.len();
        let edge = i * self.outputs + o;
        let silu = x / (1.0 + (-x).exp());
        let mut spline = 0.0;
        // Bases vanish outside [t_0, t_last), as in the forward pass.
        if x >= t[0] && x < t[nk - 1] {
            let span = t.partition_point(|&knot| knot <= x) - 1;
            let n_basis = self.n_basis();
            for (q, basis) in span_bases(t, span, x).into_iter().enumerate() {
                // Basis span-3+q, dropped when outside the coefficient range.
                if let Some(m) = (span + q).checked_sub(SPLINE_ORDER).filter(|&m| m < n_basis) {
                    spline += Real::to_f64(self.coef[edge * n_basis + m]) * basis;
                }
            }
        }
        let w_b = Real::to_f64(self.scale_base[edge]);
        let w_s = Real::to_f64(self.scale_sp[edge]);
        w_b * silu + w_s * spline
    }

    fn edges(&self) -> usize {
        self.inputs * self.outputs
    }

    fn kept_edges(&self) -> usize {
        self.kept.iter().filter(|&&k| k).count()
    }

    /// Zeroes the gradients of pruned edges, so that an optimiser started
    /// from their zero parameters leaves them at zero.
    fn hold_pruned_edges(&mut self) {
        let nb = self.n_basis();
        for (edge, _) in self.kept.iter().enumerate().filter(|(_, &k)| !k) {
            self.grad_coef[edge * nb..(edge + 1) * nb].fill(F::zero());
            self.grad_scale_base[edge] = F::zero();
            self.grad_scale_sp[edge] = F::zero();
        }
    }

    /// Prunes edge `edge`: its function becomes 0 and stays 0.
    fn prune_edge(&mut self, edge: usize) {
        let nb = self.n_basis();
        self.kept[edge] = false;
        self.coef[edge * nb..(edge + 1) * nb].fill(F::zero());
        self.scale_base[edge] = F::zero();
        self.scale_sp[edge] = F::zero();
    }
}

/// The 4 cubic bases B_{j-3..=j} non-zero on span j at x (Cox-de Boor in
/// the triangular form of The NURBS Book, A2.2). Knots beyond the ends are
/// extrapolated; they only enter bases outside the knot vector, which the
/// caller drops.
fn span_bases(t: &[f64], j: usize, x: f64) -> [f64; 4] {
    let nk = t.len();
    let knot = |a: isize| -> f64 {
        if a < 0 {
            t[0] + a as f64 * (t[1] - t[0])
        } else if a as usize >= nk {
            t[nk - 1] + (a as usize - (nk - 1)) as f64 * (t[nk - 1] - t[nk - 2])
        } else {
            t[a as usize]
        }
    };
    let j = j as isize;
    let mut n = [1.0, 0.0, 0.0, 0.0];
    for r in 1..=3usize {
        let mut saved = 0.0;
        #[allow(clippy::needless_range_loop)] // s also indexes the knots
        for s in 0..r {
            let right = knot(j + s as isize + 1) - x;
            let left = x - knot(j + 1 + s as isize - r as isize);
            let temp = n[s] / (right + left);
            n[s] = saved + right * temp;
            saved = left * temp;
        }
        n[r] = saved;
    }
    n
}

/// Whether a layer's forward pass is big enough to pay for handing chunks
/// of samples to rayon (the small inner layers are not); each sample's
/// sums are the same either way.
fn worth_parallel(batch: usize, inputs: usize) -> bool {
    batch > CHUNK && batch * inputs >= PARALLEL_MIN_EVALUATIONS
}

/// The row of `packed` (within an input's) of basis m: after w_b's row and
/// k zero rows.
#[inline(always)]
fn basis_row(m: usize) -> usize {
    1 + SPLINE_ORDER + m
}

/// The row of `packed` the first of span j's 4 bases (B_{j-3}) meets: those
/// 4 meet 4 consecutive rows, zero ones where j-3+q is not one of the G + k.
#[inline(always)]
fn first_row(span: u32) -> usize {
    1 + span as usize
}

/// acc += a * row, lane by lane: one vector multiply and add.
#[inline(always)]
fn add_scaled<F: Real>(acc: &mut [F; LANES], a: F, row: &[F; LANES]) {
    // Through locals, which the compiler knows do not overlap (through the
    // references it kept 8 scalar multiplies and adds).
    let (mut sum, w) = (*acc, *row);
    for (sum, w) in sum.iter_mut().zip(w) {
        *sum += a * w;
    }
    *acc = sum;
}

/// How many SIMD vectors of `LANES` outputs a row of `packed` holds: a
/// type, so that layers of at most `LANES` outputs (all of the study's)
/// run kernels whose loops over a row's vectors compile away (as a number
/// known only at run time, those loops and their bounds took most of the
/// instructions of a pass).
trait RowVectors: Copy + Send + Sync {
    fn count(self) -> usize;
}

/// A row of one vector: `outputs <= LANES`.
#[derive(Clone, Copy)]
struct OneVector;

impl RowVectors for OneVector {
    #[inline(always)]
    fn count(self) -> usize {
        1
    }
}

/// A row of any number of vectors.
#[derive(Clone, Copy)]
struct Vectors(usize);

impl RowVectors for Vectors {
    #[inline(always)]
    fn count(self) -> usize {
        self.0
    }
}

/// a * b, lane by lane.
#[inline(always)]
fn mul_lanes<F: Real>(a: &[F; LANES], b: &[F; LANES]) -> [F; LANES] {
    std::array::from_fn(|l| a[l] * b[l])
}

/// The sum of a vector's lanes, pairwise in a fixed order (3 dependent
/// adds, not 7).
#[inline(always)]
fn lane_sum<F: Real>(v: [F; LANES]) -> F {
    let quad: [F; 4] = std::array::from_fn(|l| v[l] + v[l + 4]);
    (quad[0] + quad[2]) + (quad[1] + quad[3])
}

/// The KAN model: layers applied in sequence, node sums passed on as they are.
#[derive(Debug, Clone)]
pub struct Kan<F> {
    config: KanConfig,
    layers: Vec<KanLayer<F>>,
    /// λ of pykan's sparsity penalty, added to the loss by `backward`
    /// (0: none, the study's); a training setting, not part of the state.
    sparsity: F,
}

impl<F: Real> Kan<F> {
    pub fn new(config: KanConfig, seed: u64) -> Result<Kan<F>> {
        ensure!(
            config.width.len() >= 2,
            "KAN width needs at least an input and an output layer: {:?}",
            config.width
        );
        ensure!(config.width.iter().all(|&w| w > 0), "KAN widths must be positive: {:?}", config.width);
        ensure!(
            config.spline_order == SPLINE_ORDER,
            "only cubic splines (k = 3) are implemented, got k = {}",
            config.spline_order
        );
        ensure!(config.grid >= 1, "KAN grid needs at least one interval");
        let [lo, hi] = config.grid_range;
        ensure!(
            lo.is_finite() && hi.is_finite() && lo < hi,
            "KAN grid range must be increasing and finite: [{lo}, {hi}]"
        );
        // The initial coefficients are drawn from +-noise_scale / 2G, a range
        // that must exist.
        ensure!(
            config.noise_scale.is_finite() && config.noise_scale >= 0.0,
            "the KAN's noise_scale must be a finite number >= 0, found {}",
            config.noise_scale
        );
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let layers = config.width.windows(2).map(|w| KanLayer::new(w[0], w[1], &config, &mut rng)).collect();
        Ok(Kan { config, layers, sparsity: F::zero() })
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
        l.derive_basis_polynomials();
        Ok(())
    }

    /// The same network with only the first layer's inputs `keep` (in that
    /// order): their edges, knots and everything after them unchanged, the
    /// other inputs' edges dropped, as pykan's `prune_input` does.
    pub fn keep_inputs(&self, keep: &[usize]) -> Result<Kan<F>> {
        let first = &self.layers[0];
        ensure!(!keep.is_empty(), "a KAN needs at least one input");
        ensure!(
            keep.iter().all(|&i| i < first.inputs),
            "inputs {keep:?} of a KAN that has {} inputs",
            first.inputs
        );
        let (outputs, nb) = (first.outputs, first.n_basis());
        let mut layer = first.clone();
        layer.inputs = keep.len();
        layer.knots = first.knots.select(ndarray::Axis(0), keep);
        /// The kept inputs' runs of `per_input` values, in `keep`'s order.
        fn of_inputs<T: Copy>(v: &[T], keep: &[usize], per_input: usize) -> Vec<T> {
            keep.iter().flat_map(|&i| v[i * per_input..(i + 1) * per_input].iter().copied()).collect()
        }
        layer.coef = of_inputs(&first.coef, keep, outputs * nb);
        layer.scale_base = of_inputs(&first.scale_base, keep, outputs);
        layer.scale_sp = of_inputs(&first.scale_sp, keep, outputs);
        layer.kept = of_inputs(&first.kept, keep, outputs);
        layer.grad_coef = vec![F::zero(); layer.coef.len()];
        layer.grad_scale_base = vec![F::zero(); layer.scale_base.len()];
        layer.grad_scale_sp = vec![F::zero(); layer.scale_sp.len()];
        layer.input = Array2::zeros((0, keep.len()));
        layer.cache.clear();
        layer.derive_basis_polynomials();
        let mut config = self.config.clone();
        config.width[0] = keep.len();
        let mut layers = self.layers.clone();
        layers[0] = layer;
        Ok(Kan { config, layers, sparsity: self.sparsity })
    }

    /// Prunes every edge whose score (`Kan::attribution`'s, per layer,
    /// (inputs, outputs)) is below `threshold`, as pykan's `prune_edge`
    /// does ([`Kan::edge_counts`] then says how many are kept).
    pub fn prune_edges(&mut self, scores: &[Array2<f64>], threshold: f64) -> Result<()> {
        ensure!(
            scores.len() == self.layers.len(),
            "{} layers of edge scores for {} layers",
            scores.len(),
            self.layers.len()
        );
        for (l, (layer, scores)) in self.layers.iter_mut().zip(scores).enumerate() {
            ensure!(
                scores.dim() == (layer.inputs, layer.outputs),
                "layer {l}'s edge scores are {:?}, its edges {}x{}",
                scores.dim(),
                layer.inputs,
                layer.outputs
            );
            for ((i, o), &score) in scores.indexed_iter() {
                if score < threshold {
                    layer.prune_edge(i * layer.outputs + o);
                }
            }
        }
        Ok(())
    }

    /// Edges in all layers, and how many of them are kept.
    pub fn edge_counts(&self) -> (usize, usize) {
        (self.layers.iter().map(KanLayer::edges).sum(), self.layers.iter().map(KanLayer::kept_edges).sum())
    }

    pub fn knots(&self, layer: usize) -> ArrayView2<'_, F> {
        self.layers[layer].knots.view()
    }
}

/// pykan's attribution scores of a KAN on some samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Attribution {
    /// Each first-layer input node's score.
    pub inputs: Vec<f64>,
    /// Each edge's score, per layer, (inputs, outputs).
    pub edges: Vec<Array2<f64>>,
}

/// Scores are computed in f64, on a copy loaded from a model's tensors.
impl Kan<f64> {
    /// Each first-layer input's attribution score on the samples `x`, as
    /// pykan's `attribute()` computes it: the output nodes score 1, an edge
    /// scores its activation scale (see `kan_sparsity`) times its output
    /// node's score over that node's std, and a node sums its edges' scores.
    pub fn input_scores(&self, x: ArrayView2<f64>) -> Vec<f64> {
        self.attribution(x).inputs
    }

    /// pykan's `attribute()` on the samples `x`: every edge's score, per
    /// layer (inputs, outputs), and the first layer's input scores.
    pub fn attribution(&self, x: ArrayView2<f64>) -> Attribution {
        let mut layers = self.layers.clone();
        let mut activations = Vec::new();
        let mut h = x.to_owned();
        for layer in &mut layers {
            let out = layer.forward(h.view());
            let scales = kan_sparsity::activation_scales(h.view(), &layer.last_edge_outputs());
            let node_std: Vec<f64> = out.columns().into_iter().map(|c| c.std(1.0)).collect();
            activations.push((scales, node_std));
            h = out;
        }
        let outputs = self.layers.last().map_or(0, |l| l.outputs);
        let mut score = vec![1.0; outputs];
        let mut edges = Vec::with_capacity(activations.len());
        for (scales, node_std) in activations.iter().rev() {
            let edge = Array2::from_shape_fn(scales.dim(), |(i, o)| {
                scales[[i, o]] * score[o] / (node_std[o] + 1e-4)
            });
            score = edge.rows().into_iter().map(|row| row.sum()).collect();
            edges.push(edge);
        }
        edges.reverse();
        Attribution { inputs: score, edges }
    }
}

impl<F: Real> Kan<F> {
    /// The learned edge functions of `layer` sampled at `xs` (in the layer's
    /// input units: standardized features for layer 0), shaped
    /// (inputs, outputs, xs): what `kanodo evaluate` writes for users to see.
    pub fn sample_edges(&self, layer: usize, xs: &[f64]) -> Option<ndarray::Array3<f64>> {
        let l = self.layers.get(layer)?;
        Some(ndarray::Array3::from_shape_fn((l.inputs, l.outputs, xs.len()), |(i, o, n)| {
            l.edge_value(i, o, xs[n])
        }))
    }

    /// phi of every edge of `layer` at each row of `x` (samples, inputs):
    /// (samples, inputs, outputs), what each edge passes on for those inputs.
    pub fn edge_activations(
        &self,
        layer: usize,
        x: ndarray::ArrayView2<f64>,
    ) -> Option<ndarray::Array3<f64>> {
        let l = self.layers.get(layer)?;
        if x.ncols() != l.inputs {
            return None;
        }
        let knots: Vec<Vec<f64>> = (0..l.inputs).map(|i| l.knots_f64(i)).collect();
        Some(ndarray::Array3::from_shape_fn((x.nrows(), l.inputs, l.outputs), |(r, i, o)| {
            l.edge_value_on(&knots[i], i, o, x[[r, i]])
        }))
    }
}

impl<F: Real> Model<F> for Kan<F> {
    fn architecture(&self) -> Architecture {
        Architecture::Kan(self.config.clone())
    }

    fn edge_functions(&self, layer: usize, xs: &[f64]) -> Option<ndarray::Array3<f64>> {
        self.sample_edges(layer, xs)
    }

    fn edge_activations(&self, layer: usize, x: ArrayView2<f64>) -> Option<ndarray::Array3<f64>> {
        Kan::edge_activations(self, layer, x)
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
        let sparsity = self.sparsity;
        for (l, layer) in self.layers.iter_mut().enumerate().rev() {
            match layer.backward(grad.view(), l > 0 || want_input_grad, sparsity) {
                Some(g) => grad = g,
                None => return None,
            }
        }
        Some(grad)
    }

    fn set_sparsity(&mut self, weight: f64) -> Result<()> {
        ensure!(weight.is_finite() && weight >= 0.0, "--sparsity must be a finite number >= 0, got {weight}");
        self.sparsity = F::from_f64(weight);
        Ok(())
    }

    fn sparsity_penalty(&self) -> Option<f64> {
        Some(self.layers.iter().map(|l| l.penalty().value.to_f64()).sum::<f64>() * self.sparsity.to_f64())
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

    /// Per kept edge: G + k coefficients, w_b and w_s (4,700 for the study's KAN).
    fn trainable_parameters(&self) -> usize {
        self.layers.iter().map(|l| l.kept_edges() * (l.n_basis() + 2)).sum()
    }

    /// pykan also counts per edge a mask, 4 symbolic affine values and a
    /// symbolic mask, the knot grid of every input node, and node/subnode
    /// scale and bias per output node (8,444 for the study's KAN).
    fn pykan_equivalent_parameters(&self) -> Option<usize> {
        Some(
            self.layers
                .iter()
                .map(|l| l.edges() * (l.n_basis() + 2 + 6) + l.inputs * l.n_knots() + 4 * l.outputs)
                .sum(),
        )
    }

    /// Names follow pykan's `state_dict` (`act_fun.{l}.coef`, ...).
    fn tensors(&self) -> Vec<NamedTensor> {
        let mut out = Vec::new();
        for (l, layer) in self.layers.iter().enumerate() {
            let (i, o, nb) = (layer.inputs, layer.outputs, layer.n_basis());
            out.push(NamedTensor::new(
                format!("act_fun.{l}.grid"),
                &[i, layer.n_knots()],
                layer.knots.iter().copied(),
            ));
            out.push(NamedTensor::new(format!("act_fun.{l}.coef"), &[i, o, nb], layer.coef.iter().copied()));
            out.push(NamedTensor::new(
                format!("act_fun.{l}.scale_base"),
                &[i, o],
                layer.scale_base.iter().copied(),
            ));
            out.push(NamedTensor::new(
                format!("act_fun.{l}.scale_sp"),
                &[i, o],
                layer.scale_sp.iter().copied(),
            ));
            // Only a pruned network carries a mask, so every other model file reads as before.
            if layer.kept_edges() < layer.edges() {
                let mask = layer.kept.iter().map(|&k| if k { F::one() } else { F::zero() });
                out.push(NamedTensor::new(format!("act_fun.{l}.mask"), &[i, o], mask));
            }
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
            let mask_name = format!("act_fun.{l}.mask");
            layer.kept = vec![true; i * o];
            if tensors.iter().any(|t| t.name == mask_name) {
                let mut mask = vec![F::zero(); i * o];
                load_tensor(tensors, &mask_name, &[i, o], &mut mask)?;
                for (edge, &m) in mask.iter().enumerate() {
                    if m == F::zero() {
                        layer.prune_edge(edge);
                    }
                }
            }
            layer.derive_basis_polynomials();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::gradcheck::{check_model, inputs, projection};
    use crate::models::{gradcheck, Mlp, MlpConfig};

    /// Plain Cox-de Boor recursion over the whole knot vector, as pykan's
    /// `B_batch` computes it: the independent reference for `evaluate`.
    fn cox_de_boor(t: &[f64], x: f64) -> Vec<f64> {
        let mut b: Vec<f64> = t.windows(2).map(|w| if x >= w[0] && x < w[1] { 1.0 } else { 0.0 }).collect();
        for k in 1..=SPLINE_ORDER {
            b = (0..b.len() - 1)
                .map(|m| {
                    (x - t[m]) / (t[m + k] - t[m]) * b[m]
                        + (t[m + k + 1] - x) / (t[m + k + 1] - t[m + 1]) * b[m + 1]
                })
                .collect();
        }
        b
    }

    fn small_kan() -> Kan<f64> {
        kan_of(vec![4, 3, 2])
    }

    /// A KAN of these widths with the test's knots and coefficients.
    fn kan_of(width: Vec<usize>) -> Kan<f64> {
        let config = KanConfig { width, ..KanConfig::default() };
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

    /// Both ways of evaluating the bases: input 0's grid is uniform (the
    /// closed-form pieces, in lanes), input 1's is not (the span table).
    #[test]
    fn span_polynomials_and_derivatives_match_the_full_recursion() {
        let kan = small_kan();
        let layer = &kan.layers[0];
        assert!(layer.uniform[0].is_some() && layer.uniform[1].is_none());
        for input in [0, 1] {
            let t: Vec<f64> = layer.knots.row(input).to_vec();
            for step in 0..400 {
                let x = -3.2 + step as f64 * 0.016;
                let full = cox_de_boor(&t, x);
                let lanes = layer.evaluate_lanes(input, &std::array::from_fn(|l| x + l as f64 * 1e-3));
                let c = lanes[0];
                let basis = c.basis;
                let sigmoid = 1.0 / (1.0 + (-x).exp());
                let inside = (c.span as usize) < t.len() - 1;
                assert!((c.silu - x * sigmoid).abs() < 1e-15);
                assert!(!inside || (c.u - (x - t[c.span as usize])).abs() < 1e-12, "u at {x}");
                let slopes = layer.basis_slopes(input, &c);
                let mut value = vec![0.0; full.len()];
                let mut slope = vec![0.0; full.len()];
                for q in 0..SPAN_BASES {
                    let m = c.span as isize + q as isize - 3;
                    if (0..full.len() as isize).contains(&m) {
                        value[m as usize] = basis[q];
                        slope[m as usize] = slopes[q];
                    }
                }
                for m in 0..full.len() {
                    assert!((value[m] - full[m]).abs() < 1e-12, "B_{m}({x}) {} vs {}", value[m], full[m]);
                    let h = 1e-6;
                    let numeric = (cox_de_boor(&t, x + h)[m] - cox_de_boor(&t, x - h)[m]) / (2.0 * h);
                    assert!((slope[m] - numeric).abs() < 1e-5, "B'_{m}({x}) {} vs {numeric}", slope[m]);
                }
            }
        }
    }

    #[test]
    fn the_study_kan_costs_17820_flops_per_training_sample() {
        // [60, 7, 5, 3], G + k = 8: 60*9*7*2 = 7,560 twice (no input gradient
        // for the first layer), 7*9*5*2 = 630 and 5*9*3*2 = 270 three times.
        assert_eq!(KanConfig::default().training_flops_per_sample(), 17_820.0);
        let one = KanConfig { width: vec![2, 1], grid: 1, ..KanConfig::default() };
        assert_eq!(one.training_flops_per_sample(), (2 * 2 * 5 * 2) as f64);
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
        // Inputs spread beyond the knots, so the silu-only region is covered too.
        let (input_err, param_errs) = check_model(&small_kan(), &inputs(37, 4, 3.0), 2);
        assert!(input_err < 1e-5, "input grad {input_err}");
        assert_eq!(param_errs.len(), 6, "coef, scale_base, scale_sp per layer");
        for (k, (err, largest)) in param_errs.iter().enumerate() {
            assert!(*largest > 1e-3, "parameter {k} got no gradient");
            assert!(*err < 1e-6, "parameter {k} grad {err}");
        }
    }

    #[test]
    fn a_layer_wider_than_one_vector_matches_finite_differences_too() {
        // 11 outputs fill two vectors of LANES per row: backward_rows' `Vectors`
        // path, where each row's vectors interleave.
        let (input_err, param_errs) = check_model(&kan_of(vec![3, 11, 2]), &inputs(23, 3, 3.0), 2);
        assert!(input_err < 1e-5, "input grad {input_err}");
        for (k, (err, largest)) in param_errs.iter().enumerate() {
            assert!(*largest > 1e-3, "parameter {k} got no gradient");
            assert!(*err < 1e-6, "parameter {k} grad {err}");
        }
    }

    #[test]
    fn evaluation_batches_run_in_parallel_and_training_batches_do_not() {
        assert!(worth_parallel(4096, 60));
        assert!(!worth_parallel(64, 60));
        assert!(!worth_parallel(4096, 7));
    }

    #[test]
    fn parallel_passes_give_the_same_bits_on_one_and_two_threads() {
        // 4,096 x 60 takes the rayon path (see the test above) in forward and backward.
        let x = inputs(4096, 60, 1.5).mapv(|v| v as f32);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut kan =
                    Kan::<f32>::new(KanConfig { width: vec![60, 7, 3], ..KanConfig::default() }, 3).unwrap();
                let y = kan.forward(x.view(), Mode::Train);
                let dx = kan.backward(y.view(), true).unwrap();
                let grads: Vec<Vec<f32>> = kan.parameters().iter().map(|p| p.grad.to_vec()).collect();
                (y, dx, grads)
            })
        };
        assert!(run(1) == run(2), "results depend on the thread count");
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_builds_of_both_passes_give_the_portable_bits() {
        if !std::is_x86_feature_detected!("avx2") {
            // Without AVX2 the dispatch runs the portable build, which would
            // only be compared with itself.
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "CI=true: this CPU has no AVX2, so the AVX2 build of the KAN's passes cannot be checked"
            );
            eprintln!("skipped: this CPU has no AVX2; the AVX2 build of the KAN's passes was not compared");
            return;
        }
        // A training-sized batch: the serial path.
        let x = inputs(64, 60, 1.5).mapv(|v| v as f32);
        let mut fast = Kan::<f32>::new(KanConfig::default(), 3).unwrap();
        let mut portable = fast.clone();
        let through = |kan: &mut Kan<f32>, avx2: bool| {
            let mut y = x.clone();
            for layer in &mut kan.layers {
                // SAFETY: the CPU supports AVX2, checked above.
                y = if avx2 {
                    unsafe { layer.forward_avx2(y.view()) }
                } else {
                    layer.forward_portable(y.view())
                };
            }
            // The backward pass the same way: each build on the features of
            // the forward under test.
            let mut grad = y.clone();
            for layer in kan.layers.iter_mut().rev() {
                grad = if avx2 {
                    // SAFETY: as above.
                    unsafe { layer.backward_avx2(grad.view(), true, 0.0) }.unwrap()
                } else {
                    layer.backward_portable(grad.view(), true, 0.0).unwrap()
                };
            }
            let grads: Vec<Vec<u32>> =
                kan.parameters().iter().map(|p| p.grad.iter().map(|g| g.to_bits()).collect()).collect();
            (y.mapv(f32::to_bits), grad.mapv(f32::to_bits), grads)
        };
        assert!(through(&mut fast, true) == through(&mut portable, false), "the builds differ");
    }

    /// The sparsity penalty's gradient, through every layer's parameters and
    /// (for the later layers) through their inputs into the earlier ones,
    /// against central differences of the projected output plus λ penalty.
    #[test]
    fn the_sparsity_gradient_matches_finite_differences_through_every_layer() {
        let config = KanConfig { width: vec![3, 4, 2], grid: 3, ..KanConfig::default() };
        let mut kan = Kan::<f64>::new(config, 7).unwrap();
        let lambda = 0.3;
        kan.set_sparsity(lambda).unwrap();
        let x = gradcheck::inputs(6, 3, 0.9);
        let proj = gradcheck::projection(6, 2);
        let objective = |m: &Kan<f64>, x: &Array2<f64>| {
            let mut m = m.clone();
            let out = m.forward(x.view(), Mode::Train);
            gradcheck::project(out.view(), &proj) + m.sparsity_penalty().unwrap()
        };
        let mut trained = kan.clone();
        trained.forward(x.view(), Mode::Train);
        assert!(trained.sparsity_penalty().unwrap() > 0.0);
        let dx = trained.backward(proj.view(), true).unwrap();
        let mut xs: Vec<f64> = x.iter().copied().collect();
        let worst = gradcheck::check(&mut xs, dx.as_slice().unwrap(), |v| {
            objective(&kan, &Array2::from_shape_vec((6, 3), v.to_vec()).unwrap())
        });
        assert!(worst < 1e-5, "input: {worst}");
        let grads: Vec<Vec<f64>> = trained.parameters().iter().map(|p| p.grad.to_vec()).collect();
        for (k, g) in grads.iter().enumerate() {
            let mut probe = kan.clone();
            let mut values = probe.parameters()[k].value.to_vec();
            let worst = gradcheck::check(&mut values, g, |v| {
                probe.parameters()[k].value.copy_from_slice(v);
                objective(&probe, &x)
            });
            assert!(worst < 1e-5, "parameter tensor {k}: {worst}");
        }
        // λ = 0 is the study's loss: the gradient of the output alone.
        let mut plain = kan.clone();
        plain.set_sparsity(0.0).unwrap();
        plain.forward(x.view(), Mode::Train);
        let plain_dx = plain.backward(proj.view(), true).unwrap();
        assert!((&plain_dx - &dx).iter().any(|d| d.abs() > 1e-9), "the penalty changes the gradient");
        assert!(Mlp::<f64>::new(MlpConfig::default(), 1).unwrap().set_sparsity(0.1).is_err());
    }

    /// Keeping inputs 0 and 2 of 3 gives the network whose input 1 has no
    /// edges, and an input without edges scores 0 in the attribution.
    #[test]
    fn keeping_inputs_drops_exactly_the_other_inputs_edges() {
        let config = KanConfig { width: vec![3, 4, 2], grid: 3, ..KanConfig::default() };
        let kan = Kan::<f64>::new(config, 3).unwrap();
        let x = gradcheck::inputs(7, 3, 1.1);
        let mut pruned = kan.keep_inputs(&[0, 2]).unwrap();
        assert_eq!(pruned.architecture().inputs(), 2);
        let kept = pruned.forward(x.select(ndarray::Axis(1), &[0, 2]).view(), Mode::Eval);
        let mut silenced = kan.clone();
        let outputs = silenced.layers[0].outputs;
        for o in 0..outputs {
            silenced.layers[0].scale_base[outputs + o] = 0.0;
            silenced.layers[0].scale_sp[outputs + o] = 0.0;
        }
        let full = silenced.forward(x.view(), Mode::Eval);
        assert!((&kept - &full).iter().all(|d| d.abs() < 1e-12), "{kept} vs {full}");
        let scores = silenced.input_scores(x.view());
        assert_eq!(scores[1], 0.0);
        assert!(scores[0] > 0.0 && scores[2] > 0.0, "{scores:?}");
        // The pruned file round-trips its smaller first layer.
        let mut restored = Kan::<f64>::new(pruned.config.clone(), 9).unwrap();
        restored.load_tensors(&pruned.tensors()).unwrap();
        assert_eq!(restored.forward(x.select(ndarray::Axis(1), &[0, 2]).view(), Mode::Eval), kept);
        assert!(kan.keep_inputs(&[3]).is_err() && kan.keep_inputs(&[]).is_err());
    }

    #[test]
    fn pruned_edges_go_to_zero_stay_there_and_round_trip() {
        let config = KanConfig { width: vec![3, 4, 2], grid: 3, ..KanConfig::default() };
        let mut kan = Kan::<f64>::new(config, 4).unwrap();
        let x = gradcheck::inputs(9, 3, 1.1);
        let attribution = kan.attribution(x.view());
        assert_eq!(attribution.edges.iter().map(|e| e.dim()).collect::<Vec<_>>(), [(3, 4), (4, 2)]);
        // An input's score is the sum of its edges' (pykan's node score).
        for (i, score) in attribution.inputs.iter().enumerate() {
            assert!((attribution.edges[0].row(i).sum() - score).abs() < 1e-12);
        }
        // The median edge score of each layer as the threshold: about half go.
        let threshold = {
            let mut all: Vec<f64> = attribution.edges.iter().flat_map(|e| e.iter().copied()).collect();
            all.sort_by(f64::total_cmp);
            all[all.len() / 2]
        };
        let before = kan.trainable_parameters();
        kan.prune_edges(&attribution.edges, threshold).unwrap();
        let (edges, kept) = kan.edge_counts();
        assert_eq!(edges, 20);
        assert!(kept > 0 && kept < 20, "{kept}");
        assert_eq!(kan.trainable_parameters(), before / 20 * kept);
        let pruned: Vec<(usize, usize, usize)> = attribution
            .edges
            .iter()
            .enumerate()
            .flat_map(|(l, e)| {
                e.indexed_iter()
                    .filter(|(_, &v)| v < threshold)
                    .map(move |((i, o), _)| (l, i, o))
                    .collect::<Vec<_>>()
            })
            .collect();
        let all_pruned_are_zero = |kan: &Kan<f64>| {
            pruned.iter().all(|&(l, i, o)| {
                kan.sample_edges(l, &[-1.5, 0.0, 0.7])
                    .unwrap()
                    .slice(ndarray::s![i, o, ..])
                    .iter()
                    .all(|&v| v == 0.0)
            })
        };
        assert!(all_pruned_are_zero(&kan));
        // A training step leaves them at zero: their gradients are held at 0.
        kan.forward(x.view(), Mode::Train);
        kan.backward(projection(9, 2).view(), false);
        for p in kan.parameters() {
            for (v, g) in p.value.iter_mut().zip(p.grad) {
                *v -= 0.1 * g;
            }
        }
        assert!(all_pruned_are_zero(&kan));
        // The mask travels with the file (pykan's act_fun.{l}.mask), and
        // only a pruned network has one.
        let mut restored = Kan::<f64>::new(kan.config.clone(), 8).unwrap();
        restored.load_tensors(&kan.tensors()).unwrap();
        assert_eq!(restored.edge_counts(), kan.edge_counts());
        assert_eq!(restored.forward(x.view(), Mode::Eval), kan.forward(x.view(), Mode::Eval));
        assert!(kan.tensors().iter().any(|t| t.name == "act_fun.0.mask"));
        assert!(!small_kan().tensors().iter().any(|t| t.name.ends_with(".mask")));
        // The input gradient is still the true one (the parameters' are held
        // at 0 for pruned edges on purpose, so a finite difference disagrees there).
        let (input_err, _) = check_model(&restored, &x, 2);
        assert!(input_err < 1e-6, "input grad {input_err}");
    }

    #[test]
    fn gradients_accumulate_until_zeroed() {
        let mut kan = small_kan();
        let x = inputs(5, 4, 1.0);
        let proj = projection(5, 2);
        kan.forward(x.view(), Mode::Train);
        // Not asked for, no input gradient comes back: the first layer computes none.
        assert!(kan.backward(proj.view(), false).is_none());
        let once: Vec<f64> = kan.parameters()[0].grad.to_vec();
        kan.forward(x.view(), Mode::Train);
        kan.backward(proj.view(), false);
        let twice: Vec<f64> = kan.parameters()[0].grad.to_vec();
        assert!(once.iter().zip(&twice).all(|(a, b)| (2.0 * a - b).abs() < 1e-12));
        kan.zero_grad();
        assert!(kan.parameters()[0].grad.iter().all(|&g| g == 0.0));
    }

    #[test]
    fn parameter_gradients_do_not_depend_on_asking_for_the_inputs() {
        // Training asks for no input gradient: every layer's parameters must
        // still get theirs, through the layers after them.
        let (x, proj) = (inputs(5, 4, 1.0), projection(5, 2));
        let grads = |want_input_grad: bool| {
            let mut kan = small_kan();
            kan.forward(x.view(), Mode::Train);
            kan.backward(proj.view(), want_input_grad);
            kan.parameters().iter().map(|p| p.grad.to_vec()).collect::<Vec<_>>()
        };
        let (without, with) = (grads(false), grads(true));
        assert_eq!(without, with);
        assert!(without.iter().all(|g| g.iter().any(|&v| v != 0.0)), "every tensor has a gradient");
    }

    #[test]
    fn sampled_edges_sum_to_the_forward_output() {
        let mut kan = Kan::<f64>::new(KanConfig { width: vec![3, 2], ..KanConfig::default() }, 5).unwrap();
        // Inputs inside and outside the knot range (only SiLU remains outside).
        let x = ndarray::array![[0.3, -1.7, 2.9], [-0.05, 0.8, -3.5]];
        let y = kan.forward(x.view(), Mode::Eval);
        for (r, row) in x.rows().into_iter().enumerate() {
            for o in 0..2 {
                let summed: f64 = (0..3).map(|i| kan.sample_edges(0, &[row[i]]).unwrap()[[i, o, 0]]).sum();
                assert!((summed - y[[r, o]]).abs() < 1e-12, "row {r} output {o}: {summed} vs {}", y[[r, o]]);
            }
        }
        assert!(kan.sample_edges(1, &[0.0]).is_none());
        let per_sample = kan.edge_activations(0, x.view()).unwrap();
        for r in 0..2 {
            for o in 0..2 {
                let summed: f64 = (0..3).map(|i| per_sample[[r, i, o]]).sum();
                assert!((summed - y[[r, o]]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn bad_knots_are_rejected() {
        let mut kan = small_kan();
        assert!(kan.set_knots(0, 0, &[0.0; 12]).is_err());
        assert!(kan.set_knots(0, 9, &[0.0; 12]).is_err());
        assert!(Kan::<f32>::new(KanConfig { spline_order: 2, ..KanConfig::default() }, 1).is_err());
        for noise_scale in [-0.1, f64::NAN, f64::INFINITY] {
            let err = Kan::<f32>::new(KanConfig { noise_scale, ..KanConfig::default() }, 1).err();
            assert!(err.is_some_and(|e| e.to_string().contains("noise_scale")), "{noise_scale}");
        }
        assert!(Kan::<f32>::new(KanConfig { noise_scale: 0.0, ..KanConfig::default() }, 1).is_ok());
    }
}
