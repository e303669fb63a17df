//! The paper's simulation study (Tables I–II, Figs. 4–5) on our simulator.
//!
//! Protocol (docs/reference.md, "Simulator" and "Evaluation protocol"): one source model per φ, trained once by MBRL from scratch and
//! cached; for every source set of a row, every target φ of the seven except the set's
//! own; `seeds` sessions per (source set, target); the scratch baseline on every target.
//! A row's first-success sample pools its sessions over source sets and targets.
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

mod figures;
mod markdown;
mod rows;
#[cfg(test)]
mod tests;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;

use crate::envs::{EnvChoice, EnvKind};
use crate::experiment::report::{SourceInfo, Summary, row_weights_over, write_outputs};
use crate::experiment::run::{Progress, RunSpec, run_many};
use crate::mbrl::{Method, SessionConfig, SessionResult, Timing};
use crate::plots::{self, Curve};
use crate::sources::{LoadedSource, row_labels};
use crate::training::{SourceTraining, train_source_file};
use figures::{WeightPoint, compliant_dims, time_split, weight_plots, zip};

pub(crate) use figures::row_plots;
pub(crate) use markdown::comparison_markdown;
pub use markdown::markdown;
pub use rows::{Decisive, Row};
pub(crate) use rows::{Tagged, decisive, paired_with_baseline, row_from};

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
            keep_models: None,
        }
    }

    /// Writes the setting's summary, CSVs and plots.
    fn write(&self, cfg: &ExperimentConfig, results: &[SessionResult]) -> Result<()> {
        let infos = self.sources.iter().map(SourceInfo::of).collect();
        let summary = Summary::new(self.method, "sim", self.target, infos, results);
        write_outputs(&self.dir(cfg), &summary, results)
    }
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
    let groups = row_groups(table);
    let set_sources: Vec<Vec<Vec<LoadedSource>>> = groups
        .iter()
        .map(|(_, sets, _)| sets.iter().map(|set| pick(set)).collect())
        .collect();
    let (settings, row_plans) = plan_settings(table, &groups, &set_sources);

    // Every setting of the table run as one pool of sessions.
    let specs: Vec<RunSpec<'_>> = settings.iter().map(|st| st.spec(cfg)).collect();
    let (file, title) = match table {
        Table::Table1 => (
            "table1",
            "Table I — results of simulation experiments (our simulator)",
        ),
        Table::Table2 => ("table2", "Table II — ablation study, K = 2 (our simulator)"),
    };
    let progress = Progress::new((specs.len() * cfg.seeds * episodes) as u64, file);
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

    let TableRows {
        rows,
        curves,
        weight_points,
        decisive,
    } = table_rows(table, &settings, &row_plans, &results, episodes);
    plots::return_curves(
        &cfg.out.join(format!("{file}-returns.svg")),
        "Episodic return (Fig. 4 style)",
        &curves,
    )?;
    row_plots(&cfg.out, file, &rows)?;
    weight_plots(&cfg.out, file, &weight_points, cfg.session.aux_init)?;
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

/// The rows of a table besides the baseline: (K, source sets, methods) groups.
type RowGroups = Vec<(usize, Vec<Vec<f64>>, Vec<Method>)>;

fn row_groups(table: Table) -> RowGroups {
    match table {
        Table::Table1 => table1_source_sets()
            .into_iter()
            .map(|(k, sets)| (k, sets, vec![Method::Transam]))
            .collect(),
        Table::Table2 => vec![(
            2,
            table2_source_sets(),
            vec![Method::Transam, Method::NoAux, Method::MeanAgg],
        )],
    }
}

/// A row of a table: its name, K, method and its settings (indices into the settings).
struct RowPlan {
    name: String,
    k: usize,
    method: Method,
    members: Vec<usize>,
}

/// Every setting of the table — the baseline on every target, then each row's (method,
/// source set, target) — and the rows they make up.
fn plan_settings<'a>(
    table: Table,
    groups: &'a RowGroups,
    set_sources: &'a [Vec<Vec<LoadedSource>>],
) -> (Vec<Setting<'a>>, Vec<RowPlan>) {
    let mut settings: Vec<Setting<'_>> = Setting::baseline_on_every_target();
    let mut row_plans = Vec::new();
    for ((k, sets, methods), sources) in groups.iter().zip(set_sources) {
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
            row_plans.push(RowPlan {
                name,
                k: *k,
                method,
                members,
            });
        }
    }
    (settings, row_plans)
}

/// What a table shows of its sessions.
struct TableRows {
    rows: Vec<Row>,
    /// Each row's mean return by episode (Fig. 4).
    curves: Vec<Curve>,
    /// The K = 2 TRANS-AM settings' weights (Fig. 5).
    weight_points: Vec<WeightPoint>,
    /// Table II's pre-registered decisive comparison: TRANS-AM against the fixed mean.
    decisive: Option<Decisive>,
}

/// The rows of the table from its settings' `results` (the baseline's first, in `PHIS`
/// order), their curves and weights, and Table II's decisive comparison.
fn table_rows(
    table: Table,
    settings: &[Setting<'_>],
    row_plans: &[RowPlan],
    results: &[Vec<SessionResult>],
    episodes: usize,
) -> TableRows {
    let baseline: BTreeMap<String, &[SessionResult]> = PHIS
        .iter()
        .zip(results)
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
    let mut weight_points: Vec<WeightPoint> = Vec::new();
    let mut curves = vec![Curve {
        label: "baseline".into(),
        points: zip(&rows[0].curves.return_mean, &rows[0].curves.return_se),
    }];
    for RowPlan {
        name,
        k,
        method,
        members,
    } in row_plans
    {
        let mut refs: Vec<&SessionResult> = Vec::new();
        let mut targets_used = Vec::new();
        for &i in members {
            let setting = &settings[i];
            if *k == 2 && *method == Method::Transam {
                let labels = row_labels(setting.sources.iter().map(LoadedSource::label));
                let (mean, se) = row_weights_over(&results[i], labels.len(), &compliant_dims());
                weight_points.push(WeightPoint {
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
    TableRows {
        rows,
        curves,
        weight_points,
        decisive,
    }
}
