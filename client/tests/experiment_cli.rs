//! `transam experiment table2` end to end at toy sizes through the real binary and the real
//! simulator: the sources are trained and cached, every output the protocol names is
//! written (table, rows, plots, wall time, time split), and a second invocation reuses the
//! cached sources and sessions instead of recomputing them.

// Test helpers: a failed set-up should panic with its cause.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

/// Toy sessions: the protocol's bookkeeping, not the learning, is under test.
const TOY: &[&str] = &[
    "--seeds",
    "1",
    "--episodes",
    "2",
    "--source-episodes",
    "2",
    "--source-final-epochs",
    "1",
    "--hidden",
    "8",
    "--members",
    "2",
    "--samples",
    "16",
    "--elites",
    "4",
    "--iterations",
    "1",
    "--train-epochs",
    "1",
    "--threads",
    "2",
];

fn table2(out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_transam"))
        .args(["experiment", "table2"])
        .args(TOY)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn table2_writes_every_output_and_reuses_its_cache() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t2");
    let first = table2(&out);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );

    // The table in the paper's layout: baseline and the three K = 2 methods.
    let md = read(&out.join("table2.md"));
    for row in [
        "| Baseline |",
        "| TRANS-AM (K = 2) |",
        "| w/o aux |",
        "| w/o adaptive agg. |",
    ] {
        assert!(md.contains(row), "missing row {row} in\n{md}");
    }
    let rows: serde_json::Value =
        serde_json::from_str(&read(&out.join("table2-rows.json"))).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 4);
    // 7 baseline sessions; each method: 3 source sets × 5 targets × 1 seed.
    assert_eq!(rows[0]["sessions"], 7);
    for r in &rows[1..] {
        assert_eq!(r["sessions"], 15, "{r}");
        assert!(r["p_value"].as_f64().is_some(), "{r}");
        // The p-value says which way: earlier or later than the baseline.
        let earlier = r["earlier_than_baseline"].as_bool().expect("a direction");
        let word = if earlier { "(earlier)" } else { "(later)" };
        let line = md
            .lines()
            .find(|l| l.starts_with(&format!("| {} |", r["name"].as_str().unwrap())))
            .unwrap();
        assert!(line.contains(word), "{line}");
    }

    // Sources trained once per φ, plots for Fig. 4 and Fig. 5 (one per source set).
    for phi in ["m06", "m03", "p03", "p06"] {
        assert!(out.join(format!("sources/sim-{phi}.safetensors")).exists());
    }
    assert!(read(&out.join("table2-returns.svg")).starts_with("<svg"));
    for set in ["m06_p06", "m03_p03", "m06_m03"] {
        let svg = read(&out.join(format!("table2-weights-{set}.svg")));
        assert!(svg.contains("aux"), "weights plot {set} has no aux row");
    }

    // The time split: planning, training and simulation shares of the session time.
    let timing: serde_json::Value =
        serde_json::from_str(&read(&out.join("table2-timing.json"))).unwrap();
    let share = &timing["session_share"];
    let sum: f64 = ["plan", "train", "env"]
        .iter()
        .map(|k| share[k].as_f64().unwrap())
        .sum();
    assert!((sum - 1.0).abs() < 1e-9, "shares sum to {sum}: {timing}");
    assert!(share["plan"].as_f64().unwrap() > 0.0);
    assert!(
        timing["wall_s"].as_f64().unwrap() >= timing["source_training_wall_s"].as_f64().unwrap()
    );

    // A second invocation finds every source and session cached: same table, nothing rerun.
    let second = table2(&out);
    assert!(second.status.success());
    assert_eq!(read(&out.join("table2.md")), md);
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(
        !stderr.contains("training source model"),
        "sources were retrained:\n{stderr}"
    );
    let timing: serde_json::Value =
        serde_json::from_str(&read(&out.join("table2-timing.json"))).unwrap();
    assert_eq!(timing["session_thread_s"]["plan"], 0.0, "{timing}");
}
