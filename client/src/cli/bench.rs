//! `transam bench ...`: planner and training benchmarks.

use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time one MPC step (act) at the paper's sizes.
    Planner,
}

pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Planner => anyhow::bail!("the planner benchmark is being built"),
    }
}
