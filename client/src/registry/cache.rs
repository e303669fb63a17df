//! The local model cache: files named by digest (`<sha256>.safetensors`), verified by
//! sha256 after every download. A cached file is revalidated with `If-None-Match` (the
//! registry's ETag is the digest, so a 304 is the norm) and re-hashed locally; a file that
//! fails verification is deleted and fetched once more, then the pull fails.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use sha2::{Digest, Sha256};

use crate::registry::client::{Download, RegistryClient};
use crate::sources::hex;

/// The default cache directory: `$XDG_CACHE_HOME/transam/models` or `~/.cache/transam/models`.
pub fn default_cache_dir() -> Result<PathBuf> {
    Ok(cache_root()?.join("models"))
}

/// `$XDG_CACHE_HOME/transam` or `~/.cache/transam`.
pub fn cache_root() -> Result<PathBuf> {
    if let Some(x) = std::env::var_os("XDG_CACHE_HOME").filter(|v| !v.is_empty()) {
        return Ok(PathBuf::from(x).join("transam"));
    }
    match std::env::var_os("HOME").filter(|v| !v.is_empty()) {
        Some(home) => Ok(PathBuf::from(home).join(".cache").join("transam")),
        None => bail!("neither XDG_CACHE_HOME nor HOME is set; pass --cache DIR"),
    }
}

/// How a model got into the cache.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fetched {
    /// The cached copy was current (304, digest verified locally).
    Cached,
    /// Downloaded now.
    Downloaded,
    /// The cached copy failed verification and was replaced by a fresh download.
    Replaced,
}

/// The cache path of a digest (the layout an aggregate's parents are loaded from).
pub fn cached_path(dir: &Path, digest: &str) -> PathBuf {
    crate::sources::model_file_in(dir, digest)
}

fn sha256_file(path: &Path) -> Result<Option<String>> {
    match std::fs::read(path) {
        Ok(bytes) => Ok(Some(hex(&Sha256::digest(&bytes)))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("reading cached model {}", path.display())),
    }
}

/// Makes sure the model `digest` is in `dir`, verified; returns its path and how.
pub fn fetch(client: &RegistryClient, dir: &Path, digest: &str) -> Result<(PathBuf, Fetched)> {
    if digest.len() != 64
        || !digest
            .bytes()
            .all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase())
    {
        bail!("{digest:?} is not a lowercase sha256 digest (64 hex digits)");
    }
    std::fs::create_dir_all(dir)
        .with_context(|| format!("creating the model cache {}", dir.display()))?;
    let path = cached_path(dir, digest);
    let mut replaced = false;
    // A cached copy is revalidated: its own hash must match, and the server must agree
    // it is current (304). A bad copy is removed before downloading.
    match sha256_file(&path)? {
        Some(h) if h == digest => {
            if let Download::NotModified =
                client.download(digest, Some(&format!("\"{digest}\"")))?
            {
                return Ok((path, Fetched::Cached));
            }
        }
        Some(_) => {
            eprintln!(
                "cached model {} failed digest verification; removing it and downloading again",
                path.display()
            );
            remove(&path)?;
            replaced = true;
        }
        None => {}
    }
    let mut got = String::new();
    for attempt in 0..2 {
        let Download::Bytes {
            bytes,
            claimed_digest,
        } = client.download(digest, None)?
        else {
            bail!(
                "the registry answered 304 Not Modified to an unconditional download of {digest}"
            );
        };
        got = hex(&Sha256::digest(&bytes));
        if got == digest {
            write_atomic(&path, &bytes)?;
            return Ok((
                path,
                if replaced {
                    Fetched::Replaced
                } else {
                    Fetched::Downloaded
                },
            ));
        }
        // Never leave unverified bytes behind.
        remove(&path)?;
        if attempt == 0 {
            eprintln!(
                "downloaded model {digest} failed digest verification (got sha256 {got}, server header {}); fetching once more",
                claimed_digest.as_deref().unwrap_or("none")
            );
            replaced = true;
        }
    }
    bail!(
        "model {digest} failed digest verification twice (downloaded bytes have sha256 {got}); \
         refusing it — the registry's copy or the network path is corrupt"
    )
}

fn remove(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("removing {}", path.display())),
    }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("part");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))?;
    Ok(())
}
