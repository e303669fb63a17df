//! `transam source train`: learn a source model on a source instance — a simulator
//! instance (`--phi`) or a UR5 cell (`--cell CELL.toml`, real or emulated).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand};

use crate::cli::common::SessionArgs;
use crate::envs::{EnvChoice, EnvKind};
use crate::mbrl::Method;
use crate::training::{Checkpointing, SourceSettings, train_source_file_checkpointed};

#[derive(Debug, Subcommand)]
pub enum SourceCommand {
    /// Learn a source dynamics model by MBRL from scratch and write it as a model file.
    /// Episodes, hidden width and final epochs default to the experiments' sources'
    /// (`training::SourceSettings`).
    #[command(
        mut_arg("episodes", |a| a.default_value(text(SourceSettings::DEFAULT.episodes))),
        mut_arg("hidden", |a| a.default_value(text(SourceSettings::DEFAULT.hidden)))
    )]
    Train(TrainArgs),
}

/// A default's text for clap (built once, with the command).
fn text(n: usize) -> &'static str {
    Box::leak(n.to_string().into_boxed_str())
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Environment driver.
    #[arg(long, value_enum, default_value_t = EnvKind::Sim)]
    pub env: EnvKind,
    /// Hole orientation φ of the source instance (rad). Required with --env sim; with
    /// --env ur5 the cell configuration's hole.phi is used and a --phi given must match it.
    #[arg(long, allow_hyphen_values = true)]
    pub phi: Option<f64>,
    /// Session seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output model file (.safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// The cell configuration (TOML) of the arm to learn on, with --env ur5 (see
    /// client/ur5/cell.example.toml).
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Cell or factory-line name recorded in the metadata.
    #[arg(long)]
    pub cell_name: Option<String>,
    /// Extra training epochs over all data after the last episode.
    #[arg(long, default_value_t = SourceSettings::DEFAULT.final_epochs)]
    pub final_epochs: usize,
    /// Continue a session that stopped (an error, a kill) from its checkpoint
    /// OUT.checkpoint, rewritten after every episode and removed when OUT is written.
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub session: SessionArgs,
}

impl TrainArgs {
    /// The source instance and the cell name for the metadata, from the flags.
    fn resolve(&self) -> anyhow::Result<(EnvChoice, Option<String>)> {
        if self.env == EnvKind::Sim
            && let Some(cell) = &self.cell
        {
            anyhow::bail!(
                "--cell {}: a cell configuration file is for --env ur5; name the cell in the \
                 metadata with --cell-name",
                cell.display()
            );
        }
        let env = EnvChoice::from_flags(self.env, self.phi, self.cell.as_deref())?;
        Ok((env, self.cell_name.clone()))
    }
}

pub fn run(cmd: SourceCommand) -> anyhow::Result<()> {
    match cmd {
        SourceCommand::Train(args) => {
            let (env, cell_name) = args.resolve()?;
            let session = args.session.to_config(Method::Scratch, args.seed);
            crate::cli::optimizer::check_planner(&session.planner)?;
            let mut training = SourceSettings {
                episodes: args.session.episodes,
                final_epochs: args.final_epochs,
                hidden: args.session.hidden,
            }
            .training(&session, "");
            training.session.seed = args.seed;
            training.cell = cell_name;
            let checkpoint = checkpoint_path(&args.out);
            let result = train_source_file_checkpointed(
                &env,
                &training,
                &args.out,
                Some(Checkpointing {
                    path: &checkpoint,
                    resume: args.resume,
                }),
            )
            .with_context(|| {
                if checkpoint.exists() {
                    format!(
                        "the finished episodes are in {}; rerun with --resume to continue",
                        checkpoint.display()
                    )
                } else {
                    "source training failed".to_string()
                }
            })?;
            let first = result
                .first_success
                .map_or("never".to_string(), |f| f.to_string());
            println!(
                "wrote {} ({} φ = {:+.4}, {} episodes, first success {first})",
                args.out.display(),
                env.kind.driver(),
                env.phi,
                result.episodes.len()
            );
            Ok(())
        }
    }
}

/// OUT.checkpoint, next to the model file.
fn checkpoint_path(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_os_string();
    name.push(".checkpoint");
    PathBuf::from(name)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use clap::Parser;

    use super::*;
    use crate::cli::{Cli, Command};

    /// `source train` learns, without options, what the experiments and the demo learn.
    #[test]
    fn source_train_defaults_to_the_shared_source_settings() {
        let cli = Cli::try_parse_from(["transam", "source", "train", "--phi", "0", "--out", "s"])
            .unwrap();
        let Command::Source(SourceCommand::Train(args)) = cli.command else {
            panic!("not source train");
        };
        let settings = SourceSettings {
            episodes: args.session.episodes,
            final_epochs: args.final_epochs,
            hidden: args.session.hidden,
        };
        assert_eq!(settings, SourceSettings::default());
    }
}
