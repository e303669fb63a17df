//! `act` allocates nothing after its first call: all scratch lives in the planner.
#![allow(clippy::unwrap_used, clippy::type_complexity)]

use transam_models::dynamics::check_batch;
use transam_models::{Dynamics, ModelError};
use transam_planner::{CemConfig, CemPlanner, Propagation};

/// A three-member linear ensemble that allocates nothing itself.
struct Linear3;

impl Dynamics for Linear3 {
    fn state_dim(&self) -> usize {
        4
    }
    fn action_dim(&self) -> usize {
        2
    }
    fn ensemble_size(&self) -> usize {
        3
    }
    fn predict(
        &mut self,
        states: &[f32],
        actions: &[f32],
        members: &[u32],
        next: &mut [f32],
    ) -> Result<(), ModelError> {
        let n = check_batch(4, 2, states, actions, members, next)?;
        for r in 0..n {
            let gain = 0.1 * (1.0 + members.get(r).copied().unwrap_or(1) as f32);
            for j in 0..4 {
                next[r * 4 + j] = states[r * 4 + j] + gain * actions[r * 2 + j % 2];
            }
        }
        Ok(())
    }
}

fn reward(_s: &[f32], _a: &[f32], next: &[f32], out: &mut [f32]) {
    for (o, n) in out.iter_mut().zip(next.chunks_exact(4)) {
        *o = -n.iter().map(|x| (x - 0.5) * (x - 0.5)).sum::<f32>();
    }
}

#[test]
fn act_allocates_nothing_after_the_first_call() {
    for propagation in [Propagation::Ts1, Propagation::TsInf] {
        let config = CemConfig {
            particles: 3,
            propagation,
            ..CemConfig::default()
        };
        let mut p = CemPlanner::new(config, &[-1.0, -1.0], &[1.0, 1.0]).unwrap();
        let mut model = Linear3;
        let state = [0.0f32; 4];
        p.act(&mut model, &state, reward).unwrap();
        let info = allocation_counter::measure(|| {
            for _ in 0..3 {
                let a = p.act(&mut model, &state, reward).unwrap();
                assert!(a.iter().all(|x| x.is_finite()));
            }
            p.reset();
            p.act(&mut model, &state, reward).unwrap();
        });
        assert_eq!(info.count_total, 0, "{propagation:?}: {info:?}");
    }
}
