//! `transam run`: TRANS-AM (or an ablation, or the baseline) on one target instance.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::cli::common::RegistryArgs;
use crate::cli::common::SessionArgs;
use crate::envs::{EnvChoice, EnvKind};
use crate::experiment::report::{SourceInfo, Summary, write_outputs};
use crate::experiment::run::{Progress, RunSpec, run_sessions_with};
use crate::mbrl::Method;
use crate::registry::outbox::{Backoff, Delivery};
use crate::registry::report::{Reporter, RunHeader, unsent_error};
use crate::sources::load_for_target;

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Environment driver.
    #[arg(long, value_enum, default_value_t = EnvKind::Sim)]
    pub env: EnvKind,
    /// Hole orientation φ of the target instance (rad).
    #[arg(long, allow_hyphen_values = true)]
    pub phi: f64,
    /// Cell configuration of a UR5 cell (with --env ur5; see client/ur5/cell.example.toml).
    #[arg(long)]
    pub cell: Option<PathBuf>,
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
    /// Stream every session to the registry as a run (needs --registry and a token with
    /// runs:write); reports queue in OUT/report and are retried if the network is lost.
    #[arg(long)]
    pub report: bool,
    #[command(flatten)]
    pub registry: RegistryArgs,
    /// This cell's name in reports.
    #[arg(long, env = "TRANSAM_CELL", default_value = "cell")]
    pub target_cell: String,
    /// Seconds to keep retrying unsent reports after the sessions end.
    #[arg(long, default_value_t = 30.0)]
    pub report_grace: f64,
    /// A best-fit ranking from `transam pull --select best-fit`: checked against this run
    /// (target, sources) before it starts, copied into OUT/selection.json, and sent with
    /// the --report runs.
    #[arg(long)]
    pub selection: Option<PathBuf>,
}

/// What `transam run` produced.
pub struct RunOutcome {
    pub summary: Summary,
    /// Session seed → registry run id (with --report).
    pub runs: std::collections::BTreeMap<u64, i64>,
    /// How reporting ended (with --report).
    pub delivery: Option<Delivery>,
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let out = args.out.clone();
    let outcome = execute(args)?;
    if let Some(delivery) = &outcome.delivery
        && let Some(e) = unsent_error(&out, delivery)
    {
        return Err(e);
    }
    Ok(())
}

/// Runs the sessions, writes the results and (with --report) delivers the reports.
pub fn execute(args: RunArgs) -> anyhow::Result<RunOutcome> {
    let env = EnvChoice {
        kind: args.env,
        phi: args.phi,
        cell: args.cell.clone(),
    };
    let probe = env.build()?;
    let instance = probe.describe();
    let state_dim = probe.spec().state_dim;
    let sources = load_for_target(&args.sources, probe.spec(), &instance)?;
    drop(probe);
    // A selection file is checked against this run before anything runs.
    let selection = match &args.selection {
        Some(path) => {
            let digests: Vec<String> = sources.iter().map(|s| s.digest.clone()).collect();
            Some(crate::registry::select::load_selection(
                path,
                &instance.driver,
                args.phi,
                &digests,
            )?)
        }
        None => None,
    };
    if args.method.uses_sources() && sources.is_empty() {
        anyhow::bail!(
            "--method {} needs --sources FILE[,FILE...]",
            args.method.name()
        );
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
    // The planner's settings are checked before anything is written (the CLI flags carry
    // the planner fields' names: --particles, --samples, ...).
    if let Err(transam_planner::PlannerError::InvalidConfig { field, reason }) =
        spec.session.planner.validate()
    {
        anyhow::bail!("--{field}: {reason}");
    }
    let progress = Progress::new(
        (args.seeds * args.session.episodes) as u64,
        args.method.name(),
    );
    let pool = rayon::ThreadPoolBuilder::new()
        // One arm runs one session at a time.
        .num_threads(if args.env == EnvKind::Ur5 {
            1
        } else {
            args.threads.unwrap_or(0)
        })
        .build()
        .context("starting the worker threads")?;
    let reporter = if args.report {
        let client = args.registry.client()?;
        let header = RunHeader {
            target_cell: &args.target_cell,
            instance: &instance,
            sources: &sources,
            method: args.method,
            state_dim,
            selection: selection.as_ref(),
        };
        let seeds: Vec<u64> = (0..args.seeds as u64)
            .map(|i| args.first_seed + i)
            .collect();
        let backoff = Backoff {
            grace: std::time::Duration::from_secs_f64(args.report_grace.max(0.0)),
            ..Backoff::default()
        };
        Some(Reporter::start(
            &args.out,
            client,
            args.resume,
            &header,
            &seeds,
            backoff,
        )?)
    } else {
        None
    };
    let queue_failed = std::sync::atomic::AtomicBool::new(false);
    let on_episode = |seed: u64, record: &crate::mbrl::EpisodeRecord| {
        if let Some(r) = &reporter
            && let Err(e) = r.episode(seed, record)
            && !queue_failed.swap(true, std::sync::atomic::Ordering::Relaxed)
        {
            eprintln!("warning: could not queue a report: {e:#}");
        }
    };
    let results = pool.install(|| run_sessions_with(&spec, &progress, &on_episode))?;
    progress.finish();
    let infos: Vec<SourceInfo> = sources.iter().map(SourceInfo::of).collect();
    let summary = Summary::new(args.method, env.kind.driver(), args.phi, infos, &results);
    write_outputs(&args.out, &summary, &results)?;
    if let Some(path) = &args.selection {
        let dest = args.out.join("selection.json");
        std::fs::copy(path, &dest).with_context(|| {
            format!(
                "copying the selection {} into {}",
                path.display(),
                dest.display()
            )
        })?;
    }
    if let Some(r) = &reporter {
        r.complete(&results)?;
    }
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
    for (label, (m, se)) in summary
        .weight_rows
        .iter()
        .zip(summary.row_weight_mean.iter().zip(&summary.row_weight_se))
    {
        println!("  weight {label}: {m:.3} ± {se:.3} (mean over state dims; ± s.e. over sessions)");
    }
    println!("results in {}", args.out.display());
    let (runs, delivery) = match reporter {
        Some(r) => {
            let (delivery, runs) = r.finish()?;
            (runs, Some(delivery))
        }
        None => (std::collections::BTreeMap::new(), None),
    };
    Ok(RunOutcome {
        summary,
        runs,
        delivery,
    })
}
