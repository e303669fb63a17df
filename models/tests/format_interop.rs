//! Interop with the Python `safetensors` package: a file exported from numpy following
//! docs/model-format.md loads and predicts what numpy predicts (within 1e-5), and a file
//! written here loads in Python and predicts there what it predicts here.
//!
//! These tests need `python3` with `safetensors` and `numpy`; without them they FAIL,
//! saying `pip install safetensors numpy`.

// Test helpers panic on failure, which is how a test fails.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod format_common;

use std::path::{Path, PathBuf};
use std::process::Command;

use format_common::*;
use serde::Deserialize;
use transam_models::Dynamics;
use transam_models::dynamics::Batch;
use transam_models::ensemble::Ensemble;
use transam_models::format::{ModelFile, ModelMetadata, read_model_file, write_model_file};
use transam_testkit::ensemble::random_ensemble;

const TOLERANCE: f64 = 1e-5;

#[derive(Deserialize)]
struct Predictions {
    states: Vec<Vec<f64>>,
    actions: Vec<Vec<f64>>,
    /// `[member][row][state dim]`.
    members: Vec<Vec<Vec<f64>>>,
    mean: Vec<Vec<f64>>,
    #[serde(default)]
    metadata: std::collections::BTreeMap<String, String>,
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(name)
}

/// Runs a script of `tests/python`, failing the test with the fix when Python or its
/// modules are missing.
fn python(name: &str, args: &[&Path]) {
    let output = match Command::new("python3")
        .arg(script(name))
        .args(args)
        .output()
    {
        Ok(o) => o,
        Err(e) => panic!(
            "cannot run python3 ({e}): the interop tests need Python 3 with \
             `pip install safetensors numpy`"
        ),
    };
    assert!(
        output.status.success(),
        "python3 {name} failed ({}); if a module is missing: pip install safetensors numpy\n\
         stdout: {}\nstderr: {}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr),
    );
}

fn load_predictions(path: &Path) -> Predictions {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn flat(rows: &[Vec<f64>]) -> Vec<f32> {
    rows.iter().flatten().map(|&v| v as f32).collect()
}

/// Largest |ours − numpy| over all rows; panics naming the first entry over tolerance.
fn compare(what: &str, ours: &[f32], reference: &[Vec<f64>]) -> f64 {
    let d = reference[0].len();
    let mut worst = 0f64;
    for (i, (&o, &r)) in ours.iter().zip(reference.iter().flatten()).enumerate() {
        let err = (o as f64 - r).abs();
        assert!(
            err <= TOLERANCE,
            "{what}: row {} dim {}: ours {o}, numpy {r}, |diff| {err:e} > {TOLERANCE:e}",
            i / d,
            i % d
        );
        worst = worst.max(err);
    }
    assert_eq!(ours.len(), reference.len() * d, "{what}: row count");
    worst
}

/// Checks every member (TS-style routing) and the member mean against `reference`.
fn check_predictions(model: &mut Ensemble, reference: &Predictions) {
    let (states, actions) = (flat(&reference.states), flat(&reference.actions));
    let n = reference.states.len();
    let mut next = vec![0f32; states.len()];
    assert_eq!(model.ensemble_size(), reference.members.len());
    for (m, expected) in reference.members.iter().enumerate() {
        model
            .predict(Batch::new(&states, &actions, &vec![m as u32; n]), &mut next)
            .unwrap();
        let worst = compare(&format!("member {m}"), &next, expected);
        eprintln!("member {m}: max |diff| {worst:e}");
    }
    // Rows routed to different members in one call, as trajectory sampling does.
    let routing: Vec<u32> = (0..n)
        .map(|i| (i % reference.members.len()) as u32)
        .collect();
    model
        .predict(Batch::new(&states, &actions, &routing), &mut next)
        .unwrap();
    let mixed: Vec<Vec<f64>> = (0..n)
        .map(|i| reference.members[routing[i] as usize][i].clone())
        .collect();
    compare("mixed routing", &next, &mixed);
    model
        .predict(Batch::mean(&states, &actions), &mut next)
        .unwrap();
    let worst = compare("member mean", &next, &reference.mean);
    eprintln!("mean: max |diff| {worst:e}");
}

#[test]
fn numpy_exported_file_predicts_like_numpy() {
    let dir = tempfile::tempdir().unwrap();
    python("write_model.py", &[dir.path()]);
    let file = read_model_file(dir.path().join("model.safetensors")).unwrap();

    let meta = &file.metadata;
    assert_eq!((meta.state_dim, meta.action_dim), (8, 3));
    assert_eq!(meta.hidden, vec![32, 24]);
    assert_eq!(meta.ensemble_size, 3);
    assert_eq!(meta.bn_eps, 1e-5);
    assert_eq!(meta.env.driver, "sim");
    assert_eq!(meta.env.phi, -0.3);
    assert_eq!(meta.env.params["seed"], 3);
    assert_eq!(meta.created_at, "2026-12-14T04:05:06Z");
    assert_eq!(
        meta.extra["description"],
        "random weights for the interop test"
    );

    let reference = load_predictions(&dir.path().join("predictions.json"));
    let mut model = Ensemble::from_params(file.params).unwrap();
    check_predictions(&mut model, &reference);
}

#[test]
fn rust_written_file_predicts_the_same_in_numpy() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rust.safetensors");
    let params = random_ensemble(99, 8, 3, &[20, 10], 4);
    let mut metadata = ModelMetadata::for_params(
        &params,
        sample_env(0.6),
        "2026-12-14T04:05:06Z",
        "transam 0.1.0 interop test",
    );
    metadata.extra.insert("cell".into(), "line-7".into());
    let file = ModelFile { metadata, params };
    write_model_file(&path, &file).unwrap();

    let out = dir.path().join("predictions.json");
    python("predict.py", &[&path, &out]);
    let reference = load_predictions(&out);
    assert_eq!(reference.metadata, file.metadata.to_map().unwrap());
    let mut model = Ensemble::from_params(file.params).unwrap();
    check_predictions(&mut model, &reference);
}
