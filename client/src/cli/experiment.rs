//! `transam experiment table1|table2`: the paper's simulation study.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::cli::common::SessionArgs;
use crate::experiment::tables::{ExperimentConfig, Table, run_table};
use crate::mbrl::Method;
use crate::training::SourceTraining;

#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// Which table.
    #[arg(value_enum)]
    pub table: Table,
    /// Sessions per (source set, target).
    #[arg(long, default_value_t = 10)]
    pub seeds: usize,
    /// Output directory; sources and finished sessions in it are reused.
    #[arg(long, default_value = "experiment")]
    pub out: PathBuf,
    /// Episodes of the MBRL session that learns each source model. A source stands for a
    /// line that has run its task for a while: at 20 episodes some source sessions had not
    /// yet inserted once (docs/results/README.md).
    #[arg(long, default_value_t = 50)]
    pub source_episodes: usize,
    /// Extra epochs over all data after a source's last episode.
    #[arg(long, default_value_t = 50)]
    pub source_final_epochs: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub session: SessionArgs,
}

pub fn run(args: ExperimentArgs) -> anyhow::Result<()> {
    let session = args.session.to_config(Method::Transam, 0);
    let mut source_session = args.session.to_config(Method::Scratch, 1000);
    source_session.episodes = args.source_episodes;
    let cfg = ExperimentConfig {
        table: args.table,
        seeds: args.seeds,
        session,
        source_training: SourceTraining {
            session: source_session,
            final_epochs: args.source_final_epochs,
            cell: Some("sim-line".into()),
        },
        out: args.out.clone(),
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()
        .context("starting the worker threads")?;
    let md = pool.install(|| run_table(&cfg))?;
    println!("{md}");
    println!("results in {}", args.out.display());
    Ok(())
}
