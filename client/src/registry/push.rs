//! Uploading a model file: a line's source, or a cell's learned aggregate linked to the run
//! that learned it. The strict reader checks the file before a byte is sent (an
//! aggregate's parents are the registry's to check: they need not be on this disk), and
//! the digest the registry answers with must be the file's own.

use std::path::Path;

use anyhow::{Context, Result, bail};
use sha2::{Digest, Sha256};
use transam_models::format::read_any;

use crate::registry::RegistryClient;
use crate::sources::hex;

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

/// What to send with a file besides its bytes.
#[derive(Debug, Clone, Default)]
pub struct PushOptions<'a> {
    /// The owning line or cell (default: the file's `cell` metadata).
    pub cell: Option<&'a str>,
    pub tags: &'a [String],
    pub description: Option<&'a str>,
    /// The registry run that learned this aggregate.
    pub run: Option<i64>,
}

/// Validates `file` with the strict reader, then uploads it.
pub fn push_file(client: &RegistryClient, file: &Path, opts: &PushOptions<'_>) -> Result<Pushed> {
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let model = read_any(&bytes)
        .with_context(|| format!("{} is not a valid model file", file.display()))?;
    let cell = match opts.cell {
        Some(c) => c.to_string(),
        None => match model.metadata().extra.get("cell") {
            Some(c) => c.clone(),
            None => bail!(
                "{} has no `cell` metadata; pass --cell NAME",
                file.display()
            ),
        },
    };
    let digest = hex(&Sha256::digest(&bytes));
    let tags: Vec<String> = opts.tags.iter().map(|t| tag_to_wire(t)).collect();
    let (record, created) = client.upload(bytes, &cell, opts.description, &tags, opts.run)?;
    if record.digest != digest {
        bail!(
            "the registry stored {} under digest {} but the file's sha256 is {digest}",
            file.display(),
            record.digest,
        );
    }
    Ok(Pushed {
        digest: record.digest,
        created,
    })
}
