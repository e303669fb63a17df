//! The MBRL commands end to end through the real binary and the real simulator: the same
//! command gives the same numbers, a killed run resumes to the uninterrupted result, a
//! corrupt checkpoint is refused, and mismatched sources are refused before anything runs.

// Test helpers: a failed set-up should panic with its cause.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use transam_models::ensemble::{Ensemble, EnsembleConfig};
use transam_models::format::{
    EnvironmentMeta, FORMAT_VERSION, ModelFile, ModelMetadata, write_model_file,
};

mod common;
use transam_testkit::session::TINY;

/// Short sessions: four episodes of the tiny size.
const EPISODES: [&str; 2] = ["--episodes", "4"];

fn source_file(dir: &Path, name: &str, phi: f64, state_dim: usize, driver: &str) -> PathBuf {
    let config = EnsembleConfig {
        members: 2,
        hidden: vec![16, 16],
        ..EnsembleConfig::default()
    };
    let params = Ensemble::new(state_dim, 3, &config, 7).unwrap().to_params();
    let metadata = ModelMetadata {
        format_version: FORMAT_VERSION,
        state_dim,
        action_dim: 3,
        hidden: vec![16, 16],
        ensemble_size: 2,
        bn_eps: 1e-5,
        env: EnvironmentMeta {
            driver: driver.into(),
            phi,
            params: Default::default(),
        },
        created_at: "2026-12-14T00:00:00Z".into(),
        trainer: "test".into(),
        extra: Default::default(),
    };
    let path = dir.join(name);
    write_model_file(&path, &ModelFile { metadata, params }).unwrap();
    path
}

/// `transam run` of the tiny TRANS-AM session on two seeds, not yet started.
fn run_command(out: &Path, sources: &Path, extra: &[&str]) -> std::process::Command {
    let mut command = common::command();
    command
        .args([
            "run",
            "--phi",
            "0.0",
            "--method",
            "transam",
            "--seeds",
            "2",
            "--threads",
            "1",
        ])
        .arg("--sources")
        .arg(sources)
        .arg("--out")
        .arg(out)
        .args(EPISODES)
        .args(TINY)
        .args(extra);
    command
}

fn run(out: &Path, sources: &Path, extra: &[&str]) -> std::process::Output {
    run_command(out, sources, extra).output().unwrap()
}

/// Each of `files` has the same bytes in run directories `a` and `b`.
fn assert_same_files(a: &Path, b: &Path, files: &[&str], what: &str) {
    for f in files {
        assert_eq!(read(&a.join(f)), read(&b.join(f)), "{f} differs: {what}");
    }
}

/// Starts `command`, a run into `out`, and kills it once its checkpoint `checkpoint`
/// exists, before the run has finished.
fn kill_once_written(mut command: std::process::Command, out: &Path, checkpoint: &str) {
    let mut child = command
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let ckpt = out.join("checkpoints").join(checkpoint);
    let start = Instant::now();
    while !ckpt.exists() && start.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(ckpt.exists(), "no checkpoint {checkpoint} was written");
    assert!(
        !out.join("sessions.json").exists(),
        "the run finished before it could be killed"
    );
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn same_seed_same_numbers_and_kill_resume_matches() {
    let dir = tempfile::tempdir().unwrap();
    let src = source_file(dir.path(), "src.safetensors", -0.6, 8, "sim");

    let a = dir.path().join("a");
    common::ok(&run(&a, &src, &[]));
    let b = dir.path().join("b");
    let stdout = common::ok(&run(&b, &src, &[]));
    assert_same_files(
        &a,
        &b,
        &["episodes.csv", "sessions.csv", "sessions.json"],
        "differs between identical runs",
    );
    assert!(stdout.contains("weight aux"), "{stdout}");
    // Every episode records the prequential error of the model it was planned with.
    let sessions: serde_json::Value =
        serde_json::from_str(&read(&a.join("sessions.json"))).unwrap();
    let episodes = sessions[0]["episodes"].as_array().unwrap();
    assert!(
        episodes.iter().all(|e| e["model_error"]
            .as_f64()
            .is_some_and(|x| x.is_finite() && x >= 0.0)),
        "{episodes:?}"
    );
    // And planned episodes (all but the random first) their stop foresight, which the run
    // counts in its summary line.
    assert!(
        episodes[0].get("foresight").is_none()
            && episodes[1..]
                .iter()
                .all(|e| e["foresight"]["members"].as_u64().is_some()),
        "{episodes:?}"
    );
    assert!(stdout.contains("planned episodes"), "{stdout}");
    // A finished session keeps only its compact result, not its checkpoint.
    let kept: Vec<String> = std::fs::read_dir(a.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    let mut kept_sorted = kept.clone();
    kept_sorted.sort();
    assert_eq!(
        kept_sorted,
        ["session-0.result.json", "session-1.result.json"],
        "{kept:?}"
    );
    // Resuming a finished run reruns nothing and gives the same files.
    common::ok(&run(&a, &src, &["--resume"]));
    assert_same_files(&a, &b, &["episodes.csv", "sessions.csv"], "after resume");

    // Kill a run once its first checkpoint exists, then resume it.
    let c = dir.path().join("c");
    kill_once_written(run_command(&c, &src, &[]), &c, "session-0.ckpt");
    common::ok(&run(&c, &src, &["--resume"]));
    assert_same_files(
        &a,
        &c,
        &["episodes.csv", "sessions.csv", "sessions.json"],
        ": resumed run differs from uninterrupted run",
    );

    // Resuming with other source models (same count, other bytes) is refused.
    let other = source_file(dir.path(), "other.safetensors", 0.6, 8, "sim");
    let err = common::failed(&run(&a, &other, &["--resume"]));
    assert!(err.contains("different session"), "{err}");

    // A corrupt finished result is refused, never silently rerun.
    let finished = a.join("checkpoints").join("session-1.result.json");
    let bytes = std::fs::read(&finished).unwrap();
    std::fs::write(&finished, &bytes[..bytes.len() / 2]).unwrap();
    let err = common::failed(&run(&a, &src, &["--resume"]));
    assert!(
        err.contains("corrupt") && err.contains("session-1.result.json"),
        "{err}"
    );

    // So is a corrupt checkpoint of an unfinished session.
    std::fs::remove_file(&finished).unwrap();
    let ckpt = c.join("checkpoints").join("session-1.ckpt");
    std::fs::remove_file(c.join("checkpoints").join("session-1.result.json")).unwrap();
    std::fs::write(&ckpt, b"transam-checkpoint-v2 00\n{}").unwrap();
    let err = common::failed(&run(&c, &src, &["--resume"]));
    assert!(
        err.contains("corrupt") && err.contains("session-1.ckpt"),
        "{err}"
    );

    // A checkpoint written before termination-aware planning (format v1) is refused with
    // the reason, never mixed into a session of today's model.
    std::fs::write(&ckpt, b"transam-checkpoint-v1 00\n{}").unwrap();
    let err = common::failed(&run(&c, &src, &["--resume"]));
    assert!(
        err.contains("older transam") && err.contains("session-1.ckpt"),
        "{err}"
    );
}

#[test]
fn mismatched_sources_are_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let wrong_dim = source_file(dir.path(), "five.safetensors", 0.3, 5, "sim");
    let err = common::failed(&run(&dir.path().join("x"), &wrong_dim, &[]));
    assert!(
        err.contains("five.safetensors")
            && err.contains("state dim 5")
            && err.contains("state dim 8"),
        "{err}"
    );

    let wrong_driver = source_file(dir.path(), "ur5.safetensors", 0.3, 8, "ur5");
    let err = common::failed(&run(&dir.path().join("y"), &wrong_driver, &[]));
    assert!(
        err.contains("ur5.safetensors") && err.contains("\"ur5\"") && err.contains("\"sim\""),
        "{err}"
    );
    assert!(!dir.path().join("x").join("sessions.json").exists());
}

/// A barrier that is negative or not finite is refused naming the flag, and nothing is
/// written.
#[test]
fn bad_safety_barriers_are_refused_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let source = source_file(dir.path(), "s.safetensors", 0.3, 8, "sim");
    let cases = [("--safety-barrier", ["-0.1", "NaN", "inf", "some"])];
    for (flag, values) in cases {
        for value in values {
            let err = common::failed(&run(
                &dir.path().join("x"),
                &source,
                &[&format!("{flag}={value}")],
            ));
            assert!(err.contains(flag), "{flag}={value}: {err}");
        }
    }
    assert!(!dir.path().join("x").exists());
}

#[test]
fn bad_particle_and_propagation_flags_are_refused_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let source = source_file(dir.path(), "s.safetensors", 0.3, 8, "sim");
    // Zero particles, text, and an unknown propagation: clap names the flag.
    for (flags, flag) in [
        (vec!["--particles", "0"], "--particles"),
        (vec!["--particles", "two"], "--particles"),
        (vec!["--propagation", "ts-2"], "--propagation"),
    ] {
        let err = common::failed(&run(&dir.path().join("x"), &source, &flags));
        assert!(err.contains(flag), "{flags:?}: {err}");
    }
    // More particles than the 40 sampled sequences of TINY: the planner's check names it.
    let err = common::failed(&run(&dir.path().join("x"), &source, &["--particles", "41"]));
    assert!(err.contains("particles") && err.contains("41"), "{err}");
    assert!(!dir.path().join("x").exists());
}

/// A finished session that revision 5148485 wrote with `--stop-risk 3` (the fixture: the
/// tiny scratch session below, one seed, two episodes) is refused naming the flag when a
/// resumed run would reuse it, and nothing runs.
#[test]
fn a_session_written_with_a_removed_option_is_refused_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x");
    let checkpoints = out.join("checkpoints");
    std::fs::create_dir_all(&checkpoints).unwrap();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("fixtures")
        .join("stop-risk-5148485.result.json");
    std::fs::copy(&fixture, checkpoints.join("session-0.result.json")).unwrap();
    let mut command = common::command();
    command
        .args(["run", "--phi", "0.0", "--method", "scratch", "--seeds", "1"])
        .args(["--threads", "1", "--episodes", "2", "--resume"])
        .arg("--out")
        .arg(&out)
        .args(TINY);
    let err = common::failed(&command.output().unwrap());
    assert!(
        err.contains("was written with --stop-risk, which transam no longer has")
            && err.contains("docs/results/planner-pilots/")
            && err.contains("5148485"),
        "{err}"
    );
    assert!(!out.join("episodes.csv").exists());
}

/// A removed flag is no flag at all: clap refuses it by name.
#[test]
fn a_removed_flag_is_an_unexpected_argument() {
    let dir = tempfile::tempdir().unwrap();
    let source = source_file(dir.path(), "s.safetensors", 0.3, 8, "sim");
    let err = common::failed(&run(&dir.path().join("x"), &source, &["--shield"]));
    assert!(err.contains("unexpected argument '--shield'"), "{err}");
    assert!(!dir.path().join("x").exists());
}

/// `transam run --help` stays a product's page: at most 33 options besides --help,
/// grouped under headings. (32 until `--publish`, which a cell that gives back chooses on
/// purpose; the next option has to displace one.)
#[test]
fn run_help_has_at_most_33_options_under_headings() {
    let out = common::transam(&["run", "--help"]);
    let help = String::from_utf8_lossy(&out.stdout).to_string();
    let options = help
        .lines()
        .filter(|l| l.trim_start().starts_with('-') && !l.contains("--help"))
        .count();
    assert!(options <= 33, "{options} options:\n{help}");
    for heading in ["Run:", "Session:", "Model:", "Planner:", "Registry:"] {
        assert!(help.lines().any(|l| l == heading), "no {heading}\n{help}");
    }
}
