//! The MBRL loop (paper §III-C) for any environment driver: random first episode(s), a
//! replay buffer, the target model retrained (warm start) after every episode, CEM-MPC at
//! every step, and a checkpoint after every episode so a killed session resumes to the
//! same result.
//!
//! Determinism: every random choice of episode `e` (initial state, random actions, planner
//! samples, training minibatches) is drawn from RNGs seeded by `(session seed, e)`, so the
//! state carried from one episode to the next is only the replay buffer, the records and
//! the model's parameters — exactly what a checkpoint stores.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use transam_env::{Environment, Termination};
use transam_models::Dynamics;
use transam_models::data::Transitions;
use transam_models::dynamics::Batch;
use transam_models::ensemble::EnsembleConfig;
use transam_models::transam::{AggregationMode, TransAm, TransAmConfig, TransAmState};
use transam_planner::{CemConfig, CemPlanner, Objective};

/// The four methods of the paper's tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// TRANS-AM: adaptive aggregation of the sources plus the auxiliary model.
    Transam,
    /// Ablation "w/o aux": aggregation of the sources only.
    NoAux,
    /// Ablation "w/o adaptive agg.": fixed mean of the sources, auxiliary model learned.
    MeanAgg,
    /// Baseline: the same MBRL from scratch, no sources.
    Scratch,
}

impl Method {
    pub fn mode(self) -> AggregationMode {
        match self {
            Method::Transam => AggregationMode::Full,
            Method::NoAux => AggregationMode::NoAux,
            Method::MeanAgg => AggregationMode::MeanAgg,
            Method::Scratch => AggregationMode::Scratch,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Method::Transam => "transam",
            Method::NoAux => "no-aux",
            Method::MeanAgg => "mean-agg",
            Method::Scratch => "scratch",
        }
    }

    /// Whether the method uses source models.
    pub fn uses_sources(self) -> bool {
        self != Method::Scratch
    }
}

/// Everything that determines a session besides the environment and the sources.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionConfig {
    pub method: Method,
    /// Episodes per session (paper: 20).
    pub episodes: usize,
    /// Leading episodes with uniformly random actions (paper, real robot: 2).
    pub random_episodes: usize,
    /// Training epochs over the whole buffer after every episode.
    pub train_epochs: usize,
    /// Architecture and optimiser of the auxiliary model (the sources' architecture).
    pub aux: EnsembleConfig,
    pub planner: CemConfig,
    pub seed: u64,
    /// Adam learning rate of θ_agg; `None`: the auxiliary model's. (Left out of the
    /// serialised form when `None`, so older checkpoints keep their fingerprint.)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agg_lr: Option<f32>,
    /// Initial auxiliary row of θ_agg (see [`TransAmConfig::aux_init`]). Always part of
    /// the fingerprint: a checkpoint written before the default became 1 lacks the field,
    /// so it is not mistaken for a session started at 1.
    pub aux_init: f32,
    /// A soft barrier under the safety limits: the planner's reward of a predicted state
    /// loses this much for each of the levels [`BARRIER_LEVELS`] at whose tightened limits
    /// it would be a safety stop. 0 (the default, left out of the serialised form) plans
    /// with the driver's reward alone. On the simulator 0.02 halves the stops and delays
    /// the first success (docs/method.md, "Termination-aware planning").
    #[serde(default, skip_serializing_if = "is_zero")]
    pub safety_barrier: f32,
}

/// The library's defaults, which `transam run` and `transam experiment` use without
/// options: the paper's session (20 episodes, 1 random, 10 epochs after each), the
/// auxiliary model [`EnsembleConfig::default`], the planner [`CemConfig::default`],
/// θ_agg's defaults and no safety barrier.
impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig {
            method: Method::Transam,
            episodes: 20,
            random_episodes: 1,
            train_epochs: 10,
            aux: EnsembleConfig::default(),
            planner: CemConfig::default(),
            seed: 0,
            agg_lr: None,
            aux_init: TransAmConfig::default().aux_init,
            safety_barrier: 0.0,
        }
    }
}

/// Margins at which [`SessionConfig::safety_barrier`] judges a predicted state: a
/// deflection limit of 0.2 su is approached in steps at 0.14, 0.16 and 0.18 su.
pub const BARRIER_LEVELS: [f32; 3] = [0.3, 0.2, 0.1];

fn is_zero(x: &f32) -> bool {
    *x == 0.0
}

/// The outcome of one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// 1-based episode index.
    pub episode: usize,
    pub ret: f64,
    pub success: bool,
    pub steps: usize,
    pub termination: Termination,
    /// Mean one-step training loss after this episode's training.
    pub train_loss: f64,
    /// Prequential model error: the mean squared one-step error (state units², over rows
    /// and state dimensions) of the model this episode was planned with — trained on
    /// episodes 1..e−1 only — on this episode's own transitions, with the ensemble's mean
    /// prediction. Separates model quality from the planner. `None` in results written
    /// before it was recorded.
    #[serde(default)]
    pub model_error: Option<f64>,
    /// Prequential stop foresight: what the model this episode was planned with foresaw of
    /// the episode's safety stop, and how often it predicted stops that did not happen.
    /// `None` for the random episodes (no model planned them) and in results written
    /// before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub foresight: Option<StopForesight>,
    /// Prequential reward optimism: the mean, over this episode's transitions, of the
    /// driver's reward of the planning model's (mean) prediction less the reward of the
    /// true next state. Above 0, the model expected more progress than came. On a planned
    /// episode the planner chose the actions for their predicted reward, so an error in
    /// the model's favour is what an optimiser selects. `None` in results written before
    /// it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward_optimism: Option<f64>,
    /// The same prequential error and optimism on this episode's transitions in contact
    /// (the driver's `StepInfo::contact` after the step), and on those that enter contact.
    /// `None` in results written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact: Option<ContactError>,
    /// The same prequential error on this episode's transitions near a safety limit alone
    /// (the jams that end in a stop). `None` in results written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub near_limit: Option<NearLimitError>,
}

/// Margin at which the driver's termination predicate marks a true next state as near a
/// safety limit for [`NearLimitError`]: the simulator's spring limit of 0.2 su at 0.15 su.
/// The stops are jams held at 0.16–0.18 su (docs/results/planner-pilots/, "Where the
/// stops happen"), so this takes in the steps of a jam and few others.
pub const NEAR_LIMIT_MARGIN: f32 = 0.25;

/// [`EpisodeRecord::model_error`] restricted to the transitions whose true next state the
/// driver's predicate, at [`NEAR_LIMIT_MARGIN`], would stop (the stops themselves among
/// them). The episode-level error averages these few steps with the free motion around
/// them; this is the error where the planner decides whether pushing on frees the peg.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NearLimitError {
    /// Transitions near a limit.
    pub rows: u32,
    /// Of them, those whose predicted next state is near a limit too (by the same rule):
    /// how often the model sees the load coming at all, where the error says how far off
    /// it is.
    pub predicted_near: u32,
    /// Their mean squared one-step error (state units², over rows and state dimensions);
    /// `None` when `rows` is 0.
    pub model_error: Option<f64>,
    /// Their [`EpisodeRecord::reward_optimism`]; `None` when `rows` is 0.
    pub reward_optimism: Option<f64>,
}

/// [`EpisodeRecord::model_error`] and [`EpisodeRecord::reward_optimism`] on the
/// transitions that end in contact, and the optimism on those that begin it (in contact
/// after the step, not before): where the peg meets the hole, which approach the model
/// believes slides in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactError {
    /// Transitions ending in contact.
    pub rows: u32,
    /// Of them, those entering contact (the first step of a contact run).
    pub entries: u32,
    /// MSE on the contact rows (state units²); `None` when `rows` is 0.
    pub model_error: Option<f64>,
    /// Optimism on the contact rows; `None` when `rows` is 0.
    pub reward_optimism: Option<f64>,
    /// Optimism on the entering rows; `None` when `entries` is 0.
    pub entry_optimism: Option<f64>,
}

/// The driver's termination predicate — as the planner applies it — on each ensemble member's one-step prediction of an episode's transitions
/// from the true state and action. A "predicted stop" is an end the planner is charged
/// for (a charge below zero); success and the step limit are not stops. This is what the
/// planner could have known one step ahead: the oracle planner avoids every stop with one
/// exact step of foresight (docs/results/planner-pilots/).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StopForesight {
    /// Ensemble members asked.
    pub members: u32,
    /// For an episode that ended in a safety stop, the members that predicted a stop on
    /// its last transition; `None` when the episode did not end in one.
    pub stop_members: Option<u32>,
    /// Predicted stops on the episode's other transitions (false alarms), out of
    /// `other_predictions` = members × those transitions.
    pub false_stops: u32,
    pub other_predictions: u32,
    /// For a safety stop, the members whose rollout of the episode's own actions from 2
    /// and 3 steps before the stop (the planner's default horizon) predicts a stop on one
    /// of those steps; `None` when the episode was shorter. Absent in results written
    /// before it was recorded.
    #[serde(default)]
    pub stop_members_ahead: [Option<u32>; 2],
}

/// Wall-clock split of a session (not part of the deterministic results).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub plan_s: f64,
    pub train_s: f64,
    pub env_s: f64,
    /// The compute budget a driver on a clock fitted to the planner (ms).
    pub compute_budget_ms: Option<f64>,
}

/// The seed `run_session` resets the driver with at episode `episode` (0-based) of the
/// session seeded `session`: replaying an episode's recorded actions from it gives the
/// episode again (diagnostics that revisit a recorded state).
pub fn episode_env_seed(session: u64, episode: usize) -> u64 {
    derive_seed(session, episode, STREAM_ENV)
}

/// The result of a whole session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionResult {
    pub seed: u64,
    pub method: Method,
    pub episodes: Vec<EpisodeRecord>,
    pub first_success: Option<usize>,
    /// θ_agg after the last episode, `(K+1) × D` row-major (last row: auxiliary model).
    pub weights: Vec<f32>,
    pub weight_rows: usize,
    pub weight_cols: usize,
    #[serde(skip)]
    pub timing: Timing,
}

/// Derives the seed of stream `stream` of episode `episode` from a session seed.
pub fn derive_seed(session: u64, episode: usize, stream: u64) -> u64 {
    // SplitMix64 finaliser over the three inputs: distinct inputs give unrelated seeds.
    let mut z = session
        .wrapping_add((episode as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add(stream.wrapping_mul(0xD1B5_4A32_D192_ED03));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

const STREAM_ENV: u64 = 1;
const STREAM_ACTIONS: u64 = 2;
const STREAM_PLANNER: u64 = 3;
const STREAM_TRAIN: u64 = 4;
const STREAM_MODEL: u64 = 5;

/// What a finished session leaves: its result, the trained target model and the data.
pub struct SessionOutcome {
    pub result: SessionResult,
    pub model: TransAm,
    pub buffer: Transitions,
}

/// What the planner maximises on a driver: its reward, and its termination predicate for
/// the transitions after the episode's first `steps` steps.
pub(crate) struct EnvObjective<'a> {
    env: &'a dyn Environment,
    steps: usize,
    safety_barrier: f32,
    /// The barrier's predicate results (empty while the barrier is off).
    levels: Vec<Option<f32>>,
}

impl<'a> EnvObjective<'a> {
    pub(crate) fn new(env: &'a dyn Environment, steps: usize, safety_barrier: f32) -> Self {
        EnvObjective {
            env,
            steps,
            safety_barrier,
            levels: Vec::new(),
        }
    }
}

impl Objective for EnvObjective<'_> {
    fn reward(&mut self, states: &[f32], actions: &[f32], next_states: &[f32], out: &mut [f32]) {
        self.env.reward_batch(states, actions, next_states, out);
        if self.safety_barrier > 0.0 {
            self.levels.resize(out.len(), None);
            for margin in BARRIER_LEVELS {
                // Rows of a wrong width are refused by `ends` on these same rows.
                if self
                    .env
                    .termination_batch(states, actions, next_states, 1, margin, &mut self.levels)
                    .is_err()
                {
                    return;
                }
                for (r, end) in out.iter_mut().zip(&self.levels) {
                    if end.is_some_and(|c| c < 0.0) {
                        *r -= self.safety_barrier;
                    }
                }
            }
        }
    }

    fn ends(
        &mut self,
        states: &[f32],
        actions: &[f32],
        next_states: &[f32],
        step: usize,
        ends: &mut [Option<f32>],
    ) -> Result<(), String> {
        self.env
            .termination_batch(
                states,
                actions,
                next_states,
                self.steps + step + 1,
                0.0,
                ends,
            )
            .map_err(|e| e.to_string())
    }
}

/// Runs (or resumes) one session.
///
/// `checkpoint`, when given, is rewritten after every episode; with `resume` the session
/// continues from it (a missing file starts fresh, a corrupt one is an error).
/// `source_ids` name the sources (their file digests) in row order; they go into the
/// checkpoint's fingerprint, so a checkpoint is never resumed with other source models.
/// `on_episode` is called after every finished episode (progress, streaming reports).
pub fn run_session(
    env: &mut dyn Environment,
    sources: Vec<Box<dyn Dynamics + Send>>,
    source_ids: &[String],
    config: &SessionConfig,
    checkpoint: Option<&Path>,
    resume: bool,
    on_episode: &mut dyn FnMut(&EpisodeRecord),
) -> Result<SessionOutcome> {
    let spec = env.spec().clone();
    let (d, a) = (spec.state_dim, spec.action_dim);
    let k = sources.len();
    if config.method.uses_sources() && k == 0 {
        bail!(
            "method {} needs at least one source model",
            config.method.name()
        );
    }
    if !config.method.uses_sources() && k > 0 {
        bail!("method scratch takes no source models, got {k}");
    }
    if source_ids.len() != k {
        bail!(
            "{k} source models but {} source ids; every source needs its digest",
            source_ids.len()
        );
    }
    let model_config = TransAmConfig {
        mode: config.method.mode(),
        aux: config.aux.clone(),
        agg_lr: config.agg_lr,
        aux_init: config.aux_init,
    };
    let mut model = TransAm::new(
        sources,
        d,
        a,
        &model_config,
        derive_seed(config.seed, 0, STREAM_MODEL),
    )
    .context("building the target model")?;
    let mut planner = CemPlanner::new(config.planner.clone(), &spec.action_low, &spec.action_high)
        .context("building the planner")?;
    let mut buffer = Transitions::new(d, a);
    let mut records: Vec<EpisodeRecord> = Vec::new();
    let instance = env.describe();
    let driver = instance.driver.clone();
    let fingerprint = fingerprint(config, &instance, source_ids)?;

    if resume
        && let Some(path) = checkpoint
        && path.exists()
    {
        let cp = Checkpoint::load(path)?;
        if cp.fingerprint != fingerprint {
            return Err(crate::removed::refuse_mismatch(
                config,
                &instance,
                source_ids,
                &cp.fingerprint,
                path,
                || {
                    anyhow::anyhow!(
                        "checkpoint {} belongs to a different session (other config, instance \
                         or sources); remove it or run without --resume",
                        path.display()
                    )
                },
            ));
        }
        model
            .restore(&cp.model)
            .with_context(|| format!("restoring the model from checkpoint {}", path.display()))?;
        buffer = cp.buffer;
        records = cp.records;
    }

    let mut timing = Timing::default();
    // A driver on a real clock fits its compute budget to this planner and model before
    // the first episode, when any episode will plan (the planner is reset and reseeded at
    // every episode, so this changes no result).
    let calibration = env.compute_calibration_steps();
    if calibration > 0 && records.len().max(config.random_episodes) < config.episodes {
        let zero = vec![0.0f32; d];
        let worst = transam_env::worst_step_ms(calibration, || {
            let objective = EnvObjective::new(&*env, 0, config.safety_barrier);
            planner
                .act(&mut model, &zero, objective)
                .map(|_| ())
                .with_context(|| format!("timing the planner for the {driver} driver"))
        })?;
        timing.compute_budget_ms = env
            .fit_compute_budget(worst)
            .with_context(|| format!("fitting the {driver} driver's compute budget"))?;
    }
    let mut state_buf = vec![0.0f32; d];
    let mut action = vec![0.0f32; a];
    // The driver's contact flag after each step of the episode.
    let mut contact = Vec::with_capacity(spec.max_steps);
    for e in records.len()..config.episodes {
        let t_env = Instant::now();
        let mut state = env.reset(episode_env_seed(config.seed, e))?;
        timing.env_s += t_env.elapsed().as_secs_f64();
        let mut action_rng = ChaCha8Rng::seed_from_u64(derive_seed(config.seed, e, STREAM_ACTIONS));
        planner.reset();
        planner.reseed(derive_seed(config.seed, e, STREAM_PLANNER));
        let random = e < config.random_episodes;
        let (mut ret, mut success, mut steps) = (0.0f64, false, 0usize);
        contact.clear();
        let mut termination = Termination::StepLimit;
        for _ in 0..spec.max_steps {
            if random {
                for (i, v) in action.iter_mut().enumerate() {
                    *v = action_rng.random_range(spec.action_low[i]..=spec.action_high[i]);
                }
            } else {
                let t = Instant::now();
                let objective = EnvObjective::new(&*env, steps, config.safety_barrier);
                let planned = planner
                    .act(&mut model, &state, objective)
                    .with_context(|| format!("planning with the {driver} driver"))?;
                action.copy_from_slice(planned);
                timing.plan_s += t.elapsed().as_secs_f64();
            }
            let t = Instant::now();
            let step = env.step(&action)?;
            timing.env_s += t.elapsed().as_secs_f64();
            state_buf.copy_from_slice(&state);
            buffer.push(&state_buf, &action, &step.state)?;
            ret += f64::from(step.reward);
            steps += 1;
            contact.push(step.info.contact);
            success |= step.info.success;
            state = step.state;
            if step.done {
                if let Some(t) = step.info.termination {
                    termination = t;
                }
                break;
            }
        }
        if success && !matches!(termination, Termination::Success) {
            termination = Termination::Success;
        }
        let OneStepError {
            model_error,
            reward_optimism,
            near_limit,
            contact: contact_error,
        } = one_step_error(&mut model, &*env, &buffer, buffer.len() - steps, &contact)
            .with_context(|| format!("scoring the model on episode {}", e + 1))?;
        let foresight = if random {
            None
        } else {
            let from = buffer.len() - steps;
            Some(
                stop_foresight(
                    &mut model,
                    &*env,
                    &buffer.states[from * d..],
                    &buffer.actions[from * a..],
                    matches!(termination, Termination::Safety { .. }),
                )
                .with_context(|| {
                    format!("scoring the model's stop foresight on episode {}", e + 1)
                })?,
            )
        };
        let t = Instant::now();
        let mut train_rng = ChaCha8Rng::seed_from_u64(derive_seed(config.seed, e, STREAM_TRAIN));
        let report = model
            .train(&buffer, config.train_epochs, &mut train_rng)
            .with_context(|| format!("training after episode {}", e + 1))?;
        timing.train_s += t.elapsed().as_secs_f64();
        let record = EpisodeRecord {
            episode: e + 1,
            ret,
            success,
            steps,
            termination,
            train_loss: f64::from(report.final_loss),
            model_error,
            foresight,
            reward_optimism,
            contact: contact_error,
            near_limit,
        };
        on_episode(&record);
        records.push(record);
        if let Some(path) = checkpoint {
            Checkpoint {
                fingerprint: fingerprint.clone(),
                records: records.clone(),
                buffer: buffer.clone(),
                model: model.snapshot(),
            }
            .save(path)?;
        }
    }

    let (weight_rows, weight_cols) = (k + 1, d);
    let successes: Vec<bool> = records.iter().map(|r| r.success).collect();
    let result = SessionResult {
        seed: config.seed,
        method: config.method,
        first_success: crate::stats::first_success(&successes),
        episodes: records,
        weights: model.weights().to_vec(),
        weight_rows,
        weight_cols,
        timing,
    };
    Ok(SessionOutcome {
        result,
        model,
        buffer,
    })
}

/// What [`one_step_error`] scores of a model on an episode's transitions.
#[derive(Debug, Clone, Copy, PartialEq)]
struct OneStepError {
    model_error: Option<f64>,
    reward_optimism: Option<f64>,
    near_limit: Option<NearLimitError>,
    contact: Option<ContactError>,
}

/// Mean squared one-step error of `model`'s mean prediction on the buffer's rows from
/// `from` on, its reward optimism, and the same on those of them near a safety limit
/// ([`NearLimitError`]) and in contact ([`ContactError`]; `contact[r]`: row `from + r`
/// ended in contact, shorter means not); all `None` when there are no rows.
fn one_step_error(
    model: &mut dyn Dynamics,
    env: &dyn Environment,
    buffer: &Transitions,
    from: usize,
    contact: &[bool],
) -> Result<OneStepError> {
    let (d, a) = (buffer.state_dim, buffer.action_dim);
    let n = buffer.len().saturating_sub(from);
    if n == 0 {
        return Ok(OneStepError {
            model_error: None,
            reward_optimism: None,
            near_limit: None,
            contact: None,
        });
    }
    let (states, actions) = (&buffer.states[from * d..], &buffer.actions[from * a..]);
    let truth = &buffer.next_states[from * d..];
    let mut predicted = vec![0.0f32; n * d];
    model.predict(Batch::mean(states, actions), &mut predicted)?;
    let near = near_limit(env, states, actions, truth)?;
    let predicted_near = near_limit(env, states, actions, &predicted)?;
    let (mut predicted_reward, mut true_reward) = (vec![0.0f32; n], vec![0.0f32; n]);
    env.reward_batch(states, actions, &predicted, &mut predicted_reward);
    env.reward_batch(states, actions, truth, &mut true_reward);
    // Per row: its squared error summed over dimensions, and the reward it gains.
    let (mut sum, mut squared, mut gain) = (0.0f64, vec![0.0f64; n], vec![0.0f64; n]);
    for (r, (p, t)) in predicted
        .chunks_exact(d)
        .zip(truth.chunks_exact(d))
        .enumerate()
    {
        // Element by element into `sum`: the order the episode error was always summed in.
        for (&p, &t) in p.iter().zip(t) {
            let e = (f64::from(p) - f64::from(t)).powi(2);
            sum += e;
            squared[r] += e;
        }
        gain[r] = f64::from(predicted_reward[r]) - f64::from(true_reward[r]);
    }
    // Rows, MSE and mean gain over the rows `keep` selects (`None`s when it selects none).
    let subset = |keep: &dyn Fn(usize) -> bool| {
        let rows: Vec<usize> = (0..n).filter(|&r| keep(r)).collect();
        let k = rows.len() as f64;
        let mse = rows.iter().map(|&r| squared[r]).sum::<f64>() / (k * d as f64);
        let optimism = rows.iter().map(|&r| gain[r]).sum::<f64>() / k;
        (
            rows.len() as u32,
            (k > 0.0).then_some(mse),
            (k > 0.0).then_some(optimism),
        )
    };
    let all = subset(&|_| true);
    let (near_rows, near_error, near_optimism) = subset(&|r| near[r]);
    let in_contact = |r: usize| contact.get(r).copied().unwrap_or(false);
    let (contact_rows, contact_error, contact_optimism) = subset(&in_contact);
    let entering = |r: usize| in_contact(r) && (r == 0 || !in_contact(r - 1));
    let (entries, _, entry_optimism) = subset(&entering);
    Ok(OneStepError {
        model_error: Some(sum / (n * d) as f64),
        reward_optimism: all.2,
        near_limit: Some(NearLimitError {
            rows: near_rows,
            predicted_near: (0..n).filter(|&r| near[r] && predicted_near[r]).count() as u32,
            model_error: near_error,
            reward_optimism: near_optimism,
        }),
        contact: Some(ContactError {
            rows: contact_rows,
            entries,
            model_error: contact_error,
            reward_optimism: contact_optimism,
            entry_optimism,
        }),
    })
}

/// Which of the transitions (row-major) end in a true next state near a safety limit:
/// one the driver's predicate, at [`NEAR_LIMIT_MARGIN`], would stop. One step taken, so
/// the step limit never marks a row.
fn near_limit(
    env: &dyn Environment,
    states: &[f32],
    actions: &[f32],
    next_states: &[f32],
) -> Result<Vec<bool>> {
    let mut ends = vec![None; next_states.len() / env.spec().state_dim.max(1)];
    env.termination_batch(
        states,
        actions,
        next_states,
        1,
        NEAR_LIMIT_MARGIN,
        &mut ends,
    )?;
    Ok(ends
        .iter()
        .map(|end| end.is_some_and(|charge| charge < 0.0))
        .collect())
}

/// [`StopForesight`] of `model` on an episode's transitions (`states` and `actions`,
/// row-major); `stopped`: the last transition was a safety stop. The predicate
/// is asked with one step taken, so the step limit never ends a row.
pub fn stop_foresight(
    model: &mut dyn Dynamics,
    env: &dyn Environment,
    states: &[f32],
    actions: &[f32],
    stopped: bool,
) -> Result<StopForesight> {
    let d = model.state_dim();
    let n = states.len() / d;
    let members = model.ensemble_size().max(1);
    let mut flagged = vec![0u32; n];
    let mut predicted = vec![0.0f32; n * d];
    let mut ends = vec![None; n];
    let mut which = vec![0u32; n];
    for m in 0..members {
        which.fill(m as u32);
        let rows: &[u32] = if members > 1 { &which } else { &[] };
        model.predict(Batch::new(states, actions, rows), &mut predicted)?;
        env.termination_batch(states, actions, &predicted, 1, 0.0, &mut ends)?;
        for (f, end) in flagged.iter_mut().zip(&ends) {
            *f += u32::from(end.is_some_and(|charge| charge < 0.0));
        }
    }
    let others = if stopped { n.saturating_sub(1) } else { n };
    let a = model.action_dim();
    let mut stop_members_ahead = [None; 2];
    if stopped {
        for (lead, slot) in (2..).zip(stop_members_ahead.iter_mut()) {
            if n >= lead {
                *slot = Some(rollout_foresees_stop(
                    model,
                    env,
                    &states[(n - lead) * d..(n - lead + 1) * d],
                    &actions[(n - lead) * a..],
                )?);
            }
        }
    }
    Ok(StopForesight {
        members: members as u32,
        stop_members: (stopped && n > 0).then(|| flagged[n - 1]),
        false_stops: flagged[..others].iter().sum(),
        other_predictions: (others * members) as u32,
        stop_members_ahead,
    })
}

/// How many members, each rolling `actions` (row-major, one per step) out from `start`,
/// predict a costly end on one of those steps.
fn rollout_foresees_stop(
    model: &mut dyn Dynamics,
    env: &dyn Environment,
    start: &[f32],
    actions: &[f32],
) -> Result<u32> {
    let (d, a) = (model.state_dim(), model.action_dim());
    let members = model.ensemble_size().max(1);
    let mut states: Vec<f32> = start.iter().copied().cycle().take(members * d).collect();
    let mut next = vec![0.0f32; members * d];
    let mut step_actions = vec![0.0f32; members * a];
    let which: Vec<u32> = (0..members as u32).collect();
    let rows: &[u32] = if members > 1 { &which } else { &[] };
    let mut ends = vec![None; members];
    let mut foresaw = vec![false; members];
    for action in actions.chunks_exact(a) {
        for row in step_actions.chunks_exact_mut(a) {
            row.copy_from_slice(action);
        }
        model.predict(Batch::new(&states, &step_actions, rows), &mut next)?;
        env.termination_batch(&states, &step_actions, &next, 1, 0.0, &mut ends)?;
        for (f, end) in foresaw.iter_mut().zip(&ends) {
            *f |= end.is_some_and(|charge| charge < 0.0);
        }
        std::mem::swap(&mut states, &mut next);
    }
    Ok(foresaw.iter().filter(|f| **f).count() as u32)
}

/// A hash of everything that determines a session, so a checkpoint is never resumed into
/// a different one.
pub fn fingerprint(
    config: &SessionConfig,
    instance: &transam_env::InstanceDescription,
    sources: &[String],
) -> Result<String> {
    let text = serde_json::to_string(&(config, instance, sources))?;
    Ok(hex(&Sha256::digest(text.as_bytes())))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The state carried between episodes.
#[derive(Serialize, Deserialize)]
struct Checkpoint {
    fingerprint: String,
    records: Vec<EpisodeRecord>,
    buffer: Transitions,
    model: TransAmState,
}

/// v2: planning sees the driver's termination predicate, member m of the target model
/// pairs with member m of each source in training too, and episodes record the
/// prequential model error. A v1 checkpoint came from other dynamics and is refused.
const CHECKPOINT_MAGIC: &str = "transam-checkpoint-v2";
const OLDER_MAGICS: [&str; 1] = ["transam-checkpoint-v1"];

impl Checkpoint {
    /// Writes `magic sha256\n{json}` to a temporary file and renames it into place, so a
    /// kill leaves either the old or the new checkpoint.
    fn save(&self, path: &Path) -> Result<()> {
        let body = serde_json::to_vec(self)?;
        let mut bytes =
            format!("{CHECKPOINT_MAGIC} {}\n", hex(&Sha256::digest(&body))).into_bytes();
        bytes.extend_from_slice(&body);
        let tmp: PathBuf = path.with_extension("tmp");
        std::fs::write(&tmp, &bytes).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))?;
        Ok(())
    }

    fn load(path: &Path) -> Result<Checkpoint> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("reading checkpoint {}", path.display()))?;
        let corrupt = |why: &str| {
            anyhow::anyhow!(
                "checkpoint {} is corrupt ({why}); refusing to resume — delete it to start the session over",
                path.display()
            )
        };
        let newline = bytes
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| corrupt("no header line"))?;
        let header =
            std::str::from_utf8(&bytes[..newline]).map_err(|_| corrupt("header is not text"))?;
        if let Some(old) = OLDER_MAGICS.iter().find(|m| header.starts_with(*m)) {
            bail!(
                "checkpoint {} was written by an older transam ({old}): its session planned \
                 without the termination predicate and trained another model, so it cannot be \
                 continued. Delete it (or the run's checkpoints directory) to start the session over",
                path.display()
            );
        }
        let digest = header
            .strip_prefix(CHECKPOINT_MAGIC)
            .map(str::trim)
            .ok_or_else(|| corrupt("not a TRANS-AM checkpoint"))?;
        let body = &bytes[newline + 1..];
        if hex(&Sha256::digest(body)) != digest {
            return Err(corrupt("checksum mismatch"));
        }
        serde_json::from_slice(body).map_err(|e| corrupt(&e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use transam_models::ModelError;
    use transam_sim::{PegInHoleSim, STATE_DIM, SimConfig};

    /// Lowers a state's gripper and peg bottom (`gripper_y`, `peg_bottom_y`) by `drop` su,
    /// the wrist staying put: every vertical spring stretches by `drop`.
    fn drop_gripper(state: &mut [f32], drop: f32) {
        state[5] -= drop;
        state[7] -= drop;
    }

    /// Two members: member 0 predicts the gripper and peg dropped 0.5 su below the wrist
    /// (every vertical spring stretched past its 0.2 su limit), member 1 predicts no motion.
    struct OneMemberForeseesStops;

    impl Dynamics for OneMemberForeseesStops {
        fn state_dim(&self) -> usize {
            STATE_DIM
        }
        fn action_dim(&self) -> usize {
            3
        }
        fn ensemble_size(&self) -> usize {
            2
        }
        fn predict(&mut self, batch: Batch<'_>, next: &mut [f32]) -> Result<(), ModelError> {
            let n = batch.rows(STATE_DIM, 3, next)?;
            next.copy_from_slice(batch.states);
            for r in 0..n {
                if batch.members[r] == 0 {
                    drop_gripper(&mut next[r * STATE_DIM..(r + 1) * STATE_DIM], 0.5);
                }
            }
            Ok(())
        }
    }

    /// The barrier charges a predicted state once per tightened limit it crosses, and
    /// nothing below the loosest: the gripper dropped by δ below the settled pose
    /// stretches the vertical springs by δ plus the sag (≈ 0.005 su), against the levels'
    /// deflection limits 0.14, 0.16 and 0.18 su.
    #[test]
    fn safety_barrier_charges_each_tightened_limit_a_predicted_state_crosses() {
        let mut env = PegInHoleSim::new(SimConfig::default(), 0.3).unwrap();
        let state = env.reset(1).unwrap();
        let drops = [0.0f32, 0.1, 0.15, 0.17, 0.19];
        let n = drops.len();
        let states: Vec<f32> = state.iter().copied().cycle().take(n * STATE_DIM).collect();
        let actions = vec![0.0f32; n * 3];
        let mut next = states.clone();
        for (r, drop) in drops.iter().enumerate() {
            drop_gripper(&mut next[r * STATE_DIM..(r + 1) * STATE_DIM], *drop);
        }
        let rewards = |barrier: f32| {
            let mut out = vec![0.0f32; n];
            EnvObjective::new(&env, 0, barrier).reward(&states, &actions, &next, &mut out);
            out
        };
        let plain = rewards(0.0);
        let barred = rewards(0.25);
        let charged: Vec<f32> = plain.iter().zip(&barred).map(|(p, b)| p - b).collect();
        for (got, want) in charged.iter().zip([0.0, 0.0, 0.25, 0.5, 0.75]) {
            assert!((got - want).abs() < 1e-6, "{charged:?}");
        }
        // None of them is a stop at the driver's own limit: the barrier is all that differs.
        let mut ends = vec![None; n];
        env.termination_batch(&states, &actions, &next, 1, 0.0, &mut ends)
            .unwrap();
        assert!(ends.iter().all(Option::is_none), "{ends:?}");
    }

    /// A session planned without the barrier serialises as before it existed, so its
    /// checkpoint fingerprint and recorded results are unchanged; one with it names it.
    #[test]
    fn the_barrier_enters_the_fingerprint_only_when_set() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            session: crate::cli::common::SessionArgs,
        }
        let config = |args: &[&str]| {
            let cli = Cli::parse_from(std::iter::once("t").chain(args.iter().copied()));
            serde_json::to_value(cli.session.to_config(Method::Transam, 0)).unwrap()
        };
        let default = config(&[]);
        assert!(default.get("safety_barrier").is_none());
        let set = config(&["--safety-barrier", "0.02"]);
        assert_eq!(set["safety_barrier"], serde_json::json!(0.02f32));
        // A recorded configuration without the field reads back as no barrier.
        let back: SessionConfig = serde_json::from_value(default).unwrap();
        assert_eq!(back.safety_barrier, 0.0);
    }

    /// Predicts the gripper and the peg's bottom dropped by this much (su), nothing else
    /// moving: at 0 its error on a transition is the transition's own motion.
    struct Dropped(f32);

    impl Dynamics for Dropped {
        fn state_dim(&self) -> usize {
            STATE_DIM
        }
        fn action_dim(&self) -> usize {
            3
        }
        fn ensemble_size(&self) -> usize {
            1
        }
        fn predict(&mut self, batch: Batch<'_>, next: &mut [f32]) -> Result<(), ModelError> {
            batch.rows(STATE_DIM, 3, next)?;
            next.copy_from_slice(batch.states);
            for row in next.chunks_exact_mut(STATE_DIM) {
                drop_gripper(row, self.0);
            }
            Ok(())
        }
    }

    /// The near-limit error takes exactly the transitions whose true next state is within
    /// the near-limit margin of a safety limit (0.15 su of the springs' 0.2; a stop past
    /// the limit among them), and the episode's error is unchanged by it. The optimism is
    /// the driver's reward of the prediction less that of the truth; the contact subsets
    /// follow the driver's flags.
    #[test]
    fn near_limit_error_is_the_error_on_the_transitions_near_a_limit() {
        let mut env = PegInHoleSim::new(SimConfig::default(), 0.3).unwrap();
        let state = env.reset(1).unwrap();
        // The gripper and the peg's bottom dropped δ below the settled pose stretch the
        // vertical springs by δ plus the sag (≈ 0.005 su).
        let drops = [0.0f32, 0.1, 0.13, 0.17, 0.3];
        let n = drops.len();
        let mut buffer = Transitions::new(STATE_DIM, 3);
        let mut gains = Vec::new();
        for drop in drops {
            let mut next = state.clone();
            drop_gripper(&mut next, drop);
            buffer.push(&state, &[0.0; 3], &next).unwrap();
            // What a model that predicts no motion gains over the truth.
            gains.push(f64::from(env.reward_of(&state)) - f64::from(env.reward_of(&next)));
        }
        // Each row's squared error is 2 δ² over D = 8 dimensions.
        let mse = |ds: &[f32]| {
            ds.iter().map(|&d| 2.0 * f64::from(d).powi(2)).sum::<f64>()
                / (ds.len() * STATE_DIM) as f64
        };
        let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len() as f64;
        let contact = [false, true, true, false, true];
        let all = one_step_error(&mut Dropped(0.0), &env, &buffer, 0, &contact).unwrap();
        // f32 states: equal to about 1e-6 relative.
        let close = |got: f64, want: f64| (got - want).abs() < 1e-5 * want.abs().max(1e-3);
        assert!(close(all.model_error.unwrap(), mse(&drops)));
        assert!(close(all.reward_optimism.unwrap(), mean(&gains)));
        let near = all.near_limit.unwrap();
        assert_eq!((near.rows, near.predicted_near), (2, 0));
        assert!(close(near.model_error.unwrap(), mse(&[0.17, 0.3])));
        assert!(close(near.reward_optimism.unwrap(), mean(&gains[3..])));
        // In contact: rows 1, 2 and 4; entering it: rows 1 and 4.
        let touch = all.contact.unwrap();
        assert_eq!((touch.rows, touch.entries), (3, 2));
        let pick = |xs: &[f64], rows: &[usize]| rows.iter().map(|&r| xs[r]).collect::<Vec<_>>();
        assert!(close(touch.model_error.unwrap(), mse(&[0.1, 0.13, 0.3])));
        assert!(close(
            touch.reward_optimism.unwrap(),
            mean(&pick(&gains, &[1, 2, 4]))
        ));
        assert!(close(
            touch.entry_optimism.unwrap(),
            mean(&pick(&gains, &[1, 4]))
        ));
        // A model that always predicts a load near the limit sees both coming.
        let loaded = one_step_error(&mut Dropped(0.17), &env, &buffer, 0, &[]).unwrap();
        assert_eq!(loaded.near_limit.unwrap().predicted_near, 2);
        // From the third row on; none near a limit in the first two.
        let tail = one_step_error(&mut Dropped(0.0), &env, &buffer, 3, &contact[3..]).unwrap();
        assert_eq!(tail.near_limit.unwrap().rows, 2);
        assert_eq!(tail.contact.unwrap().entries, 1);
        let mut free = Transitions::new(STATE_DIM, 3);
        free.push(&state, &[0.0; 3], &state).unwrap();
        let exact = one_step_error(&mut Dropped(0.0), &env, &free, 0, &[]).unwrap();
        assert_eq!(exact.reward_optimism, Some(0.0));
        assert_eq!(
            exact.near_limit,
            Some(NearLimitError {
                rows: 0,
                predicted_near: 0,
                model_error: None,
                reward_optimism: None,
            })
        );
        assert_eq!(exact.contact.unwrap().rows, 0);
        assert_eq!(exact.contact.unwrap().entry_optimism, None);
        let none = one_step_error(&mut Dropped(0.0), &env, &buffer, n, &[]).unwrap();
        assert_eq!(
            none,
            OneStepError {
                model_error: None,
                reward_optimism: None,
                near_limit: None,
                contact: None
            }
        );
    }

    /// A checkpoint whose session ran with a removed option (here `--shield`, by the
    /// fingerprint revision 5148485 gave it) is refused naming the flag.
    #[test]
    fn a_checkpoint_written_with_a_removed_option_is_refused_naming_the_flag() {
        let mut env = PegInHoleSim::new(SimConfig::default(), 0.3).unwrap();
        let config = SessionConfig {
            method: Method::Scratch,
            episodes: 1,
            aux: EnsembleConfig {
                members: 2,
                hidden: vec![8, 8],
                ..EnsembleConfig::default()
            },
            ..SessionConfig::default()
        };
        let stored =
            crate::removed::legacy_fingerprint(&config, &env.describe(), &[], "shield", "true")
                .unwrap();
        let model_config = TransAmConfig {
            mode: AggregationMode::Scratch,
            aux: config.aux.clone(),
            agg_lr: None,
            aux_init: config.aux_init,
        };
        let model = TransAm::new(Vec::new(), STATE_DIM, 3, &model_config, 0).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("session-0.ckpt");
        Checkpoint {
            fingerprint: stored,
            records: Vec::new(),
            buffer: Transitions::new(STATE_DIM, 3),
            model: model.snapshot(),
        }
        .save(&path)
        .unwrap();
        let run = run_session(
            &mut env,
            Vec::new(),
            &[],
            &config,
            Some(&path),
            true,
            &mut |_| {},
        );
        let Err(err) = run else {
            panic!("resumed a checkpoint of another session");
        };
        let err = err.to_string();
        assert!(
            err.contains("was written with --shield, which transam no longer has"),
            "{err}"
        );
    }

    #[test]
    fn stop_foresight_counts_each_members_predicted_stops() {
        let mut env = PegInHoleSim::new(SimConfig::default(), 0.3).unwrap();
        let state = env.reset(1).unwrap();
        let states: Vec<f32> = state.iter().copied().cycle().take(3 * STATE_DIM).collect();
        let actions = vec![0.0f32; 3 * 3];
        let mut model = OneMemberForeseesStops;

        let stopped = stop_foresight(&mut model, &env, &states, &actions, true).unwrap();
        assert_eq!(
            stopped,
            StopForesight {
                members: 2,
                stop_members: Some(1),
                false_stops: 2,
                other_predictions: 4,
                // Member 0's rollouts stop on their first step, member 1's never.
                stop_members_ahead: [Some(1), Some(1)],
            }
        );
        let not_stopped = stop_foresight(&mut model, &env, &states, &actions, false).unwrap();
        assert_eq!(not_stopped.stop_members, None);
        assert_eq!(not_stopped.stop_members_ahead, [None, None]);
        // Two rows: a stop two steps ahead can be asked, three cannot.
        let short = stop_foresight(
            &mut model,
            &env,
            &states[..2 * STATE_DIM],
            &actions[..2 * 3],
            true,
        )
        .unwrap();
        assert_eq!(short.stop_members_ahead, [Some(1), None]);
        assert_eq!(
            (not_stopped.false_stops, not_stopped.other_predictions),
            (3, 6)
        );
    }
}
