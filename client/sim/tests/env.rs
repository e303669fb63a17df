//! Contract tests of the simulator as an environment driver.
#![allow(clippy::unwrap_used)]

use transam_env::{EnvError, Environment, Termination};
use transam_sim::{PAPER_PHIS, PegInHoleSim, RandomPolicy, SimConfig};

fn sim(phi: f64) -> PegInHoleSim {
    PegInHoleSim::new(SimConfig::default(), phi).unwrap()
}

fn field_of(err: EnvError) -> String {
    match err {
        EnvError::InvalidParameter { field, .. } => field,
        other => panic!("expected InvalidParameter, got {other:?}"),
    }
}

/// `n` actions of the random policy seeded by `seed`.
fn random_actions(env: &PegInHoleSim, seed: u64, n: usize) -> Vec<[f32; 3]> {
    let mut policy = RandomPolicy::new(env.spec(), seed);
    (0..n)
        .map(|_| {
            let mut a = [0.0f32; 3];
            policy.act_into(&mut a);
            a
        })
        .collect()
}

/// Replays a seeded random action sequence; returns every state bit pattern.
fn rollout_bits(phi: f64, seed: u64, steps: usize) -> Vec<u32> {
    let mut env = sim(phi);
    let mut bits: Vec<u32> = env
        .reset(seed)
        .unwrap()
        .iter()
        .map(|v| v.to_bits())
        .collect();
    let actions = random_actions(&env, 99, steps);
    bits.extend(step_bits(&mut env, &actions));
    bits
}

#[test]
fn replay_is_bit_identical_per_seed() {
    let a = rollout_bits(0.3, 7, 40);
    let b = rollout_bits(0.3, 7, 40);
    assert!(a.len() > 8 * 30);
    assert_eq!(a, b);
    // Reusing one driver gives the same episode as a fresh one (reset rebuilds the world).
    let mut env = sim(0.3);
    env.reset(123).unwrap();
    let mut policy = RandomPolicy::new(env.spec(), 5);
    let mut act = [0.0f32; 3];
    for _ in 0..10 {
        policy.act_into(&mut act);
        env.step(&act).unwrap();
    }
    let again: Vec<u32> = env.reset(7).unwrap().iter().map(|v| v.to_bits()).collect();
    assert_eq!(again[..], a[..8]);
}

#[test]
fn seeds_give_different_initial_positions_above_the_surface() {
    for &phi in &PAPER_PHIS {
        let mut env = sim(phi);
        let frame = env.hole_frame();
        let mut seen = Vec::new();
        for seed in 0..20 {
            let s = env.reset(seed).unwrap();
            let [_, height] = frame.to_hole([s[6], s[7]]);
            assert!(
                height > 0.5,
                "phi {phi} seed {seed}: peg starts {height} above the surface"
            );
            seen.push((s[6], s[7]));
        }
        seen.sort_by(|a, b| a.partial_cmp(b).unwrap());
        seen.dedup();
        assert_eq!(seen.len(), 20, "every seed gives its own start");
    }
}

#[test]
fn same_action_differs_across_phi_only_in_contact() {
    // Same world-frame start for every φ: wrist vertical, peg bottom 0.25 su above the
    // hole's entrance (clear of every surface). Push straight down.
    let action = [0.0f32, -0.5, 0.0];
    let phis = [-0.6, -0.3, 0.0, 0.3, 0.6];
    let mut runs: Vec<Vec<(Vec<f32>, bool)>> = Vec::new();
    for &phi in &phis {
        let mut env = sim(phi);
        let s0 = env.reset_to_pose([0.0, 0.25], 0.0).unwrap();
        let mut run = vec![(s0, false)];
        for _ in 0..8 {
            let step = env.step(&action).unwrap();
            run.push((step.state, step.info.contact));
            if step.done {
                break;
            }
        }
        runs.push(run);
    }
    // Before any instance touches, all instances are bit-identical: the instances differ
    // only through contact.
    let first_contact = runs
        .iter()
        .map(|r| r.iter().position(|(_, c)| *c).unwrap_or(usize::MAX))
        .min()
        .unwrap();
    eprintln!("first contact at step {first_contact}");
    assert!(
        (2..8).contains(&first_contact),
        "first contact at step {first_contact}"
    );
    for t in 0..first_contact {
        for r in &runs[1..] {
            assert_eq!(r[t].0, runs[0][t].0, "step {t} differs before contact");
        }
    }
    // Within three steps of the first contact, the instances are measurably apart (su):
    // without a chamfer the first touch is a graze, the push that follows is what differs.
    for i in 0..phis.len() {
        for j in (i + 1)..phis.len() {
            let diff = (first_contact + 1..=first_contact + 3)
                .map(|t| {
                    let (a, b) = (
                        &runs[i][t.min(runs[i].len() - 1)].0,
                        &runs[j][t.min(runs[j].len() - 1)].0,
                    );
                    a.iter()
                        .zip(b)
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0f32, f32::max)
                })
                .fold(0.0f32, f32::max);
            eprintln!(
                "phi {} vs {}: max |difference| {diff:.4} su within 3 steps of contact",
                phis[i], phis[j]
            );
            assert!(
                diff > 1e-2,
                "phi {} vs {}: next states differ by only {diff}",
                phis[i],
                phis[j]
            );
        }
    }
}

#[test]
fn step_before_reset_and_after_done_are_errors() {
    let mut env = sim(0.0);
    assert!(matches!(
        env.step(&[0.0, 0.0, 0.0]),
        Err(EnvError::NotRunning)
    ));
    env.reset(1).unwrap();
    let mut steps = 0;
    loop {
        let s = env.step(&[0.0, 0.0, 0.0]).unwrap();
        steps += 1;
        if s.done {
            assert_eq!(s.info.termination, Some(Termination::StepLimit));
            break;
        }
    }
    assert_eq!(steps, env.spec().max_steps);
    assert!(matches!(
        env.step(&[0.0, 0.0, 0.0]),
        Err(EnvError::NotRunning)
    ));
}

#[test]
fn bad_actions_are_rejected_before_physics() {
    let mut env = sim(0.3);
    let s0 = env.reset(4).unwrap();
    assert_eq!(
        field_of(env.step(&[f32::NAN, 0.0, 0.0]).unwrap_err()),
        "action[0] (v_x)"
    );
    assert_eq!(
        field_of(env.step(&[0.0, 1.5, 0.0]).unwrap_err()),
        "action[1] (v_y)"
    );
    assert_eq!(
        field_of(env.step(&[0.0, 0.0, f32::INFINITY]).unwrap_err()),
        "action[2] (omega)"
    );
    assert_eq!(field_of(env.step(&[0.0, 0.0]).unwrap_err()), "action");
    // The episode continues untouched after a refused action.
    assert_eq!(env.state().to_vec(), s0);
    assert!(env.step(&[0.1, 0.0, 0.0]).is_ok());
}

#[test]
fn bad_parameters_are_rejected_with_the_field_named() {
    use std::f64::consts::FRAC_PI_2;
    let ok = SimConfig::default();
    for phi in [FRAC_PI_2, -FRAC_PI_2, 2.0, f64::NAN, f64::INFINITY] {
        assert_eq!(
            field_of(PegInHoleSim::new(ok.clone(), phi).unwrap_err()),
            "phi"
        );
    }
    type Edit = Box<dyn Fn(&mut SimConfig)>;
    let cases: Vec<(Edit, &str)> = vec![
        (Box::new(|c| c.springs[3].hertz = 0.0), "springs[3].hertz"),
        (Box::new(|c| c.springs[0].hertz = -4.0), "springs[0].hertz"),
        (
            Box::new(|c| c.springs[7].damping_ratio = f32::NAN),
            "springs[7].damping_ratio",
        ),
        (
            Box::new(|c| c.springs[2].rest_length = 0.0),
            "springs[2].rest_length",
        ),
        (
            Box::new(|c| c.springs[5].wrist_anchor[1] = f32::NAN),
            "springs[5].wrist_anchor[1]",
        ),
        (Box::new(|c| c.gripper_mass = f32::NAN), "gripper_mass"),
        (Box::new(|c| c.peg_mass = 0.0), "peg_mass"),
        (Box::new(|c| c.time_step = 0.0), "time_step"),
        (Box::new(|c| c.time_step = f32::NAN), "time_step"),
        (Box::new(|c| c.sub_steps = 0), "sub_steps"),
        (Box::new(|c| c.friction = -0.1), "friction"),
        (Box::new(|c| c.hole_clearance = 0.0), "hole_clearance"),
        (Box::new(|c| c.surface_thickness = 0.3), "surface_thickness"),
        (
            Box::new(|c| c.max_linear_speed = f32::INFINITY),
            "max_linear_speed",
        ),
        (Box::new(|c| c.init_height_max = 0.1), "init_height_max"),
        (Box::new(|c| c.max_steps = 0), "max_steps"),
    ];
    for (edit, field) in cases {
        let mut c = ok.clone();
        edit(&mut c);
        assert_eq!(field_of(PegInHoleSim::new(c, 0.0).unwrap_err()), field);
    }
}

#[test]
fn description_round_trips_and_rebuilds_the_instance() {
    let mut config = SimConfig {
        friction: 0.45,
        ..SimConfig::default()
    };
    config.springs[1].hertz = 6.5;
    let mut a = PegInHoleSim::new(config.clone(), -0.6).unwrap();
    let d = a.describe();
    assert_eq!(d.driver, "sim");
    assert_eq!(d.phi, -0.6);
    assert!(d.params.contains_key("springs") && d.params.contains_key("time_step"));
    let json = serde_json::to_string(&d).unwrap();
    let back: transam_env::InstanceDescription = serde_json::from_str(&json).unwrap();
    let mut b = PegInHoleSim::from_description(&back).unwrap();
    assert_eq!(b.config(), &config);
    assert_eq!(a.reset(3).unwrap(), b.reset(3).unwrap());
    assert_eq!(
        a.step(&[0.2, -0.3, 0.1]).unwrap(),
        b.step(&[0.2, -0.3, 0.1]).unwrap()
    );

    let mut wrong = d.clone();
    wrong.driver = "ur5".into();
    assert_eq!(
        field_of(PegInHoleSim::from_description(&wrong).unwrap_err()),
        "driver"
    );
    let mut bad = d.clone();
    bad.params
        .insert("peg_mass".into(), serde_json::json!(-1.0));
    assert_eq!(
        field_of(PegInHoleSim::from_description(&bad).unwrap_err()),
        "peg_mass"
    );
    let mut unknown = d;
    unknown
        .params
        .insert("pegmass".into(), serde_json::json!(1.0));
    assert_eq!(
        field_of(PegInHoleSim::from_description(&unknown).unwrap_err()),
        "params"
    );
}

#[test]
fn reward_batch_matches_step_reward_and_success_threshold() {
    let mut env = sim(0.6);
    let s0 = env.reset(2).unwrap();
    let mut states = s0.clone();
    let mut rewards = Vec::new();
    let mut next = Vec::new();
    let mut prev = s0;
    for k in 0..5 {
        let step = env.step(&[0.1 * k as f32, -0.2, 0.05]).unwrap();
        rewards.push(step.reward);
        next.extend_from_slice(&step.state);
        if k < 4 {
            states.extend_from_slice(&step.state);
        }
        prev = step.state;
    }
    let _ = prev;
    let mut out = vec![0.0; 5];
    env.reward_batch(&states, &[0.0; 15], &next, &mut out);
    assert_eq!(out, rewards);
    // The goal itself scores zero; rewards are negative elsewhere.
    let g = env.hole_frame().goal;
    let n = env.hole_frame().n;
    let at_goal = [0.0, 0.0, 0.0, 0.0, g[0] + n[0], g[1] + n[1], g[0], g[1]];
    assert!(env.reward_of(&at_goal).abs() < 1e-6);
    assert!(rewards.iter().all(|r| *r < -0.5));
}

#[test]
fn random_actions_almost_never_succeed() {
    let mut successes = 0;
    let mut episodes = 0;
    for &phi in &[-0.9, 0.0, 0.6] {
        let mut env = sim(phi);
        for seed in 0..30 {
            env.reset(seed).unwrap();
            let mut policy = RandomPolicy::new(env.spec(), 1000 + seed);
            let mut a = [0.0f32; 3];
            loop {
                policy.act_into(&mut a);
                let s = env.step(&a).unwrap();
                if s.done {
                    successes += usize::from(s.info.success);
                    break;
                }
            }
            episodes += 1;
        }
    }
    assert!(
        successes * 50 <= episodes,
        "{successes}/{episodes} random episodes succeeded"
    );
}

/// The planner's predicate applied to the states `step` returned ends exactly the episodes
/// `step` ended, and charges what `step` charged beyond the state's reward.
#[test]
fn termination_batch_agrees_with_step() {
    let (mut safety, mut goes_on, mut near_stops) = (0, 0, 0);
    // What a safety stop in state `s` after `t` steps charges: the rest of the episode at
    // the state's reward.
    let r_stop = |env: &PegInHoleSim, s: &[f32], t: usize| {
        let mut r = [0.0f32];
        env.reward_batch(s, &[0.0; 3], s, &mut r);
        r[0] * (env.spec().max_steps - t) as f32
    };
    for (i, &phi) in PAPER_PHIS.iter().enumerate() {
        let mut env = sim(phi);
        for seed in 0..6u64 {
            let mut state = env.reset(seed).unwrap();
            let mut policy = RandomPolicy::new(env.spec(), 100 + seed + 10 * i as u64);
            let mut a = [0.0f32; 3];
            let down = env.spec().action_low[1];
            for t in 1..=env.spec().max_steps {
                policy.act_into(&mut a);
                // Pressing down half the time drives the peg into the surface: springs
                // deflect and stop the episode.
                if (seed + t as u64).is_multiple_of(2) {
                    a[1] = down;
                }
                let step = env.step(&a).unwrap();
                let mut ends = [None];
                env.termination_batch(&state, &a, &step.state, t, 0.0, &mut ends)
                    .unwrap();
                let mut r = [0.0f32];
                env.reward_batch(&state, &a, &step.state, &mut r);
                // With a safety margin m the predicate ends the same states plus those
                // within a factor 1 − m of a limit, at the same charge.
                let mut cautious = [None];
                env.termination_batch(&state, &a, &step.state, t, 0.25, &mut cautious)
                    .unwrap();
                let deflection = step
                    .info
                    .raw
                    .iter()
                    .find(|(k, _)| k == "max_spring_deflection")
                    .map(|(_, v)| *v as f32)
                    .unwrap();
                let peg = (step.state[6].powi(2) + step.state[7].powi(2)).sqrt();
                let near_limit = deflection > 0.2 * 0.75 || peg > 3.0 * 0.75;
                if step.info.termination.is_none() {
                    assert_eq!(cautious[0].is_some(), near_limit, "deflection {deflection}");
                    if let Some(charge) = cautious[0] {
                        near_stops += 1;
                        assert!(charge < 0.0);
                        assert!(
                            (charge - r_stop(&env, &step.state, t)).abs() <= 1e-4 * charge.abs()
                        );
                    }
                } else {
                    assert!(cautious[0].is_some());
                }
                match (&step.info.termination, ends[0]) {
                    (None, None) => goes_on += 1,
                    (Some(Termination::Safety { .. }), Some(charge)) => {
                        safety += 1;
                        assert!(charge <= 0.0, "a safety stop never pays, got {charge}");
                        assert!((r[0] + charge - step.reward).abs() <= 1e-4 * step.reward.abs());
                    }
                    (Some(Termination::Success | Termination::StepLimit), Some(charge)) => {
                        assert_eq!(charge, 0.0);
                        assert_eq!(r[0], step.reward);
                    }
                    (real, predicted) => panic!(
                        "φ={phi} seed {seed} step {t}: step ended {real:?}, predicate said {predicted:?}"
                    ),
                }
                state = step.state;
                if step.done {
                    break;
                }
            }
        }
    }
    assert!(
        safety > 10 && goes_on > 100 && near_stops > 5,
        "{safety} safety stops, {goes_on} steps, {near_stops} within the margin"
    );
}

#[test]
fn termination_batch_refuses_a_margin_outside_0_to_1() {
    let env = sim(0.0);
    let state = [0.0f32; 8];
    for margin in [-0.1, 1.0, f32::NAN] {
        let err = env
            .termination_batch(&state, &[0.0; 3], &state, 1, margin, &mut [None])
            .unwrap_err();
        assert!(err.to_string().contains("limit_margin"), "{err}");
    }
}

#[test]
fn termination_batch_refuses_rows_of_the_wrong_width() {
    let env = sim(0.0);
    let mut ends = [None; 2];
    let err = env
        .termination_batch(&[0.0; 16], &[0.0; 6], &[0.0; 14], 1, 0.0, &mut ends)
        .unwrap_err();
    assert!(
        err.to_string().contains("sim termination predicate"),
        "{err}"
    );
}

/// Steps `actions` from wherever `env` is; every state and reward bit pattern, to the
/// episode's end.
fn step_bits(env: &mut PegInHoleSim, actions: &[[f32; 3]]) -> Vec<u32> {
    let mut bits = Vec::new();
    for a in actions {
        let step = env.step(a).unwrap();
        bits.extend(step.state.iter().map(|v| v.to_bits()));
        bits.push(step.reward.to_bits());
        if step.done {
            break;
        }
    }
    bits
}

#[test]
fn restore_returns_to_the_snapshot_exactly() {
    // Into contact: straight down onto the surface, so that contacts and the springs'
    // solver state are part of what the snapshot must hold.
    let mut env = sim(0.3);
    env.reset(4).unwrap();
    for _ in 0..6 {
        env.step(&[0.0, -1.0, 0.0]).unwrap();
    }
    let snap = env.snapshot().unwrap();
    assert_eq!(snap.state(), env.state());
    let actions = random_actions(&env, 11, 12);
    let first = step_bits(&mut env, &actions);
    assert!(!first.is_empty());
    // Other rollouts in between (what the oracle planner does) leave no trace.
    for k in 0..3 {
        env.restore(&snap).unwrap();
        step_bits(&mut env, &[[0.5 * k as f32 - 0.5, 0.3, -0.2]; 4]);
    }
    env.restore(&snap).unwrap();
    assert_eq!(env.state(), snap.state());
    assert_eq!(env.steps_taken(), 6);
    assert_eq!(step_bits(&mut env, &actions), first);

    // A snapshot of an earlier episode is refused, naming it, and the episode goes on.
    env.reset(5).unwrap();
    assert_eq!(field_of(env.restore(&snap).unwrap_err()), "snapshot");
    env.step(&[0.0, 0.0, 0.0]).unwrap();
}
