//! The fleet experiment: does a registry that grows with every cell's published model make
//! later cells learn faster than one that holds only the factory's sources? Its design was
//! fixed before any session ran (`docs/results/fleet/PREREGISTRATION.md`).
//!
//! Six cells come online one after another at [`TARGETS`]; the factory has two sources at
//! [`FACTORY`]. In the **factory** arm each cell learns with the K = 2 nearest factory
//! sources (there are two). In a **growing** arm each cell takes the K nearest of the
//! factory sources and every earlier cell's model of the same arm and fleet seed, and then
//! its own learned model joins the pool. The models are what `transam run --publish` would
//! upload: each session's learned model kept as an aggregate file ([`crate::learned`]),
//! loaded back through the model cache's layout with its whole parent closure
//! (`OUT/fleet/models/<digest>.safetensors`), and chosen as `pull --select nearest`
//! chooses (closest φ, at most its default `--max-depth` generations deep); `pull` breaks a
//! tie by upload time, which a pool on disk does not have, so here a tie goes to the smaller
//! φ (the pre-registered targets have none), and the rows are in ascending φ as in the
//! tables. The pool lives on disk, not in a registry: the registry
//! adds nothing to what a cell learns, and the registry's side of the same loop is tested
//! end to end (`tests/tests/publish.rs`).
//!
//! Cells run in waves, one cell index at a time across every seed and arm, because a
//! growing arm's cell i needs cells 1..i−1. A session is identified by (sources, target,
//! session seed), so cell 1, whose pool is the two factory sources in every arm, runs once.
//! Cell i's session seed depends only on the fleet seed and i, so both arms meet the same
//! initial conditions. The pre-registered tests compare cells 2–6: the paired Wilcoxon test
//! on each fleet seed's mean first success (never = N + 1), and the log-rank test on the
//! sessions, censored after N.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use sha2::{Digest, Sha256};

use crate::envs::{EnvChoice, EnvKind};
use crate::experiment::run::{Progress, RunSpec, run_many};
use crate::experiment::tables::{ExperimentConfig, Row, phi_key, row_from, row_plots, sources_for};
use crate::learned::{KeepModels, session_model_path};
use crate::mbrl::{Method, SessionResult, derive_seed};
use crate::registry::pull::DEFAULT_MAX_DEPTH;
use crate::sources::{LoadedSource, hex, model_file_in};
use crate::stats;

/// The cells' target orientations, in the order they come online.
pub const TARGETS: [f64; 6] = [0.10, 0.30, -0.20, 0.80, -0.85, 0.50];
/// The factory's source orientations.
pub const FACTORY: [f64; 2] = [-0.6, 0.6];
/// The growing arms' K, in the order they are reported (the pre-registered K = 2 first).
pub const GROWING_K: [usize; 2] = [2, 4];
/// The seed stream of the cells' session seeds.
const STREAM_FLEET: u64 = 0x00f1_ee75;
/// What the cells publish as, in their models' `cell` metadata.
const CELL_PREFIX: &str = "fleet-cell";

/// One way the fleet's cells choose their sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Arm {
    /// The K = 2 nearest factory sources only.
    Factory,
    /// The K nearest of the factory sources and the earlier cells' models.
    Growing(usize),
}

impl Arm {
    pub fn name(self) -> String {
        match self {
            Arm::Factory => "factory only".into(),
            Arm::Growing(k) => format!("growing pool, K = {k}"),
        }
    }

    /// The arm's name in the CSV (no comma): `factory`, `growing-k2`, `growing-k4`.
    pub fn slug(self) -> String {
        match self {
            Arm::Factory => "factory".into(),
            Arm::Growing(k) => format!("growing-k{k}"),
        }
    }

    fn k(self) -> usize {
        match self {
            Arm::Factory => 2,
            Arm::Growing(k) => k,
        }
    }

    fn all() -> Vec<Arm> {
        std::iter::once(Arm::Factory)
            .chain(GROWING_K.iter().map(|&k| Arm::Growing(k)))
            .collect()
    }
}

/// Cell `cell`'s (1-based) session seed in fleet `seed`: the same in every arm.
pub fn session_seed(seed: u64, cell: usize) -> u64 {
    derive_seed(seed, cell, STREAM_FLEET)
}

/// A model a cell may choose: its orientation (the instance it was learned on) and the
/// loaded file.
#[derive(Clone)]
struct Candidate {
    phi: f64,
    source: LoadedSource,
}

/// A candidate as the choice sees it: its φ, its depth and its digest.
type Key<'a> = (f64, usize, &'a str);

/// The indices of the `k` candidates nearest to `target` in φ among those at most
/// `max_depth` generations deep (ties: the smaller φ, then the digest), in ascending φ:
/// θ_agg's row order (see the module doc for how this differs from `pull`'s ties).
fn nearest(pool: &[Key<'_>], target: f64, k: usize, max_depth: usize) -> Vec<usize> {
    let mut sorted: Vec<usize> = (0..pool.len())
        .filter(|&i| pool[i].1 <= max_depth)
        .collect();
    let order = |a: &usize, b: &usize| {
        let (a, b) = (pool[*a], pool[*b]);
        a.0.total_cmp(&b.0).then_with(|| a.2.cmp(b.2))
    };
    sorted.sort_by(|a, b| {
        (pool[*a].0 - target)
            .abs()
            .total_cmp(&(pool[*b].0 - target).abs())
            .then_with(|| order(a, b))
    });
    sorted.truncate(k);
    sorted.sort_by(order);
    sorted
}

/// One cell of one arm in one fleet: what it chose and what it learned.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct CellSession {
    /// [`Arm::slug`].
    pub arm: String,
    pub seed: u64,
    /// 1-based, in the order the cells come online.
    pub cell: usize,
    pub target_phi: f64,
    pub session_seed: u64,
    /// The chosen sources' digests and orientations, in θ_agg's row order.
    pub sources: Vec<(String, f64)>,
    /// Generations of the session's model: 1 + its deepest source's depth.
    pub depth: usize,
    pub first_success: Option<usize>,
    /// Mean prequential one-step model error over the session's episodes.
    pub model_error: Option<f64>,
}

/// A session to run: (source digests, target, session seed), with its sources.
struct Job {
    sources: Vec<LoadedSource>,
    phis: Vec<f64>,
    target: f64,
    session_seed: u64,
    dir: PathBuf,
}

impl Job {
    fn key(&self) -> (Vec<String>, String, u64) {
        (
            self.sources.iter().map(|s| s.digest.clone()).collect(),
            phi_key(self.target),
            self.session_seed,
        )
    }
}

/// Where a source set's sessions at cell `cell` keep their results and models.
fn job_dir(root: &Path, cell: usize, digests: &[String]) -> PathBuf {
    let set = hex(&Sha256::digest(digests.join(",").as_bytes()));
    root.join("runs").join(format!("cell{cell}-{}", &set[..16]))
}

/// Runs the fleet; writes `fleet.md`, `fleet-sessions.csv`, `fleet-rows.json` and plots
/// into `cfg.out`.
pub fn run_fleet(cfg: &ExperimentConfig) -> Result<String> {
    let started = Instant::now();
    let root = cfg.out.join("fleet");
    let pool_dir = root.join("models");
    std::fs::create_dir_all(&pool_dir)
        .with_context(|| format!("creating {}", pool_dir.display()))?;
    let episodes = cfg.session.episodes;
    let factory_sources = sources_for(cfg, &FACTORY)?;
    let mut factory = Vec::new();
    for phi in FACTORY {
        let source = factory_sources
            .get(&phi_key(phi))
            .with_context(|| format!("no factory source for φ = {phi:+.1}"))?;
        let dest = model_file_in(&pool_dir, &source.digest);
        if !dest.exists() {
            std::fs::copy(&source.path, &dest)
                .with_context(|| format!("copying {} into the pool", source.path.display()))?;
        }
        factory.push(Candidate {
            phi,
            source: LoadedSource::load(&dest)?,
        });
    }

    let arms = Arm::all();
    let seeds: Vec<u64> = (0..cfg.seeds as u64).collect();
    // Each growing arm's pool per fleet seed; the factory arm's never grows.
    let mut pools: BTreeMap<(Arm, u64), Vec<Candidate>> = BTreeMap::new();
    for &arm in &arms {
        for &seed in &seeds {
            pools.insert((arm, seed), factory.clone());
        }
    }
    // Cell 1's pool is the factory's in every arm, so its sessions run once per seed.
    let sessions_to_run = seeds.len() * (1 + arms.len() * (TARGETS.len() - 1));
    let progress = Progress::new((sessions_to_run * episodes) as u64, "fleet");
    let mut sessions: Vec<CellSession> = Vec::new();
    let mut by_arm: BTreeMap<Arm, Vec<(usize, SessionResult)>> = BTreeMap::new();
    for (i, &target) in TARGETS.iter().enumerate() {
        let cell = i + 1;
        // Every arm's and seed's choice at this cell, and the distinct sessions they need.
        let mut jobs: Vec<Job> = Vec::new();
        let mut index: BTreeMap<(Vec<String>, String, u64), usize> = BTreeMap::new();
        let mut chosen: Vec<(Arm, u64, usize)> = Vec::new();
        for &arm in &arms {
            for &seed in &seeds {
                let pool = pools.get(&(arm, seed)).context("a fleet pool is missing")?;
                let keys: Vec<Key<'_>> = pool
                    .iter()
                    .map(|c| (c.phi, c.source.depth(), c.source.digest.as_str()))
                    .collect();
                let picked: Vec<&Candidate> = nearest(&keys, target, arm.k(), DEFAULT_MAX_DEPTH)
                    .into_iter()
                    .map(|i| &pool[i])
                    .collect();
                let digests: Vec<String> = picked.iter().map(|c| c.source.digest.clone()).collect();
                let job = Job {
                    sources: picked.iter().map(|c| c.source.clone()).collect(),
                    phis: picked.iter().map(|c| c.phi).collect(),
                    target,
                    session_seed: session_seed(seed, cell),
                    dir: job_dir(&root, cell, &digests),
                };
                let at = *index.entry(job.key()).or_insert_with(|| {
                    jobs.push(job);
                    jobs.len() - 1
                });
                chosen.push((arm, seed, at));
            }
        }
        let specs: Vec<RunSpec<'_>> = jobs
            .iter()
            .map(|job| RunSpec {
                env: EnvChoice {
                    kind: EnvKind::Sim,
                    phi: target,
                    cell: None,
                },
                sources: &job.sources,
                session: crate::mbrl::SessionConfig {
                    method: Method::Transam,
                    ..cfg.session.clone()
                },
                first_seed: job.session_seed,
                seeds: 1,
                checkpoint_dir: Some(job.dir.join("checkpoints")),
                resume: true,
                name: format!("cell {cell} φ={target:+.2}"),
                one_at_a_time: false,
                keep_models: Some(KeepModels {
                    dir: job.dir.join("models"),
                    cell: format!("{CELL_PREFIX}-{cell}"),
                }),
            })
            .collect();
        let results = run_many(&specs, &progress)?;

        // The learned models join their arm's pool through the cache's layout.
        let mut learned: Vec<Option<LoadedSource>> = vec![None; jobs.len()];
        for (at, job) in jobs.iter().enumerate() {
            let kept = session_model_path(&job.dir.join("models"), job.session_seed);
            let bytes =
                std::fs::read(&kept).with_context(|| format!("reading {}", kept.display()))?;
            let digest = hex(&Sha256::digest(&bytes));
            let dest = model_file_in(&pool_dir, &digest);
            if !dest.exists() {
                std::fs::write(&dest, &bytes)
                    .with_context(|| format!("writing {}", dest.display()))?;
            }
            learned[at] = Some(LoadedSource::load(&dest)?);
        }
        for &(arm, seed, at) in &chosen {
            let (job, result) = (
                &jobs[at],
                results[at]
                    .first()
                    .context("a fleet session gave no result")?,
            );
            let model = learned[at]
                .clone()
                .context("a fleet model was not loaded")?;
            sessions.push(CellSession {
                arm: arm.slug(),
                seed,
                cell,
                target_phi: target,
                session_seed: job.session_seed,
                sources: job
                    .sources
                    .iter()
                    .zip(&job.phis)
                    .map(|(s, &phi)| (s.digest.clone(), phi))
                    .collect(),
                depth: model.depth(),
                first_success: result.first_success,
                model_error: mean_model_error(result),
            });
            by_arm.entry(arm).or_default().push((cell, result.clone()));
            if let Arm::Growing(_) = arm {
                pools
                    .get_mut(&(arm, seed))
                    .context("a fleet pool is missing")?
                    .push(Candidate {
                        phi: target,
                        source: model,
                    });
            }
        }
    }
    progress.finish();
    let wall = started.elapsed().as_secs_f64();
    if sessions.is_empty() {
        bail!("the fleet ran no session (--seeds 0?)");
    }
    let md = report(cfg, &sessions, &by_arm, wall)?;
    Ok(md)
}

fn mean_model_error(r: &SessionResult) -> Option<f64> {
    let errors: Vec<f64> = r.episodes.iter().filter_map(|e| e.model_error).collect();
    stats::mean(&errors)
}

/// The pre-registered comparison of a growing arm against the factory arm.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FleetComparison {
    pub growing: String,
    pub factory: String,
    /// Mean over fleet seeds of each seed's mean first success over cells 2–6 (never = N + 1).
    pub growing_mean: f64,
    pub factory_mean: f64,
    /// Paired over fleet seeds on those per-seed means (growing − factory).
    pub wilcoxon: stats::Wilcoxon,
    /// Growing's cells 2–6 sessions against factory's, censored after N.
    pub logrank: Option<stats::LogRank>,
    /// Fraction of cells 2–6 sessions that succeeded by episode N.
    pub growing_success_by_n: f64,
    pub factory_success_by_n: f64,
}

fn per_seed_means(sessions: &[&CellSession], episodes: usize) -> BTreeMap<u64, f64> {
    let mut by_seed: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for s in sessions {
        by_seed
            .entry(s.seed)
            .or_default()
            .push(s.first_success.unwrap_or(episodes + 1) as f64);
    }
    by_seed
        .into_iter()
        .filter_map(|(seed, v)| Some((seed, stats::mean(&v)?)))
        .collect()
}

fn compare(
    growing: Arm,
    factory: Arm,
    sessions: &[CellSession],
    episodes: usize,
) -> Option<FleetComparison> {
    let later = |arm: Arm| -> Vec<&CellSession> {
        sessions
            .iter()
            .filter(|s| s.arm == arm.slug() && s.cell >= 2)
            .collect()
    };
    let (g, f) = (later(growing), later(factory));
    let (gm, fm) = (per_seed_means(&g, episodes), per_seed_means(&f, episodes));
    let diffs: Vec<f64> = gm
        .iter()
        .filter_map(|(seed, a)| Some(a - fm.get(seed)?))
        .collect();
    if diffs.is_empty() {
        return None;
    }
    let tte = |v: &[&CellSession]| -> Vec<stats::TimeToEvent> {
        v.iter()
            .map(|s| stats::time_to_first_success(s.first_success, episodes))
            .collect()
    };
    let by_n = |v: &[&CellSession]| {
        let firsts: Vec<Option<usize>> = v.iter().map(|s| s.first_success).collect();
        stats::success_rate_up_to(&firsts, episodes)
    };
    let mean_of = |m: &BTreeMap<u64, f64>| stats::mean(&m.values().copied().collect::<Vec<_>>());
    Some(FleetComparison {
        growing: growing.name(),
        factory: factory.name(),
        growing_mean: mean_of(&gm)?,
        factory_mean: mean_of(&fm)?,
        wilcoxon: stats::wilcoxon_of_differences(&diffs),
        logrank: stats::logrank(&tte(&g), &tte(&f)),
        growing_success_by_n: by_n(&g),
        factory_success_by_n: by_n(&f),
    })
}

fn report(
    cfg: &ExperimentConfig,
    sessions: &[CellSession],
    by_arm: &BTreeMap<Arm, Vec<(usize, SessionResult)>>,
    wall: f64,
) -> Result<String> {
    let episodes = cfg.session.episodes;
    let n1 = episodes + 1;
    let comparisons: Vec<FleetComparison> = GROWING_K
        .iter()
        .filter_map(|&k| compare(Arm::Growing(k), Arm::Factory, sessions, episodes))
        .collect();
    let mut md = format!(
        "### The fleet: a growing pool against the factory's sources ({} fleet seeds)\n\n\
         Cells 2–6; mean over fleet seeds of each seed's mean first success (never = {n1}); \
         the Wilcoxon test is paired over fleet seeds on those means, the log-rank test runs \
         on the sessions, censored after episode {episodes}.\n\n\
         | comparison | growing | factory | p Wilcoxon (paired) | p log-rank | success by {episodes}, growing / factory |\n\
         |---|---|---|---|---|---|\n",
        cfg.seeds
    );
    for c in &comparisons {
        let _ = writeln!(
            md,
            "| {} vs {} | {:.2} | {:.2} | {:.3} | {} | {:.2} / {:.2} |",
            c.growing,
            c.factory,
            c.growing_mean,
            c.factory_mean,
            c.wilcoxon.p_value,
            c.logrank
                .map_or("–".to_string(), |l| format!("{:.3}", l.p_value)),
            c.growing_success_by_n,
            c.factory_success_by_n
        );
    }
    let arms = Arm::all();
    let _ = write!(
        md,
        "\n#### Per cell: mean first success (never = {n1}), depth of the model, mean prequential one-step error\n\n| cell | target φ |"
    );
    for arm in &arms {
        let _ = write!(md, " {} |", arm.name());
    }
    md.push_str("\n|---|---|");
    md.push_str(&"---|".repeat(arms.len()));
    md.push('\n');
    for (i, target) in TARGETS.iter().enumerate() {
        let cell = i + 1;
        let _ = write!(md, "| {cell} | {target:+.2} |");
        for arm in &arms {
            let slug = arm.slug();
            let here: Vec<&CellSession> = sessions
                .iter()
                .filter(|s| s.arm == slug && s.cell == cell)
                .collect();
            let firsts: Vec<f64> = here
                .iter()
                .map(|s| s.first_success.unwrap_or(n1) as f64)
                .collect();
            let errors: Vec<f64> = here.iter().filter_map(|s| s.model_error).collect();
            let depth = here.iter().map(|s| s.depth).max().unwrap_or(0);
            let _ = write!(
                md,
                " {:.2}, depth {depth}, error {} |",
                stats::mean(&firsts).unwrap_or(f64::NAN),
                stats::mean(&errors).map_or("–".to_string(), |e| format!("{e:.2e}"))
            );
        }
        md.push('\n');
    }
    let _ = writeln!(md, "\nWall time {wall:.0} s.");

    // Curves of cells 2–6 per arm.
    let rows: Vec<Row> = arms
        .iter()
        .filter_map(|arm| {
            let results: Vec<&SessionResult> = by_arm
                .get(arm)?
                .iter()
                .filter(|(cell, _)| *cell >= 2)
                .map(|(_, r)| r)
                .collect();
            Some(row_from(
                &format!("{}, cells 2–6", arm.name()),
                Method::Transam,
                arm.k(),
                &results,
                None,
                episodes,
            ))
        })
        .collect();
    row_plots(&cfg.out, "fleet", &rows)?;
    let mut csv = String::from(
        "arm,seed,cell,target_phi,session_seed,sources,depth,first_success,model_error\n",
    );
    for s in sessions {
        let sources: Vec<String> = s
            .sources
            .iter()
            .map(|(d, phi)| format!("{}@{phi:+.2}", &d[..12.min(d.len())]))
            .collect();
        let _ = writeln!(
            csv,
            "{},{},{},{:+.2},{},{},{},{},{}",
            s.arm,
            s.seed,
            s.cell,
            s.target_phi,
            s.session_seed,
            sources.join(" "),
            s.depth,
            s.first_success.map_or("never".into(), |f| f.to_string()),
            s.model_error.map_or(String::new(), |e| format!("{e:.6e}"))
        );
    }
    std::fs::write(cfg.out.join("fleet-sessions.csv"), csv)?;
    std::fs::write(
        cfg.out.join("fleet-rows.json"),
        serde_json::to_vec_pretty(&(&rows, &comparisons))?,
    )?;
    std::fs::write(cfg.out.join("fleet.md"), &md)?;
    std::fs::write(
        cfg.out.join("fleet-wall-seconds.txt"),
        format!("{wall:.1}\n"),
    )?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pre-registration's table of choices at K = 2, and K = 4 at cell 2 (three
    /// candidates: all of them).
    #[test]
    fn nearest_follows_the_preregistered_choices() {
        let names = ["f-", "f+", "c1", "c2", "c3", "c4", "c5", "c6"];
        let mut pool: Vec<Key<'_>> = vec![(-0.6, 0, names[0]), (0.6, 0, names[1])];
        let want: [&[&str]; 6] = [
            &["f-", "f+"],
            &["c1", "f+"],
            &["f-", "c1"],
            &["c2", "f+"],
            &["f-", "c3"],
            &["c2", "f+"],
        ];
        for (i, (target, want)) in TARGETS.iter().zip(want).enumerate() {
            let got: Vec<&str> = nearest(&pool, *target, 2, 4)
                .into_iter()
                .map(|j| pool[j].2)
                .collect();
            assert_eq!(got, want, "cell {}", i + 1);
            if i == 1 {
                assert_eq!(nearest(&pool, *target, 4, 4).len(), 3);
            }
            pool.push((*target, 1, names[i + 2]));
        }
    }

    /// A candidate deeper than the limit is passed over, as `pull --max-depth` does.
    #[test]
    fn nearest_skips_models_deeper_than_the_limit() {
        let pool: Vec<Key<'_>> = vec![
            (0.0, 5, "deep"),
            (0.5, 0, "a"),
            (-0.5, 0, "b"),
            (0.9, 4, "c"),
        ];
        let got: Vec<&str> = nearest(&pool, 0.1, 2, 4)
            .into_iter()
            .map(|j| pool[j].2)
            .collect();
        assert_eq!(got, ["b", "a"]);
    }

    #[test]
    fn session_seeds_differ_by_cell_and_fleet() {
        let mut seen = std::collections::BTreeSet::new();
        for seed in 0..10 {
            for cell in 1..=6 {
                assert!(seen.insert(session_seed(seed, cell)));
            }
        }
    }
}
