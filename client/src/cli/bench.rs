//! `transam bench ...`: planner and training benchmarks at the paper's sizes.
//!
//! The numbers these print, and how they compare with mbrl-lib, are in
//! `docs/performance.md`.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use transam_models::Dynamics;
use transam_models::data::Transitions;
use transam_models::ensemble::{Ensemble, EnsembleConfig};
use transam_models::transam::{AggregationMode, TransAm, TransAmConfig};
use transam_planner::{CemConfig, CemPlanner};

use crate::cli::common::{OptimizerArg, SamplingArgs, parse_count};

/// State and action sizes of the simulated peg-in-hole task (docs/reference.md "Simulator").
const STATE_DIM: usize = 8;
const ACTION_DIM: usize = 3;

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time one MPC step (act, CEM or --optimizer's) over a random-initialised TRANS-AM model.
    Planner(PlannerBenchArgs),
    /// Time one training epoch of an ensemble (or of TRANS-AM with --sources).
    Train(TrainArgs),
}

#[derive(Debug, Args)]
pub struct PlannerBenchArgs {
    /// Hidden width of every ensemble (two hidden layers).
    #[arg(long, default_value_t = 200)]
    pub hidden: usize,
    /// Source ensembles K; 0 is the plain ensemble (Scratch mode).
    #[arg(long, default_value_t = 0)]
    pub sources: usize,
    /// Members per ensemble.
    #[arg(long, default_value_t = 5)]
    pub members: usize,
    #[command(flatten)]
    pub sampling: SamplingArgs,
    #[command(flatten)]
    pub optimizer: OptimizerArg,
    /// Timed act() calls (after the warm-up).
    #[arg(long, default_value_t = 50)]
    pub steps: usize,
    /// Untimed act() calls first (buffers grow, caches warm).
    #[arg(long, default_value_t = 5)]
    pub warmup: usize,
    /// Seed of the model initialisation and the planner.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Threads the models may use inside one act() (sources and members in parallel; the
    /// result does not depend on it). 1 is the per-core cost.
    #[arg(long, default_value_t = 1, value_parser = parse_count)]
    pub threads: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Transitions in the training set.
    #[arg(long, default_value_t = 2000)]
    pub transitions: usize,
    /// Members of the ensemble.
    #[arg(long, default_value_t = 5)]
    pub members: usize,
    /// Hidden width (two hidden layers).
    #[arg(long, default_value_t = 200)]
    pub hidden: usize,
    /// Source ensembles K; with K > 0 the TRANS-AM model (θ_agg and aux) is trained.
    #[arg(long, default_value_t = 0)]
    pub sources: usize,
    /// Timed epochs (after the warm-up).
    #[arg(long, default_value_t = 20)]
    pub epochs: usize,
    /// Untimed epochs first.
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// Seed of the data, the model and the minibatches.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        // act() runs in a pool of --threads (models predict in parallel inside it); training
        // runs on one thread: the per-core cost, as sessions run one per core.
        BenchCommand::Planner(args) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(args.threads)
                .build()
                .context("starting the benchmark's thread pool")?;
            let report = pool.install(|| bench_planner(&args))?;
            print_report(&report, args.json)
        }
        BenchCommand::Train(args) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .context("starting the benchmark's thread pool")?;
            let report = pool.install(|| bench_train(&args))?;
            print_report(&report, args.json)
        }
    }
}

/// Median, min and max of a set of timings.
#[derive(Debug, Clone, Serialize)]
pub struct Timings {
    pub median_ms: f64,
    pub min_ms: f64,
    pub max_ms: f64,
    pub runs: usize,
}

impl Timings {
    fn from_ms(mut ms: Vec<f64>) -> Result<Self> {
        if ms.is_empty() {
            bail!("nothing was timed: --steps/--epochs must be at least 1");
        }
        ms.sort_by(f64::total_cmp);
        let n = ms.len();
        let median = if n % 2 == 1 {
            ms[n / 2]
        } else {
            0.5 * (ms[n / 2 - 1] + ms[n / 2])
        };
        Ok(Timings {
            median_ms: median,
            min_ms: ms[0],
            max_ms: ms[n - 1],
            runs: n,
        })
    }
}

/// What a benchmark prints: the timings, the configuration, and the machine's state.
#[derive(Debug, Serialize)]
pub struct BenchReport {
    pub bench: &'static str,
    #[serde(flatten)]
    pub timings: Timings,
    pub config: serde_json::Value,
    /// Peak resident set of the process (VmHWM), MB.
    pub peak_rss_mb: Option<f64>,
    /// 1-minute load average when the run ended (other work on the machine skews timings).
    pub load_avg_1m: Option<f64>,
    /// Extra measured quantities (e.g. the final training loss).
    #[serde(skip_serializing_if = "serde_json::Map::is_empty")]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

fn print_report(report: &BenchReport, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(report)?);
        return Ok(());
    }
    let t = &report.timings;
    let what = match report.bench {
        "planner" => "one act()",
        _ => "one epoch",
    };
    println!(
        "{}: {what} median {:.3} ms, min {:.3} ms, max {:.3} ms over {} runs",
        report.bench, t.median_ms, t.min_ms, t.max_ms, t.runs
    );
    println!("config: {}", report.config);
    if let Some(rss) = report.peak_rss_mb {
        println!("peak RSS: {rss:.1} MB");
    }
    if let Some(load) = report.load_avg_1m {
        println!("load average (1 min): {load:.2}");
    }
    for (k, v) in &report.extra {
        println!("{k}: {v}");
    }
    Ok(())
}

fn ensemble_config(hidden: usize, members: usize) -> Result<EnsembleConfig> {
    if hidden == 0 {
        bail!("--hidden must be at least 1");
    }
    if members == 0 {
        bail!("--members must be at least 1");
    }
    Ok(EnsembleConfig {
        members,
        hidden: vec![hidden, hidden],
        ..EnsembleConfig::default()
    })
}

/// K random-initialised source ensembles with distinct seeds.
fn random_sources(
    k: usize,
    config: &EnsembleConfig,
    seed: u64,
) -> Result<Vec<Box<dyn Dynamics + Send>>> {
    (0..k)
        .map(|i| {
            let e = Ensemble::new(
                STATE_DIM,
                ACTION_DIM,
                config,
                seed.wrapping_add(1 + i as u64),
            )
            .with_context(|| format!("building source ensemble {i}"))?;
            Ok(Box::new(e) as Box<dyn Dynamics + Send>)
        })
        .collect()
}

fn target_model(k: usize, aux: &EnsembleConfig, seed: u64) -> Result<TransAm> {
    let sources = random_sources(k, aux, seed)?;
    let mode = if k == 0 {
        AggregationMode::Scratch
    } else {
        AggregationMode::Full
    };
    let config = TransAmConfig {
        mode,
        aux: aux.clone(),
        ..TransAmConfig::default()
    };
    TransAm::new(sources, STATE_DIM, ACTION_DIM, &config, seed).context("building the target model")
}

/// The reward of the mbrl-lib anchor (`client/planner/bench/pets_step.py`): −‖peg position‖²,
/// the hole being at the origin.
fn peg_distance_reward(_s: &[f32], _a: &[f32], next: &[f32], out: &mut [f32]) {
    for (o, n) in out.iter_mut().zip(next.chunks_exact(STATE_DIM)) {
        *o = -(n[6] * n[6] + n[7] * n[7]);
    }
}

fn bench_planner(args: &PlannerBenchArgs) -> Result<BenchReport> {
    let aux = ensemble_config(args.hidden, args.members)?;
    let mut model = target_model(args.sources, &aux, args.seed)?;
    let config = CemConfig {
        particles: args.sampling.particles,
        propagation: args.sampling.propagation.into(),
        seed: args.seed,
        optimizer: args.optimizer.optimizer,
        ..CemConfig::default()
    };
    crate::cli::optimizer::check_planner(&config)?;
    let mut planner = CemPlanner::new(config.clone(), &[-1.0; ACTION_DIM], &[1.0; ACTION_DIM])?;
    // The anchor plans from the zero state every step; so do we.
    let state = [0.0f32; STATE_DIM];
    for _ in 0..args.warmup {
        planner.act(&mut model, &state, peg_distance_reward)?;
    }
    let mut ms = Vec::with_capacity(args.steps);
    let mut checksum = 0.0f64;
    for _ in 0..args.steps {
        let t = Instant::now();
        let action = planner.act(&mut model, &state, peg_distance_reward)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        checksum += f64::from(action[0]);
    }
    let timings = Timings::from_ms(ms)?;
    let mut extra = serde_json::Map::new();
    // Printed so the optimiser cannot drop the work, and as a determinism fingerprint.
    extra.insert("action_checksum".into(), serde_json::json!(checksum));
    let flop = act_flop(args, &config);
    let probe = gemm_probe();
    let achieved = flop / (timings.median_ms * 1e-3) / 1e9;
    // The floor of this many threads: the one-thread probe's rate on each.
    let floor_ms = flop / (probe.peak_gflops * 1e9 * args.threads as f64) * 1e3;
    extra.insert("act_gflop".into(), serde_json::json!(flop / 1e9));
    extra.insert("achieved_gflops".into(), serde_json::json!(achieved));
    extra.insert("gemm_probe".into(), serde_json::to_value(&probe)?);
    extra.insert("floor_ms".into(), serde_json::json!(floor_ms));
    extra.insert(
        "median_over_floor".into(),
        serde_json::json!(timings.median_ms / floor_ms),
    );
    Ok(BenchReport {
        bench: "planner",
        timings,
        config: serde_json::json!({
            "state_dim": STATE_DIM,
            "action_dim": ACTION_DIM,
            "hidden": args.hidden,
            "sources": args.sources,
            "members": args.members,
            "threads": args.threads,
            "warmup": args.warmup,
            "planner": config,
        }),
        peak_rss_mb: peak_rss_mb(),
        load_avg_1m: load_avg_1m(),
        extra,
    })
}

/// Floating-point operations of one act(): every sequence an act() evaluates (CEM:
/// `samples` per iteration; iCEM: its decayed populations and carried elites) is
/// predicted for `horizon` steps by `particles` rows, each through one member of each of
/// the K + 1 models
/// (TS1 and TS∞ both send a row through a single member); a dense layer costs 2·in·out
/// per row. The aggregation's own arithmetic (O(K·D) per row) is left out.
fn act_flop(args: &PlannerBenchArgs, config: &CemConfig) -> f64 {
    let widths = [STATE_DIM + ACTION_DIM, args.hidden, args.hidden, STATE_DIM];
    let per_row: usize = widths.windows(2).map(|w| 2 * w[0] * w[1]).sum();
    let rows = config.sequences_per_act() * config.horizon * config.particles;
    (rows * (args.sources + 1) * per_row) as f64
}

/// Single-thread matrix-product throughput on this machine right now, measured beside the
/// act() timings so "fraction of peak" compares like with like on a noisy machine.
#[derive(Debug, Serialize)]
struct GemmProbe {
    /// matrixmultiply (through nalgebra) at 512 × 512 × 512: a tuned third-party kernel.
    matrixmultiply_512_gflops: f64,
    /// The packed inference kernel at the same size.
    packed_512_gflops: f64,
    /// The packed kernel at the planner's shape (60 rows × 200 → 200).
    packed_60x200x200_gflops: f64,
    /// The larger of the two 512 figures: the peak the floor is computed from.
    peak_gflops: f64,
    /// Which compiled copy of the packed kernel this CPU runs.
    kernel: String,
    /// Register-only AVX-512 FMA throughput: the core's arithmetic peak, which the cache
    /// noise of a shared machine does not move (absent without AVX-512).
    fma_peak_gflops: Option<f64>,
}

fn gemm_probe() -> GemmProbe {
    use transam_models::packed::{Kernel, PackedDense};
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut random =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    // Best of several timed repetitions, each long enough (≥ 20 ms) to swamp timer noise.
    let best_gflops = |flop: f64, f: &mut dyn FnMut()| -> f64 {
        f();
        let mut best = f64::INFINITY;
        for _ in 0..5 {
            let t = Instant::now();
            let mut reps = 0u32;
            while t.elapsed().as_secs_f64() < 0.02 {
                f();
                reps += 1;
            }
            best = best.min(t.elapsed().as_secs_f64() / f64::from(reps));
        }
        flop / best / 1e9
    };
    let n = 512;
    let (a, w, b) = (random(n * n), random(n * n), random(n));
    let mut c = vec![0.0f32; n * n];
    let flop = 2.0 * (n * n * n) as f64;
    let mm = best_gflops(flop, &mut || {
        transam_models::linalg::gemm_nt(&mut c, &a, &w, n, n, n, 0.0);
        std::hint::black_box(&c);
    });
    let mut layer = PackedDense::default();
    layer.pack(&w, &b, n, n);
    let packed = best_gflops(flop, &mut || {
        layer.forward(&a, n, &mut c, false);
        std::hint::black_box(&c);
    });
    let (rows, h) = (60, 200);
    let (x, w2, b2) = (random(rows * h), random(h * h), random(h));
    let mut small = PackedDense::default();
    small.pack(&w2, &b2, h, h);
    let mut y = vec![0.0f32; rows * h];
    let planner_shape = best_gflops(2.0 * (rows * h * h) as f64, &mut || {
        small.forward(&x, rows, &mut y, true);
        std::hint::black_box(&y);
    });
    GemmProbe {
        matrixmultiply_512_gflops: mm,
        packed_512_gflops: packed,
        packed_60x200x200_gflops: planner_shape,
        peak_gflops: mm.max(packed),
        kernel: format!("{:?}", Kernel::best()),
        fma_peak_gflops: transam_models::packed::fma_peak_gflops(),
    }
}

/// A training set from a smooth nonlinear system (s' = s + 0.1·tanh(W s + B a)) over
/// uniformly random states and actions, seeded.
fn synthetic_transitions(n: usize, seed: u64) -> Result<Transitions> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let w: Vec<f32> = (0..STATE_DIM * STATE_DIM)
        .map(|_| rng.random_range(-0.5..0.5))
        .collect();
    let b: Vec<f32> = (0..STATE_DIM * ACTION_DIM)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut data = Transitions::new(STATE_DIM, ACTION_DIM);
    let (mut s, mut a, mut next) = (
        [0.0f32; STATE_DIM],
        [0.0f32; ACTION_DIM],
        [0.0f32; STATE_DIM],
    );
    for _ in 0..n {
        s.iter_mut().for_each(|x| *x = rng.random_range(-1.0..1.0));
        a.iter_mut().for_each(|x| *x = rng.random_range(-1.0..1.0));
        for i in 0..STATE_DIM {
            let mut z = 0.0;
            for j in 0..STATE_DIM {
                z += w[i * STATE_DIM + j] * s[j];
            }
            for j in 0..ACTION_DIM {
                z += b[i * ACTION_DIM + j] * a[j];
            }
            next[i] = s[i] + 0.1 * z.tanh();
        }
        data.push(&s, &a, &next)?;
    }
    Ok(data)
}

fn bench_train(args: &TrainArgs) -> Result<BenchReport> {
    if args.transitions == 0 {
        bail!("--transitions must be at least 1");
    }
    let config = ensemble_config(args.hidden, args.members)?;
    let data = synthetic_transitions(args.transitions, args.seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed.wrapping_add(17));
    let mut ms = Vec::with_capacity(args.epochs);
    let mut loss = f32::NAN;
    let what;
    if args.sources == 0 {
        what = "Ensemble::train_epoch (normalisers fitted once, before timing)";
        let mut model = Ensemble::new(STATE_DIM, ACTION_DIM, &config, args.seed)?;
        model.fit_normalizers(&data)?;
        for _ in 0..args.warmup {
            model.train_epoch(&data, &mut rng)?;
        }
        for _ in 0..args.epochs {
            let t = Instant::now();
            loss = model.train_epoch(&data, &mut rng)?;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
    } else {
        what = "TransAm::train with 1 epoch (includes the sources' predictions on the data)";
        let mut model = target_model(args.sources, &config, args.seed)?;
        for _ in 0..args.warmup {
            model.train(&data, 1, &mut rng)?;
        }
        for _ in 0..args.epochs {
            let t = Instant::now();
            let report = model.train(&data, 1, &mut rng)?;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            loss = report.final_loss;
        }
    }
    let timings = Timings::from_ms(ms)?;
    let mut extra = serde_json::Map::new();
    extra.insert("timed".into(), serde_json::json!(what));
    extra.insert("final_loss".into(), serde_json::json!(loss));
    Ok(BenchReport {
        bench: "train",
        timings,
        config: serde_json::json!({
            "state_dim": STATE_DIM,
            "action_dim": ACTION_DIM,
            "transitions": args.transitions,
            "hidden": args.hidden,
            "members": args.members,
            "sources": args.sources,
            "threads": 1,
            "warmup": args.warmup,
            "batch_size": config.batch_size,
            "lr": config.lr,
        }),
        peak_rss_mb: peak_rss_mb(),
        load_avg_1m: load_avg_1m(),
        extra,
    })
}

/// Peak resident set size (VmHWM in /proc/self/status), in MB; `None` off Linux.
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    parse_vm_hwm_kb(&status).map(|kb| kb as f64 / 1024.0)
}

fn parse_vm_hwm_kb(status: &str) -> Option<u64> {
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.trim_start_matches("VmHWM:")
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()
}

fn load_avg_1m() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::common::PropagationArg;

    #[test]
    fn parses_vm_hwm() {
        let status = "Name:\ttransam\nVmPeak:\t  123456 kB\nVmHWM:\t   20480 kB\nVmRSS:\t 1 kB\n";
        assert_eq!(parse_vm_hwm_kb(status), Some(20480));
        assert_eq!(parse_vm_hwm_kb("VmRSS: 5 kB\n"), None);
    }

    #[test]
    fn timings_take_the_middle() {
        let t = Timings::from_ms(vec![3.0, 1.0, 2.0]).unwrap();
        assert_eq!(
            (t.median_ms, t.min_ms, t.max_ms, t.runs),
            (2.0, 1.0, 3.0, 3)
        );
        let t = Timings::from_ms(vec![4.0, 1.0, 2.0, 3.0]).unwrap();
        assert_eq!(t.median_ms, 2.5);
        assert!(Timings::from_ms(vec![]).is_err());
    }

    #[test]
    fn synthetic_data_is_seeded_and_moves() {
        let a = synthetic_transitions(10, 3).unwrap();
        let b = synthetic_transitions(10, 3).unwrap();
        assert_eq!(a.next_states, b.next_states);
        assert_ne!(a.states, a.next_states);
        assert_ne!(a.states, synthetic_transitions(10, 4).unwrap().states);
    }

    #[test]
    fn planner_bench_runs_small_and_reports_memory() {
        // Every optimiser: the same actions on one and on two threads, and again.
        let mut checksums = Vec::new();
        for spec in ["cem", "icem", "mppi"] {
            let args = PlannerBenchArgs {
                hidden: 8,
                sources: 2,
                members: 2,
                sampling: SamplingArgs {
                    particles: 2,
                    propagation: PropagationArg::TsInf,
                },
                optimizer: OptimizerArg {
                    optimizer: crate::cli::optimizer::parse_optimizer(spec).unwrap(),
                },
                steps: 3,
                warmup: 1,
                seed: 1,
                threads: 1,
                json: true,
            };
            let report = bench_planner(&args).unwrap();
            // Sources and members predict in parallel on two threads: the same actions.
            let two = rayon::ThreadPoolBuilder::new()
                .num_threads(2)
                .build()
                .unwrap()
                .install(|| bench_planner(&args))
                .unwrap();
            assert_eq!(
                report.extra["action_checksum"], two.extra["action_checksum"],
                "{spec}"
            );
            assert_eq!(report.timings.runs, 3);
            assert!(report.timings.min_ms > 0.0 && report.timings.min_ms <= report.timings.max_ms);
            assert!(report.peak_rss_mb.is_some_and(|m| m > 0.0));
            let json = serde_json::to_value(&report).unwrap();
            assert!(json["median_ms"].is_number());
            assert_eq!(json["config"]["sources"], 2);
            assert_eq!(json["config"]["planner"]["samples"], 300);
            // CEM's configuration has no optimizer entry (its fingerprint is unchanged).
            assert_eq!(
                json["config"]["planner"].get("optimizer").is_some(),
                spec != "cem"
            );
            // Same seed, same actions.
            let again = bench_planner(&args).unwrap();
            assert_eq!(
                report.extra["action_checksum"], again.extra["action_checksum"],
                "{spec}"
            );
            checksums.push(report.extra["action_checksum"].to_string());
        }
        assert!(
            checksums[0] != checksums[1] && checksums[1] != checksums[2],
            "{checksums:?}"
        );
    }

    #[test]
    fn train_bench_runs_small() {
        for sources in [0, 1] {
            let args = TrainArgs {
                transitions: 64,
                members: 2,
                hidden: 8,
                sources,
                epochs: 2,
                warmup: 1,
                seed: 0,
                json: false,
            };
            let report = bench_train(&args).unwrap();
            assert_eq!(report.timings.runs, 2);
            assert!(
                report.extra["final_loss"]
                    .as_f64()
                    .is_some_and(f64::is_finite)
            );
        }
    }

    #[test]
    fn bad_sizes_are_refused_by_name() {
        let err = ensemble_config(0, 5).unwrap_err().to_string();
        assert!(err.contains("--hidden"), "{err}");
        let err = ensemble_config(5, 0).unwrap_err().to_string();
        assert!(err.contains("--members"), "{err}");
    }
}
