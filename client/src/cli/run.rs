//! `transam run`: TRANS-AM (or an ablation, or the baseline) on one target instance.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::cli::common::SessionArgs;
use crate::envs::{EnvChoice, EnvKind};
use crate::experiment::report::{SourceInfo, Summary, write_outputs};
use crate::experiment::run::{Progress, RunSpec, run_sessions};
use crate::mbrl::Method;
use crate::sources::load_for_target;

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Environment driver.
    #[arg(long, value_enum, default_value_t = EnvKind::Sim)]
    pub env: EnvKind,
    /// Hole orientation φ of the target instance (rad).
    #[arg(long, allow_hyphen_values = true)]
    pub phi: f64,
    /// Source model files, comma-separated, in row order of θ_agg.
    #[arg(long, value_delimiter = ',')]
    pub sources: Vec<PathBuf>,
    /// Method.
    #[arg(long, value_enum, default_value_t = Method::Transam)]
    pub method: Method,
    /// Number of sessions (seeds first-seed .. first-seed + seeds).
    #[arg(long, default_value_t = 1)]
    pub seeds: usize,
    /// Seed of the first session.
    #[arg(long, default_value_t = 0)]
    pub first_seed: u64,
    /// Output directory (CSV, JSON, plots, checkpoints).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue killed sessions from their checkpoints in OUT/checkpoints.
    #[arg(long)]
    pub resume: bool,
    /// Worker threads for parallel sessions (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub session: SessionArgs,
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let env = EnvChoice { kind: args.env, phi: args.phi };
    let probe = env.build()?;
    let sources = load_for_target(&args.sources, probe.spec(), &probe.describe())?;
    drop(probe);
    if args.method.uses_sources() && sources.is_empty() {
        anyhow::bail!("--method {} needs --sources FILE[,FILE...]", args.method.name());
    }
    if !args.method.uses_sources() && !sources.is_empty() {
        anyhow::bail!("--method scratch learns without sources; drop --sources");
    }
    let spec = RunSpec {
        env: env.clone(),
        sources: &sources,
        session: args.session.to_config(args.method, args.first_seed),
        first_seed: args.first_seed,
        seeds: args.seeds,
        checkpoint_dir: Some(args.out.join("checkpoints")),
        resume: args.resume,
        name: args.method.name().to_string(),
    };
    let progress = Progress::new((args.seeds * args.session.episodes) as u64, args.method.name());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()
        .context("starting the worker threads")?;
    let results = pool.install(|| run_sessions(&spec, &progress))?;
    progress.finish();
    let infos = sources
        .iter()
        .map(|s| SourceInfo { label: s.label(), phi: s.file.metadata.env.phi, digest: s.digest.clone() })
        .collect();
    let summary = Summary::new(args.method, env.kind.driver(), args.phi, infos, &results);
    write_outputs(&args.out, &summary, &results)?;
    println!(
        "{} on {} φ={:+.2}: {} sessions, first success {} (mean ± s.d. over {} that succeeded), never {}",
        args.method.name(),
        env.kind.driver(),
        args.phi,
        summary.sessions,
        summary.first_success_text(),
        summary.sessions - summary.never,
        summary.never
    );
    for (e, rate) in &summary.success_rate {
        println!("  success rate up to e={e}: {rate:.2}");
    }
    for (label, (m, se)) in summary.weight_rows.iter().zip(summary.row_weight_mean.iter().zip(&summary.row_weight_se)) {
        println!("  weight {label}: {m:.3} ± {se:.3} (mean over state dims; ± s.e. over sessions)");
    }
    println!("results in {}", args.out.display());
    Ok(())
}
