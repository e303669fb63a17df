//! The session's fingerprint and its checkpoint: the state carried between episodes,
//! written after every one so a killed session resumes to the same result.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use transam_models::data::Transitions;
use transam_models::transam::TransAmState;

use super::config::SessionConfig;
use super::records::EpisodeRecord;

/// A hash of everything that determines a session, so a checkpoint is never resumed into
/// a different one.
pub fn fingerprint(
    config: &SessionConfig,
    instance: &transam_env::InstanceDescription,
    sources: &[String],
) -> Result<String> {
    let text = serde_json::to_string(&(config, instance, sources))?;
    Ok(hex(&Sha256::digest(text.as_bytes())))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The state carried between episodes.
#[derive(Serialize, Deserialize)]
pub(super) struct Checkpoint {
    pub(super) fingerprint: String,
    pub(super) records: Vec<EpisodeRecord>,
    pub(super) buffer: Transitions,
    pub(super) model: TransAmState,
}

/// v2: planning sees the driver's termination predicate, member m of the target model
/// pairs with member m of each source in training too, and episodes record the
/// prequential model error. A v1 checkpoint came from other dynamics and is refused.
const CHECKPOINT_MAGIC: &str = "transam-checkpoint-v2";
const OLDER_MAGICS: [&str; 1] = ["transam-checkpoint-v1"];

impl Checkpoint {
    /// Writes `magic sha256\n{json}` to a temporary file and renames it into place, so a
    /// kill leaves either the old or the new checkpoint.
    pub(super) fn save(&self, path: &Path) -> Result<()> {
        let body = serde_json::to_vec(self)?;
        let mut bytes =
            format!("{CHECKPOINT_MAGIC} {}\n", hex(&Sha256::digest(&body))).into_bytes();
        bytes.extend_from_slice(&body);
        let tmp: PathBuf = path.with_extension("tmp");
        std::fs::write(&tmp, &bytes).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))?;
        Ok(())
    }

    pub(super) fn load(path: &Path) -> Result<Checkpoint> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("reading checkpoint {}", path.display()))?;
        let corrupt = |why: &str| {
            anyhow::anyhow!(
                "checkpoint {} is corrupt ({why}); refusing to resume — delete it to start the session over",
                path.display()
            )
        };
        let newline = bytes
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| corrupt("no header line"))?;
        let header =
            std::str::from_utf8(&bytes[..newline]).map_err(|_| corrupt("header is not text"))?;
        if let Some(old) = OLDER_MAGICS.iter().find(|m| header.starts_with(*m)) {
            bail!(
                "checkpoint {} was written by an older transam ({old}): its session planned \
                 without the termination predicate and trained another model, so it cannot be \
                 continued. Delete it (or the run's checkpoints directory) to start the session over",
                path.display()
            );
        }
        let digest = header
            .strip_prefix(CHECKPOINT_MAGIC)
            .map(str::trim)
            .ok_or_else(|| corrupt("not a TRANS-AM checkpoint"))?;
        let body = &bytes[newline + 1..];
        if hex(&Sha256::digest(body)) != digest {
            return Err(corrupt("checksum mismatch"));
        }
        serde_json::from_slice(body).map_err(|e| corrupt(&e.to_string()))
    }
}
