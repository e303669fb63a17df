//! Helpers shared by the CLI tests: the real `transam` binary and its output (the tiny
//! session settings are `transam_testkit::session::TINY`).
#![allow(dead_code, unused_imports)] // each test file uses a subset

use std::process::{Command, Output};

pub use transam_testkit::process::{failed, ok};

/// The `transam` binary built for this test run.
pub fn command() -> Command {
    Command::new(env!("CARGO_BIN_EXE_transam"))
}

/// Runs `transam ARGS` to the end.
pub fn transam(args: &[&str]) -> Output {
    command().args(args).output().unwrap()
}

/// The words of `line` as arguments: the fixed part of a command line, written as one.
pub fn words(line: &str) -> Vec<&str> {
    line.split_whitespace().collect()
}
