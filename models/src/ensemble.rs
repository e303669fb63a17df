//! A bootstrap ensemble of MLP dynamics models (PETS; paper §IV-B-1), the form of every
//! learned source model and of TRANS-AM's auxiliary model.
//!
//! Each member maps the z-scored input `[s, a]` to the z-scored state delta `s' − s`; the
//! prediction is `s' = s + μ_Δ + σ_Δ ⊙ mlp(z(s, a))`. Both normalisers are fitted on the
//! training data ([`Ensemble::fit_normalizers`]); [`Ensemble::train`] refits them on the
//! whole buffer before training, as mbrl-lib does.
//!
//! **Bootstrap.** [`Ensemble::train`] draws, once per call, a resample of the `N` rows with
//! replacement for every member; each epoch then visits each member's resample in a fresh
//! random order in minibatches of `batch_size` rows. [`Ensemble::train_epoch`] is one such
//! epoch with freshly drawn resamples.
//!
//! **Divergence.** Every Adam step reports whether the parameters stayed finite (checked in
//! the update loop itself). On a non-finite loss or parameter the whole ensemble is rolled
//! back to its state at the start of the epoch and an error is returned, so training never
//! leaves a non-finite model.
//!
//! **Trajectory sampling.** [`Dynamics::predict`] with a `members` slice propagates row `i`
//! through member `members[i]`: rows are grouped per member (a counting sort) so each member
//! runs once, batched, over its rows. For TS1 the caller draws a fresh uniform member per
//! row at every horizon step; for TS∞ it draws one per particle at the start of a plan and
//! reuses it for the whole horizon ([`assign_members`] does both). An empty slice gives the
//! mean prediction over members.
//!
//! One file, though long: bootstrap, training with its roll-back and member routing act on
//! the same members and normalisers and change together.

use rand::{Rng, RngExt};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::adam::{AdamConfig, AdamState};
use crate::data::Transitions;
use crate::dynamics::Batch;
use crate::linalg::ensure_len;
use crate::mlp::{EvalScratch, Mlp, MlpState};
use crate::params::{EnsembleParams, Normalizer};
use crate::{Dynamics, ModelError};

/// A standard deviation below this is treated as 1 (a constant feature or delta): the
/// z-score then only removes the mean instead of dividing by ~0.
pub const MIN_STD: f64 = 1e-6;

/// Architecture and training settings of an ensemble.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EnsembleConfig {
    /// Number of members E (mbrl-lib: 5–7).
    pub members: usize,
    /// Hidden layer widths (paper: three-layer MLP, i.e. two hidden layers; mbrl-lib: 200).
    pub hidden: Vec<usize>,
    /// Adam learning rate (paper: 1e-3 in simulation, 1e-2 on the real robot).
    pub lr: f32,
    /// Rows per minibatch (mbrl-lib's PETS example: 32).
    pub batch_size: usize,
    /// Train each member on its own bootstrap resample (PETS); `false` trains every member
    /// on all rows, each in its own random order.
    pub bootstrap: bool,
}

impl Default for EnsembleConfig {
    fn default() -> Self {
        EnsembleConfig {
            members: 5,
            hidden: vec![200, 200],
            lr: 1e-3,
            batch_size: 32,
            bootstrap: true,
        }
    }
}

impl EnsembleConfig {
    /// Checks every field; the error names the field.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field: &str, reason: String| {
            Err(ModelError::InvalidConfig {
                field: field.into(),
                reason,
            })
        };
        if self.members == 0 {
            return bad("members", "an ensemble needs at least one member".into());
        }
        if self.hidden.is_empty() {
            return bad(
                "hidden",
                "need at least one hidden layer (batch norm lives there)".into(),
            );
        }
        if let Some(i) = self.hidden.iter().position(|&h| h == 0) {
            return bad(
                &format!("hidden[{i}]"),
                "a layer needs at least one unit".into(),
            );
        }
        if self.batch_size < 2 {
            return bad(
                "batch_size",
                format!("batch norm needs at least 2 rows, got {}", self.batch_size),
            );
        }
        self.adam().validate()
    }

    fn adam(&self) -> AdamConfig {
        AdamConfig {
            lr: self.lr,
            ..AdamConfig::default()
        }
    }
}

/// Losses of one training call.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrainReport {
    /// Mean minibatch loss of every epoch, in order.
    pub epoch_losses: Vec<f32>,
    /// The last epoch's mean loss (0 when no epoch ran).
    pub final_loss: f32,
}

/// How a planner assigns ensemble members to rows (PETS trajectory sampling).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Propagation {
    /// A new uniformly random member for every row at every step.
    Ts1,
    /// One uniformly random member per row for the whole horizon.
    TsInf,
}

/// Fills `members` (one entry per row) for horizon step `step`: TS1 redraws every entry at
/// every step, TS∞ draws at step 0 and leaves the slice untouched afterwards.
pub fn assign_members<R: Rng + ?Sized>(
    kind: Propagation,
    step: usize,
    ensemble_size: usize,
    rng: &mut R,
    members: &mut [u32],
) {
    if ensemble_size <= 1 {
        members.fill(0);
        return;
    }
    if kind == Propagation::Ts1 || step == 0 {
        let e = ensemble_size as u32;
        for m in members.iter_mut() {
            *m = rng.random_range(0..e);
        }
    }
}

/// Normalised training data, shared by every member's minibatches.
#[derive(Debug, Clone, Default)]
pub(crate) struct TrainSet {
    pub(crate) rows: usize,
    /// `rows × (D + A)` z-scored inputs.
    pub(crate) x: Vec<f32>,
    /// `rows × D` z-scored deltas.
    pub(crate) z: Vec<f32>,
}

/// Reusable buffers of [`Dynamics::predict`].
#[derive(Debug, Clone, Default)]
struct PredictScratch {
    x: Vec<f32>,
    z: Vec<f32>,
    tmp: Vec<f32>,
    counts: Vec<usize>,
    cursor: Vec<usize>,
    order: Vec<u32>,
    xg: Vec<f32>,
    /// One output block per member, so the members can run on different cores.
    zg: Vec<Vec<f32>>,
    /// Activation buffers per member and block of its rows ([`split_rows`]).
    blocks: Vec<Vec<EvalScratch<f32>>>,
}

/// The fewest rows a block of one member's rows gets: eight of the kernel's 6-row tiles.
/// So the planner's default batch (300 samples, one particle: 60 rows per member) is not
/// split; split, it measured 9 % faster at K = 0 on two threads but 2 % slower at K = 4,
/// whose 25 whole-member tasks already keep two cores busy (`docs/performance.md`).
const MIN_BLOCK_ROWS: usize = 48;

/// How many rows each block of a member's `rows` rows gets when the pool has `threads`
/// threads: whole members alone leave cores idle at the end (five members on two cores
/// run as three rounds, 20 % of the time one core waits), so with PETS's particles each
/// member's rows are split in up to `threads` blocks, rounded up to whole 6-row tiles.
/// `rows` itself (one block) on one thread or for fewer than two blocks' rows.
fn split_rows(rows: usize, threads: usize) -> usize {
    let blocks = (rows / MIN_BLOCK_ROWS).clamp(1, threads.max(1));
    rows.div_ceil(blocks).next_multiple_of(6).min(rows).max(1)
}

/// Reusable buffers of training.
#[derive(Debug, Clone, Default)]
struct TrainScratch {
    set: TrainSet,
    xb: Vec<f32>,
    grad: Vec<f32>,
    snapshots: Vec<MlpState>,
}

/// An ensemble of batch-normalised MLPs predicting normalised state deltas.
#[derive(Debug, Clone)]
pub struct Ensemble {
    state_dim: usize,
    action_dim: usize,
    config: EnsembleConfig,
    members: Vec<Mlp>,
    input_norm: Normalizer,
    target_norm: Normalizer,
    fitted: bool,
    predict: PredictScratch,
    train: TrainScratch,
}

fn identity_norm(len: usize) -> Normalizer {
    Normalizer {
        mean: vec![0.0; len],
        std: vec![1.0; len],
    }
}

/// Column means and standard deviations (unbiased, floored at [`MIN_STD`]) of `rows × width`
/// row-major data, accumulated in f64.
pub(crate) fn fit_columns(
    values: impl Iterator<Item = f32> + Clone,
    width: usize,
    rows: usize,
) -> Normalizer {
    let mut mean = vec![0.0f64; width];
    for (i, v) in values.clone().enumerate() {
        mean[i % width] += f64::from(v);
    }
    mean.iter_mut().for_each(|m| *m /= rows as f64);
    let mut var = vec![0.0f64; width];
    for (i, v) in values.enumerate() {
        let d = f64::from(v) - mean[i % width];
        var[i % width] += d * d;
    }
    let denom = (rows.max(2) - 1) as f64;
    Normalizer {
        mean: mean.iter().map(|&m| m as f32).collect(),
        std: var
            .iter()
            .map(|&v| {
                let s = (v / denom).sqrt();
                if s < MIN_STD { 1.0 } else { s as f32 }
            })
            .collect(),
    }
}

impl Ensemble {
    /// A fresh ensemble for `state_dim`-dimensional states and `action_dim`-dimensional
    /// actions. Members are initialised from one ChaCha8 stream seeded with `seed`.
    pub fn new(
        state_dim: usize,
        action_dim: usize,
        config: &EnsembleConfig,
        seed: u64,
    ) -> Result<Self, ModelError> {
        use rand::SeedableRng;
        config.validate()?;
        if state_dim == 0 || action_dim == 0 {
            return Err(ModelError::InvalidConfig {
                field: "state_dim/action_dim".into(),
                reason: format!("both must be positive, got {state_dim} and {action_dim}"),
            });
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut sizes = vec![state_dim + action_dim];
        sizes.extend_from_slice(&config.hidden);
        sizes.push(state_dim);
        let members = (0..config.members)
            .map(|_| Mlp::new(&sizes, config.adam(), &mut rng))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Ensemble {
            state_dim,
            action_dim,
            config: config.clone(),
            members,
            input_norm: identity_norm(state_dim + action_dim),
            target_norm: identity_norm(state_dim),
            fitted: false,
            predict: PredictScratch::default(),
            train: TrainScratch::default(),
        })
    }

    /// The settings this ensemble was built (or loaded) with.
    pub fn config(&self) -> &EnsembleConfig {
        &self.config
    }
    /// The members.
    pub fn members(&self) -> &[Mlp] {
        &self.members
    }
    /// Input statistics (of `[s, a]`).
    pub fn input_norm(&self) -> &Normalizer {
        &self.input_norm
    }
    /// Target statistics (of `s' − s`).
    pub fn target_norm(&self) -> &Normalizer {
        &self.target_norm
    }

    /// Changes the learning rate of every member (e.g. 1e-2 on the real robot).
    pub fn set_lr(&mut self, lr: f32) -> Result<(), ModelError> {
        for m in &mut self.members {
            m.set_lr(lr)?;
        }
        self.config.lr = lr;
        Ok(())
    }

    pub(crate) fn check_data(&self, data: &Transitions) -> Result<(), ModelError> {
        ModelError::check_dim(
            "training data state dim",
            data.state_dim,
            "model state dim",
            self.state_dim,
        )?;
        ModelError::check_dim(
            "training data action dim",
            data.action_dim,
            "model action dim",
            self.action_dim,
        )?;
        data.validate()?;
        if data.len() < 2 {
            return Err(ModelError::InvalidConfig {
                field: "training data".into(),
                reason: format!(
                    "needs at least 2 transitions (batch norm), got {}",
                    data.len()
                ),
            });
        }
        Ok(())
    }

    /// Fits the input z-score on `[s, a]` and the target z-score on `s' − s` over all rows.
    pub fn fit_normalizers(&mut self, data: &Transitions) -> Result<(), ModelError> {
        self.check_data(data)?;
        let (d, a) = (self.state_dim, self.action_dim);
        let n = data.len();
        let inputs = (0..n).flat_map(|i| {
            data.states[i * d..(i + 1) * d]
                .iter()
                .chain(&data.actions[i * a..(i + 1) * a])
                .copied()
        });
        self.input_norm = fit_columns(inputs, d + a, n);
        let deltas = data
            .next_states
            .iter()
            .zip(&data.states)
            .map(|(&n, &s)| n - s);
        self.target_norm = fit_columns(deltas, d, n);
        self.fitted = true;
        Ok(())
    }

    /// Normalised inputs and targets of all rows, for training.
    pub(crate) fn prepare(&mut self, data: &Transitions) -> Result<(), ModelError> {
        self.check_data(data)?;
        let (d, a) = (self.state_dim, self.action_dim);
        let n = data.len();
        let set = &mut self.train.set;
        set.rows = n;
        let width = d + a;
        set.x.clear();
        set.x.resize(n * width, 0.0);
        set.z.clear();
        for i in 0..n {
            normalize_row(
                &self.input_norm,
                &data.states[i * d..(i + 1) * d],
                &data.actions[i * a..(i + 1) * a],
                &mut set.x[i * width..(i + 1) * width],
            );
            for j in 0..d {
                let delta = data.next_states[i * d + j] - data.states[i * d + j];
                set.z
                    .push((delta - self.target_norm.mean[j]) / self.target_norm.std[j]);
            }
        }
        Ok(())
    }

    pub(crate) fn draw_resamples<R: Rng + ?Sized>(
        &self,
        rows: usize,
        rng: &mut R,
    ) -> Vec<Vec<u32>> {
        (0..self.members.len())
            .map(|_| {
                if self.config.bootstrap {
                    (0..rows)
                        .map(|_| rng.random_range(0..rows as u32))
                        .collect()
                } else {
                    (0..rows as u32).collect()
                }
            })
            .collect()
    }

    /// One epoch with freshly drawn bootstrap resamples; fits the normalisers first if they
    /// were never fitted. Returns the mean minibatch loss (MSE in normalised delta units).
    pub fn train_epoch<R: Rng + ?Sized>(
        &mut self,
        data: &Transitions,
        rng: &mut R,
    ) -> Result<f32, ModelError> {
        if !self.fitted {
            self.fit_normalizers(data)?;
        }
        self.prepare(data)?;
        let mut resamples = self.draw_resamples(data.len(), rng);
        self.epoch_with(&mut resamples, rng, &mut mse_loss)
    }

    /// Refits the normalisers on `data`, draws one bootstrap resample per member and trains
    /// `epochs` epochs.
    pub fn train<R: Rng + ?Sized>(
        &mut self,
        data: &Transitions,
        epochs: usize,
        rng: &mut R,
    ) -> Result<TrainReport, ModelError> {
        self.fit_normalizers(data)?;
        self.prepare(data)?;
        let mut resamples = self.draw_resamples(data.len(), rng);
        let mut report = TrainReport::default();
        for _ in 0..epochs {
            let loss = self.epoch_with(&mut resamples, rng, &mut mse_loss)?;
            report.epoch_losses.push(loss);
            report.final_loss = loss;
        }
        Ok(report)
    }

    /// Runs one epoch over the prepared training set: for every member, shuffles its
    /// resample, and for every minibatch calls `loss(member, rows, outputs, grad)` — which
    /// returns the batch loss and writes `∂loss/∂outputs` — then back-propagates and steps
    /// Adam. Rolls every member back to the epoch's start on divergence.
    pub(crate) fn epoch_with<R, L>(
        &mut self,
        resamples: &mut [Vec<u32>],
        rng: &mut R,
        loss: &mut L,
    ) -> Result<f32, ModelError>
    where
        R: Rng + ?Sized,
        L: FnMut(&TrainSet, usize, &[u32], &[f32], &mut [f32]) -> Result<f32, ModelError>,
    {
        let (d, width) = (self.state_dim, self.state_dim + self.action_dim);
        let ts = &mut self.train;
        ts.snapshots
            .resize_with(self.members.len(), MlpState::default);
        for (m, s) in self.members.iter().zip(ts.snapshots.iter_mut()) {
            m.save_state(s);
        }
        let batch = self.config.batch_size;
        let (mut total, mut batches) = (0.0f64, 0usize);
        // Any failure, the loss hook's included, restores every member to the epoch's start.
        let mut run = || -> Result<(), ModelError> {
            for (e, (member, rows)) in self
                .members
                .iter_mut()
                .zip(resamples.iter_mut())
                .enumerate()
            {
                shuffle(rows, rng);
                for (step, chunk) in rows.chunks(batch).enumerate() {
                    // A trailing minibatch of one row cannot be batch-normalised: skip it.
                    if chunk.len() < 2 {
                        continue;
                    }
                    let b = chunk.len();
                    ensure_len(&mut ts.xb, b * width);
                    for (dst, &r) in ts.xb.chunks_exact_mut(width).zip(chunk) {
                        let r = r as usize;
                        dst.copy_from_slice(&ts.set.x[r * width..(r + 1) * width]);
                    }
                    let out = member.forward_train(&ts.xb[..b * width], b)?;
                    ensure_len(&mut ts.grad, b * d);
                    let l = loss(&ts.set, e, chunk, out, &mut ts.grad[..b * d])?;
                    if !l.is_finite() {
                        return Err(ModelError::NonFinite {
                            what: format!("training loss of member {e} at step {step}"),
                            index: step,
                        });
                    }
                    member.backward(&ts.grad[..b * d])?;
                    if !member.adam_step() || !member.stats_finite() {
                        return Err(ModelError::NonFinite {
                            what: format!("parameters of member {e} after training step {step}"),
                            index: step,
                        });
                    }
                    total += f64::from(l);
                    batches += 1;
                }
            }
            Ok(())
        };
        if let Err(err) = run() {
            for (m, s) in self.members.iter_mut().zip(&self.train.snapshots) {
                m.load_state(s);
            }
            return Err(err);
        }
        Ok(if batches == 0 {
            0.0
        } else {
            (total / batches as f64) as f32
        })
    }

    /// The ensemble as plain data (for the model file).
    pub fn to_params(&self) -> EnsembleParams {
        EnsembleParams {
            state_dim: self.state_dim,
            action_dim: self.action_dim,
            members: self.members.iter().map(Mlp::to_params).collect(),
            input_norm: self.input_norm.clone(),
            target_norm: self.target_norm.clone(),
        }
    }

    /// Builds an ensemble from plain data after [`EnsembleParams::validate`]; training
    /// settings other than the architecture take their defaults.
    pub fn from_params(p: EnsembleParams) -> Result<Self, ModelError> {
        p.validate()?;
        let config = EnsembleConfig {
            members: p.members.len(),
            hidden: p.hidden_sizes(),
            ..EnsembleConfig::default()
        };
        let members = p
            .members
            .iter()
            .map(|m| Mlp::from_params(m, config.adam()))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Ensemble {
            state_dim: p.state_dim,
            action_dim: p.action_dim,
            config,
            members,
            input_norm: p.input_norm,
            target_norm: p.target_norm,
            fitted: true,
            predict: PredictScratch::default(),
            train: TrainScratch::default(),
        })
    }

    /// Replaces the learned parameters with `p` (after [`EnsembleParams::validate`]), keeping
    /// this ensemble's training settings; `p` must have this ensemble's architecture. The
    /// optimisers start fresh (see [`Ensemble::set_adam_states`]).
    pub fn load_params(&mut self, p: EnsembleParams) -> Result<(), ModelError> {
        p.validate()?;
        if p.state_dim != self.state_dim || p.action_dim != self.action_dim {
            return Err(ModelError::dim(
                "loaded state dim + action dim",
                p.state_dim + p.action_dim,
                "this ensemble's state dim + action dim",
                self.state_dim + self.action_dim,
            ));
        }
        ModelError::check_dim(
            "loaded member count",
            p.members.len(),
            "this ensemble's members",
            self.members.len(),
        )?;
        if p.hidden_sizes() != self.config.hidden {
            return Err(ModelError::InvalidConfig {
                field: "hidden".into(),
                reason: format!(
                    "loaded hidden sizes {:?} differ from this ensemble's {:?}",
                    p.hidden_sizes(),
                    self.config.hidden
                ),
            });
        }
        let adam = self.config.adam();
        self.members = p
            .members
            .iter()
            .map(|m| Mlp::from_params(m, adam))
            .collect::<Result<Vec<_>, _>>()?;
        self.input_norm = p.input_norm;
        self.target_norm = p.target_norm;
        self.fitted = true;
        Ok(())
    }

    /// The optimiser state of every member (for checkpoints).
    pub fn adam_states(&self) -> Vec<AdamState> {
        self.members.iter().map(Mlp::adam_state).collect()
    }

    /// Restores optimiser states saved by [`Ensemble::adam_states`].
    pub fn set_adam_states(&mut self, states: &[AdamState]) -> Result<(), ModelError> {
        ModelError::check_dim(
            "optimiser state count",
            states.len(),
            "ensemble members",
            self.members.len(),
        )?;
        for (m, s) in self.members.iter_mut().zip(states) {
            m.set_adam_state(s)?;
        }
        Ok(())
    }

    /// Predicted state deltas `s' − s` (`n × D`, in state units) into `deltas`; `members`
    /// as in [`Dynamics::predict`]. Used by TRANS-AM, which aggregates in delta space.
    ///
    /// With `members`, rows are grouped by member (a counting sort) and z-scored straight
    /// into their member's block, each member runs once over its rows, and the deltas are
    /// read back straight from the members' blocks: no pass over an ungrouped copy.
    pub fn predict_deltas(
        &mut self,
        batch: Batch<'_>,
        deltas: &mut [f32],
    ) -> Result<(), ModelError> {
        let (d, a) = (self.state_dim, self.action_dim);
        let n = batch.rows(d, a, deltas)?;
        batch.check_members(self.members.len())?;
        batch.check_finite()?;
        let Batch {
            states,
            actions,
            members,
        } = batch;
        let width = d + a;
        let e_count = self.members.len();
        let p = &mut self.predict;
        let norm = &self.input_norm;
        let row = |i: usize| (&states[i * d..(i + 1) * d], &actions[i * a..(i + 1) * a]);
        if e_count == 1 || members.is_empty() {
            ensure_len(&mut p.x, n * width);
            for (i, out) in p.x[..n * width].chunks_exact_mut(width.max(1)).enumerate() {
                let (s, act) = row(i);
                normalize_row(norm, s, act, out);
            }
            ensure_len(&mut p.z, n * d);
            let (x, z) = (&p.x[..n * width], &mut p.z[..n * d]);
            if e_count == 1 {
                self.members[0].forward_eval(x, n, z)?;
            } else {
                ensure_len(&mut p.tmp, n * d);
                z.fill(0.0);
                for m in &mut self.members {
                    m.forward_eval(x, n, &mut p.tmp[..n * d])?;
                    for (acc, &v) in z.iter_mut().zip(&p.tmp[..n * d]) {
                        *acc += v;
                    }
                }
                let inv = 1.0 / e_count as f32;
                z.iter_mut().for_each(|v| *v *= inv);
            }
            for (drow, zrow) in deltas.chunks_exact_mut(d).zip(z.chunks_exact(d)) {
                denormalize_row(&self.target_norm, zrow, drow);
            }
            return Ok(());
        }
        // Group rows by member (counting sort), run each member once over its rows.
        p.counts.clear();
        p.counts.resize(e_count + 1, 0);
        for &m in members {
            p.counts[m as usize + 1] += 1;
        }
        for e in 0..e_count {
            p.counts[e + 1] += p.counts[e];
        }
        ensure_len(&mut p.order, n);
        ensure_len(&mut p.xg, n * width);
        p.zg.resize_with(e_count, Vec::new);
        // counts[e] is now the start of member e's block; place rows with a cursor each.
        p.cursor.clear();
        p.cursor.extend_from_slice(&p.counts[..e_count]);
        for (i, &m) in members.iter().enumerate() {
            let slot = p.cursor[m as usize];
            p.cursor[m as usize] += 1;
            p.order[slot] = i as u32;
            let (s, act) = row(i);
            normalize_row(norm, s, act, &mut p.xg[slot * width..(slot + 1) * width]);
        }
        // Members in parallel (rayon's pool: both cores for one cell, work-stealing beside
        // other sessions). Each writes only its own block, so the bits do not depend on
        // where or in which order the members ran.
        let (counts, xg) = (&p.counts, &p.xg);
        let threads = rayon::current_num_threads();
        p.blocks.resize_with(e_count, Vec::new);
        // (forward_eval fails only on shapes, which are right by construction here, so
        // which member's error would win a race does not matter.) Each member's rows run
        // in blocks on any core; rows are independent in eval mode, so the bits do not
        // depend on the split either.
        self.members
            .par_iter_mut()
            .zip(p.zg.par_iter_mut())
            .zip(p.blocks.par_iter_mut())
            .enumerate()
            .try_for_each(|(e, ((member, zg), blocks))| {
                let (start, end) = (counts[e], counts[e + 1]);
                let rows = end - start;
                if rows == 0 {
                    return Ok(());
                }
                ensure_len(zg, rows * d);
                let (x, out) = (&xg[start * width..end * width], &mut zg[..rows * d]);
                let block = split_rows(rows, threads);
                if block == rows {
                    return member.forward_eval(x, rows, out);
                }
                member.prepare_eval();
                blocks.resize_with(rows.div_ceil(block), EvalScratch::default);
                let member = &*member;
                out.par_chunks_mut(block * d)
                    .zip(x.par_chunks(block * width))
                    .zip(blocks.par_iter_mut())
                    .try_for_each(|((out, x), scratch)| {
                        member.forward_eval_rows(scratch, x, out.len() / d, out)
                    })
            })?;
        for e in 0..e_count {
            let start = p.counts[e];
            for (k, &i) in p.order[start..p.counts[e + 1]].iter().enumerate() {
                let i = i as usize;
                denormalize_row(
                    &self.target_norm,
                    &p.zg[e][k * d..(k + 1) * d],
                    &mut deltas[i * d..(i + 1) * d],
                );
            }
        }
        Ok(())
    }
}

/// Writes the z-scored `[state, action]` row into `out` (`D + A` long; the normaliser's
/// lengths are checked where it is built). Two plain loops over equal-length slices, so
/// the divisions vectorise.
#[inline]
fn normalize_row(norm: &Normalizer, state: &[f32], action: &[f32], out: &mut [f32]) {
    let d = state.len();
    let (out_s, out_a) = out.split_at_mut(d);
    let (mean_s, mean_a) = norm.mean.split_at(d);
    let (std_s, std_a) = norm.std.split_at(d);
    for (((o, &v), &m), &s) in out_s.iter_mut().zip(state).zip(mean_s).zip(std_s) {
        *o = (v - m) / s;
    }
    for (((o, &v), &m), &s) in out_a.iter_mut().zip(action).zip(mean_a).zip(std_a) {
        *o = (v - m) / s;
    }
}

/// `delta = mean + std ⊙ z` for one row.
#[inline]
fn denormalize_row(norm: &Normalizer, z: &[f32], delta: &mut [f32]) {
    for (((o, &v), &m), &s) in delta.iter_mut().zip(z).zip(&norm.mean).zip(&norm.std) {
        *o = m + s * v;
    }
}

/// Fisher–Yates shuffle driven by `rng`.
pub(crate) fn shuffle<R: Rng + ?Sized>(v: &mut [u32], rng: &mut R) {
    for i in (1..v.len()).rev() {
        let j = rng.random_range(0..=i as u32) as usize;
        v.swap(i, j);
    }
}

/// Mean squared error against the normalised targets; writes `∂/∂outputs`.
fn mse_loss(
    set: &TrainSet,
    _member: usize,
    rows: &[u32],
    out: &[f32],
    grad: &mut [f32],
) -> Result<f32, ModelError> {
    let d = out.len() / rows.len().max(1);
    let scale = 1.0 / out.len() as f32;
    let mut sum = 0.0f32;
    for (k, &r) in rows.iter().enumerate() {
        let r = r as usize;
        for j in 0..d {
            let e = out[k * d + j] - set.z[r * d + j];
            sum += e * e;
            grad[k * d + j] = 2.0 * e * scale;
        }
    }
    Ok(sum * scale)
}

impl Dynamics for Ensemble {
    fn state_dim(&self) -> usize {
        self.state_dim
    }
    fn action_dim(&self) -> usize {
        self.action_dim
    }
    fn ensemble_size(&self) -> usize {
        self.members.len()
    }
    /// Inference is per row: batch norm is folded into the layers, and every output is
    /// one fixed-order chain of FMAs (`packed`), whatever the row's place in the batch.
    fn rows_independent(&self) -> bool {
        true
    }
    fn predict(&mut self, batch: Batch<'_>, next: &mut [f32]) -> Result<(), ModelError> {
        self.predict_deltas(batch, next)?;
        for (n, &s) in next.iter_mut().zip(batch.states) {
            *n += s;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::split_rows;

    #[test]
    fn rows_split_in_whole_tiles_per_thread_and_not_below_the_minimum() {
        // PETS's 20 particles at 300 samples: 1,200 rows per member.
        assert_eq!(split_rows(1200, 2), 600);
        assert_eq!(split_rows(1200, 3), 402);
        // The planner's default 60 rows per member stay one block.
        assert_eq!(split_rows(60, 2), 60);
        // One thread, or too few rows for two blocks: one block.
        assert_eq!(split_rows(1200, 1), 1200);
        assert_eq!(split_rows(95, 2), 95);
        assert_eq!(split_rows(5, 8), 5);
        assert_eq!(split_rows(0, 2), 1);
        // Rounded up to 6-row tiles, never past the rows.
        assert_eq!(split_rows(96, 2), 48);
        assert_eq!(split_rows(100, 4), 54);
    }
}
