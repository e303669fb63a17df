//! The paper's simulation study (Tables I–II, Figs. 4–5) on our simulator.
//!
//! Protocol (docs/reference.md, "Simulator" and "Evaluation protocol"): one source model
//! per φ, trained once by MBRL from scratch and cached; for every source set of a row,
//! every target φ of the seven except the set's own; `seeds` sessions per (source set,
//! target); the scratch baseline on every target. A row's first-success sample pools its
//! sessions over source sets and targets.
//!
//! Each row is compared with the baseline three ways (every test two-sided):
//! - **Mann–Whitney U**, unpaired: the row's sessions against the baseline sessions on the
//!   same targets (each target once), a session that never succeeded counted as episode
//!   `episodes + 1` (ranked after every success).
//! - **Wilcoxon signed-rank**, paired: sessions with the same target and seed share every
//!   episode's initial condition and random streams (`mbrl::derive_seed`), so the row and
//!   the baseline are compared within each (target, seed). A row that pools several source
//!   sets has several sessions on one (target, seed); their censored first successes
//!   (never = `episodes + 1`) are averaged into one value per (target, seed) before pairing
//!   with that baseline session. Pairing each of them with the same baseline session instead
//!   would count that baseline session up to three times, and the Wilcoxon variance assumes
//!   independent differences: the (target, seed) block is the independent unit.
//! - **Log-rank**, censored: the same two samples as Mann–Whitney's, a session that never
//!   succeeded censored after episode `episodes` (not counted as a success at N + 1).
//!
//! Table II adds the pre-registered decisive comparison, TRANS-AM against "w/o adaptive
//! agg." (the fixed mean): paired on (source set, target, seed), one pair per session.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::envs::{EnvChoice, EnvKind};
use crate::experiment::report::{
    EpisodeCurves, FirstSuccessStats, SourceInfo, StopStats, Summary, row_weights_over,
    write_outputs,
};
use crate::experiment::run::{Progress, RunSpec, run_many};
use crate::mbrl::{Method, SessionConfig, SessionResult, Timing};
use crate::plots::{self, AUX_COLOR, Curve, Curve3, GapCurve, StepCurve};
use crate::sources::{LoadedSource, row_labels};
use crate::stats;
use crate::training::{SourceTraining, train_source_file};

/// The seven hole orientations.
pub const PHIS: [f64; 7] = transam_sim::PAPER_PHIS;

/// Source sets of Table I by K (the paper's two typos read as docs/reference.md "Simulator"
/// documents).
pub fn table1_source_sets() -> Vec<(usize, Vec<Vec<f64>>)> {
    vec![
        (1, vec![vec![-0.6], vec![0.0], vec![0.6]]),
        (2, table2_source_sets()),
        (3, vec![vec![-0.6, 0.0, 0.6]]),
        (4, vec![vec![-0.6, -0.3, 0.3, 0.6]]),
    ]
}

/// Source sets of Table II (K = 2).
pub fn table2_source_sets() -> Vec<Vec<f64>> {
    vec![vec![-0.6, 0.6], vec![-0.3, 0.3], vec![-0.6, -0.3]]
}

/// Which table to produce.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Table {
    Table1,
    Table2,
}

/// Settings shared by every session of an experiment.
pub struct ExperimentConfig {
    pub seeds: usize,
    pub session: SessionConfig,
    pub source_training: SourceTraining,
    pub out: PathBuf,
}

/// One row of a results table. Fields added after the first tables were written carry
/// `#[serde(default)]`, so older `*-rows.json` files still read.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Row {
    pub name: String,
    pub method: Method,
    pub k: usize,
    pub sessions: usize,
    /// The first-success statistics of the row's sessions.
    #[serde(flatten)]
    pub success: FirstSuccessStats,
    /// Two-sided Mann–Whitney U p-value against the baseline on the same targets.
    pub p_value: Option<f64>,
    /// Which way the row differs from the baseline (Mann–Whitney's U below or above half;
    /// `None` at exactly half).
    #[serde(default)]
    pub earlier_than_baseline: Option<bool>,
    /// Paired comparison with the baseline (one pair per (target, seed), the row's sessions
    /// on it averaged over source sets).
    #[serde(default)]
    pub paired_vs_baseline: Option<Paired>,
    /// Log-rank test against the same baseline sessions as Mann–Whitney's.
    #[serde(default)]
    pub logrank_vs_baseline: Option<stats::LogRank>,
    /// Success, return and model error by episode.
    #[serde(flatten)]
    pub curves: EpisodeCurves,
    /// Safety stops over the planned episodes and their prequential foresight.
    #[serde(flatten)]
    pub stops: StopStats,
}

/// A paired comparison of censored first successes (never = `episodes + 1`), A against B:
/// the pairs, which way each went, and the Wilcoxon signed-rank test on the differences
/// A − B (`stats::wilcoxon_signed_rank`: zero differences dropped, tie-corrected normal
/// approximation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Paired {
    pub pairs: usize,
    /// Pairs in which A's first success is earlier, the same (both never included), later.
    pub earlier: usize,
    pub tied: usize,
    pub later: usize,
    pub wilcoxon: stats::Wilcoxon,
}

impl Paired {
    /// From the exact differences A − B of the pairs.
    fn of(differences: &[f64]) -> Option<Paired> {
        if differences.is_empty() {
            return None;
        }
        Some(Paired {
            pairs: differences.len(),
            earlier: differences.iter().filter(|&&d| d < 0.0).count(),
            tied: differences.iter().filter(|&&d| d == 0.0).count(),
            later: differences.iter().filter(|&&d| d > 0.0).count(),
            wilcoxon: stats::wilcoxon_of_differences(differences),
        })
    }
}

/// Table II's pre-registered decisive comparison: method A against method B, paired on
/// (source set, target, seed).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Decisive {
    pub a: String,
    pub b: String,
    /// Mean first success over all sessions with never counted as `episodes + 1`.
    pub a_censored_mean: Option<f64>,
    pub b_censored_mean: Option<f64>,
    pub paired: Option<Paired>,
    /// Log-rank test of A's sessions against B's (unpaired, censored after the last episode).
    pub logrank: Option<stats::LogRank>,
}

/// A session with the setting it belongs to: its source set (key) and target (key).
#[derive(Clone, Copy)]
pub(crate) struct Tagged<'a> {
    pub set: &'a str,
    pub target: &'a str,
    pub result: &'a SessionResult,
}

pub(crate) fn phi_key(phi: f64) -> String {
    format!("{phi:+.1}")
        .replace('+', "p")
        .replace('-', "m")
        .replace('.', "")
}

pub(crate) fn phis_key(phis: &[f64]) -> String {
    phis.iter()
        .map(|&p| phi_key(p))
        .collect::<Vec<_>>()
        .join("_")
}

/// [`source_for`] each of `phis`, keyed by [`phi_key`]. The sources are independent
/// sessions too: they are learned in parallel.
pub(crate) fn sources_for(
    cfg: &ExperimentConfig,
    phis: &[f64],
) -> Result<BTreeMap<String, LoadedSource>> {
    let loaded = phis
        .par_iter()
        .map(|&phi| source_for(cfg, phi))
        .collect::<Result<Vec<_>>>()?;
    Ok(phis.iter().map(|&phi| phi_key(phi)).zip(loaded).collect())
}

/// Trains (or reuses) the source model for `phi`; returns it loaded.
pub(crate) fn source_for(cfg: &ExperimentConfig, phi: f64) -> Result<LoadedSource> {
    let path = cfg
        .out
        .join("sources")
        .join(format!("sim-{}.safetensors", phi_key(phi)));
    if !path.exists() {
        std::fs::create_dir_all(path.parent().unwrap_or(Path::new(".")))?;
        eprintln!(
            "training source model for φ = {phi:+.1} → {}",
            path.display()
        );
        let mut training = cfg.source_training.clone();
        training.session.seed = crate::training::source_seed(phi);
        train_source_file(
            &EnvChoice {
                kind: EnvKind::Sim,
                phi,
                cell: None,
            },
            &training,
            &path,
        )?;
    }
    LoadedSource::load(&path)
}

/// One (method, source set, target) setting: its sources and where its sessions are
/// cached (`out/runs/NAME/`).
pub(crate) struct Setting<'a> {
    pub method: Method,
    /// Shared by the set's targets (a model file is ~1 MB; one copy per set, not per setting).
    pub sources: &'a [LoadedSource],
    pub source_phis: &'a [f64],
    pub target: f64,
}

impl Setting<'_> {
    /// The scratch baseline on each of the seven targets, in `PHIS` order.
    pub(crate) fn baseline_on_every_target() -> Vec<Setting<'static>> {
        PHIS.iter()
            .map(|&target| Setting {
                method: Method::Scratch,
                sources: &[],
                source_phis: &[],
                target,
            })
            .collect()
    }

    fn name(&self) -> String {
        format!(
            "{}-{}-t{}",
            self.method.name(),
            if self.source_phis.is_empty() {
                "none".into()
            } else {
                phis_key(self.source_phis)
            },
            phi_key(self.target)
        )
    }

    fn dir(&self, cfg: &ExperimentConfig) -> PathBuf {
        cfg.out.join("runs").join(self.name())
    }

    pub(crate) fn spec(&self, cfg: &ExperimentConfig) -> RunSpec<'_> {
        RunSpec {
            env: EnvChoice {
                kind: EnvKind::Sim,
                phi: self.target,
                cell: None,
            },
            sources: self.sources,
            session: SessionConfig {
                method: self.method,
                ..cfg.session.clone()
            },
            first_seed: 0,
            seeds: cfg.seeds,
            checkpoint_dir: Some(self.dir(cfg).join("checkpoints")),
            resume: true,
            name: self.name(),
            one_at_a_time: false,
        }
    }

    /// Writes the setting's summary, CSVs and plots.
    fn write(&self, cfg: &ExperimentConfig, results: &[SessionResult]) -> Result<()> {
        let infos = self.sources.iter().map(SourceInfo::of).collect();
        let summary = Summary::new(self.method, "sim", self.target, infos, results);
        write_outputs(&self.dir(cfg), &summary, results)
    }
}

/// First success with never counted as `episodes + 1` (ranked after every success).
fn censored_episode(r: &SessionResult, episodes: usize) -> i64 {
    r.first_success.unwrap_or(episodes + 1) as i64
}

fn censored(results: &[&SessionResult], episodes: usize) -> Vec<f64> {
    results
        .iter()
        .map(|r| censored_episode(r, episodes) as f64)
        .collect()
}

fn times(results: &[&SessionResult], episodes: usize) -> Vec<stats::TimeToEvent> {
    results
        .iter()
        .map(|r| stats::time_to_first_success(r.first_success, episodes))
        .collect()
}

/// The row's sessions paired with the baseline's on the same (target, seed): per (target,
/// seed), the mean over the row's sessions there (one per source set) minus the baseline
/// session's value, computed as one exact division so equal differences tie exactly.
/// (target, seed) without a baseline session are left out.
pub(crate) fn paired_with_baseline(
    row: &[Tagged<'_>],
    baseline: &[Tagged<'_>],
    episodes: usize,
) -> Vec<f64> {
    let base: BTreeMap<(&str, u64), i64> = baseline
        .iter()
        .map(|t| {
            (
                (t.target, t.result.seed),
                censored_episode(t.result, episodes),
            )
        })
        .collect();
    let mut sums: BTreeMap<(&str, u64), (i64, i64)> = BTreeMap::new();
    for t in row {
        let e = sums.entry((t.target, t.result.seed)).or_insert((0, 0));
        e.0 += censored_episode(t.result, episodes);
        e.1 += 1;
    }
    sums.iter()
        .filter_map(|(key, &(sum, n))| {
            let b = base.get(key)?;
            Some((sum - n * b) as f64 / n as f64)
        })
        .collect()
}

/// Table II's decisive comparison: `a`'s sessions against `b`'s on the same (source set,
/// target, seed).
pub(crate) fn decisive(
    (a_name, a): (&str, &[Tagged<'_>]),
    (b_name, b): (&str, &[Tagged<'_>]),
    episodes: usize,
) -> Decisive {
    let b_by: BTreeMap<(&str, &str, u64), i64> = b
        .iter()
        .map(|t| {
            (
                (t.set, t.target, t.result.seed),
                censored_episode(t.result, episodes),
            )
        })
        .collect();
    let mut keyed: Vec<((&str, &str, u64), f64)> = a
        .iter()
        .filter_map(|t| {
            let key = (t.set, t.target, t.result.seed);
            let other = b_by.get(&key)?;
            Some((key, (censored_episode(t.result, episodes) - other) as f64))
        })
        .collect();
    keyed.sort_by(|x, y| x.0.cmp(&y.0));
    let differences: Vec<f64> = keyed.into_iter().map(|(_, d)| d).collect();
    let a_res: Vec<&SessionResult> = a.iter().map(|t| t.result).collect();
    let b_res: Vec<&SessionResult> = b.iter().map(|t| t.result).collect();
    Decisive {
        a: a_name.to_string(),
        b: b_name.to_string(),
        a_censored_mean: stats::mean(&censored(&a_res, episodes)),
        b_censored_mean: stats::mean(&censored(&b_res, episodes)),
        paired: Paired::of(&differences),
        logrank: stats::logrank(&times(&a_res, episodes), &times(&b_res, episodes)),
    }
}

/// A row's statistics. `baseline`: the baseline sessions on the row's targets (each target
/// once) for the unpaired tests; `paired`: the exact differences against the baseline per
/// (target, seed).
pub(crate) fn row_from(
    name: &str,
    method: Method,
    k: usize,
    results: &[&SessionResult],
    baseline: Option<(&[&SessionResult], &[f64])>,
    episodes: usize,
) -> Row {
    let firsts: Vec<Option<usize>> = results.iter().map(|r| r.first_success).collect();
    let test = baseline.and_then(|(b, _)| {
        let test = stats::mann_whitney_u(&censored(results, episodes), &censored(b, episodes))?;
        // U counts the (row, baseline) pairs in which the row's session is later: below
        // half of all pairs, the row tends to succeed earlier; at exactly half, neither.
        let half = (results.len() * b.len()) as f64 / 2.0;
        Some((test.p_value, (test.u != half).then_some(test.u < half)))
    });
    Row {
        name: name.to_string(),
        method,
        k,
        sessions: results.len(),
        success: FirstSuccessStats::of(&firsts, episodes),
        p_value: test.map(|t| t.0),
        earlier_than_baseline: test.and_then(|t| t.1),
        paired_vs_baseline: baseline.and_then(|(_, d)| Paired::of(d)),
        logrank_vs_baseline: baseline
            .and_then(|(b, _)| stats::logrank(&times(results, episodes), &times(b, episodes))),
        curves: EpisodeCurves::of(results.iter().copied(), &firsts, episodes),
        stops: StopStats::of(results.iter().copied()),
    }
}

/// "0.0123 (earlier)", "3.2e-5 (later)" or "—".
fn p_text(p: Option<f64>, earlier: Option<bool>) -> String {
    p.map_or("—".into(), |p| {
        let way = match earlier {
            Some(true) => " (earlier)",
            Some(false) => " (later)",
            None => "",
        };
        if p < 1e-4 {
            format!("{p:.1e}{way}")
        } else {
            format!("{p:.4}{way}")
        }
    })
}

/// Markdown in the paper's layout — first success as mean ± standard error over the
/// sessions that succeeded, its s.d., the success rates — plus the never-succeeded and
/// session counts and the three tests against the baseline, and, when given, Table II's
/// decisive comparison.
pub fn markdown(title: &str, rows: &[Row], decisive: Option<&Decisive>, episodes: usize) -> String {
    let mut s = format!("### {title}\n\n| | First success (mean ± SE) | SD | ");
    let es: Vec<usize> = rows
        .first()
        .map(|r| r.success.success_rate.iter().map(|(e, _)| *e).collect())
        .unwrap_or_default();
    for e in &es {
        let _ = write!(s, "e = {e} | ");
    }
    s.push_str(
        "never | sessions | p Mann–Whitney | p Wilcoxon (paired) | pairs earlier/tied/later | p log-rank |\n|---|---|---|",
    );
    for _ in &es {
        s.push_str("---|");
    }
    s.push_str("---|---|---|---|---|---|\n");
    for r in rows {
        let fs = match (r.success.first_success_mean, r.success.first_success_se) {
            (Some(m), Some(se)) => format!("{m:.2} ± {se:.2}"),
            _ => "—".into(),
        };
        let sd = r
            .success
            .first_success_sd
            .map_or("—".into(), |sd| format!("{sd:.2}"));
        let _ = write!(s, "| {} | {fs} | {sd} | ", r.name);
        for (_, rate) in &r.success.success_rate {
            let _ = write!(s, "{rate:.2} | ");
        }
        let mw = p_text(r.p_value, r.earlier_than_baseline);
        let (wx, counts) = r.paired_vs_baseline.map_or(("—".into(), "—".into()), |p| {
            (
                p_text(Some(p.wilcoxon.p_value), p.wilcoxon.earlier),
                format!("{}/{}/{}", p.earlier, p.tied, p.later),
            )
        });
        let lr = r
            .logrank_vs_baseline
            .map_or("—".into(), |l| p_text(Some(l.p_value), l.earlier));
        let _ = writeln!(
            s,
            "{} | {} | {mw} | {wx} | {counts} | {lr} |",
            r.success.never, r.sessions
        );
    }
    let n1 = episodes + 1;
    let _ = write!(
        s,
        "\nFirst success: mean ± standard error (SE = SD/√n) of the first successful episode over \
         the n sessions that succeeded, as in the paper; SD: their sample standard deviation; \
         e = k: fraction of all sessions whose first success is ≤ k; never: sessions without a \
         success in {episodes} episodes (left out of the mean). Tests against the baseline, all \
         two-sided, with the direction the row lies (earlier/later): Mann–Whitney U, unpaired, \
         against the baseline sessions on the row's targets (each target once), never counted \
         as episode {n1}; Wilcoxon signed-rank, paired: each (target, seed) is one pair, the \
         row's sessions on it (one per source set) averaged and compared with the baseline \
         session with the same seed, which met the same initial conditions — never counted as \
         {n1}, tied pairs dropped, normal approximation with tie correction; pairs \
         earlier/tied/later: how many pairs went each way; log-rank: the same samples as \
         Mann–Whitney's as times to first success, a session that never succeeded censored \
         after episode {episodes}.\n"
    );
    stops_markdown(&mut s, rows);
    if let Some(d) = decisive {
        s.push_str("\n#### Pre-registered decisive comparison");
        comparison_markdown(&mut s, d, "source set, target, seed", episodes);
    }
    s
}

/// The rows' safety stops and what the planning models foresaw of them, as a markdown
/// block (omitted when no row recorded a foresight: results written before it was).
fn stops_markdown(s: &mut String, rows: &[Row]) {
    if rows.iter().all(|r| r.stops.planned_episodes == 0) {
        return;
    }
    s.push_str(
        "\n#### Safety stops and the model's foresight of them\n\n\
         | | planned episodes | safety stops | share | foreseen by ≥ 1 member | member share on stops | false stops | foreseen 2 steps ahead | 3 steps ahead |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    let pct = |x: Option<f64>, digits: usize| {
        x.map_or("—".into(), |x| format!("{:.digits$} %", 100.0 * x))
    };
    for r in rows {
        let st = &r.stops;
        let foreseen = if st.safety_stops > 0 {
            format!(
                "{} ({:.0} %)",
                st.stops_foreseen,
                100.0 * st.stops_foreseen as f64 / st.safety_stops as f64
            )
        } else {
            "—".into()
        };
        let ahead = |i: usize| match st.stops_with_lead[i] {
            0 => "—".to_string(),
            n => format!("{} of {n}", st.stops_foreseen_ahead[i]),
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {foreseen} | {} | {} | {} | {} |",
            r.name,
            st.planned_episodes,
            st.safety_stops,
            pct(st.stop_share(), 0),
            pct(st.stop_member_share, 0),
            pct(st.false_stop_share, 2),
            ahead(0),
            ahead(1),
        );
    }
    s.push_str(
        "\nPlanned episodes: all but the random first ones. Safety stops: planned episodes that \
         ended in one. Foresight, prequential: each member of the model the episode was planned \
         with (trained on the episodes before it) predicts every transition of the episode one \
         step ahead from the true state and action, and the driver's termination predicate — \
         the planner's, at the session's safety margin — judges the prediction. Foreseen by ≥ 1 \
         member: stops whose last transition at least one member predicted as a stop; member \
         share: the mean share of members that did; false stops: the share of member \
         predictions of the episodes' other transitions that predicted a stop; foreseen k \
         steps ahead: stops (of those with k steps) for which at least one member, rolling \
         the episode's own actions out from the true state k steps before the stop, \
         predicted a stop on one of those steps.\n",
    );
}

/// A paired comparison of two rows as a markdown block: a heading's tail (": A vs B"), the
/// table and how it was computed; `unit` names what one pair shares.
pub(crate) fn comparison_markdown(s: &mut String, d: &Decisive, unit: &str, episodes: usize) {
    let n1 = episodes + 1;
    let _ = write!(
        s,
        ": {} vs {}\n\n\
         | | pairs | {} earlier | tied | {} later | p Wilcoxon (paired) | p log-rank | mean, never = {n1} |\n\
         |---|---|---|---|---|---|---|---|\n",
        d.a, d.b, d.a, d.a
    );
    let (pairs, e, t, l, wx) = d.paired.map_or(
        ("0".into(), "—".into(), "—".into(), "—".into(), "—".into()),
        |p| {
            (
                p.pairs.to_string(),
                p.earlier.to_string(),
                p.tied.to_string(),
                p.later.to_string(),
                p_text(Some(p.wilcoxon.p_value), p.wilcoxon.earlier),
            )
        },
    );
    let lr = d
        .logrank
        .map_or("—".into(), |l| p_text(Some(l.p_value), l.earlier));
    let means = match (d.a_censored_mean, d.b_censored_mean) {
        (Some(a), Some(b)) => format!("{a:.2} vs {b:.2}"),
        _ => "—".into(),
    };
    let _ = writeln!(
        s,
        "| {} vs {} | {pairs} | {e} | {t} | {l} | {wx} | {lr} | {means} |",
        d.a, d.b
    );
    let _ = writeln!(
        s,
        "\nOne pair per ({unit}): the two rows' sessions with the same {unit}; earlier/tied/later count the pairs by which of the two \
         first succeeded earlier (both never: tied). Wilcoxon signed-rank on the paired \
         differences (never = {n1}, tied pairs dropped, tie-corrected normal approximation) \
         and log-rank on the two rows' sessions (never censored after episode \
         {episodes}), both two-sided; the direction is {}'s. Printed whatever it shows.",
        d.a
    );
}

/// Runs a whole table; writes `table1.md`/`table2.md`, `rows.json` and plots into `out`.
pub fn run_table(cfg: &ExperimentConfig, table: Table) -> Result<String> {
    let started = Instant::now();
    std::fs::create_dir_all(&cfg.out).with_context(|| format!("creating {}", cfg.out.display()))?;
    let episodes = cfg.session.episodes;
    let needed: Vec<f64> = match table {
        Table::Table1 => vec![-0.6, -0.3, 0.0, 0.3, 0.6],
        Table::Table2 => vec![-0.6, -0.3, 0.3, 0.6],
    };
    let sources = sources_for(cfg, &needed)?;
    let source_wall = started.elapsed().as_secs_f64();
    let pick = |phis: &[f64]| -> Vec<LoadedSource> {
        phis.iter()
            .filter_map(|p| sources.get(&phi_key(*p)).cloned())
            .collect()
    };

    // Every setting of the table — the baseline on every target, then each row's (method,
    // source set, target) — planned first and run as one pool of sessions.
    let groups: Vec<(usize, Vec<Vec<f64>>, Vec<Method>)> = match table {
        Table::Table1 => table1_source_sets()
            .into_iter()
            .map(|(k, sets)| (k, sets, vec![Method::Transam]))
            .collect(),
        Table::Table2 => vec![(
            2,
            table2_source_sets(),
            vec![Method::Transam, Method::NoAux, Method::MeanAgg],
        )],
    };
    let set_sources: Vec<Vec<Vec<LoadedSource>>> = groups
        .iter()
        .map(|(_, sets, _)| sets.iter().map(|set| pick(set)).collect())
        .collect();
    let mut settings: Vec<Setting<'_>> = Setting::baseline_on_every_target();
    // (row name, K, method, indices into `settings`)
    let mut row_plans: Vec<(String, usize, Method, Vec<usize>)> = Vec::new();
    for ((k, sets, methods), sources) in groups.iter().zip(&set_sources) {
        for &method in methods {
            let mut members = Vec::new();
            for (set, set_sources) in sets.iter().zip(sources) {
                for &target in PHIS
                    .iter()
                    .filter(|t| !set.iter().any(|s| (s - *t).abs() < 1e-9))
                {
                    members.push(settings.len());
                    settings.push(Setting {
                        method,
                        sources: set_sources,
                        source_phis: set,
                        target,
                    });
                }
            }
            let name = match (table, method) {
                (Table::Table1, _) => format!("TRANS-AM (K = {k})"),
                (Table::Table2, Method::Transam) => "TRANS-AM (K = 2)".into(),
                (Table::Table2, Method::NoAux) => "w/o aux".into(),
                (Table::Table2, _) => "w/o adaptive agg.".into(),
            };
            row_plans.push((name, *k, method, members));
        }
    }
    let specs: Vec<RunSpec<'_>> = settings.iter().map(|st| st.spec(cfg)).collect();
    let label = match table {
        Table::Table1 => "table1",
        Table::Table2 => "table2",
    };
    let progress = Progress::new((specs.len() * cfg.seeds * episodes) as u64, label);
    let results = run_many(&specs, &progress)?;
    progress.finish();
    let mut session_time = Timing::default();
    for (setting, rs) in settings.iter().zip(&results) {
        setting.write(cfg, rs)?;
        for r in rs {
            session_time.plan_s += r.timing.plan_s;
            session_time.train_s += r.timing.train_s;
            session_time.env_s += r.timing.env_s;
        }
    }

    let baseline: BTreeMap<String, &[SessionResult]> = PHIS
        .iter()
        .zip(&results)
        .map(|(&t, rs)| (phi_key(t), rs.as_slice()))
        .collect();
    let baseline_on = |targets: &[f64]| -> Vec<&SessionResult> {
        let mut seen: Vec<String> = Vec::new();
        let mut out = Vec::new();
        for &t in targets {
            let key = phi_key(t);
            if !seen.contains(&key) {
                if let Some(rs) = baseline.get(&key) {
                    out.extend(rs.iter());
                }
                seen.push(key);
            }
        }
        out
    };

    // Every session with its setting's (source set, target), for the paired tests.
    let keys: Vec<(String, String)> = settings
        .iter()
        .map(|st| (phis_key(st.source_phis), phi_key(st.target)))
        .collect();
    let tagged = |i: usize| -> Vec<Tagged<'_>> {
        results[i]
            .iter()
            .map(|result| Tagged {
                set: &keys[i].0,
                target: &keys[i].1,
                result,
            })
            .collect()
    };
    let baseline_tagged: Vec<Tagged<'_>> = (0..PHIS.len()).flat_map(tagged).collect();
    let mut row_tagged: Vec<(String, Method, Vec<Tagged<'_>>)> = Vec::new();

    let mut rows = Vec::new();
    let all_base: Vec<&SessionResult> = baseline.values().flat_map(|rs| rs.iter()).collect();
    rows.push(row_from(
        "Baseline",
        Method::Scratch,
        0,
        &all_base,
        None,
        episodes,
    ));
    let mut weight_plots: Vec<WeightPoint> = Vec::new();
    let mut curves = vec![Curve {
        label: "baseline".into(),
        points: zip(&rows[0].curves.return_mean, &rows[0].curves.return_se),
    }];
    for (name, k, method, members) in &row_plans {
        let mut refs: Vec<&SessionResult> = Vec::new();
        let mut targets_used = Vec::new();
        for &i in members {
            let setting = &settings[i];
            if *k == 2 && *method == Method::Transam {
                let labels = row_labels(setting.sources.iter().map(LoadedSource::label));
                let (mean, se) = row_weights_over(&results[i], labels.len(), &compliant_dims());
                weight_plots.push(WeightPoint {
                    set: phis_key(setting.source_phis),
                    target: setting.target,
                    labels,
                    mean,
                    se,
                });
            }
            targets_used.push(setting.target);
            refs.extend(results[i].iter());
        }
        let base = baseline_on(&targets_used);
        let members_tagged: Vec<Tagged<'_>> = members.iter().flat_map(|&i| tagged(i)).collect();
        let paired = paired_with_baseline(&members_tagged, &baseline_tagged, episodes);
        row_tagged.push((name.clone(), *method, members_tagged));
        let row = row_from(name, *method, *k, &refs, Some((&base, &paired)), episodes);
        curves.push(Curve {
            label: name.clone(),
            points: zip(&row.curves.return_mean, &row.curves.return_se),
        });
        rows.push(row);
    }

    let (file, title) = match table {
        Table::Table1 => (
            "table1",
            "Table I — results of simulation experiments (our simulator)",
        ),
        Table::Table2 => ("table2", "Table II — ablation study, K = 2 (our simulator)"),
    };
    plots::return_curves(
        &cfg.out.join(format!("{file}-returns.svg")),
        "Episodic return (Fig. 4 style)",
        &curves,
    )?;
    row_plots(&cfg.out, file, &rows)?;
    // Table II's pre-registered decisive comparison: TRANS-AM against the fixed mean.
    let decisive = match table {
        Table::Table1 => None,
        Table::Table2 => {
            let find = |m: Method| row_tagged.iter().find(|(_, method, _)| *method == m);
            match (find(Method::Transam), find(Method::MeanAgg)) {
                (Some((a_name, _, a)), Some((b_name, _, b))) => {
                    Some(decisive((a_name, a), (b_name, b), episodes))
                }
                _ => None,
            }
        }
    };
    // Fig. 5: per K=2 source set, each row's weight against the target φ.
    let mut by_set: BTreeMap<&str, Vec<_>> = BTreeMap::new();
    for point in &weight_plots {
        by_set.entry(point.set.as_str()).or_default().push(point);
    }
    for (key, points) in &by_set {
        let labels = points.first().map(|p| p.labels.clone()).unwrap_or_default();
        let series: Vec<Curve3> = labels
            .iter()
            .enumerate()
            .map(|(i, label)| Curve3 {
                label: label.clone(),
                color: (i + 1 == labels.len()).then_some(AUX_COLOR),
                // Fig. 5's reference: source rows start at the plain mean 1/K, the
                // auxiliary row at --aux-init.
                start: Some(if i + 1 == labels.len() {
                    f64::from(cfg.session.aux_init)
                } else {
                    1.0 / (labels.len() - 1).max(1) as f64
                }),
                points: points
                    .iter()
                    .map(|p| (p.target, p.mean[i], p.se[i]))
                    .collect(),
            })
            .collect();
        plots::weights_vs_target(
            &cfg.out.join(format!("{file}-weights-{key}.svg")),
            &format!("Fig. 5: weights over gripper and peg dims, sources {key} (dashed: start)"),
            &series,
        )?;
    }
    let wall = started.elapsed().as_secs_f64();
    let md = markdown(title, &rows, decisive.as_ref(), episodes);
    std::fs::write(cfg.out.join(format!("{file}.md")), &md)?;
    std::fs::write(
        cfg.out.join(format!("{file}-rows.json")),
        serde_json::to_vec_pretty(&rows)?,
    )?;
    if let Some(d) = &decisive {
        std::fs::write(
            cfg.out.join(format!("{file}-decisive.json")),
            serde_json::to_vec_pretty(d)?,
        )?;
    }
    std::fs::write(
        cfg.out.join(format!("{file}-wall-seconds.txt")),
        format!("{wall:.1}\n"),
    )?;
    std::fs::write(
        cfg.out.join(format!("{file}-timing.json")),
        serde_json::to_vec_pretty(&time_split(wall, source_wall, &session_time))?,
    )?;
    Ok(md)
}

/// The plots every study draws of its rows: `{prefix}-success.svg` (success by episode) and
/// `{prefix}-model-error.svg` (prequential model error), one curve per row.
pub(crate) fn row_plots(out: &Path, prefix: &str, rows: &[Row]) -> Result<()> {
    plots::success_curves(
        &out.join(format!("{prefix}-success.svg")),
        "Success by episode (Kaplan–Meier; never censored after the last episode)",
        &rows
            .iter()
            .map(|r| StepCurve {
                label: r.name.clone(),
                values: r.curves.success_curve.clone(),
            })
            .collect::<Vec<_>>(),
    )?;
    plots::model_error_curves(
        &out.join(format!("{prefix}-model-error.svg")),
        "Prequential one-step model error (model of episodes 1..e−1 on episode e)",
        &rows
            .iter()
            .map(|r| GapCurve {
                label: r.name.clone(),
                points: r
                    .curves
                    .model_error_mean
                    .iter()
                    .zip(&r.curves.model_error_se)
                    .map(|(m, s)| m.zip(*s))
                    .collect(),
            })
            .collect::<Vec<_>>(),
    )
}

/// One point per row of a Fig. 5 plot: the K = 2 sessions of one source set on one target,
/// each row's weight averaged over the compliant dimensions.
struct WeightPoint {
    set: String,
    target: f64,
    labels: Vec<String>,
    mean: Vec<f64>,
    se: Vec<f64>,
}

/// The state dimensions of the bodies behind the springs (gripper, peg): the ones contact
/// changes. The wrist is kinematic — it follows the commanded velocity identically in every
/// instance — so its weights are unidentifiable and stay near their initial value; averaging
/// them in would only dilute Fig. 5.
fn compliant_dims() -> Vec<usize> {
    transam_sim::STATE_NAMES
        .iter()
        .enumerate()
        .filter(|(_, name)| !name.starts_with("wrist"))
        .map(|(i, _)| i)
        .collect()
}

/// Where a table's time went. Session times are summed over sessions that ran in
/// parallel (so they add up to about `threads × wall`); sessions restored complete from
/// their checkpoints count zero.
fn time_split(wall_s: f64, source_wall_s: f64, t: &Timing) -> serde_json::Value {
    let total = t.plan_s + t.train_s + t.env_s;
    let share = |x: f64| if total > 0.0 { x / total } else { 0.0 };
    serde_json::json!({
        "wall_s": wall_s,
        "source_training_wall_s": source_wall_s,
        "sessions_wall_s": wall_s - source_wall_s,
        "session_thread_s": { "plan": t.plan_s, "train": t.train_s, "env": t.env_s },
        "session_share": { "plan": share(t.plan_s), "train": share(t.train_s), "env": share(t.env_s) },
    })
}

fn zip(a: &[f64], b: &[f64]) -> Vec<(f64, f64)> {
    a.iter().copied().zip(b.iter().copied()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(seed: u64, first_success: Option<usize>) -> SessionResult {
        SessionResult {
            seed,
            method: Method::Transam,
            episodes: Vec::new(),
            first_success,
            weights: Vec::new(),
            weight_rows: 0,
            weight_cols: 0,
            timing: Timing::default(),
        }
    }

    fn tag<'a>(set: &'a str, target: &'a str, result: &'a SessionResult) -> Tagged<'a> {
        Tagged {
            set,
            target,
            result,
        }
    }

    #[test]
    fn pairs_average_a_rows_source_sets_per_target_and_seed() {
        let n = 20;
        let (b0, b1, b2) = (session(0, Some(5)), session(1, None), session(0, Some(9)));
        let baseline = [
            tag("none", "p00", &b0),
            tag("none", "p00", &b1),
            tag("none", "p03", &b2),
        ];
        // Two source sets on p00 (seeds 0, 1), one on p03, and a target without a baseline.
        let rs = [
            session(0, Some(3)),
            session(0, Some(4)),
            session(1, Some(8)),
            session(1, None),
            session(0, Some(9)),
            session(0, Some(2)),
        ];
        let row = [
            tag("a", "p00", &rs[0]),
            tag("b", "p00", &rs[1]),
            tag("a", "p00", &rs[2]),
            tag("b", "p00", &rs[3]),
            tag("a", "p03", &rs[4]),
            tag("a", "p09", &rs[5]),
        ];
        // (p00, 0): (3 + 4)/2 − 5; (p00, 1): (8 + 21)/2 − 21; (p03, 0): 9 − 9.
        let d = paired_with_baseline(&row, &baseline, n);
        assert_eq!(d, vec![-1.5, -6.5, 0.0]);
        let p = Paired::of(&d).unwrap();
        assert_eq!((p.pairs, p.earlier, p.tied, p.later), (3, 2, 1, 0));
        assert_eq!((p.wilcoxon.nonzero, p.wilcoxon.zeros), (2, 1));
        assert_eq!(p.wilcoxon.earlier, Some(true));
        assert!(Paired::of(&[]).is_none());
    }

    #[test]
    fn decisive_pairs_on_set_target_and_seed() {
        let n = 20;
        let a: Vec<SessionResult> = [Some(3), None, Some(7), Some(4)]
            .iter()
            .enumerate()
            .map(|(i, &f)| session(i as u64 % 2, f))
            .collect();
        let b: Vec<SessionResult> = [Some(5), None, Some(6), Some(4)]
            .iter()
            .enumerate()
            .map(|(i, &f)| session(i as u64 % 2, f))
            .collect();
        let sets = ["x", "x", "y", "y"];
        let ta: Vec<Tagged<'_>> = a.iter().zip(sets).map(|(r, s)| tag(s, "p00", r)).collect();
        // B's sessions in another order: pairing goes by key, not position.
        let tb: Vec<Tagged<'_>> = b
            .iter()
            .zip(sets)
            .rev()
            .map(|(r, s)| tag(s, "p00", r))
            .collect();
        let d = decisive(("A", &ta), ("B", &tb), n);
        let p = d.paired.unwrap();
        // 3 − 5 earlier, never/never tied, 7 − 6 later, 4 − 4 tied.
        assert_eq!((p.pairs, p.earlier, p.tied, p.later), (4, 1, 2, 1));
        assert_eq!(d.a_censored_mean, Some((3.0 + 21.0 + 7.0 + 4.0) / 4.0));
        assert_eq!(d.b_censored_mean, Some((5.0 + 21.0 + 6.0 + 4.0) / 4.0));
        assert!(d.logrank.is_some());
        let md = markdown("t", &[], Some(&d), n);
        assert!(
            md.contains("Pre-registered decisive comparison: A vs B"),
            "{md}"
        );
        assert!(md.contains("| A vs B | 4 | 1 | 2 | 1 |"), "{md}");
        assert!(md.contains("8.75 vs 9.00"), "{md}");
    }

    #[test]
    fn rows_written_before_the_paired_tests_still_read() {
        // A row of docs/results/table2-10seeds-aux1/table2-rows.json (returns shortened).
        let old = r#"{"name": "TRANS-AM (K = 2)", "method": "transam", "k": 2, "sessions": 150,
            "first_success_mean": 6.008264462809917, "first_success_sd": 3.7538777012768088,
            "never": 29, "success_rate": [[5, 0.46], [10, 0.6866666666666666]],
            "p_value": 0.0014848224333363974, "earlier_than_baseline": true,
            "return_mean": [-104.5, -37.9], "return_se": [2.67, 0.98]}"#;
        let row: Row = serde_json::from_str(old).unwrap();
        assert_eq!(row.success.never, 29);
        assert!(row.success.first_success_se.is_none() && row.paired_vs_baseline.is_none());
        assert!(row.curves.success_curve.is_empty() && row.curves.model_error_mean.is_empty());
        // And the new fields round-trip.
        let results = [session(0, Some(2)), session(1, None), session(2, Some(4))];
        let refs: Vec<&SessionResult> = results.iter().collect();
        let mut new = row_from(
            "r",
            Method::Transam,
            2,
            &refs,
            Some((&refs, &[0.0, 1.0])),
            5,
        );
        // Sessions without episodes have NaN returns (JSON null); not what is under test.
        new.curves.return_mean.clear();
        new.curves.return_se.clear();
        assert_eq!(new.curves.success_curve.len(), 5);
        assert_eq!(
            new.success.first_success_se,
            Some((2f64).sqrt() / (2f64).sqrt())
        );
        let back: Row = serde_json::from_str(&serde_json::to_string(&new).unwrap()).unwrap();
        assert_eq!(back.paired_vs_baseline, new.paired_vs_baseline);
        assert_eq!(back.logrank_vs_baseline, new.logrank_vs_baseline);
        // The same samples: no evidence, no direction.
        assert_eq!(new.earlier_than_baseline, None);
        let md = markdown("t", &[new], None, 5);
        assert!(md.contains("| r | 3.00 ± 1.00 | 1.41 |"), "{md}");
    }
}
