//! Interop with the Python `safetensors` package: a file exported from numpy following
//! docs/model-format.md loads and predicts what numpy predicts (within 1e-5), and a file
//! written here loads in Python and predicts there what it predicts here; an aggregate two
//! generations deep is read in Python with its parents, predicts there what it predicts
//! here, and written back from numpy reads as the same aggregate.
//!
//! These tests need `python3` with `safetensors` and `numpy`; without them they FAIL,
//! saying `pip install safetensors numpy`.

// Test helpers panic on failure, which is how a test fails.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod format_common;

use std::path::{Path, PathBuf};
use std::process::Command;

use format_common::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use transam_models::Dynamics;
use transam_models::dynamics::Batch;
use transam_models::ensemble::Ensemble;
use transam_models::format::{
    AGGREGATE_FORMAT_VERSION, AggregateFile, ModelFile, ModelMetadata, read_aggregate,
    read_model_file, write_aggregate, write_model, write_model_file,
};
use transam_models::lineage::{load_aggregate, sha256_hex};
use transam_models::transam::AggregationMode;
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
fn python(name: &str, args: &[&std::ffi::OsStr]) {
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
fn check_predictions(model: &mut dyn Dynamics, reference: &Predictions) {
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
    python("write_model.py", &[dir.path().as_os_str()]);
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
    python("predict.py", &[path.as_os_str(), out.as_os_str()]);
    let reference = load_predictions(&out);
    assert_eq!(reference.metadata, file.metadata.to_map().unwrap());
    let mut model = Ensemble::from_params(file.params).unwrap();
    check_predictions(&mut model, &reference);
}

/// An aggregate over `parents` (their files) with a random auxiliary ensemble of `members`
/// and random θ, as version 2 writes it.
fn random_aggregate(seed: u64, parents: &[&[u8]], members: usize) -> AggregateFile {
    let aux = random_ensemble(seed, 8, 3, &[20, 10], members);
    let mut metadata = ModelMetadata::for_aggregate(
        &aux,
        sample_env(0.3),
        "2026-12-24T04:05:06Z",
        "transam 0.1.0 interop test",
    );
    metadata.extra.insert("cell".into(), "cell-7".into());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    AggregateFile {
        metadata,
        mode: AggregationMode::Full,
        parents: parents.iter().map(|b| sha256_hex(b)).collect(),
        weights: (0..(parents.len() + 1) * 8)
            .map(|_| rng.random_range(-0.2..1.2))
            .collect(),
        aux,
    }
}

fn source(seed: u64, members: usize, format_version: u32) -> Vec<u8> {
    let params = random_ensemble(seed, 8, 3, &[20, 10], members);
    let mut metadata =
        ModelMetadata::for_params(&params, sample_env(-0.6), "2026-12-14T04:05:06Z", "line");
    metadata.format_version = format_version;
    write_model(&ModelFile { metadata, params }).unwrap()
}

#[test]
fn an_aggregate_closure_round_trips_through_numpy() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    std::fs::create_dir(&models).unwrap();
    // Sources of 2 and 3 members (b written as version 2), a first generation of 4 members
    // over both, a second of 3 members over the first and a (a shared ancestor).
    let a = source(41, 2, 1);
    let b = source(42, 3, AGGREGATE_FORMAT_VERSION);
    let gen1 = write_aggregate(&random_aggregate(43, &[&a, &b], 4)).unwrap();
    let root = random_aggregate(44, &[&gen1, &a], 3);
    let root_bytes = write_aggregate(&root).unwrap();
    for bytes in [&a, &b, &gen1, &root_bytes] {
        std::fs::write(
            models.join(format!("{}.safetensors", sha256_hex(bytes))),
            bytes,
        )
        .unwrap();
    }
    let fetch = |digest: &str| std::fs::read(models.join(format!("{digest}.safetensors"))).ok();

    let out = dir.path().join("out");
    let root_digest = sha256_hex(&root_bytes);
    python(
        "aggregate.py",
        &[models.as_os_str(), root_digest.as_ref(), out.as_os_str()],
    );
    let reference = load_predictions(&out.join("predictions.json"));
    assert_eq!(reference.metadata, read_listing_metadata(&root_bytes));
    let mut model = load_aggregate(&root_bytes, fetch, 2).unwrap();
    check_predictions(&mut model, &reference);

    // Written back by numpy's exporter: the same aggregate, and the same predictions.
    let again = std::fs::read(out.join("roundtrip.safetensors")).unwrap();
    assert_eq!(read_aggregate(&again).unwrap(), root);
    let mut reloaded = load_aggregate(&again, fetch, 2).unwrap();
    let (states, actions) = (flat(&reference.states), flat(&reference.actions));
    for m in 0..model.ensemble_size() as u32 {
        let members = vec![m; reference.states.len()];
        let mut ours = vec![0f32; states.len()];
        let mut theirs = vec![0f32; states.len()];
        model
            .predict(Batch::new(&states, &actions, &members), &mut ours)
            .unwrap();
        reloaded
            .predict(Batch::new(&states, &actions, &members), &mut theirs)
            .unwrap();
        assert_eq!(
            ours.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            theirs.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "member {m}"
        );
    }
}

fn read_listing_metadata(bytes: &[u8]) -> std::collections::BTreeMap<String, String> {
    transam_models::format::inspect(bytes).unwrap().metadata
}
