use transam_env::Environment;
use transam_models::data::Transitions;
use transam_models::dynamics::Batch;
use transam_models::ensemble::EnsembleConfig;
use transam_models::transam::{AggregationMode, TransAm, TransAmConfig};
use transam_models::{Dynamics, ModelError};
use transam_planner::Objective;
use transam_sim::{PegInHoleSim, STATE_DIM, SimConfig};

use super::checkpoint::Checkpoint;
use super::diagnostics::{OneStepError, one_step_error, stop_foresight};
use super::records::{NearLimitError, StopForesight};
use super::*;

/// Lowers a state's gripper and peg bottom (`gripper_y`, `peg_bottom_y`) by `drop` su,
/// the wrist staying put: every vertical spring stretches by `drop`.
fn drop_gripper(state: &mut [f32], drop: f32) {
    state[5] -= drop;
    state[7] -= drop;
}

/// Two members: member 0 predicts the gripper and peg dropped 0.5 su below the wrist
/// (every vertical spring stretched past its 0.2 su limit), member 1 predicts no motion.
struct OneMemberForeseesStops;

impl Dynamics for OneMemberForeseesStops {
    fn state_dim(&self) -> usize {
        STATE_DIM
    }
    fn action_dim(&self) -> usize {
        3
    }
    fn ensemble_size(&self) -> usize {
        2
    }
    fn predict(&mut self, batch: Batch<'_>, next: &mut [f32]) -> Result<(), ModelError> {
        let n = batch.rows(STATE_DIM, 3, next)?;
        next.copy_from_slice(batch.states);
        for r in 0..n {
            if batch.members[r] == 0 {
                drop_gripper(&mut next[r * STATE_DIM..(r + 1) * STATE_DIM], 0.5);
            }
        }
        Ok(())
    }
}

/// The barrier charges a predicted state once per tightened limit it crosses, and
/// nothing below the loosest: the gripper dropped by δ below the settled pose
/// stretches the vertical springs by δ plus the sag (≈ 0.005 su), against the levels'
/// deflection limits 0.14, 0.16 and 0.18 su.
#[test]
fn safety_barrier_charges_each_tightened_limit_a_predicted_state_crosses() {
    let mut env = PegInHoleSim::new(SimConfig::default(), 0.3).unwrap();
    let state = env.reset(1).unwrap();
    let drops = [0.0f32, 0.1, 0.15, 0.17, 0.19];
    let n = drops.len();
    let states: Vec<f32> = state.iter().copied().cycle().take(n * STATE_DIM).collect();
    let actions = vec![0.0f32; n * 3];
    let mut next = states.clone();
    for (r, drop) in drops.iter().enumerate() {
        drop_gripper(&mut next[r * STATE_DIM..(r + 1) * STATE_DIM], *drop);
    }
    let rewards = |barrier: f32| {
        let mut out = vec![0.0f32; n];
        EnvObjective::new(&env, 0, barrier).reward(&states, &actions, &next, &mut out);
        out
    };
    let plain = rewards(0.0);
    let barred = rewards(0.25);
    let charged: Vec<f32> = plain.iter().zip(&barred).map(|(p, b)| p - b).collect();
    for (got, want) in charged.iter().zip([0.0, 0.0, 0.25, 0.5, 0.75]) {
        assert!((got - want).abs() < 1e-6, "{charged:?}");
    }
    // None of them is a stop at the driver's own limit: the barrier is all that differs.
    let mut ends = vec![None; n];
    env.termination_batch(&states, &actions, &next, 1, 0.0, &mut ends)
        .unwrap();
    assert!(ends.iter().all(Option::is_none), "{ends:?}");
}

/// The session `transam run`'s session options `args` describe.
fn session_from_flags(args: &[&str]) -> SessionConfig {
    use clap::Parser;
    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        session: crate::cli::common::SessionArgs,
    }
    let cli = Cli::parse_from(std::iter::once("t").chain(args.iter().copied()));
    cli.session.to_config(Method::Transam, 0)
}

/// A session planned without the barrier serialises as before it existed, so its
/// checkpoint fingerprint and recorded results are unchanged; one with it names it.
#[test]
fn the_barrier_enters_the_fingerprint_only_when_set() {
    let config = |args: &[&str]| serde_json::to_value(session_from_flags(args)).unwrap();
    let default = config(&[]);
    assert!(default.get("safety_barrier").is_none());
    let set = config(&["--safety-barrier", "0.02"]);
    assert_eq!(set["safety_barrier"], serde_json::json!(0.02f32));
    // A recorded configuration without the field reads back as no barrier.
    let back: SessionConfig = serde_json::from_value(default).unwrap();
    assert_eq!(back.safety_barrier, 0.0);
}

/// A session planned with the default CEM serialises as before optimisers could be
/// chosen (so its fingerprint and recorded results are unchanged); `--optimizer icem`
/// names the optimiser and its parameters, and so fingerprints differently.
#[test]
fn the_optimizer_enters_the_fingerprint_only_when_not_cem() {
    let config = session_from_flags;
    let instance = transam_env::InstanceDescription {
        driver: "sim".into(),
        phi: 0.3,
        params: serde_json::Map::new(),
    };
    let default = config(&[]);
    let json = serde_json::to_value(&default).unwrap();
    assert!(json["planner"].get("optimizer").is_none(), "{json}");
    assert_eq!(
        crate::mbrl::fingerprint(&default, &instance, &[]).unwrap(),
        crate::mbrl::fingerprint(&config(&["--optimizer", "cem"]), &instance, &[]).unwrap()
    );
    let icem = config(&["--optimizer", "icem:population=150"]);
    let json = serde_json::to_value(&icem).unwrap();
    assert_eq!(json["planner"]["optimizer"]["icem"]["population"], 150);
    assert_ne!(
        crate::mbrl::fingerprint(&default, &instance, &[]).unwrap(),
        crate::mbrl::fingerprint(&icem, &instance, &[]).unwrap()
    );
}

/// Predicts the gripper and the peg's bottom dropped by this much (su), nothing else
/// moving: at 0 its error on a transition is the transition's own motion.
struct Dropped(f32);

impl Dynamics for Dropped {
    fn state_dim(&self) -> usize {
        STATE_DIM
    }
    fn action_dim(&self) -> usize {
        3
    }
    fn ensemble_size(&self) -> usize {
        1
    }
    fn predict(&mut self, batch: Batch<'_>, next: &mut [f32]) -> Result<(), ModelError> {
        batch.rows(STATE_DIM, 3, next)?;
        next.copy_from_slice(batch.states);
        for row in next.chunks_exact_mut(STATE_DIM) {
            drop_gripper(row, self.0);
        }
        Ok(())
    }
}

/// The near-limit error takes exactly the transitions whose true next state is within
/// the near-limit margin of a safety limit (0.15 su of the springs' 0.2; a stop past
/// the limit among them), and the episode's error is unchanged by it. The optimism is
/// the driver's reward of the prediction less that of the truth; the contact subsets
/// follow the driver's flags.
#[test]
fn near_limit_error_is_the_error_on_the_transitions_near_a_limit() {
    let mut env = PegInHoleSim::new(SimConfig::default(), 0.3).unwrap();
    let state = env.reset(1).unwrap();
    // The gripper and the peg's bottom dropped δ below the settled pose stretch the
    // vertical springs by δ plus the sag (≈ 0.005 su).
    let drops = [0.0f32, 0.1, 0.13, 0.17, 0.3];
    let n = drops.len();
    let mut buffer = Transitions::new(STATE_DIM, 3);
    let mut gains = Vec::new();
    for drop in drops {
        let mut next = state.clone();
        drop_gripper(&mut next, drop);
        buffer.push(&state, &[0.0; 3], &next).unwrap();
        // What a model that predicts no motion gains over the truth.
        gains.push(f64::from(env.reward_of(&state)) - f64::from(env.reward_of(&next)));
    }
    // Each row's squared error is 2 δ² over D = 8 dimensions.
    let mse = |ds: &[f32]| {
        ds.iter().map(|&d| 2.0 * f64::from(d).powi(2)).sum::<f64>() / (ds.len() * STATE_DIM) as f64
    };
    let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len() as f64;
    let contact = [false, true, true, false, true];
    let all = one_step_error(&mut Dropped(0.0), &env, &buffer, 0, &contact).unwrap();
    // f32 states: equal to about 1e-6 relative.
    let close = |got: f64, want: f64| (got - want).abs() < 1e-5 * want.abs().max(1e-3);
    assert!(close(all.model_error.unwrap(), mse(&drops)));
    assert!(close(all.reward_optimism.unwrap(), mean(&gains)));
    let near = all.near_limit.unwrap();
    assert_eq!((near.rows, near.predicted_near), (2, 0));
    assert!(close(near.model_error.unwrap(), mse(&[0.17, 0.3])));
    assert!(close(near.reward_optimism.unwrap(), mean(&gains[3..])));
    // In contact: rows 1, 2 and 4; entering it: rows 1 and 4.
    let touch = all.contact.unwrap();
    assert_eq!((touch.rows, touch.entries), (3, 2));
    let pick = |xs: &[f64], rows: &[usize]| rows.iter().map(|&r| xs[r]).collect::<Vec<_>>();
    assert!(close(touch.model_error.unwrap(), mse(&[0.1, 0.13, 0.3])));
    assert!(close(
        touch.reward_optimism.unwrap(),
        mean(&pick(&gains, &[1, 2, 4]))
    ));
    assert!(close(
        touch.entry_optimism.unwrap(),
        mean(&pick(&gains, &[1, 4]))
    ));
    // A model that always predicts a load near the limit sees both coming.
    let loaded = one_step_error(&mut Dropped(0.17), &env, &buffer, 0, &[]).unwrap();
    assert_eq!(loaded.near_limit.unwrap().predicted_near, 2);
    // From the third row on; none near a limit in the first two.
    let tail = one_step_error(&mut Dropped(0.0), &env, &buffer, 3, &contact[3..]).unwrap();
    assert_eq!(tail.near_limit.unwrap().rows, 2);
    assert_eq!(tail.contact.unwrap().entries, 1);
    let mut free = Transitions::new(STATE_DIM, 3);
    free.push(&state, &[0.0; 3], &state).unwrap();
    let exact = one_step_error(&mut Dropped(0.0), &env, &free, 0, &[]).unwrap();
    assert_eq!(exact.reward_optimism, Some(0.0));
    assert_eq!(
        exact.near_limit,
        Some(NearLimitError {
            rows: 0,
            predicted_near: 0,
            model_error: None,
            reward_optimism: None,
        })
    );
    assert_eq!(exact.contact.unwrap().rows, 0);
    assert_eq!(exact.contact.unwrap().entry_optimism, None);
    let none = one_step_error(&mut Dropped(0.0), &env, &buffer, n, &[]).unwrap();
    assert_eq!(
        none,
        OneStepError {
            model_error: None,
            reward_optimism: None,
            near_limit: None,
            contact: None
        }
    );
}

/// A checkpoint whose session ran with a removed option (here `--shield`, by the
/// fingerprint revision 5148485 gave it) is refused naming the flag.
#[test]
fn a_checkpoint_written_with_a_removed_option_is_refused_naming_the_flag() {
    let mut env = PegInHoleSim::new(SimConfig::default(), 0.3).unwrap();
    let config = SessionConfig {
        method: Method::Scratch,
        episodes: 1,
        aux: EnsembleConfig {
            members: 2,
            hidden: vec![8, 8],
            ..EnsembleConfig::default()
        },
        ..SessionConfig::default()
    };
    let stored =
        crate::removed::legacy_fingerprint(&config, &env.describe(), &[], "shield", "true")
            .unwrap();
    let model_config = TransAmConfig {
        mode: AggregationMode::Scratch,
        aux: config.aux.clone(),
        agg_lr: None,
        aux_init: config.aux_init,
    };
    let model = TransAm::new(Vec::new(), STATE_DIM, 3, &model_config, 0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("session-0.ckpt");
    Checkpoint {
        fingerprint: stored,
        records: Vec::new(),
        buffer: Transitions::new(STATE_DIM, 3),
        model: model.snapshot(),
    }
    .save(&path)
    .unwrap();
    let run = run_session(
        &mut env,
        Vec::new(),
        &[],
        &config,
        Some(&path),
        true,
        &mut |_| {},
    );
    let Err(err) = run else {
        panic!("resumed a checkpoint of another session");
    };
    let err = err.to_string();
    assert!(
        err.contains("was written with --shield, which transam no longer has"),
        "{err}"
    );
}

#[test]
fn stop_foresight_counts_each_members_predicted_stops() {
    let mut env = PegInHoleSim::new(SimConfig::default(), 0.3).unwrap();
    let state = env.reset(1).unwrap();
    let states: Vec<f32> = state.iter().copied().cycle().take(3 * STATE_DIM).collect();
    let actions = vec![0.0f32; 3 * 3];
    let mut model = OneMemberForeseesStops;

    let stopped = stop_foresight(&mut model, &env, &states, &actions, true).unwrap();
    assert_eq!(
        stopped,
        StopForesight {
            members: 2,
            stop_members: Some(1),
            false_stops: 2,
            other_predictions: 4,
            // Member 0's rollouts stop on their first step, member 1's never.
            stop_members_ahead: [Some(1), Some(1)],
        }
    );
    let not_stopped = stop_foresight(&mut model, &env, &states, &actions, false).unwrap();
    assert_eq!(not_stopped.stop_members, None);
    assert_eq!(not_stopped.stop_members_ahead, [None, None]);
    // Two rows: a stop two steps ahead can be asked, three cannot.
    let short = stop_foresight(
        &mut model,
        &env,
        &states[..2 * STATE_DIM],
        &actions[..2 * 3],
        true,
    )
    .unwrap();
    assert_eq!(short.stop_members_ahead, [Some(1), None]);
    assert_eq!(
        (not_stopped.false_stops, not_stopped.other_predictions),
        (3, 6)
    );
}
