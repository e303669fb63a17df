//! Fault tests against the emulator: each fault ends the episode through the Environment
//! trait with a Safety termination naming it, the driver stops the arm, and the emulator
//! receives no motion command after the stop.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] functions

use std::time::{Duration, Instant};

use transam_env::{Environment, Termination};
use transam_testkit::ur5::{cell_config, emulator};
use transam_ur5::Ur5Env;
use transam_ur5::emulator::{Emulator, Event};

/// Steps with a small motion until `steps` are done; the episode must still be running.
fn run_steps(env: &mut Ur5Env, steps: usize) {
    for _ in 0..steps {
        let s = env.step(&[0.002, -0.001, -0.001]).unwrap();
        assert!(!s.done, "episode ended early: {:?}", s.info.termination);
    }
}

/// Triggers `event` between two steps (while the "planner" computes), then steps until the
/// episode ends; returns the reason and the emulator time of the event.
fn fault_episode(emu: &Emulator, env: &mut Ur5Env, event: Event) -> (String, f64) {
    env.reset(3).unwrap();
    run_steps(env, 3);
    let t_event = emu.status().time;
    emu.trigger(event);
    // The planner's compute before the next step.
    std::thread::sleep(Duration::from_millis(60));
    for _ in 0..5 {
        let s = env.step(&[0.002, 0.0, -0.001]).unwrap();
        if s.done {
            match s.info.termination {
                Some(Termination::Safety { reason }) => return (reason, t_event),
                other => panic!("expected a safety ending, got {other:?}"),
            }
        }
    }
    panic!("the fault did not end the episode");
}

/// No motion command after controller time `t`; with `expect_stop`, the driver's stop
/// command arrives (it travels asynchronously, so wait for it a little).
fn no_motion_after(emu: &Emulator, t: f64, expect_stop: bool) {
    let deadline = Instant::now() + Duration::from_secs(1);
    loop {
        let cmds = emu.commands();
        let late: Vec<_> = cmds
            .iter()
            .filter(|c| c.time > t && c.is_motion())
            .collect();
        assert!(
            late.is_empty(),
            "motion commands after the stop at {t}: {late:?}"
        );
        let stopped = cmds.iter().any(|c| c.time > t && c.mode == 0);
        if !expect_stop || stopped {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "no stop command arrived: {:?}",
            &cmds[cmds.len().saturating_sub(4)..]
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn wait_still(emu: &Emulator) {
    let deadline = Instant::now() + Duration::from_secs(2);
    while emu.status().tip_speed > 1e-6 {
        assert!(
            Instant::now() < deadline,
            "arm still moving: {:?}",
            emu.status()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn protective_stop_ends_the_episode_and_needs_the_operator() {
    let emu = emulator(0.0);
    let mut env = Ur5Env::connect(cell_config(&emu, 0.0, None)).unwrap();
    let (reason, t) = fault_episode(&emu, &mut env, Event::ProtectiveStop);
    assert!(reason.contains("protective stop"), "{reason}");
    no_motion_after(&emu, t, true);
    wait_still(&emu);
    // step after the end is refused; reset refuses while the stop is active.
    assert!(matches!(
        env.step(&[0.0; 3]),
        Err(transam_env::EnvError::NotRunning)
    ));
    let err = env.reset(4).unwrap_err().to_string();
    assert!(err.contains("protective stop"), "{err}");
    // Once the operator unlocks it, reset restarts the program and an episode runs.
    emu.trigger(Event::ClearProtectiveStop);
    std::thread::sleep(Duration::from_millis(50)); // the controller reports it next cycle
    env.reset(4).unwrap();
    run_steps(&mut env, 2);
}

#[test]
fn emergency_stop_is_never_reset_automatically() {
    let emu = emulator(0.0);
    let mut env = Ur5Env::connect(cell_config(&emu, 0.0, None)).unwrap();
    let (reason, t) = fault_episode(&emu, &mut env, Event::EmergencyStop);
    assert!(reason.contains("emergency stop"), "{reason}");
    no_motion_after(&emu, t, true);
    for _ in 0..2 {
        let err = env.reset(5).unwrap_err().to_string();
        assert!(err.contains("never resets an emergency stop"), "{err}");
    }
    assert_eq!(
        emu.status().safety_mode,
        7,
        "the driver must not have released the e-stop"
    );
    assert!(!emu.commands().iter().any(|c| c.time > t && c.is_motion()));
}

#[test]
fn force_spike_ends_the_episode() {
    let emu = emulator(0.0);
    let mut env = Ur5Env::connect(cell_config(&emu, 0.0, None)).unwrap();
    let (reason, t) = fault_episode(
        &emu,
        &mut env,
        Event::ForceSpike {
            force: [0.0, 0.0, 80.0],
            seconds: 0.5,
        },
    );
    assert!(
        reason.contains("force") && reason.contains("above the limit"),
        "{reason}"
    );
    no_motion_after(&emu, t, true);
    wait_still(&emu);
}

#[test]
fn stale_ft_data_ends_the_episode() {
    let emu = emulator(0.0);
    let mut env = Ur5Env::connect(cell_config(&emu, 0.0, None)).unwrap();
    let (reason, _) = fault_episode(&emu, &mut env, Event::FtStall);
    assert!(
        reason.contains("stale sensor") && reason.contains("FT300"),
        "{reason}"
    );
    // The stall is only detectable once the newest frame is older than ft300.stale_ms,
    // so the check is on the driver's stop: nothing moves the arm after it.
    let t_stop = emu.status().time;
    std::thread::sleep(Duration::from_millis(300));
    no_motion_after(&emu, t_stop - 0.05, true);
    wait_still(&emu);
    // Reset refuses to bias a stalled sensor; after it streams again, episodes run.
    assert!(env.reset(6).is_err());
    emu.trigger(Event::ResumeFt);
    env.reset(6).unwrap();
    run_steps(&mut env, 2);
}

#[test]
fn link_cut_mid_episode_stops_the_arm_by_watchdog() {
    let emu = emulator(0.0);
    let mut env = Ur5Env::connect(cell_config(&emu, 0.0, None)).unwrap();
    let (reason, t) = fault_episode(&emu, &mut env, Event::LinkCut);
    assert!(reason.contains("lost link"), "{reason}");
    no_motion_after(&emu, t, false);
    // The controller side: the RTDE watchdog (2 Hz) stops the program and the arm.
    let deadline = Instant::now() + Duration::from_secs(3);
    while emu.status().program_running || emu.status().tip_speed > 1e-6 {
        assert!(
            Instant::now() < deadline,
            "watchdog did not stop the arm: {:?}",
            emu.status()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(emu.events().iter().any(|(_, e)| e.contains("watchdog")));
    // While the link is down reset fails clearly; after it returns, reset reconnects.
    let err = env.reset(7).unwrap_err().to_string();
    assert!(err.contains("link"), "{err}");
    emu.trigger(Event::RestoreLink);
    env.reset(7).unwrap();
    run_steps(&mut env, 2);
}
