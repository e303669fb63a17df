//! One target instance: a method's seeded sessions on it (`transam run`), their results
//! on disk, and (when asked) every session reported to the registry as it runs.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};

use crate::envs::EnvChoice;
use crate::experiment::report::{SourceInfo, Summary, write_outputs};
use crate::experiment::run::{Progress, RunSpec, run_sessions_with};
use crate::learned::KeepModels;
use crate::mbrl::{Method, SessionConfig};
use crate::registry::RegistryClient;
use crate::registry::outbox::{Backoff, Delivery};
use crate::registry::publish::publish_sessions;
use crate::registry::report::{Reporter, RunHeader};
use crate::sources::load_for_target;

/// What to run on the target.
#[derive(Clone)]
pub struct TargetRun {
    pub env: EnvChoice,
    /// Source model files in θ_agg row order (none for scratch).
    pub sources: Vec<PathBuf>,
    pub method: Method,
    /// The session settings; method and seed are set per session from the fields here.
    pub session: SessionConfig,
    /// Sessions `first_seed .. first_seed + seeds`.
    pub first_seed: u64,
    pub seeds: usize,
    /// Output directory (CSV, JSON, plots, checkpoints).
    pub out: PathBuf,
    /// Continue killed sessions from their checkpoints in OUT/checkpoints.
    pub resume: bool,
    /// Worker threads for parallel sessions (`None`: all cores; a UR5 cell runs one).
    pub threads: Option<usize>,
    /// Stream every session to a registry.
    pub report: Option<ReportTo>,
    /// A best-fit ranking (`transam pull --select best-fit`) checked against this run,
    /// copied into OUT/selection.json and sent with the reports.
    pub selection: Option<PathBuf>,
    /// Keep each session's learned model in OUT/models and, once the reports are
    /// delivered, upload it linked to its run (needs `report`).
    pub publish: bool,
}

/// Where and as whom a run reports.
#[derive(Clone)]
pub struct ReportTo {
    pub client: RegistryClient,
    /// This cell's name in the reports.
    pub target_cell: String,
    /// How long to keep retrying unsent reports after the sessions end.
    pub grace: Duration,
}

/// What `transam run` produced.
pub struct RunOutcome {
    /// How reporting ended (with --report).
    pub delivery: Option<Delivery>,
}

/// Runs the sessions, writes the results and (with --report) delivers the reports.
pub fn run_target(args: &TargetRun) -> Result<RunOutcome> {
    if let Some(to) = &args.report {
        crate::registry::report::check_reporting_as(&to.client, &to.target_cell, args.publish)?;
    }
    let keep_models = match (&args.report, args.publish) {
        (_, false) => None,
        (None, true) => {
            bail!(
                "--publish needs --report: a published model is linked to the run that learned it"
            )
        }
        (Some(_), true) if !args.method.uses_sources() => bail!(
            "--publish: a --method {} session learns no aggregate over sources, so there is \
             nothing to publish; `transam source train` makes a line's source",
            args.method.name()
        ),
        (Some(to), true) => Some(KeepModels {
            dir: args.out.join("models"),
            cell: to.target_cell.clone(),
        }),
    };
    let env = &args.env;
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
                env.phi,
                &digests,
            )?)
        }
        None => None,
    };
    if args.method.uses_sources() && sources.is_empty() {
        bail!(
            "--method {} needs --sources FILE[,FILE...]",
            args.method.name()
        );
    }
    if !args.method.uses_sources() && !sources.is_empty() {
        bail!("--method scratch learns without sources; drop --sources");
    }
    let spec = RunSpec {
        env: env.clone(),
        sources: &sources,
        session: SessionConfig {
            method: args.method,
            seed: args.first_seed,
            ..args.session.clone()
        },
        first_seed: args.first_seed,
        seeds: args.seeds,
        checkpoint_dir: Some(args.out.join("checkpoints")),
        resume: args.resume,
        name: args.method.name().to_string(),
        one_at_a_time: env.kind.one_session_at_a_time(),
        keep_models: keep_models.clone(),
    };
    let progress = Progress::new(
        (args.seeds * args.session.episodes) as u64,
        args.method.name(),
    );
    // On an arm the sessions run one at a time (`spec.one_at_a_time`) and the threads
    // plan; on the simulator they run sessions side by side.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()
        .context("starting the worker threads")?;
    let reporter = if let Some(to) = &args.report {
        let header = RunHeader {
            target_cell: &to.target_cell,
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
            grace: to.grace,
            ..Backoff::default()
        };
        Some(Reporter::start(
            &args.out,
            to.client.clone(),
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
    let summary = Summary::new(args.method, env.kind.driver(), env.phi, infos, &results);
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
        env.phi,
        summary.sessions,
        summary.success.mean_sd_text(),
        summary.sessions - summary.success.never,
        summary.success.never
    );
    for (e, rate) in &summary.success.success_rate {
        println!("  success rate up to e={e}: {rate:.2}");
    }
    let st = &summary.stops;
    if let Some(share) = st.stop_share() {
        println!(
            "  safety stops: {} of {} planned episodes ({:.0} %); foreseen one step ahead by ≥ 1 member of the planning model: {} of them; false stops {:.2} % of predictions",
            st.safety_stops,
            st.planned_episodes,
            100.0 * share,
            st.stops_foreseen,
            100.0 * st.false_stop_share.unwrap_or(0.0)
        );
    }
    for (label, (m, se)) in summary
        .weight_rows
        .iter()
        .zip(summary.row_weight_mean.iter().zip(&summary.row_weight_se))
    {
        println!("  weight {label}: {m:.3} ± {se:.3} (mean over state dims; ± s.e. over sessions)");
    }
    for r in &results {
        if let Some(budget) = r.timing.compute_budget_ms {
            println!(
                "  seed {}: compute budget {budget:.1} ms, fitted to the planner (limits.compute_budget_ms = \"auto\")",
                r.seed
            );
        }
    }
    println!("results in {}", args.out.display());
    let (delivery, runs) = match reporter {
        Some(r) => {
            let (delivery, runs) = r.finish()?;
            (Some(delivery), runs)
        }
        None => (None, Default::default()),
    };
    if let (Some(keep), Some(to)) = (&keep_models, &args.report) {
        let seeds: Vec<u64> = results.iter().map(|r| r.seed).collect();
        for p in publish_sessions(&to.client, keep, &runs, &seeds)? {
            println!(
                "published session seed {} as {} ({}), learned in run {}: {}",
                p.seed,
                p.digest,
                if p.created {
                    "new"
                } else {
                    "already in the registry"
                },
                p.run,
                to.client.model_page_url(&p.digest)
            );
        }
    }
    Ok(RunOutcome { delivery })
}
