//! The TRANS-AM target model (paper §III, Eq. (1)–(3); docs/reference.md "Method"): K
//! frozen source models and an auxiliary ensemble, combined per state dimension by a
//! learned (K+1)×D matrix θ_agg, trained jointly with the auxiliary model by
//! back-propagating the one-step prediction loss.
//!
//! # Decisions the paper leaves open
//!
//! - **Delta space.** The paper aggregates next states, `s' ≈ 1ᵀ(θ ⊙ [g_1; …; g_K; g_aux])`.
//!   We aggregate the sources' predicted *deltas*: with `Δ_k = g_k(s, a) − s`,
//!   `s' = s + Σ_k θ_k ⊙ Δ_k + θ_aux ⊙ Δ_aux`. With unnormalised weights, absolute-space
//!   aggregation ties the weights to the state's magnitude (a weight sum ≠ 1 scales the whole
//!   state, so "the state stays where it is" needs Σθ = 1 exactly), while in delta space
//!   θ = 0 is "do nothing", a weight only scales *motion*, and the auxiliary model predicts
//!   a residual motion — the same targets the sources' ensembles were trained on.
//! - **Initialisation.** Source rows start at 1/K (the plain mean of the sources: the best
//!   guess before any target data), the auxiliary row at 1 ([`TransAmConfig::aux_init`]):
//!   the aggregate starts as the source mean plus the residual model. Why not 0 (exactly
//!   the source mean): the gradient reaching the auxiliary *network* is
//!   `∂L/∂out ∝ θ_aux`, so with the row at 0 the network learns only as fast as the row
//!   leaves 0. On a fixed data set that costs little (the row moves by ≈ lr per Adam step),
//!   but in the MBRL loop, with 10 epochs after each short episode, the row stayed within
//!   ±0.07 over 20 episodes and far-side targets transferred negatively. `docs/method.md`
//!   has both measurements and the Table I/II results at each start.
//! - **One model for training and planning: member m pairs with member m.** Member `m`
//!   of the target model is `s + Σ_k θ_k ⊙ Δ_k^(m mod E_k) + θ_aux ⊙ Δ_aux^(m)`: source
//!   `k`'s member `m mod E_k` and auxiliary member `m`. Planning (trajectory sampling)
//!   propagates a row with member `m`, and training fits exactly that model: auxiliary
//!   member `m`'s minibatches are scored against the same source members, so the
//!   auxiliary member learns the residual of the sources it is paired with. (The
//!   alternative, pairing every auxiliary member with the source *mean*, would let the
//!   planner see the sources' spread only if it used a model the loss never saw; pairing
//!   with the mean at planning time too would discard that spread.) Without an auxiliary
//!   model (w/o aux) the loss is the mean over the members `m < max_k E_k` of member
//!   `m`'s loss. The frozen sources' per-member predictions on the training set are
//!   computed once per [`TransAm::train`] call.
//! - **Loss.** Mean squared error of the predicted delta divided by the target-delta std
//!   per dimension (the auxiliary ensemble's fitted target normaliser), so dimensions count
//!   equally whatever their units; for [`AggregationMode::Scratch`] this is exactly the
//!   plain ensemble's loss.
//!
//! # Modes (paper Table II)
//!
//! | mode | source rows | aux row | aux network |
//! |---|---|---|---|
//! | [`AggregationMode::Full`] | learned, init 1/K | learned, init [`TransAmConfig::aux_init`] | learned |
//! | [`AggregationMode::NoAux`] (w/o aux) | learned, init 1/K | fixed 0, never evaluated | not used |
//! | [`AggregationMode::MeanAgg`] (w/o adaptive agg.) | fixed 1/K | fixed 1 | learned |
//! | [`AggregationMode::Scratch`] (baseline) | none (K = 0) | fixed 1 | learned = plain ensemble |
//!
//! One file, though long: prediction, loss and joint training are the one model the
//! decisions above describe (a change of pairing or loss changes all three); what follows
//! them is their tests.

use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::adam::{Adam, AdamConfig, AdamState};
use crate::data::Transitions;
use crate::dynamics::Batch;
use crate::ensemble::{Ensemble, EnsembleConfig, TrainReport, shuffle};
use crate::linalg::ensure_len;
use crate::params::EnsembleParams;
use crate::{Dynamics, ModelError};

/// Which TRANS-AM variant a model is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum AggregationMode {
    /// TRANS-AM: learned weights for every source and the auxiliary model.
    #[default]
    Full,
    /// Ablation "w/o aux": learned source weights, no auxiliary model.
    NoAux,
    /// Ablation "w/o adaptive agg.": the fixed mean of the sources plus a learned auxiliary
    /// model.
    MeanAgg,
    /// Baseline: no sources; the auxiliary ensemble alone (plain PETS).
    Scratch,
}

/// Settings of a TRANS-AM model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TransAmConfig {
    pub mode: AggregationMode,
    /// Architecture and optimiser of the auxiliary ensemble (the sources' architecture).
    pub aux: EnsembleConfig,
    /// Adam learning rate of θ_agg; `None` uses `aux.lr`.
    pub agg_lr: Option<f32>,
    /// Initial auxiliary-row weight in [`AggregationMode::Full`] (default 1: start as the
    /// source mean plus the residual model, like [`AggregationMode::MeanAgg`]; 0 starts at
    /// the plain source mean but traps the row near 0 in the MBRL loop — docs/method.md).
    pub aux_init: f32,
}

impl Default for TransAmConfig {
    fn default() -> Self {
        TransAmConfig {
            mode: AggregationMode::Full,
            aux: EnsembleConfig::default(),
            agg_lr: None,
            aux_init: 1.0,
        }
    }
}

/// Everything needed to resume a TRANS-AM model (checkpoints): weights, auxiliary
/// parameters and every optimiser's moments. The sources are not part of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransAmState {
    pub mode: AggregationMode,
    /// θ_agg, `(K+1) × D` row-major.
    pub weights: Vec<f32>,
    pub agg_adam: AdamState,
    pub aux: EnsembleParams,
    pub aux_adam: Vec<AdamState>,
}

/// The TRANS-AM target dynamics model.
pub struct TransAm {
    mode: AggregationMode,
    state_dim: usize,
    action_dim: usize,
    sources: Vec<Box<dyn Dynamics + Send>>,
    /// θ_agg, `(K+1) × D` row-major; row K is the auxiliary model's.
    weights: Vec<f32>,
    agg_adam: Adam<f32>,
    aux: Ensemble,
    // Prediction scratch.
    /// Per source: the member index each row uses (`m mod E_k`).
    src_members: Vec<Vec<u32>>,
    /// Per source, source-major: its `n × D` prediction.
    src_out: Vec<f32>,
    aux_delta: Vec<f32>,
    // Training scratch: every source member's deltas (Σ_k E_k × N × D, source-major),
    // where each source's block starts, and true deltas (N × D).
    train_src: Vec<f32>,
    train_src_start: Vec<usize>,
    train_delta: Vec<f32>,
    agg_grad: Vec<f32>,
    perm: Vec<u32>,
}

impl std::fmt::Debug for TransAm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TransAm")
            .field("mode", &self.mode)
            .field("state_dim", &self.state_dim)
            .field("action_dim", &self.action_dim)
            .field("sources", &self.sources.len())
            .field("weights", &self.weights)
            .finish_non_exhaustive()
    }
}

impl TransAm {
    /// A target model over `sources` (black boxes, frozen) with a fresh auxiliary ensemble
    /// seeded by `seed`. Every source must have dimensions `state_dim`/`action_dim`;
    /// `Scratch` takes no source, every other mode at least one.
    pub fn new(
        sources: Vec<Box<dyn Dynamics + Send>>,
        state_dim: usize,
        action_dim: usize,
        config: &TransAmConfig,
        seed: u64,
    ) -> Result<Self, ModelError> {
        check_sources(config.mode, &sources, state_dim, action_dim)?;
        let k = sources.len();
        if !config.aux_init.is_finite() {
            return Err(ModelError::InvalidConfig {
                field: "aux_init".into(),
                reason: format!("must be finite, got {}", config.aux_init),
            });
        }
        let agg = AdamConfig {
            lr: config.agg_lr.unwrap_or(config.aux.lr),
            ..AdamConfig::default()
        };
        agg.validate().map_err(|e| match e {
            ModelError::InvalidConfig { reason, .. } => ModelError::InvalidConfig {
                field: "agg_lr".into(),
                reason,
            },
            other => other,
        })?;
        let aux = Ensemble::new(state_dim, action_dim, &config.aux, seed)?;
        let d = state_dim;
        let mut weights = vec![0.0; (k + 1) * d];
        let (src_w, aux_w) = match config.mode {
            AggregationMode::Full => (1.0 / k as f32, config.aux_init),
            AggregationMode::NoAux => (1.0 / k as f32, 0.0),
            AggregationMode::MeanAgg => (1.0 / k as f32, 1.0),
            AggregationMode::Scratch => (0.0, 1.0),
        };
        weights[..k * d].fill(src_w);
        weights[k * d..].fill(aux_w);
        Ok(Self::assemble(config.mode, sources, weights, aux, agg))
    }

    /// A target model rebuilt from stored parts (an aggregate file and its parents,
    /// `crate::lineage`): the sources in θ row order, θ_agg (`(K+1) × D` row-major) and the
    /// auxiliary ensemble, whose dimensions are the model's. It predicts what the model
    /// these parts were taken from predicted. The optimisers start fresh, θ_agg's at the
    /// auxiliary ensemble's learning rate.
    pub fn from_parts(
        sources: Vec<Box<dyn Dynamics + Send>>,
        mode: AggregationMode,
        weights: Vec<f32>,
        aux: Ensemble,
    ) -> Result<Self, ModelError> {
        let (d, a) = (aux.state_dim(), aux.action_dim());
        check_sources(mode, &sources, d, a)?;
        ModelError::check_dim(
            "θ_agg length",
            weights.len(),
            format!("(K+1) × D = {} × {d}", sources.len() + 1),
            (sources.len() + 1) * d,
        )?;
        ModelError::check_finite("θ_agg", &weights)?;
        let agg = AdamConfig {
            lr: aux.config().lr,
            ..AdamConfig::default()
        };
        Ok(Self::assemble(mode, sources, weights, aux, agg))
    }

    fn assemble(
        mode: AggregationMode,
        sources: Vec<Box<dyn Dynamics + Send>>,
        weights: Vec<f32>,
        aux: Ensemble,
        agg: AdamConfig,
    ) -> Self {
        TransAm {
            mode,
            state_dim: aux.state_dim(),
            action_dim: aux.action_dim(),
            sources,
            agg_adam: Adam::new(agg, weights.len()),
            agg_grad: vec![0.0; weights.len()],
            weights,
            aux,
            src_members: Vec::new(),
            src_out: Vec::new(),
            aux_delta: Vec::new(),
            train_src: Vec::new(),
            train_src_start: Vec::new(),
            train_delta: Vec::new(),
            perm: Vec::new(),
        }
    }

    /// The variant.
    pub fn mode(&self) -> AggregationMode {
        self.mode
    }
    /// Number of sources K.
    pub fn source_count(&self) -> usize {
        self.sources.len()
    }
    /// θ_agg, `(K+1) × D` row-major: row k for source k in the order given, last row for
    /// the auxiliary model.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }
    /// θ_agg as `(rows, cols, values)` with `rows = K + 1`, `cols = D`.
    pub fn weight_matrix(&self) -> (usize, usize, &[f32]) {
        (self.sources.len() + 1, self.state_dim, &self.weights)
    }
    /// The auxiliary ensemble (in `Scratch` mode: the whole model).
    pub fn aux(&self) -> &Ensemble {
        &self.aux
    }

    fn uses_aux(&self) -> bool {
        self.mode != AggregationMode::NoAux
    }

    /// Whether row `r` of θ_agg is trained in this mode.
    fn row_trained(&self, r: usize) -> bool {
        let k = self.sources.len();
        match self.mode {
            AggregationMode::Full => true,
            AggregationMode::NoAux => r < k,
            AggregationMode::MeanAgg | AggregationMode::Scratch => false,
        }
    }

    /// Trains θ_agg and the auxiliary model jointly for `epochs` epochs on `data` (the
    /// sources are frozen; their predictions on `data` are computed once here). Refits the
    /// auxiliary normalisers on `data` first. On divergence, weights and auxiliary model
    /// are rolled back to the failing epoch's start and an error is returned.
    pub fn train<R: Rng + ?Sized>(
        &mut self,
        data: &Transitions,
        epochs: usize,
        rng: &mut R,
    ) -> Result<TrainReport, ModelError> {
        self.aux.check_data(data)?;
        if self.mode == AggregationMode::Scratch {
            // Exactly the plain ensemble (the aux row is fixed at 1, no source).
            return self.aux.train(data, epochs, rng);
        }
        let (d, k, n) = (self.state_dim, self.sources.len(), data.len());
        // Frozen sources: every member's predicted deltas on the training set, once.
        let sizes: Vec<usize> = self.sources.iter().map(|s| s.ensemble_size()).collect();
        self.train_src_start.clear();
        let mut total = 0usize;
        for &e in &sizes {
            self.train_src_start.push(total);
            total += e * n * d;
        }
        ensure_len(&mut self.train_src, total);
        let mut members = Vec::with_capacity(n);
        for (i, src) in self.sources.iter_mut().enumerate() {
            for j in 0..sizes[i] {
                let start = self.train_src_start[i] + j * n * d;
                let out = &mut self.train_src[start..start + n * d];
                members.clear();
                if sizes[i] > 1 {
                    members.resize(n, j as u32);
                }
                src.predict(Batch::new(&data.states, &data.actions, &members), out)?;
                ModelError::check_finite(&format!("source {i} member {j} predictions"), out)?;
                for (o, &s) in out.iter_mut().zip(&data.states) {
                    *o -= s;
                }
            }
        }
        self.train_delta.clear();
        self.train_delta.extend(
            data.next_states
                .iter()
                .zip(&data.states)
                .map(|(&n, &s)| n - s),
        );
        self.aux.fit_normalizers(data)?;
        let mean = self.aux.target_norm().mean.clone();
        let std = self.aux.target_norm().std.clone();
        let trained: Vec<bool> = (0..=k).map(|r| self.row_trained(r)).collect();
        let mut report = TrainReport::default();
        if self.mode == AggregationMode::NoAux {
            self.perm.clear();
            self.perm.extend(0..n as u32);
            let batch = self.aux.config().batch_size;
            // Every member of the aggregate (m < max E_k) scores every minibatch.
            let members = sizes.iter().copied().max().unwrap_or(1);
            let offsets = member_table(&self.train_src_start, &sizes, n, d, members);
            for epoch in 0..epochs {
                let start_w = self.weights.clone();
                let start_adam = self.agg_adam.clone();
                shuffle(&mut self.perm, rng);
                let (mut total, mut batches) = (0.0f64, 0usize);
                for chunk in self.perm.chunks(batch) {
                    let l = agg_step(
                        AggInputs {
                            d,
                            k,
                            rows: chunk,
                            src: &self.train_src,
                            src_offsets: &offsets,
                            delta: &self.train_delta,
                            std: &std,
                            aux: None,
                        },
                        &mut self.weights,
                        &mut self.agg_grad,
                        &mut self.agg_adam,
                        &trained,
                        None,
                    );
                    match l {
                        Ok(l) => total += f64::from(l),
                        Err(e) => {
                            self.weights = start_w;
                            self.agg_adam = start_adam;
                            return Err(with_epoch(e, epoch));
                        }
                    }
                    batches += 1;
                }
                let loss = if batches == 0 {
                    0.0
                } else {
                    (total / batches as f64) as f32
                };
                report.epoch_losses.push(loss);
                report.final_loss = loss;
            }
            return Ok(report);
        }
        // Full and MeanAgg: the auxiliary ensemble drives the minibatches (each member on
        // its bootstrap resample); the loss hook aggregates and steps θ_agg.
        self.aux.prepare(data)?;
        let mut resamples = self.aux.draw_resamples(n, rng);
        // Member m's source blocks: `table[m·K..(m+1)·K]`, built once, not per minibatch.
        let table = member_table(
            &self.train_src_start,
            &sizes,
            n,
            d,
            self.aux.ensemble_size(),
        );
        for epoch in 0..epochs {
            let start_w = self.weights.clone();
            let start_adam = self.agg_adam.clone();
            let TransAm {
                aux,
                weights,
                agg_grad,
                agg_adam,
                train_src,
                train_delta,
                ..
            } = self;
            let mut hook = |_set: &crate::ensemble::TrainSet,
                            member: usize,
                            rows: &[u32],
                            out: &[f32],
                            grad: &mut [f32]|
             -> Result<f32, ModelError> {
                let offsets = &table[member * k..(member + 1) * k];
                agg_step(
                    AggInputs {
                        d,
                        k,
                        rows,
                        src: train_src,
                        src_offsets: offsets,
                        delta: train_delta,
                        std: &std,
                        aux: Some((&mean, out)),
                    },
                    weights,
                    agg_grad,
                    agg_adam,
                    &trained,
                    Some(grad),
                )
            };
            match aux.epoch_with(&mut resamples, rng, &mut hook) {
                Ok(loss) => {
                    report.epoch_losses.push(loss);
                    report.final_loss = loss;
                }
                Err(e) => {
                    self.weights = start_w;
                    self.agg_adam = start_adam;
                    return Err(with_epoch(e, epoch));
                }
            }
        }
        Ok(report)
    }

    /// The model's learned state (for checkpoints).
    pub fn snapshot(&self) -> TransAmState {
        TransAmState {
            mode: self.mode,
            weights: self.weights.clone(),
            agg_adam: self.agg_adam.state(),
            aux: self.aux.to_params(),
            aux_adam: self.aux.adam_states(),
        }
    }

    /// Restores a state taken by [`TransAm::snapshot`] from a model with the same mode,
    /// sources count, dimensions and auxiliary architecture.
    pub fn restore(&mut self, state: &TransAmState) -> Result<(), ModelError> {
        if state.mode != self.mode {
            return Err(ModelError::InvalidConfig {
                field: "mode".into(),
                reason: format!(
                    "checkpoint is {:?} but the model is {:?}",
                    state.mode, self.mode
                ),
            });
        }
        if state.weights.len() != self.weights.len() {
            return Err(ModelError::dim(
                "checkpoint weights length",
                state.weights.len(),
                format!(
                    "(K+1) × D = {} × {}",
                    self.sources.len() + 1,
                    self.state_dim
                ),
                self.weights.len(),
            ));
        }
        ModelError::check_finite("checkpoint weights", &state.weights)?;
        let mut aux = self.aux.clone();
        aux.load_params(state.aux.clone())?;
        aux.set_adam_states(&state.aux_adam)?;
        let mut agg_adam = self.agg_adam.clone();
        agg_adam.set_state(&state.agg_adam)?;
        self.aux = aux;
        self.agg_adam = agg_adam;
        self.weights.copy_from_slice(&state.weights);
        Ok(())
    }
}

/// The number of sources fits `mode` (`Scratch` takes none, every other mode at least one)
/// and every source has the target's dimensions and at least one member.
fn check_sources(
    mode: AggregationMode,
    sources: &[Box<dyn Dynamics + Send>],
    state_dim: usize,
    action_dim: usize,
) -> Result<(), ModelError> {
    let k = sources.len();
    match mode {
        AggregationMode::Scratch if k > 0 => {
            return Err(ModelError::InvalidConfig {
                field: "sources".into(),
                reason: format!("scratch mode takes no source models, got {k}"),
            });
        }
        AggregationMode::Full | AggregationMode::NoAux | AggregationMode::MeanAgg if k == 0 => {
            return Err(ModelError::InvalidConfig {
                field: "sources".into(),
                reason: format!("{mode:?} mode needs at least one source model"),
            });
        }
        _ => {}
    }
    for (i, s) in sources.iter().enumerate() {
        ModelError::check_dim(
            format!("source {i} state dim"),
            s.state_dim(),
            "the target's state dim",
            state_dim,
        )?;
        ModelError::check_dim(
            format!("source {i} action dim"),
            s.action_dim(),
            "the target's action dim",
            action_dim,
        )?;
        if s.ensemble_size() == 0 {
            return Err(ModelError::InvalidConfig {
                field: format!("source {i} ensemble size"),
                reason: "must be at least 1".into(),
            });
        }
    }
    Ok(())
}

fn with_epoch(e: ModelError, epoch: usize) -> ModelError {
    match e {
        ModelError::NonFinite { what, index } => ModelError::NonFinite {
            what: format!("{what} (epoch {epoch})"),
            index,
        },
        other => other,
    }
}

/// Where member `m`'s source deltas start in the training scratch: source `k`'s member
/// `m mod E_k` (the pairing [`Dynamics::predict`] uses).
fn member_offsets(starts: &[usize], sizes: &[usize], n: usize, d: usize, m: usize) -> Vec<usize> {
    starts
        .iter()
        .zip(sizes)
        .map(|(&start, &e)| start + (m % e.max(1)) * n * d)
        .collect()
}

/// `Σ_k θ_k,j Δ_k,j` of row `r` from the training scratch, for the source blocks at
/// `offsets` (one member's): the part of a training prediction the sources make.
#[inline]
fn source_part(
    weights: &[f32],
    src: &[f32],
    offsets: &[usize],
    d: usize,
    r: usize,
    j: usize,
) -> f32 {
    let mut pred = 0.0f32;
    for (s, &off) in offsets.iter().enumerate() {
        pred += weights[s * d + j] * src[off + r * d + j];
    }
    pred
}

/// [`member_offsets`] of members `0..members`, flat (`members × K`).
fn member_table(
    starts: &[usize],
    sizes: &[usize],
    n: usize,
    d: usize,
    members: usize,
) -> Vec<usize> {
    (0..members)
        .flat_map(|m| member_offsets(starts, sizes, n, d, m))
        .collect()
}

/// The read-only inputs of one aggregation minibatch.
struct AggInputs<'a> {
    d: usize,
    k: usize,
    rows: &'a [u32],
    /// Every source member's deltas (`N × D` blocks).
    src: &'a [f32],
    /// Start of the block of source `k` for each scored member: `M × K` (`M` members of the
    /// aggregate scored on these rows; with an auxiliary model `M = 1`).
    src_offsets: &'a [usize],
    /// True deltas, `N × D`.
    delta: &'a [f32],
    /// Per-dimension loss scale (target-delta std).
    std: &'a [f32],
    /// The auxiliary ensemble's target mean and its normalised outputs for these rows.
    aux: Option<(&'a [f32], &'a [f32])>,
}

/// Loss of one minibatch, `L = mean_{members, rows, j} ((Δ̂_j − Δ_j) / σ_j)²` with
/// `Δ̂ = Σ_k θ_k ⊙ Δ_k^(m) + θ_aux ⊙ (μ + σ ⊙ out)`; writes `∂L/∂out` into `aux_grad` and
/// steps Adam on the trained rows of θ_agg.
fn agg_step(
    inp: AggInputs<'_>,
    weights: &mut [f32],
    grad: &mut [f32],
    adam: &mut Adam<f32>,
    trained: &[bool],
    aux_grad: Option<&mut [f32]>,
) -> Result<f32, ModelError> {
    let AggInputs {
        d,
        k,
        rows,
        src,
        src_offsets,
        delta,
        std,
        aux,
    } = inp;
    let b = rows.len();
    let views = (src_offsets.len() / k.max(1)).max(1);
    let scale = 1.0 / (b * d * views) as f32;
    grad.fill(0.0);
    let mut sum = 0.0f32;
    let mut aux_grad = aux_grad;
    for offsets in src_offsets.chunks_exact(k) {
        for (q, &r) in rows.iter().enumerate() {
            let r = r as usize;
            for j in 0..d {
                let mut pred = source_part(weights, src, offsets, d, r, j);
                let aux_delta = aux.map(|(mean, out)| mean[j] + std[j] * out[q * d + j]);
                if let Some(a) = aux_delta {
                    pred += weights[k * d + j] * a;
                }
                let e = (pred - delta[r * d + j]) / std[j];
                sum += e * e;
                // ∂L/∂Δ̂_j = 2 e / (σ_j B D M).
                let g = 2.0 * e * scale / std[j];
                for (s, &off) in offsets.iter().enumerate().take(k) {
                    grad[s * d + j] += g * src[off + r * d + j];
                }
                if let Some(a) = aux_delta {
                    grad[k * d + j] += g * a;
                    if let Some(ag) = aux_grad.as_deref_mut() {
                        // ∂Δ̂_j/∂out_j = θ_aux,j σ_j.
                        ag[q * d + j] = g * weights[k * d + j] * std[j];
                    }
                }
            }
        }
    }
    let loss = sum * scale;
    if !loss.is_finite() {
        return Err(ModelError::NonFinite {
            what: "aggregation loss".into(),
            index: 0,
        });
    }
    if trained.iter().any(|&t| t) {
        for (r, &t) in trained.iter().enumerate() {
            if !t {
                grad[r * d..(r + 1) * d].fill(0.0);
            }
        }
        // Rows fixed in this mode never receive a gradient, so their Adam moments stay 0
        // and the update leaves them exactly unchanged.
        let finite = adam.step(weights, grad);
        if !finite {
            return Err(ModelError::NonFinite {
                what: "aggregation weights after a training step".into(),
                index: 0,
            });
        }
    }
    Ok(loss)
}

impl Dynamics for TransAm {
    fn state_dim(&self) -> usize {
        self.state_dim
    }
    fn action_dim(&self) -> usize {
        self.action_dim
    }
    /// The auxiliary ensemble's size (row member m uses member m mod E_k of source k);
    /// without auxiliary model, the largest source ensemble.
    fn ensemble_size(&self) -> usize {
        if self.uses_aux() {
            self.aux.ensemble_size()
        } else {
            self.sources
                .iter()
                .map(|s| s.ensemble_size())
                .max()
                .unwrap_or(1)
        }
    }
    /// The weighted sum is per row, so rows are independent when every source's are (the
    /// auxiliary ensemble's are).
    fn rows_independent(&self) -> bool {
        self.sources.iter().all(|s| s.rows_independent())
    }
    fn predict(&mut self, batch: Batch<'_>, next: &mut [f32]) -> Result<(), ModelError> {
        let (d, a) = (self.state_dim, self.action_dim);
        let n = batch.rows(d, a, next)?;
        batch.check_members(self.ensemble_size())?;
        batch.check_finite()?;
        let (states, members) = (batch.states, batch.members);
        let k = self.sources.len();
        let uses_aux = self.uses_aux();
        // The K sources and the aux ensemble predict in parallel, each into its own block;
        // the weighted sum then runs in source order, so the bits are those of a serial
        // run whatever ran where.
        let Self {
            sources,
            src_members,
            src_out,
            aux,
            aux_delta,
            weights,
            ..
        } = self;
        ensure_len(src_out, k * n * d);
        ensure_len(aux_delta, n * d);
        src_members.resize_with(k, Vec::new);
        let (src_result, aux_result) = rayon::join(
            || {
                sources
                    .par_iter_mut()
                    .zip(src_out[..k * n * d].par_chunks_mut((n * d).max(1)))
                    .zip(src_members.par_iter_mut())
                    .enumerate()
                    .try_for_each(|(i, ((src, out), own))| {
                        let ek = src.ensemble_size() as u32;
                        let own: &[u32] = if members.is_empty() || ek <= 1 {
                            &[]
                        } else {
                            own.clear();
                            own.extend(members.iter().map(|&m| m % ek));
                            own
                        };
                        src.predict(batch.with_members(own), out)?;
                        // The name is formatted only for the error (no allocation per call).
                        match crate::error::first_non_finite(out) {
                            Some(index) => Err(ModelError::NonFinite {
                                what: format!("source {i} prediction"),
                                index,
                            }),
                            None => Ok(()),
                        }
                    })
            },
            || {
                if uses_aux {
                    aux.predict_deltas(batch, &mut aux_delta[..n * d])
                } else {
                    Ok(())
                }
            },
        );
        src_result?;
        aux_result?;
        let parents = src_out[..k * n * d].chunks_exact((n * d).max(1));
        let aux = uses_aux.then(|| &aux_delta[..n * d]);
        weighted_sum(weights, d, parents, aux, states, next);
        Ok(())
    }
}

/// The aggregate's prediction from its parts, in one fixed order (so that
/// `lineage::ClosureModel` and [`TransAm`] give the same bits): the states, plus each parent's weighted
/// delta in θ row order, plus the weighted auxiliary delta (`aux`, when evaluated).
pub(crate) fn weighted_sum<'a>(
    weights: &[f32],
    d: usize,
    parents: impl Iterator<Item = &'a [f32]>,
    aux: Option<&[f32]>,
    states: &[f32],
    next: &mut [f32],
) {
    next.copy_from_slice(states);
    let mut k = 0;
    for (i, out) in parents.enumerate() {
        let w = &weights[i * d..(i + 1) * d];
        for ((nrow, orow), srow) in next
            .chunks_exact_mut(d)
            .zip(out.chunks_exact(d))
            .zip(states.chunks_exact(d))
        {
            for (((nv, &o), &s), &wj) in nrow.iter_mut().zip(orow).zip(srow).zip(w) {
                *nv += wj * (o - s);
            }
        }
        k = i + 1;
    }
    if let Some(aux) = aux {
        let w = &weights[k * d..(k + 1) * d];
        for (nrow, arow) in next.chunks_exact_mut(d).zip(aux.chunks_exact(d)) {
            for ((nv, &av), &wj) in nrow.iter_mut().zip(arow).zip(w) {
                *nv += wj * av;
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // tests fail loudly by design
mod tests {
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn ensemble(members: usize, seed: u64) -> Box<dyn Dynamics + Send> {
        let config = EnsembleConfig {
            members,
            hidden: vec![16],
            ..EnsembleConfig::default()
        };
        Box::new(Ensemble::new(2, 1, &config, seed).unwrap())
    }

    fn data(rows: usize) -> Transitions {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut t = Transitions::new(2, 1);
        for _ in 0..rows {
            let s = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            let a = [rng.random_range(-1.0..1.0)];
            let next = [s[0] + 0.1 * a[0], s[1] - 0.2 * s[0]];
            t.push(&s, &a, &next).unwrap();
        }
        t
    }

    /// The prediction a minibatch's loss is computed on (its source part, from the
    /// training scratch) equals what `predict` gives for the same rows and member, less
    /// the auxiliary term (whose network runs with batch statistics in training).
    fn check_training_matches_prediction(mode: AggregationMode) {
        let (d, n) = (2, 40);
        let config = TransAmConfig {
            mode,
            aux: EnsembleConfig {
                members: 3,
                hidden: vec![16],
                ..EnsembleConfig::default()
            },
            ..TransAmConfig::default()
        };
        // Sources of 2 and 3 members: member 2 wraps to member 0 of the first.
        let sources = vec![ensemble(2, 10), ensemble(3, 20)];
        let mut model = TransAm::new(sources, 2, 1, &config, 1).unwrap();
        let t = data(n);
        model
            .train(&t, 1, &mut ChaCha8Rng::seed_from_u64(4))
            .unwrap();
        let sizes = [2, 3];
        let rows: Vec<usize> = (0..n).step_by(3).collect();
        let states: Vec<f32> = rows
            .iter()
            .flat_map(|&r| t.states[r * d..(r + 1) * d].to_vec())
            .collect();
        let actions: Vec<f32> = rows.iter().map(|&r| t.actions[r]).collect();
        let k = model.source_count();
        for m in 0..model.ensemble_size() {
            let members = vec![m as u32; rows.len()];
            let mut next = vec![0.0; states.len()];
            model
                .predict(Batch::new(&states, &actions, &members), &mut next)
                .unwrap();
            let mut aux = vec![0.0; states.len()];
            if model.uses_aux() {
                model
                    .aux
                    .predict_deltas(Batch::new(&states, &actions, &members), &mut aux)
                    .unwrap();
            }
            let offsets = member_offsets(&model.train_src_start, &sizes, n, d, m);
            for (q, &r) in rows.iter().enumerate() {
                for j in 0..d {
                    let trained = source_part(&model.weights, &model.train_src, &offsets, d, r, j);
                    let predicted = next[q * d + j]
                        - states[q * d + j]
                        - model.weights[k * d + j] * aux[q * d + j];
                    assert!(
                        (trained - predicted).abs() < 1e-5,
                        "{mode:?} member {m} row {r} dim {j}: loss saw {trained}, predict gives {predicted}"
                    );
                }
            }
        }
    }

    #[test]
    fn training_and_planning_use_the_same_member_pairing() {
        check_training_matches_prediction(AggregationMode::Full);
        check_training_matches_prediction(AggregationMode::NoAux);
    }
}
