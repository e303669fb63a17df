//! `transam experiment table2` end to end at toy sizes through the real binary and the real
//! simulator: the sources are trained and cached, every output the protocol names is
//! written (table, rows, the paired and censored tests, the decisive comparison, plots,
//! model errors, wall time, time split) and consistent with the sessions, and a second
//! invocation reuses the cached sources and sessions instead of recomputing them.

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

fn assert_contains_all(text: &str, needles: &[&str]) {
    for needle in needles {
        assert!(text.contains(needle), "missing {needle} in\n{text}");
    }
}

#[test]
fn table2_writes_every_output_and_reuses_its_cache() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t2");
    let first = table2(&out);
    transam_testkit::process::ok(&first);

    // The table in the paper's layout: baseline and the three K = 2 methods.
    let md = read(&out.join("table2.md"));
    let rows = [
        "| Baseline |",
        "| TRANS-AM (K = 2) |",
        "| w/o aux |",
        "| w/o adaptive agg. |",
    ];
    assert_contains_all(&md, &rows);
    let rows: serde_json::Value =
        serde_json::from_str(&read(&out.join("table2-rows.json"))).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 4);
    // 7 baseline sessions; each method: 3 source sets × 5 targets × 1 seed.
    assert_eq!(rows[0]["sessions"], 7);
    for r in &rows[1..] {
        assert_eq!(r["sessions"], 15, "{r}");
        assert!(r["p_value"].as_f64().is_some(), "{r}");
        // The p-value says which way: earlier or later than the baseline — or neither, when
        // U is exactly half the pairs (toy sessions often all fail).
        let line = md
            .lines()
            .find(|l| l.starts_with(&format!("| {} |", r["name"].as_str().unwrap())))
            .unwrap();
        // Cells: "", name, first success, SD, one per e, never, sessions, Mann–Whitney p.
        let mw_column = 6 + r["success_rate"].as_array().unwrap().len();
        let mw_cell = line.split('|').map(str::trim).nth(mw_column).unwrap();
        assert!(
            mw_cell.starts_with(&format!("{:.4}", r["p_value"].as_f64().unwrap()))
                || mw_cell.contains('e'),
            "{line}"
        );
        match r["earlier_than_baseline"].as_bool() {
            Some(true) => assert!(mw_cell.ends_with("(earlier)"), "{line}"),
            Some(false) => assert!(mw_cell.ends_with("(later)"), "{line}"),
            None => assert!(!mw_cell.ends_with(')'), "{line}"),
        }
    }

    // Paired, censored statistics beside Mann–Whitney's, consistent with the sessions.
    let episodes = 2;
    // Every row counts its planned episodes' safety stops, and the table prints them.
    assert!(
        md.contains("#### Safety stops and the model's foresight of them"),
        "{md}"
    );
    for r in rows {
        let planned = r["sessions"].as_u64().unwrap() * (episodes as u64 - 1);
        assert_eq!(r["planned_episodes"], planned, "{r}");
        assert!(
            r["stops_foreseen"].as_u64() <= r["safety_stops"].as_u64(),
            "{r}"
        );
        for i in 0..2 {
            let with_lead = r["stops_with_lead"][i].as_u64().unwrap();
            assert!(
                r["stops_foreseen_ahead"][i].as_u64().unwrap() <= with_lead,
                "{r}"
            );
            assert!(with_lead <= r["safety_stops"].as_u64().unwrap(), "{r}");
        }
        let name = r["name"].as_str().unwrap();
        let line = md
            .lines()
            .filter(|l| l.starts_with(&format!("| {name} | {planned} | ")))
            .count();
        assert_eq!(line, 1, "the stops row of {name}: {md}");
    }
    for r in &rows[1..] {
        let sessions = r["sessions"].as_u64().unwrap() as f64;
        let never = r["never"].as_u64().unwrap() as f64;
        if r["first_success_mean"].is_f64() {
            assert!(r["first_success_se"].as_f64().unwrap() >= 0.0, "{r}");
        }
        // One pair per (target, seed): the row's three source sets cover all 7 targets.
        let paired = &r["paired_vs_baseline"];
        let pairs = paired["pairs"].as_u64().unwrap();
        assert_eq!(pairs, 7, "{r}");
        let counts: u64 = ["earlier", "tied", "later"]
            .iter()
            .map(|k| paired[k].as_u64().unwrap())
            .sum();
        assert_eq!(counts, pairs, "{r}");
        let w = &paired["wilcoxon"];
        assert_eq!(
            w["nonzero"].as_u64().unwrap() + w["zeros"].as_u64().unwrap(),
            pairs
        );
        assert_eq!(w["zeros"], paired["tied"]);
        let p = w["p_value"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&p), "{r}");
        let lr = r["logrank_vs_baseline"]["p_value"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&lr), "{r}");
        // The success curve ends at the fraction that ever succeeded.
        let curve = r["success_curve"].as_array().unwrap();
        assert_eq!(curve.len(), episodes);
        let last = curve[episodes - 1].as_f64().unwrap();
        assert!((last - (1.0 - never / sessions)).abs() < 1e-12, "{r}");
        assert_eq!(r["model_error_mean"].as_array().unwrap().len(), episodes);
        assert_eq!(r["model_error_se"].as_array().unwrap().len(), episodes);
    }
    for header in [
        "First success (mean ± SE)",
        "| SD |",
        "p Wilcoxon (paired)",
        "p log-rank",
        "standard error",
        "Pre-registered decisive comparison: TRANS-AM (K = 2) vs w/o adaptive agg.",
    ] {
        assert!(md.contains(header), "missing {header} in\n{md}");
    }
    // The decisive comparison: one pair per (source set, target, seed) = 3 × 5 × 1.
    let decisive: serde_json::Value =
        serde_json::from_str(&read(&out.join("table2-decisive.json"))).unwrap();
    let paired = &decisive["paired"];
    assert_eq!(paired["pairs"], 15, "{decisive}");
    let counts: u64 = ["earlier", "tied", "later"]
        .iter()
        .map(|k| paired[k].as_u64().unwrap())
        .sum();
    assert_eq!(counts, 15);
    let line = md
        .lines()
        .find(|l| l.starts_with("| TRANS-AM (K = 2) vs w/o adaptive agg. |"))
        .expect("the decisive comparison's row");
    let cells: Vec<&str> = line.split('|').map(str::trim).collect();
    assert_eq!(cells[2], "15", "{line}");
    assert_eq!(cells[3], paired["earlier"].to_string(), "{line}");
    assert_eq!(cells[5], paired["later"].to_string(), "{line}");

    // Every setting's episodes carry the prequential model error, and its summary the
    // per-episode mean ± s.e.; the baseline row's mean is the mean over its settings.
    let mut baseline_errors = vec![Vec::new(); episodes];
    for entry in std::fs::read_dir(out.join("runs")).unwrap() {
        let dir = entry.unwrap().path();
        let csv = read(&dir.join("episodes.csv"));
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(
            header[6..],
            [
                "train_loss",
                "model_error",
                "stop_foreseen",
                "false_stops",
                "near_limit_rows",
                "near_limit_predicted",
                "near_limit_error",
                "reward_optimism",
                "near_limit_optimism",
                "contact_rows",
                "contact_entries",
                "contact_error",
                "contact_optimism",
                "entry_optimism"
            ],
            "{}",
            dir.display()
        );
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        // Empty where an episode has no model error; the toy sessions score every episode.
        let errors: Vec<f64> = rows
            .iter()
            .map(|r| r[7].parse().expect("a model error"))
            .collect();
        assert_eq!(errors.len(), episodes, "{}", dir.display());
        assert!(
            errors.iter().all(|e| e.is_finite() && *e >= 0.0),
            "{errors:?}"
        );
        // The stop foresight: planned episodes only (the first is random); a share of
        // members on exactly the episodes that ended in a safety stop.
        for r in &rows {
            let planned = r[1] != "1";
            let stopped = r[5].starts_with("safety");
            assert_eq!(!r[8].is_empty(), planned && stopped, "{r:?}");
            assert_eq!(!r[9].is_empty(), planned, "{r:?}");
            for share in r[8..10].iter().filter(|c| !c.is_empty()) {
                let x: f64 = share.parse().unwrap();
                assert!((0.0..=1.0).contains(&x), "{r:?}");
            }
            // Near the limits: a count of the episode's steps, those of them predicted
            // near a limit too, and an error exactly when there is one; a safety stop is
            // itself past the limit, so it is among them.
            let near: usize = r[10].parse().unwrap();
            let predicted: usize = r[11].parse().unwrap();
            let steps: usize = r[4].parse().unwrap();
            assert!(predicted <= near && near <= steps, "{r:?}");
            assert!(!stopped || near >= 1, "{r:?}");
            assert_eq!(r[12].is_empty(), near == 0, "{r:?}");
            assert_eq!(r[14].is_empty(), near == 0, "{r:?}");
            if near > 0 {
                let e: f64 = r[12].parse().unwrap();
                assert!(e.is_finite() && e >= 0.0, "{r:?}");
                assert!(r[14].parse::<f64>().unwrap().is_finite(), "{r:?}");
            }
            assert!(r[13].parse::<f64>().unwrap().is_finite(), "{r:?}");
            // In contact: at most every step, entries at most the contact steps, and each
            // score exactly when it has rows.
            let touching: usize = r[15].parse().unwrap();
            let entries: usize = r[16].parse().unwrap();
            assert!(entries <= touching && touching <= steps, "{r:?}");
            assert!(entries >= 1 || touching == 0, "{r:?}");
            assert_eq!(r[17].is_empty(), touching == 0, "{r:?}");
            assert_eq!(r[18].is_empty(), touching == 0, "{r:?}");
            assert_eq!(r[19].is_empty(), entries == 0, "{r:?}");
        }
        let summary: serde_json::Value =
            serde_json::from_str(&read(&dir.join("summary.json"))).unwrap();
        let means = summary["model_error_mean"].as_array().unwrap();
        assert_eq!(means.len(), episodes, "{}", dir.display());
        assert_eq!(
            summary["model_error_se"].as_array().unwrap().len(),
            episodes
        );
        assert_eq!(summary["success_curve"].as_array().unwrap().len(), episodes);
        let planned = rows.iter().filter(|r| r[1] != "1").count();
        let stops = rows
            .iter()
            .filter(|r| r[1] != "1" && r[5].starts_with("safety"))
            .count();
        assert_eq!(summary["planned_episodes"], planned, "{}", dir.display());
        assert_eq!(summary["safety_stops"], stops, "{}", dir.display());
        assert!(summary["stops_foreseen"].as_u64().unwrap() <= stops as u64);
        let name = dir.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with("scratch-") {
            for (e, m) in means.iter().enumerate() {
                baseline_errors[e].push(m.as_f64().unwrap());
            }
        }
    }
    assert_eq!(baseline_errors[0].len(), 7);
    for (e, errs) in baseline_errors.iter().enumerate() {
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        let row = rows[0]["model_error_mean"][e].as_f64().unwrap();
        assert!(
            (row - mean).abs() <= 1e-9 * mean.abs().max(1.0),
            "episode {e}: {row} vs {mean}"
        );
    }

    // Sources trained once per φ, plots for Fig. 4 and Fig. 5 (one per source set).
    for phi in ["m06", "m03", "p03", "p06"] {
        assert!(out.join(format!("sources/sim-{phi}.safetensors")).exists());
    }
    for plot in ["returns", "success", "model-error"] {
        let svg = read(&out.join(format!("table2-{plot}.svg")));
        assert!(svg.starts_with("<svg"), "table2-{plot}.svg");
        assert!(
            svg.contains("w/o aux"),
            "table2-{plot}.svg has no w/o aux curve"
        );
    }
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

/// `transam experiment selection`: every selector on every target, pairs drawn from the
/// pool less the target's own source, each row compared with the baseline and the
/// selectors with each other paired on (target, seed); a second run restores everything.
#[test]
fn selection_compares_three_selectors_on_the_same_targets_and_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sel");
    let run = || {
        Command::new(env!("CARGO_BIN_EXE_transam"))
            .args(["experiment", "selection"])
            .args(TOY)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let first = run();
    transam_testkit::process::ok(&first);
    let md = read(&out.join("selection.md"));
    assert_contains_all(
        &md,
        &[
            "| Baseline |",
            "| TRANS-AM (K = 2), nearest |",
            "| TRANS-AM (K = 2), best-fit |",
            "| TRANS-AM (K = 2), random pair |",
            "#### Paired comparison: TRANS-AM (K = 2), best-fit vs TRANS-AM (K = 2), nearest",
            ": TRANS-AM (K = 2), random pair vs TRANS-AM (K = 2), nearest",
            "One pair per (target, seed)",
            "#### Pairs chosen",
            "best-fit chose the nearest pair in",
        ],
    );
    let (rows, comparisons): (serde_json::Value, serde_json::Value) =
        serde_json::from_str(&read(&out.join("selection-rows.json"))).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 4);
    for r in rows {
        // One session per target and seed: 7 targets × 1 seed.
        assert_eq!(r["sessions"], 7, "{r}");
    }
    for c in comparisons.as_array().unwrap() {
        assert_eq!(c["paired"]["pairs"], 7, "{c}");
    }
    let csv = read(&out.join("selection-choices.csv"));
    let lines: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(lines.len(), 3 * 7);
    for line in &lines {
        let cells: Vec<&str> = line.split(',').collect();
        let (target, pair) = (cells[1], cells[3]);
        let key = target.replace('+', "p").replace('-', "m").replace('.', "");
        let members: Vec<&str> = pair.split('_').collect();
        assert_eq!(members.len(), 2, "{line}");
        assert_ne!(members[0], members[1], "{line}");
        assert!(
            !members.contains(&key.as_str()),
            "own source chosen: {line}"
        );
    }
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("nearest,-0.9,0,m06_m03,")),
        "{csv}"
    );
    assert!(out.join("selection-success.svg").exists());
    assert!(out.join("selection-model-error.svg").exists());

    // Everything is restored the second time: the same table.
    let second = run();
    assert!(second.status.success());
    assert_eq!(read(&out.join("selection.md")), md);
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(!err.contains("training source model"), "{err}");
}
