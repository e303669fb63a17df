//! Steps 4 and 5 of the demo: the target cell pulls the K nearest sources, then learns its
//! instance with TRANS-AM and from scratch on the same seeds in one pool, every session
//! reported live; the reports are completed and delivered before the results count, and
//! then each TRANS-AM session's learned model is published, linked to its run.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};

use super::{K, TARGET_CELL};
use crate::envs::{EnvChoice, EnvKind};
use crate::experiment::report::{SourceInfo, Summary, write_outputs};
use crate::experiment::run::{Progress, RunSpec, run_many_with};
use crate::learned::KeepModels;
use crate::mbrl::{EpisodeRecord, Method, SessionConfig};
use crate::registry::RegistryClient;
use crate::registry::outbox::{Backoff, Delivery};
use crate::registry::publish::publish_sessions;
use crate::registry::pull::{Selection, pull};
use crate::registry::report::{Reporter, RunHeader, unsent_error};
use crate::sources::{LoadedSource, load_for_target};

/// The methods the cell compares, in the order of the reports and of `demo.json`.
pub const METHODS: [Method; 2] = [Method::Scratch, Method::Transam];

/// Pulls the K nearest sources for `target` into `models_cache`; returns their files.
pub fn pull_nearest(
    client: &RegistryClient,
    target: &EnvChoice,
    models_cache: &Path,
    progress: &Progress,
) -> Result<Vec<PathBuf>> {
    let pulled = pull(client, target, K, &Selection::Nearest, models_cache)?;
    for (m, p) in pulled.models.iter().zip(&pulled.paths) {
        progress.println(&format!(
            "  {} φ={:+.2} from {} → {}",
            &m.digest[..12.min(m.digest.len())],
            m.phi,
            m.cell,
            p.display()
        ));
    }
    Ok(pulled.paths)
}

/// What the cell's sessions gave, per method in [`METHODS`] order.
pub struct CellSessions {
    pub driver: String,
    pub sources: Vec<LoadedSource>,
    pub summaries: Vec<Summary>,
    /// Session seed → registry run id, per method.
    pub runs: Vec<BTreeMap<u64, i64>>,
    /// Session seed → digest of the model it published, per method (TRANS-AM's only).
    pub published: Vec<BTreeMap<u64, String>>,
    pub seconds: f64,
}

/// Runs both methods' `sessions` on `target` (seeds 0..sessions) in `pool`, writes each
/// method's results into `out/METHOD`, and delivers every report to `client`'s registry.
#[allow(clippy::too_many_arguments)]
pub fn run_sessions(
    target: &EnvChoice,
    source_paths: &[PathBuf],
    session: &SessionConfig,
    sessions: usize,
    out: &Path,
    client: &RegistryClient,
    pool: &rayon::ThreadPool,
    progress: &Progress,
) -> Result<CellSessions> {
    let probe = target.build()?;
    let instance = probe.describe();
    let state_dim = probe.spec().state_dim;
    let sources = load_for_target(source_paths, probe.spec(), &instance)?;
    drop(probe);
    let seeds: Vec<u64> = (0..sessions as u64).collect();
    let specs: Vec<RunSpec<'_>> = METHODS
        .iter()
        .map(|&m| RunSpec {
            env: target.clone(),
            sources: if m.uses_sources() { &sources[..] } else { &[] },
            session: SessionConfig {
                method: m,
                seed: 0,
                ..session.clone()
            },
            first_seed: 0,
            seeds: sessions,
            checkpoint_dir: None,
            resume: false,
            name: m.name().to_string(),
            // The demo's cell is the simulator (`cell_target`).
            one_at_a_time: false,
            keep_models: m.uses_sources().then(|| KeepModels {
                dir: out.join(m.name()).join("models"),
                cell: TARGET_CELL.to_string(),
            }),
        })
        .collect();
    let reporters = METHODS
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
                client.clone(),
                false,
                &header,
                &seeds,
                backoff,
            )
        })
        .collect::<Result<Vec<Reporter>>>()?;
    let queue_failed = AtomicBool::new(false);
    let on_episode = |i: usize, seed: u64, record: &EpisodeRecord| {
        if let Some(r) = reporters.get(i)
            && let Err(e) = r.episode(seed, record)
            && !queue_failed.swap(true, Ordering::Relaxed)
        {
            eprintln!("warning: could not queue a report: {e:#}");
        }
    };
    let started = Instant::now();
    let results = pool.install(|| run_many_with(&specs, progress, &on_episode))?;
    progress.finish();
    let seconds = started.elapsed().as_secs_f64();

    // Local files first, then the completions, then delivery.
    let mut summaries = Vec::new();
    for ((m, spec), r) in METHODS.iter().zip(&specs).zip(&results) {
        let infos: Vec<SourceInfo> = spec.sources.iter().map(SourceInfo::of).collect();
        let summary = Summary::new(*m, &instance.driver, target.phi, infos, r);
        write_outputs(&out.join(m.name()), &summary, r)?;
        summaries.push(summary);
    }
    for (reporter, r) in reporters.iter().zip(&results) {
        reporter.complete(r)?;
    }
    let mut runs = Vec::new();
    for (m, reporter) in METHODS.iter().zip(reporters) {
        let (delivery, ids) = reporter.finish_quiet()?;
        if !matches!(delivery, Delivery::Complete) {
            let dir = out.join(m.name());
            return Err(unsent_error(&dir, &delivery)
                .unwrap_or_else(|| anyhow!("reports of {} were not delivered", m.name()))
                .context(format!(
                    "the demo's reports did not all reach {}",
                    client.base_url()
                )));
        }
        runs.push(ids);
    }
    // The learned models go back to the registry, each linked to its run.
    let mut published = Vec::new();
    for ((m, spec), ids) in METHODS.iter().zip(&specs).zip(&runs) {
        let Some(keep) = &spec.keep_models else {
            published.push(BTreeMap::new());
            continue;
        };
        let models = publish_sessions(client, keep, ids, &seeds)?;
        progress.println(&format!(
            "  {} published {} learned models, e.g. {}",
            m.name(),
            models.len(),
            models
                .first()
                .map_or(String::new(), |p| client.model_page_url(&p.digest))
        ));
        published.push(models.into_iter().map(|p| (p.seed, p.digest)).collect());
    }
    Ok(CellSessions {
        driver: instance.driver,
        sources,
        summaries,
        runs,
        published,
        seconds,
    })
}

/// The target instance of the cell (simulator).
pub fn target(phi: f64) -> EnvChoice {
    EnvChoice {
        kind: EnvKind::Sim,
        phi,
        cell: None,
    }
}
