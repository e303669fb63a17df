//! `transam push`: upload a source model from a factory line to the registry.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use crate::registry::RegistryClient;
use crate::sources::LoadedSource;

/// Where the registry is and who we are.
#[derive(Debug, Clone, Args)]
pub struct RegistryArgs {
    /// Registry base URL, e.g. http://127.0.0.1:8080.
    #[arg(long, env = "TRANSAM_REGISTRY")]
    pub registry: Option<String>,
    /// Bearer token (scopes models:read, models:write, runs:write as needed).
    #[arg(long, env = "TRANSAM_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

impl RegistryArgs {
    /// The client, or an error naming the missing option.
    pub fn client(&self) -> Result<RegistryClient> {
        let Some(url) = &self.registry else {
            bail!("no registry given: pass --registry URL or set TRANSAM_REGISTRY");
        };
        Ok(RegistryClient::new(url, self.token.as_deref())?)
    }
}

/// Registry tags are `[A-Za-z0-9][A-Za-z0-9._:-]*`; `K=V` is sent as `K:V`.
pub fn tag_to_wire(tag: &str) -> String {
    tag.replacen('=', ":", 1)
}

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

/// What a push did.
#[derive(Debug, Clone)]
pub struct Pushed {
    pub digest: String,
    pub created: bool,
}

/// Validates `file` with the strict reader, then uploads it.
pub fn push_file(
    client: &RegistryClient,
    file: &std::path::Path,
    cell: Option<&str>,
    tags: &[String],
    description: Option<&str>,
) -> Result<Pushed> {
    let source = LoadedSource::load(file)?;
    let cell = match cell {
        Some(c) => c.to_string(),
        None => match source.file.metadata.extra.get("cell") {
            Some(c) => c.clone(),
            None => bail!(
                "{} has no `cell` metadata; pass --cell NAME",
                file.display()
            ),
        },
    };
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let tags: Vec<String> = tags.iter().map(|t| tag_to_wire(t)).collect();
    let (record, created) = client.upload(bytes, &cell, description, &tags)?;
    if record.digest != source.digest {
        bail!(
            "the registry stored {} under digest {} but the file's sha256 is {}",
            file.display(),
            record.digest,
            source.digest
        );
    }
    Ok(Pushed {
        digest: record.digest,
        created,
    })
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
