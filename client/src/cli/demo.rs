//! `transam demo`: the whole loop on one machine. A registry in-process (temporary SQLite
//! unless --data), two factory lines that train (or reuse cached) source models for two
//! orientations and push them, and a target cell that pulls the K=2 nearest for a third
//! orientation, learns it with TRANS-AM, reports it, and prints the run's web page.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use clap::Args;
use transam_registry::auth::{Scope, create_token};

use crate::cli::common::{PropagationArg, SessionArgs};
use crate::cli::pull::{Selection, pull};
use crate::cli::push::{RegistryArgs, push_file};
use crate::cli::run::{RunArgs, execute};
use crate::envs::{EnvChoice, EnvKind};
use crate::mbrl::Method;
use crate::registry::RegistryClient;
use crate::registry::cache;
use crate::registry::outbox::Delivery;
use crate::sources::LoadedSource;
use crate::training::{SourceTraining, train_source_file};

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Exit after the report instead of serving the web view until Ctrl-C.
    #[arg(long)]
    pub no_serve: bool,
    /// Registry data directory (default: a temporary directory removed on exit).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Address of the registry.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// Output directory of the transfer run (default: inside the data directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Orientations of the two source lines.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, default_values_t = [-0.6, 0.6])]
    pub source_phis: Vec<f64>,
    /// Orientation of the target cell.
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.3)]
    pub target_phi: f64,
    /// Transfer sessions.
    #[arg(long, default_value_t = 2)]
    pub sessions: usize,
    /// Episodes per transfer session.
    #[arg(long, default_value_t = 8)]
    pub episodes: usize,
    /// Use this running registry instead of starting one (the compose `cell` service);
    /// needs --token with models:read, models:write and runs:write.
    #[arg(long)]
    pub registry: Option<String>,
    /// Token for --registry.
    #[arg(long, env = "TRANSAM_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Episodes of each source line's training.
    #[arg(long, default_value_t = 15)]
    pub source_episodes: usize,
}

/// The demo's settings: the paper's planner (300 samples, 100 elites, 5 iterations,
/// horizon 3) and ensemble of 5, hidden width 100 instead of 200 so that the whole demo
/// stays within a few minutes on 2 busy cores (docs: README "Registry and cells").
pub fn demo_session(episodes: usize) -> SessionArgs {
    SessionArgs {
        episodes,
        random_episodes: 1,
        train_epochs: 10,
        hidden: 100,
        members: 5,
        lr: 1e-3,
        agg_lr: None,
        aux_init: transam_models::transam::TransAmConfig::default().aux_init,
        horizon: 3,
        samples: 300,
        elites: 100,
        iterations: 5,
        particles: 1,
        propagation: PropagationArg::Ts1,
    }
}

fn step(n: usize, total: usize, text: &str) {
    eprintln!("[demo {n}/{total}] {text}");
}

pub fn run(args: DemoArgs) -> Result<()> {
    if args.source_phis.len() < 2 {
        anyhow::bail!(
            "--source-phis needs two orientations, got {}",
            args.source_phis.len()
        );
    }
    let started = Instant::now();
    let total = 6;
    let temp = match &args.data {
        Some(_) => None,
        None => Some(tempfile::tempdir().context("creating a temporary data directory")?),
    };
    let data: PathBuf = match (&args.data, &temp) {
        (Some(d), _) => d.clone(),
        (None, t) => t
            .as_ref()
            .map(|t| t.path().to_path_buf())
            .context("no data directory")?,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the registry's runtime")?;

    let (registry, url, line_token, cell_token) = match &args.registry {
        Some(url) => {
            step(1, total, &format!("using the registry at {url}"));
            let token = args
                .token
                .clone()
                .context("--registry needs --token (or TRANSAM_TOKEN)")?;
            (
                None,
                url.trim_end_matches('/').to_string(),
                token.clone(),
                token,
            )
        }
        None => {
            step(
                1,
                total,
                &format!(
                    "starting the registry on {} (data {})",
                    args.bind,
                    data.display()
                ),
            );
            let mut config = transam_registry::Config::new(data.join("registry"));
            config.bind = args.bind;
            let registry = runtime
                .block_on(transam_registry::spawn(config))
                .map_err(|e| anyhow!("starting the registry on {}: {e}", args.bind))?;
            let url = registry.base_url();
            let db = registry.state().db.clone();
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_millis())
                .unwrap_or(0);
            let mint = |name: &str, scopes: &[Scope]| -> Result<String> {
                runtime
                    .block_on(create_token(&db, &format!("{name}-{stamp}"), scopes))
                    .map_err(|e| anyhow!("minting the {name} token: {}", e.detail))
            };
            let line_token = mint("demo-lines", &[Scope::ModelsRead, Scope::ModelsWrite])?;
            let cell_token = mint("demo-cell", &[Scope::ModelsRead, Scope::RunsWrite])?;
            (Some(registry), url, line_token, cell_token)
        }
    };

    step(
        2,
        total,
        "training (or reusing cached) source models for the two factory lines",
    );
    let demo_cache = cache::cache_root()?.join("demo");
    std::fs::create_dir_all(&demo_cache)
        .with_context(|| format!("creating {}", demo_cache.display()))?;
    let mut source_files = Vec::new();
    for (i, &phi) in args.source_phis.iter().take(2).enumerate() {
        let cell = format!("line-{}", ['a', 'b'][i]);
        let path = demo_cache.join(format!(
            "source-{cell}-phi{phi:+.2}-e{}.safetensors",
            args.source_episodes
        ));
        let reusable = path.exists() && LoadedSource::load(&path).is_ok();
        if reusable {
            eprintln!("  {cell} φ={phi:+.2}: reusing {}", path.display());
        } else {
            let t = Instant::now();
            let training = SourceTraining {
                session: demo_session(args.source_episodes).to_config(Method::Scratch, i as u64),
                final_epochs: 20,
                cell: Some(cell.clone()),
            };
            let result = train_source_file(
                &EnvChoice {
                    kind: EnvKind::Sim,
                    phi,
                    cell: None,
                },
                &training,
                &path,
            )?;
            eprintln!(
                "  {cell} φ={phi:+.2}: trained in {:.0} s ({} episodes, first success {}) → {}",
                t.elapsed().as_secs_f64(),
                result.episodes.len(),
                result
                    .first_success
                    .map_or("never".into(), |f| f.to_string()),
                path.display()
            );
        }
        source_files.push((cell, path));
    }

    step(3, total, "the factory lines push their models");
    let lines = RegistryClient::new(&url, Some(&line_token))?;
    lines.health()?;
    for (cell, path) in &source_files {
        let pushed = push_file(
            &lines,
            path,
            Some(cell),
            &["demo".to_string()],
            Some("transam demo source line"),
        )?;
        eprintln!(
            "  {cell}: {} ({})",
            pushed.digest,
            if pushed.created {
                "new"
            } else {
                "already there"
            }
        );
    }

    step(
        4,
        total,
        &format!(
            "the target cell pulls the K=2 nearest sources for φ={:+.2}",
            args.target_phi
        ),
    );
    let cell = RegistryClient::new(&url, Some(&cell_token))?;
    let target = EnvChoice {
        kind: EnvKind::Sim,
        phi: args.target_phi,
        cell: None,
    };
    let pulled = pull(
        &cell,
        &target,
        2,
        &Selection::Nearest,
        &cache::default_cache_dir()?,
    )?;
    for (m, p) in pulled.models.iter().zip(&pulled.paths) {
        eprintln!(
            "  {} φ={:+.2} from {} → {}",
            &m.digest[..12],
            m.phi,
            m.cell,
            p.display()
        );
    }

    step(
        5,
        total,
        &format!(
            "TRANS-AM transfer: {} sessions × {} episodes, reported live",
            args.sessions, args.episodes
        ),
    );
    let out = args.out.clone().unwrap_or_else(|| data.join("transfer"));
    let run_args = RunArgs {
        env: EnvKind::Sim,
        phi: args.target_phi,
        cell: None,
        sources: pulled.paths.clone(),
        method: Method::Transam,
        seeds: args.sessions,
        first_seed: 0,
        out: out.clone(),
        resume: false,
        threads: None,
        session: demo_session(args.episodes),
        report: true,
        registry: RegistryArgs {
            registry: Some(url.clone()),
            token: Some(cell_token.clone()),
        },
        target_cell: "demo-target-cell".into(),
        report_grace: 10.0,
        selection: None,
    };
    let outcome = execute(run_args)?;

    step(6, total, "result");
    print_table(&outcome.summary);
    match &outcome.delivery {
        Some(Delivery::Complete) => {}
        _ => anyhow::bail!(
            "the demo's reports did not all reach the in-process registry; see {}",
            out.display()
        ),
    }
    let first = outcome
        .runs
        .values()
        .next()
        .copied()
        .context("the report created no run")?;
    println!("run page: {}", cell.run_page_url(first));
    println!("demo took {:.0} s", started.elapsed().as_secs_f64());
    let Some(registry) = registry else {
        return Ok(());
    };
    if args.no_serve {
        runtime
            .block_on(registry.shutdown())
            .map_err(|e| anyhow!("stopping the registry: {e}"))?;
        return Ok(());
    }
    println!("serving {url} until Ctrl-C");
    runtime.block_on(async {
        let _ = tokio::signal::ctrl_c().await;
    });
    runtime
        .block_on(registry.shutdown())
        .map_err(|e| anyhow!("stopping the registry: {e}"))?;
    drop(temp);
    Ok(())
}

fn print_table(s: &crate::experiment::report::Summary) {
    println!("episode  mean return  ± s.e.");
    for (e, (m, se)) in s.return_mean.iter().zip(&s.return_se).enumerate() {
        println!("{:>7}  {:>11.2}  {:>6.2}", e + 1, m, se);
    }
    println!(
        "first success per session: {}",
        s.first_success
            .iter()
            .map(|f| f.map_or("never".into(), |v| v.to_string()))
            .collect::<Vec<String>>()
            .join(", ")
    );
    for (label, m) in s.weight_rows.iter().zip(&s.row_weight_mean) {
        println!("mean weight {label}: {m:.3}");
    }
}
