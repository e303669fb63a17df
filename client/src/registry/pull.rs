//! Choosing K source models for a target (nearest φ, best fit by data, or explicit
//! digests) and making sure each is in the verified local cache.
//!
//! Yanked models: nearest and best-fit choose among the registry's listing, which leaves
//! them out unless [`Yanked::Include`] asks for them; explicit digests are pins, like a
//! lockfile's, and are pulled even when yanked ([`yank_warning`] says so).
//!
//! Aggregates (other cells' published models) are sources like any other: nearest and
//! best-fit may choose them, and an aggregate is pulled with its whole parent closure,
//! each parent verified into the cache, at most [`PullOptions::max_depth`] generations
//! deep. Nearest and best-fit skip deeper candidates; a pinned digest that is deeper is an
//! error naming its depth.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use transam_models::lineage::{Closure, LineageError};
use transam_registry_api::models::ModelRecord;

use crate::envs::EnvChoice;
use crate::registry::RegistryClient;
use crate::registry::cache::{self, Fetched};
use crate::registry::client::ModelQuery;
use crate::registry::select::{self, Ranking};

/// How sources are chosen.
#[derive(Debug, Clone, PartialEq)]
pub enum Selection {
    Nearest,
    BestFit { seed: u64, ranking: PathBuf },
    Digests(Vec<String>),
}

impl Selection {
    pub fn parse(text: &str, seed: u64, ranking: &Path) -> Result<Selection> {
        match text {
            "nearest" => Ok(Selection::Nearest),
            "best-fit" => Ok(Selection::BestFit {
                seed,
                ranking: ranking.to_path_buf(),
            }),
            list => {
                let digests: Vec<String> = list
                    .split(',')
                    .map(|s| s.trim().to_string())
                    .filter(|s| !s.is_empty())
                    .collect();
                if digests.is_empty() {
                    bail!(
                        "--select {list:?}: expected nearest, best-fit or comma-separated digests"
                    );
                }
                for d in &digests {
                    if d.len() != 64 || !d.bytes().all(|b| b.is_ascii_hexdigit()) {
                        bail!(
                            "--select: {d:?} is not nearest, best-fit or a sha256 digest (64 hex digits)"
                        );
                    }
                }
                Ok(Selection::Digests(
                    digests
                        .into_iter()
                        .map(|d| d.to_ascii_lowercase())
                        .collect(),
                ))
            }
        }
    }
}

/// Whether nearest and best-fit may choose yanked models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Yanked {
    /// Leave them out (the default, as the registry's listing does).
    #[default]
    Skip,
    /// Choose among them too (`transam pull --include-yanked`).
    Include,
}

/// The warning to print for a chosen model that is yanked, if it is.
pub fn yank_warning(m: &ModelRecord, selection: &Selection) -> Option<String> {
    let y = m.yanked.as_ref()?;
    let why = match selection {
        Selection::Digests(_) => "pulled anyway because --select pins its digest",
        _ => "chosen because of --include-yanked",
    };
    Some(format!(
        "warning: model {} is yanked (by {} at {}: {:?}); {why}",
        m.digest, y.by, y.at, y.reason
    ))
}

/// The default of `transam pull --max-depth`: a cell's model over another cell's over a
/// line's is depth 2; four generations leave room for a fleet to build up while bounding
/// what one act() evaluates.
pub const DEFAULT_MAX_DEPTH: usize = 4;

/// How [`pull_from`] chooses and fetches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PullOptions {
    pub yanked: Yanked,
    /// The deepest closure to pull (0: sources only).
    pub max_depth: usize,
}

impl Default for PullOptions {
    fn default() -> Self {
        PullOptions {
            yanked: Yanked::Skip,
            max_depth: DEFAULT_MAX_DEPTH,
        }
    }
}

/// The chosen sources, in row order, with their cached files.
#[derive(Debug, Clone)]
pub struct Pulled {
    pub models: Vec<ModelRecord>,
    pub paths: Vec<PathBuf>,
    pub fetched: Vec<Fetched>,
    /// Each model's depth (0 for a source; an aggregate's parents are cached beside it).
    pub depths: Vec<usize>,
    pub ranking: Option<Ranking>,
}

/// Makes sure the aggregate at `path` has its parent closure in `cache_dir`, each parent
/// fetched and verified; returns its depth. Fails naming what could not be fetched, or the
/// depth when it is over `max_depth`.
fn fetch_closure(
    client: &RegistryClient,
    cache_dir: &Path,
    path: &Path,
    max_depth: usize,
) -> Result<usize> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut failures = Vec::new();
    let fetch = |digest: &str| match cache::fetch(client, cache_dir, digest) {
        Ok((p, _)) => std::fs::read(p).ok(),
        Err(e) => {
            failures.push(format!("{digest}: {e:#}"));
            None
        }
    };
    let closure = Closure::resolve(&bytes, fetch, max_depth);
    match closure {
        Ok(c) => Ok(c.depth()),
        Err(e @ LineageError::TooDeep { .. }) => {
            bail!("{e} (--max-depth {max_depth}; raise it to pull this model)")
        }
        Err(e) if !failures.is_empty() => bail!("{e}: {}", failures.join("; ")),
        Err(e) => bail!("{e}"),
    }
}

fn matches_target(m: &ModelRecord, driver: &str, d: usize, a: usize) -> Result<()> {
    if m.driver != driver || m.state_dim as usize != d || m.action_dim as usize != a {
        bail!(
            "model {} was learned on driver {:?} with D={} A={}, but the target is driver {:?} with D={d} A={a}",
            m.digest,
            m.driver,
            m.state_dim,
            m.action_dim,
            driver
        );
    }
    Ok(())
}

/// Chooses `k` sources for the target `env` and makes sure each is cached and verified;
/// nearest and best-fit skip yanked models.
pub fn pull(
    client: &RegistryClient,
    env: &EnvChoice,
    k: usize,
    selection: &Selection,
    cache_dir: &Path,
) -> Result<Pulled> {
    pull_from(client, env, k, selection, cache_dir, PullOptions::default())
}

/// [`pull`] with the choice of yanked models and the deepest closure.
pub fn pull_from(
    client: &RegistryClient,
    env: &EnvChoice,
    k: usize,
    selection: &Selection,
    cache_dir: &Path,
    options: PullOptions,
) -> Result<Pulled> {
    let PullOptions { yanked, max_depth } = options;
    let mut target = env.build()?;
    let spec = target.spec().clone();
    let driver = env.kind.driver();
    let candidates = || -> Result<Vec<ModelRecord>> {
        let mut all = client.list_models(&ModelQuery {
            driver: Some(driver.to_string()),
            state_dim: Some(spec.state_dim),
            action_dim: Some(spec.action_dim),
            include_yanked: yanked == Yanked::Include,
            ..ModelQuery::default()
        })?;
        all.retain(|m| m.depth as usize <= max_depth);
        Ok(all)
    };
    let fetch_all = |models: &[ModelRecord]| -> Result<(Vec<PathBuf>, Vec<Fetched>, Vec<usize>)> {
        let mut paths = Vec::new();
        let mut how = Vec::new();
        let mut depths = Vec::new();
        for m in models {
            let (p, f) = cache::fetch(client, cache_dir, &m.digest)?;
            let depth = if m.parents.is_empty() {
                0
            } else {
                fetch_closure(client, cache_dir, &p, max_depth)
                    .with_context(|| format!("pulling the parents of {}", m.digest))?
            };
            paths.push(p);
            how.push(f);
            depths.push(depth);
        }
        Ok((paths, how, depths))
    };
    // Chosen by metadata or by hand: fetch them, no ranking.
    let unranked = |models: Vec<ModelRecord>| -> Result<Pulled> {
        let (paths, fetched, depths) = fetch_all(&models)?;
        Ok(Pulled {
            models,
            paths,
            fetched,
            depths,
            ranking: None,
        })
    };
    match selection {
        Selection::Nearest => unranked(select::nearest(&candidates()?, env.phi, k)?),
        Selection::Digests(digests) => {
            if digests.len() != k {
                bail!("--select lists {} digest(s) but --k is {k}", digests.len());
            }
            let mut models = Vec::new();
            for d in digests {
                let m = client.get_model(d)?;
                matches_target(&m, driver, spec.state_dim, spec.action_dim)?;
                models.push(m);
            }
            unranked(models)
        }
        Selection::BestFit { seed, ranking } => {
            let all = candidates()?;
            select::check_k(&all, k)?;
            // Ranking by data needs every candidate locally.
            let (paths, fetched, depths) = fetch_all(&all)?;
            let data = select::random_episode(target.as_mut(), *seed)?;
            let pairs: Vec<(ModelRecord, PathBuf)> =
                all.iter().cloned().zip(paths.iter().cloned()).collect();
            let ranked = select::rank(&pairs, &data)?;
            let report = Ranking {
                target_driver: driver.to_string(),
                target_phi: env.phi,
                seed: *seed,
                transitions: data.len(),
                candidates: ranked,
            };
            select::write_ranking(ranking, &report)?;
            let mut models = Vec::new();
            let mut chosen_paths = Vec::new();
            let mut chosen_fetched = Vec::new();
            let mut chosen_depths = Vec::new();
            for r in report.candidates.iter().take(k) {
                let i = all
                    .iter()
                    .position(|m| m.digest == r.digest)
                    .context("ranked model missing from the candidates")?;
                models.push(all[i].clone());
                chosen_paths.push(paths[i].clone());
                chosen_fetched.push(fetched[i]);
                chosen_depths.push(depths[i]);
            }
            Ok(Pulled {
                models,
                paths: chosen_paths,
                fetched: chosen_fetched,
                depths: chosen_depths,
                ranking: Some(report),
            })
        }
    }
}
