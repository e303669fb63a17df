//! Helpers shared by the CLI tests: the real `transam` binary and its output (the tiny
//! session settings are `transam_testkit::session::TINY`).
#![allow(dead_code)] // each test file uses a subset

use std::process::{Command, Output};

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
