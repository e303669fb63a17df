//! `transam ur5-emulator`: run the UR5 controller emulator for tests and rehearsals.

use clap::Args;

#[derive(Debug, Args)]
pub struct EmulatorArgs {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: String,
}

pub fn run_emulator(args: EmulatorArgs) -> anyhow::Result<()> {
    anyhow::bail!("the UR5 emulator is being built (bind {})", args.bind)
}
