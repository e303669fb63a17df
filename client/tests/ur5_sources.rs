//! UR5 source models learned against the controller emulator, used as sources of a UR5
//! run and of the jitter measurement with the real planner in the loop; and the checks
//! that refuse a wrong combination of flags or a source of another driver.

// Test set-up: a failed set-up should panic with its cause.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use transam_models::format::read_model;
use transam_testkit::session::{TINY, TINY_CEM};
use transam_testkit::ur5::{Cell, emulator};
use transam_ur5::emulator::Emulator;

mod common;
use common::{failed, ok, transam, words};

/// The paper's ±10° hole tilt of the two source cells.
const PHI: f64 = 0.1745;

/// A cell configuration for `emu` with episodes of at most 4 steps.
fn cell_file(dir: &Path, name: &str, emu: &Emulator, phi: f64) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    Cell::new(emu, phi).max_steps(4).write(&path);
    path
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `source train --env ur5` on a cell at `phi`; returns the model path.
fn train_ur5_source(dir: &Path, cell: &Path, name: &str, seed: &str) -> PathBuf {
    let out = dir.join(format!("{name}.safetensors"));
    let mut args = words("source train --env ur5 --episodes 2 --final-epochs 2");
    args.extend([
        "--cell",
        s(cell),
        "--cell-name",
        name,
        "--seed",
        seed,
        "--out",
        s(&out),
    ]);
    args.extend_from_slice(&TINY);
    let stdout = ok(&transam(&args));
    assert!(stdout.contains("wrote"), "{stdout}");
    out
}

#[test]
fn ur5_sources_train_on_the_emulator_and_drive_a_run_and_the_planning_jitter() {
    let dir = tempfile::tempdir().unwrap();
    let (emu_plus, emu_minus, emu_target) = (emulator(PHI), emulator(-PHI), emulator(0.0));
    let cell_plus = cell_file(dir.path(), "cell-plus", &emu_plus, PHI);
    let cell_minus = cell_file(dir.path(), "cell-minus", &emu_minus, -PHI);
    let cell_target = cell_file(dir.path(), "cell-target", &emu_target, 0.0);

    let plus = train_ur5_source(dir.path(), &cell_plus, "cell-plus", "1");
    let minus = train_ur5_source(dir.path(), &cell_minus, "cell-minus", "2");
    // The source cells moved the (emulated) arm: the training really ran on them.
    assert!(!emu_plus.commands().is_empty());
    assert!(!emu_minus.commands().is_empty());

    for (path, phi, name) in [(&plus, PHI, "cell-plus"), (&minus, -PHI, "cell-minus")] {
        let file = read_model(&std::fs::read(path).unwrap()).unwrap();
        let meta = &file.metadata;
        assert_eq!(meta.env.driver, "ur5");
        assert!((meta.env.phi - phi).abs() < 1e-12, "φ {}", meta.env.phi);
        assert_eq!(meta.state_dim, transam_ur5::driver::STATE_DIM);
        assert_eq!(meta.action_dim, 3);
        assert_eq!(meta.hidden, vec![16, 16]);
        assert_eq!(meta.ensemble_size, 2);
        // The cell's instance description: its hole and limits, not its addresses.
        let hole = &meta.env.params["hole"];
        assert!(
            (hole["phi"].as_f64().unwrap() - phi).abs() < 1e-12,
            "{hole}"
        );
        assert_eq!(meta.env.params["limits"]["max_steps"], 4);
        assert!(!meta.env.params.contains_key("controller"));
        assert_eq!(meta.extra.get("cell").map(String::as_str), Some(name));
        assert!(meta.trainer.contains("source train"), "{}", meta.trainer);
    }

    // Both load as the sources of a TRANS-AM run on a third cell.
    let out = dir.path().join("run");
    let mut args = words("run --env ur5 --phi 0.0 --method transam --episodes 2");
    args.extend(["--cell", s(&cell_target), "--out", s(&out)]);
    let sources = format!("{},{}", s(&plus), s(&minus));
    args.extend_from_slice(&["--sources", &sources]);
    args.extend_from_slice(&TINY);
    let stdout = ok(&transam(&args));
    assert!(
        stdout.contains("weight ur5 φ=+0.17 (cell-plus)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("weight ur5 φ=-0.17 (cell-minus)"),
        "{stdout}"
    );
    // The planned episode ran on a budget fitted to the planner first.
    assert!(
        stdout.contains("seed 0: compute budget") && stdout.contains("fitted to the planner"),
        "{stdout}"
    );
    let episodes = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    assert_eq!(episodes.lines().count(), 3, "{episodes}");

    // The jitter measurement with the real planner (K = 2) choosing every action, on the
    // two threads a cell computer of this kind has.
    let commands_before = emu_target.commands().len();
    let mut args = vec![
        "ur5",
        "jitter",
        "--cell",
        s(&cell_target),
        "--sources",
        &sources,
        "--steps",
        "5",
        "--threads",
        "2",
    ];
    args.extend_from_slice(&TINY_CEM);
    let res = transam(&args);
    let stdout = ok(&res);
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(report["steps"], 5, "{report}");
    // max_steps = 4 gives 3 periods per episode: 5 periods take two episodes.
    assert_eq!(report["episodes"], 2, "{report}");
    let policy = report["policy"].as_str().unwrap();
    assert!(
        policy.starts_with("transam K=2") && policy.contains("samples 40"),
        "{policy}"
    );
    assert!(report["compute_ms"].is_null(), "{report}");
    for key in [
        "p50_ms",
        "p99_ms",
        "max_ms",
        "compute_p50_ms",
        "compute_p99_ms",
        "compute_max_ms",
    ] {
        let v = report[key].as_f64().unwrap();
        assert!(v.is_finite() && v > 0.0, "{key} = {v}");
    }
    assert!(report["p50_ms"].as_f64().unwrap() <= report["max_ms"].as_f64().unwrap());
    assert!(report["overruns"].is_u64() && report["outside_tolerance"].is_u64());
    assert!(report["late"].is_u64(), "{report}");
    // limits.compute_budget_ms = "auto" (the default): fitted to this planner before the
    // first step (1.5 × its worst calibration step, at least 1 ms; unfitted it would be
    // 0), within the 200 ms period less the 20 ms I/O margin.
    let budget = report["compute_budget_ms"].as_f64().unwrap();
    assert!((1.0..=180.0).contains(&budget), "{report}");
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(stderr.contains("compute p50"), "{stderr}");
    // The planner's actions reached the controller.
    assert!(emu_target.commands().len() > commands_before);
}

#[test]
fn wrong_flags_and_foreign_sources_are_refused_naming_the_cause() {
    let (dir, emu) = (tempfile::tempdir().unwrap(), emulator(PHI));
    let cell = cell_file(dir.path(), "cell", &emu, PHI);
    let out = dir.path().join("never.safetensors");

    // `transam source train ARGS` must fail; its stderr.
    let train_refused = |args: &[&str]| failed(&transam(&[&["source", "train"], args].concat()));
    // --env ur5 without --cell names the flag.
    let err = train_refused(&["--env", "ur5", "--out", s(&out)]);
    assert!(err.contains("--env ur5 needs --cell"), "{err}");
    // A --phi that disagrees with the cell's hole.phi.
    let err = train_refused(&[
        "--env",
        "ur5",
        "--cell",
        s(&cell),
        "--phi",
        "-0.3",
        "--out",
        s(&out),
    ]);
    assert!(err.contains("does not match hole.phi"), "{err}");
    // The simulator needs --phi; a cell file is no simulator instance.
    let err = train_refused(&["--out", s(&out)]);
    assert!(err.contains("--env sim needs --phi"), "{err}");
    let err = train_refused(&["--phi", "0.1", "--cell", s(&cell), "--out", s(&out)]);
    assert!(err.contains("is for --env ur5"), "{err}");
    assert!(!out.exists());

    // A simulator source is refused for a UR5 target, naming the file and both drivers.
    let sim_source = dir.path().join("sim-source.safetensors");
    let mut args = words("source train --phi 0.3 --episodes 1 --final-epochs 1");
    args.extend(["--out", s(&sim_source)]);
    args.extend_from_slice(&TINY);
    ok(&transam(&args));
    let expect_refused = |err: &str| {
        assert!(err.contains(s(&sim_source)), "{err}");
        assert!(
            err.contains("learned on driver \"sim\" but the target runs on \"ur5\""),
            "{err}"
        );
    };
    let err = failed(&transam(&[
        "run",
        "--env",
        "ur5",
        "--phi",
        &PHI.to_string(),
        "--cell",
        s(&cell),
        "--sources",
        s(&sim_source),
        "--out",
        s(&dir.path().join("run")),
    ]));
    expect_refused(&err);
    let err = failed(&transam(&[
        "ur5",
        "jitter",
        "--cell",
        s(&cell),
        "--sources",
        s(&sim_source),
        "--steps",
        "3",
    ]));
    expect_refused(&err);
    // Refused before any motion command (connecting writes mode 0, stop, only).
    let commands = emu.commands();
    assert!(commands.iter().all(|c| c.mode == 0), "{commands:?}");

    // Planning mode without sources for a method that needs them.
    let err = failed(&transam(&[
        "ur5",
        "jitter",
        "--cell",
        s(&cell),
        "--method",
        "transam",
    ]));
    assert!(err.contains("--method transam needs --sources"), "{err}");
}

#[test]
fn the_stand_in_mode_measures_against_an_in_process_emulator() {
    let res = transam(&words(
        "ur5 jitter --steps 3 --compute-ms 2 --compute-budget-ms 0",
    ));
    let report: serde_json::Value = serde_json::from_str(ok(&res).trim()).unwrap();
    assert_eq!(report["steps"], 3, "{report}");
    assert_eq!(report["compute_ms"], 2.0, "{report}");
    assert!(
        report["policy"]
            .as_str()
            .unwrap()
            .starts_with("busy 2.0 ms"),
        "{report}"
    );
    // The busy stand-in takes at least its compute time.
    assert!(
        report["compute_p50_ms"].as_f64().unwrap() >= 2.0,
        "{report}"
    );
    assert_eq!(report["target_ms"], 200.0);
    assert_eq!(report["compute_budget_ms"], 0.0);
    // A budget the period cannot hold is refused naming the setting.
    let err = failed(&transam(&words(
        "ur5 jitter --steps 3 --compute-budget-ms 250",
    )));
    assert!(err.contains("limits.compute_budget_ms"), "{err}");
    // "auto" (the default) fits the budget to the stand-in's 2 ms: at least 1.5 × 2 ms.
    let res = transam(&words("ur5 jitter --steps 3 --compute-ms 2"));
    let report: serde_json::Value = serde_json::from_str(ok(&res).trim()).unwrap();
    let budget = report["compute_budget_ms"].as_f64().unwrap();
    assert!((3.0..=180.0).contains(&budget), "{report}");
    // A policy that needs 130 ms a step would need 195 ms of budget: more than the 180 ms
    // a 5 Hz cell leaves after its I/O margin, so it is refused before the first step.
    let err = failed(&transam(&words(
        "ur5 jitter --steps 3 --compute-ms 130 --compute-budget-ms auto",
    )));
    assert!(
        err.contains("limits.compute_budget_ms") && err.contains("180.0 ms"),
        "{err}"
    );
    let err = failed(&transam(&words("ur5 jitter --compute-budget-ms soon")));
    assert!(err.contains("--compute-budget-ms"), "{err}");

    // One mode at a time.
    let err = failed(&transam(&words(
        "ur5 jitter --compute-ms 2 --sources a.safetensors",
    )));
    assert!(
        err.contains("--compute-ms") && err.contains("--sources"),
        "{err}"
    );
}

#[test]
fn a_source_session_stopped_by_the_cell_resumes_from_its_checkpoint() {
    use transam_ur5::emulator::Event;
    let (dir, emu) = (tempfile::tempdir().unwrap(), emulator(PHI));
    let cell = cell_file(dir.path(), "cell", &emu, PHI);
    let out = dir.path().join("src.safetensors");
    let checkpoint = dir.path().join("src.safetensors.checkpoint");
    let args = |resume: bool| {
        let mut v: Vec<String> = [
            "source",
            "train",
            "--env",
            "ur5",
            "--cell",
            s(&cell),
            "--out",
            s(&out),
            "--episodes",
            "3",
            "--final-epochs",
            "1",
        ]
        .map(String::from)
        .to_vec();
        v.extend(TINY.map(String::from));
        if resume {
            v.push("--resume".into());
        }
        v
    };
    let child = common::command()
        .args(args(false))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // After the first episode's checkpoint, a protective stop: the session cannot go on
    // until the operator clears it.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while !checkpoint.exists() {
        assert!(std::time::Instant::now() < deadline, "no checkpoint");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    emu.trigger(Event::ProtectiveStop);
    let res = child.wait_with_output().unwrap();
    let err = failed(&res);
    assert!(err.contains("rerun with --resume"), "{err}");
    assert!(err.contains("protective stop"), "{err}");
    assert!(checkpoint.exists() && !out.exists());

    emu.trigger(Event::ClearProtectiveStop);
    let strings = args(true);
    let argv: Vec<&str> = strings.iter().map(String::as_str).collect();
    let res = transam(&argv);
    if !res.status.success() {
        eprintln!("{:#?}", emu.events());
    }
    let stdout = ok(&res);
    assert!(stdout.contains("3 episodes"), "{stdout}");
    assert!(out.exists());
    assert!(
        !checkpoint.exists(),
        "the checkpoint is removed once the model is written"
    );
    let file = read_model(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(file.metadata.env.driver, "ur5");
}
