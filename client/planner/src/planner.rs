//! [`CemPlanner`]: the cross-entropy method over action sequences, rolled out through
//! the model (the algorithm is the crate documentation's).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::Dynamics;
use transam_models::dynamics::Batch;

use crate::config::{CemConfig, PlannerError, Propagation};
use crate::kernels::{fill_tiled, truncated_standard_normal};
use crate::objective::Objective;

/// CEM model-predictive controller. See the crate documentation for the algorithm.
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
    // Population, step-major (horizon × samples × A: step h of every sequence in one
    // block, which is the batch's action block as it stands when there is one particle),
    // returns and ranking (samples).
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
        Ok(CemPlanner {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            action_low: action_low.to_vec(),
            action_high: action_high.to_vec(),
            initial_var,
            last_plan: warm_start.clone(),
            action: midpoint.clone(),
            warm_start,
            midpoint,
            mean: vec![0.0; ha],
            var: vec![0.0; ha],
            std: vec![0.0; ha],
            elite_mean: vec![0.0; ha],
            elite_var: vec![0.0; ha],
            low_tiled,
            high_tiled,
            population: vec![0.0; config.samples * ha],
            returns: vec![0.0; config.samples],
            order: Vec::with_capacity(config.samples),
            states: Vec::new(),
            next_states: Vec::new(),
            step_actions: if config.particles > 1 {
                vec![0.0; config.samples * config.particles * a]
            } else {
                Vec::new()
            },
            members: vec![0; config.samples * config.particles],
            rewards: vec![0.0; config.samples * config.particles],
            ends: vec![None; config.samples * config.particles],
            alive: vec![true; config.samples * config.particles],
            live: LiveRows::default(),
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

    /// Forgets the warm start: the next `act` starts from the bounds' midpoint. Call at the
    /// start of every episode. The RNG stream continues (use [`CemPlanner::reseed`] to
    /// restart it).
    pub fn reset(&mut self) {
        fill_tiled(&mut self.warm_start, &self.midpoint);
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

        let CemConfig {
            horizon,
            samples,
            elites,
            iterations,
            alpha,
            particles,
            propagation,
            ..
        } = self.config;
        let ha = horizon * a;
        let rows = samples * particles;
        // Every row adds into its sequence's running sum (the order of additions every
        // recorded run was made with).
        let per_slot = particles;
        // Row r's sequence without an integer division per row in the common case.
        let slot_of = |r: usize| if per_slot == 1 { r } else { r / per_slot };
        // Grows only on the first call (or for a model with a larger state dimension).
        self.states.resize(rows * d, 0.0);
        self.next_states.resize(rows * d, 0.0);

        // Rollouts that have ended are left out of later predictions when the model's rows
        // are independent (then no bit of the others' changes).
        let compact = model.rows_independent();
        self.mean.copy_from_slice(&self.warm_start);
        fill_tiled(&mut self.var, &self.initial_var);

        for iteration in 0..iterations {
            self.sample_population(a);
            if ensemble > 1 && propagation == Propagation::TsInf {
                self.draw_members(ensemble as u32);
            }

            // Roll every (sequence, particle) row out over the horizon.
            fill_tiled(&mut self.states, state);
            self.returns.fill(0.0);
            self.alive.fill(true);
            for h in 0..horizon {
                if ensemble > 1 && propagation == Propagation::Ts1 {
                    self.draw_members(ensemble as u32);
                }
                // Step h of every sequence, one row each (step-major population), or
                // repeated for each of its particles.
                let step = &self.population[h * samples * a..(h + 1) * samples * a];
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
                    &self.step_actions
                };
                let members: &[u32] = if ensemble > 1 { &self.members } else { &[] };
                let live = &mut self.live;
                live.rows.clear();
                if compact {
                    live.rows.extend((0..rows).filter(|&r| self.alive[r]));
                }
                if !compact || live.rows.len() == rows {
                    model.predict(
                        Batch::new(&self.states, step_actions, members),
                        &mut self.next_states,
                    )?;
                } else if !live.rows.is_empty() {
                    // Near contact many sampled sequences end early; predicting only
                    // the running rows saves their share of the horizon's products.
                    let n = live.rows.len();
                    live.states.clear();
                    live.actions.clear();
                    live.members.clear();
                    for &r in &live.rows {
                        live.states
                            .extend_from_slice(&self.states[r * d..(r + 1) * d]);
                        live.actions
                            .extend_from_slice(&step_actions[r * a..(r + 1) * a]);
                        if !members.is_empty() {
                            live.members.push(members[r]);
                        }
                    }
                    live.next_states.resize(n * d, 0.0);
                    model.predict(
                        Batch::new(&live.states, &live.actions, &live.members),
                        &mut live.next_states,
                    )?;
                    for (i, &r) in live.rows.iter().enumerate() {
                        self.next_states[r * d..(r + 1) * d]
                            .copy_from_slice(&live.next_states[i * d..(i + 1) * d]);
                    }
                }
                // Ended rows stay where they ended (finite), so the model never sees a
                // diverged state.
                for r in 0..rows {
                    let alive = self.alive[r];
                    let next = &self.next_states[r * d..(r + 1) * d];
                    if !alive || !next.iter().all(|v| v.is_finite()) {
                        self.next_states[r * d..(r + 1) * d]
                            .copy_from_slice(&self.states[r * d..(r + 1) * d]);
                        if alive {
                            self.alive[r] = false;
                            self.returns[slot_of(r)] = f32::NEG_INFINITY;
                        }
                    }
                }
                objective.reward(
                    &self.states,
                    step_actions,
                    &self.next_states,
                    &mut self.rewards,
                );
                self.ends.fill(None);
                objective
                    .ends(
                        &self.states,
                        step_actions,
                        &self.next_states,
                        h,
                        &mut self.ends,
                    )
                    .map_err(PlannerError::Termination)?;
                let acc = &mut self.returns;
                for r in 0..rows {
                    if !self.alive[r] {
                        continue;
                    }
                    let rew = self.rewards[r];
                    if !rew.is_finite() {
                        // −∞ absorbs every later finite reward; +∞ is never added.
                        self.alive[r] = false;
                        acc[slot_of(r)] = f32::NEG_INFINITY;
                        continue;
                    }
                    acc[slot_of(r)] += rew;
                    if let Some(charge) = self.ends[r] {
                        if !charge.is_finite() {
                            return Err(PlannerError::Termination(format!(
                                "charged {charge} for ending row {r} at horizon step {h}; \
                                 a charge must be finite"
                            )));
                        }
                        acc[slot_of(r)] += charge;
                        self.alive[r] = false;
                    }
                }
                std::mem::swap(&mut self.states, &mut self.next_states);
            }
            debug_assert_eq!(samples * per_slot, rows);
            let inv_particles = 1.0 / particles as f32;
            let mut finite_count = 0usize;
            for ret in self.returns.iter_mut() {
                *ret = if ret.is_finite() {
                    finite_count += 1;
                    *ret * inv_particles
                } else {
                    f32::NEG_INFINITY
                };
            }
            if finite_count == 0 {
                return Err(PlannerError::NoFiniteReturn { iteration, samples });
            }

            self.select_elites(elites);
            self.refit(elites, alpha);
        }

        self.last_plan.copy_from_slice(&self.mean);
        for (j, x) in self.last_plan.iter_mut().enumerate() {
            // The mean is a convex combination of in-bound samples; clip against rounding.
            *x = x.clamp(self.action_low[j % a], self.action_high[j % a]);
        }
        self.action.copy_from_slice(&self.last_plan[..a]);
        // Warm start: shift by one step, fill the last step with the midpoint.
        self.warm_start[..ha - a].copy_from_slice(&self.last_plan[a..]);
        self.warm_start[ha - a..].copy_from_slice(&self.midpoint);
        Ok(&self.action)
    }

    /// Draws the population from the current mean and (bound-capped) variance, sequence
    /// by sequence (the RNG's order), into the step-major layout.
    fn sample_population(&mut self, a: usize) {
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

    /// One uniformly drawn member per rollout row.
    fn draw_members(&mut self, ensemble: u32) {
        for m in &mut self.members {
            *m = self.rng.random_range(0..ensemble);
        }
    }

    /// Puts the indices of the `elites` best returns first in `order` (any order among
    /// themselves; deterministic).
    fn select_elites(&mut self, elites: usize) {
        self.order.clear();
        self.order.extend(0..self.returns.len() as u32);
        let returns = &self.returns;
        if elites < self.order.len() {
            self.order.select_nth_unstable_by(elites - 1, |&x, &y| {
                returns[y as usize].total_cmp(&returns[x as usize])
            });
        }
    }

    /// Refits mean and variance to the elites, with momentum.
    fn refit(&mut self, elites: usize, alpha: f32) {
        let ha = self.mean.len();
        let a = self.action_dim();
        let samples = self.config.samples;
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
