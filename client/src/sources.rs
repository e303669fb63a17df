//! Source models on the cell: loading model files, checking that they fit the target
//! environment, and instantiating them as frozen dynamics models. A source is a factory
//! line's ensemble or another cell's aggregate; an aggregate is loaded with its parent
//! closure, read from the files named `<digest>.safetensors` beside it (the model cache's
//! layout, which `transam pull` fills), and an error names every parent that is missing.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use sha2::{Digest, Sha256};
use transam_env::{EnvSpec, InstanceDescription};
use transam_models::Dynamics;
use transam_models::ensemble::Ensemble;
use transam_models::format::{AnyModelFile, ModelFile, ModelMetadata, read_any};
use transam_models::lineage::{Closure, LineageError};

/// What a source file holds.
#[derive(Debug, Clone)]
pub enum SourceModel {
    /// A factory line's ensemble.
    Ensemble(ModelFile),
    /// A cell's aggregate with its verified parent closure.
    Aggregate(Closure),
}

/// A source model file loaded and validated by the strict reader.
#[derive(Debug, Clone)]
pub struct LoadedSource {
    pub path: PathBuf,
    /// sha256 of the file's bytes, lowercase hex: the registry's version id.
    pub digest: String,
    pub model: SourceModel,
}

/// How the cache names a model file: `<digest>.safetensors` in `dir`.
pub fn model_file_in(dir: &Path, digest: &str) -> PathBuf {
    dir.join(format!("{digest}.safetensors"))
}

impl LoadedSource {
    /// Reads and validates a model file; an aggregate's parents are read from its
    /// directory, however deep its closure.
    pub fn load(path: &Path) -> Result<LoadedSource> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("reading source model {}", path.display()))?;
        let invalid = || format!("source model {} is not a valid model file", path.display());
        let model = match read_any(&bytes).with_context(invalid)? {
            AnyModelFile::Source(file) => SourceModel::Ensemble(file),
            AnyModelFile::Aggregate(_) => {
                let dir = path.parent().unwrap_or(Path::new("."));
                let fetch = |d: &str| std::fs::read(model_file_in(dir, d)).ok();
                let closure = Closure::resolve(&bytes, fetch, usize::MAX).map_err(|e| {
                    let hint = match &e {
                        LineageError::MissingParents { .. } => format!(
                            " (looked for <digest>.safetensors in {}; `transam pull --select \
                             DIGEST` fetches a model's whole closure into the cache)",
                            dir.display()
                        ),
                        _ => String::new(),
                    };
                    anyhow::anyhow!("aggregate {}: {e}{hint}", path.display())
                })?;
                SourceModel::Aggregate(closure)
            }
        };
        Ok(LoadedSource {
            path: path.to_path_buf(),
            digest: hex(&Sha256::digest(&bytes)),
            model,
        })
    }

    /// The file's sizes, the instance it was learned on and its provenance (an aggregate's:
    /// its auxiliary ensemble's sizes and its target's instance).
    pub fn metadata(&self) -> &ModelMetadata {
        match &self.model {
            SourceModel::Ensemble(f) => &f.metadata,
            SourceModel::Aggregate(c) => &c.root().metadata,
        }
    }

    /// Generations down to the sources: 0 for an ensemble.
    pub fn depth(&self) -> usize {
        match &self.model {
            SourceModel::Ensemble(_) => 0,
            SourceModel::Aggregate(c) => c.depth(),
        }
    }

    /// Row label for weight matrices and plots: the source's φ and, when known, its cell.
    pub fn label(&self) -> String {
        let meta = self.metadata();
        let env = &meta.env;
        match meta.extra.get("cell") {
            Some(cell) => format!("{} φ={:+.2} ({cell})", env.driver, env.phi),
            None => format!("{} φ={:+.2}", env.driver, env.phi),
        }
    }

    /// A fresh frozen model for one session (each session owns its scratch buffers).
    pub fn instantiate(&self) -> Result<Box<dyn Dynamics + Send>> {
        let built = || format!("building source model {}", self.path.display());
        Ok(match &self.model {
            SourceModel::Ensemble(f) => {
                Box::new(Ensemble::from_params(f.params.clone()).with_context(built)?)
            }
            SourceModel::Aggregate(c) => Box::new(c.model().with_context(built)?),
        })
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
        let meta = src.metadata();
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
