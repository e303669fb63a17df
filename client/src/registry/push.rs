//! Uploading a source model: the strict reader checks the file before a byte is sent,
//! and the digest the registry answers with must be the file's own.

use std::path::Path;

use anyhow::{Context, Result, bail};

use crate::registry::RegistryClient;
use crate::sources::LoadedSource;

/// Registry tags are `[A-Za-z0-9][A-Za-z0-9._:-]*`; `K=V` is sent as `K:V`.
pub fn tag_to_wire(tag: &str) -> String {
    tag.replacen('=', ":", 1)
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
    file: &Path,
    cell: Option<&str>,
    tags: &[String],
    description: Option<&str>,
) -> Result<Pushed> {
    let source = LoadedSource::load(file)?;
    let cell = match cell {
        Some(c) => c.to_string(),
        None => match source.metadata().extra.get("cell") {
            Some(c) => c.clone(),
            None => bail!(
                "{} has no `cell` metadata; pass --cell NAME",
                file.display()
            ),
        },
    };
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let tags: Vec<String> = tags.iter().map(|t| tag_to_wire(t)).collect();
    let (record, created) = client.upload(bytes, &cell, description, &tags, None)?;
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
