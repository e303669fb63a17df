//! `transam experiment table1|table2|selection|fleet`: the paper's simulation study, the
//! registry's source-selection study and the fleet study of published models.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::cli::common::SessionArgs;
use crate::experiment::fleet::run_fleet;
use crate::experiment::selection::run_selection;
use crate::experiment::tables::{ExperimentConfig, Table, run_table};
use crate::mbrl::Method;
use crate::training::SourceSettings;

/// The studies `transam experiment` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Study {
    /// The paper's Table I: K = 1–4 against scratch.
    Table1,
    /// The paper's Table II: the ablations at K = 2.
    Table2,
    /// Which sources to pull: nearest, best-fit and a random pair at K = 2 from a pool
    /// of five (`experiment::selection`).
    Selection,
    /// Six cells one after another, each building on the factory's two sources alone or
    /// also on the earlier cells' published models (`experiment::fleet`).
    Fleet,
}

#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// Which study.
    #[arg(value_enum)]
    pub table: Study,
    /// Sessions per (source set, target).
    #[arg(long, default_value_t = 10)]
    pub seeds: usize,
    /// Output directory; sources and finished sessions in it are reused.
    #[arg(long, default_value = "experiment")]
    pub out: PathBuf,
    /// Episodes of the MBRL session that learns each source model (the sources have the
    /// sessions' --hidden; `training::SourceSettings`).
    #[arg(long, default_value_t = SourceSettings::DEFAULT.episodes)]
    pub source_episodes: usize,
    /// Extra epochs over all data after a source's last episode.
    #[arg(long, default_value_t = SourceSettings::DEFAULT.final_epochs)]
    pub source_final_epochs: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub session: SessionArgs,
}

pub fn run(args: ExperimentArgs) -> anyhow::Result<()> {
    let session = args.session.to_config(Method::Transam, 0);
    crate::cli::optimizer::check_planner(&session.planner)?;
    let cfg = ExperimentConfig {
        seeds: args.seeds,
        session: session.clone(),
        source_training: SourceSettings {
            episodes: args.source_episodes,
            final_epochs: args.source_final_epochs,
            hidden: args.session.hidden,
        }
        .training(&session, "sim-line"),
        out: args.out.clone(),
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()
        .context("starting the worker threads")?;
    let md = pool.install(|| match args.table {
        Study::Table1 => run_table(&cfg, Table::Table1),
        Study::Table2 => run_table(&cfg, Table::Table2),
        Study::Selection => run_selection(&cfg),
        Study::Fleet => run_fleet(&cfg),
    })?;
    println!("{md}");
    println!("results in {}", args.out.display());
    Ok(())
}
