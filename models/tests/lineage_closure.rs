//! A whole closure as one model (`transam_models::lineage::ClosureModel`): it predicts bit
//! for bit what `Closure::instantiate`'s nested TransAm predicts — depth 1, 2 and 3, with
//! shared ancestors, in every aggregation mode, for member means and per-row members —
//! while evaluating a shared ancestor once per batch (once per distinct routing when two
//! paths ask it for different members), and allocates nothing after its first call.

// Test helpers panic on failure, which is how a test fails.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod closure_common;
mod format_common;

use closure_common::{Store, random_weights};
use format_common::sample_env;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::Dynamics;
use transam_models::dynamics::Batch;
use transam_models::lineage::{Closure, ClosureModel, sha256_hex};
use transam_models::transam::AggregationMode;

const D: usize = 3;
const A: usize = 2;
const MODES: [AggregationMode; 3] = [
    AggregationMode::Full,
    AggregationMode::NoAux,
    AggregationMode::MeanAgg,
];

fn store() -> Store {
    Store::new(D, A, &[16, 8], sample_env(0.1))
}

/// An aggregate in `mode` over `parents` with random θ.
fn aggregate(
    store: &mut Store,
    parents: &[&[u8]],
    aux_members: usize,
    mode: AggregationMode,
    seed: u64,
) -> Vec<u8> {
    let weights = random_weights(parents.len(), D, mode, seed);
    store.aggregate(parents, aux_members, mode, weights, seed)
}

fn rows(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    closure_common::rows(n, D, A, seed)
}

/// Every routing a planner can ask for, at two batch sizes (buffers shrink and regrow):
/// each member on all rows, mixed and random members per row, the member mean — as bits.
fn predictions(model: &mut dyn Dynamics) -> Vec<Vec<u32>> {
    let e = model.ensemble_size() as u32;
    let mut out = Vec::new();
    for n in [24usize, 7, 31] {
        let (states, actions) = rows(n, 77 + n as u64);
        let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
        let mut routings: Vec<Vec<u32>> = (0..e).map(|m| vec![m; n]).collect();
        routings.push((0..n as u32).map(|i| (i * 7 + 3) % e).collect());
        routings.push((0..n).map(|_| rng.random_range(0..e)).collect());
        routings.push(Vec::new());
        for members in &routings {
            let mut next = vec![0f32; n * D];
            model
                .predict(Batch::new(&states, &actions, members), &mut next)
                .unwrap();
            out.push(next.iter().map(|v| v.to_bits()).collect());
        }
    }
    out
}

/// The closure model of `root` predicts the nested TransAm's bits; returns it.
fn check_bit_for_bit(root: &[u8], store: &Store, depth: usize, what: &str) -> ClosureModel {
    let closure = Closure::resolve(root, store.fetch(), 3).unwrap();
    assert_eq!(closure.depth(), depth, "{what}");
    let mut nested = closure.instantiate().unwrap();
    let mut model = closure.model().unwrap();
    assert_eq!(model.ensemble_size(), nested.ensemble_size(), "{what}");
    assert_eq!((model.state_dim(), model.action_dim()), (D, A));
    assert!(model.rows_independent());
    let expected = predictions(&mut nested);
    let got = predictions(&mut model);
    assert_eq!(got.len(), expected.len());
    for (i, (g, e)) in got.iter().zip(&expected).enumerate() {
        assert_eq!(g, e, "{what}: prediction {i} differs");
    }
    model
}

/// Closures of depth 1, 2 and 3 in `mode`, each with shared ancestors: returns the root
/// files and the stored files.
fn closures(mode: AggregationMode) -> (Store, Vec<u8>, Vec<u8>, Vec<u8>) {
    let mut store = store();
    let s2 = store.source(2, 1);
    let s3 = store.source(3, 2);
    let s5 = store.source(5, 3);
    let one = store.source(1, 4);
    // Depth 1: members 2, 3 and a one-member source (which always gets the mean).
    let gen1 = aggregate(&mut store, &[&s2, &s3, &one], 4, mode, 10);
    // Depth 2, a diamond: s3 through gen1 and through b (aux 3), s2 also directly.
    let b = aggregate(&mut store, &[&s3, &s5], 3, mode, 11);
    let gen2 = aggregate(&mut store, &[&gen1, &b, &s2], 5, mode, 12);
    // Depth 3: gen2, gen1 again (through gen2 too) and s5.
    let gen3 = aggregate(&mut store, &[&gen2, &gen1, &s5], 4, mode, 13);
    (store, gen1, gen2, gen3)
}

#[test]
fn a_closure_model_predicts_the_nested_models_bits_at_depth_1_2_and_3_in_every_mode() {
    for mode in MODES {
        let (store, gen1, gen2, gen3) = closures(mode);
        check_bit_for_bit(&gen1, &store, 1, &format!("{mode:?} depth 1"));
        check_bit_for_bit(&gen2, &store, 2, &format!("{mode:?} depth 2"));
        check_bit_for_bit(&gen3, &store, 3, &format!("{mode:?} depth 3"));
    }
}

/// Runs one batch through `model`, with members or as a mean.
fn one_batch(model: &mut ClosureModel, with_members: bool) {
    let n = 40;
    let (states, actions) = rows(n, 5);
    let e = model.ensemble_size() as u32;
    let members: Vec<u32> = if with_members {
        (0..n as u32).map(|i| i % e).collect()
    } else {
        Vec::new()
    };
    let mut next = vec![0f32; n * D];
    model
        .predict(Batch::new(&states, &actions, &members), &mut next)
        .unwrap();
}

#[test]
fn a_parent_reached_by_two_paths_with_the_same_routing_is_evaluated_once_per_batch() {
    for mode in MODES {
        // Every aggregate has 4 auxiliary members (NoAux: the largest parent's, 4 too), so
        // s2 (via a and directly) and s3 (via a and b) see m mod 2 and m mod 3 either way.
        let mut store = store();
        let s2 = store.source(2, 1);
        let s3 = store.source(3, 2);
        let s4 = store.source(4, 3);
        let a = aggregate(&mut store, &[&s2, &s3, &s4], 4, mode, 10);
        let b = aggregate(&mut store, &[&s3, &s4], 4, mode, 11);
        let root = aggregate(&mut store, &[&a, &b, &s2], 4, mode, 12);
        let mut model = check_bit_for_bit(&root, &store, 2, &format!("{mode:?} diamond"));
        let digest = |bytes: &[u8]| sha256_hex(bytes);
        let before: Vec<u64> = [&s2, &s3, &s4, &a, &b, &root]
            .iter()
            .map(|f| model.evaluations(&digest(f)).unwrap())
            .collect();
        for with_members in [true, false] {
            // Root, a, b, s2, s3, s4: each once (the nested model runs s2, s3 and s4 twice).
            assert_eq!(model.evaluations_per_call(with_members), 6, "{mode:?}");
            let counts: Vec<u64> = [&s2, &s3, &s4, &a, &b, &root]
                .iter()
                .map(|f| model.evaluations(&digest(f)).unwrap())
                .collect();
            one_batch(&mut model, with_members);
            for (i, f) in [&s2, &s3, &s4, &a, &b, &root].iter().enumerate() {
                assert_eq!(
                    model.evaluations(&digest(f)).unwrap(),
                    counts[i] + 1,
                    "{mode:?} model {i}, members {with_members}"
                );
            }
        }
        assert!(before.iter().all(|&c| c > 0), "the bit-for-bit check ran");
        assert_eq!(model.evaluations(&"0".repeat(64)), None);
    }
}

#[test]
fn a_parent_asked_for_different_members_by_two_paths_is_evaluated_once_per_routing() {
    let mode = AggregationMode::Full;
    let mut store = store();
    let s2 = store.source(2, 1);
    // a has 4 members, b 3: row member 3 of the root (5 members) is s2's member
    // (3 mod 4) mod 2 = 1 through a but (3 mod 3) mod 2 = 0 through b.
    let a = aggregate(&mut store, &[&s2], 4, mode, 10);
    let b = aggregate(&mut store, &[&s2], 3, mode, 11);
    let root = aggregate(&mut store, &[&a, &b], 5, mode, 12);
    let mut model = check_bit_for_bit(&root, &store, 2, "routings differ");
    // With members: s2 on two routings; as a mean, every model once.
    assert_eq!(model.evaluations_per_call(true), 5);
    assert_eq!(model.evaluations_per_call(false), 4);
    let s2_digest = sha256_hex(&s2);
    let before = model.evaluations(&s2_digest).unwrap();
    one_batch(&mut model, true);
    assert_eq!(model.evaluations(&s2_digest).unwrap(), before + 2);
    one_batch(&mut model, false);
    assert_eq!(model.evaluations(&s2_digest).unwrap(), before + 3);
}

#[test]
fn a_closure_model_allocates_nothing_after_its_first_call_at_a_batch_size() {
    let (store, _, _, gen3) = closures(AggregationMode::Full);
    let n = 300;
    let (states, actions) = rows(n, 9);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let routings: Vec<Vec<u32>> = (0..3)
        .map(|_| (0..n).map(|_| rng.random_range(0..4)).collect())
        .collect();
    // The counter sees the calling thread's allocations only, so the calls run in a
    // one-thread pool, where that is every allocation. (With more threads an ensemble
    // also keeps a scratch per block of a member's rows, whose split depends on the
    // thread count: the ensemble's own buffers, not the closure model's.)
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let mut model = Closure::resolve(&gen3, store.fetch(), 3)
        .unwrap()
        .model()
        .unwrap();
    assert_eq!(model.ensemble_size(), 4);
    let mut next = vec![0f32; n * D];
    let info = pool.install(|| {
        // The first calls at this size: each member once on every row (an ensemble
        // keeps a buffer per member, grown to the most rows that member has had), and
        // the mean.
        for m in 0..4 {
            let members = vec![m; n];
            model
                .predict(Batch::new(&states, &actions, &members), &mut next)
                .unwrap();
        }
        model
            .predict(Batch::mean(&states, &actions), &mut next)
            .unwrap();
        allocation_counter::measure(|| {
            for members in routings.iter().map(|r| &r[..]).chain([&[][..]]) {
                model
                    .predict(Batch::new(&states, &actions, members), &mut next)
                    .unwrap();
                // A smaller batch fits the buffers grown for this one.
                model
                    .predict(
                        Batch::new(
                            &states[..10 * D],
                            &actions[..10 * A],
                            &members[..members.len().min(10)],
                        ),
                        &mut next[..10 * D],
                    )
                    .unwrap();
            }
        })
    });
    assert_eq!(info.count_total, 0, "{info:?}");
}

#[test]
fn bad_batches_are_refused_naming_the_problem() {
    let (store, gen1, _, _) = closures(AggregationMode::Full);
    let mut model = Closure::resolve(&gen1, store.fetch(), 1)
        .unwrap()
        .model()
        .unwrap();
    let (states, actions) = rows(2, 1);
    let mut next = vec![0f32; 2 * D];
    let err = model
        .predict(Batch::new(&states, &actions, &[0, 4]), &mut next)
        .unwrap_err();
    assert!(err.to_string().contains("member 4 does not exist"), "{err}");
    let mut bad = states.clone();
    bad[1] = f32::NAN;
    assert!(
        model
            .predict(Batch::mean(&bad, &actions), &mut next)
            .is_err()
    );
    let err = model
        .predict(Batch::mean(&states, &actions[..3]), &mut next)
        .unwrap_err();
    assert!(err.to_string().contains("actions length"), "{err}");
}

#[test]
fn a_closure_model_is_a_session_s_sendable_dynamics() {
    // The cell boxes it as `Box<dyn Dynamics + Send>` (client/src/sources.rs).
    fn boxed(model: ClosureModel) -> Box<dyn Dynamics + Send> {
        Box::new(model)
    }
    let (store, gen1, _, _) = closures(AggregationMode::Full);
    let model = Closure::resolve(&gen1, store.fetch(), 1)
        .unwrap()
        .model()
        .unwrap();
    let mut model = boxed(model);
    assert_eq!(model.ensemble_size(), 4);
    one_batch_dyn(&mut *model);
}

fn one_batch_dyn(model: &mut dyn Dynamics) {
    let (states, actions) = rows(3, 2);
    let mut next = vec![0f32; 3 * D];
    model
        .predict(Batch::new(&states, &actions, &[0, 1, 3]), &mut next)
        .unwrap();
    assert!(next.iter().all(|v| v.is_finite()));
}
