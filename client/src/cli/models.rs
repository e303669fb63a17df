//! `transam models list|show|lineage|yank|unyank`: query the registry's models and their
//! lineage, and yank one (it stays downloadable by digest, but listings and `pull` leave
//! it out) or undo that.

use anyhow::{Result, bail};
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
    /// Show what a model was built on and what was built on it, nearest generation first.
    Lineage(LineageArgs),
    /// Yank a model: listings and `transam pull` leave it out from now on; runs that used
    /// it keep it and it stays downloadable by digest (needs models:write).
    Yank(YankArgs),
    /// Undo a yank (needs models:write).
    Unyank(UnyankArgs),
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
    /// Also list yanked models (marked in the `yanked` column).
    #[arg(long)]
    pub include_yanked: bool,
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

#[derive(Debug, Args)]
pub struct LineageArgs {
    /// sha256 digest or alias.
    pub digest: String,
    #[command(flatten)]
    pub registry: RegistryArgs,
    /// Print the registry's JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct YankArgs {
    /// sha256 digest of the model (not an alias: an alias can move).
    pub digest: String,
    /// Why it should no longer be chosen (1 to 500 characters; recorded with the token's
    /// name and the time).
    #[arg(long)]
    pub reason: String,
    #[command(flatten)]
    pub registry: RegistryArgs,
}

#[derive(Debug, Args)]
pub struct UnyankArgs {
    /// sha256 digest of the model.
    pub digest: String,
    #[command(flatten)]
    pub registry: RegistryArgs,
}

/// A digest argument, lowercased; an error naming DIGEST otherwise.
fn digest_arg(text: &str) -> Result<String> {
    let d = text.trim().to_ascii_lowercase();
    if d.len() != 64 || !d.bytes().all(|b| b.is_ascii_hexdigit()) {
        bail!(
            "DIGEST {text:?} is not a sha256 digest (64 hex digits); models are yanked by digest, \
             since an alias can move to another model"
        );
    }
    Ok(d)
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
                include_yanked: args.include_yanked,
                ..ModelQuery::default()
            };
            let models = client.list_models(&query)?;
            if args.json {
                println!("{}", serde_json::to_string_pretty(&models)?);
                return Ok(());
            }
            println!(
                "{:<64}  {:<6} {:>7} {:>3} {:>3} {:<10} {:>3}  {:<16} {:<6} tags",
                "digest", "driver", "φ", "D", "A", "hidden", "M", "cell", "yanked"
            );
            for m in &models {
                let hidden = m
                    .hidden
                    .iter()
                    .map(u32::to_string)
                    .collect::<Vec<_>>()
                    .join("x");
                println!(
                    "{:<64}  {:<6} {:>+7.3} {:>3} {:>3} {:<10} {:>3}  {:<16} {:<6} {}",
                    m.digest,
                    m.driver,
                    m.phi,
                    m.state_dim,
                    m.action_dim,
                    hidden,
                    m.ensemble_size,
                    m.cell,
                    if m.yanked.is_some() { "yes" } else { "-" },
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
        ModelsCommand::Lineage(args) => {
            let client = args.registry.client()?;
            let lineage = client.lineage(&args.digest)?;
            if args.json {
                println!("{}", serde_json::to_string_pretty(&lineage)?);
                return Ok(());
            }
            println!("{}", lineage.digest);
            for (title, nodes) in [
                ("built on", &lineage.ancestors),
                ("built on it", &lineage.descendants),
            ] {
                println!("{title}:{}", if nodes.is_empty() { " nothing" } else { "" });
                for n in nodes {
                    println!(
                        "  generation {}  {}  {:<9} {:<16} {} φ={:+.3}{}",
                        n.depth,
                        n.digest,
                        n.kind,
                        n.cell,
                        n.driver,
                        n.phi,
                        if n.yanked { "  (yanked)" } else { "" }
                    );
                }
            }
            Ok(())
        }
        ModelsCommand::Yank(args) => {
            let digest = digest_arg(&args.digest)?;
            let client = args.registry.client()?;
            let model = client.yank(&digest, &args.reason)?;
            if let Some(y) = &model.yanked {
                eprintln!(
                    "yanked {} (by {} at {}): listings and `transam pull` leave it out; \
                     it stays downloadable by digest",
                    model.digest, y.by, y.at
                );
            }
            println!("{}", serde_json::to_string_pretty(&model)?);
            Ok(())
        }
        ModelsCommand::Unyank(args) => {
            let digest = digest_arg(&args.digest)?;
            let client = args.registry.client()?;
            let model = client.unyank(&digest)?;
            eprintln!(
                "un-yanked {}: listings and `transam pull` see it again",
                model.digest
            );
            println!("{}", serde_json::to_string_pretty(&model)?);
            Ok(())
        }
    }
}
