//! The planner with a perfect model: CEM-MPC whose imagined rollouts run in the
//! simulator itself (`transam sim eval --policy oracle`).
//!
//! Why: a learned model's planner ends most episodes in a safety stop (issue 12). Whether
//! that is the model's fault or the planner's (horizon, cost, population) is only
//! separable with a model that makes no error. [`SimOracle`] is that model: every sampled
//! action sequence is rolled out in the real Box2D scene from a snapshot of the current
//! instant (bodies, velocities, contacts and solver caches — what the 8-dimensional state
//! leaves out), and the scene is restored before the real step. Everything else — the
//! planner, its objective (the driver's reward and termination predicate), the episode —
//! is what a session uses.
//!
//! With `--oracle-noise σ` the planner sees each state the scene returns plus an error of
//! σ su RMS per coordinate (the rollout itself goes on from the true scene, so the error
//! never compounds): a yardstick for how accurate a learned model must be before its
//! planner stops avoiding the safety stops. The error is either drawn afresh every time
//! (`fresh`: a planner cannot seek it out) or a fixed smooth random function of the
//! predicted state and the action (`field`: like a learned model's error, the same every
//! time the planner asks, so the optimiser can select the sequences it flatters).

use anyhow::{Context, Result, bail};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_env::Environment;
use transam_models::dynamics::Batch;
use transam_models::{Dynamics, ModelError};
use transam_planner::{CemConfig, CemPlanner};
use transam_sim::{ACTION_DIM, PegInHoleSim, STATE_DIM, SceneSnapshot};

use crate::mbrl::EnvObjective;

/// A [`Dynamics`] whose prediction is the simulator's own step, row by row, from the scene
/// of `start` (horizon step 0) or from the row's scene after its previous step.
///
/// The planner calls `predict` once per horizon step, in order, `horizon` times per CEM
/// iteration, so the call count says which step a call is; the states it passes are the
/// ones this model returned, which carry no velocities — the snapshots do.
pub struct SimOracle<'a> {
    sim: &'a mut PegInHoleSim,
    start: SceneSnapshot,
    rows: Vec<Option<SceneSnapshot>>,
    horizon: usize,
    calls: usize,
    /// The error added to every predicted state.
    noise: Option<&'a mut StateNoise>,
}

impl<'a> SimOracle<'a> {
    /// An oracle for one `act` from the scene `sim` is in now.
    pub fn new(sim: &'a mut PegInHoleSim, horizon: usize) -> Result<Self, ModelError> {
        let start = sim.snapshot().map_err(oracle_error)?;
        Ok(SimOracle {
            sim,
            start,
            rows: Vec::new(),
            horizon: horizon.max(1),
            calls: 0,
            noise: None,
        })
    }

    /// The same oracle with `noise` added to every state it predicts.
    pub fn with_noise(mut self, noise: &'a mut StateNoise) -> Self {
        self.noise = Some(noise);
        self
    }

    /// Puts the scene back where the oracle found it (before the real step).
    pub fn finish(self) -> Result<(), ModelError> {
        self.sim.restore(&self.start).map_err(oracle_error)
    }
}

fn oracle_error(e: transam_env::EnvError) -> ModelError {
    ModelError::InvalidConfig {
        field: "oracle".into(),
        reason: e.to_string(),
    }
}

impl Dynamics for SimOracle<'_> {
    fn state_dim(&self) -> usize {
        STATE_DIM
    }
    fn action_dim(&self) -> usize {
        ACTION_DIM
    }
    fn predict(&mut self, batch: Batch<'_>, next: &mut [f32]) -> Result<(), ModelError> {
        let n = batch.rows(STATE_DIM, ACTION_DIM, next)?;
        let step = self.calls % self.horizon;
        self.calls += 1;
        if step == 0 {
            self.rows.clear();
            self.rows.resize_with(n, || None);
        } else if self.rows.len() != n {
            return Err(ModelError::dim(
                "oracle rows",
                n,
                "rows of the previous horizon step",
                self.rows.len(),
            ));
        }
        let last = step + 1 == self.horizon;
        for (r, out) in next.chunks_exact_mut(STATE_DIM).enumerate() {
            let from = match &self.rows[r] {
                Some(s) => s,
                None => &self.start,
            };
            if !from.running() {
                // The row's imagined episode has ended; the planner ignores it from here.
                out.copy_from_slice(from.state());
                continue;
            }
            self.sim.restore(from).map_err(oracle_error)?;
            let action = &batch.actions[r * ACTION_DIM..(r + 1) * ACTION_DIM];
            let stepped = self.sim.step(action).map_err(oracle_error)?;
            out.copy_from_slice(&stepped.state);
            if let Some(noise) = self.noise.as_mut() {
                noise.apply(out, action);
            }
            if !last {
                self.rows[r] = Some(self.sim.snapshot().map_err(oracle_error)?);
            }
        }
        Ok(())
    }
}

/// How the noisy oracle's error depends on what the planner asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum NoiseKind {
    /// Independent Gaussian draws every time: no sequence can be chosen for its error.
    Fresh,
    /// A fixed smooth random function of the predicted state and the action.
    Field,
}

/// Random Fourier features per state coordinate of [`NoiseKind::Field`]: enough for a
/// field with many bumps over the action box, few enough to cost little next to a Box2D step.
const FIELD_FEATURES: usize = 16;
/// The field's default length scale in the state (su; the hole's clearance is hundredths):
/// it changes over the distances one step moves the peg.
pub const FIELD_LENGTH: f32 = 0.05;
/// State units per unit of action over one step (a wrist velocity of 1 moves it ≈ 0.1 su):
/// the field's action length scale is its state length scale over this.
const FIELD_ACTION_REACH: f32 = 0.1;
const FIELD_INPUTS: usize = STATE_DIM + ACTION_DIM;

/// The error the noisy oracle adds to each predicted state: σ su RMS per coordinate.
pub enum StateNoise {
    Fresh {
        sd: f32,
        /// Boxed: the generator's state is larger than the field's two vectors.
        rng: Box<ChaCha8Rng>,
    },
    /// e_j(s, a) = σ √(2/F) Σ_f cos(w_jf · z + b_jf), z = (s / ℓ_s, a / ℓ_a), with
    /// w ~ N(0, I) and b ~ U(0, 2π) drawn once: a sample of a Gaussian process with unit
    /// variance and an RBF kernel of those length scales.
    Field {
        sd: f32,
        /// The state length scale ℓ_s (su); ℓ_a = ℓ_s / [`FIELD_ACTION_REACH`].
        length: f32,
        /// `STATE_DIM × FIELD_FEATURES × FIELD_INPUTS` weights, then the phases.
        weights: Vec<f32>,
        phases: Vec<f32>,
    },
}

impl StateNoise {
    /// Noise of `kind` and RMS `sd` (su), from draws seeded by `seed`; a field's state
    /// length scale is `length` su.
    pub fn new(kind: NoiseKind, sd: f32, length: f32, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        match kind {
            NoiseKind::Fresh => StateNoise::Fresh {
                sd,
                rng: Box::new(rng),
            },
            NoiseKind::Field => {
                let features = STATE_DIM * FIELD_FEATURES;
                StateNoise::Field {
                    sd,
                    length,
                    weights: (0..features * FIELD_INPUTS)
                        .map(|_| standard_normal(&mut rng))
                        .collect(),
                    phases: (0..features)
                        .map(|_| std::f32::consts::TAU * rng.random::<f32>())
                        .collect(),
                }
            }
        }
    }

    /// Adds the error at (`state`, `action`) to `state`, a predicted next state.
    fn apply(&mut self, state: &mut [f32], action: &[f32]) {
        match self {
            StateNoise::Fresh { sd, rng } => {
                for v in state.iter_mut() {
                    *v += *sd * standard_normal(rng);
                }
            }
            StateNoise::Field {
                sd,
                length,
                weights,
                phases,
            } => {
                let mut z = [0.0f32; FIELD_INPUTS];
                for (z, v) in z.iter_mut().zip(state.iter()) {
                    *z = v / *length;
                }
                for (z, v) in z[STATE_DIM..].iter_mut().zip(action) {
                    *z = v * FIELD_ACTION_REACH / *length;
                }
                let scale = *sd * (2.0 / FIELD_FEATURES as f32).sqrt();
                let mut error = [0.0f32; STATE_DIM];
                for (j, e) in error.iter_mut().enumerate() {
                    for f in 0..FIELD_FEATURES {
                        let k = j * FIELD_FEATURES + f;
                        let w = &weights[k * FIELD_INPUTS..(k + 1) * FIELD_INPUTS];
                        let dot: f32 = w.iter().zip(&z).map(|(w, z)| w * z).sum();
                        *e += (dot + phases[k]).cos();
                    }
                }
                for (v, e) in state.iter_mut().zip(error) {
                    *v += scale * e;
                }
            }
        }
    }
}

/// A standard normal draw (Box–Muller; one of the pair, so every draw costs two uniforms).
fn standard_normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1 = 1.0 - rng.random::<f64>(); // in (0, 1]: the log is finite
    let u2 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// The planner over a [`SimOracle`]: the action for the scene a simulator is in now.
/// An episode is [`transam_sim::run_episode`] with [`OraclePlanner::act`] as its policy.
pub struct OraclePlanner<'j> {
    planner: CemPlanner,
    judge: &'j PegInHoleSim,
    horizon: usize,
    safety_margin: f32,
    /// [`SimOracle::with_noise`]'s error; `None`: the exact oracle.
    noise: Option<StateNoise>,
    planner_seed: u64,
}

/// The stream of an oracle episode's noise draws, apart from its planner's sampling.
const NOISE_STREAM: u64 = 0x6e6f_6973_6520_7364;

impl<'j> OraclePlanner<'j> {
    /// `judge` is a simulator of the same instance whose reward and termination predicate
    /// score the rollouts (the oracle borrows the real one mutably); the planner's sampling
    /// is seeded by `planner_seed`, so an episode is the same every time.
    pub fn new(
        judge: &'j PegInHoleSim,
        config: &CemConfig,
        planner_seed: u64,
        safety_margin: f32,
    ) -> Result<Self> {
        let spec = judge.spec();
        let planner = CemPlanner::new(
            CemConfig {
                seed: planner_seed,
                ..config.clone()
            },
            &spec.action_low,
            &spec.action_high,
        )?;
        Ok(OraclePlanner {
            planner,
            judge,
            horizon: config.horizon,
            safety_margin,
            noise: None,
            planner_seed,
        })
    }

    /// The same planner seeing every predicted state with an error of `kind` and RMS `sd`
    /// su per coordinate ([`StateNoise`]; a field's state length scale `length` su); 0 is
    /// the exact oracle. The draws are seeded by the planner's seed, so an episode is
    /// still the same every time.
    pub fn with_noise(mut self, kind: NoiseKind, sd: f32, length: f32) -> Result<Self> {
        if !(sd.is_finite() && sd >= 0.0) {
            bail!("the oracle's noise: {sd} is not a standard deviation ≥ 0 (su)");
        }
        if !(length.is_finite() && length > 0.0) {
            bail!("the oracle's noise field: {length} is not a length scale > 0 (su)");
        }
        let seed = self.planner_seed ^ NOISE_STREAM;
        self.noise = (sd > 0.0).then(|| StateNoise::new(kind, sd, length, seed));
        Ok(self)
    }

    /// Plans from `state`, the state `sim` is in, and leaves the scene where it was.
    pub fn act(&mut self, sim: &mut PegInHoleSim, state: &[f32]) -> Result<[f32; ACTION_DIM]> {
        let steps = sim.steps_taken();
        let mut oracle = SimOracle::new(sim, self.horizon)?;
        if let Some(noise) = self.noise.as_mut() {
            oracle = oracle.with_noise(noise);
        }
        let objective = EnvObjective::new(self.judge, steps, self.safety_margin, 0.0);
        let mut action = [0.0f32; ACTION_DIM];
        action.copy_from_slice(
            self.planner
                .act(&mut oracle, state, objective)
                .with_context(|| format!("planning step {} with the oracle", steps + 1))?,
        );
        oracle.finish()?;
        Ok(action)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use transam_sim::{SimConfig, run_episode};

    fn sim(phi: f64) -> PegInHoleSim {
        PegInHoleSim::new(SimConfig::default(), phi).unwrap()
    }

    #[test]
    fn the_oracle_predicts_what_the_simulator_does() {
        let mut env = sim(0.3);
        env.reset(3).unwrap();
        let state = env.state().to_vec();
        let actions: [[f32; 3]; 3] = [[0.0, -1.0, 0.0], [0.4, -0.2, 0.3], [-1.0, 0.5, -0.1]];
        // What each row's two steps give on the real scene, one row at a time.
        let mut truth = Vec::new();
        for a in &actions {
            let start = env.snapshot().unwrap();
            let mut row = env.step(a).unwrap().state;
            row.extend(env.step(a).unwrap().state);
            truth.push(row);
            env.restore(&start).unwrap();
        }
        let mut oracle = SimOracle::new(&mut env, 2).unwrap();
        let states: Vec<f32> = state.iter().copied().cycle().take(3 * STATE_DIM).collect();
        let flat: Vec<f32> = actions.iter().flatten().copied().collect();
        let mut first = vec![0.0; 3 * STATE_DIM];
        oracle
            .predict(Batch::mean(&states, &flat), &mut first)
            .unwrap();
        let mut second = vec![0.0; 3 * STATE_DIM];
        oracle
            .predict(Batch::mean(&first, &flat), &mut second)
            .unwrap();
        oracle.finish().unwrap();
        for (r, row) in truth.iter().enumerate() {
            assert_eq!(
                &first[r * STATE_DIM..(r + 1) * STATE_DIM],
                &row[..STATE_DIM]
            );
            assert_eq!(
                &second[r * STATE_DIM..(r + 1) * STATE_DIM],
                &row[STATE_DIM..]
            );
        }
        // The real scene is where it was before planning.
        assert_eq!(env.state().as_slice(), state.as_slice());
        assert_eq!(env.steps_taken(), 0);
    }

    /// The noisy oracle predicts the exact oracle's states plus an error of the given RMS,
    /// the same for the same seed, and still leaves the scene where it was. A field's
    /// error is the same every time the same (state, action) is asked; fresh noise is not.
    #[test]
    fn the_noisy_oracle_adds_seeded_error_of_its_rms_to_the_exact_prediction() {
        let mut env = sim(0.3);
        env.reset(3).unwrap();
        let state = env.state().to_vec();
        let rows = 40;
        let states: Vec<f32> = state
            .iter()
            .copied()
            .cycle()
            .take(rows * STATE_DIM)
            .collect();
        // Seven distinct actions, each asked several times.
        let actions: Vec<f32> = (0..rows)
            .flat_map(|r| {
                let v = ((r % 7) as f32 - 3.0) / 3.0;
                [v, -0.5 * v, 0.25 * v]
            })
            .collect();
        let predict = |env: &mut PegInHoleSim, noise: Option<(NoiseKind, u64)>| {
            let mut noise =
                noise.map(|(kind, seed)| StateNoise::new(kind, 0.01, FIELD_LENGTH, seed));
            let mut oracle = SimOracle::new(env, 1).unwrap();
            if let Some(noise) = noise.as_mut() {
                oracle = oracle.with_noise(noise);
            }
            let mut next = vec![0.0; rows * STATE_DIM];
            oracle
                .predict(Batch::mean(&states, &actions), &mut next)
                .unwrap();
            oracle.finish().unwrap();
            next
        };
        let exact = predict(&mut env, None);
        let same_row = |x: &[f32], a: usize, b: usize| {
            x[a * STATE_DIM..(a + 1) * STATE_DIM] == x[b * STATE_DIM..(b + 1) * STATE_DIM]
        };
        assert!(
            same_row(&exact, 0, 7),
            "the same action from the same scene"
        );
        for kind in [NoiseKind::Fresh, NoiseKind::Field] {
            let noisy = predict(&mut env, Some((kind, 5)));
            assert_eq!(noisy, predict(&mut env, Some((kind, 5))), "{kind:?}");
            assert_ne!(noisy, predict(&mut env, Some((kind, 6))), "{kind:?}");
            assert_eq!(same_row(&noisy, 0, 7), kind == NoiseKind::Field);
            let n = exact.len() as f64;
            let diffs: Vec<f64> = noisy
                .iter()
                .zip(&exact)
                .map(|(a, b)| f64::from(a - b))
                .collect();
            let rms = (diffs.iter().map(|d| d * d).sum::<f64>() / n).sqrt();
            if kind == NoiseKind::Fresh {
                // 320 independent draws: the RMS is within ±12 % (3 SE) of 0.01.
                assert!((0.0088..0.0112).contains(&rms), "rms {rms}");
            } else {
                // 7 distinct inputs × 8 coordinates of one field sample: its scale, loosely.
                assert!((0.003..0.03).contains(&rms), "rms {rms}");
            }
        }
        assert_eq!(env.state().as_slice(), state.as_slice());
        let judge = sim(0.3);
        let config = CemConfig::default();
        for bad in [-0.01, f32::NAN, f32::INFINITY] {
            let planner = OraclePlanner::new(&judge, &config, 1, 0.0).unwrap();
            assert!(
                planner
                    .with_noise(NoiseKind::Fresh, bad, FIELD_LENGTH)
                    .is_err(),
                "{bad}"
            );
        }
    }

    #[test]
    fn an_oracle_episode_is_the_same_every_time() {
        let config = CemConfig {
            samples: 24,
            elites: 6,
            iterations: 2,
            ..CemConfig::default()
        };
        let run = || {
            let mut env = sim(-0.3);
            let judge = sim(-0.3);
            let mut planner = OraclePlanner::new(&judge, &config, 9, 0.0).unwrap();
            let e = run_episode(&mut env, 2, |sim, s| planner.act(sim, s)).unwrap();
            (
                e.steps,
                format!("{:?}", e.termination),
                e.min_distance.to_bits(),
            )
        };
        let a = run();
        assert!(a.0 >= 1);
        assert_eq!(a, run());
    }
}
