//! `transam run --env ur5` against the controller emulator on loopback: the same MBRL loop
//! as on the simulator, through the RTDE bridge.

// Test set-up: a failed set-up should panic with its cause.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use transam_testkit::session::TINY;
use transam_testkit::ur5::{Cell, emulator};

mod common;

#[test]
fn a_short_scratch_session_runs_against_the_emulator() {
    let emu = emulator(0.0);
    let dir = tempfile::tempdir().unwrap();
    let cell = dir.path().join("cell.toml");
    let log = dir.path().join("steps.jsonl");
    Cell::new(&emu, 0.0).log(&log).max_steps(4).write(&cell);
    let out = dir.path().join("out");
    let run = |phi: &str| {
        common::command()
            .args([
                "run", "--env", "ur5", "--phi", phi, "--method", "scratch", "--seeds", "1",
            ])
            .arg("--cell")
            .arg(&cell)
            .arg("--out")
            .arg(&out)
            .args(["--episodes", "2"])
            .args(TINY)
            .output()
            .unwrap()
    };
    let res = run("0.0");
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let episodes = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    // Header + one row per episode, each at most max_steps = 4 steps.
    let rows: Vec<&str> = episodes.lines().skip(1).collect();
    assert_eq!(rows.len(), 2, "{episodes}");
    for row in rows {
        let steps: usize = row.split(',').nth(4).unwrap().parse().unwrap();
        assert!((1..=4).contains(&steps), "{row}");
    }
    let logged = std::fs::read_to_string(&log).unwrap();
    assert!(
        logged.lines().count() >= 2,
        "one JSONL row per step: {logged}"
    );

    // A φ that disagrees with the cell's configuration is refused before the arm moves.
    let res = run("0.2");
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("does not match hole.phi"), "{err}");
}
