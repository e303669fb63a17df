//! The whole loop on one machine (`transam demo`). A registry — in-process (temporary
//! SQLite unless a data directory is given) or a running one — factory lines that learn
//! (or reuse cached) source models for their orientations and push them, and a target
//! cell that pulls the K = 2 nearest for its own orientation and learns it twice on the
//! same seeds, with TRANS-AM and from scratch, reporting every session to the registry.
//! It ends with a per-seed comparison, a machine-readable `demo.json`, and the URL of the
//! target's comparison page. One module per step: `registry` (1), `lines` (2–3), `cell`
//! (4–5), `result` (6).
//!
//! Every setting that is meant to be tuned is in [`DEFAULTS`].

mod cell;
mod lines;
mod registry;
mod result;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};

pub use lines::SourceOrigin;
pub use result::{DemoResult, MethodResult, mean_first_success, success_horizons};

use crate::experiment::report::SourceInfo;
use crate::experiment::run::Progress;
use crate::mbrl::SessionConfig;
use crate::registry::cache;
use crate::training::SourceSettings;
use result::first_text;

/// The demo's tunable settings (each is also a command-line option).
#[derive(Debug, Clone, Copy)]
pub struct Defaults {
    /// Paired sessions per method (session seeds 0..S).
    pub sessions: usize,
    /// Episodes per session (N).
    pub episodes: usize,
    /// Orientation φ of the target cell.
    pub target_phi: f64,
    /// Orientations of the factory lines (one source model each).
    pub source_phis: [f64; 2],
    /// Episodes of each source's MBRL session.
    pub source_episodes: usize,
    /// Hidden width of every model the demo learns (sources and the auxiliary model).
    pub hidden: usize,
}

/// The defaults. Sources are learned as `transam experiment` learns them
/// ([`SourceSettings::DEFAULT`], the per-orientation seed and the library's session
/// settings [`crate::mbrl::SessionConfig::default`]), so the demo's sources are the
/// experiment's.
///
/// 8 paired sessions × 12 episodes (Table I has 10 × 20): the demo's whole session budget
/// is about 90 s of CPU time, ≈ 45 s on 2 free cores, inside the 60 s a warm run may take;
/// 12 episodes is where the two methods' success curves have separated (scratch's mean
/// first success in Table I is ≈ 8, TRANS-AM's K = 2 ≈ 4–6), and 8 seeds make the
/// comparison more than one lucky seed. Target φ = +0.3 between the lines at ±0.6, as
/// in Table I's first K = 2 source set (README, "The demo").
pub const DEFAULTS: Defaults = Defaults {
    sessions: 8,
    episodes: 12,
    target_phi: 0.3,
    source_phis: [-0.6, 0.6],
    source_episodes: SourceSettings::DEFAULT.episodes,
    hidden: SourceSettings::DEFAULT.hidden,
};

/// Sources the target cell pulls.
pub const K: usize = 2;

/// The target cell's name in the reports.
pub const TARGET_CELL: &str = "demo-target-cell";

/// What the demo does (the options of `transam demo`, checked by [`run`]).
#[derive(Debug, Clone, clap::Args)]
pub struct DemoConfig {
    /// Exit after the report instead of serving the web view until Ctrl-C.
    #[arg(long)]
    pub no_serve: bool,
    /// Registry data directory (default: a temporary directory removed on exit).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Address of the in-process registry (port 0: any free port).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// Output directory: demo.json and one run directory per method (default: inside the
    /// data directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Cache directory: learned sources in DIR/demo, pulled models in DIR/models (default
    /// $XDG_CACHE_HOME/transam or ~/.cache/transam).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Orientations of the factory lines, one source model each.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, default_values_t = DEFAULTS.source_phis)]
    pub source_phis: Vec<f64>,
    /// Orientation of the target cell.
    #[arg(long, allow_hyphen_values = true, default_value_t = DEFAULTS.target_phi)]
    pub target_phi: f64,
    /// Paired sessions per method (session seeds 0..S).
    #[arg(long, default_value_t = DEFAULTS.sessions)]
    pub sessions: usize,
    /// Episodes per session.
    #[arg(long, default_value_t = DEFAULTS.episodes)]
    pub episodes: usize,
    /// Episodes of each source line's training.
    #[arg(long, default_value_t = DEFAULTS.source_episodes)]
    pub source_episodes: usize,
    /// Hidden width of the source models and of the auxiliary model.
    #[arg(long, default_value_t = DEFAULTS.hidden)]
    pub hidden: usize,
    /// Use this running registry instead of starting one (the compose `cell` service);
    /// needs an admin --token: the demo mints a token for each line and for the cell.
    #[arg(long)]
    pub registry: Option<String>,
    /// Token for --registry.
    #[arg(long, env = "TRANSAM_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

impl DemoConfig {
    fn check(&self) -> Result<()> {
        if self.source_phis.len() < K {
            bail!(
                "--source-phis needs at least {K} orientations (the cell pulls K = {K}), got {}",
                self.source_phis.len()
            );
        }
        if self.source_phis.len() > 26 {
            bail!("--source-phis: at most 26 factory lines (line-a … line-z)");
        }
        if self.sessions == 0 || self.episodes == 0 || self.source_episodes == 0 {
            bail!("--sessions, --episodes and --source-episodes must be at least 1");
        }
        Ok(())
    }
}

/// What [`run`] produced.
pub struct DemoOutcome {
    /// Per factory line, in the order of --source-phis.
    pub sources: Vec<SourceOrigin>,
    pub result: DemoResult,
    /// Where demo.json was written.
    pub json: PathBuf,
}

const STEPS: usize = 6;

fn step(n: usize, text: &str) {
    eprintln!("[demo {n}/{STEPS}] {text}");
}

/// The demo with `base` as the session settings (planner, ensemble, training schedule);
/// `config` overrides episodes and the auxiliary model's hidden width.
pub fn run(config: &DemoConfig, base: &SessionConfig) -> Result<DemoOutcome> {
    let started = Instant::now();
    config.check()?;
    let mut session = base.clone();
    session.aux.hidden = vec![config.hidden, config.hidden];
    session.episodes = config.episodes;

    let temp = match &config.data {
        Some(_) => None,
        None => Some(tempfile::tempdir().context("creating a temporary data directory")?),
    };
    let data: PathBuf = match (&config.data, &temp) {
        (Some(d), _) => d.clone(),
        (None, t) => t
            .as_ref()
            .map(|t| t.path().to_path_buf())
            .context("no data directory")?,
    };
    // 1. The registry, checked before anything is learned.
    let line_names = (0..config.source_phis.len())
        .map(lines::line_name)
        .collect::<Result<Vec<_>>>()?;
    let connected = registry::connect(config, &data, &line_names, |text| step(1, text))?;
    let url = connected.url.clone();

    // 2. The factory lines' sources: verified cache files, or learned now.
    let cache_root = match &config.cache {
        Some(dir) => dir.clone(),
        None => cache::cache_root()?,
    };
    let demo_cache = cache_root.join("demo");
    std::fs::create_dir_all(&demo_cache)
        .with_context(|| format!("creating {}", demo_cache.display()))?;
    let lines = lines::plan(config, &session, &demo_cache)?;
    let to_train: Vec<&lines::Line> = lines
        .iter()
        .filter(|l| l.origin != SourceOrigin::Reused)
        .collect();
    let total_episodes =
        to_train.len() * config.source_episodes + 2 * config.sessions * config.episodes;
    let progress = Progress::new(total_episodes as u64, "demo");
    progress.println(&format!(
        "[demo 2/{STEPS}] source models for the factory lines ({} to learn: {} episodes each, hidden {})",
        to_train.len(),
        config.source_episodes,
        config.hidden
    ));
    for l in lines.iter().filter(|l| l.origin == SourceOrigin::Reused) {
        progress.println(&format!(
            "  {} φ={:+.2}: reusing {}",
            l.cell,
            l.phi,
            l.path.display()
        ));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .build()
        .context("starting the worker threads")?;
    lines::learn(&to_train, &pool, &progress)?;

    // 3. Push.
    progress.println(&format!(
        "[demo 3/{STEPS}] the factory lines push their models"
    ));
    lines::push(&lines, &connected.lines, &progress)?;

    // 4. Pull.
    progress.println(&format!(
        "[demo 4/{STEPS}] the target cell pulls the K={K} nearest sources for φ={:+.2}",
        config.target_phi
    ));
    let target = cell::target(config.target_phi);
    let pulled = cell::pull_nearest(
        &connected.cell,
        &target,
        &cache_root.join("models"),
        &progress,
    )?;

    // 5. Both methods' sessions in one pool, reported live.
    progress.println(&format!(
        "[demo 5/{STEPS}] TRANS-AM and scratch on the same {} seeds × {} episodes, reported live; TRANS-AM's learned models published",
        config.sessions, config.episodes
    ));
    let out = config.out.clone().unwrap_or_else(|| data.join("transfer"));
    let sessions = cell::run_sessions(
        &target,
        &pulled,
        &session,
        config.sessions,
        &out,
        &connected.cell,
        &pool,
        &progress,
    )?;

    // 6. Results.
    let target_page = format!(
        "{url}/targets?driver={}&phi={}",
        sessions.driver, config.target_phi
    );
    let methods = cell::METHODS
        .iter()
        .zip(&sessions.summaries)
        .zip(sessions.runs)
        .zip(sessions.published)
        .map(|(((m, summary), ids), published)| {
            (
                m.name().to_string(),
                result::method_result(summary, config.episodes, ids, published),
            )
        })
        .collect();
    let result = DemoResult {
        client_version: crate::registry::client_version(),
        driver: sessions.driver.clone(),
        target_phi: config.target_phi,
        episodes: config.episodes,
        seeds: (0..config.sessions as u64).collect(),
        never_counts_as: config.episodes + 1,
        sources: sessions.sources.iter().map(SourceInfo::of).collect(),
        methods,
        target_page: target_page.clone(),
        seconds: started.elapsed().as_secs_f64(),
    };
    let json = out.join("demo.json");
    result::write_json(&json, &result)?;
    eprintln!(
        "[demo 6/{STEPS}] result (sessions took {:.0} s of {:.0} s)",
        sessions.seconds,
        started.elapsed().as_secs_f64()
    );
    result::print_result(&result);
    if temp.is_some() && config.out.is_none() {
        println!(
            "results: {} (temporary, removed on exit; keep them with --out DIR)",
            json.display()
        );
    } else {
        println!(
            "results: {} (sessions in {}/scratch and {}/transam)",
            json.display(),
            out.display(),
            out.display()
        );
    }
    println!("demo took {:.0} s", started.elapsed().as_secs_f64());
    let outcome = DemoOutcome {
        sources: lines.into_iter().map(|l| l.origin).collect(),
        result,
        json,
    };
    let Some(registry) = connected.embedded else {
        println!("{target_page}");
        return Ok(outcome);
    };
    if config.no_serve {
        registry
            .shutdown()
            .map_err(|e| anyhow!("stopping the registry: {e}"))?;
        println!("{target_page}");
        return Ok(outcome);
    }
    println!("serving the registry at {url} until Ctrl-C; the comparison page:");
    println!("{target_page}");
    registry
        .serve_until_ctrl_c()
        .map_err(|e| anyhow!("stopping the registry: {e}"))?;
    drop(temp);
    Ok(outcome)
}
