//! One dense layer at the planner's shapes on every packed-kernel copy this CPU has, beside
//! the core's register-only FMA peak (`docs/performance.md` quotes it):
//!
//! `cargo run --release -p transam-models --example layer_probe`

use std::time::Instant;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::packed::{Kernel, PackedDense, fma_peak_gflops};

fn main() {
    match fma_peak_gflops() {
        Some(g) => println!("AVX-512 FMA peak, one thread: {g:.1} GFLOP/s"),
        None => println!("no AVX-512 on this CPU"),
    }
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut random =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-0.5..0.5)).collect() };
    for (rows, k, n) in [
        (60usize, 11usize, 200usize),
        (60, 200, 200),
        (60, 200, 8),
        (300, 200, 200),
        (512, 512, 512),
    ] {
        let (x, w, b) = (random(rows * k), random(n * k), random(n));
        let mut layer = PackedDense::default();
        layer.pack(&w, &b, k, n);
        let mut y = vec![0.0f32; rows * n];
        // (The portable copy does its FMAs in software on x86-64 baseline: not a speed.)
        for kernel in [Kernel::Avx512, Kernel::Avx2] {
            if !kernel.available() {
                continue;
            }
            let reps = (100_000_000 / (rows * k * n)).max(10);
            let mut best = f64::INFINITY;
            for _ in 0..5 {
                let t = Instant::now();
                for _ in 0..reps {
                    layer.forward_with(kernel, &x, rows, &mut y, true);
                    std::hint::black_box(&y);
                }
                best = best.min(t.elapsed().as_secs_f64() / reps as f64);
            }
            let gflops = 2.0 * (rows * k * n) as f64 / best / 1e9;
            println!(
                "{rows} × {k} → {n}, {kernel:?}: {:.2} µs, {gflops:.1} GFLOP/s",
                best * 1e6
            );
        }
    }
}
