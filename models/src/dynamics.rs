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
    /// Predicts next states for every row of `batch` into `next` (`n × state_dim()`).
    fn predict(&mut self, batch: Batch<'_>, next: &mut [f32]) -> Result<(), ModelError>;
    /// Whether each row's prediction depends on that row's state, action and member alone:
    /// never on the other rows, their number or order, or on earlier calls. A caller may
    /// then predict any subset of its rows (the planner leaves out rollouts that have
    /// ended). `false` unless a model promises it: a simulator that keeps one scene per
    /// row between calls does not.
    fn rows_independent(&self) -> bool {
        false
    }
}

/// The rows of one [`Dynamics::predict`] call.
///
/// `members` chooses, per row, the ensemble member that propagates it (trajectory
/// sampling: TS1 draws a new member every step, TS∞ keeps one per particle). It is either
/// empty — every row uses the mean prediction over members — or has one entry per row,
/// each `< ensemble_size()`; a model with one member ignores it.
#[derive(Debug, Clone, Copy)]
pub struct Batch<'a> {
    /// `n × D` states, row-major.
    pub states: &'a [f32],
    /// `n × A` actions, row-major.
    pub actions: &'a [f32],
    /// One member per row, or empty for the mean.
    pub members: &'a [u32],
}

impl<'a> Batch<'a> {
    /// Rows propagated by the given members (one per row, or empty for the mean).
    pub fn new(states: &'a [f32], actions: &'a [f32], members: &'a [u32]) -> Self {
        Batch {
            states,
            actions,
            members,
        }
    }

    /// Rows that all use the mean prediction over members.
    pub fn mean(states: &'a [f32], actions: &'a [f32]) -> Self {
        Batch::new(states, actions, &[])
    }

    /// The same rows with another member list (a source remaps the aggregate's members).
    pub fn with_members(self, members: &'a [u32]) -> Self {
        Batch { members, ..self }
    }

    /// Checks the slice lengths against the model's dimensions and the output `out`
    /// (`n × state_dim`), and returns the row count `n`.
    pub fn rows(
        &self,
        state_dim: usize,
        action_dim: usize,
        out: &[f32],
    ) -> Result<usize, ModelError> {
        let Batch {
            states,
            actions,
            members,
        } = *self;
        let n = ModelError::whole_rows("states length", states.len(), "state dim", state_dim)?;
        ModelError::check_rows("actions length", actions.len(), n, "action dim", action_dim)?;
        ModelError::check_dim("output length", out.len(), "states length", states.len())?;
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

    /// Refuses a member index that a model of `ensemble_size` members does not have.
    pub fn check_members(&self, ensemble_size: usize) -> Result<(), ModelError> {
        let e = ensemble_size as u32;
        match self.members.iter().position(|&m| m >= e) {
            Some(i) => Err(ModelError::InvalidConfig {
                field: format!("members[{i}]"),
                reason: format!(
                    "member {} does not exist in an ensemble of {e}",
                    self.members[i]
                ),
            }),
            None => Ok(()),
        }
    }

    /// Refuses non-finite states or actions.
    pub fn check_finite(&self) -> Result<(), ModelError> {
        ModelError::check_finite("states", self.states)?;
        ModelError::check_finite("actions", self.actions)
    }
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
    fn predict(&mut self, batch: Batch<'_>, next: &mut [f32]) -> Result<(), ModelError> {
        let (d, a) = (self.state_dim, self.action_dim);
        let n = batch.rows(d, a, next)?;
        for i in 0..n {
            (self.f)(
                &batch.states[i * d..(i + 1) * d],
                &batch.actions[i * a..(i + 1) * a],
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
        m.predict(Batch::mean(&[1.0, 2.0, 3.0, 4.0], &[0.5, -1.0]), &mut next)
            .unwrap();
        assert_eq!(next, [1.5, 1.5, 2.0, 5.0]);
    }

    #[test]
    fn mismatched_actions_name_both_sizes() {
        let mut m = FnDynamics::new(2, 1, |_: &[f32], _: &[f32], _: &mut [f32]| {});
        let mut next = [0.0; 4];
        let err = m
            .predict(Batch::mean(&[1.0, 2.0, 3.0, 4.0], &[0.5]), &mut next)
            .unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("actions length is 1"), "{msg}");
        assert!(msg.contains("2 rows × action dim 1"), "{msg}");
    }
}
