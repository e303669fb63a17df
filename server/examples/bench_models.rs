//! Writes valid model files for the load benchmark: `bench_models OUT_DIR COUNT HIDDEN`.
//! File i is a 5-member simulator ensemble (D = 8, A = 3) seeded with i.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../tests/common/mod.rs"]
mod common;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 4 {
        eprintln!("usage: bench_models OUT_DIR COUNT HIDDEN");
        std::process::exit(2);
    }
    let out = std::path::Path::new(&args[1]);
    let count: u64 = args[2].parse().expect("COUNT must be an integer");
    let hidden: usize = args[3].parse().expect("HIDDEN must be an integer");
    std::fs::create_dir_all(out).unwrap();
    for i in 0..count {
        let bytes = common::model_bytes(i, -0.9 + 0.3 * (i % 7) as f64, 8, &[hidden, hidden], 5);
        std::fs::write(out.join(format!("model-{i}.safetensors")), bytes).unwrap();
    }
}
