//! A multilayer perceptron as in paper §IV-B-1: dense → batch norm → ReLU for each hidden
//! layer, then a linear output layer; with backward pass and Adam.
//!
//! Two modes, as in PyTorch:
//! - **train** ([`Mlp::forward_train`]): batch norm uses the batch's mean and (biased)
//!   variance, and updates the running statistics with momentum 0.1 (unbiased variance);
//!   [`Mlp::backward`] then gives exact gradients through the batch statistics.
//! - **eval** ([`Mlp::forward_eval`]): batch norm uses the running statistics, and is folded
//!   into the preceding dense layer (`W' = diag(γ/√(σ²+ε)) W`, `b' = (b − μ)·γ/√(σ²+ε) + β`),
//!   so inference is three matrix products and two ReLUs, on weights packed once after each
//!   change ([`crate::packed`]).
//!
//! Parameters live in one flat vector (per dense layer `W` then `b`; per hidden layer `γ`
//! then `β`), which makes Adam, finiteness checks and snapshots single loops. All batch
//! buffers live inside the struct and only grow, so steady-state calls do not allocate.
//!
//! One file, though long: the forward passes, the backward pass and the flat parameter
//! layout are one reason to change (a layer change touches all of them together), and a
//! quarter of the file is the tests that hold them together (gradient checks, folded and
//! packed eval against the explicit one).

use rand::{Rng, RngExt};

use crate::ModelError;
use crate::adam::{Adam, AdamConfig, AdamStep};
use crate::float::Float;
use crate::linalg::{ensure_len, gemm_nn, gemm_nt, gemm_tn, is_small};
use crate::packed::{PackedDense, PackedForward};
use crate::params::{BatchNormParams, DenseParams, MlpParams};

/// Batch-norm ε (PyTorch's default).
pub const BN_EPS: f32 = 1e-5;
/// Weight of the newest batch in the running statistics (PyTorch's default).
pub const BN_MOMENTUM: f64 = 0.1;

#[derive(Debug, Clone, Copy)]
struct DenseSlot {
    w: usize,
    b: usize,
}

#[derive(Debug, Clone, Copy)]
struct NormSlot {
    gamma: usize,
    beta: usize,
}

/// Activations kept by the last training forward pass for the backward pass.
#[derive(Debug, Clone, Default)]
struct TrainCache<T> {
    rows: usize,
    input: Vec<T>,
    /// Per hidden layer: the normalised pre-activations x̂.
    xhat: Vec<Vec<T>>,
    /// Per hidden layer: ReLU(γ x̂ + β).
    act: Vec<Vec<T>>,
    /// Per hidden layer: 1/√(σ²_batch + ε).
    inv_std: Vec<Vec<T>>,
    out: Vec<T>,
    grad_a: Vec<T>,
    grad_b: Vec<T>,
    sum1: Vec<T>,
    sum2: Vec<T>,
    /// One row of ∂L/∂y through the ReLU (batch-norm backward).
    dy: Vec<T>,
}

/// Batch norm folded into the dense layers and the result packed for the inference kernel,
/// rebuilt lazily after any parameter change (every mutating method clears `valid`, so a
/// forward never sees weights older than the parameters).
#[derive(Debug, Clone, Default)]
struct EvalCache<T> {
    valid: bool,
    /// Folded weights and biases, row-major (`outputs × inputs`), for small batches.
    weights: Vec<Vec<T>>,
    biases: Vec<Vec<T>>,
    layers: Vec<PackedDense<T>>,
    /// The network's own activation buffers ([`Mlp::forward_eval`]).
    scratch: EvalScratch<T>,
}

/// The activation buffers of one inference pass, apart from the network so that several
/// blocks of rows can run through one network at once, each with its own
/// ([`Mlp::forward_eval_rows`]).
#[derive(Debug, Clone, Default)]
pub struct EvalScratch<T> {
    buf_a: Vec<T>,
    buf_b: Vec<T>,
}

/// Everything training changes, to roll a network back after divergence.
#[derive(Debug, Clone, Default)]
pub struct MlpState<T: Float = f32> {
    params: Vec<T>,
    running_mean: Vec<Vec<T>>,
    running_var: Vec<Vec<T>>,
    adam: Option<Adam<T>>,
}

/// A batch-normalised ReLU MLP over `T` (f32 for models, f64 for gradient checks).
#[derive(Debug, Clone)]
pub struct Mlp<T: Float = f32> {
    sizes: Vec<usize>,
    dense: Vec<DenseSlot>,
    norms: Vec<NormSlot>,
    params: Vec<T>,
    grads: Vec<T>,
    running_mean: Vec<Vec<T>>,
    running_var: Vec<Vec<T>>,
    bn_eps: T,
    adam: Adam<T>,
    train: TrainCache<T>,
    eval: EvalCache<T>,
}

fn layout(sizes: &[usize]) -> (Vec<DenseSlot>, Vec<NormSlot>, usize) {
    let mut dense = Vec::with_capacity(sizes.len() - 1);
    let mut norms = Vec::with_capacity(sizes.len().saturating_sub(2));
    let mut off = 0;
    for l in 0..sizes.len() - 1 {
        let (fan_in, fan_out) = (sizes[l], sizes[l + 1]);
        dense.push(DenseSlot {
            w: off,
            b: off + fan_in * fan_out,
        });
        off += fan_in * fan_out + fan_out;
        if l + 2 < sizes.len() {
            norms.push(NormSlot {
                gamma: off,
                beta: off + fan_out,
            });
            off += 2 * fan_out;
        }
    }
    (dense, norms, off)
}

impl<T: AdamStep + PackedForward> Mlp<T> {
    /// A network with layer widths `sizes = [inputs, hidden…, outputs]`, initialised like
    /// PyTorch's `nn.Linear` (weights and biases uniform in ±1/√fan_in), γ = 1, β = 0,
    /// running mean 0 and variance 1.
    pub fn new<R: Rng + ?Sized>(
        sizes: &[usize],
        adam: AdamConfig,
        rng: &mut R,
    ) -> Result<Self, ModelError> {
        if sizes.len() < 2 {
            return Err(ModelError::InvalidConfig {
                field: "layer sizes".into(),
                reason: format!("need at least inputs and outputs, got {sizes:?}"),
            });
        }
        if let Some(i) = sizes.iter().position(|&s| s == 0) {
            return Err(ModelError::InvalidConfig {
                field: format!("layer sizes[{i}]"),
                reason: "every layer needs at least one unit".into(),
            });
        }
        adam.validate()?;
        let (dense, norms, count) = layout(sizes);
        let mut params = vec![T::zero(); count];
        for (l, slot) in dense.iter().enumerate() {
            let (fan_in, fan_out) = (sizes[l], sizes[l + 1]);
            let bound = 1.0 / (fan_in as f64).sqrt();
            for p in &mut params[slot.w..slot.b + fan_out] {
                *p = T::lit(rng.random_range(-bound..bound));
            }
        }
        for (l, slot) in norms.iter().enumerate() {
            params[slot.gamma..slot.beta].fill(T::one());
            params[slot.beta..slot.beta + sizes[l + 1]].fill(T::zero());
        }
        let hidden = &sizes[1..sizes.len() - 1];
        Ok(Mlp {
            sizes: sizes.to_vec(),
            dense,
            norms,
            grads: vec![T::zero(); count],
            params,
            running_mean: hidden.iter().map(|&h| vec![T::zero(); h]).collect(),
            running_var: hidden.iter().map(|&h| vec![T::one(); h]).collect(),
            bn_eps: T::lit(BN_EPS.into()),
            adam: Adam::new(adam, count),
            train: TrainCache::default(),
            eval: EvalCache::default(),
        })
    }

    /// Layer widths `[inputs, hidden…, outputs]`.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }
    /// Input width.
    pub fn inputs(&self) -> usize {
        self.sizes[0]
    }
    /// Output width.
    pub fn outputs(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }
    /// Number of trainable parameters.
    pub fn param_count(&self) -> usize {
        self.params.len()
    }
    /// The flat trainable parameters (see the module doc for the order).
    pub fn params(&self) -> &[T] {
        &self.params
    }
    /// Mutable access to the trainable parameters (invalidates the folded eval weights).
    pub fn params_mut(&mut self) -> &mut [T] {
        self.eval.valid = false;
        &mut self.params
    }
    /// Gradients from the last [`Mlp::backward`], laid out like [`Mlp::params`].
    pub fn grads(&self) -> &[T] {
        &self.grads
    }
    /// The optimiser's settings.
    pub fn adam_config(&self) -> AdamConfig {
        self.adam.config
    }
    /// `true` when every batch-norm running statistic is finite (the parameters are checked
    /// by every Adam step; see [`Mlp::adam_step`]).
    pub fn stats_finite(&self) -> bool {
        self.running_mean.iter().flatten().all(|v| v.finite())
            && self.running_var.iter().flatten().all(|v| v.finite())
    }

    /// `true` when every parameter and running statistic is finite.
    pub fn is_finite(&self) -> bool {
        self.params.iter().all(|v| v.finite())
            && self.running_mean.iter().flatten().all(|v| v.finite())
            && self.running_var.iter().flatten().all(|v| v.finite())
    }

    fn check_rows(&self, what: &str, x: &[T], rows: usize) -> Result<(), ModelError> {
        if x.len() != rows * self.inputs() {
            return Err(ModelError::dim(
                format!("{what} input length"),
                x.len(),
                format!("{rows} rows × input width {}", self.inputs()),
                rows * self.inputs(),
            ));
        }
        Ok(())
    }

    /// Training-mode forward pass over `rows` rows of `x` (row-major, `rows × inputs`).
    /// Uses batch statistics (so `rows ≥ 2`), updates the running statistics, and keeps the
    /// activations for [`Mlp::backward`]. Returns the `rows × outputs` outputs.
    pub fn forward_train(&mut self, x: &[T], rows: usize) -> Result<&[T], ModelError> {
        self.check_rows("training batch", x, rows)?;
        if rows < 2 {
            return Err(ModelError::InvalidConfig {
                field: "training batch rows".into(),
                reason: format!("batch norm needs at least 2 rows, got {rows}"),
            });
        }
        self.eval.valid = false;
        let layers = self.dense.len();
        let hidden = layers - 1;
        let c = &mut self.train;
        c.rows = rows;
        c.xhat.resize_with(hidden, Vec::new);
        c.act.resize_with(hidden, Vec::new);
        c.inv_std.resize_with(hidden, Vec::new);
        ensure_len(&mut c.input, x.len());
        c.input[..x.len()].copy_from_slice(x);
        let n = T::lit(rows as f64);
        let unbias = T::lit(rows as f64 / (rows as f64 - 1.0));
        let momentum = T::lit(BN_MOMENTUM);
        let keep = T::one() - momentum;
        for l in 0..layers {
            let (fan_in, fan_out) = (self.sizes[l], self.sizes[l + 1]);
            let slot = self.dense[l];
            let w = &self.params[slot.w..slot.b];
            let b = &self.params[slot.b..slot.b + fan_out];
            let (done, rest) = c.act.split_at_mut(l.min(hidden));
            let prev: &[T] = if l == 0 {
                &c.input[..rows * fan_in]
            } else {
                &done[l - 1][..rows * fan_in]
            };
            let z: &mut Vec<T> = if l < hidden {
                &mut c.xhat[l]
            } else {
                &mut c.out
            };
            ensure_len(z, rows * fan_out);
            let z = &mut z[..rows * fan_out];
            for row in z.chunks_exact_mut(fan_out) {
                row.copy_from_slice(b);
            }
            gemm_nt(z, prev, w, rows, fan_in, fan_out, T::one());
            if l == hidden {
                break;
            }
            // Batch norm with the batch's statistics, then ReLU.
            let ns = self.norms[l];
            let gamma = &self.params[ns.gamma..ns.beta];
            let beta = &self.params[ns.beta..ns.beta + fan_out];
            ensure_len(&mut c.sum1, fan_out);
            ensure_len(&mut c.sum2, fan_out);
            let mean = &mut c.sum1[..fan_out];
            let var = &mut c.sum2[..fan_out];
            mean.fill(T::zero());
            var.fill(T::zero());
            for row in z.chunks_exact(fan_out) {
                for (m, &v) in mean.iter_mut().zip(row) {
                    *m += v;
                }
            }
            mean.iter_mut().for_each(|m| *m /= n);
            for row in z.chunks_exact(fan_out) {
                for ((s, &v), &m) in var.iter_mut().zip(row).zip(mean.iter()) {
                    let d = v - m;
                    *s += d * d;
                }
            }
            var.iter_mut().for_each(|s| *s /= n);
            let inv_std = &mut c.inv_std[l];
            inv_std.clear();
            inv_std.extend(var.iter().map(|&v| T::one() / (v + self.bn_eps).sqrt()));
            for j in 0..fan_out {
                let rm = &mut self.running_mean[l][j];
                *rm = keep * *rm + momentum * mean[j];
                let rv = &mut self.running_var[l][j];
                *rv = keep * *rv + momentum * var[j] * unbias;
            }
            let act = &mut rest[0];
            ensure_len(act, rows * fan_out);
            let act = &mut act[..rows * fan_out];
            for (zrow, arow) in z
                .chunks_exact_mut(fan_out)
                .zip(act.chunks_exact_mut(fan_out))
            {
                // Equal-length reslices let the compiler drop bounds checks and vectorise.
                let (zrow, arow) = (&mut zrow[..fan_out], &mut arow[..fan_out]);
                let (mean, inv_std) = (&mean[..fan_out], &inv_std[..fan_out]);
                let (gamma, beta) = (&gamma[..fan_out], &beta[..fan_out]);
                for j in 0..fan_out {
                    let xh = (zrow[j] - mean[j]) * inv_std[j];
                    zrow[j] = xh;
                    let y = gamma[j] * xh + beta[j];
                    arow[j] = if y > T::zero() { y } else { T::zero() };
                }
            }
        }
        Ok(&self.train.out[..rows * self.outputs()])
    }

    /// Back-propagates `grad_out = ∂L/∂output` (`rows × outputs` of the last
    /// [`Mlp::forward_train`]) and stores `∂L/∂params` in [`Mlp::grads`].
    pub fn backward(&mut self, grad_out: &[T]) -> Result<(), ModelError> {
        let c = &mut self.train;
        let rows = c.rows;
        let outputs = self.sizes[self.sizes.len() - 1];
        if rows == 0 {
            return Err(ModelError::InvalidConfig {
                field: "backward".into(),
                reason: "needs a training forward pass first".into(),
            });
        }
        let len = grad_out.len();
        ModelError::check_rows("output gradient length", len, rows, "output width", outputs)?;
        let max_width = self.sizes.iter().copied().max().unwrap_or(0);
        ensure_len(&mut c.grad_a, rows * max_width);
        ensure_len(&mut c.grad_b, rows * max_width);
        c.grad_a[..grad_out.len()].copy_from_slice(grad_out);
        let n = T::lit(rows as f64);
        let layers = self.dense.len();
        for l in (0..layers).rev() {
            let (fan_in, fan_out) = (self.sizes[l], self.sizes[l + 1]);
            let g = &mut c.grad_a[..rows * fan_out];
            if l + 1 < layers {
                // Through ReLU and batch norm: g is ∂L/∂act, becomes ∂L/∂z.
                let ns = self.norms[l];
                let xhat = &c.xhat[l][..rows * fan_out];
                let act = &c.act[l][..rows * fan_out];
                let inv_std = &c.inv_std[l];
                let (dgamma, rest) = self.grads[ns.gamma..].split_at_mut(fan_out);
                let dbeta = &mut rest[..fan_out];
                dgamma.fill(T::zero());
                dbeta.fill(T::zero());
                let sum1 = &mut c.sum1[..fan_out];
                let sum2 = &mut c.sum2[..fan_out];
                sum1.fill(T::zero());
                sum2.fill(T::zero());
                ensure_len(&mut c.dy, fan_out);
                let dy = &mut c.dy[..fan_out];
                let gamma = &self.params[ns.gamma..ns.beta];
                for ((grow, xrow), arow) in g
                    .chunks_exact_mut(fan_out)
                    .zip(xhat.chunks_exact(fan_out))
                    .zip(act.chunks_exact(fan_out))
                {
                    let (grow, xrow, arow) =
                        (&mut grow[..fan_out], &xrow[..fan_out], &arow[..fan_out]);
                    let (dgamma, dbeta) = (&mut dgamma[..fan_out], &mut dbeta[..fan_out]);
                    let (sum1, sum2, gamma) = (
                        &mut sum1[..fan_out],
                        &mut sum2[..fan_out],
                        &gamma[..fan_out],
                    );
                    // Three simple passes (each vectorises; one fused loop did not). The
                    // ReLU's select loads both operands first and writes its own row:
                    // with `grow[j]` read only when `arow[j] > 0` and written back in place,
                    // LLVM made it a branch per element (¼ of an epoch).
                    for j in 0..fan_out {
                        let (g, a) = (grow[j], arow[j]);
                        dy[j] = if a > T::zero() { g } else { T::zero() };
                    }
                    for j in 0..fan_out {
                        dgamma[j] += dy[j] * xrow[j];
                        dbeta[j] += dy[j];
                    }
                    for j in 0..fan_out {
                        let dxh = dy[j] * gamma[j];
                        grow[j] = dxh;
                        sum1[j] += dxh;
                        sum2[j] += dxh * xrow[j];
                    }
                }
                // ∂z = (1/σ)(∂x̂ − mean(∂x̂) − x̂·mean(∂x̂·x̂)); per-column factors first.
                for j in 0..fan_out {
                    sum1[j] /= n;
                    sum2[j] /= n;
                }
                let (inv_std, sum1, sum2) =
                    (&inv_std[..fan_out], &sum1[..fan_out], &sum2[..fan_out]);
                for (grow, xrow) in g.chunks_exact_mut(fan_out).zip(xhat.chunks_exact(fan_out)) {
                    let (grow, xrow) = (&mut grow[..fan_out], &xrow[..fan_out]);
                    for j in 0..fan_out {
                        grow[j] = inv_std[j] * (grow[j] - sum1[j] - xrow[j] * sum2[j]);
                    }
                }
            }
            let slot = self.dense[l];
            let prev: &[T] = if l == 0 {
                &c.input[..rows * fan_in]
            } else {
                &c.act[l - 1][..rows * fan_in]
            };
            let (dw, rest) = self.grads[slot.w..].split_at_mut(fan_in * fan_out);
            gemm_tn(dw, g, prev, fan_out, rows, fan_in, T::zero());
            let db = &mut rest[..fan_out];
            db.fill(T::zero());
            for grow in g.chunks_exact(fan_out) {
                for (d, &v) in db.iter_mut().zip(grow) {
                    *d += v;
                }
            }
            if l > 0 {
                let w = &self.params[slot.w..slot.b];
                gemm_nn(
                    &mut c.grad_b[..rows * fan_in],
                    g,
                    w,
                    rows,
                    fan_out,
                    fan_in,
                    T::zero(),
                );
                std::mem::swap(&mut c.grad_a, &mut c.grad_b);
            }
        }
        Ok(())
    }

    /// One Adam step with the gradients of the last [`Mlp::backward`]. Returns `false` when
    /// a parameter became non-finite (the caller rolls back, see [`Mlp::load_state`]).
    pub fn adam_step(&mut self) -> bool {
        self.eval.valid = false;
        self.adam.step(&mut self.params, &self.grads)
    }

    /// Folds and packs the weights for inference if a parameter changed since the last
    /// time ([`Mlp::forward_eval_rows`] needs it done; [`Mlp::forward_eval`] does it).
    pub fn prepare_eval(&mut self) {
        self.refresh_folded();
    }

    fn refresh_folded(&mut self) {
        if self.eval.valid {
            return;
        }
        let layers = self.dense.len();
        let e = &mut self.eval;
        e.layers.resize_with(layers, PackedDense::default);
        e.weights.resize_with(layers, Vec::new);
        e.biases.resize_with(layers, Vec::new);
        for l in 0..layers {
            let (fan_in, fan_out) = (self.sizes[l], self.sizes[l + 1]);
            let slot = self.dense[l];
            let (fw, fb) = (&mut e.weights[l], &mut e.biases[l]);
            fw.clear();
            fw.extend_from_slice(&self.params[slot.w..slot.b]);
            fb.clear();
            fb.extend_from_slice(&self.params[slot.b..slot.b + fan_out]);
            if l + 1 < layers {
                let ns = self.norms[l];
                for j in 0..fan_out {
                    let scale =
                        self.params[ns.gamma + j] / (self.running_var[l][j] + self.bn_eps).sqrt();
                    for v in &mut fw[j * fan_in..(j + 1) * fan_in] {
                        *v *= scale;
                    }
                    fb[j] = (fb[j] - self.running_mean[l][j]) * scale + self.params[ns.beta + j];
                }
            }
            e.layers[l].pack(fw, fb, fan_in, fan_out);
        }
        e.valid = true;
    }

    /// Eval-mode forward pass (running statistics, batch norm folded, weights packed) of
    /// `rows` rows of `x` into `out` (`rows × outputs`).
    pub fn forward_eval(&mut self, x: &[T], rows: usize, out: &mut [T]) -> Result<(), ModelError> {
        self.refresh_folded();
        let mut scratch = std::mem::take(&mut self.eval.scratch);
        let result = self.forward_eval_rows(&mut scratch, x, rows, out);
        self.eval.scratch = scratch;
        result
    }

    /// [`Mlp::forward_eval`] through shared weights and the caller's buffers, so blocks of
    /// rows can run through one network on several threads. Rows are independent in eval
    /// mode (batch norm is folded; each output is one fixed-order FMA chain), so a block
    /// gives the bits it would give inside a larger batch. The weights must be current:
    /// call [`Mlp::prepare_eval`] after training (an error otherwise, never stale weights).
    pub fn forward_eval_rows(
        &self,
        scratch: &mut EvalScratch<T>,
        x: &[T],
        rows: usize,
        out: &mut [T],
    ) -> Result<(), ModelError> {
        if !self.eval.valid {
            return Err(ModelError::InvalidConfig {
                field: "eval weights".into(),
                reason:
                    "the parameters changed since the weights were packed; call prepare_eval first"
                        .into(),
            });
        }
        self.check_rows("inference batch", x, rows)?;
        let (len, width) = (out.len(), self.outputs());
        ModelError::check_rows("inference output length", len, rows, "output width", width)?;
        let layers = self.dense.len();
        let max_width = self.sizes[1..layers].iter().copied().max().unwrap_or(0);
        let e = &self.eval;
        let buf = scratch;
        ensure_len(&mut buf.buf_a, rows * max_width);
        ensure_len(&mut buf.buf_b, rows * max_width);
        for l in 0..layers {
            let (fan_in, fan_out) = (self.sizes[l], self.sizes[l + 1]);
            let prev: &[T] = if l == 0 {
                x
            } else {
                &buf.buf_a[..rows * fan_in]
            };
            let last = l + 1 == layers;
            let dst: &mut [T] = if last {
                &mut *out
            } else {
                &mut buf.buf_b[..rows * fan_out]
            };
            if is_small(rows, fan_in, fan_out) {
                // Products with a side ≤ 5 (a short episode's transitions) keep the plain
                // loop they always had, so recorded sessions replay bit for bit.
                for row in dst.chunks_exact_mut(fan_out) {
                    row.copy_from_slice(&e.biases[l]);
                }
                gemm_nt(dst, prev, &e.weights[l], rows, fan_in, fan_out, T::one());
                if !last {
                    for v in dst.iter_mut() {
                        *v = if *v > T::zero() { *v } else { T::zero() };
                    }
                }
            } else {
                // ReLU fused into the product's store.
                e.layers[l].forward(prev, rows, dst, !last);
            }
            if !last {
                std::mem::swap(&mut buf.buf_a, &mut buf.buf_b);
            }
        }
        Ok(())
    }

    /// Copies everything training changes into `into` (reusing its allocations).
    pub fn save_state(&self, into: &mut MlpState<T>) {
        into.params.clear();
        into.params.extend_from_slice(&self.params);
        into.running_mean.clone_from(&self.running_mean);
        into.running_var.clone_from(&self.running_var);
        match &mut into.adam {
            Some(a) => a.clone_from(&self.adam),
            None => into.adam = Some(self.adam.clone()),
        }
    }

    /// Restores a state saved from this network by [`Mlp::save_state`].
    pub fn load_state(&mut self, from: &MlpState<T>) {
        if from.params.len() == self.params.len() {
            self.params.copy_from_slice(&from.params);
            self.running_mean.clone_from(&from.running_mean);
            self.running_var.clone_from(&from.running_var);
            if let Some(a) = &from.adam {
                self.adam.clone_from(a);
            }
            self.eval.valid = false;
        }
    }

    /// The network as plain data (f32, row-major `[outputs, inputs]` weights).
    pub fn to_params(&self) -> MlpParams {
        let f = |s: &[T]| s.iter().map(|v| v.to_f64() as f32).collect::<Vec<f32>>();
        let layers = self
            .dense
            .iter()
            .enumerate()
            .map(|(l, slot)| {
                let (inputs, outputs) = (self.sizes[l], self.sizes[l + 1]);
                DenseParams {
                    inputs,
                    outputs,
                    weight: f(&self.params[slot.w..slot.b]),
                    bias: f(&self.params[slot.b..slot.b + outputs]),
                }
            })
            .collect();
        let norms = self
            .norms
            .iter()
            .enumerate()
            .map(|(l, ns)| {
                let h = self.sizes[l + 1];
                BatchNormParams {
                    gamma: f(&self.params[ns.gamma..ns.beta]),
                    beta: f(&self.params[ns.beta..ns.beta + h]),
                    running_mean: f(&self.running_mean[l]),
                    running_var: f(&self.running_var[l]),
                    eps: self.bn_eps.to_f64() as f32,
                }
            })
            .collect();
        MlpParams { layers, norms }
    }

    /// Builds a network from plain data, checking every shape and value (errors name the
    /// layer and field). The optimiser starts fresh.
    pub fn from_params(p: &MlpParams, adam: AdamConfig) -> Result<Self, ModelError> {
        adam.validate()?;
        if p.layers.is_empty() || p.layers.len() != p.norms.len() + 1 {
            return Err(ModelError::dim(
                "dense layer count",
                p.layers.len(),
                format!("{} batch-norm layers + 1", p.norms.len()),
                p.norms.len() + 1,
            ));
        }
        let mut sizes = vec![p.layers[0].inputs];
        for (l, layer) in p.layers.iter().enumerate() {
            let prev = sizes[l];
            ModelError::check_dim(
                format!("layer {l} inputs"),
                layer.inputs,
                "previous layer width",
                prev,
            )?;
            layer.check(&format!("layer {l}"))?;
            sizes.push(layer.outputs);
        }
        if let Some(i) = sizes.iter().position(|&s| s == 0) {
            return Err(ModelError::InvalidConfig {
                field: format!("layer sizes[{i}]"),
                reason: "every layer needs at least one unit".into(),
            });
        }
        let mut eps = None;
        for (l, bn) in p.norms.iter().enumerate() {
            bn.check(&format!("batch norm {l}"), sizes[l + 1])?;
            match eps {
                None => eps = Some(bn.eps),
                Some(e) if e != bn.eps => {
                    return Err(ModelError::InvalidConfig {
                        field: format!("batch norm {l} eps"),
                        reason: format!("all layers must share one eps, got {e} and {}", bn.eps),
                    });
                }
                Some(_) => {}
            }
        }
        let (dense, norms, count) = layout(&sizes);
        let mut params = vec![T::zero(); count];
        let t = |s: &[f32], dst: &mut [T]| {
            for (d, &v) in dst.iter_mut().zip(s) {
                *d = T::lit(v.into());
            }
        };
        for (l, slot) in dense.iter().enumerate() {
            t(&p.layers[l].weight, &mut params[slot.w..slot.b]);
            t(
                &p.layers[l].bias,
                &mut params[slot.b..slot.b + sizes[l + 1]],
            );
        }
        for (l, ns) in norms.iter().enumerate() {
            t(&p.norms[l].gamma, &mut params[ns.gamma..ns.beta]);
            t(
                &p.norms[l].beta,
                &mut params[ns.beta..ns.beta + sizes[l + 1]],
            );
        }
        let conv = |v: &[f32]| v.iter().map(|&x| T::lit(x.into())).collect::<Vec<T>>();
        Ok(Mlp {
            dense,
            norms,
            grads: vec![T::zero(); count],
            params,
            running_mean: p.norms.iter().map(|n| conv(&n.running_mean)).collect(),
            running_var: p.norms.iter().map(|n| conv(&n.running_var)).collect(),
            bn_eps: T::lit(eps.unwrap_or(BN_EPS).into()),
            adam: Adam::new(adam, count),
            train: TrainCache::default(),
            eval: EvalCache::default(),
            sizes,
        })
    }
}

impl Mlp<f32> {
    /// The optimiser's moments as plain data.
    pub fn adam_state(&self) -> crate::adam::AdamState {
        self.adam.state()
    }
    /// Restores the optimiser's moments.
    pub fn set_adam_state(&mut self, s: &crate::adam::AdamState) -> Result<(), ModelError> {
        self.adam.set_state(s)
    }
    /// Changes the learning rate (e.g. 1e-2 on the real robot), keeping the moments.
    pub fn set_lr(&mut self, lr: f32) -> Result<(), ModelError> {
        let config = AdamConfig {
            lr,
            ..self.adam.config
        };
        config.validate()?;
        self.adam.config = config;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index loops mirror the formulas being checked
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn net(sizes: &[usize], seed: u64) -> Mlp<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut m = Mlp::<f64>::new(sizes, AdamConfig::default(), &mut rng).unwrap();
        // Non-trivial γ, β so their gradients are exercised away from the identity.
        let ns = m.norms.clone();
        for (l, s) in ns.iter().enumerate() {
            let h = m.sizes[l + 1];
            for j in 0..h {
                m.params[s.gamma + j] = 0.5 + rng.random_range(0.0..1.0);
                m.params[s.beta + j] = rng.random_range(-0.5..0.5);
            }
        }
        m
    }

    fn batch(rows: usize, width: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..rows * width)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect()
    }

    /// Loss `Σ c ⊙ mlp(x)` with fixed random `c`, so `∂L/∂out = c`.
    fn loss(m: &mut Mlp<f64>, x: &[f64], rows: usize, c: &[f64]) -> f64 {
        let out = m.forward_train(x, rows).unwrap();
        out.iter().zip(c).map(|(o, c)| o * c).sum()
    }

    #[test]
    fn row_blocks_through_shared_weights_match_the_whole_batch_and_never_see_stale_weights() {
        let sizes = [5, 40, 40, 4];
        let rows = 61;
        let mut m = net(&sizes, 4);
        let x = batch(rows, 5, 5);
        // Running statistics away from the initial ones, so the fold matters.
        m.forward_train(&x, rows).unwrap();
        let mut whole = vec![0.0; rows * 4];
        m.forward_eval(&x, rows, &mut whole).unwrap();
        let mut blocks = vec![0.0; rows * 4];
        let mut scratch = EvalScratch::default();
        for (xb, ob) in x.chunks(24 * 5).zip(blocks.chunks_mut(24 * 4)) {
            m.forward_eval_rows(&mut scratch, xb, xb.len() / 5, ob)
                .unwrap();
        }
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&blocks), bits(&whole));
        // A parameter change unpacks the weights: the shared path refuses until prepared.
        let c = batch(rows, 4, 6);
        m.forward_train(&x, rows).unwrap();
        m.backward(&c).unwrap();
        assert!(m.adam_step());
        let err = m
            .forward_eval_rows(&mut scratch, &x, rows, &mut blocks)
            .unwrap_err();
        assert!(err.to_string().contains("prepare_eval"), "{err}");
        m.prepare_eval();
        m.forward_eval_rows(&mut scratch, &x, rows, &mut blocks)
            .unwrap();
        m.forward_eval(&x, rows, &mut whole).unwrap();
        assert_eq!(bits(&blocks), bits(&whole));
    }

    #[test]
    fn gradients_match_finite_differences_through_batch_norm() {
        let sizes = [4, 6, 5, 3];
        let rows = 7;
        let mut m = net(&sizes, 1);
        let x = batch(rows, 4, 2);
        let c = batch(rows, 3, 3);
        loss(&mut m, &x, rows, &c);
        m.backward(&c).unwrap();
        let analytic = m.grads().to_vec();
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for i in 0..m.param_count() {
            let p0 = m.params[i];
            m.params[i] = p0 + h;
            let lp = loss(&mut m, &x, rows, &c);
            m.params[i] = p0 - h;
            let lm = loss(&mut m, &x, rows, &c);
            m.params[i] = p0;
            let numeric = (lp - lm) / (2.0 * h);
            let err = (numeric - analytic[i]).abs() / (1e-6 + numeric.abs().max(analytic[i].abs()));
            assert!(
                err < 1e-5 || (numeric - analytic[i]).abs() < 1e-8,
                "param {i}: numeric {numeric} analytic {}",
                analytic[i]
            );
            if numeric.abs().max(analytic[i].abs()) > 1e-6 {
                worst = worst.max(err);
            }
        }
        // The biases before batch norm have exactly zero gradient (batch norm removes them);
        // check that the analytic pass agrees rather than leaking rounding noise.
        let b0 = m.dense[0].b;
        assert!(analytic[b0..b0 + 6].iter().all(|g| g.abs() < 1e-10));
        assert!(worst < 1e-5);
    }

    /// Eval mode computed from the parameters as written, in f64: dense →
    /// (z − μ_run)/√(σ²_run + ε) · γ + β → ReLU, nothing folded or packed.
    fn explicit_eval<T: AdamStep + PackedForward>(m: &Mlp<T>, x: &[T], rows: usize) -> Vec<f64> {
        let layers = m.dense.len();
        let p = |i: usize| m.params[i].to_f64();
        let mut out = Vec::new();
        for r in 0..rows {
            let inputs = m.inputs();
            let mut a: Vec<f64> = x[r * inputs..(r + 1) * inputs]
                .iter()
                .map(|v| v.to_f64())
                .collect();
            for l in 0..layers {
                let (fi, fo) = (m.sizes[l], m.sizes[l + 1]);
                let slot = m.dense[l];
                let mut z: Vec<f64> = (0..fo)
                    .map(|j| {
                        p(slot.b + j) + (0..fi).map(|i| p(slot.w + j * fi + i) * a[i]).sum::<f64>()
                    })
                    .collect();
                if l + 1 < layers {
                    let ns = m.norms[l];
                    for j in 0..fo {
                        let y = (z[j] - m.running_mean[l][j].to_f64())
                            / (m.running_var[l][j].to_f64() + m.bn_eps.to_f64()).sqrt()
                            * p(ns.gamma + j)
                            + p(ns.beta + j);
                        z[j] = y.max(0.0);
                    }
                }
                a = z;
            }
            out.extend(a);
        }
        out
    }

    #[test]
    fn eval_mode_with_folded_norm_matches_explicit_running_stats() {
        let sizes = [3, 8, 8, 2];
        let mut m = net(&sizes, 4);
        for s in 0..20 {
            let x = batch(16, 3, 10 + s);
            m.forward_train(&x, 16).unwrap();
        }
        let x = batch(5, 3, 99);
        let mut folded = vec![0.0; 10];
        m.forward_eval(&x, 5, &mut folded).unwrap();
        for (a, b) in explicit_eval(&m, &x, 5).iter().zip(&folded) {
            assert!((a - b).abs() < 1e-10);
        }
    }

    /// The packed weights can never be older than the parameters: after every Adam step
    /// (and every training forward, which moves the running statistics) the next eval
    /// forward equals the explicit computation from the parameters of that moment.
    #[test]
    fn packed_eval_follows_every_training_step() {
        let sizes = [11, 40, 40, 8];
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let mut m = Mlp::<f32>::new(&sizes, AdamConfig::default(), &mut rng).unwrap();
        let f32s = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<f32>>();
        let x = f32s(batch(13, 11, 5));
        let mut before = vec![0.0f32; 13 * 8];
        m.forward_eval(&x, 13, &mut before).unwrap();
        for step in 0..5 {
            let xb = f32s(batch(32, 11, 100 + step));
            let out = m.forward_train(&xb, 32).unwrap().to_vec();
            // ∂L/∂out = out: pulls every output towards zero, so the weights move.
            m.backward(&out).unwrap();
            assert!(m.adam_step());
            let mut got = vec![0.0f32; 13 * 8];
            m.forward_eval(&x, 13, &mut got).unwrap();
            let want = explicit_eval(&m, &x, 13);
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (f64::from(*g) - w).abs() < 1e-4 * (1.0 + w.abs()),
                    "step {step}: {g} vs {w}"
                );
            }
            assert_ne!(
                got, before,
                "step {step} changed nothing the eval pass sees"
            );
            before = got;
        }
    }

    #[test]
    fn running_statistics_follow_pytorch_momentum() {
        let mut m = net(&[2, 3, 1], 5);
        let x = batch(4, 2, 6);
        m.forward_train(&x, 4).unwrap();
        // After one batch: running = 0.9·init + 0.1·batch (unbiased variance).
        let slot = m.dense[0];
        for j in 0..3 {
            let z: Vec<f64> = (0..4)
                .map(|r| {
                    m.params[slot.b + j]
                        + m.params[slot.w + j * 2] * x[r * 2]
                        + m.params[slot.w + j * 2 + 1] * x[r * 2 + 1]
                })
                .collect();
            let mean = z.iter().sum::<f64>() / 4.0;
            let var = z.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 3.0;
            assert!((m.running_mean[0][j] - 0.1 * mean).abs() < 1e-12);
            assert!((m.running_var[0][j] - (0.9 + 0.1 * var)).abs() < 1e-12);
        }
    }

    #[test]
    fn params_round_trip_and_bad_shapes_are_named() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut m = Mlp::<f32>::new(&[5, 4, 4, 2], AdamConfig::default(), &mut rng).unwrap();
        m.forward_train(&[0.5; 15], 3).unwrap();
        let p = m.to_params();
        let mut back = Mlp::<f32>::from_params(&p, AdamConfig::default()).unwrap();
        assert_eq!(back.to_params(), p);
        let x = [0.1, -0.3, 0.7, 1.0, 2.0];
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        m.forward_eval(&x, 1, &mut a).unwrap();
        back.forward_eval(&x, 1, &mut b).unwrap();
        assert_eq!(a, b);

        let mut bad = p.clone();
        bad.layers[1].weight.pop();
        let e = Mlp::<f32>::from_params(&bad, AdamConfig::default()).unwrap_err();
        assert!(e.to_string().contains("layer 1 weight length is 15"), "{e}");
        let mut bad = p;
        bad.norms[0].running_var[2] = f32::NAN;
        let e = Mlp::<f32>::from_params(&bad, AdamConfig::default()).unwrap_err();
        assert!(e.to_string().contains("batch norm 0 running_var"), "{e}");
    }

    #[test]
    fn training_fits_a_smooth_function() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let cfg = AdamConfig {
            lr: 1e-2,
            ..Default::default()
        };
        let mut m = Mlp::<f32>::new(&[2, 32, 32, 1], cfg, &mut rng).unwrap();
        let rows = 64;
        let target = |a: f32, b: f32| (2.0 * a).sin() + 0.5 * b * b;
        let mut first = None;
        let mut last = 0.0;
        for _ in 0..1500 {
            let x: Vec<f32> = (0..rows * 2).map(|_| rng.random_range(-1.5..1.5)).collect();
            let out = m.forward_train(&x, rows).unwrap().to_vec();
            let grad: Vec<f32> = (0..rows)
                .map(|r| 2.0 * (out[r] - target(x[2 * r], x[2 * r + 1])) / rows as f32)
                .collect();
            let l: f32 = (0..rows)
                .map(|r| (out[r] - target(x[2 * r], x[2 * r + 1])).powi(2))
                .sum::<f32>()
                / rows as f32;
            first.get_or_insert(l);
            last = l;
            m.backward(&grad).unwrap();
            m.adam_step();
        }
        let first = first.unwrap_or(0.0);
        assert!(last < first / 10.0, "{first} -> {last}");
        // And in eval mode on fresh points.
        let x: Vec<f32> = (0..200 * 2).map(|_| rng.random_range(-1.5..1.5)).collect();
        let mut out = vec![0.0; 200];
        m.forward_eval(&x, 200, &mut out).unwrap();
        let mse: f32 = (0..200)
            .map(|r| (out[r] - target(x[2 * r], x[2 * r + 1])).powi(2))
            .sum::<f32>()
            / 200.0;
        assert!(mse < 0.05, "eval mse {mse}");
    }

    #[test]
    fn one_row_training_batch_is_an_error_not_a_panic() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut m = Mlp::<f32>::new(&[2, 3, 1], AdamConfig::default(), &mut rng).unwrap();
        let e = m.forward_train(&[1.0, 2.0], 1).unwrap_err();
        assert!(e.to_string().contains("at least 2 rows"));
        let e = m.forward_train(&[1.0, 2.0, 3.0], 2).unwrap_err();
        assert!(e.to_string().contains("input length is 3"), "{e}");
    }
}
