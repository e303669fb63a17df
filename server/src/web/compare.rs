//! The target page's comparison of methods: per method, over its completed runs, the
//! fraction whose first success is ≤ e and the mean (± standard error) return of episode e,
//! for e = 1..N. Pure functions over run records; `svg` draws them.

use crate::runs::{Episode, METHODS, RunRecord};

/// Colour and dash pattern of a method, the same on every chart (Okabe–Ito colours, which
/// stay apart for colour-blind readers; dashes tell overlapping lines apart).
pub fn style(method: &str) -> (&'static str, &'static str) {
    match method {
        "transam" => ("#0072b2", ""),
        "no-aux" => ("#d55e00", "7 4"),
        "mean-agg" => ("#009e73", "2 3"),
        "scratch" => ("#555555", "10 3 2 3"),
        _ => ("#cc79a7", "4 2"),
    }
}

/// One method's completed runs at the target.
pub struct MethodRuns<'a> {
    pub method: &'a str,
    pub runs: Vec<&'a RunRecord>,
}

/// Completed runs grouped by method, in the order of [`METHODS`] (unknown methods after,
/// by name); methods without a completed run are left out.
pub fn by_method(all: &[RunRecord]) -> Vec<MethodRuns<'_>> {
    let mut names: Vec<&str> = all
        .iter()
        .filter(|r| r.status == "completed")
        .map(|r| r.method.as_str())
        .collect();
    names.sort_by_key(|m| {
        (
            METHODS.iter().position(|k| k == m).unwrap_or(METHODS.len()),
            *m,
        )
    });
    names.dedup();
    names
        .into_iter()
        .map(|method| MethodRuns {
            method,
            runs: all
                .iter()
                .filter(|r| r.status == "completed" && r.method == method)
                .collect(),
        })
        .collect()
}

/// The episode count N of the comparison: the most episodes any of the runs has.
pub fn episode_count(groups: &[MethodRuns<'_>]) -> u32 {
    groups
        .iter()
        .flat_map(|g| g.runs.iter())
        .map(|r| r.episodes.len() as u32)
        .max()
        .unwrap_or(0)
}

/// For e = 1..=n, the fraction of runs whose first success is ≤ e (a run that never
/// succeeded counts as not succeeded at every e). Empty for no runs.
pub fn success_by_episode(first_successes: &[Option<u32>], n: u32) -> Vec<f64> {
    if first_successes.is_empty() {
        return Vec::new();
    }
    let total = first_successes.len() as f64;
    (1..=n)
        .map(|e| {
            first_successes
                .iter()
                .filter(|f| f.is_some_and(|f| f <= e))
                .count() as f64
                / total
        })
        .collect()
}

/// The return of episode e over the runs that have it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeStat {
    pub mean: f64,
    /// Standard error of the mean (sample sd / √count); `None` for a single run.
    pub se: Option<f64>,
    pub count: usize,
}

/// For e = 1..=n, the mean return of episode e over the runs (each a list of episodes) that
/// recorded it (`None` where none did).
pub fn mean_return_by_episode(runs: &[&[Episode]], n: u32) -> Vec<Option<EpisodeStat>> {
    (1..=n)
        .map(|e| {
            let v: Vec<f64> = runs
                .iter()
                .filter_map(|eps| eps.iter().find(|x| x.index == e))
                .map(|x| x.ep_return)
                .collect();
            if v.is_empty() {
                return None;
            }
            let count = v.len();
            let mean = v.iter().sum::<f64>() / count as f64;
            let se = (count > 1).then(|| {
                let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (count as f64 - 1.0);
                (var / count as f64).sqrt()
            });
            Some(EpisodeStat { mean, se, count })
        })
        .collect()
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    #[test]
    fn success_fraction_counts_never_as_not_succeeded() {
        let f = success_by_episode(&[Some(2), Some(4), None], 5);
        assert_eq!(f.len(), 5);
        assert_eq!(f[0], 0.0);
        assert!((f[1] - 1.0 / 3.0).abs() < 1e-12);
        assert!((f[2] - 1.0 / 3.0).abs() < 1e-12);
        assert!((f[3] - 2.0 / 3.0).abs() < 1e-12);
        assert!((f[4] - 2.0 / 3.0).abs() < 1e-12, "never stays out");
        assert!(success_by_episode(&[], 5).is_empty());
    }

    /// Unsuccessful episodes 1, 2, … with these returns (the charts' tests).
    pub(in crate::web) fn eps(returns: &[f64]) -> Vec<Episode> {
        returns
            .iter()
            .enumerate()
            .map(|(i, &r)| Episode {
                index: i as u32 + 1,
                ep_return: r,
                success: false,
                steps: 10,
            })
            .collect()
    }

    #[test]
    fn mean_return_over_the_runs_that_have_the_episode() {
        let (a, b) = (eps(&[-10.0, -4.0, -2.0]), eps(&[-20.0, -8.0]));
        let m = mean_return_by_episode(&[&a, &b], 4);
        let first = m[0].unwrap();
        assert_eq!((first.mean, first.count), (-15.0, 2));
        // sd of {-10, -20} is 7.07…, se = sd / √2 = 5.
        assert!((first.se.unwrap() - 5.0).abs() < 1e-12);
        assert_eq!(
            m[2],
            Some(EpisodeStat {
                mean: -2.0,
                se: None,
                count: 1
            })
        );
        assert_eq!(m[3], None);
    }

    #[test]
    fn styles_differ_per_method() {
        let mut colours: Vec<&str> = METHODS.iter().map(|m| style(m).0).collect();
        colours.sort_unstable();
        colours.dedup();
        assert_eq!(colours.len(), METHODS.len());
    }
}
