//! The pieces of one training step at `transam bench train`'s shapes (batch 32,
//! 11 → 200 → 200 → 8), each timed alone (best of 7), and the whole step:
//!
//! `cargo run --release -p transam-models --example train_probe`
use std::time::Instant;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::adam::{Adam, AdamConfig};
use transam_models::linalg::{gemm_nn, gemm_nt, gemm_tn};
use transam_models::mlp::Mlp;
use transam_models::packed::PackedDense;

fn time(name: &str, reps: usize, mut f: impl FnMut()) {
    let mut best = f64::INFINITY;
    for _ in 0..7 {
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        best = best.min(t.elapsed().as_secs_f64() / reps as f64);
    }
    println!("{name:40} {:8.2} µs", best * 1e6);
}

fn main() -> Result<(), transam_models::ModelError> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut random =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-0.5..0.5)).collect() };
    let b = 32;
    for (k, n) in [(11usize, 200usize), (200, 200), (200, 8)] {
        let (x, w, bias) = (random(b * k), random(n * k), random(n));
        let g = random(b * n);
        let mut z = vec![0.0f32; b * n];
        time(&format!("fwd gemm_nt {b}x{k}->{n}"), 2000, || {
            for row in z.chunks_exact_mut(n) {
                row.copy_from_slice(&bias);
            }
            gemm_nt(&mut z, &x, &w, b, k, n, 1.0);
            std::hint::black_box(&z);
        });
        let mut layer = PackedDense::default();
        time(&format!("pack W {n}x{k}"), 2000, || {
            layer.pack(&w, &bias, k, n);
            std::hint::black_box(&layer);
        });
        time(&format!("packed fwd {b}x{k}->{n}"), 2000, || {
            layer.forward(&x, b, &mut z, false);
            std::hint::black_box(&z);
        });
        time(&format!("pack W + packed fwd {b}x{k}->{n}"), 2000, || {
            layer.pack(&w, &bias, k, n);
            layer.forward(&x, b, &mut z, false);
            std::hint::black_box(&z);
        });
        let mut dw = vec![0.0f32; n * k];
        time(&format!("dW gemm_tn {n}x{b}x{k}"), 2000, || {
            gemm_tn(&mut dw, &g, &x, n, b, k, 0.0);
            std::hint::black_box(&dw);
        });
        let mut dx = vec![0.0f32; b * k];
        time(&format!("dX gemm_nn {b}x{n}x{k}"), 2000, || {
            gemm_nn(&mut dx, &g, &w, b, n, k, 0.0);
            std::hint::black_box(&dx);
        });
    }
    let sizes = [11, 200, 200, 8];
    let mut rng2 = ChaCha8Rng::seed_from_u64(2);
    let mut m = Mlp::<f32>::new(&sizes, AdamConfig::default(), &mut rng2)?;
    let count = m.param_count();
    let mut adam = Adam::<f32>::new(AdamConfig::default(), count);
    let mut p = random(count);
    let gr: Vec<f32> = random(count).iter().map(|v| v * 1e-3).collect();
    time(&format!("adam step {count}"), 2000, || {
        std::hint::black_box(adam.step(&mut p, &gr));
    });
    let x = random(b * 11);
    let go = random(b * 8);
    // Once with the errors checked; the timed loops only keep the results alive.
    m.forward_train(&x, b)?;
    m.backward(&go)?;
    time("mlp forward_train", 2000, || {
        std::hint::black_box(m.forward_train(&x, b).is_ok());
    });
    time("mlp backward", 2000, || {
        std::hint::black_box(m.backward(&go).is_ok());
    });
    time("mlp forward+backward+adam", 1000, || {
        let ok = m.forward_train(&x, b).is_ok() && m.backward(&go).is_ok();
        std::hint::black_box(ok && m.adam_step());
    });
    Ok(())
}
