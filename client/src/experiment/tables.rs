//! The paper's simulation study (Tables I–II, Figs. 4–5) on our simulator.
//!
//! Protocol (SPEC §4–5): one source model per φ, trained once by MBRL from scratch and
//! cached; for every source set of a row, every target φ of the seven except the set's
//! own; `seeds` sessions per (source set, target); the scratch baseline on every target.
//! A row's first-success sample pools its sessions over source sets and targets. It is
//! compared with the baseline sessions on the same targets (each target once) by a
//! two-sided Mann–Whitney U test in which a session that never succeeded counts as
//! episode `episodes + 1` (ranked after every success).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::envs::{EnvChoice, EnvKind};
use crate::experiment::report::{
    SUCCESS_RATE_AT, SourceInfo, Summary, return_curve, row_weights_over, write_outputs,
};
use crate::experiment::run::{Progress, RunSpec, run_many};
use crate::mbrl::{Method, SessionConfig, SessionResult, Timing};
use crate::plots::{self, AUX_COLOR, Curve, Curve3};
use crate::sources::LoadedSource;
use crate::stats;
use crate::training::{SourceTraining, train_source_file};

/// The seven hole orientations.
pub const PHIS: [f64; 7] = transam_sim::PAPER_PHIS;

/// Source sets of Table I by K (SPEC §4, with the paper's two typos read as documented).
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Table {
    Table1,
    Table2,
}

/// Settings shared by every session of an experiment.
pub struct ExperimentConfig {
    pub table: Table,
    pub seeds: usize,
    pub session: SessionConfig,
    pub source_training: SourceTraining,
    pub out: PathBuf,
}

/// One row of a results table.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Row {
    pub name: String,
    pub method: Method,
    pub k: usize,
    pub sessions: usize,
    pub first_success_mean: Option<f64>,
    pub first_success_sd: Option<f64>,
    pub never: usize,
    pub success_rate: Vec<(usize, f64)>,
    /// Two-sided Mann–Whitney U p-value against the baseline on the same targets.
    pub p_value: Option<f64>,
    /// Which way the row differs from the baseline (Mann–Whitney's U below or above half).
    #[serde(default)]
    pub earlier_than_baseline: Option<bool>,
    pub return_mean: Vec<f64>,
    pub return_se: Vec<f64>,
}

fn phi_key(phi: f64) -> String {
    format!("{phi:+.1}")
        .replace('+', "p")
        .replace('-', "m")
        .replace('.', "")
}

fn phis_key(phis: &[f64]) -> String {
    phis.iter()
        .map(|&p| phi_key(p))
        .collect::<Vec<_>>()
        .join("_")
}

/// Trains (or reuses) the source model for `phi`; returns it loaded.
fn source_for(cfg: &ExperimentConfig, phi: f64) -> Result<LoadedSource> {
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
        train_source_file(
            &EnvChoice {
                kind: EnvKind::Sim,
                phi,
                cell: None,
            },
            &cfg.source_training,
            &path,
        )?;
    }
    LoadedSource::load(&path)
}

/// One (method, source set, target) setting: its sources and where its sessions are
/// cached (`out/runs/NAME/`).
struct Setting<'a> {
    method: Method,
    /// Shared by the set's targets (a model file is ~1 MB; one copy per set, not per setting).
    sources: &'a [LoadedSource],
    source_phis: &'a [f64],
    target: f64,
}

impl Setting<'_> {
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

    fn spec(&self, cfg: &ExperimentConfig) -> RunSpec<'_> {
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
        }
    }

    /// Writes the setting's summary, CSVs and plots.
    fn write(&self, cfg: &ExperimentConfig, results: &[SessionResult]) -> Result<()> {
        let infos = self.sources.iter().map(SourceInfo::of).collect();
        let summary = Summary::new(self.method, "sim", self.target, infos, results);
        write_outputs(&self.dir(cfg), &summary, results)
    }
}

fn censored(results: &[&SessionResult], episodes: usize) -> Vec<f64> {
    results
        .iter()
        .map(|r| r.first_success.unwrap_or(episodes + 1) as f64)
        .collect()
}

fn row_from(
    name: &str,
    method: Method,
    k: usize,
    results: &[&SessionResult],
    baseline: Option<&[&SessionResult]>,
    episodes: usize,
) -> Row {
    let firsts: Vec<Option<usize>> = results.iter().map(|r| r.first_success).collect();
    let succeeded: Vec<f64> = firsts.iter().flatten().map(|&f| f as f64).collect();
    let (return_mean, return_se) = return_curve(results.iter().copied(), episodes);
    let test = baseline.and_then(|b| {
        let test = stats::mann_whitney_u(&censored(results, episodes), &censored(b, episodes))?;
        // U counts the (row, baseline) pairs in which the row's session is later: below
        // half of all pairs, the row tends to succeed earlier.
        let earlier = test.u < (results.len() * b.len()) as f64 / 2.0;
        Some((test.p_value, earlier))
    });
    Row {
        name: name.to_string(),
        method,
        k,
        sessions: results.len(),
        first_success_mean: stats::mean(&succeeded),
        first_success_sd: stats::std_dev(&succeeded),
        never: firsts.iter().filter(|f| f.is_none()).count(),
        success_rate: SUCCESS_RATE_AT
            .iter()
            .filter(|&&e| e <= episodes)
            .map(|&e| (e, stats::success_rate_up_to(&firsts, e)))
            .collect(),
        p_value: test.map(|t| t.0),
        earlier_than_baseline: test.map(|t| t.1),
        return_mean,
        return_se,
    }
}

/// Markdown in the paper's layout, plus the session count, never-succeeded count and p.
pub fn markdown(title: &str, rows: &[Row], episodes: usize) -> String {
    let mut s = format!("### {title}\n\n| | First success | ");
    let es: Vec<usize> = rows
        .first()
        .map(|r| r.success_rate.iter().map(|(e, _)| *e).collect())
        .unwrap_or_default();
    for e in &es {
        let _ = write!(s, "e = {e} | ");
    }
    s.push_str("never | sessions | p vs baseline |\n|---|---|");
    for _ in &es {
        s.push_str("---|");
    }
    s.push_str("---|---|---|\n");
    for r in rows {
        let fs = match (r.first_success_mean, r.first_success_sd) {
            (Some(m), Some(sd)) => format!("{m:.2} ± {sd:.2}"),
            _ => "—".into(),
        };
        let _ = write!(s, "| {} | {fs} | ", r.name);
        for (_, rate) in &r.success_rate {
            let _ = write!(s, "{rate:.2} | ");
        }
        let p = r.p_value.map_or("—".into(), |p| {
            let way = match r.earlier_than_baseline {
                Some(true) => " (earlier)",
                Some(false) => " (later)",
                None => "",
            };
            if p < 1e-4 {
                format!("{p:.1e}{way}")
            } else {
                format!("{p:.4}{way}")
            }
        });
        let _ = writeln!(s, "{} | {} | {p} |", r.never, r.sessions);
    }
    s.push_str(
        "\nFirst success: mean ± sample standard deviation of the first successful episode over the \
         sessions that succeeded; e = n: fraction of sessions whose first success is ≤ n; never: \
         sessions without a success; p: two-sided Mann–Whitney U against the baseline sessions on \
         the same targets (earlier/later: which way the row's first successes lie), never-succeeded sessions counted as episode ",
    );
    let _ = writeln!(s, "{}.", episodes + 1);
    s
}

/// Runs a whole table; writes `table1.md`/`table2.md`, `rows.json` and plots into `out`.
pub fn run_table(cfg: &ExperimentConfig) -> Result<String> {
    let started = Instant::now();
    std::fs::create_dir_all(&cfg.out).with_context(|| format!("creating {}", cfg.out.display()))?;
    let episodes = cfg.session.episodes;
    let needed: Vec<f64> = match cfg.table {
        Table::Table1 => vec![-0.6, -0.3, 0.0, 0.3, 0.6],
        Table::Table2 => vec![-0.6, -0.3, 0.3, 0.6],
    };
    // The sources are independent sessions too: learn them in parallel.
    let loaded = needed
        .par_iter()
        .map(|&phi| source_for(cfg, phi))
        .collect::<Result<Vec<_>>>()?;
    let sources: BTreeMap<String, LoadedSource> =
        needed.iter().map(|&phi| phi_key(phi)).zip(loaded).collect();
    let source_wall = started.elapsed().as_secs_f64();
    let pick = |phis: &[f64]| -> Vec<LoadedSource> {
        phis.iter()
            .filter_map(|p| sources.get(&phi_key(*p)).cloned())
            .collect()
    };

    // Every setting of the table — the baseline on every target, then each row's (method,
    // source set, target) — planned first and run as one pool of sessions.
    let groups: Vec<(usize, Vec<Vec<f64>>, Vec<Method>)> = match cfg.table {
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
    let mut settings: Vec<Setting<'_>> = PHIS
        .iter()
        .map(|&target| Setting {
            method: Method::Scratch,
            sources: &[],
            source_phis: &[],
            target,
        })
        .collect();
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
            let name = match (cfg.table, method) {
                (Table::Table1, _) => format!("TRANS-AM (K = {k})"),
                (Table::Table2, Method::Transam) => "TRANS-AM (K = 2)".into(),
                (Table::Table2, Method::NoAux) => "w/o aux".into(),
                (Table::Table2, _) => "w/o adaptive agg.".into(),
            };
            row_plans.push((name, *k, method, members));
        }
    }
    let specs: Vec<RunSpec<'_>> = settings.iter().map(|st| st.spec(cfg)).collect();
    let label = match cfg.table {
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
        points: zip(&rows[0].return_mean, &rows[0].return_se),
    }];
    for (name, k, method, members) in &row_plans {
        let mut refs: Vec<&SessionResult> = Vec::new();
        let mut targets_used = Vec::new();
        for &i in members {
            let setting = &settings[i];
            if *k == 2 && *method == Method::Transam {
                let mut labels: Vec<String> =
                    setting.sources.iter().map(LoadedSource::label).collect();
                labels.push("aux".into());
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
        let row = row_from(name, *method, *k, &refs, Some(&base), episodes);
        curves.push(Curve {
            label: name.clone(),
            points: zip(&row.return_mean, &row.return_se),
        });
        rows.push(row);
    }

    let (file, title) = match cfg.table {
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
                points: points
                    .iter()
                    .map(|p| (p.target, p.mean[i], p.se[i]))
                    .collect(),
            })
            .collect();
        plots::weights_vs_target(
            &cfg.out.join(format!("{file}-weights-{key}.svg")),
            &format!(
                "learned weights over the gripper and peg dimensions, sources {key} (Fig. 5 style)"
            ),
            &series,
        )?;
    }
    let wall = started.elapsed().as_secs_f64();
    let md = markdown(title, &rows, episodes);
    std::fs::write(cfg.out.join(format!("{file}.md")), &md)?;
    std::fs::write(
        cfg.out.join(format!("{file}-rows.json")),
        serde_json::to_vec_pretty(&rows)?,
    )?;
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
