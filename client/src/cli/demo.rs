//! `transam demo`: the whole loop on one machine. A registry in-process (temporary SQLite
//! unless --data), factory lines that learn (or reuse cached) source models for their
//! orientations and push them, and a target cell that pulls the K = 2 nearest for its own
//! orientation and learns it twice on the same seeds — with TRANS-AM and from scratch —
//! reporting every session to the registry. It ends with a per-seed comparison, a
//! machine-readable `demo.json`, and the URL of the target's comparison page.
//!
//! Every setting that is meant to be tuned is in [`DEFAULTS`].

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Parser};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use transam_models::format::write_model_file;
use transam_registry_api::auth::Scope;

use crate::cli::common::SessionArgs;
use crate::embedded::Embedded;
use crate::envs::{EnvChoice, EnvKind};
use crate::experiment::report::{SourceInfo, Summary, write_outputs};
use crate::experiment::run::{Progress, RunSpec, run_many_with};
use crate::mbrl::{Method, SessionResult};
use crate::registry::RegistryClient;
use crate::registry::cache;
use crate::registry::outbox::{Backoff, Delivery};
use crate::registry::pull::{Selection, pull};
use crate::registry::push::push_file;
use crate::registry::report::{Reporter, RunHeader, unsent_error};
use crate::sources::{LoadedSource, hex, load_for_target};
use crate::stats;
use crate::training::{SourceTraining, train_source_observed};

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
    /// Extra epochs over a source's data after its last episode.
    pub source_final_epochs: usize,
    /// Hidden width of every model the demo learns (sources and the auxiliary model).
    pub hidden: usize,
}

/// The defaults. Sources are learned as `transam experiment` learns them (its episodes,
/// final epochs and per-orientation seed, and the session settings of `transam
/// run`/`experiment`, hidden width 200 included), so the demo's sources are the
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
    source_episodes: crate::training::SOURCE_EPISODES,
    source_final_epochs: crate::training::SOURCE_FINAL_EPOCHS,
    hidden: 200,
};

/// Sources the target cell pulls.
pub const K: usize = 2;

/// The target cell's name in the reports.
pub const TARGET_CELL: &str = "demo-target-cell";

/// Scopes a token for `--registry` needs: the lines push (models:write), the cell pulls
/// (models:read) and reports (runs:write).
pub const NEEDED_SCOPES: [Scope; 3] = [Scope::ModelsRead, Scope::ModelsWrite, Scope::RunsWrite];

#[derive(Debug, Args)]
pub struct DemoArgs {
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
    /// needs --token with models:read, models:write and runs:write.
    #[arg(long)]
    pub registry: Option<String>,
    /// Token for --registry.
    #[arg(long, env = "TRANSAM_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

/// The session settings `transam run` and `transam experiment` use without options.
pub fn default_session_args() -> Result<SessionArgs> {
    #[derive(Parser)]
    struct SessionDefaults {
        #[command(flatten)]
        session: SessionArgs,
    }
    SessionDefaults::try_parse_from(["transam"])
        .map(|d| d.session)
        .map_err(|e| anyhow!("the default session settings: {e}"))
}

/// How a source model was obtained.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceOrigin {
    /// A verified cached file.
    Reused,
    /// Nothing cached: learned now.
    Trained,
    /// The cached file failed verification (the reason); learned again.
    Relearned(String),
}

/// One method's sessions in `demo.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodResult {
    /// First-success episode per session seed (`null`: never), in the order of `seeds`.
    pub first_success: Vec<Option<usize>>,
    /// Mean first success over all sessions, a session that never succeeded counting as
    /// `never_counts_as`.
    pub mean_first_success: f64,
    pub never: usize,
    /// (e, fraction of sessions whose first success is ≤ e).
    pub success_rate: Vec<(usize, f64)>,
    /// θ_agg rows (label, mean over state dimensions and sessions); empty for scratch.
    pub weight_rows: Vec<(String, f64)>,
    /// Registry run id per session seed.
    pub runs: BTreeMap<u64, i64>,
}

/// `demo.json`: what the demo measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoResult {
    pub client_version: String,
    pub driver: String,
    pub target_phi: f64,
    pub episodes: usize,
    pub seeds: Vec<u64>,
    /// N + 1: the episode a session that never succeeded counts as in the means.
    pub never_counts_as: usize,
    /// The pulled sources in θ_agg row order.
    pub sources: Vec<SourceInfo>,
    /// "scratch" and "transam".
    pub methods: BTreeMap<String, MethodResult>,
    /// The target's comparison page on the registry.
    pub target_page: String,
    pub seconds: f64,
}

/// What [`run_with`] produced.
pub struct DemoOutcome {
    /// Per factory line, in the order of --source-phis.
    pub sources: Vec<SourceOrigin>,
    pub result: DemoResult,
    /// Where demo.json was written.
    pub json: PathBuf,
}

pub fn run(args: DemoArgs) -> Result<()> {
    let base = default_session_args()?;
    run_with(args, &base).map(|_| ())
}

/// One factory line's source model.
struct Line {
    cell: String,
    phi: f64,
    env: EnvChoice,
    training: SourceTraining,
    path: PathBuf,
    origin: SourceOrigin,
}

/// The demo with `base` as the session settings (planner, ensemble, training schedule);
/// the options of `args` override episodes and hidden width.
pub fn run_with(args: DemoArgs, base: &SessionArgs) -> Result<DemoOutcome> {
    let started = Instant::now();
    if args.source_phis.len() < K {
        bail!(
            "--source-phis needs at least {K} orientations (the cell pulls K = {K}), got {}",
            args.source_phis.len()
        );
    }
    if args.source_phis.len() > 26 {
        bail!("--source-phis: at most 26 factory lines (line-a … line-z)");
    }
    if args.sessions == 0 || args.episodes == 0 || args.source_episodes == 0 {
        bail!("--sessions, --episodes and --source-episodes must be at least 1");
    }
    let mut session = base.clone();
    session.hidden = args.hidden;
    session.episodes = args.episodes;
    let steps = 6;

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
    // 1. The registry, checked before anything is learned.
    let (registry, url, line_token, cell_token) = match &args.registry {
        Some(url) => {
            step(1, steps, &format!("checking the registry at {url}"));
            let token = args.token.clone().with_context(|| {
                format!(
                    "--registry {url} needs --token (or TRANSAM_TOKEN) with the scopes {}",
                    scope_list(&NEEDED_SCOPES)
                )
            })?;
            let client = RegistryClient::new(url, Some(&token))?;
            check_registry(&client)?;
            let url = client.base_url().to_string();
            (None, url, token.clone(), token)
        }
        None => {
            step(
                1,
                steps,
                &format!(
                    "starting the registry on {} (data {})",
                    args.bind,
                    data.display()
                ),
            );
            let (registry, line_token, cell_token) = start_embedded(&data, args.bind)?;
            let url = registry.base_url();
            (Some(registry), url, line_token, cell_token)
        }
    };
    let lines_client = RegistryClient::new(&url, Some(&line_token))?;
    let cell_client = RegistryClient::new(&url, Some(&cell_token))?;

    // 2. The factory lines' sources: verified cache files, or learned now.
    let cache_root = match &args.cache {
        Some(dir) => dir.clone(),
        None => cache::cache_root()?,
    };
    let demo_cache = cache_root.join("demo");
    std::fs::create_dir_all(&demo_cache)
        .with_context(|| format!("creating {}", demo_cache.display()))?;
    let mut lines = Vec::new();
    for (i, &phi) in args.source_phis.iter().enumerate() {
        let letter = char::from(b'a' + u8::try_from(i)?);
        let cell = format!("line-{letter}");
        let mut training = crate::training::source_training(
            &session.to_config(Method::Scratch, 0),
            args.source_episodes,
            DEFAULTS.source_final_epochs,
            &cell,
        );
        // The seed the experiment learns this orientation's source with.
        training.session.seed = crate::training::source_seed(phi);
        let env = EnvChoice {
            kind: EnvKind::Sim,
            phi,
            cell: None,
        };
        let key = source_key(&env, &training)?;
        let path = demo_cache.join(format!("source-{cell}-phi{phi:+.2}-{key}.safetensors"));
        let origin = match verify_cached(&path, phi)? {
            Cached::Good => SourceOrigin::Reused,
            Cached::Missing => SourceOrigin::Trained,
            Cached::Bad(reason) => {
                eprintln!(
                    "  cached source {} failed verification ({reason}); relearning it",
                    path.display()
                );
                remove_if_exists(&path)?;
                remove_if_exists(&sidecar(&path))?;
                SourceOrigin::Relearned(reason)
            }
        };
        lines.push(Line {
            cell,
            phi,
            env,
            training,
            path,
            origin,
        });
    }
    let to_train: Vec<&Line> = lines
        .iter()
        .filter(|l| l.origin != SourceOrigin::Reused)
        .collect();
    let total_episodes = to_train.len() * args.source_episodes + 2 * args.sessions * args.episodes;
    let progress = Progress::new(total_episodes as u64, "demo");
    progress.println(&format!(
        "[demo 2/{steps}] source models for the factory lines ({} to learn: {} episodes each, hidden {})",
        to_train.len(),
        args.source_episodes,
        args.hidden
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
    let learned: Vec<Result<(f64, SessionResult)>> = pool.install(|| {
        to_train
            .par_iter()
            .map(|l| learn_source(l, &progress))
            .collect()
    });
    for (l, r) in to_train.iter().zip(learned) {
        let (seconds, result) = r.with_context(|| format!("learning the source of {}", l.cell))?;
        progress.println(&format!(
            "  {} φ={:+.2}: learned in {seconds:.0} s ({} episodes, first success {}) → {}",
            l.cell,
            l.phi,
            result.episodes.len(),
            first_text(result.first_success),
            l.path.display()
        ));
    }

    // 3. Push.
    progress.println(&format!(
        "[demo 3/{steps}] the factory lines push their models"
    ));
    for l in &lines {
        let pushed = push_file(
            &lines_client,
            &l.path,
            Some(&l.cell),
            &["demo".to_string()],
            Some("transam demo source line"),
        )?;
        progress.println(&format!(
            "  {}: {} ({})",
            l.cell,
            pushed.digest,
            if pushed.created {
                "new"
            } else {
                "already there"
            }
        ));
    }

    // 4. Pull.
    progress.println(&format!(
        "[demo 4/{steps}] the target cell pulls the K={K} nearest sources for φ={:+.2}",
        args.target_phi
    ));
    let target = EnvChoice {
        kind: EnvKind::Sim,
        phi: args.target_phi,
        cell: None,
    };
    let pulled = pull(
        &cell_client,
        &target,
        K,
        &Selection::Nearest,
        &cache_root.join("models"),
    )?;
    for (m, p) in pulled.models.iter().zip(&pulled.paths) {
        progress.println(&format!(
            "  {} φ={:+.2} from {} → {}",
            &m.digest[..12.min(m.digest.len())],
            m.phi,
            m.cell,
            p.display()
        ));
    }

    // 5. Both methods' sessions in one pool, reported live.
    progress.println(&format!(
        "[demo 5/{steps}] TRANS-AM and scratch on the same {} seeds × {} episodes, reported live",
        args.sessions, args.episodes
    ));
    let out = args.out.clone().unwrap_or_else(|| data.join("transfer"));
    let probe = target.build()?;
    let instance = probe.describe();
    let state_dim = probe.spec().state_dim;
    let sources = load_for_target(&pulled.paths, probe.spec(), &instance)?;
    drop(probe);
    let methods = [Method::Scratch, Method::Transam];
    let seeds: Vec<u64> = (0..args.sessions as u64).collect();
    let specs: Vec<RunSpec<'_>> = methods
        .iter()
        .map(|&m| RunSpec {
            env: target.clone(),
            sources: if m.uses_sources() { &sources[..] } else { &[] },
            session: session.to_config(m, 0),
            first_seed: 0,
            seeds: args.sessions,
            checkpoint_dir: None,
            resume: false,
            name: m.name().to_string(),
        })
        .collect();
    let reporters = methods
        .iter()
        .zip(&specs)
        .map(|(&m, spec)| {
            let header = RunHeader {
                target_cell: TARGET_CELL,
                instance: &instance,
                sources: spec.sources,
                method: m,
                state_dim,
                selection: None,
            };
            let backoff = Backoff {
                grace: Duration::from_secs(10),
                ..Backoff::default()
            };
            Reporter::start(
                &out.join(m.name()),
                cell_client.clone(),
                false,
                &header,
                &seeds,
                backoff,
            )
        })
        .collect::<Result<Vec<Reporter>>>()?;
    let queue_failed = AtomicBool::new(false);
    let on_episode = |i: usize, seed: u64, record: &crate::mbrl::EpisodeRecord| {
        if let Some(r) = reporters.get(i)
            && let Err(e) = r.episode(seed, record)
            && !queue_failed.swap(true, Ordering::Relaxed)
        {
            eprintln!("warning: could not queue a report: {e:#}");
        }
    };
    let sessions_started = Instant::now();
    let results = pool.install(|| run_many_with(&specs, &progress, &on_episode))?;
    progress.finish();
    let sessions_seconds = sessions_started.elapsed().as_secs_f64();

    // 6. Results: local files, completions, delivery.
    let mut summaries = Vec::new();
    for ((m, spec), r) in methods.iter().zip(&specs).zip(&results) {
        let infos: Vec<SourceInfo> = spec.sources.iter().map(SourceInfo::of).collect();
        let summary = Summary::new(*m, &instance.driver, args.target_phi, infos, r);
        write_outputs(&out.join(m.name()), &summary, r)?;
        summaries.push(summary);
    }
    for (reporter, r) in reporters.iter().zip(&results) {
        reporter.complete(r)?;
    }
    let mut runs = Vec::new();
    for (m, reporter) in methods.iter().zip(reporters) {
        let (delivery, ids) = reporter.finish_quiet()?;
        if !matches!(delivery, Delivery::Complete) {
            let dir = out.join(m.name());
            return Err(unsent_error(&dir, &delivery)
                .unwrap_or_else(|| anyhow!("reports of {} were not delivered", m.name()))
                .context(format!("the demo's reports did not all reach {url}")));
        }
        runs.push(ids);
    }

    let never_counts_as = args.episodes + 1;
    let target_page = format!(
        "{url}/targets?driver={}&phi={}",
        instance.driver, args.target_phi
    );
    let mut method_results = BTreeMap::new();
    for ((m, summary), ids) in methods.iter().zip(&summaries).zip(runs) {
        method_results.insert(
            m.name().to_string(),
            method_result(summary, args.episodes, ids),
        );
    }
    let result = DemoResult {
        client_version: crate::registry::client_version(),
        driver: instance.driver.clone(),
        target_phi: args.target_phi,
        episodes: args.episodes,
        seeds: seeds.clone(),
        never_counts_as,
        sources: sources.iter().map(SourceInfo::of).collect(),
        methods: method_results,
        target_page: target_page.clone(),
        seconds: started.elapsed().as_secs_f64(),
    };
    let json = out.join("demo.json");
    write_json(&json, &result)?;
    eprintln!(
        "[demo 6/{steps}] result (sessions took {sessions_seconds:.0} s of {:.0} s)",
        started.elapsed().as_secs_f64()
    );
    print_result(&result);
    if temp.is_some() && args.out.is_none() {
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
    let Some(registry) = registry else {
        println!("{target_page}");
        return Ok(outcome);
    };
    if args.no_serve {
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

fn step(n: usize, total: usize, text: &str) {
    eprintln!("[demo {n}/{total}] {text}");
}

fn scope_list(scopes: &[Scope]) -> String {
    scopes
        .iter()
        .map(|s| s.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Proves `client` talks to a registry and that its token holds [`NEEDED_SCOPES`].
fn check_registry(client: &RegistryClient) -> Result<()> {
    let url = client.base_url();
    client.health()?;
    let mut missing = Vec::new();
    for scope in NEEDED_SCOPES {
        if !client.has_scope(scope)? {
            missing.push(scope);
        }
    }
    if !missing.is_empty() {
        bail!(
            "the token for {url} lacks the scope(s) {} (the demo needs {}: the lines push models, \
             the cell pulls them and reports runs); mint one with \
             `transam-registry token create --scope models:read,models:write,runs:write --name demo-cell`",
            scope_list(&missing),
            scope_list(&NEEDED_SCOPES)
        );
    }
    Ok(())
}

/// Starts the in-process registry in `data/registry` and mints the lines' and the cell's
/// tokens in it.
#[cfg(feature = "embedded-registry")]
fn start_embedded(data: &Path, bind: SocketAddr) -> Result<(Embedded, String, String)> {
    use transam_registry::StartError;
    let registry = Embedded::start(data.join("registry"), bind).map_err(|e| match &e {
        StartError::Bind { addr, source } if source.kind() == std::io::ErrorKind::AddrInUse => {
            anyhow!(
                "port {} on {} is already in use (another registry or demo?); pass --bind {}:PORT \
                 with a free port, or --bind {}:0 for any free one",
                addr.port(),
                addr.ip(),
                addr.ip(),
                addr.ip()
            )
        }
        _ => anyhow!("starting the registry on {bind}: {e}"),
    })?;
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0);
    let mint = |name: &str, scopes: &[Scope]| -> Result<String> {
        registry
            .mint_token(&format!("{name}-{stamp}"), scopes)
            .map_err(|e| anyhow!("minting the {name} token: {e}"))
    };
    let line_token = mint("demo-lines", &[Scope::ModelsRead, Scope::ModelsWrite])?;
    let cell_token = mint("demo-cell", &[Scope::ModelsRead, Scope::RunsWrite])?;
    Ok((registry, line_token, cell_token))
}

/// Without the embedded registry the demo needs a running one.
#[cfg(not(feature = "embedded-registry"))]
fn start_embedded(_data: &Path, _bind: SocketAddr) -> Result<(Embedded, String, String)> {
    bail!(
        "this transam was built without the embedded registry (cargo feature \
         `embedded-registry`); pass --registry URL and --token of a running transam-registry"
    )
}

/// A short key of everything that changes a learned source: the simulator instance (its
/// parameters), the source session (seed, episodes, models, planner), the final epochs,
/// the line's name (stored in the file) and the client version.
fn source_key(env: &EnvChoice, training: &SourceTraining) -> Result<String> {
    let instance = env.build()?.describe();
    let key = serde_json::json!({
        "client": crate::registry::client_version(),
        "driver": instance.driver,
        "phi": instance.phi,
        "params": instance.params,
        "session": training.session,
        "final_epochs": training.final_epochs,
        "cell": training.cell,
    });
    let bytes = serde_json::to_vec(&key).context("the source cache key")?;
    Ok(hex(&Sha256::digest(&bytes))[..16].to_string())
}

/// The sha256 recorded beside a cached source when it was learned.
fn sidecar(path: &Path) -> PathBuf {
    path.with_extension("safetensors.sha256")
}

enum Cached {
    Good,
    Missing,
    Bad(String),
}

/// Whether the cached source at `path` is the file that was learned there: its sha256 as
/// recorded, a valid model file (strict reader), for the expected instance.
fn verify_cached(path: &Path, phi: f64) -> Result<Cached> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Cached::Missing),
        Err(e) => return Ok(Cached::Bad(format!("unreadable: {e}"))),
    };
    let recorded = match std::fs::read_to_string(sidecar(path)) {
        Ok(s) => s.trim().to_string(),
        Err(e) => {
            return Ok(Cached::Bad(format!(
                "no sha256 recorded in {} ({e})",
                sidecar(path).display()
            )));
        }
    };
    let got = hex(&Sha256::digest(&bytes));
    if got != recorded {
        return Ok(Cached::Bad(format!(
            "its sha256 is {got}, but {recorded} was recorded when it was learned"
        )));
    }
    let source = match LoadedSource::load(path) {
        Ok(s) => s,
        Err(e) => return Ok(Cached::Bad(format!("{e:#}"))),
    };
    let env = &source.file.metadata.env;
    if env.driver != EnvKind::Sim.driver() || (env.phi - phi).abs() > 1e-9 {
        return Ok(Cached::Bad(format!(
            "it was learned on {} φ={}, not sim φ={phi}",
            env.driver, env.phi
        )));
    }
    Ok(Cached::Good)
}

fn remove_if_exists(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("removing {}", path.display())),
    }
}

/// Learns one line's source, writes it and its sha256; returns the seconds it took.
fn learn_source(line: &Line, progress: &Progress) -> Result<(f64, SessionResult)> {
    let t = Instant::now();
    let (file, result) =
        train_source_observed(&line.env, &line.training, None, &mut |_| progress.episode())?;
    write_model_file(&line.path, &file)
        .with_context(|| format!("writing {}", line.path.display()))?;
    let bytes =
        std::fs::read(&line.path).with_context(|| format!("reading {}", line.path.display()))?;
    let digest = hex(&Sha256::digest(&bytes));
    let side = sidecar(&line.path);
    let tmp = side.with_extension("part");
    std::fs::write(&tmp, format!("{digest}\n"))
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &side).with_context(|| format!("renaming into {}", side.display()))?;
    progress.session(&format!("source {} φ={:+.2}", line.cell, line.phi), &result);
    Ok((t.elapsed().as_secs_f64(), result))
}

fn first_text(first: Option<usize>) -> String {
    first.map_or("never".into(), |f| f.to_string())
}

/// The horizons e of the success rates: 5, 10 and N (those ≤ N).
pub fn success_horizons(episodes: usize) -> Vec<usize> {
    let mut es: Vec<usize> = [5, 10].into_iter().filter(|&e| e < episodes).collect();
    es.push(episodes);
    es
}

/// Mean first success, a session that never succeeded counting as `episodes + 1`.
pub fn mean_first_success(first: &[Option<usize>], episodes: usize) -> f64 {
    let all: Vec<f64> = first
        .iter()
        .map(|f| f.unwrap_or(episodes + 1) as f64)
        .collect();
    stats::mean(&all).unwrap_or(f64::NAN)
}

fn method_result(summary: &Summary, episodes: usize, runs: BTreeMap<u64, i64>) -> MethodResult {
    let first = &summary.first_success;
    MethodResult {
        first_success: first.clone(),
        mean_first_success: mean_first_success(first, episodes),
        never: summary.never,
        success_rate: success_horizons(episodes)
            .into_iter()
            .map(|e| (e, stats::success_rate_up_to(first, e)))
            .collect(),
        weight_rows: if summary.method.uses_sources() {
            summary
                .weight_rows
                .iter()
                .cloned()
                .zip(summary.row_weight_mean.iter().copied())
                .collect()
        } else {
            Vec::new()
        },
        runs,
    }
}

fn write_json(path: &Path, result: &DemoResult) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut text = serde_json::to_string_pretty(result).context("serialising demo.json")?;
    text.push('\n');
    let tmp = path.with_extension("json.part");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))
}

/// The comparison on stdout: per seed, then the aggregates.
fn print_result(r: &DemoResult) {
    let empty = MethodResult {
        first_success: Vec::new(),
        mean_first_success: f64::NAN,
        never: 0,
        success_rate: Vec::new(),
        weight_rows: Vec::new(),
        runs: BTreeMap::new(),
    };
    let scratch = r.methods.get(Method::Scratch.name()).unwrap_or(&empty);
    let transam = r.methods.get(Method::Transam.name()).unwrap_or(&empty);
    let sources: Vec<String> = r.sources.iter().map(|s| s.label.clone()).collect();
    println!(
        "{} φ={:+.2}: TRANS-AM (K={K} nearest: {}) against scratch, {} paired sessions × {} episodes",
        r.driver,
        r.target_phi,
        sources.join(", "),
        r.seeds.len(),
        r.episodes
    );
    println!("first success (episode):");
    println!("seed | scratch | TRANS-AM");
    for (i, seed) in r.seeds.iter().enumerate() {
        let cell = |m: &MethodResult| first_text(m.first_success.get(i).copied().flatten());
        println!("{seed:>4} | {:>7} | {:>8}", cell(scratch), cell(transam));
    }
    let n = r.seeds.len();
    println!(
        "mean first success (never = {}): scratch {:.2}, TRANS-AM {:.2}",
        r.never_counts_as, scratch.mean_first_success, transam.mean_first_success
    );
    println!(
        "never succeeded: scratch {} of {n}, TRANS-AM {} of {n}",
        scratch.never, transam.never
    );
    for (i, (e, rate)) in transam.success_rate.iter().enumerate() {
        let base = scratch.success_rate.get(i).map_or(f64::NAN, |x| x.1);
        println!("success rate up to e={e}: scratch {base:.2}, TRANS-AM {rate:.2}");
    }
    println!("mean θ_agg rows of the TRANS-AM sessions (over state dimensions and sessions):");
    for (label, w) in &transam.weight_rows {
        println!("  {label}: {w:.3}");
    }
}
