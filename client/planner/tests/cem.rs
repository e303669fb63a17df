//! Behaviour of the CEM planner on small models whose optimum is known.
#![allow(clippy::unwrap_used, clippy::type_complexity)]

use std::cell::Cell;

use transam_models::dynamics::{Batch, FnDynamics};
use transam_models::{Dynamics, ModelError};
use transam_planner::{CemConfig, CemPlanner, PlannerError, Propagation, Terminating};
use transam_testkit::dynamics::{Call, Calls, MemberFn};

mod toy;
use toy::{DT, goal_reward, integrator, point_mass, wall_ends};

/// The default planner configuration with `set` applied.
fn with(set: fn(&mut CemConfig)) -> CemConfig {
    let mut c = CemConfig::default();
    set(&mut c);
    c
}

fn unit_box(a: usize) -> (Vec<f32>, Vec<f32>) {
    (vec![-1.0; a], vec![1.0; a])
}

fn planner(config: CemConfig, a: usize) -> CemPlanner {
    let (lo, hi) = unit_box(a);
    CemPlanner::new(config, &lo, &hi).unwrap()
}

/// Runs `steps` MPC steps on the integrator; returns the actions and the final state.
fn drive(p: &mut CemPlanner, goal: [f32; 2], steps: usize) -> (Vec<Vec<f32>>, [f32; 2]) {
    let mut model = integrator();
    let mut s = [0.0f32, 0.0];
    let mut actions = Vec::new();
    for _ in 0..steps {
        let a = p.act(&mut model, &s, goal_reward(goal)).unwrap().to_vec();
        s = [s[0] + DT * a[0], s[1] + DT * a[1]];
        actions.push(a);
    }
    (actions, s)
}

#[test]
fn defaults_are_the_papers() {
    let c = CemConfig::default();
    assert_eq!(
        (c.horizon, c.samples, c.elites, c.iterations, c.particles),
        (3, 300, 100, 5, 1)
    );
    assert_eq!(c.alpha, 0.1);
    assert_eq!(c.propagation, Propagation::Ts1);
}

#[test]
fn drives_a_point_mass_to_the_goal() {
    let goal = [0.6, -0.45];
    let mut p = planner(CemConfig::default(), 2);
    let (actions, s) = drive(&mut p, goal, 20);
    let dist = ((s[0] - goal[0]).powi(2) + (s[1] - goal[1]).powi(2)).sqrt();
    assert!(dist < 0.02, "final state {s:?} is {dist} from the goal");
    // Far from the goal the best move is the box corner (1, −1); a cold start gets most
    // of the way there in one act, the warm-started second act further.
    assert!(
        actions[0][0] > 0.5 && actions[0][1] < -0.4,
        "{:?}",
        actions[0]
    );
    assert!(actions[1][0] > actions[0][0] && actions[1][1] < actions[0][1]);
}

#[test]
fn plans_ahead_on_a_double_integrator() {
    // s = [x, v], a = force: v' = v + DT·a, x' = x + DT·v'. Reaching x = 1 and stopping
    // there needs braking before arrival, which a greedy one-step policy gets wrong.
    let mut model = FnDynamics::new(2, 1, |s: &[f32], a: &[f32], out: &mut [f32]| {
        out[1] = s[1] + DT * a[0];
        out[0] = s[0] + DT * out[1];
    });
    let reward = |_s: &[f32], _a: &[f32], n: &[f32], out: &mut [f32]| {
        for (o, n) in out.iter_mut().zip(n.chunks_exact(2)) {
            *o = -(n[0] - 1.0).powi(2) - 0.5 * n[1] * n[1];
        }
    };
    let config = with(|c| c.horizon = 10);
    let mut p = planner(config, 1);
    let mut s = vec![0.0f32, 0.0];
    for _ in 0..150 {
        let a = p.act(&mut model, &s, reward).unwrap()[0];
        let v = s[1] + DT * a;
        s = vec![s[0] + DT * v, v];
    }
    assert!((s[0] - 1.0).abs() < 0.05, "position {}", s[0]);
    assert!(s[1].abs() < 0.05, "velocity {}", s[1]);
}

#[test]
fn same_seed_same_actions_other_seed_other_actions() {
    let goal = [0.3, 0.2];
    let config = with(|c| c.seed = 7);
    let (a1, _) = drive(&mut planner(config.clone(), 2), goal, 5);
    let (a2, _) = drive(&mut planner(config.clone(), 2), goal, 5);
    assert_eq!(a1, a2);
    let other = CemConfig { seed: 8, ..config };
    let (a3, _) = drive(&mut planner(other, 2), goal, 5);
    assert_ne!(a1, a3);
}

#[test]
fn reseed_restarts_the_stream() {
    let goal = [0.3, 0.2];
    let mut p = planner(CemConfig::default(), 2);
    let (first, _) = drive(&mut p, goal, 3);
    p.reset();
    p.reseed(0);
    let (again, _) = drive(&mut p, goal, 3);
    assert_eq!(first, again);
}

/// The batches one `act` asks a point-mass model of `ensemble` (identical) members to
/// predict, under `config`.
fn calls_of_one_act(config: &CemConfig, ensemble: usize) -> Vec<Call> {
    let calls = Calls::default();
    let mut model =
        MemberFn::new(2, 2, ensemble, |_, s, a, out| point_mass(s, a, out)).recording(&calls);
    let mut p = planner(config.clone(), 2);
    p.act(&mut model, &[0.0, 0.0], goal_reward([1.0, 1.0]))
        .unwrap();
    calls.get()
}

#[test]
fn one_batched_predict_per_iteration_and_horizon_step() {
    let config = with(|c| c.particles = 4);
    let calls = calls_of_one_act(&config, 5);
    assert_eq!(calls.len(), config.iterations * config.horizon);
    for Call { rows, members } in &calls {
        assert_eq!(*rows, config.samples * config.particles);
        assert_eq!(members.len(), *rows);
        assert!(members.iter().all(|&m| m < 5));
    }
}

#[test]
fn ts1_redraws_members_every_step() {
    let calls = calls_of_one_act(&CemConfig::default(), 5);
    for pair in calls.windows(2) {
        let same = pair[0]
            .members
            .iter()
            .zip(&pair[1].members)
            .filter(|(x, y)| x == y)
            .count();
        // Independent uniform draws agree on ≈ 1/5 of 300 rows, never on nearly all.
        assert!(same < 120, "{same} of 300 rows kept their member");
    }
    // Every member is used, about equally.
    let mut counts = [0usize; 5];
    for Call { members, .. } in &calls {
        for &m in members {
            counts[m as usize] += 1;
        }
    }
    let total: usize = counts.iter().sum();
    for c in counts {
        let share = c as f64 / total as f64;
        assert!((share - 0.2).abs() < 0.03, "member share {share}");
    }
}

#[test]
fn ts_inf_keeps_members_over_the_horizon() {
    let config = with(|c| c.propagation = Propagation::TsInf);
    let calls = calls_of_one_act(&config, 5);
    let per_iteration: Vec<_> = calls.chunks(config.horizon).collect();
    assert_eq!(per_iteration.len(), config.iterations);
    for iteration in &per_iteration {
        for call in iteration.iter() {
            assert_eq!(
                call.members, iteration[0].members,
                "members changed within the horizon"
            );
        }
    }
    // A new assignment per CEM iteration.
    assert_ne!(per_iteration[0][0].members, per_iteration[1][0].members);
    let distinct: std::collections::BTreeSet<u32> =
        per_iteration[0][0].members.iter().copied().collect();
    assert_eq!(distinct.len(), 5);
}

#[test]
fn single_member_model_gets_no_member_list() {
    let calls = calls_of_one_act(&CemConfig::default(), 1);
    assert!(calls.iter().all(|c| c.members.is_empty()));
}

#[test]
fn actions_stay_within_the_bounds() {
    // The reward grows without limit with the action: the optimum is the corner.
    let lo = [-0.5, 0.2];
    let hi = [0.25, 3.0];
    let mut p = CemPlanner::new(CemConfig::default(), &lo, &hi).unwrap();
    // The model records the range of the actions it was asked to predict.
    let range = Cell::new((f32::INFINITY, f32::NEG_INFINITY));
    let mut model = MemberFn::new(2, 2, 3, |_, s: &[f32], a: &[f32], out: &mut [f32]| {
        let (lo, hi) = range.get();
        range.set((lo.min(a[0]).min(a[1]), hi.max(a[0]).max(a[1])));
        point_mass(s, a, out);
    });
    let push = |_s: &[f32], a: &[f32], _n: &[f32], out: &mut [f32]| {
        for (o, a) in out.iter_mut().zip(a.chunks_exact(2)) {
            *o = 100.0 * (a[0] + a[1]);
        }
    };
    let mut s = [0.0f32, 0.0];
    let mut last = vec![];
    for _ in 0..10 {
        let a = p.act(&mut model, &s, push).unwrap().to_vec();
        for j in 0..2 {
            assert!(lo[j] <= a[j] && a[j] <= hi[j], "action {a:?}");
        }
        s = [s[0] + DT * a[0], s[1] + DT * a[1]];
        last = a;
    }
    // The variance cap (±2σ inside the bounds) makes the mean approach a bound
    // geometrically, never reach it: within 10 % of the range after 10 steps.
    assert!(
        last[0] > 0.175 && last[1] > 2.72,
        "not pushed to the corner: {last:?}"
    );
    let (action_min, action_max) = range.get();
    assert!(action_min >= -0.5 && action_max <= 3.0);
    for x in p.last_plan().chunks_exact(2) {
        assert!(lo[0] <= x[0] && x[0] <= hi[0] && lo[1] <= x[1] && x[1] <= hi[1]);
    }
}

#[test]
fn warm_start_is_the_plan_shifted_by_one() {
    let config = with(|c| c.horizon = 4);
    let lo = [-1.0, 0.0];
    let hi = [1.0, 2.0];
    let mut p = CemPlanner::new(config, &lo, &hi).unwrap();
    assert_eq!(p.warm_start(), &[0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]);
    let mut model = integrator();
    let first = p
        .act(&mut model, &[0.0, 0.0], goal_reward([0.5, 0.5]))
        .unwrap()
        .to_vec();
    let plan = p.last_plan().to_vec();
    assert_eq!(&plan[..2], first.as_slice());
    assert_eq!(&p.warm_start()[..6], &plan[2..]);
    assert_eq!(&p.warm_start()[6..], &[0.0, 1.0]);
    p.reset();
    assert_eq!(p.warm_start(), &[0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]);
}

#[test]
fn warm_start_carries_the_plan_to_the_next_step() {
    // With one iteration and α close to 1 the next mean stays near its start, so the
    // second act's action is pulled towards the shifted plan, not the midpoint.
    for seed in 0..5 {
        let config = CemConfig {
            iterations: 1,
            alpha: 0.5,
            horizon: 10,
            seed,
            ..CemConfig::default()
        };
        let mut p = planner(config, 2);
        let mut model = integrator();
        let reward = goal_reward([5.0, 5.0]);
        for _ in 0..10 {
            p.act(&mut model, &[0.0, 0.0], reward).unwrap();
        }
        let warm = p.act(&mut model, &[0.0, 0.0], reward).unwrap().to_vec();
        p.reset();
        let cold = p.act(&mut model, &[0.0, 0.0], reward).unwrap().to_vec();
        assert!(warm[0] > cold[0] + 0.15, "warm {warm:?} cold {cold:?}");
    }
}

#[test]
fn diverging_rollouts_rank_last() {
    // Actions with a[0] > 0 make the model predict NaN, although their reward would be best.
    let mut model = FnDynamics::new(2, 2, |s: &[f32], a: &[f32], out: &mut [f32]| {
        let bad = if a[0] > 0.0 { f32::NAN } else { 0.0 };
        out[0] = s[0] + DT * a[0] + bad;
        out[1] = s[1] + DT * a[1];
    });
    let reward = |_s: &[f32], a: &[f32], _n: &[f32], out: &mut [f32]| {
        for (o, a) in out.iter_mut().zip(a.chunks_exact(2)) {
            *o = a[0];
        }
    };
    let mut p = planner(CemConfig::default(), 2);
    let a = p.act(&mut model, &[0.0, 0.0], reward).unwrap();
    assert!(a[0] < 0.0, "planner chose a diverging action {a:?}");
    assert!(a[0] > -0.3, "should approach 0 from below, got {a:?}");
}

#[test]
fn all_non_finite_is_an_error() {
    let mut p = planner(CemConfig::default(), 2);
    let mut model = integrator();
    let nan = |_s: &[f32], _a: &[f32], _n: &[f32], out: &mut [f32]| out.fill(f32::NAN);
    let err = p.act(&mut model, &[0.0, 0.0], nan).unwrap_err();
    assert_eq!(
        err,
        PlannerError::NoFiniteReturn {
            iteration: 0,
            samples: 300
        }
    );
}

#[test]
fn config_errors_name_the_field() {
    let (lo, hi) = unit_box(2);
    // Each case sets fields on the default and names the field the error must name.
    let cases: Vec<(CemConfig, &str)> = vec![
        (with(|c| c.elites = 301), "elites"),
        (with(|c| c.horizon = 0), "horizon"),
        (with(|c| c.samples = 0), "samples"),
        (with(|c| c.iterations = 0), "iterations"),
        (with(|c| c.particles = 0), "particles"),
        (with(|c| c.particles = 301), "particles"),
        (with(|c| c.alpha = 1.0), "alpha"),
        (with(|c| c.alpha = f32::NAN), "alpha"),
        (
            with(|c| {
                c.samples = usize::MAX;
                c.elites = 1
            }),
            "samples",
        ),
    ];
    for (config, field) in cases {
        match CemPlanner::new(config.clone(), &lo, &hi) {
            Err(PlannerError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{config:?} gave {other:?}"),
        }
    }
}

#[test]
fn bound_errors_name_the_bound() {
    let c = CemConfig::default;
    let field = |r: Result<CemPlanner, PlannerError>| match r {
        Err(PlannerError::InvalidConfig { field, .. }) => field,
        Err(e) => format!("{e}"),
        Ok(_) => "accepted".into(),
    };
    assert_eq!(
        field(CemPlanner::new(c(), &[0.0, 1.0], &[1.0, 1.0])),
        "action_low[1]"
    );
    assert_eq!(
        field(CemPlanner::new(c(), &[0.0, f32::NAN], &[1.0, 1.0])),
        "action_low[1]"
    );
    assert_eq!(
        field(CemPlanner::new(c(), &[0.0], &[f32::INFINITY])),
        "action_high[0]"
    );
    assert_eq!(field(CemPlanner::new(c(), &[], &[])), "action_low");
    let msg = field(CemPlanner::new(c(), &[0.0, 0.0], &[1.0]));
    assert!(msg.contains("action_high length is 1"), "{msg}");
    assert!(msg.contains("action_low length is 2"), "{msg}");
}

#[test]
fn dimension_mismatches_name_both_sizes() {
    let mut model = integrator();
    let mut p = planner(CemConfig::default(), 2);
    let err = p
        .act(&mut model, &[0.0, 0.0, 0.0], goal_reward([0.0, 0.0]))
        .unwrap_err();
    assert_eq!(
        err,
        PlannerError::DimMismatch {
            what: "state length".into(),
            got: 3,
            expected_from: "model state dim".into(),
            expected: 2
        }
    );
    let msg = err.to_string();
    assert!(msg.contains("state length is 3") && msg.contains("model state dim is 2"));

    let mut p3 = planner(CemConfig::default(), 3);
    let err = p3
        .act(&mut model, &[0.0, 0.0], goal_reward([0.0, 0.0]))
        .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("model action dim is 2") && msg.contains("action bounds' length is 3"),
        "{msg}"
    );

    let err = p
        .act(&mut model, &[0.0, f32::INFINITY], goal_reward([0.0, 0.0]))
        .unwrap_err();
    assert_eq!(err, PlannerError::NonFiniteState { index: 1 });
}

#[test]
fn model_errors_pass_through() {
    struct Refuses;
    impl Dynamics for Refuses {
        fn state_dim(&self) -> usize {
            2
        }
        fn action_dim(&self) -> usize {
            2
        }
        fn predict(&mut self, _: Batch<'_>, _: &mut [f32]) -> Result<(), ModelError> {
            Err(ModelError::NonFinite {
                what: "weight".into(),
                index: 3,
            })
        }
    }
    let mut p = planner(CemConfig::default(), 2);
    let err = p
        .act(&mut Refuses, &[0.0, 0.0], goal_reward([0.0, 0.0]))
        .unwrap_err();
    assert!(matches!(
        err,
        PlannerError::Model(ModelError::NonFinite { .. })
    ));
}

#[test]
fn works_through_a_trait_object() {
    let mut model = integrator();
    let dyn_model: &mut dyn Dynamics = &mut model;
    let mut p = planner(CemConfig::default(), 2);
    let a = p
        .act(dyn_model, &[0.0, 0.0], goal_reward([1.0, 0.0]))
        .unwrap();
    assert!(a[0] > 0.5);
}

#[test]
fn config_round_trips_through_serde_with_defaults() {
    let c: CemConfig =
        serde_json::from_str(r#"{"samples": 500, "propagation": "ts_inf"}"#).unwrap();
    assert_eq!(c.samples, 500);
    assert_eq!(c.propagation, Propagation::TsInf);
    assert_eq!(c.elites, 100);
    assert!(serde_json::from_str::<CemConfig>(r#"{"sampels": 5}"#).is_err());
}

/// Two members that disagree: member 0 rewards pushing (return a), member 1 punishes it
/// (return −10·max(a, 0)). Averaged over members the best action is 0.
fn disagreeing() -> MemberFn<impl FnMut(Option<u32>, &[f32], &[f32], &mut [f32])> {
    MemberFn::new(1, 1, 2, |member, s: &[f32], a: &[f32], out: &mut [f32]| {
        let a = a[0];
        out[0] = s[0]
            + if member.unwrap() == 0 {
                a
            } else {
                -10.0 * a.max(0.0)
            };
    })
}

#[test]
fn particles_average_over_members() {
    let progress = |s: &[f32], _a: &[f32], n: &[f32], out: &mut [f32]| {
        for ((o, s), n) in out.iter_mut().zip(s).zip(n) {
            *o = n - s;
        }
    };
    let plan = |particles: usize| {
        let config = CemConfig {
            horizon: 1,
            particles,
            propagation: Propagation::TsInf,
            ..CemConfig::default()
        };
        let mut p = planner(config, 1);
        p.act(&mut disagreeing(), &[0.0], progress).unwrap()[0]
    };
    // One particle: the elites are the sequences that happened to draw member 0.
    let single = plan(1);
    assert!(single > 0.5, "one particle chose {single}");
    // Many particles: the return is the member average, maximal at 0.
    let many = plan(32);
    assert!(many.abs() < 0.2, "32 particles chose {many}");
}

#[test]
fn an_ended_row_earns_nothing_after_its_charge() {
    // The reward is +1 per step, so a row that ends at step 0 with charge 0 scores 1, one
    // that never ends scores 3: the planner must prefer not ending (a[0] ≤ 0 stays out).
    let reward = |_s: &[f32], _a: &[f32], _n: &[f32], out: &mut [f32]| out.fill(1.0);
    let ends = |_s: &[f32], _a: &[f32], next: &[f32], _h: usize, ends: &mut [Option<f32>]| {
        for (e, n) in ends.iter_mut().zip(next.chunks_exact(2)) {
            if n[0] > 0.0 {
                *e = Some(0.0);
            }
        }
        Ok(())
    };
    let mut p = planner(CemConfig::default(), 2);
    p.act(&mut integrator(), &[0.0, 0.0], Terminating { reward, ends })
        .unwrap();
    let mut x = 0.0f32;
    for a in p.last_plan().chunks_exact(2) {
        x += DT * a[0];
        assert!(x <= 0.0, "the plan ends early: {:?}", p.last_plan());
    }
}

#[test]
fn a_non_finite_charge_or_a_failing_predicate_is_an_error() {
    let mut p = planner(CemConfig::default(), 2);
    let objective = Terminating {
        reward: goal_reward([0.3, 0.0]),
        ends: wall_ends(f32::NAN),
    };
    let err = p
        .act(&mut integrator(), &[0.0, 0.0], objective)
        .unwrap_err();
    assert!(
        matches!(&err, PlannerError::Termination(m) if m.contains("NaN") && m.contains("finite")),
        "{err}"
    );
    let failing = Terminating {
        reward: goal_reward([0.3, 0.0]),
        ends: |_s: &[f32], _a: &[f32], _n: &[f32], _h: usize, _e: &mut [Option<f32>]| {
            Err("the sim driver's predicate got rows of 7 values".to_string())
        },
    };
    let err = p.act(&mut integrator(), &[0.0, 0.0], failing).unwrap_err();
    assert!(err.to_string().contains("sim driver"), "{err}");
}

#[test]
fn ended_rollouts_are_left_out_of_later_predictions_and_no_bit_changes() {
    // Members differ in gain, so a row that took another row's member or place would show.
    let gain = |member: Option<u32>, s: &[f32], a: &[f32], out: &mut [f32]| {
        let g = 1.0 + 0.1 * member.map_or(0.0, |m| m as f32);
        out[0] = s[0] + DT * g * a[0];
        out[1] = s[1] + DT * g * a[1];
    };
    let plan = |independent: bool| {
        let calls = Calls::default();
        let model = MemberFn::new(2, 2, 3, gain).recording(&calls);
        let mut model = if independent {
            model.independent_rows()
        } else {
            model
        };
        let mut p = planner(with(|c| c.seed = 3), 2);
        let mut state = [0.0f32, 0.0];
        let mut actions = Vec::new();
        for _ in 0..4 {
            let objective = Terminating {
                reward: goal_reward([0.3, 0.0]),
                ends: wall_ends(-1.0),
            };
            let a = p.act(&mut model, &state, objective).unwrap().to_vec();
            state = [state[0] + DT * a[0], state[1] + DT * a[1]];
            actions.extend(a.iter().map(|v| v.to_bits()));
        }
        (actions, calls.get())
    };
    let (full_actions, full_calls) = plan(false);
    let (live_actions, live_calls) = plan(true);
    assert_eq!(
        live_actions, full_actions,
        "leaving ended rows out changed the plan"
    );
    assert_eq!(live_calls.len(), full_calls.len());
    assert!(full_calls.iter().all(|c| c.rows == 300));
    let full: usize = full_calls.iter().map(|c| c.rows).sum();
    let live: usize = live_calls.iter().map(|c| c.rows).sum();
    assert!(
        live < full,
        "no rollout ended: the test does not test ({live} of {full})"
    );
    // Each compacted call asks for the running rows' members, in row order: a subsequence
    // of the full call's.
    for (l, f) in live_calls.iter().zip(&full_calls) {
        let mut rest = f.members.iter();
        assert!(
            l.members.iter().all(|m| rest.any(|x| x == m)),
            "members out of order"
        );
        assert_eq!(l.members.len(), l.rows);
    }
}
