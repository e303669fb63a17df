//! The toy problem the planner's tests share: a 2-D point mass moved by velocity
//! commands, a goal reward, and a "wall" between the start and the goal that a
//! termination predicate flags (like a safety stop).
#![allow(dead_code)] // each test crate uses its own part of it

use transam_models::dynamics::FnDynamics;
use transam_planner::CemPlanner;

pub const DT: f32 = 0.1;

/// One step of the point mass: s' = s + DT·a.
pub fn point_mass(s: &[f32], a: &[f32], out: &mut [f32]) {
    out[0] = s[0] + DT * a[0];
    out[1] = s[1] + DT * a[1];
}

/// The point mass as a model.
pub fn integrator() -> FnDynamics<impl FnMut(&[f32], &[f32], &mut [f32])> {
    FnDynamics::new(2, 2, point_mass)
}

/// Reward −‖s' − goal‖², batched.
pub fn goal_reward(goal: [f32; 2]) -> impl FnMut(&[f32], &[f32], &[f32], &mut [f32]) + Copy {
    move |_s: &[f32], _a: &[f32], next: &[f32], out: &mut [f32]| {
        for (o, n) in out.iter_mut().zip(next.chunks_exact(2)) {
            *o = -((n[0] - goal[0]).powi(2) + (n[1] - goal[1]).powi(2));
        }
    }
}

/// The wall just ahead of the start, between it and the goal.
pub fn in_wall(s: &[f32]) -> bool {
    s[0] > 0.1 && s[1] < 0.05
}

/// The termination predicate: every trajectory entering the wall ends, at `charge`.
pub fn wall_ends(
    charge: f32,
) -> impl FnMut(&[f32], &[f32], &[f32], usize, &mut [Option<f32>]) -> Result<(), String> {
    move |_s: &[f32], _a: &[f32], next: &[f32], _h: usize, ends: &mut [Option<f32>]| {
        for (e, n) in ends.iter_mut().zip(next.chunks_exact(2)) {
            if in_wall(n) {
                *e = Some(charge);
            }
        }
        Ok(())
    }
}

/// Rolls the planner's whole planned sequence through the integrator from the origin.
pub fn plan_enters_wall(p: &CemPlanner) -> bool {
    let mut s = [0.0f32, 0.0];
    p.last_plan().chunks_exact(2).any(|a| {
        s = [s[0] + DT * a[0], s[1] + DT * a[1]];
        in_wall(&s)
    })
}
