//! A table's rows: each row's first-success statistics and its tests against the
//! baseline (Mann–Whitney, Wilcoxon paired on (target, seed), log-rank), and Table II's
//! decisive comparison.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::experiment::report::{EpisodeCurves, FirstSuccessStats, StopStats};
use crate::mbrl::{Method, SessionResult};
use crate::stats;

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
/// A − B (`stats::wilcoxon_of_differences`: zero differences dropped, tie-corrected normal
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
    pub(super) fn of(differences: &[f64]) -> Option<Paired> {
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
