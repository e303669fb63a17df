//! Results of one setting on disk: per-episode and per-session CSV, a JSON summary, and
//! the plots (return curve, learned weights, success by episode, prequential model error).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::mbrl::{Method, SessionResult};
use crate::plots::{self, AUX_COLOR, Curve, Curve3};
use crate::sources::{LoadedSource, row_labels};
use crate::stats;

/// Episodes at which the success rate is reported (docs/reference.md "Evaluation protocol").
pub const SUCCESS_RATE_AT: [usize; 4] = [5, 10, 15, 20];

/// A source as it appears in reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SourceInfo {
    pub label: String,
    pub phi: f64,
    pub digest: String,
}

impl SourceInfo {
    /// How `source` appears in reports.
    pub fn of(source: &LoadedSource) -> SourceInfo {
        SourceInfo {
            label: source.label(),
            phi: source.metadata().env.phi,
            digest: source.digest.clone(),
        }
    }
}

/// First-success statistics over a set of sessions (a setting's, or a table row's),
/// flattened into the records that carry them like [`EpisodeCurves`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FirstSuccessStats {
    /// Mean and sample standard deviation of first success over the sessions that succeeded.
    pub first_success_mean: Option<f64>,
    pub first_success_sd: Option<f64>,
    /// Standard error of that mean (`sd / √succeeded`): the paper's "±".
    #[serde(default)]
    pub first_success_se: Option<f64>,
    /// Sessions that never succeeded.
    pub never: usize,
    /// (e, fraction of sessions whose first success is ≤ e), e in [`SUCCESS_RATE_AT`] up
    /// to `episodes`.
    pub success_rate: Vec<(usize, f64)>,
}

impl FirstSuccessStats {
    /// The statistics of sessions whose first successes are `firsts` over `episodes`.
    pub fn of(firsts: &[Option<usize>], episodes: usize) -> FirstSuccessStats {
        let fs = stats::first_success_summary(firsts);
        FirstSuccessStats {
            first_success_mean: fs.mean,
            first_success_sd: fs.sd,
            first_success_se: fs.se,
            never: fs.never,
            success_rate: SUCCESS_RATE_AT
                .iter()
                .filter(|&&e| e <= episodes)
                .map(|&e| (e, stats::success_rate_up_to(firsts, e)))
                .collect(),
        }
    }

    /// "6.20 ± 1.10" (mean ± sample s.d. over sessions that succeeded) or "—".
    pub fn mean_sd_text(&self) -> String {
        match (self.first_success_mean, self.first_success_sd) {
            (Some(m), Some(s)) => format!("{m:.2} ± {s:.2}"),
            _ => "—".into(),
        }
    }
}

/// Per-episode curves over a set of sessions (a setting's, or a table row's). Flattened
/// into the records that carry them, so their JSON keeps the fields at the top level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeCurves {
    /// Success by episode e = 1..=episodes (Kaplan–Meier, a session that never succeeded
    /// censored after the last episode; here the fraction with first success ≤ e).
    #[serde(default)]
    pub success_curve: Vec<f64>,
    /// Per episode: mean and standard error of the episodic return over sessions.
    pub return_mean: Vec<f64>,
    pub return_se: Vec<f64>,
    /// Per episode: mean and standard error over sessions of the prequential model error
    /// (one-step MSE, state units², of the model the episode was planned with, on that
    /// episode's own transitions; `None` where no session recorded one).
    #[serde(default)]
    pub model_error_mean: Vec<Option<f64>>,
    #[serde(default)]
    pub model_error_se: Vec<Option<f64>>,
}

impl EpisodeCurves {
    /// The curves of `results` (whose first successes are `firsts`) over `episodes`.
    pub fn of<'a>(
        results: impl Iterator<Item = &'a SessionResult> + Clone,
        firsts: &[Option<usize>],
        episodes: usize,
    ) -> EpisodeCurves {
        let (return_mean, return_se) = return_curve(results.clone(), episodes);
        let (model_error_mean, model_error_se) = model_error_curve(results, episodes);
        EpisodeCurves {
            success_curve: stats::success_curve(firsts, episodes),
            return_mean,
            return_se,
            model_error_mean,
            model_error_se,
        }
    }
}

/// Safety stops over the planned episodes of a set of sessions (a setting's, or a table
/// row's), and the prequential foresight of them ([`crate::mbrl::records::StopForesight`]).
/// Counts only episodes that recorded a foresight (every planned episode of results
/// written since it was recorded), so older results give zeros. Flattened into the
/// records that carry it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StopStats {
    /// Planned episodes (the random ones are not).
    #[serde(default)]
    pub planned_episodes: usize,
    /// Of those, the ones that ended in a safety stop.
    #[serde(default)]
    pub safety_stops: usize,
    /// Safety stops on which at least one member predicted a stop, one step ahead.
    #[serde(default)]
    pub stops_foreseen: usize,
    /// Mean over safety stops of the share of members that predicted it.
    #[serde(default)]
    pub stop_member_share: Option<f64>,
    /// Share of the member predictions on the other transitions that predicted a stop.
    #[serde(default)]
    pub false_stop_share: Option<f64>,
    /// Safety stops that at least one member's rollout of the episode's own actions
    /// foresaw from 2 and 3 steps before, out of the stops with that many steps.
    #[serde(default)]
    pub stops_foreseen_ahead: [usize; 2],
    #[serde(default)]
    pub stops_with_lead: [usize; 2],
}

impl StopStats {
    pub fn of<'a>(results: impl Iterator<Item = &'a SessionResult>) -> StopStats {
        let mut st = StopStats::default();
        let (mut share_sum, mut false_stops, mut other) = (0.0, 0u64, 0u64);
        for f in results.flat_map(|r| r.episodes.iter().filter_map(|e| e.foresight)) {
            st.planned_episodes += 1;
            false_stops += u64::from(f.false_stops);
            other += u64::from(f.other_predictions);
            if let Some(k) = f.stop_members {
                st.safety_stops += 1;
                st.stops_foreseen += usize::from(k > 0);
                share_sum += f64::from(k) / f64::from(f.members.max(1));
                for (i, ahead) in f.stop_members_ahead.iter().enumerate() {
                    if let Some(k) = ahead {
                        st.stops_with_lead[i] += 1;
                        st.stops_foreseen_ahead[i] += usize::from(*k > 0);
                    }
                }
            }
        }
        st.stop_member_share = (st.safety_stops > 0).then(|| share_sum / st.safety_stops as f64);
        st.false_stop_share = (other > 0).then(|| false_stops as f64 / other as f64);
        st
    }

    /// Share of the planned episodes that ended in a safety stop.
    pub fn stop_share(&self) -> Option<f64> {
        (self.planned_episodes > 0).then(|| self.safety_stops as f64 / self.planned_episodes as f64)
    }
}

/// Aggregate statistics of the sessions of one setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub method: Method,
    pub driver: String,
    pub target_phi: f64,
    pub sources: Vec<SourceInfo>,
    pub sessions: usize,
    pub episodes: usize,
    /// Session seeds, in order.
    pub seeds: Vec<u64>,
    /// First-success episode of each session (`None`: never succeeded).
    pub first_success: Vec<Option<usize>>,
    /// The first-success statistics of those sessions.
    #[serde(flatten)]
    pub success: FirstSuccessStats,
    /// Success, return and model error by episode.
    #[serde(flatten)]
    pub curves: EpisodeCurves,
    /// Safety stops and their prequential foresight.
    #[serde(flatten)]
    pub stops: StopStats,
    /// Labels of the rows of θ_agg ([`crate::sources::row_labels`]).
    pub weight_rows: Vec<String>,
    pub weight_cols: usize,
    /// θ_agg averaged over sessions, row-major.
    pub weights_mean: Vec<f64>,
    /// Per row: the row's mean over state dimensions, mean and s.e. over sessions.
    pub row_weight_mean: Vec<f64>,
    pub row_weight_se: Vec<f64>,
}

impl Summary {
    pub fn new(
        method: Method,
        driver: &str,
        target_phi: f64,
        sources: Vec<SourceInfo>,
        results: &[SessionResult],
    ) -> Summary {
        let episodes = results.iter().map(|r| r.episodes.len()).max().unwrap_or(0);
        let first_success: Vec<Option<usize>> = results.iter().map(|r| r.first_success).collect();
        let success = FirstSuccessStats::of(&first_success, episodes);
        let curves = EpisodeCurves::of(results.iter(), &first_success, episodes);
        let weight_rows = row_labels(sources.iter().map(|s| s.label.clone()));
        let cols = results.first().map_or(0, |r| r.weight_cols);
        let rows = weight_rows.len();
        let mut weights_mean = vec![0.0; rows * cols];
        for r in results {
            for (m, w) in weights_mean.iter_mut().zip(&r.weights) {
                *m += f64::from(*w) / results.len() as f64;
            }
        }
        let all_dims: Vec<usize> = (0..cols).collect();
        let (row_weight_mean, row_weight_se) = row_weights_over(results, rows, &all_dims);
        Summary {
            method,
            driver: driver.to_string(),
            target_phi,
            sources,
            sessions: results.len(),
            episodes,
            seeds: results.iter().map(|r| r.seed).collect(),
            first_success,
            success,
            curves,
            stops: StopStats::of(results.iter()),
            weight_rows,
            weight_cols: cols,
            weights_mean,
            row_weight_mean,
            row_weight_se,
        }
    }
}

/// Per episode (0-based up to `episodes`): mean and standard error of the prequential model
/// error over the sessions that recorded one for that episode (`None` where none did; the
/// standard error of a single value is 0).
fn model_error_curve<'a>(
    results: impl Iterator<Item = &'a SessionResult> + Clone,
    episodes: usize,
) -> (Vec<Option<f64>>, Vec<Option<f64>>) {
    (0..episodes)
        .map(|e| {
            let errs: Vec<f64> = results
                .clone()
                .filter_map(|r| r.episodes.get(e).and_then(|x| x.model_error))
                .filter(|x| x.is_finite())
                .collect();
            (stats::mean(&errs), stats::std_err(&errs))
        })
        .unzip()
}

/// Per row of θ_agg (`rows` of them): each session's mean weight over the state dimensions
/// `dims`, then the mean and standard error of that over sessions.
pub fn row_weights_over(
    results: &[SessionResult],
    rows: usize,
    dims: &[usize],
) -> (Vec<f64>, Vec<f64>) {
    mean_and_se_per(rows, |row| {
        results
            .iter()
            .filter_map(|r| {
                let weights = r
                    .weights
                    .get(row * r.weight_cols..(row + 1) * r.weight_cols)?;
                let sum: f64 = dims
                    .iter()
                    .filter_map(|&d| weights.get(d))
                    .map(|&w| f64::from(w))
                    .sum();
                Some(sum / dims.len().max(1) as f64)
            })
            .collect()
    })
}

/// For each index `0..n`: the mean (NaN without values) and the standard error (0 with
/// fewer than two) of `values_at(index)`.
fn mean_and_se_per(n: usize, mut values_at: impl FnMut(usize) -> Vec<f64>) -> (Vec<f64>, Vec<f64>) {
    (0..n)
        .map(|i| {
            let values = values_at(i);
            let mean = stats::mean(&values).unwrap_or(f64::NAN);
            (mean, stats::std_err(&values).unwrap_or(0.0))
        })
        .unzip()
}

/// Per episode (0-based up to `episodes`): mean and standard error of the episodic return
/// over the sessions that have that episode.
fn return_curve<'a>(
    results: impl Iterator<Item = &'a SessionResult> + Clone,
    episodes: usize,
) -> (Vec<f64>, Vec<f64>) {
    mean_and_se_per(episodes, |e| {
        results
            .clone()
            .filter_map(|r| r.episodes.get(e).map(|x| x.ret))
            .collect()
    })
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Writes `episodes.csv`, `sessions.csv`, `sessions.json`, `summary.json`, `returns.svg`
/// and `weights.svg` into `dir`. `episodes.csv`'s `model_error` is the prequential one-step
/// MSE; `stop_foreseen` the share of members that predicted the episode's safety stop and
/// `false_stops` the share of the other transitions' member predictions that predicted one
/// ([`crate::mbrl::records::StopForesight`]); `near_limit_rows`, `near_limit_predicted` and
/// `near_limit_error` the transitions near a safety limit, those of them the model also
/// predicted near one, and the prequential MSE on them ([`crate::mbrl::records::NearLimitError`]);
/// `reward_optimism` and `near_limit_optimism` the mean reward of the prediction less that
/// of the truth, over the episode and near the limits; `contact_*` and `entry_optimism` the
/// same on the steps in contact and entering it ([`crate::mbrl::ContactError`]); each empty
/// when the episode has none.
pub fn write_outputs(dir: &Path, summary: &Summary, results: &[SessionResult]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut episodes = String::from(
        "seed,episode,return,success,steps,termination,train_loss,model_error,stop_foreseen,false_stops,near_limit_rows,near_limit_predicted,near_limit_error,reward_optimism,near_limit_optimism,contact_rows,contact_entries,contact_error,contact_optimism,entry_optimism\n",
    );
    for r in results {
        for e in &r.episodes {
            let term = serde_json::to_value(&e.termination)?;
            let term = match term.get("reason").and_then(|v| v.as_str()) {
                Some(reason) => format!("safety: {reason}"),
                None => term
                    .get("kind")
                    .and_then(|v| v.as_str())
                    .unwrap_or("")
                    .to_string(),
            };
            writeln!(
                episodes,
                "{},{},{:.6},{},{},{},{:.6e},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                r.seed,
                e.episode,
                e.ret,
                e.success,
                e.steps,
                csv_field(&term),
                e.train_loss,
                e.model_error.map_or(String::new(), |m| format!("{m:.6e}")),
                e.foresight
                    .and_then(|f| f
                        .stop_members
                        .map(|k| format!("{:.3}", f64::from(k) / f64::from(f.members.max(1)))))
                    .unwrap_or_default(),
                e.foresight
                    .filter(|f| f.other_predictions > 0)
                    .map(|f| format!(
                        "{:.4}",
                        f64::from(f.false_stops) / f64::from(f.other_predictions)
                    ))
                    .unwrap_or_default(),
                e.near_limit.map(|n| n.rows.to_string()).unwrap_or_default(),
                e.near_limit
                    .map(|n| n.predicted_near.to_string())
                    .unwrap_or_default(),
                e.near_limit
                    .and_then(|n| n.model_error)
                    .map_or(String::new(), |m| format!("{m:.6e}")),
                e.reward_optimism
                    .map_or(String::new(), |m| format!("{m:.6e}")),
                e.near_limit
                    .and_then(|n| n.reward_optimism)
                    .map_or(String::new(), |m| format!("{m:.6e}")),
                e.contact.map(|c| c.rows.to_string()).unwrap_or_default(),
                e.contact.map(|c| c.entries.to_string()).unwrap_or_default(),
                e.contact
                    .and_then(|c| c.model_error)
                    .map_or(String::new(), |m| format!("{m:.6e}")),
                e.contact
                    .and_then(|c| c.reward_optimism)
                    .map_or(String::new(), |m| format!("{m:.6e}")),
                e.contact
                    .and_then(|c| c.entry_optimism)
                    .map_or(String::new(), |m| format!("{m:.6e}")),
            )?;
        }
    }
    write(dir, "episodes.csv", episodes.as_bytes())?;

    let mut sessions = String::from("seed,first_success");
    for (e, _) in &summary.success.success_rate {
        write!(sessions, ",success_up_to_{e}")?;
    }
    sessions.push('\n');
    for r in results {
        write!(
            sessions,
            "{},{}",
            r.seed,
            r.first_success.map_or(String::new(), |f| f.to_string())
        )?;
        for (e, _) in &summary.success.success_rate {
            write!(
                sessions,
                ",{}",
                r.first_success.is_some_and(|f| f <= *e) as u8
            )?;
        }
        sessions.push('\n');
    }
    write(dir, "sessions.csv", sessions.as_bytes())?;
    write(dir, "sessions.json", &serde_json::to_vec_pretty(results)?)?;
    write(dir, "summary.json", &serde_json::to_vec_pretty(summary)?)?;

    let title = format!(
        "{} on {} φ={:+.2} ({} sessions)",
        summary.method.name(),
        summary.driver,
        summary.target_phi,
        summary.sessions
    );
    plots::return_curves(
        &dir.join("returns.svg"),
        &title,
        &[Curve {
            label: summary.method.name().to_string(),
            points: summary
                .curves
                .return_mean
                .iter()
                .copied()
                .zip(summary.curves.return_se.iter().copied())
                .collect(),
        }],
    )?;
    let rows: Vec<Curve3> = summary
        .weight_rows
        .iter()
        .enumerate()
        .map(|(i, label)| Curve3 {
            label: label.clone(),
            color: (i + 1 == summary.weight_rows.len()).then_some(AUX_COLOR),
            points: vec![(
                summary.target_phi,
                summary.row_weight_mean[i],
                summary.row_weight_se[i],
            )],
            start: None,
        })
        .collect();
    plots::weights_vs_target(
        &dir.join("weights.svg"),
        &format!("learned θ_agg — {title}"),
        &rows,
    )?;
    Ok(())
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> Result<()> {
    let path = dir.join(name);
    std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))
}
