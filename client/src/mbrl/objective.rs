//! The planner's objective on a driver: its reward (less the soft safety barrier, when
//! on) and its termination predicate.

use transam_env::Environment;
use transam_planner::Objective;

use super::config::BARRIER_LEVELS;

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
