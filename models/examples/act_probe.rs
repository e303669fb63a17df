//! The packed products of one act() at `transam bench planner`'s default shapes (K = 0,
//! 5 members, hidden 200, 300 TS1 rows split over the members, 15 predicts per act),
//! timed layer by layer beside the whole forward (medians of 40 interleaved passes: the
//! machine is shared, so only figures taken in one run compare):
//!
//! `cargo run --release -p transam-models --example act_probe`
use std::time::Instant;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::packed::PackedDense;

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let sizes = [11usize, 200, 200, 8];
    let members = 5;
    let predicts = 15;
    // Per predict, rows per member as TS1 draws them.
    let counts: Vec<Vec<usize>> = (0..predicts)
        .map(|_| {
            let mut c = vec![0usize; members];
            for _ in 0..300 {
                c[rng.random_range(0..members)] += 1;
            }
            c
        })
        .collect();
    let mut random =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-0.5..0.5)).collect() };
    let layers: Vec<Vec<PackedDense<f32>>> = (0..members)
        .map(|_| {
            sizes
                .windows(2)
                .map(|w| {
                    let mut l = PackedDense::default();
                    l.pack(&random(w[0] * w[1]), &random(w[1]), w[0], w[1]);
                    l
                })
                .collect()
        })
        .collect();
    let x = random(300 * 200);
    let mut h1 = vec![0.0f32; 300 * 200];
    let mut h2 = vec![0.0f32; 300 * 200];
    let mut y = vec![0.0f32; 300 * 8];
    // `which`: 0 the whole forward, else that layer alone.
    let mut forward = |which: usize, y: &mut [f32]| {
        for c in &counts {
            for (m, &rows) in c.iter().enumerate() {
                let ls = &layers[m];
                if which == 0 || which == 1 {
                    ls[0].forward(&x[..rows * 11], rows, &mut h1[..rows * 200], true);
                }
                if which == 0 || which == 2 {
                    ls[1].forward(&h1[..rows * 200], rows, &mut h2[..rows * 200], true);
                }
                if which == 0 || which == 3 {
                    ls[2].forward(&h2[..rows * 200], rows, &mut y[..rows * 8], false);
                }
            }
        }
    };
    let names = ["whole", "11->200", "200->200", "200->8"];
    let flops = [
        (predicts * 300 * 2 * (11 * 200 + 200 * 200 + 200 * 8)) as f64,
        (predicts * 300 * 2 * 11 * 200) as f64,
        (predicts * 300 * 2 * 200 * 200) as f64,
        (predicts * 300 * 2 * 200 * 8) as f64,
    ];
    // Interleaved: one pass of each in turn, 40 times; medians.
    let mut ms = vec![Vec::new(); 4];
    for _ in 0..40 {
        for (which, v) in ms.iter_mut().enumerate() {
            let t = Instant::now();
            forward(which, &mut y);
            std::hint::black_box(&y);
            v.push(t.elapsed().as_secs_f64());
        }
    }
    for (which, v) in ms.iter_mut().enumerate() {
        v.sort_by(f64::total_cmp);
        let med = v[v.len() / 2];
        println!(
            "{:9} median {:8.1} µs per act  {:6.1} GFLOP/s",
            names[which],
            med * 1e6,
            flops[which] / med / 1e9
        );
    }
}
