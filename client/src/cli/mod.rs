//! The `transam` command line: one module per subcommand, each with its own arguments.

use clap::{Parser, Subcommand};

pub mod bench;
pub mod common;
pub mod demo;
pub mod experiment;
pub mod models;
pub mod optimizer;
pub mod pull;
pub mod push;
pub mod report;
pub mod run;
pub mod sim;
pub mod source;
pub mod ur5;

/// TRANS-AM: learn a new contact-rich assembly task in a few episodes by aggregating
/// dynamics models that other cells already learned.
#[derive(Debug, Parser)]
#[command(name = "transam", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Learn source models.
    #[command(subcommand)]
    Source(source::SourceCommand),
    /// Run TRANS-AM, an ablation or the scratch baseline on a target instance.
    Run(run::RunArgs),
    /// The paper's simulation study: Table I (transfer) or Table II (ablations).
    Experiment(experiment::ExperimentArgs),
    /// Benchmarks of the planner and of training.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// The built-in Box2D simulator: render a scene, measure its speed.
    #[command(subcommand)]
    Sim(sim::SimCommand),
    /// A protocol-faithful UR5 controller emulator (RTDE, secondary interface, FT300).
    Ur5Emulator(ur5::EmulatorArgs),
    /// UR5 bridge tools: step-timing jitter against the emulator or a cell.
    #[command(subcommand)]
    Ur5(ur5::Ur5Command),
    /// Upload a source model to the registry.
    Push(push::PushArgs),
    /// Query the registry's source models.
    #[command(subcommand)]
    Models(models::ModelsCommand),
    /// Choose K source models for a target from the registry and cache them, verified.
    Pull(pull::PullArgs),
    /// Send the reports a `run --report` could not deliver.
    Report(report::ReportArgs),
    /// The whole loop on one machine: registry, two source lines, TRANS-AM against scratch on
    /// the same seeds, their reports and the comparison page.
    Demo(crate::demo::DemoConfig),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Source(cmd) => source::run(cmd),
        Command::Run(args) => run::run(args),
        Command::Experiment(args) => experiment::run(args),
        Command::Bench(cmd) => bench::run(cmd),
        Command::Sim(cmd) => sim::run(cmd),
        Command::Ur5Emulator(args) => ur5::run_emulator(args),
        Command::Ur5(cmd) => ur5::run(cmd),
        Command::Push(args) => push::run(args),
        Command::Models(cmd) => models::run(cmd),
        Command::Pull(args) => pull::run(args),
        Command::Report(args) => report::run(args),
        Command::Demo(args) => demo::run(args),
    }
}
