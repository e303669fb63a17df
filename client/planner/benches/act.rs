//! The planner's own cost: one `act()` at the paper's sizes over a model that costs almost
#![allow(clippy::unwrap_used)]
//! nothing (a linear map), so what is timed is sampling, ranking, refitting and the reward.
//! `cargo bench -p transam-planner` — numbers in `docs/performance.md`.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use transam_models::dynamics::FnDynamics;
use transam_planner::{CemConfig, CemPlanner, Propagation};

const D: usize = 8;
const A: usize = 3;

fn reward(_s: &[f32], _a: &[f32], next: &[f32], out: &mut [f32]) {
    for (o, n) in out.iter_mut().zip(next.chunks_exact(D)) {
        *o = -(n[6] * n[6] + n[7] * n[7]);
    }
}

fn bench_act(c: &mut Criterion) {
    let mut model = FnDynamics::new(D, A, |s: &[f32], a: &[f32], out: &mut [f32]| {
        for i in 0..D {
            out[i] = s[i] + 0.1 * a[i % A];
        }
    });
    let state = [0.1f32; D];
    for (name, propagation) in [("ts1", Propagation::Ts1), ("ts_inf", Propagation::TsInf)] {
        let config = CemConfig {
            propagation,
            ..CemConfig::default()
        };
        let mut planner = CemPlanner::new(config, &[-1.0; A], &[1.0; A]).unwrap();
        c.bench_function(&format!("act_overhead_{name}"), |b| {
            b.iter(|| {
                let a = planner.act(&mut model, black_box(&state), reward).unwrap();
                black_box(a[0]);
            })
        });
    }
}

criterion_group!(benches, bench_act);
criterion_main!(benches);
