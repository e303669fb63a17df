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

use anyhow::{Context, Result};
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
        })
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
            if !last {
                self.rows[r] = Some(self.sim.snapshot().map_err(oracle_error)?);
            }
        }
        Ok(())
    }
}

/// The planner over a [`SimOracle`]: the action for the scene a simulator is in now.
/// An episode is [`transam_sim::run_episode`] with [`OraclePlanner::act`] as its policy.
pub struct OraclePlanner<'j> {
    planner: CemPlanner,
    judge: &'j PegInHoleSim,
    horizon: usize,
}

impl<'j> OraclePlanner<'j> {
    /// `judge` is a simulator of the same instance whose reward and termination predicate
    /// score the rollouts (the oracle borrows the real one mutably); the planner's sampling
    /// is seeded by `planner_seed`, so an episode is the same every time.
    pub fn new(judge: &'j PegInHoleSim, config: &CemConfig, planner_seed: u64) -> Result<Self> {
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
        })
    }

    /// Plans from `state`, the state `sim` is in, and leaves the scene where it was.
    pub fn act(&mut self, sim: &mut PegInHoleSim, state: &[f32]) -> Result<[f32; ACTION_DIM]> {
        let steps = sim.steps_taken();
        let mut oracle = SimOracle::new(sim, self.horizon)?;
        let objective = EnvObjective::new(self.judge, steps, 0.0);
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
            let mut planner = OraclePlanner::new(&judge, &config, 9).unwrap();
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
