//! Helpers shared by the CLI tests: the real `transam` binary and a tiny session size.
#![allow(dead_code)] // each test file uses a subset

use std::process::{Command, Output};

/// Small models and planner so a session takes seconds: the loop and the files, not the
/// learning, are under test.
pub const TINY: [&str; 12] = [
    "--hidden",
    "16",
    "--members",
    "2",
    "--samples",
    "40",
    "--elites",
    "10",
    "--iterations",
    "2",
    "--train-epochs",
    "2",
];

/// The `transam` binary built for this test run.
pub fn command() -> Command {
    Command::new(env!("CARGO_BIN_EXE_transam"))
}

/// Runs `transam ARGS` to the end.
pub fn transam(args: &[&str]) -> Output {
    command().args(args).output().unwrap()
}

/// Stdout of a run that must succeed; both streams in the failure message.
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// Stderr of a run that must fail.
pub fn failed(out: &Output) -> String {
    assert!(
        !out.status.success(),
        "expected a failure, got stdout: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).to_string()
}
