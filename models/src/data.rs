//! The replay buffer of observed transitions `(s, a, s')`.

use serde::{Deserialize, Serialize};

use crate::ModelError;

/// Observed transitions, row-major: row `i` of `states` is `states[i·D..(i+1)·D]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transitions {
    pub state_dim: usize,
    pub action_dim: usize,
    pub states: Vec<f32>,
    pub actions: Vec<f32>,
    pub next_states: Vec<f32>,
}

impl Transitions {
    /// An empty buffer for `state_dim`-dimensional states and `action_dim`-dimensional actions.
    pub fn new(state_dim: usize, action_dim: usize) -> Self {
        Transitions {
            state_dim,
            action_dim,
            states: Vec::new(),
            actions: Vec::new(),
            next_states: Vec::new(),
        }
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.states.len().checked_div(self.state_dim).unwrap_or(0)
    }

    /// `true` when no transition is stored.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Row `i` as `(state, action, next_state)`; `None` past the end.
    pub fn row(&self, i: usize) -> Option<(&[f32], &[f32], &[f32])> {
        let (d, a) = (self.state_dim, self.action_dim);
        if i >= self.len() {
            return None;
        }
        Some((
            &self.states[i * d..(i + 1) * d],
            &self.actions[i * a..(i + 1) * a],
            &self.next_states[i * d..(i + 1) * d],
        ))
    }

    /// Appends one transition; rejects wrong lengths and non-finite values (the buffer is
    /// unchanged on error).
    pub fn push(&mut self, state: &[f32], action: &[f32], next: &[f32]) -> Result<(), ModelError> {
        let (d, a) = (self.state_dim, self.action_dim);
        ModelError::check_dim("state length", state.len(), "state dim", d)?;
        ModelError::check_dim("action length", action.len(), "action dim", a)?;
        ModelError::check_dim("next state length", next.len(), "state dim", d)?;
        ModelError::check_finite("state", state)?;
        ModelError::check_finite("action", action)?;
        ModelError::check_finite("next state", next)?;
        self.states.extend_from_slice(state);
        self.actions.extend_from_slice(action);
        self.next_states.extend_from_slice(next);
        Ok(())
    }

    /// Appends every transition of `other`, which must have the same dimensions.
    pub fn extend_from(&mut self, other: &Transitions) -> Result<(), ModelError> {
        ModelError::check_dim(
            "other buffer's state dim",
            other.state_dim,
            "this buffer's state dim",
            self.state_dim,
        )?;
        ModelError::check_dim(
            "other buffer's action dim",
            other.action_dim,
            "this buffer's action dim",
            self.action_dim,
        )?;
        other.validate()?;
        self.states.extend_from_slice(&other.states);
        self.actions.extend_from_slice(&other.actions);
        self.next_states.extend_from_slice(&other.next_states);
        Ok(())
    }

    /// Checks the invariants `push` maintains (for buffers built field by field or
    /// deserialised): positive dimensions, consistent lengths, finite values.
    pub fn validate(&self) -> Result<(), ModelError> {
        let (d, a) = (self.state_dim, self.action_dim);
        if d == 0 {
            return Err(ModelError::InvalidConfig {
                field: "state_dim".into(),
                reason: "must be positive".into(),
            });
        }
        let n = ModelError::whole_rows("states length", self.states.len(), "state dim", d)?;
        ModelError::check_rows("actions length", self.actions.len(), n, "action dim", a)?;
        let next = self.next_states.len();
        ModelError::check_rows("next_states length", next, n, "state dim", d)?;
        ModelError::check_finite("states", &self.states)?;
        ModelError::check_finite("actions", &self.actions)?;
        ModelError::check_finite("next_states", &self.next_states)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_checks_lengths_and_values() {
        let mut t = Transitions::new(2, 1);
        t.push(&[1.0, 2.0], &[0.5], &[1.5, 2.5]).unwrap();
        assert_eq!(t.len(), 1);
        let e = t.push(&[1.0], &[0.5], &[1.5, 2.5]).unwrap_err();
        assert!(e.to_string().contains("state length is 1"), "{e}");
        let e = t.push(&[1.0, 2.0], &[0.5, 1.0], &[1.5, 2.5]).unwrap_err();
        assert!(e.to_string().contains("action length is 2"), "{e}");
        let e = t.push(&[1.0, 2.0], &[0.5], &[f32::NAN, 2.5]).unwrap_err();
        assert!(e.to_string().contains("next state"), "{e}");
        assert_eq!(t.len(), 1);
        assert_eq!(
            t.row(0),
            Some((&[1.0, 2.0][..], &[0.5][..], &[1.5, 2.5][..]))
        );
        assert_eq!(t.row(1), None);
    }

    #[test]
    fn extend_requires_equal_dims() {
        let mut t = Transitions::new(2, 1);
        let mut u = Transitions::new(2, 1);
        u.push(&[1.0, 2.0], &[0.5], &[1.5, 2.5]).unwrap();
        t.extend_from(&u).unwrap();
        t.extend_from(&u).unwrap();
        assert_eq!(t.len(), 2);
        let v = Transitions::new(3, 1);
        let e = t.extend_from(&v).unwrap_err();
        assert!(e.to_string().contains("state dim is 3"), "{e}");
        let mut bad = u.clone();
        bad.actions.push(1.0);
        assert!(bad.validate().is_err());
    }
}
