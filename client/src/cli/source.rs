//! `transam source train`: learn a source model on a source instance.

use std::path::PathBuf;

use clap::{Args, Subcommand};

use crate::cli::common::SessionArgs;
use crate::envs::{EnvChoice, EnvKind};
use crate::mbrl::Method;
use crate::training::{SourceTraining, train_source_file};

#[derive(Debug, Subcommand)]
pub enum SourceCommand {
    /// Learn a source dynamics model by MBRL from scratch and write it as a model file.
    Train(TrainArgs),
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Environment driver.
    #[arg(long, value_enum, default_value_t = EnvKind::Sim)]
    pub env: EnvKind,
    /// Hole orientation φ of the source instance (rad).
    #[arg(long, allow_hyphen_values = true)]
    pub phi: f64,
    /// Session seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output model file (.safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// Cell or factory-line name recorded in the metadata.
    #[arg(long)]
    pub cell: Option<String>,
    /// Extra training epochs over all data after the last episode.
    #[arg(long, default_value_t = 50)]
    pub final_epochs: usize,
    #[command(flatten)]
    pub session: SessionArgs,
}

pub fn run(cmd: SourceCommand) -> anyhow::Result<()> {
    match cmd {
        SourceCommand::Train(args) => {
            let training = SourceTraining {
                session: args.session.to_config(Method::Scratch, args.seed),
                final_epochs: args.final_epochs,
                cell: args.cell.clone(),
            };
            let env = EnvChoice {
                kind: args.env,
                phi: args.phi,
                cell: None,
            };
            let result = train_source_file(&env, &training, &args.out)?;
            let first = result
                .first_success
                .map_or("never".to_string(), |f| f.to_string());
            println!(
                "wrote {} (φ = {:+.2}, {} episodes, first success {first})",
                args.out.display(),
                args.phi,
                result.episodes.len()
            );
            Ok(())
        }
    }
}
