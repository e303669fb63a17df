//! `transam push`: upload a model file to the registry: a factory line's source, or a
//! cell's learned aggregate (which `transam run --publish` uploads itself).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::cli::common::RegistryArgs;
use crate::registry::push::{PushOptions, push_file};

#[derive(Debug, Args)]
pub struct PushArgs {
    /// The model file (.safetensors) to upload.
    pub file: PathBuf,
    #[command(flatten)]
    pub registry: RegistryArgs,
    /// Factory line / cell that trained the model (default: the file's `cell` metadata).
    #[arg(long)]
    pub cell: Option<String>,
    /// Tag, `K=V` (sent as `K:V`) or a plain word; repeatable.
    #[arg(long = "tag")]
    pub tags: Vec<String>,
    /// Free-text description.
    #[arg(long)]
    pub description: Option<String>,
    /// The registry run that learned this aggregate (its id, as `run --report` printed
    /// it): the registry checks that the run is this cell's and used exactly the file's
    /// parents, and links the two.
    #[arg(long)]
    pub run: Option<i64>,
}

pub fn run(args: PushArgs) -> Result<()> {
    let client = args.registry.client()?;
    let pushed = push_file(
        &client,
        &args.file,
        &PushOptions {
            cell: args.cell.as_deref(),
            tags: &args.tags,
            description: args.description.as_deref(),
            run: args.run,
        },
    )?;
    println!(
        "{} {} ({})",
        pushed.digest,
        args.file.display(),
        if pushed.created {
            "new"
        } else {
            "already in the registry"
        }
    );
    Ok(())
}
