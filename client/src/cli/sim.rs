//! `transam sim ...`: render the simulator's scene and measure its speed.

use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Draw the scene to a PNG or GIF.
    Render,
}

pub fn run(cmd: SimCommand) -> anyhow::Result<()> {
    match cmd {
        SimCommand::Render => anyhow::bail!("the simulator renderer is being built"),
    }
}
