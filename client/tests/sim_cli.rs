//! `transam sim eval` and `transam sim difficulty` as a user runs them: the reference
//! policies' success counts, the JSON they print, determinism, and bad flags named.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Output;

mod common;
use common::{transam, words};
use transam_testkit::session::TINY;

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn eval_counts_what_each_reference_policy_achieves() {
    let eval = |policy: &str| {
        json(&transam(&[
            "sim",
            "eval",
            "--policy",
            policy,
            "--phi",
            "-0.3,0.6",
            "--episodes",
            "4",
            "--json",
        ]))
    };
    // The scripted controller inserts at every φ; random actions essentially never do
    // (0 of 1,400 in docs/simulator.md).
    let scripted = eval("scripted");
    let rows = scripted.as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for row in rows {
        assert_eq!(row["episodes"], 4);
        assert_eq!(row["successes"], 4, "{row}");
        assert_eq!(row["success_rate"], 1.0);
        assert!(row["mean_steps_to_success"].as_f64().unwrap() > 0.0);
        assert!(row["mean_min_peg_to_hole"].as_f64().unwrap() >= 0.0);
    }
    let random = eval("random");
    for row in random.as_array().unwrap() {
        assert_eq!(row["successes"], 0, "{row}");
        assert_eq!(row["mean_steps_to_success"], serde_json::Value::Null);
    }
    // Same flags, same numbers.
    assert_eq!(eval("random"), random);
}

#[test]
fn the_oracle_plans_on_the_simulator_itself() {
    // A small planner (the oracle costs a Box2D rollout per sample): it still inserts from
    // above the hole, where random actions essentially never do.
    let args = words(
        "sim eval --policy oracle --phi 0 --episodes 2 --samples 60 --elites 12 --iterations 3 --threads 2 --json",
    );
    let report = json(&transam(&args));
    let row = &report[0];
    assert_eq!(row["episodes"], 2, "{report}");
    assert!(row["successes"].as_u64().unwrap() >= 1, "{report}");
    assert_eq!(json(&transam(&args)), report, "same seeds, same report");
    let out = transam(&words("sim render --policy oracle --out /tmp/never.png"));
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("--policy oracle is evaluated by `transam sim eval`"),
        "{e}"
    );
}

#[test]
fn difficulty_reports_sessions_and_random_trials_per_phi() {
    let mut args = words(
        "sim difficulty --phi 0 --seeds 2 --random-trials 3 --episodes 2 --random-episodes 1 --json",
    );
    args.extend_from_slice(&TINY);
    let report = json(&transam(&args));
    let text = report.to_string();
    let row = &report["per_phi"][0];
    assert_eq!(row["phi"], 0.0, "{text}");
    assert_eq!(row["sessions"], 2, "{text}");
    assert_eq!(row["first_success"].as_array().unwrap().len(), 2, "{text}");
    assert_eq!(row["random_trials"], 3, "{text}");
    assert_eq!(row["random_successes"], 0, "{text}");
    assert_eq!(json(&transam(&args)), report, "same seeds, same report");
}

#[test]
fn bad_flags_are_named() {
    let err = |args: &[&str]| {
        let out = transam(args);
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let e = err(&["sim", "eval", "--episodes", "0"]);
    assert!(e.contains("--episodes must be at least 1"), "{e}");
    let e = err(&["sim", "difficulty", "--seeds", "0"]);
    assert!(e.contains("--seeds must be at least 1"), "{e}");
    let e = err(&["sim", "eval", "--config", "/nonexistent/sim.json"]);
    assert!(e.contains("/nonexistent/sim.json"), "{e}");
}
