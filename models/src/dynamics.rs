//! The batched dynamics-model interface every model implements: learned ensembles, the
//! TRANS-AM aggregate, closures and simulators (paper footnote 2: a source is a black box).

use crate::ModelError;

/// A model of state-transition dynamics `S × A → S`, evaluated on many rows at once.
///
/// Rows are laid out row-major: `states` holds `n × state_dim()` values, `actions`
/// `n × action_dim()`, and `next` receives `n × state_dim()` predicted *next states*
/// (absolute, not deltas). Implementations keep their scratch buffers inside `self`, so a
/// call allocates nothing once buffers have grown to the largest batch seen.
pub trait Dynamics {
    /// Dimension D of the state.
    fn state_dim(&self) -> usize;
    /// Dimension A of the action.
    fn action_dim(&self) -> usize;
    /// Number of ensemble members a caller may choose between (1 for a deterministic model).
    fn ensemble_size(&self) -> usize {
        1
    }
    /// Predicts next states for every row.
    ///
    /// `members` chooses, per row, the ensemble member that propagates it (trajectory
    /// sampling: TS1 draws a new member every step, TS∞ keeps one per particle). It is either
    /// empty — every row uses the mean prediction over members — or has one entry per row,
    /// each `< ensemble_size()`; a model with one member ignores it.
    fn predict(
        &mut self,
        states: &[f32],
        actions: &[f32],
        members: &[u32],
        next: &mut [f32],
    ) -> Result<(), ModelError>;
}

/// Checks the slice lengths of a [`Dynamics::predict`] call and returns the row count.
pub fn check_batch(
    state_dim: usize,
    action_dim: usize,
    states: &[f32],
    actions: &[f32],
    members: &[u32],
    next: &[f32],
) -> Result<usize, ModelError> {
    if state_dim == 0 || !states.len().is_multiple_of(state_dim) {
        return Err(ModelError::dim(
            "states length",
            states.len(),
            "a multiple of state dim",
            state_dim,
        ));
    }
    let n = states.len() / state_dim;
    if actions.len() != n * action_dim {
        return Err(ModelError::dim(
            "actions length",
            actions.len(),
            format!("{n} rows × action dim {action_dim}"),
            n * action_dim,
        ));
    }
    if next.len() != states.len() {
        return Err(ModelError::dim(
            "output length",
            next.len(),
            "states length",
            states.len(),
        ));
    }
    if !members.is_empty() && members.len() != n {
        return Err(ModelError::dim(
            "members length",
            members.len(),
            "row count",
            n,
        ));
    }
    Ok(n)
}

/// A black-box source given as a function of one (state, action) row — a hand-written
/// model or a simulator step wrapped by the caller.
pub struct FnDynamics<F> {
    state_dim: usize,
    action_dim: usize,
    f: F,
}

impl<F: FnMut(&[f32], &[f32], &mut [f32])> FnDynamics<F> {
    /// Wraps `f(state, action, next_state)`.
    pub fn new(state_dim: usize, action_dim: usize, f: F) -> Self {
        FnDynamics {
            state_dim,
            action_dim,
            f,
        }
    }
}

impl<F: FnMut(&[f32], &[f32], &mut [f32])> Dynamics for FnDynamics<F> {
    fn state_dim(&self) -> usize {
        self.state_dim
    }
    fn action_dim(&self) -> usize {
        self.action_dim
    }
    fn predict(
        &mut self,
        states: &[f32],
        actions: &[f32],
        members: &[u32],
        next: &mut [f32],
    ) -> Result<(), ModelError> {
        let (d, a) = (self.state_dim, self.action_dim);
        let n = check_batch(d, a, states, actions, members, next)?;
        for i in 0..n {
            (self.f)(
                &states[i * d..(i + 1) * d],
                &actions[i * a..(i + 1) * a],
                &mut next[i * d..(i + 1) * d],
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fn_dynamics_applies_row_by_row() {
        let mut m = FnDynamics::new(2, 1, |s: &[f32], a: &[f32], out: &mut [f32]| {
            out[0] = s[0] + a[0];
            out[1] = s[1] - a[0];
        });
        let mut next = [0.0; 4];
        m.predict(&[1.0, 2.0, 3.0, 4.0], &[0.5, -1.0], &[], &mut next)
            .unwrap();
        assert_eq!(next, [1.5, 1.5, 2.0, 5.0]);
    }

    #[test]
    fn mismatched_actions_name_both_sizes() {
        let mut m = FnDynamics::new(2, 1, |_: &[f32], _: &[f32], _: &mut [f32]| {});
        let mut next = [0.0; 4];
        let err = m
            .predict(&[1.0, 2.0, 3.0, 4.0], &[0.5], &[], &mut next)
            .unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("actions length is 1"), "{msg}");
        assert!(msg.contains("2 rows × action dim 1"), "{msg}");
    }
}
