//! Which sources to pull — the registry's own question, as an experiment.
//!
//! At K = 2, from a pool of all five sources less any learned on the target's own φ (a
//! cell pulls for an instance no line has learned), three ways to choose the pair on every
//! target and seed:
//! - **nearest**: the two sources closest in φ (metadata; `transam pull --select nearest`);
//! - **best-fit**: the two with the lowest one-step error on one random-action episode of
//!   the target (data; `transam pull --select best-fit`), that episode seeded per session;
//! - **random**: a uniformly random pair, drawn per session.
//!
//! A pair's sessions are TRANS-AM sessions like Table I's: a (pair, target, seed) already
//! run there (or by another selector) is restored from its checkpoint directory
//! (`runs/transam-<pair>-t<target>/`), never run twice. Each selector is one row against
//! the baseline (the tests of Table I); the selectors are compared with each other paired
//! on (target, seed), where both met the same initial conditions.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::Instant;

use anyhow::{Context, Result};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::envs::{EnvChoice, EnvKind};
use crate::experiment::run::{Progress, RunSpec, run_many};
use crate::experiment::tables::{
    Decisive, ExperimentConfig, PHIS, Row, Setting, Tagged, comparison_markdown, decisive,
    markdown, paired_with_baseline, phi_key, phis_key, row_from, row_plots, sources_for,
};
use crate::mbrl::{Method, SessionResult, derive_seed};
use crate::registry::select;
use crate::sources::LoadedSource;

/// The source φs of the pool (Table I's five sources).
pub const POOL: [f64; 5] = [-0.6, -0.3, 0.0, 0.3, 0.6];
/// Seed stream of the selection's own draws (best-fit's episode, the random pair).
const STREAM_SELECTION: u64 = 0x005e_1ec7;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Selector {
    Nearest,
    BestFit,
    Random,
}

impl Selector {
    pub const ALL: [Selector; 3] = [Selector::Nearest, Selector::BestFit, Selector::Random];

    pub fn name(self) -> &'static str {
        match self {
            Selector::Nearest => "nearest",
            Selector::BestFit => "best-fit",
            Selector::Random => "random pair",
        }
    }
}

/// The pool for `target`: every source whose φ differs from the target's.
fn pool_for(target: f64) -> Vec<f64> {
    POOL.iter()
        .copied()
        .filter(|p| phi_key(*p) != phi_key(target))
        .collect()
}

/// The two pool φs closest to `target` (ties: the smaller φ first), in ascending φ.
pub fn nearest_pair(pool: &[f64], target: f64) -> Vec<f64> {
    let mut sorted = pool.to_vec();
    sorted.sort_by(|a, b| {
        (a - target)
            .abs()
            .total_cmp(&(b - target).abs())
            .then(a.total_cmp(b))
    });
    let mut pair: Vec<f64> = sorted.into_iter().take(2).collect();
    pair.sort_by(f64::total_cmp);
    pair
}

/// A uniformly random pair of the pool for (target, seed), in ascending φ.
pub fn random_pair(pool: &[f64], target: f64, seed: u64) -> Vec<f64> {
    let mut rng =
        ChaCha8Rng::seed_from_u64(derive_seed(seed, 1, STREAM_SELECTION ^ target.to_bits()));
    let i = rng.random_range(0..pool.len());
    let mut j = rng.random_range(0..pool.len() - 1);
    if j >= i {
        j += 1;
    }
    let mut pair = vec![pool[i], pool[j]];
    pair.sort_by(f64::total_cmp);
    pair
}

/// The two pool sources with the lowest one-step error on a random-action episode of the
/// target seeded by the session seed (ties: the smaller φ), in ascending φ.
fn best_fit_pair(
    pool: &[f64],
    sources: &BTreeMap<String, LoadedSource>,
    target: f64,
    seed: u64,
) -> Result<Vec<f64>> {
    let mut env = EnvChoice {
        kind: EnvKind::Sim,
        phi: target,
        cell: None,
    }
    .build()?;
    let data = select::random_episode(
        env.as_mut(),
        derive_seed(seed, 0, STREAM_SELECTION ^ target.to_bits()),
    )?;
    let mut scored = Vec::with_capacity(pool.len());
    for &phi in pool {
        let source = sources
            .get(&phi_key(phi))
            .with_context(|| format!("no source for φ = {phi:+.1}"))?;
        scored.push((select::one_step_error(source, &data)?, phi));
    }
    scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut pair: Vec<f64> = scored.into_iter().take(2).map(|(_, p)| p).collect();
    pair.sort_by(f64::total_cmp);
    Ok(pair)
}

/// One chosen session: which selector chose which pair for (target, seed).
#[derive(Debug, Clone)]
struct Choice {
    selector: Selector,
    target: f64,
    seed: u64,
    pair: Vec<f64>,
}

/// A session's key: (pair, target, seed), each a key string as in the setting names.
type Job = (String, String, u64);

impl Choice {
    fn job(&self) -> Job {
        (phis_key(&self.pair), phi_key(self.target), self.seed)
    }
}

/// Runs the selection study; writes `selection.md`, `selection-rows.json`,
/// `selection-choices.csv` and plots into `cfg.out`.
pub fn run_selection(cfg: &ExperimentConfig) -> Result<String> {
    let started = Instant::now();
    std::fs::create_dir_all(&cfg.out).with_context(|| format!("creating {}", cfg.out.display()))?;
    let episodes = cfg.session.episodes;
    let sources = sources_for(cfg, &POOL)?;

    // Every selector's pair on every (target, seed).
    let mut choices: Vec<Choice> = Vec::new();
    for &target in &PHIS {
        let pool = pool_for(target);
        for seed in 0..cfg.seeds as u64 {
            for selector in Selector::ALL {
                let pair = match selector {
                    Selector::Nearest => nearest_pair(&pool, target),
                    Selector::BestFit => best_fit_pair(&pool, &sources, target, seed)?,
                    Selector::Random => random_pair(&pool, target, seed),
                };
                choices.push(Choice {
                    selector,
                    target,
                    seed,
                    pair,
                });
            }
        }
    }

    // The distinct sessions: (pair, target, seed), each run (or restored) once.
    let mut pair_sources: BTreeMap<String, (Vec<f64>, Vec<LoadedSource>)> = BTreeMap::new();
    for c in &choices {
        pair_sources.entry(phis_key(&c.pair)).or_insert_with(|| {
            let picked = c
                .pair
                .iter()
                .filter_map(|p| sources.get(&phi_key(*p)).cloned())
                .collect();
            (c.pair.clone(), picked)
        });
    }
    let jobs: BTreeMap<Job, f64> = choices.iter().map(|c| (c.job(), c.target)).collect();
    let scratch = Setting::baseline_on_every_target();
    let transam: Vec<(&Job, Setting<'_>)> = jobs
        .iter()
        .filter_map(|(job, &target)| {
            let (phis, srcs) = pair_sources.get(&job.0)?;
            Some((
                job,
                Setting {
                    method: Method::Transam,
                    sources: srcs,
                    source_phis: phis,
                    target,
                },
            ))
        })
        .collect();
    let mut specs: Vec<RunSpec<'_>> = scratch.iter().map(|st| st.spec(cfg)).collect();
    for (job, setting) in &transam {
        specs.push(RunSpec {
            first_seed: job.2,
            seeds: 1,
            ..setting.spec(cfg)
        });
    }
    let progress = Progress::new(
        (specs.iter().map(|s| s.seeds).sum::<usize>() * episodes) as u64,
        "selection",
    );
    let results = run_many(&specs, &progress)?;
    progress.finish();

    let by_job: BTreeMap<&Job, &SessionResult> = transam
        .iter()
        .zip(&results[PHIS.len()..])
        .filter_map(|((job, _), rs)| Some((*job, rs.first()?)))
        .collect();
    let base_keys: Vec<String> = scratch.iter().map(|st| phi_key(st.target)).collect();
    let baseline_tagged: Vec<Tagged<'_>> = base_keys
        .iter()
        .zip(&results)
        .flat_map(|(target, rs)| {
            rs.iter().map(move |result| Tagged {
                set: "",
                target,
                result,
            })
        })
        .collect();
    // Keys outlive the tagged views: collect them first.
    let choice_jobs: Vec<(Selector, Job)> = choices.iter().map(|c| (c.selector, c.job())).collect();
    let tagged_of = |selector: Selector| -> Vec<Tagged<'_>> {
        choice_jobs
            .iter()
            .filter(|(s, _)| *s == selector)
            .filter_map(|(_, job)| {
                Some(Tagged {
                    // Selectors are paired on (target, seed): the pair is what differs.
                    set: "",
                    target: &job.1,
                    result: by_job.get(job)?,
                })
            })
            .collect()
    };

    let all_base: Vec<&SessionResult> = results[..PHIS.len()].iter().flatten().collect();
    let mut rows: Vec<Row> = vec![row_from(
        "Baseline",
        Method::Scratch,
        0,
        &all_base,
        None,
        episodes,
    )];
    let mut per_selector: Vec<(Selector, Vec<Tagged<'_>>)> = Vec::new();
    for selector in Selector::ALL {
        let tagged = tagged_of(selector);
        let refs: Vec<&SessionResult> = tagged.iter().map(|t| t.result).collect();
        let paired = paired_with_baseline(&tagged, &baseline_tagged, episodes);
        rows.push(row_from(
            &format!("TRANS-AM (K = 2), {}", selector.name()),
            Method::Transam,
            2,
            &refs,
            Some((&all_base, &paired)),
            episodes,
        ));
        per_selector.push((selector, tagged));
    }
    let find = |s: Selector| {
        per_selector
            .iter()
            .find(|(x, _)| *x == s)
            .map(|(_, t)| t.as_slice())
            .unwrap_or(&[])
    };
    let name = |s: Selector| format!("TRANS-AM (K = 2), {}", s.name());
    let comparisons: Vec<Decisive> = [
        (Selector::BestFit, Selector::Nearest),
        (Selector::Random, Selector::Nearest),
        (Selector::BestFit, Selector::Random),
    ]
    .iter()
    .map(|&(a, b)| decisive((&name(a), find(a)), (&name(b), find(b)), episodes))
    .collect();

    let mut md = markdown(
        "Which sources to pull: K = 2 from a pool of five (our simulator)",
        &rows,
        None,
        episodes,
    );
    for d in &comparisons {
        md.push_str("\n#### Paired comparison");
        comparison_markdown(&mut md, d, "target, seed", episodes);
    }
    md.push_str(&choice_summary(&choices));

    let mut csv = String::from("selector,target_phi,seed,pair,first_success\n");
    for c in &choices {
        let first = by_job
            .get(&c.job())
            .and_then(|r| r.first_success)
            .map_or("never".to_string(), |f| f.to_string());
        let _ = writeln!(
            csv,
            "{},{:+.1},{},{},{first}",
            c.selector.name(),
            c.target,
            c.seed,
            phis_key(&c.pair)
        );
    }
    std::fs::write(cfg.out.join("selection-choices.csv"), csv)?;
    row_plots(&cfg.out, "selection", &rows)?;
    std::fs::write(cfg.out.join("selection.md"), &md)?;
    std::fs::write(
        cfg.out.join("selection-rows.json"),
        serde_json::to_vec_pretty(&(&rows, &comparisons))?,
    )?;
    std::fs::write(
        cfg.out.join("selection-wall-seconds.txt"),
        format!("{:.1}\n", started.elapsed().as_secs_f64()),
    )?;
    Ok(md)
}

/// How often each selector chose each pair, and how often best-fit agreed with nearest.
fn choice_summary(choices: &[Choice]) -> String {
    let mut counts: BTreeMap<(Selector, String), usize> = BTreeMap::new();
    for c in choices {
        *counts.entry((c.selector, phis_key(&c.pair))).or_default() += 1;
    }
    let mut s = String::from("\n#### Pairs chosen (sessions)\n\n| selector | pairs |\n|---|---|\n");
    for selector in Selector::ALL {
        let list: Vec<String> = counts
            .iter()
            .filter(|((sel, _), _)| *sel == selector)
            .map(|((_, pair), n)| format!("{pair} × {n}"))
            .collect();
        let _ = writeln!(s, "| {} | {} |", selector.name(), list.join(", "));
    }
    let nearest: BTreeMap<(String, u64), String> = choices
        .iter()
        .filter(|c| c.selector == Selector::Nearest)
        .map(|c| ((phi_key(c.target), c.seed), phis_key(&c.pair)))
        .collect();
    let best: Vec<&Choice> = choices
        .iter()
        .filter(|c| c.selector == Selector::BestFit)
        .collect();
    let agree = best
        .iter()
        .filter(|c| nearest.get(&(phi_key(c.target), c.seed)) == Some(&phis_key(&c.pair)))
        .count();
    let _ = writeln!(
        s,
        "\nbest-fit chose the nearest pair in {agree} of {} sessions.",
        best.len()
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_pairs_exclude_the_targets_own_source() {
        assert_eq!(nearest_pair(&pool_for(-0.9), -0.9), vec![-0.6, -0.3]);
        assert_eq!(nearest_pair(&pool_for(0.0), 0.0), vec![-0.3, 0.3]);
        // φ = 0.3 is not in its own pool: 0.0 and 0.6 are both 0.3 away.
        assert_eq!(nearest_pair(&pool_for(0.3), 0.3), vec![0.0, 0.6]);
        assert_eq!(pool_for(0.9).len(), 5);
        assert_eq!(pool_for(0.6).len(), 4);
    }

    #[test]
    fn random_pairs_are_distinct_seeded_and_cover_the_pool() {
        let pool = pool_for(0.9);
        let mut seen = std::collections::BTreeSet::new();
        for seed in 0..200 {
            let pair = random_pair(&pool, 0.9, seed);
            assert_eq!(pair, random_pair(&pool, 0.9, seed));
            assert!(pair[0] < pair[1], "{pair:?}");
            seen.insert(phis_key(&pair));
        }
        assert_eq!(seen.len(), 10, "all C(5, 2) pairs drawn: {seen:?}");
    }
}
