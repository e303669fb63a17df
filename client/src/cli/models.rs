//! `transam models list|show`: query the registry's source models.

use anyhow::Result;
use clap::{Args, Subcommand};

use crate::cli::common::RegistryArgs;
use crate::registry::client::ModelQuery;
use crate::registry::push::tag_to_wire;

#[derive(Debug, Subcommand)]
pub enum ModelsCommand {
    /// List models matching the filters (every page).
    List(ListArgs),
    /// Show one model's full record.
    Show(ShowArgs),
}

#[derive(Debug, Args)]
pub struct ListArgs {
    #[command(flatten)]
    pub registry: RegistryArgs,
    /// Environment driver, e.g. sim.
    #[arg(long)]
    pub driver: Option<String>,
    /// Smallest φ (inclusive).
    #[arg(long, allow_hyphen_values = true)]
    pub phi_min: Option<f64>,
    /// Largest φ (inclusive).
    #[arg(long, allow_hyphen_values = true)]
    pub phi_max: Option<f64>,
    /// Cell that trained the model.
    #[arg(long)]
    pub cell: Option<String>,
    /// Tag (`K=V` is matched as `K:V`).
    #[arg(long)]
    pub tag: Option<String>,
    /// Print the records as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct ShowArgs {
    /// sha256 digest or alias.
    pub digest: String,
    #[command(flatten)]
    pub registry: RegistryArgs,
}

pub fn run(cmd: ModelsCommand) -> Result<()> {
    match cmd {
        ModelsCommand::List(args) => {
            let client = args.registry.client()?;
            let query = ModelQuery {
                driver: args.driver,
                phi_min: args.phi_min,
                phi_max: args.phi_max,
                cell: args.cell,
                tag: args.tag.as_deref().map(tag_to_wire),
                ..ModelQuery::default()
            };
            let models = client.list_models(&query)?;
            if args.json {
                println!("{}", serde_json::to_string_pretty(&models)?);
                return Ok(());
            }
            println!(
                "{:<64}  {:<6} {:>7} {:>3} {:>3} {:<10} {:>3}  {:<16} tags",
                "digest", "driver", "φ", "D", "A", "hidden", "M", "cell"
            );
            for m in &models {
                let hidden = m
                    .hidden
                    .iter()
                    .map(u32::to_string)
                    .collect::<Vec<_>>()
                    .join("x");
                println!(
                    "{:<64}  {:<6} {:>+7.3} {:>3} {:>3} {:<10} {:>3}  {:<16} {}",
                    m.digest,
                    m.driver,
                    m.phi,
                    m.state_dim,
                    m.action_dim,
                    hidden,
                    m.ensemble_size,
                    m.cell,
                    m.tags.join(",")
                );
            }
            eprintln!("{} model(s)", models.len());
            Ok(())
        }
        ModelsCommand::Show(args) => {
            let client = args.registry.client()?;
            let model = client.get_model(&args.digest)?;
            println!("{}", serde_json::to_string_pretty(&model)?);
            Ok(())
        }
    }
}
