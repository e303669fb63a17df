//! Fault tests against the emulator: each fault ends the episode through the Environment
//! trait with a Safety termination naming it, the driver stops the arm, and the emulator
//! receives no motion command after the stop.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] functions

use std::time::{Duration, Instant};

use transam_env::{Environment, Termination};
use transam_testkit::ur5::{cell_config, emulator};
use transam_ur5::Ur5Env;
use transam_ur5::emulator::{ArmStatus, Emulator, Event};

/// Steps with a small motion until `steps` are done; the episode must still be running.
fn run_steps(env: &mut Ur5Env, steps: usize) {
    for _ in 0..steps {
        let s = env.step(&[0.002, -0.001, -0.001]).unwrap();
        assert!(!s.done, "episode ended early: {:?}", s.info.termination);
    }
}

/// A cell on a fresh emulator whose episode `event` ended: the emulator, the driver and
/// the emulator time of the event.
struct Faulted {
    emu: Emulator,
    env: Ur5Env,
    t: f64,
}

impl Faulted {
    /// After `clear` (the operator's or the sensor's recovery), reset works again and an
    /// episode runs.
    fn recovers_after(&mut self, clear: Event, seed: u64) {
        self.emu.trigger(clear);
        std::thread::sleep(Duration::from_millis(50)); // the controller reports it next cycle
        self.env.reset(seed).unwrap();
        run_steps(&mut self.env, 2);
    }
}

/// [`Faulted`] by `event`, whose safety reason must name each of `naming`.
fn faulted(event: Event, naming: &[&str]) -> Faulted {
    let emu = emulator(0.0);
    let mut env = Ur5Env::connect(cell_config(&emu, 0.0, None)).unwrap();
    let (reason, t) = fault_episode(&emu, &mut env, event);
    for words in naming {
        assert!(reason.contains(words), "{words:?} not in {reason:?}");
    }
    Faulted { emu, env, t }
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

/// Waits up to `seconds` until the emulator's status satisfies `done`; fails with `what`
/// and the last status otherwise.
fn wait_for(emu: &Emulator, seconds: u64, what: &str, done: impl Fn(&ArmStatus) -> bool) {
    let deadline = Instant::now() + Duration::from_secs(seconds);
    while !done(&emu.status()) {
        assert!(Instant::now() < deadline, "{what}: {:?}", emu.status());
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_still(emu: &Emulator) {
    wait_for(emu, 2, "arm still moving", |s| s.tip_speed <= 1e-6);
}

#[test]
fn protective_stop_ends_the_episode_and_needs_the_operator() {
    let mut f = faulted(Event::ProtectiveStop, &["protective stop"]);
    no_motion_after(&f.emu, f.t, true);
    wait_still(&f.emu);
    // step after the end is refused; reset refuses while the stop is active.
    assert!(matches!(
        f.env.step(&[0.0; 3]),
        Err(transam_env::EnvError::NotRunning)
    ));
    let err = f.env.reset(4).unwrap_err().to_string();
    assert!(err.contains("protective stop"), "{err}");
    // Once the operator unlocks it, reset restarts the program and an episode runs.
    f.recovers_after(Event::ClearProtectiveStop, 4);
}

#[test]
fn emergency_stop_is_never_reset_automatically() {
    let mut f = faulted(Event::EmergencyStop, &["emergency stop"]);
    no_motion_after(&f.emu, f.t, true);
    for _ in 0..2 {
        let err = f.env.reset(5).unwrap_err().to_string();
        assert!(err.contains("never resets an emergency stop"), "{err}");
    }
    assert_eq!(
        f.emu.status().safety_mode,
        7,
        "the driver must not have released the e-stop"
    );
    no_motion_after(&f.emu, f.t, false);
}

#[test]
fn force_spike_ends_the_episode() {
    let force_spike = Event::ForceSpike {
        force: [0.0, 0.0, 80.0],
        seconds: 0.5,
    };
    let f = faulted(force_spike, &["force", "above the limit"]);
    no_motion_after(&f.emu, f.t, true);
    wait_still(&f.emu);
}

#[test]
fn stale_ft_data_ends_the_episode() {
    let mut f = faulted(Event::FtStall, &["stale sensor", "FT300"]);
    // The stall is only detectable once the newest frame is older than ft300.stale_ms,
    // so the check is on the driver's stop: nothing moves the arm after it.
    let t_stop = f.emu.status().time;
    std::thread::sleep(Duration::from_millis(300));
    no_motion_after(&f.emu, t_stop - 0.05, true);
    wait_still(&f.emu);
    // Reset refuses to bias a stalled sensor; after it streams again, episodes run.
    assert!(f.env.reset(6).is_err());
    f.recovers_after(Event::ResumeFt, 6);
}

#[test]
fn link_cut_mid_episode_stops_the_arm_by_watchdog() {
    let mut f = faulted(Event::LinkCut, &["lost link"]);
    no_motion_after(&f.emu, f.t, false);
    // The controller side: the RTDE watchdog (2 Hz) stops the program and the arm.
    wait_for(&f.emu, 3, "watchdog did not stop the arm", |s| {
        !s.program_running && s.tip_speed <= 1e-6
    });
    assert!(f.emu.events().iter().any(|(_, e)| e.contains("watchdog")));
    // While the link is down reset fails clearly; after it returns, reset reconnects.
    let err = f.env.reset(7).unwrap_err().to_string();
    assert!(err.contains("link"), "{err}");
    f.emu.trigger(Event::RestoreLink);
    f.env.reset(7).unwrap();
    run_steps(&mut f.env, 2);
}
