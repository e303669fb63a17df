//! Hot paths of the learning core at the paper's sizes (D = 8, A = 3, hidden 200×200,
//! 5 members): the planner's batched forward, TRANS-AM with K = 4 sources, one training
//! epoch over 2,000 transitions, and the matrix product behind them (nalgebra's
//! matrixmultiply vs the packed inference kernel).
//!
//! `CARGO_TARGET_DIR=$SCRATCH/target-core cargo bench -p transam-models --bench core`
//! (`$SCRATCH`: any directory outside the repository; single thread; numbers in docs/method.md).
//!
//! Times are the benchmark thread's **CPU time** (`CLOCK_THREAD_CPUTIME_ID`), not wall
//! time: the 2 cores here are shared with other builds, and CPU time stays meaningful under
//! that load (set `TRANSAM_BENCH_WALL=1` to measure wall time instead).

use std::hint::black_box;
use std::time::Duration;

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{Criterion, criterion_group};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::Dynamics;
use transam_models::data::Transitions;
use transam_models::dynamics::Batch;
use transam_models::ensemble::{Ensemble, EnsembleConfig};
use transam_models::linalg::gemm_nt;
use transam_models::packed::PackedDense;
use transam_models::transam::{AggregationMode, TransAm, TransAmConfig};

/// CPU time of the calling thread in nanoseconds (`CLOCK_THREAD_CPUTIME_ID`).
fn thread_cpu_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    (t.tv_sec as u64) * 1_000_000_000 + t.tv_nsec as u64
}

/// Criterion measurement of the benchmark thread's CPU time.
struct ThreadCpu;

static WALL: WallTime = WallTime;

impl Measurement for ThreadCpu {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, start: u64) -> u64 {
        thread_cpu_ns().saturating_sub(start)
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        // Nanoseconds, formatted like wall time.
        WALL.formatter()
    }
}

const D: usize = 8;
const A: usize = 3;

fn random_data(rows: usize, seed: u64) -> Transitions {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = Transitions::new(D, A);
    let mut s = [0.0f32; D];
    let mut a = [0.0f32; A];
    let mut n = [0.0f32; D];
    for _ in 0..rows {
        s.iter_mut().for_each(|v| *v = rng.random_range(-1.0..1.0));
        a.iter_mut().for_each(|v| *v = rng.random_range(-1.0..1.0));
        for j in 0..D {
            n[j] = s[j] + 0.1 * a[j % A] + 0.01 * rng.random_range(-1.0f32..1.0);
        }
        if t.push(&s, &a, &n).is_err() {
            unreachable!("finite by construction");
        }
    }
    t
}

fn paper_ensemble(seed: u64, data: &Transitions) -> Ensemble {
    let Ok(mut e) = Ensemble::new(D, A, &EnsembleConfig::default(), seed) else {
        unreachable!("default config is valid");
    };
    let _ = e.fit_normalizers(data);
    e
}

fn forward<M: Measurement + 'static>(c: &mut Criterion<M>) {
    let data = random_data(1500, 1);
    let mut model = paper_ensemble(2, &data);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut g = c.benchmark_group("ensemble_forward");
    for rows in [300usize, 1500] {
        let (s, a) = (&data.states[..rows * D], &data.actions[..rows * A]);
        let members: Vec<u32> = (0..rows).map(|_| rng.random_range(0..5u32)).collect();
        let mut next = vec![0.0f32; rows * D];
        g.bench_function(format!("ts1_{rows}_rows"), |b| {
            b.iter(|| model.predict(Batch::new(black_box(s), a, &members), &mut next))
        });
        g.bench_function(format!("mean_of_5_{rows}_rows"), |b| {
            b.iter(|| model.predict(Batch::mean(black_box(s), a), &mut next))
        });
    }
    g.finish();

    // TRANS-AM with K = 4 ensemble sources + the aux ensemble: five models per call.
    let sources: Vec<Box<dyn Dynamics + Send>> = (0..4)
        .map(|k| Box::new(paper_ensemble(10 + k, &data)) as Box<dyn Dynamics + Send>)
        .collect();
    let Ok(mut target) = TransAm::new(sources, D, A, &TransAmConfig::default(), 20) else {
        unreachable!("valid config");
    };
    let rows = 300;
    let (s, a) = (&data.states[..rows * D], &data.actions[..rows * A]);
    let members: Vec<u32> = (0..rows).map(|_| rng.random_range(0..5u32)).collect();
    let mut next = vec![0.0f32; rows * D];
    c.bench_function("transam_forward/k4_ts1_300_rows", |b| {
        b.iter(|| target.predict(Batch::new(black_box(s), a, &members), &mut next))
    });
}

fn training<M: Measurement + 'static>(c: &mut Criterion<M>) {
    let data = random_data(2000, 4);
    let mut g = c.benchmark_group("train_epoch_2000");
    for batch in [32usize, 256] {
        let cfg = EnsembleConfig {
            batch_size: batch,
            ..EnsembleConfig::default()
        };
        let Ok(mut model) = Ensemble::new(D, A, &cfg, 5) else {
            unreachable!("valid config");
        };
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        g.bench_function(format!("ensemble5_batch{batch}"), |b| {
            b.iter(|| model.train_epoch(black_box(&data), &mut rng))
        });
    }
    let sources: Vec<Box<dyn Dynamics + Send>> = (0..4)
        .map(|k| Box::new(paper_ensemble(30 + k, &data)) as Box<dyn Dynamics + Send>)
        .collect();
    let cfg = TransAmConfig {
        mode: AggregationMode::Full,
        ..TransAmConfig::default()
    };
    let Ok(mut target) = TransAm::new(sources, D, A, &cfg, 40) else {
        unreachable!("valid config");
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    // One train() call with one epoch: includes the sources' predictions on all rows.
    g.bench_function("transam_k4_batch32", |b| {
        b.iter(|| target.train(black_box(&data), 1, &mut rng))
    });
    g.finish();
}

fn matmul<M: Measurement + 'static>(c: &mut Criterion<M>) {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (k, n) = (200usize, 200usize);
    let w: Vec<f32> = (0..n * k).map(|_| rng.random_range(-0.1..0.1)).collect();
    let b: Vec<f32> = (0..n).map(|_| rng.random_range(-0.1..0.1)).collect();
    let mut packed = PackedDense::default();
    packed.pack(&w, &b, k, n);
    let mut g = c.benchmark_group("matmul_200x200");
    for m in [60usize, 300] {
        let x: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut out = vec![0.0f32; m * n];
        g.bench_function(format!("nalgebra_{m}_rows"), |b| {
            b.iter(|| gemm_nt(&mut out, black_box(&x), &w, m, k, n, 0.0))
        });
        g.bench_function(format!("nalgebra_beta1_{m}_rows"), |b| {
            b.iter(|| gemm_nt(&mut out, black_box(&x), &w, m, k, n, 1.0))
        });
        g.bench_function(format!("packed_{m}_rows"), |bench| {
            bench.iter(|| packed.forward(black_box(&x), m, &mut out, false))
        });
    }
    g.finish();
    // The other two layer shapes of an 11→200→200→8 member at ~60 rows (TS1 share).
    let mut g = c.benchmark_group("matmul_layers_60_rows");
    for (k, n) in [(11usize, 200usize), (200, 8)] {
        let m = 60;
        let x: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        let w: Vec<f32> = (0..n * k).map(|_| rng.random_range(-0.1..0.1)).collect();
        let mut out = vec![0.0f32; m * n];
        g.bench_function(format!("nalgebra_{k}_to_{n}"), |b| {
            b.iter(|| gemm_nt(&mut out, black_box(&x), &w, m, k, n, 0.0))
        });
        let b: Vec<f32> = vec![0.0; n];
        let mut packed = PackedDense::default();
        packed.pack(&w, &b, k, n);
        g.bench_function(format!("packed_{k}_to_{n}"), |bench| {
            bench.iter(|| packed.forward(black_box(&x), m, &mut out, false))
        });
    }
    g.finish();
    // One member's folded eval forward (11→200→200→8).
    let mut g = c.benchmark_group("mlp_eval");
    let Ok(mut mlp) = transam_models::mlp::Mlp::<f32>::new(
        &[11, 200, 200, 8],
        transam_models::adam::AdamConfig::default(),
        &mut rng,
    ) else {
        unreachable!("valid sizes");
    };
    for m in [60usize, 300] {
        let x: Vec<f32> = (0..m * 11).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut out = vec![0.0f32; m * 8];
        g.bench_function(format!("{m}_rows"), |b| {
            b.iter(|| mlp.forward_eval(black_box(&x), m, &mut out))
        });
    }
    g.finish();
}

fn config<M: Measurement>(c: Criterion<M>) -> Criterion<M> {
    c.sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
}

fn cpu_config() -> Criterion<ThreadCpu> {
    config(Criterion::default().with_measurement(ThreadCpu))
}

criterion_group! {
    name = cpu_benches;
    config = cpu_config();
    targets = matmul, forward, training
}
criterion_group! {
    name = wall_benches;
    config = config(Criterion::default());
    targets = matmul, forward, training
}

fn main() {
    if std::env::var_os("TRANSAM_BENCH_WALL").is_some() {
        wall_benches();
    } else {
        cpu_benches();
    }
    Criterion::default().configure_from_args().final_summary();
}
