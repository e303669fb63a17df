//! What the planner maximises: [`Objective`] and the [`Terminating`] adapter.

/// What the planner maximises: the reward of imagined transitions and, optionally, where
/// they would end the episode. A closure with the signature of
/// `Environment::reward_batch` is an objective that never ends a trajectory;
/// [`Terminating`] adds a termination predicate.
pub trait Objective {
    /// Scores `n` transitions (row-major); `out` has one entry per row.
    fn reward(&mut self, states: &[f32], actions: &[f32], next_states: &[f32], out: &mut [f32]);
    /// Marks the rows whose transition would end the episode: `ends[r] = Some(charge)`
    /// adds `charge` to the row's return and ends it; `None` goes on. `step` is the
    /// 0-based horizon step of these transitions. `ends` arrives filled with `None`.
    fn ends(
        &mut self,
        _states: &[f32],
        _actions: &[f32],
        _next_states: &[f32],
        _step: usize,
        _ends: &mut [Option<f32>],
    ) -> Result<(), String> {
        Ok(())
    }
}

impl<F> Objective for F
where
    F: FnMut(&[f32], &[f32], &[f32], &mut [f32]),
{
    fn reward(&mut self, states: &[f32], actions: &[f32], next_states: &[f32], out: &mut [f32]) {
        self(states, actions, next_states, out)
    }
}

/// A reward closure plus a termination predicate `ends(states, actions, next_states, step,
/// ends) -> Result<(), String>` (see [`Objective::ends`]).
pub struct Terminating<R, T> {
    pub reward: R,
    pub ends: T,
}

impl<R, T> Objective for Terminating<R, T>
where
    R: FnMut(&[f32], &[f32], &[f32], &mut [f32]),
    T: FnMut(&[f32], &[f32], &[f32], usize, &mut [Option<f32>]) -> Result<(), String>,
{
    fn reward(&mut self, states: &[f32], actions: &[f32], next_states: &[f32], out: &mut [f32]) {
        (self.reward)(states, actions, next_states, out)
    }
    fn ends(
        &mut self,
        states: &[f32],
        actions: &[f32],
        next_states: &[f32],
        step: usize,
        ends: &mut [Option<f32>],
    ) -> Result<(), String> {
        (self.ends)(states, actions, next_states, step, ends)
    }
}
