//! Aggregates loaded with their parents (`transam_models::lineage`): a TransAm written as an
//! aggregate and read back with its parents predicts bit for bit what it predicted, for
//! every member, for mixed routing and for the member mean, also two generations down; and
//! each way a closure can fail is refused, naming what is wrong.

// Test helpers panic on failure, which is how a test fails.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod format_common;

use std::collections::HashMap;

use format_common::sample_env;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::Dynamics;
use transam_models::data::Transitions;
use transam_models::dynamics::Batch;
use transam_models::ensemble::{Ensemble, EnsembleConfig};
use transam_models::format::{
    AggregateFile, EnvironmentMeta, FormatError, ModelFile, ModelMetadata, write_aggregate,
    write_model,
};
use transam_models::lineage::{Closure, LineageError, load_aggregate, sha256_hex};
use transam_models::transam::{AggregationMode, TransAm, TransAmConfig};

const D: usize = 3;
const A: usize = 2;

/// Transitions of a 3-D system with a 2-D action whose motion depends on `phi`.
fn transitions(rows: usize, phi: f32, seed: u64) -> Transitions {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = Transitions::new(D, A);
    for _ in 0..rows {
        let s: Vec<f32> = (0..D).map(|_| rng.random_range(-1.0..1.0)).collect();
        let a: Vec<f32> = (0..A).map(|_| rng.random_range(-1.0..1.0)).collect();
        let next = [
            s[0] + 0.2 * a[0] + phi * 0.1 * s[1],
            s[1] + 0.1 * (s[0] * phi).sin() - 0.05 * a[1],
            s[2] + 0.3 * a[0] * a[1] + phi * 0.02,
        ];
        t.push(&s, &a, &next).unwrap();
    }
    t
}

fn ensemble_config(members: usize) -> EnsembleConfig {
    EnsembleConfig {
        members,
        hidden: vec![16, 8],
        lr: 3e-3,
        batch_size: 16,
        bootstrap: true,
    }
}

/// A source ensemble trained a few epochs on its own instance φ.
fn trained_source(members: usize, phi: f32, seed: u64) -> Ensemble {
    let mut e = Ensemble::new(D, A, &ensemble_config(members), seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
    e.train(&transitions(96, phi, seed), 4, &mut rng).unwrap();
    e
}

fn source_bytes(e: &Ensemble, phi: f64) -> Vec<u8> {
    let params = e.to_params();
    let metadata = ModelMetadata::for_params(
        &params,
        sample_env(phi),
        "2026-12-24T00:00:00Z",
        "lineage test",
    );
    write_model(&ModelFile { metadata, params }).unwrap()
}

/// A TRANS-AM model over `sources`, trained a few epochs at φ = 0.3 (θ moves off 1/K).
fn trained_transam(sources: Vec<Box<dyn Dynamics + Send>>, mode: AggregationMode) -> TransAm {
    let config = TransAmConfig {
        mode,
        aux: ensemble_config(4),
        agg_lr: Some(1e-2),
        ..TransAmConfig::default()
    };
    let mut model = TransAm::new(sources, D, A, &config, 11).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    model.train(&transitions(80, 0.3, 5), 3, &mut rng).unwrap();
    model
}

fn aggregate_bytes(model: &TransAm, parents: &[&[u8]]) -> Vec<u8> {
    let digests = parents.iter().map(|b| sha256_hex(b)).collect();
    let file = AggregateFile::from_model(
        model,
        digests,
        sample_env(0.3),
        "2026-12-24T00:00:00Z",
        "lineage test",
    )
    .unwrap();
    write_aggregate(&file).unwrap()
}

/// A content-addressed store of files, as a registry or a cell's cache holds them.
#[derive(Default, Clone)]
struct Store(HashMap<String, Vec<u8>>);

impl Store {
    fn put(&mut self, bytes: &[u8]) -> String {
        let digest = sha256_hex(bytes);
        self.0.insert(digest.clone(), bytes.to_vec());
        digest
    }
    fn fetch(&self) -> impl FnMut(&str) -> Option<Vec<u8>> + '_ {
        |digest| self.0.get(digest).cloned()
    }
}

fn rows(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let states = (0..n * D).map(|_| rng.random_range(-1.5..1.5)).collect();
    let actions = (0..n * A).map(|_| rng.random_range(-1.0..1.0)).collect();
    (states, actions)
}

/// Every prediction a planner can ask for: each member on all rows, rows routed to
/// different members in one call, and the member mean — as bits.
fn predictions(model: &mut dyn Dynamics) -> Vec<Vec<u32>> {
    let n = 24;
    let (states, actions) = rows(n, 77);
    let e = model.ensemble_size() as u32;
    let mut routings: Vec<Vec<u32>> = (0..e).map(|m| vec![m; n]).collect();
    routings.push((0..n as u32).map(|i| (i * 7 + 3) % e).collect());
    routings.push(Vec::new());
    routings
        .iter()
        .map(|members| {
            let mut next = vec![0f32; n * D];
            model
                .predict(Batch::new(&states, &actions, members), &mut next)
                .unwrap();
            next.iter().map(|v| v.to_bits()).collect()
        })
        .collect()
}

/// Two sources (2 and 3 members, so member m of a 4-member aggregate wraps differently in
/// each), their files in `store`, and a first-generation TransAm trained over them.
fn first_generation(store: &mut Store) -> (TransAm, Vec<u8>, [Ensemble; 2]) {
    let a = trained_source(2, -0.6, 1);
    let b = trained_source(3, 0.6, 2);
    let (a_bytes, b_bytes) = (source_bytes(&a, -0.6), source_bytes(&b, 0.6));
    store.put(&a_bytes);
    store.put(&b_bytes);
    let model = trained_transam(
        vec![Box::new(a.clone()), Box::new(b.clone())],
        AggregationMode::Full,
    );
    let bytes = aggregate_bytes(&model, &[&a_bytes, &b_bytes]);
    (model, bytes, [a, b])
}

#[test]
fn an_aggregate_read_back_with_its_parents_predicts_bit_for_bit() {
    let mut store = Store::default();
    let (mut original, bytes, _) = first_generation(&mut store);
    assert_ne!(original.weights()[0], 0.5, "training moved θ");
    let closure = Closure::resolve(&bytes, store.fetch(), 4).unwrap();
    assert_eq!(closure.depth(), 1);
    assert_eq!(closure.models().len(), 2);
    assert_eq!(closure.root_digest(), sha256_hex(&bytes));
    let mut loaded = closure.instantiate().unwrap();
    assert_eq!(loaded.ensemble_size(), 4);
    assert_eq!(loaded.weights(), original.weights());
    assert_eq!(predictions(&mut loaded), predictions(&mut original));
}

#[test]
fn every_aggregation_mode_reads_back_bit_for_bit() {
    for mode in [AggregationMode::NoAux, AggregationMode::MeanAgg] {
        let mut store = Store::default();
        let a = trained_source(2, -0.6, 1);
        let b = trained_source(3, 0.6, 2);
        let (a_bytes, b_bytes) = (source_bytes(&a, -0.6), source_bytes(&b, 0.6));
        store.put(&a_bytes);
        store.put(&b_bytes);
        let mut original = trained_transam(vec![Box::new(a), Box::new(b)], mode);
        let bytes = aggregate_bytes(&original, &[&a_bytes, &b_bytes]);
        let mut loaded = load_aggregate(&bytes, store.fetch(), 1).unwrap();
        assert_eq!(loaded.mode(), mode);
        // Without the auxiliary model the aggregate has the largest source's members.
        assert_eq!(loaded.ensemble_size(), original.ensemble_size(), "{mode:?}");
        assert_eq!(
            predictions(&mut loaded),
            predictions(&mut original),
            "{mode:?}"
        );
    }
}

#[test]
fn a_second_generation_over_a_loaded_first_predicts_bit_for_bit() {
    let mut store = Store::default();
    let (_, gen1_bytes, [a, _]) = first_generation(&mut store);
    store.put(&gen1_bytes);
    // The second cell pulls the first cell's model and one of its parents (a shared
    // ancestor: reached directly and through the first generation).
    let gen1 = load_aggregate(&gen1_bytes, store.fetch(), 1).unwrap();
    let a_bytes = source_bytes(&a, -0.6);
    let mut original = trained_transam(vec![Box::new(gen1), Box::new(a)], AggregationMode::Full);
    let bytes = aggregate_bytes(&original, &[&gen1_bytes, &a_bytes]);

    let closure = Closure::resolve(&bytes, store.fetch(), 2).unwrap();
    assert_eq!(closure.depth(), 2);
    assert_eq!(closure.models().len(), 3, "gen 1, a, b: a once");
    let mut loaded = closure.instantiate().unwrap();
    assert_eq!(predictions(&mut loaded), predictions(&mut original));
}

#[test]
fn missing_parents_are_all_named() {
    let mut store = Store::default();
    let (_, gen1_bytes, [_, b]) = first_generation(&mut store);
    let gen1_digest = store.put(&gen1_bytes);
    let c = trained_source(2, 0.0, 3);
    let c_bytes = source_bytes(&c, 0.0);
    let gen1 = load_aggregate(&gen1_bytes, store.fetch(), 1).unwrap();
    let model = trained_transam(vec![Box::new(gen1), Box::new(c)], AggregationMode::Full);
    let bytes = aggregate_bytes(&model, &[&gen1_bytes, &c_bytes]);

    // c (a direct parent) was never stored; b (a grandparent) is removed.
    let b_digest = sha256_hex(&source_bytes(&b, 0.6));
    store.0.remove(&b_digest);
    let err = Closure::resolve(&bytes, store.fetch(), 3).unwrap_err();
    let c_digest = sha256_hex(&c_bytes);
    assert_eq!(
        err,
        LineageError::MissingParents {
            digests: vec![c_digest.clone(), b_digest.clone()]
        }
    );
    assert_eq!(err.code(), "missing_parents");
    let message = err.to_string();
    assert!(
        message.contains(&c_digest) && message.contains(&b_digest),
        "{message}"
    );

    // Without the first generation, its parents cannot be known: only it is named.
    store.0.remove(&gen1_digest);
    let err = Closure::resolve(&bytes, store.fetch(), 3).unwrap_err();
    assert_eq!(
        err,
        LineageError::MissingParents {
            digests: vec![gen1_digest, c_digest]
        }
    );
}

#[test]
fn a_parent_whose_bytes_do_not_match_its_digest_is_refused() {
    let mut store = Store::default();
    let (_, bytes, [a, _]) = first_generation(&mut store);
    let a_digest = sha256_hex(&source_bytes(&a, -0.6));
    // The store hands out other bytes under a's digest.
    let forged = source_bytes(&trained_source(2, -0.6, 9), -0.6);
    store.0.insert(a_digest.clone(), forged.clone());
    let err = Closure::resolve(&bytes, store.fetch(), 1).unwrap_err();
    assert_eq!(
        err,
        LineageError::DigestMismatch {
            expected: a_digest,
            actual: sha256_hex(&forged)
        }
    );
    assert_eq!(err.code(), "parent_digest_mismatch");
}

#[test]
fn a_parent_that_is_not_a_valid_model_file_is_refused_with_its_rule() {
    let mut store = Store::default();
    let (_, bytes, [a, _]) = first_generation(&mut store);
    let a_bytes = source_bytes(&a, -0.6);
    let mut broken = a_bytes.clone();
    broken.truncate(broken.len() - 4);
    // A parent file truncated in storage: the digest is checked first.
    store.0.insert(sha256_hex(&a_bytes), broken.clone());
    assert_eq!(
        Closure::resolve(&bytes, store.fetch(), 1)
            .unwrap_err()
            .code(),
        "parent_digest_mismatch"
    );
    // An aggregate naming a file that is not a model file at all.
    let junk = b"not a model".to_vec();
    let junk_digest = store.put(&junk);
    let mut file = AggregateFile::from_model(
        &trained_transam(vec![Box::new(a)], AggregationMode::Full),
        vec![junk_digest.clone()],
        sample_env(0.3),
        "2026-12-24T00:00:00Z",
        "t",
    )
    .unwrap();
    file.metadata.trainer = "junk parent".into();
    let err = Closure::resolve(&write_aggregate(&file).unwrap(), store.fetch(), 1).unwrap_err();
    assert!(
        matches!(&err, LineageError::InvalidParent { digest, .. } if *digest == junk_digest),
        "{err:?}"
    );
    assert_eq!(err.code(), "header_too_large");
}

#[test]
fn a_parent_of_another_driver_or_dimension_is_refused_naming_it() {
    let mut store = Store::default();
    let a = trained_source(2, -0.6, 1);
    let model = trained_transam(vec![Box::new(a.clone())], AggregationMode::Full);
    // The same ensemble, declared as learned on another driver.
    let params = a.to_params();
    let env = EnvironmentMeta {
        driver: "ur5".into(),
        ..sample_env(-0.6)
    };
    let metadata = ModelMetadata::for_params(&params, env, "2026-12-24T00:00:00Z", "t");
    let ur5 = write_model(&ModelFile { metadata, params }).unwrap();
    let ur5_digest = store.put(&ur5);
    let bytes = aggregate_bytes(&model, &[&ur5]);
    let err = Closure::resolve(&bytes, store.fetch(), 1).unwrap_err();
    assert_eq!(
        err,
        LineageError::ParentMismatch {
            child: sha256_hex(&bytes),
            parent: ur5_digest,
            field: "driver",
            parent_value: "ur5".into(),
            child_value: "sim".into(),
        }
    );

    // A parent of another state dimension.
    let wide = Ensemble::new(D + 1, A, &ensemble_config(2), 3).unwrap();
    let wide_bytes = source_bytes(&wide, -0.6);
    store.put(&wide_bytes);
    let bytes = aggregate_bytes(&model, &[&wide_bytes]);
    let err = Closure::resolve(&bytes, store.fetch(), 1).unwrap_err();
    assert!(
        matches!(
            &err,
            LineageError::ParentMismatch {
                field: "state_dim",
                ..
            }
        ),
        "{err:?}"
    );
    assert_eq!(err.code(), "parent_mismatch");
}

/// An untrained aggregate over `parents` (their files), for closures of a given shape.
fn aggregate_over(parents: &[&[u8]], store: &Store) -> Vec<u8> {
    let sources: Vec<Box<dyn Dynamics + Send>> = parents
        .iter()
        .map(|bytes| -> Box<dyn Dynamics + Send> {
            match transam_models::format::read_any(bytes).unwrap() {
                transam_models::format::AnyModelFile::Source(f) => {
                    Box::new(Ensemble::from_params(f.params).unwrap())
                }
                transam_models::format::AnyModelFile::Aggregate(_) => {
                    Box::new(load_aggregate(bytes, store.fetch(), 8).unwrap())
                }
            }
        })
        .collect();
    let config = TransAmConfig {
        aux: ensemble_config(2),
        ..TransAmConfig::default()
    };
    let model = TransAm::new(sources, D, A, &config, 4).unwrap();
    aggregate_bytes(&model, parents)
}

#[test]
fn a_closure_deeper_than_max_depth_is_refused_naming_the_depth() {
    let mut store = Store::default();
    let s = source_bytes(&trained_source(2, 0.0, 1), 0.0);
    store.put(&s);
    let y = aggregate_over(&[&s], &store); // depth 1
    store.put(&y);
    let x = aggregate_over(&[&y], &store); // depth 2
    store.put(&x);
    // Depth 3 by the path root → x → y → s, though y is also a direct parent.
    let root = aggregate_over(&[&y, &x], &store);

    assert_eq!(
        Closure::resolve(&root, store.fetch(), 3).unwrap().depth(),
        3
    );
    // Every aggregate of the closure is at most one generation below the root, so the
    // walk cannot tell early; the depth computed afterwards is exact.
    let err = Closure::resolve(&root, store.fetch(), 2).unwrap_err();
    assert_eq!(
        err,
        LineageError::TooDeep {
            depth: 3,
            at_least: false,
            max_depth: 2,
            digest: sha256_hex(&root)
        }
    );
    assert!(err.to_string().contains("depth 3"), "{err}");
    assert_eq!(err.code(), "closure_too_deep");
    // With max_depth 1 the walk stops at the first aggregate parent.
    let err = Closure::resolve(&root, store.fetch(), 1).unwrap_err();
    assert_eq!(
        err,
        LineageError::TooDeep {
            depth: 2,
            at_least: true,
            max_depth: 1,
            digest: sha256_hex(&y)
        }
    );
    assert!(err.to_string().contains("depth 2 or more"), "{err}");
    // max_depth 0 admits no aggregate at all.
    assert!(matches!(
        Closure::resolve(&y, store.fetch(), 0).unwrap_err(),
        LineageError::TooDeep {
            depth: 1,
            max_depth: 0,
            ..
        }
    ));
}

#[test]
fn a_source_is_not_loaded_as_an_aggregate() {
    let s = source_bytes(&trained_source(2, 0.0, 1), 0.0);
    let err = Closure::resolve(&s, |_: &str| None, 1).unwrap_err();
    assert!(
        matches!(err, LineageError::Aggregate(FormatError::WrongKind { .. })),
        "{err:?}"
    );
    assert_eq!(err.code(), "wrong_kind");
}
