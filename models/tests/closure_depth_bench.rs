//! act()-like cost of an aggregate against its depth: the closure model
//! (`lineage::ClosureModel`, each distinct model once per batch) beside the nested TransAm
//! (`Closure::instantiate`, once per path), in alternating rounds. Not a test of speed (no
//! wall-clock assert): run it by hand, and read the ratios (docs/performance.md,
//! "Aggregates of aggregates: act() against depth"):
//!
//! `nice -n 0 cargo test -p transam-models --test closure_depth_bench -- --ignored --nocapture`
//!
//! Shapes are `transam bench planner`'s defaults: D = 8, A = 3, hidden 200 × 200, 5
//! members everywhere; one act() is CEM's 5 iterations × horizon 3 = 15 predicts of 300 TS1
//! rows (one random member per row). Closures as the fleet builds them with K = 2 nearest:
//! depth 1 = aggregate(s1, s2); depth 2 = aggregate(gen 1, s1) — s1 reached by two paths;
//! depth 3 = aggregate(gen 2, gen 1) — gen 1 by two paths, s1 by three.

// A benchmark harness: a panic is the right failure here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod closure_common;
mod format_common;

use std::time::Instant;

use closure_common::Store;
use format_common::sample_env;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::Dynamics;
use transam_models::dynamics::Batch;
use transam_models::lineage::Closure;
use transam_models::transam::AggregationMode;

const D: usize = 8;
const A: usize = 3;
const HIDDEN: [usize; 2] = [200, 200];
const MEMBERS: usize = 5;
const ROWS: usize = 300;
const PREDICTS: usize = 15;
const ROUNDS: usize = 21;

/// A Full-mode aggregate over stored `parents`, θ at the initial 1/K and 1.
fn aggregate(store: &mut Store, parents: &[&[u8]], seed: u64) -> Vec<u8> {
    let k = parents.len();
    let mut weights = vec![1.0 / k as f32; (k + 1) * D];
    weights[k * D..].fill(1.0);
    store.aggregate(parents, MEMBERS, AggregationMode::Full, weights, seed)
}

/// One act()'s predicts; returns milliseconds.
fn act(model: &mut dyn Dynamics, batches: &[(Vec<f32>, Vec<f32>, Vec<u32>)]) -> f64 {
    let mut next = vec![0f32; ROWS * D];
    let t = Instant::now();
    for (states, actions, members) in batches {
        model
            .predict(Batch::new(states, actions, members), &mut next)
            .unwrap();
    }
    let ms = t.elapsed().as_secs_f64() * 1e3;
    std::hint::black_box(&next);
    ms
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
#[ignore = "a benchmark: run by hand with --ignored --nocapture"]
fn act_against_depth_closure_model_beside_nested_transam() {
    let mut store = Store::new(D, A, &HIDDEN, sample_env(0.0));
    let s1 = store.source(MEMBERS, 1);
    let s2 = store.source(MEMBERS, 2);
    let gen1 = aggregate(&mut store, &[&s1, &s2], 10);
    let gen2 = aggregate(&mut store, &[&gen1, &s1], 11);
    let gen3 = aggregate(&mut store, &[&gen2, &gen1], 12);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let batches: Vec<(Vec<f32>, Vec<f32>, Vec<u32>)> = (0..PREDICTS)
        .map(|_| {
            (
                (0..ROWS * D).map(|_| rng.random_range(-1.0..1.0)).collect(),
                (0..ROWS * A).map(|_| rng.random_range(-1.0..1.0)).collect(),
                (0..ROWS)
                    .map(|_| rng.random_range(0..MEMBERS as u32))
                    .collect(),
            )
        })
        .collect();
    println!(
        "threads {}; {PREDICTS} predicts × {ROWS} TS1 rows per act; {ROUNDS} alternating rounds",
        rayon::current_num_threads()
    );
    println!(
        "depth | ensemble runs nested / closure | nested ms | closure ms | closure / nested (median of rounds)"
    );
    for (depth, root) in [(1, &gen1), (2, &gen2), (3, &gen3)] {
        let closure = Closure::resolve(root, store.fetch(), 3).unwrap();
        assert_eq!(closure.depth(), depth);
        let mut nested = closure.instantiate().unwrap();
        let mut model = closure.model().unwrap();
        // Same bits, and both warmed up (buffers grown).
        let (states, actions, members) = &batches[0];
        let (mut a, mut b) = (vec![0f32; ROWS * D], vec![0f32; ROWS * D]);
        nested
            .predict(Batch::new(states, actions, members), &mut a)
            .unwrap();
        model
            .predict(Batch::new(states, actions, members), &mut b)
            .unwrap();
        assert_eq!(
            a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        let nested_runs = [0, 3, 5, 9][depth];
        let closure_runs = model.evaluations_per_call(true);
        let (mut tn, mut tc, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
        for round in 0..ROUNDS {
            let (n, c) = if round % 2 == 0 {
                let n = act(&mut nested, &batches);
                (n, act(&mut model, &batches))
            } else {
                let c = act(&mut model, &batches);
                (act(&mut nested, &batches), c)
            };
            tn.push(n);
            tc.push(c);
            ratio.push(c / n);
        }
        println!(
            "{depth} | {nested_runs} / {closure_runs} | {:.2} | {:.2} | {:.3}",
            median(tn),
            median(tc),
            median(ratio)
        );
    }
}
