//! The MBRL loop itself: [`run_session`] and the seeds of its random streams.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_env::{Environment, Termination};
use transam_models::Dynamics;
use transam_models::data::Transitions;
use transam_models::transam::{TransAm, TransAmConfig};
use transam_planner::CemPlanner;

use super::checkpoint::{Checkpoint, fingerprint};
use super::config::SessionConfig;
use super::diagnostics::{OneStepError, one_step_error, stop_foresight};
use super::objective::EnvObjective;
use super::records::{EpisodeRecord, SessionOutcome, SessionResult, Timing};

/// The seed `run_session` resets the driver with at episode `episode` (0-based) of the
/// session seeded `session`: replaying an episode's recorded actions from it gives the
/// episode again (diagnostics that revisit a recorded state).
pub fn episode_env_seed(session: u64, episode: usize) -> u64 {
    derive_seed(session, episode, STREAM_ENV)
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
    let k = sources.len();
    check_sources(config, k, source_ids)?;
    let mut session = Session::new(env, sources, config)?;
    let instance = session.env.describe();
    let fingerprint = fingerprint(config, &instance, source_ids)?;
    let mut records: Vec<EpisodeRecord> = Vec::new();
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
        session
            .model
            .restore(&cp.model)
            .with_context(|| format!("restoring the model from checkpoint {}", path.display()))?;
        session.buffer = cp.buffer;
        records = cp.records;
    }
    // When any episode will plan (the planner is reset and reseeded at every episode, so
    // this changes no result).
    if records.len().max(config.random_episodes) < config.episodes {
        session.fit_compute_budget()?;
    }
    for e in records.len()..config.episodes {
        let record = session.episode(e)?;
        on_episode(&record);
        records.push(record);
        if let Some(path) = checkpoint {
            Checkpoint {
                fingerprint: fingerprint.clone(),
                records: records.clone(),
                buffer: session.buffer.clone(),
                model: session.model.snapshot(),
            }
            .save(path)?;
        }
    }
    Ok(session.finish(records, k))
}

/// Refuses sources that do not fit the method, and sources without their ids.
fn check_sources(config: &SessionConfig, k: usize, source_ids: &[String]) -> Result<()> {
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
    Ok(())
}

/// A session under way: the driver, the target model, the planner and the data.
struct Session<'e, 'c> {
    env: &'e mut dyn Environment,
    config: &'c SessionConfig,
    spec: transam_env::EnvSpec,
    /// The driver's name, for the errors.
    driver: String,
    model: TransAm,
    planner: CemPlanner,
    buffer: Transitions,
    timing: Timing,
    /// The driver's contact flag after each step of the episode.
    contact: Vec<bool>,
}

/// How an episode went on the driver.
struct Played {
    ret: f64,
    success: bool,
    steps: usize,
    termination: Termination,
}

impl<'e, 'c> Session<'e, 'c> {
    fn new(
        env: &'e mut dyn Environment,
        sources: Vec<Box<dyn Dynamics + Send>>,
        config: &'c SessionConfig,
    ) -> Result<Self> {
        let spec = env.spec().clone();
        let (d, a) = (spec.state_dim, spec.action_dim);
        let model_config = TransAmConfig {
            mode: config.method.mode(),
            aux: config.aux.clone(),
            agg_lr: config.agg_lr,
            aux_init: config.aux_init,
        };
        let model = TransAm::new(
            sources,
            d,
            a,
            &model_config,
            derive_seed(config.seed, 0, STREAM_MODEL),
        )
        .context("building the target model")?;
        let planner = CemPlanner::new(config.planner.clone(), &spec.action_low, &spec.action_high)
            .context("building the planner")?;
        let driver = env.describe().driver;
        Ok(Session {
            env,
            config,
            driver,
            model,
            planner,
            buffer: Transitions::new(d, a),
            timing: Timing::default(),
            contact: Vec::with_capacity(spec.max_steps),
            spec,
        })
    }

    /// A driver on a real clock fits its compute budget to this planner and model before
    /// the first episode.
    fn fit_compute_budget(&mut self) -> Result<()> {
        let calibration = self.env.compute_calibration_steps();
        if calibration == 0 {
            return Ok(());
        }
        let zero = vec![0.0f32; self.spec.state_dim];
        let (env, planner, model) = (&*self.env, &mut self.planner, &mut self.model);
        let driver = &self.driver;
        let worst = transam_env::worst_step_ms(calibration, || {
            let objective = EnvObjective::new(env, 0, self.config.safety_barrier);
            planner
                .act(model, &zero, objective)
                .map(|_| ())
                .with_context(|| format!("timing the planner for the {driver} driver"))
        })?;
        self.timing.compute_budget_ms = self
            .env
            .fit_compute_budget(worst)
            .with_context(|| format!("fitting the {} driver's compute budget", self.driver))?;
        Ok(())
    }

    /// Episode `e` (0-based): played, scored with the model it was planned with, and the
    /// model trained on the buffer with it.
    fn episode(&mut self, e: usize) -> Result<EpisodeRecord> {
        let random = e < self.config.random_episodes;
        let Played {
            ret,
            success,
            steps,
            termination,
        } = self.play(e, random)?;
        let (d, a) = (self.spec.state_dim, self.spec.action_dim);
        let from = self.buffer.len() - steps;
        let OneStepError {
            model_error,
            reward_optimism,
            near_limit,
            contact,
        } = one_step_error(
            &mut self.model,
            &*self.env,
            &self.buffer,
            from,
            &self.contact,
        )
        .with_context(|| format!("scoring the model on episode {}", e + 1))?;
        let foresight = if random {
            None
        } else {
            Some(
                stop_foresight(
                    &mut self.model,
                    &*self.env,
                    &self.buffer.states[from * d..],
                    &self.buffer.actions[from * a..],
                    matches!(termination, Termination::Safety { .. }),
                )
                .with_context(|| {
                    format!("scoring the model's stop foresight on episode {}", e + 1)
                })?,
            )
        };
        let train_loss = self.train(e)?;
        Ok(EpisodeRecord {
            episode: e + 1,
            ret,
            success,
            steps,
            termination,
            train_loss,
            model_error,
            foresight,
            reward_optimism,
            contact,
            near_limit,
        })
    }

    /// Plays episode `e` on the driver, with random actions or planned ones, into the
    /// buffer.
    fn play(&mut self, e: usize, random: bool) -> Result<Played> {
        let (config, spec) = (self.config, &self.spec);
        let t_env = Instant::now();
        let mut state = self.env.reset(episode_env_seed(config.seed, e))?;
        self.timing.env_s += t_env.elapsed().as_secs_f64();
        let mut action_rng = ChaCha8Rng::seed_from_u64(derive_seed(config.seed, e, STREAM_ACTIONS));
        self.planner.reset();
        self.planner
            .reseed(derive_seed(config.seed, e, STREAM_PLANNER));
        let mut action = vec![0.0f32; spec.action_dim];
        let (mut ret, mut success, mut steps) = (0.0f64, false, 0usize);
        self.contact.clear();
        let mut termination = Termination::StepLimit;
        for _ in 0..spec.max_steps {
            if random {
                for (i, v) in action.iter_mut().enumerate() {
                    *v = action_rng.random_range(spec.action_low[i]..=spec.action_high[i]);
                }
            } else {
                let t = Instant::now();
                let objective = EnvObjective::new(&*self.env, steps, config.safety_barrier);
                let planned = self
                    .planner
                    .act(&mut self.model, &state, objective)
                    .with_context(|| format!("planning with the {} driver", self.driver))?;
                action.copy_from_slice(planned);
                self.timing.plan_s += t.elapsed().as_secs_f64();
            }
            let t = Instant::now();
            let step = self.env.step(&action)?;
            self.timing.env_s += t.elapsed().as_secs_f64();
            self.buffer.push(&state, &action, &step.state)?;
            ret += f64::from(step.reward);
            steps += 1;
            self.contact.push(step.info.contact);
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
        Ok(Played {
            ret,
            success,
            steps,
            termination,
        })
    }

    /// Trains the model on the whole buffer after episode `e`; its final loss.
    fn train(&mut self, e: usize) -> Result<f64> {
        let t = Instant::now();
        let mut train_rng =
            ChaCha8Rng::seed_from_u64(derive_seed(self.config.seed, e, STREAM_TRAIN));
        let report = self
            .model
            .train(&self.buffer, self.config.train_epochs, &mut train_rng)
            .with_context(|| format!("training after episode {}", e + 1))?;
        self.timing.train_s += t.elapsed().as_secs_f64();
        Ok(f64::from(report.final_loss))
    }

    /// The session's result and what it leaves, from its `records` and its `k` sources.
    fn finish(self, records: Vec<EpisodeRecord>, k: usize) -> SessionOutcome {
        let successes: Vec<bool> = records.iter().map(|r| r.success).collect();
        let result = SessionResult {
            seed: self.config.seed,
            method: self.config.method,
            first_success: crate::stats::first_success(&successes),
            episodes: records,
            weights: self.model.weights().to_vec(),
            weight_rows: k + 1,
            weight_cols: self.spec.state_dim,
            timing: self.timing,
        };
        SessionOutcome {
            result,
            model: self.model,
            buffer: self.buffer,
        }
    }
}
