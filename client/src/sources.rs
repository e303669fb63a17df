//! Source models on the cell: loading model files, checking that they fit the target
//! environment, and instantiating them as frozen dynamics models.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use sha2::{Digest, Sha256};
use transam_env::{EnvSpec, InstanceDescription};
use transam_models::Dynamics;
use transam_models::ensemble::Ensemble;
use transam_models::format::{ModelFile, read_model};

/// A source model file loaded and validated by the strict reader.
#[derive(Debug, Clone)]
pub struct LoadedSource {
    pub path: PathBuf,
    /// sha256 of the file's bytes, lowercase hex: the registry's version id.
    pub digest: String,
    pub file: ModelFile,
}

impl LoadedSource {
    /// Reads and validates a model file.
    pub fn load(path: &Path) -> Result<LoadedSource> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("reading source model {}", path.display()))?;
        let file = read_model(&bytes).with_context(|| {
            format!("source model {} is not a valid model file", path.display())
        })?;
        Ok(LoadedSource {
            path: path.to_path_buf(),
            digest: hex(&Sha256::digest(&bytes)),
            file,
        })
    }

    /// Row label for weight matrices and plots: the source's φ and, when known, its cell.
    pub fn label(&self) -> String {
        let env = &self.file.metadata.env;
        match self.file.metadata.extra.get("cell") {
            Some(cell) => format!("{} φ={:+.2} ({cell})", env.driver, env.phi),
            None => format!("{} φ={:+.2}", env.driver, env.phi),
        }
    }

    /// A fresh frozen model for one session (each session owns its scratch buffers).
    pub fn instantiate(&self) -> Result<Box<dyn Dynamics + Send>> {
        let model = Ensemble::from_params(self.file.params.clone())
            .with_context(|| format!("building source model {}", self.path.display()))?;
        Ok(Box::new(model))
    }
}

/// Loads every file and checks each against the target before anything runs: same driver,
/// same state and action dimensions. The error names the file and the mismatch.
pub fn load_for_target(
    paths: &[PathBuf],
    spec: &EnvSpec,
    target: &InstanceDescription,
) -> Result<Vec<LoadedSource>> {
    let mut out = Vec::with_capacity(paths.len());
    for path in paths {
        let src = LoadedSource::load(path)?;
        let meta = &src.file.metadata;
        if meta.env.driver != target.driver {
            bail!(
                "source model {} was learned on driver {:?} but the target runs on {:?}",
                path.display(),
                meta.env.driver,
                target.driver
            );
        }
        if meta.state_dim != spec.state_dim {
            bail!(
                "source model {} has state dim {} but the {} target has state dim {}",
                path.display(),
                meta.state_dim,
                target.driver,
                spec.state_dim
            );
        }
        if meta.action_dim != spec.action_dim {
            bail!(
                "source model {} has action dim {} but the {} target has action dim {}",
                path.display(),
                meta.action_dim,
                target.driver,
                spec.action_dim
            );
        }
        if let Some(prev) = out.iter().find(|s: &&LoadedSource| s.digest == src.digest) {
            bail!(
                "source models {} and {} are the same file (sha256 {}); pass each source once",
                prev.path.display(),
                path.display(),
                src.digest
            );
        }
        out.push(src);
    }
    Ok(out)
}

pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The labels of θ_agg's rows for `sources` in row order: each source's [`LoadedSource::label`],
/// then `aux`. Reports, tables and plots all take them from here.
pub fn row_labels(labels: impl IntoIterator<Item = String>) -> Vec<String> {
    labels
        .into_iter()
        .chain(std::iter::once(AUX_ROW_LABEL.to_owned()))
        .collect()
}

/// The label of θ_agg's last row, the auxiliary model's.
pub const AUX_ROW_LABEL: &str = "aux";
