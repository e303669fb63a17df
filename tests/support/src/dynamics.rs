//! A [`Dynamics`] given as a closure over members: the hand-written ensembles of the model
//! and planner tests (a member-dependent gain, members that disagree, a source that
//! records which members it was asked for) without one `impl Dynamics` each.
//!
//! [`transam_models::dynamics::FnDynamics`] is the one-member version (a black-box
//! source); this one also hands the closure the member that propagates the row, and can
//! record every call.

use std::sync::{Arc, Mutex};

use transam_models::dynamics::Batch;
use transam_models::{Dynamics, ModelError};

/// One `predict` call as the model saw it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Call {
    /// Rows of the batch.
    pub rows: usize,
    /// The caller's member list: one per row, or empty for the mean prediction.
    pub members: Vec<u32>,
}

/// The calls a [`MemberFn`] was asked to predict, shared with the test: a model boxed into a
/// `TransAm` or borrowed by a planner still reports here.
#[derive(Debug, Clone, Default)]
pub struct Calls(Arc<Mutex<Vec<Call>>>);

impl Calls {
    /// Every call so far, in order.
    pub fn get(&self) -> Vec<Call> {
        self.0.lock().unwrap().clone()
    }

    /// The member lists of every call so far, one after the other.
    pub fn members(&self) -> Vec<u32> {
        self.0
            .lock()
            .unwrap()
            .iter()
            .flat_map(|c| c.members.iter().copied())
            .collect()
    }

    fn push(&self, call: Call) {
        self.0.lock().unwrap().push(call);
    }
}

/// A model of `ensemble_size` members whose row prediction is
/// `f(member, state, action, next_state)`; `member` is `None` when the caller asked for the
/// mean (an empty member list). Slice lengths are checked as every model checks them
/// ([`Batch::rows`]); members are passed through unchecked, so a test sees exactly what
/// its caller sent. Without [`MemberFn::recording`] a call allocates nothing.
pub struct MemberFn<F> {
    state_dim: usize,
    action_dim: usize,
    ensemble_size: usize,
    f: F,
    calls: Option<Calls>,
    independent_rows: bool,
}

impl<F: FnMut(Option<u32>, &[f32], &[f32], &mut [f32])> MemberFn<F> {
    /// Wraps `f(member, state, action, next_state)`.
    pub fn new(state_dim: usize, action_dim: usize, ensemble_size: usize, f: F) -> Self {
        MemberFn {
            state_dim,
            action_dim,
            ensemble_size,
            f,
            calls: None,
            independent_rows: false,
        }
    }

    /// Promises that `f` is a pure function of its row ([`Dynamics::rows_independent`]),
    /// so a caller may predict any subset of its rows.
    pub fn independent_rows(mut self) -> Self {
        self.independent_rows = true;
        self
    }

    /// Also records every call (its rows and member list) into `calls`.
    pub fn recording(mut self, calls: &Calls) -> Self {
        self.calls = Some(calls.clone());
        self
    }
}

impl<F: FnMut(Option<u32>, &[f32], &[f32], &mut [f32])> Dynamics for MemberFn<F> {
    fn state_dim(&self) -> usize {
        self.state_dim
    }
    fn action_dim(&self) -> usize {
        self.action_dim
    }
    fn ensemble_size(&self) -> usize {
        self.ensemble_size
    }
    fn rows_independent(&self) -> bool {
        self.independent_rows
    }
    fn predict(&mut self, batch: Batch<'_>, next: &mut [f32]) -> Result<(), ModelError> {
        let (d, a) = (self.state_dim, self.action_dim);
        let rows = batch.rows(d, a, next)?;
        let Batch {
            states,
            actions,
            members,
        } = batch;
        if let Some(calls) = &self.calls {
            calls.push(Call {
                rows,
                members: members.to_vec(),
            });
        }
        for r in 0..rows {
            let (row, action) = (r * d..(r + 1) * d, r * a..(r + 1) * a);
            let member = members.get(r).copied();
            (self.f)(
                member,
                &states[row.clone()],
                &actions[action],
                &mut next[row],
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_get_their_member_and_calls_are_recorded() {
        let calls = Calls::default();
        let mut m = MemberFn::new(1, 1, 3, |member, s, a, out| {
            out[0] = s[0] + a[0] * member.map_or(-1.0, |m| m as f32);
        })
        .recording(&calls);
        let mut next = [0.0; 3];
        m.predict(
            Batch::new(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0], &[0, 1, 2]),
            &mut next,
        )
        .unwrap();
        assert_eq!(next, [1.0, 3.0, 7.0]);
        m.predict(Batch::mean(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]), &mut next)
            .unwrap();
        assert_eq!(next, [0.0, -1.0, -2.0]);
        assert_eq!(calls.members(), vec![0, 1, 2]);
        assert_eq!(
            calls.get(),
            vec![
                Call {
                    rows: 3,
                    members: vec![0, 1, 2]
                },
                Call {
                    rows: 3,
                    members: vec![]
                }
            ]
        );
        let err = m
            .predict(Batch::mean(&[1.0, 1.0], &[1.0]), &mut [0.0; 2])
            .unwrap_err();
        assert!(err.to_string().contains("actions length"), "{err}");
    }
}
