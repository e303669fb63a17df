//! [`CemPlanner`]: a sampling trajectory optimiser (CEM, iCEM or MPPI) over action
//! sequences, every one rolled out through the model by one shared path (the algorithms
//! are the crate documentation's).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use transam_models::Dynamics;
use transam_models::dynamics::Batch;

use crate::config::{CemConfig, IcemConfig, MppiConfig, Optimizer, PlannerError, Propagation};
use crate::kernels::{ColoredNoise, fill_tiled, truncated_standard_normal};
use crate::objective::Objective;

/// Model-predictive controller over a sampling trajectory optimiser (CEM by default; see
/// [`CemConfig::optimizer`]). See the crate documentation for the algorithms.
#[derive(Debug, Clone)]
pub struct CemPlanner {
    config: CemConfig,
    action_low: Vec<f32>,
    action_high: Vec<f32>,
    midpoint: Vec<f32>,
    initial_var: Vec<f32>,
    rng: ChaCha8Rng,
    /// Warm-start mean of the next `act` (horizon × A).
    warm_start: Vec<f32>,
    /// The mean sequence the last `act` settled on (horizon × A), before the shift.
    last_plan: Vec<f32>,
    /// First action of `last_plan` (A).
    action: Vec<f32>,
    // Distribution and elite statistics (horizon × A each).
    mean: Vec<f32>,
    var: Vec<f32>,
    std: Vec<f32>,
    elite_mean: Vec<f32>,
    elite_var: Vec<f32>,
    /// The action bounds tiled over the horizon (horizon × A), so that sampling indexes
    /// them directly.
    low_tiled: Vec<f32>,
    high_tiled: Vec<f32>,
    // Population, step-major (horizon × n × A for the n sequences of this iteration: step
    // h of every sequence in one block, which is the batch's action block as it stands
    // when there is one particle), returns and ranking (n). Sized for the largest n.
    population: Vec<f32>,
    returns: Vec<f32>,
    order: Vec<u32>,
    // Rollout rows: row `s · particles + p` is particle p of sequence s.
    states: Vec<f32>,
    next_states: Vec<f32>,
    /// Step actions repeated per particle (rows × A); unused with one particle.
    step_actions: Vec<f32>,
    members: Vec<u32>,
    rewards: Vec<f32>,
    ends: Vec<Option<f32>>,
    /// Rows still running (not ended by the predicate or a non-finite prediction).
    alive: Vec<bool>,
    /// The running rows gathered for one prediction when some have ended: an ended row's
    /// prediction is never used, and each row's prediction is computed on its own (no
    /// batch statistic), so leaving ended rows out changes no bit of the others'.
    live: LiveRows,
    /// iCEM's colored-noise generator over the horizon, and one series of it.
    noise: ColoredNoise,
    series: Vec<f32>,
    /// iCEM's elites of the last iteration (num_elites × horizon × A, sequence-major),
    /// carried into the next iteration and, shifted, into the next `act`.
    elite_store: Vec<f32>,
    elites_stored: bool,
    /// A permutation of the stored elites' indices, to draw the kept ones.
    perm: Vec<u32>,
    /// The action the last `act` returned (the midpoint after `reset`): MPPI smooths
    /// its first step towards it.
    past_action: Vec<f32>,
    /// MPPI's unclipped previous step of the sequence being drawn (A).
    chain: Vec<f32>,
}

/// Scratch of the compacted prediction over the running rows (see `CemPlanner::live`).
#[derive(Debug, Clone, Default)]
struct LiveRows {
    rows: Vec<usize>,
    states: Vec<f32>,
    actions: Vec<f32>,
    members: Vec<u32>,
    next_states: Vec<f32>,
}

impl CemPlanner {
    /// A planner for actions bounded by `action_low ≤ a ≤ action_high` (per dimension).
    pub fn new(
        config: CemConfig,
        action_low: &[f32],
        action_high: &[f32],
    ) -> Result<Self, PlannerError> {
        config.validate()?;
        if action_low.is_empty() {
            return Err(PlannerError::config(
                "action_low",
                "needs at least one action dimension",
            ));
        }
        if action_high.len() != action_low.len() {
            return Err(PlannerError::DimMismatch {
                what: "action_high length".into(),
                got: action_high.len(),
                expected_from: "action_low length".into(),
                expected: action_low.len(),
            });
        }
        for (i, (&lo, &hi)) in action_low.iter().zip(action_high).enumerate() {
            if !lo.is_finite() {
                return Err(PlannerError::config(
                    &format!("action_low[{i}]"),
                    format!("{lo} is not finite"),
                ));
            }
            if !hi.is_finite() {
                return Err(PlannerError::config(
                    &format!("action_high[{i}]"),
                    format!("{hi} is not finite"),
                ));
            }
            if lo >= hi {
                return Err(PlannerError::config(
                    &format!("action_low[{i}]"),
                    format!("must be below action_high[{i}], got {lo} ≥ {hi}"),
                ));
            }
        }
        let a = action_low.len();
        let ha = config.horizon * a;
        let midpoint: Vec<f32> = action_low
            .iter()
            .zip(action_high)
            .map(|(&lo, &hi)| 0.5 * (lo + hi))
            .collect();
        let initial_var = action_low
            .iter()
            .zip(action_high)
            .map(|(&lo, &hi)| (hi - lo) * (hi - lo) / 16.0)
            .collect();
        let warm_start: Vec<f32> = midpoint.iter().copied().cycle().take(ha).collect();
        let low_tiled = action_low.iter().copied().cycle().take(ha).collect();
        let high_tiled = action_high.iter().copied().cycle().take(ha).collect();
        let sequences = config.max_sequences();
        let rows = sequences * config.particles;
        // Only iCEM draws from the colored noise and stores elites.
        let (exponent, elites) = match config.optimizer {
            Optimizer::Icem(c) => (c.colored_noise_exponent, c.num_elites()),
            _ => (0.0, 0),
        };
        let noise = ColoredNoise::new(config.horizon, exponent);
        Ok(CemPlanner {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            action_low: action_low.to_vec(),
            action_high: action_high.to_vec(),
            initial_var,
            last_plan: warm_start.clone(),
            action: midpoint.clone(),
            past_action: midpoint.clone(),
            warm_start,
            midpoint,
            mean: vec![0.0; ha],
            var: vec![0.0; ha],
            std: vec![0.0; ha],
            elite_mean: vec![0.0; ha],
            elite_var: vec![0.0; ha],
            low_tiled,
            high_tiled,
            population: vec![0.0; sequences * ha],
            returns: vec![0.0; sequences],
            order: Vec::with_capacity(sequences),
            states: Vec::new(),
            next_states: Vec::new(),
            step_actions: if config.particles > 1 {
                vec![0.0; rows * a]
            } else {
                Vec::new()
            },
            members: vec![0; rows],
            rewards: vec![0.0; rows],
            ends: vec![None; rows],
            alive: vec![true; rows],
            live: LiveRows::default(),
            noise,
            series: vec![0.0; config.horizon],
            elite_store: vec![0.0; elites * ha],
            elites_stored: false,
            perm: Vec::with_capacity(elites),
            chain: vec![0.0; a],
            config,
        })
    }

    /// The configuration the planner runs with.
    pub fn config(&self) -> &CemConfig {
        &self.config
    }

    /// Dimension of the actions it plans.
    pub fn action_dim(&self) -> usize {
        self.action_low.len()
    }

    /// Forgets the warm start: the next `act` starts from the bounds' midpoint, without
    /// iCEM's carried elites, MPPI smoothing towards the midpoint. Call at the start of
    /// every episode. The RNG stream continues (use [`CemPlanner::reseed`] to restart it).
    pub fn reset(&mut self) {
        fill_tiled(&mut self.warm_start, &self.midpoint);
        self.elites_stored = false;
        self.past_action.copy_from_slice(&self.midpoint);
    }

    /// Restarts the sampling RNG from `seed`.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// The mean the next `act` starts from (horizon × A, row-major by step).
    pub fn warm_start(&self) -> &[f32] {
        &self.warm_start
    }

    /// The whole action sequence the last `act` planned (horizon × A); its first step is
    /// the action `act` returned.
    pub fn last_plan(&self) -> &[f32] {
        &self.last_plan
    }

    /// Plans from `state` over `model` and returns the first action of the plan.
    ///
    /// `objective` scores imagined transitions and may end them (see [`Objective`]); a
    /// closure `reward(states, actions, next_states, out)` — the signature of
    /// `transam_env::Environment::reward_batch` — is one.
    pub fn act<M, O>(
        &mut self,
        model: &mut M,
        state: &[f32],
        mut objective: O,
    ) -> Result<&[f32], PlannerError>
    where
        M: Dynamics + ?Sized,
        O: Objective,
    {
        let d = model.state_dim();
        let a = self.action_dim();
        if model.action_dim() != a {
            return Err(PlannerError::DimMismatch {
                what: "model action dim".into(),
                got: model.action_dim(),
                expected_from: "the action bounds' length".into(),
                expected: a,
            });
        }
        if state.len() != d {
            return Err(PlannerError::DimMismatch {
                what: "state length".into(),
                got: state.len(),
                expected_from: "model state dim".into(),
                expected: d,
            });
        }
        if let Some(index) = state.iter().position(|v| !v.is_finite()) {
            return Err(PlannerError::NonFiniteState { index });
        }
        let ensemble = model.ensemble_size();
        if ensemble == 0 || u32::try_from(ensemble).is_err() {
            return Err(PlannerError::config(
                "model ensemble size",
                format!("must be between 1 and {}, got {ensemble}", u32::MAX),
            ));
        }

        let rows = self.config.max_sequences() * self.config.particles;
        // Grows only on the first call (or for a model with a larger state dimension).
        self.states.resize(rows * d, 0.0);
        self.next_states.resize(rows * d, 0.0);

        let optimizer = self.config.optimizer;
        self.mean.copy_from_slice(&self.warm_start);
        match optimizer {
            Optimizer::Mppi(c) => self.var.fill(c.sigma * c.sigma),
            _ => fill_tiled(&mut self.var, &self.initial_var),
        }
        for iteration in 0..self.config.optimizer_iterations() {
            let n = match optimizer {
                Optimizer::Cem => {
                    self.sample_population(a);
                    self.config.samples
                }
                Optimizer::Icem(c) => self.sample_icem(&c, iteration, a),
                Optimizer::Mppi(c) => self.sample_mppi(&c, a),
            };
            self.roll_out(model, state, &mut objective, n, iteration)?;
            match optimizer {
                Optimizer::Cem => {
                    let (elites, alpha) = (self.config.elites, self.config.alpha);
                    self.select_elites(elites, n);
                    self.refit(elites, alpha, n);
                }
                Optimizer::Icem(c) => {
                    let elites = c.num_elites();
                    self.select_elites(elites, n);
                    self.refit(elites, c.alpha, n);
                    self.store_elites(elites, n);
                }
                Optimizer::Mppi(c) => self.weigh(c.gamma, n),
            }
        }

        self.last_plan.copy_from_slice(&self.mean);
        for (j, x) in self.last_plan.iter_mut().enumerate() {
            // The mean is a convex combination of in-bound samples; clip against rounding.
            *x = x.clamp(self.action_low[j % a], self.action_high[j % a]);
        }
        self.action.copy_from_slice(&self.last_plan[..a]);
        self.past_action.copy_from_slice(&self.action);
        // Warm start: shift by one step, fill the last step with the midpoint (MPPI, as
        // mbrl-lib's, repeats its last step instead).
        let ha = self.mean.len();
        self.warm_start[..ha - a].copy_from_slice(&self.last_plan[a..]);
        if let Optimizer::Mppi(_) = optimizer {
            self.warm_start[ha - a..].copy_from_slice(&self.last_plan[ha - a..]);
        } else {
            self.warm_start[ha - a..].copy_from_slice(&self.midpoint);
        }
        Ok(&self.action)
    }

    /// Rolls the `n` sequences of the population out from `state`, `particles` rows each,
    /// into `returns[..n]`: one batched prediction per horizon step, the objective's
    /// reward and ends (the rollout path of every optimiser).
    fn roll_out<M, O>(
        &mut self,
        model: &mut M,
        state: &[f32],
        objective: &mut O,
        n: usize,
        iteration: usize,
    ) -> Result<(), PlannerError>
    where
        M: Dynamics + ?Sized,
        O: Objective,
    {
        let d = state.len();
        let a = self.action_dim();
        let ensemble = model.ensemble_size();
        let CemConfig {
            horizon,
            particles,
            propagation,
            ..
        } = self.config;
        let rows = n * particles;
        // Every row adds into its sequence's running sum (the order of additions every
        // recorded run was made with).
        let per_slot = particles;
        // Row r's sequence without an integer division per row in the common case.
        let slot_of = |r: usize| if per_slot == 1 { r } else { r / per_slot };
        // Rollouts that have ended are left out of later predictions when the model's rows
        // are independent (then no bit of the others' changes).
        let compact = model.rows_independent();

        if ensemble > 1 && propagation == Propagation::TsInf {
            self.draw_members(ensemble as u32, rows);
        }
        let states = &mut self.states[..rows * d];
        fill_tiled(states, state);
        self.returns[..n].fill(0.0);
        self.alive[..rows].fill(true);
        for h in 0..horizon {
            if ensemble > 1 && propagation == Propagation::Ts1 {
                self.draw_members(ensemble as u32, rows);
            }
            let states = &mut self.states[..rows * d];
            let next_states = &mut self.next_states[..rows * d];
            // Step h of every sequence, one row each (step-major population), or
            // repeated for each of its particles.
            let step = &self.population[h * n * a..(h + 1) * n * a];
            let step_actions: &[f32] = if particles == 1 {
                step
            } else {
                for (src, dst) in step
                    .chunks_exact(a)
                    .zip(self.step_actions.chunks_exact_mut(particles * a))
                {
                    for row in dst.chunks_exact_mut(a) {
                        row.copy_from_slice(src);
                    }
                }
                &self.step_actions[..rows * a]
            };
            let members: &[u32] = if ensemble > 1 {
                &self.members[..rows]
            } else {
                &[]
            };
            let alive = &mut self.alive[..rows];
            let live = &mut self.live;
            live.rows.clear();
            if compact {
                live.rows.extend((0..rows).filter(|&r| alive[r]));
            }
            if !compact || live.rows.len() == rows {
                model.predict(Batch::new(states, step_actions, members), next_states)?;
            } else if !live.rows.is_empty() {
                // Near contact many sampled sequences end early; predicting only
                // the running rows saves their share of the horizon's products.
                let count = live.rows.len();
                live.states.clear();
                live.actions.clear();
                live.members.clear();
                for &r in &live.rows {
                    live.states.extend_from_slice(&states[r * d..(r + 1) * d]);
                    live.actions
                        .extend_from_slice(&step_actions[r * a..(r + 1) * a]);
                    if !members.is_empty() {
                        live.members.push(members[r]);
                    }
                }
                live.next_states.resize(count * d, 0.0);
                model.predict(
                    Batch::new(&live.states, &live.actions, &live.members),
                    &mut live.next_states,
                )?;
                for (i, &r) in live.rows.iter().enumerate() {
                    next_states[r * d..(r + 1) * d]
                        .copy_from_slice(&live.next_states[i * d..(i + 1) * d]);
                }
            }
            // Ended rows stay where they ended (finite), so the model never sees a
            // diverged state.
            let acc = &mut self.returns[..n];
            for r in 0..rows {
                let running = alive[r];
                let next = &next_states[r * d..(r + 1) * d];
                if !running || !next.iter().all(|v| v.is_finite()) {
                    next_states[r * d..(r + 1) * d].copy_from_slice(&states[r * d..(r + 1) * d]);
                    if running {
                        alive[r] = false;
                        acc[slot_of(r)] = f32::NEG_INFINITY;
                    }
                }
            }
            let rewards = &mut self.rewards[..rows];
            objective.reward(states, step_actions, next_states, rewards);
            let ends = &mut self.ends[..rows];
            ends.fill(None);
            objective
                .ends(states, step_actions, next_states, h, ends)
                .map_err(PlannerError::Termination)?;
            for r in 0..rows {
                if !alive[r] {
                    continue;
                }
                let rew = rewards[r];
                if !rew.is_finite() {
                    // −∞ absorbs every later finite reward; +∞ is never added.
                    alive[r] = false;
                    acc[slot_of(r)] = f32::NEG_INFINITY;
                    continue;
                }
                acc[slot_of(r)] += rew;
                if let Some(charge) = ends[r] {
                    if !charge.is_finite() {
                        return Err(PlannerError::Termination(format!(
                            "charged {charge} for ending row {r} at horizon step {h}; \
                             a charge must be finite"
                        )));
                    }
                    acc[slot_of(r)] += charge;
                    alive[r] = false;
                }
            }
            std::mem::swap(&mut self.states, &mut self.next_states);
        }
        let inv_particles = 1.0 / particles as f32;
        let mut finite_count = 0usize;
        for ret in self.returns[..n].iter_mut() {
            *ret = if ret.is_finite() {
                finite_count += 1;
                *ret * inv_particles
            } else {
                f32::NEG_INFINITY
            };
        }
        if finite_count == 0 {
            return Err(PlannerError::NoFiniteReturn {
                iteration,
                samples: n,
            });
        }
        Ok(())
    }

    /// The sampling deviation: the variance capped at `((mean − bound)/2)²` towards the
    /// nearer bound, so ±2σ stays inside (CEM's, and MPPI's with variance σ²).
    fn cap_std_to_bounds(&mut self) {
        for (((sd, &m), &v), (&lo, &hi)) in self
            .std
            .iter_mut()
            .zip(&self.mean)
            .zip(&self.var)
            .zip(self.low_tiled.iter().zip(&self.high_tiled))
        {
            let to_bound = ((m - lo).min(hi - m) * 0.5).max(0.0);
            *sd = v.min(to_bound * to_bound).max(0.0).sqrt();
        }
    }

    /// Draws the population from the current mean and (bound-capped) variance, sequence
    /// by sequence (the RNG's order), into the step-major layout.
    fn sample_population(&mut self, a: usize) {
        self.cap_std_to_bounds();
        let samples = self.config.samples;
        for s in 0..samples {
            let mut j = 0;
            for h in 0..self.config.horizon {
                let row = &mut self.population[(h * samples + s) * a..(h * samples + s + 1) * a];
                for x in row {
                    let z = truncated_standard_normal(&mut self.rng);
                    let (lo, hi) = (self.low_tiled[j], self.high_tiled[j]);
                    *x = (self.mean[j] + self.std[j] * z).clamp(lo, hi);
                    j += 1;
                }
            }
        }
    }

    /// iCEM's population of iteration `iteration`, returning its size: the decayed
    /// number of fresh sequences, mean + σ·(colored noise over the horizon, per action
    /// dimension) clipped to the bounds; then, once there are elites, a random
    /// `keep_elite_size` of them (shifted by one step, the new last step drawn around the
    /// mean, in the first iteration of an `act`), or the mean itself in the last
    /// iteration — mbrl-lib's `ICEMOptimizer.optimize`.
    fn sample_icem(&mut self, c: &IcemConfig, iteration: usize, a: usize) -> usize {
        let horizon = self.config.horizon;
        let ha = horizon * a;
        let fresh = c.decayed_population(iteration);
        let last = iteration + 1 == c.iterations && iteration > 0;
        let extra = match (self.elites_stored, last) {
            (false, _) => 0,
            (true, true) => 1,
            (true, false) => c.keep_elite_size(),
        };
        let n = fresh + extra;
        for (sd, &v) in self.std.iter_mut().zip(&self.var) {
            *sd = v.max(0.0).sqrt();
        }
        for s in 0..fresh {
            for k in 0..a {
                self.noise.fill(&mut self.rng, &mut self.series);
                for (h, &z) in self.series.iter().enumerate() {
                    let j = h * a + k;
                    let (lo, hi) = (self.low_tiled[j], self.high_tiled[j]);
                    self.population[(h * n + s) * a + k] =
                        (self.mean[j] + self.std[j] * z).clamp(lo, hi);
                }
            }
        }
        if extra == 0 {
            return n;
        }
        if last {
            for j in 0..ha {
                let (h, k) = (j / a, j % a);
                self.population[(h * n + fresh) * a + k] =
                    self.mean[j].clamp(self.low_tiled[j], self.high_tiled[j]);
            }
            return n;
        }
        // A uniformly random `extra` of the stored elites (partial Fisher–Yates).
        let stored = c.num_elites();
        self.perm.clear();
        self.perm.extend(0..stored as u32);
        for t in 0..extra {
            let pick = self.rng.random_range(t..stored);
            self.perm.swap(t, pick);
        }
        for t in 0..extra {
            let s = fresh + t;
            let e = self.perm[t] as usize;
            let elite = &self.elite_store[e * ha..(e + 1) * ha];
            let shift = usize::from(iteration == 0);
            for h in 0..horizon - shift {
                self.population[(h * n + s) * a..(h * n + s + 1) * a]
                    .copy_from_slice(&elite[(h + shift) * a..(h + shift + 1) * a]);
            }
            if shift == 1 {
                let h = horizon - 1;
                for k in 0..a {
                    let j = h * a + k;
                    let z: f32 = self.rng.sample(StandardNormal);
                    let (lo, hi) = (self.low_tiled[j], self.high_tiled[j]);
                    self.population[(h * n + s) * a + k] =
                        (self.mean[j] + self.std[j] * z).clamp(lo, hi);
                }
            }
        }
        n
    }

    /// Keeps the `elites` best sequences (first in `order`) for the next iteration.
    fn store_elites(&mut self, elites: usize, n: usize) {
        let a = self.action_dim();
        let ha = self.mean.len();
        for (t, &e) in self.order[..elites].iter().enumerate() {
            for h in 0..self.config.horizon {
                let src = (h * n + e as usize) * a;
                self.elite_store[t * ha + h * a..t * ha + (h + 1) * a]
                    .copy_from_slice(&self.population[src..src + a]);
            }
        }
        self.elites_stored = true;
    }

    /// MPPI's population: each step `beta · (mean + σ·z) + (1 − beta) · previous step`,
    /// the first smoothed towards the last action taken, z a truncated normal and σ
    /// capped towards the bounds, clipped to the bounds after the smoothing (mbrl-lib's
    /// `MPPIOptimizer.optimize`, whose σ product is overwritten before use in 0.2.0; here
    /// `sigma` scales the noise as documented).
    fn sample_mppi(&mut self, c: &MppiConfig, a: usize) -> usize {
        self.cap_std_to_bounds();
        let n = c.population;
        for s in 0..n {
            self.chain.copy_from_slice(&self.past_action);
            for h in 0..self.config.horizon {
                for k in 0..a {
                    let j = h * a + k;
                    let z = truncated_standard_normal(&mut self.rng);
                    let u =
                        c.beta * (self.mean[j] + self.std[j] * z) + (1.0 - c.beta) * self.chain[k];
                    self.chain[k] = u;
                    self.population[(h * n + s) * a + k] =
                        u.clamp(self.low_tiled[j], self.high_tiled[j]);
                }
            }
        }
        n
    }

    /// MPPI's update: the mean becomes the average of the `n` sequences weighted by
    /// `exp(gamma · (return − best))` (a sequence with a non-finite return weighs 0).
    fn weigh(&mut self, gamma: f32, n: usize) {
        let a = self.action_dim();
        let returns = &self.returns[..n];
        let best = returns
            .iter()
            .copied()
            .filter(|r| r.is_finite())
            .fold(f32::NEG_INFINITY, f32::max);
        self.elite_mean.fill(0.0);
        // The best sequence weighs 1, so the sum is at least 1 (mbrl-lib's + 1e-10 guard
        // is not needed).
        let mut norm = 0.0f32;
        for (s, &r) in returns.iter().enumerate() {
            if !r.is_finite() {
                continue;
            }
            let w = (gamma * (r - best)).exp();
            norm += w;
            for (h, acc) in self.elite_mean.chunks_exact_mut(a).enumerate() {
                let x = &self.population[(h * n + s) * a..(h * n + s + 1) * a];
                for (acc, &x) in acc.iter_mut().zip(x) {
                    *acc += w * x;
                }
            }
        }
        let inv = 1.0 / norm;
        for (m, &e) in self.mean.iter_mut().zip(&self.elite_mean) {
            *m = e * inv;
        }
    }

    /// One uniformly drawn member per rollout row (the first `rows`).
    fn draw_members(&mut self, ensemble: u32, rows: usize) {
        for m in &mut self.members[..rows] {
            *m = self.rng.random_range(0..ensemble);
        }
    }

    /// Puts the indices of the `elites` best of the `n` returns first in `order` (any
    /// order among themselves; deterministic).
    fn select_elites(&mut self, elites: usize, n: usize) {
        self.order.clear();
        self.order.extend(0..n as u32);
        let returns = &self.returns[..n];
        if elites < self.order.len() {
            self.order.select_nth_unstable_by(elites - 1, |&x, &y| {
                returns[y as usize].total_cmp(&returns[x as usize])
            });
        }
    }

    /// Refits mean and variance to the elites of the `n` sequences, with momentum.
    fn refit(&mut self, elites: usize, alpha: f32, n: usize) {
        let ha = self.mean.len();
        let a = self.action_dim();
        let samples = n;
        let inv = 1.0 / elites as f32;
        // Sequence e's step h is row h · samples + e of the population.
        let population = &self.population;
        let steps = |e: u32| {
            (0..self.config.horizon).map(move |h| {
                let r = h * samples + e as usize;
                &population[r * a..(r + 1) * a]
            })
        };
        self.elite_mean.fill(0.0);
        for &e in &self.order[..elites] {
            for (acc, x) in self.elite_mean.chunks_exact_mut(a).zip(steps(e)) {
                for (acc, &x) in acc.iter_mut().zip(x) {
                    *acc += x;
                }
            }
        }
        self.elite_mean.iter_mut().for_each(|m| *m *= inv);
        // Two-pass variance (population variance, as torch.var(unbiased=False)).
        self.elite_var.fill(0.0);
        for &e in &self.order[..elites] {
            for ((acc, x), m) in self
                .elite_var
                .chunks_exact_mut(a)
                .zip(steps(e))
                .zip(self.elite_mean.chunks_exact(a))
            {
                for ((acc, &x), &m) in acc.iter_mut().zip(x).zip(m) {
                    *acc += (x - m) * (x - m);
                }
            }
        }
        for j in 0..ha {
            self.mean[j] = alpha * self.mean[j] + (1.0 - alpha) * self.elite_mean[j];
            self.var[j] = alpha * self.var[j] + (1.0 - alpha) * self.elite_var[j] * inv;
        }
    }
}
