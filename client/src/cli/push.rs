//! `transam push`: upload a source model from a factory line to the registry.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::cli::common::RegistryArgs;
use crate::registry::push::push_file;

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
}

pub fn run(args: PushArgs) -> Result<()> {
    let client = args.registry.client()?;
    let pushed = push_file(
        &client,
        &args.file,
        args.cell.as_deref(),
        &args.tags,
        args.description.as_deref(),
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
