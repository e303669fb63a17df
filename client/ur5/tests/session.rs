//! Full sessions against the emulator on loopback, through the `Environment` trait.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_env::{Environment, Termination};
use transam_testkit::ur5::{cell_config, emulator};
use transam_ur5::Ur5Env;
use transam_ur5::driver::STATE_DIM;

#[test]
fn two_random_episodes_and_a_scripted_insertion() {
    let emu = emulator(0.0);
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("steps.jsonl");
    let mut env = Ur5Env::connect(cell_config(&emu, 0.0, Some(&log))).unwrap();
    assert_eq!(env.spec().state_dim, STATE_DIM);
    let instance = env.describe();
    assert_eq!(instance.driver, "ur5");
    // The instance is the task (hole, limits, ...), not where the cell is on the network.
    assert_eq!(instance.params["hole"]["phi"], 0.0);
    assert!(instance.params["limits"]["max_steps"].is_u64());
    assert!(!instance.params.contains_key("controller"), "{instance:?}");
    assert!(!instance.params.contains_key("log_path"), "{instance:?}");
    // The default budget is fitted to the planner: 1.5 × its worst step (here a stand-in's
    // 40 ms), before any episode. Until then each command goes out at once.
    assert_eq!(env.compute_budget_ms(), 0.0);
    assert!(env.compute_calibration_steps() > 0);
    assert_eq!(env.fit_compute_budget(40.0).unwrap(), 60.0);

    // Two episodes of random actions, at most 8 steps each to keep the test short.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let bound = env.spec().action_high[0];
    let mut steps_total = 0;
    for episode in 0..2u64 {
        let s0 = env.reset(episode).unwrap();
        assert_eq!(s0.len(), STATE_DIM);
        // The start pose is about reset.height (1.5 cm = 1.5 units) above the hole.
        assert!((s0[11] - 1.5).abs() < 0.1, "p_arm_z {}", s0[11]);
        assert!(
            s0[12..15].iter().all(|f| f.abs() < 0.1),
            "biased force at start {:?}",
            &s0[12..15]
        );
        for _ in 0..8 {
            let a: Vec<f32> = (0..3).map(|_| rng.random_range(-bound..=bound)).collect();
            let step = env.step(&a).unwrap();
            steps_total += 1;
            assert_eq!(step.state.len(), STATE_DIM);
            let mut r = [0.0f32];
            env.reward_batch(&[], &a, &step.state, &mut r);
            assert_eq!(r[0], step.reward);
            if step.done {
                break;
            }
        }
    }
    // The emulator saw the motion commands, and the period held 5 Hz.
    assert!(emu.commands().iter().any(|c| c.is_motion()));
    let periods = env.step_periods();
    assert!(!periods.is_empty());
    let p50 = transam_ur5::driver::percentile(periods, 50.0);
    assert!((p50 - 0.2).abs() < 0.02, "median step period {p50}");

    // A scripted insertion: centre over the hole, then descend.
    let mut state = env.reset(5).unwrap();
    let mut outcome = None;
    let reward = env.reward();
    let start_reward = reward.of_state(&state);
    let mut last_reward = f32::NAN;
    for t in 1..=100 {
        // State positions are in cm (scaling.position = 0.01 m).
        let (ex, ey) = (-state[0] * 0.01, -state[1] * 0.01);
        let lateral = (ex * ex + ey * ey).sqrt();
        let vz = if lateral < 0.0003 { -0.004 } else { 0.0 };
        let a = [
            (ex * 2.0).clamp(-0.005, 0.005),
            (ey * 2.0).clamp(-0.005, 0.005),
            vz,
        ];
        let step = env.step(&a).unwrap();
        // The planner's predicate on the state the arm reached agrees with the driver:
        // it goes on while the arm does and sees the insertion when the driver does.
        let mut ends = [None];
        env.termination_batch(&state, &a, &step.state, t, 0.0, &mut ends)
            .unwrap();
        match &step.info.termination {
            None => assert_eq!(ends[0], None, "step {t}: {:?}", step.state),
            Some(Termination::Success) => assert_eq!(ends[0], Some(0.0)),
            Some(other) => panic!("scripted insertion ended {other:?}"),
        }
        state = step.state;
        last_reward = step.reward;
        if step.done {
            outcome = step.info.termination.clone();
            break;
        }
    }
    assert_eq!(outcome, Some(Termination::Success), "scripted insertion");
    // Eq. (6) is highest in the hole: the inserted peg scores better than the start pose
    // (1.5 cm above the entry, 2.5 cm from the rest point on the bottom) and better than
    // a peg hovering at the entry (1 cm = 1 unit from the rest point: reward −1).
    assert!(
        last_reward > -0.2 && last_reward > start_reward,
        "inserted {last_reward}, start {start_reward}"
    );
    assert!(
        (start_reward + 2.5f32.powi(2)).abs() < 0.3,
        "start {start_reward}"
    );
    assert!(emu.status().inserted_depth > 0.007);

    // One JSONL row per step plus one per reset, each a JSON object.
    let text = std::fs::read_to_string(&log).unwrap();
    let rows: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let steps = rows.iter().filter(|r| r["event"] == "step").count();
    assert!(steps > steps_total);
    let last = rows.last().unwrap();
    assert_eq!(last["termination"]["kind"], "success");
    assert!(last["clamped"].is_array() && last["safety_mode"] == 1);
    // Every command waited for the compute budget after the sample it was planned on (the
    // random actions here take no time), so the latency is the budget, never less.
    let budget = env.compute_budget_ms();
    assert_eq!(budget, 60.0, "fitted before the session");
    for r in rows.iter().filter(|r| r["event"] == "step") {
        let latency = r["command_latency_ms"].as_f64().unwrap();
        assert!(
            latency >= budget - 0.5,
            "command {latency} ms after its sample: {r}"
        );
    }
}

#[test]
fn gripper_pose_from_natnet_motion_capture() {
    let emu = emulator(0.1745);
    let mut cfg = cell_config(&emu, 0.1745, None);
    cfg.gripper.source = transam_ur5::config::GripperSource::Natnet;
    cfg.gripper.natnet_interface = std::net::Ipv4Addr::LOCALHOST;
    cfg.gripper.natnet_port = 0;
    let mut env = Ur5Env::connect(cfg).unwrap();
    // Without frames the pose is stale and reset refuses to start.
    let err = env.reset(0).unwrap_err().to_string();
    assert!(err.contains("motion capture"), "{err}");
    emu.set_natnet_target(env.natnet_addr());
    let s0 = env.reset(0).unwrap();
    let peg = emu.status().peg;
    let hole = transam_ur5::peg::PegModel::default().hole_position;
    for k in 0..3 {
        // NatNet carries f32 positions: agreement to well under a micrometre in cm units.
        assert!(
            (f64::from(s0[k]) - (peg[k] - hole[k]) / 0.01).abs() < 1e-3,
            "axis {k}: {s0:?} vs {peg:?}"
        );
    }
    // Tool pointing down: roll = ±π, so sin(roll) ≈ 0 and cos(roll) ≈ -1.
    assert!(s0[3].abs() < 0.01 && (s0[4] + 1.0).abs() < 0.01, "{s0:?}");
    let step = env.step(&[0.0, 0.0, -0.005]).unwrap();
    assert!(
        step.state[2] < s0[2],
        "moved down: {} -> {}",
        s0[2],
        step.state[2]
    );
    // Motion capture lost mid-episode: the episode ends on the stale gripper pose.
    emu.set_natnet_target(None);
    std::thread::sleep(std::time::Duration::from_millis(150));
    let step = env.step(&[0.0, 0.0, 0.0]).unwrap();
    match step.info.termination {
        Some(Termination::Safety { reason }) => {
            assert!(reason.contains("motion capture"), "{reason}")
        }
        other => panic!("expected a stale-sensor ending, got {other:?}"),
    }
}

#[test]
fn the_termination_predicate_flags_what_the_state_shows_unsafe() {
    let emu = emulator(0.0);
    let env = Ur5Env::connect(cell_config(&emu, 0.0, None)).unwrap();
    let limits = env.config().limits.clone();
    let scaling = env.config().scaling.clone();
    // Row 0: 1.5 cm above the hole, no force (goes on). Row 1: force above the limit.
    // Row 2: gripper beyond the distance limit.
    let mut rows = vec![0.0f32; 3 * STATE_DIM];
    for r in 0..3 {
        rows[r * STATE_DIM + 2] = 1.5;
    }
    rows[STATE_DIM + 14] = (1.5 * limits.force_limit / scaling.force) as f32;
    rows[2 * STATE_DIM] = (1.5 * limits.distance_limit / scaling.position) as f32;
    let mut ends = [None; 3];
    env.termination_batch(&[], &[], &rows, 1, 0.0, &mut ends)
        .unwrap();
    assert_eq!(ends[0], None);
    let reward = env.reward();
    for r in 1..3 {
        let charge = ends[r].unwrap_or_else(|| panic!("row {r} not flagged"));
        let expected = reward.of_state(&rows[r * STATE_DIM..(r + 1) * STATE_DIM])
            * (limits.max_steps - 1) as f32;
        assert!(
            (charge - expected).abs() <= 1e-4 * expected.abs(),
            "row {r}: {charge} vs {expected}"
        );
    }
    // A limit margin m judges the limits at (1 − m)·limit: 0.9 of the force limit goes
    // on with the driver's own rule and ends with m = 0.2; margins outside [0, 1) are
    // refused.
    let mut near = vec![0.0f32; STATE_DIM];
    near[2] = 1.5;
    near[14] = (0.9 * limits.force_limit / scaling.force) as f32;
    let mut ends = [None];
    env.termination_batch(&[], &[], &near, 1, 0.0, &mut ends)
        .unwrap();
    assert_eq!(ends[0], None);
    env.termination_batch(&[], &[], &near, 1, 0.2, &mut ends)
        .unwrap();
    assert!(ends[0].is_some_and(|c| c < 0.0), "{:?}", ends[0]);
    let err = env
        .termination_batch(&[], &[], &near, 1, 1.0, &mut ends)
        .unwrap_err();
    assert!(err.to_string().contains("limit_margin"), "{err}");
    // At the step limit every row ends, at no extra charge.
    let mut ends = [None; 3];
    env.termination_batch(&[], &[], &rows, limits.max_steps, 0.0, &mut ends)
        .unwrap();
    assert_eq!(ends[0], Some(0.0));
    // Rows of another width are refused, naming the driver.
    let err = env
        .termination_batch(&[], &[], &rows[..40], 1, 0.0, &mut [None; 3])
        .unwrap_err();
    assert!(
        err.to_string().contains("ur5 termination predicate"),
        "{err}"
    );
}
