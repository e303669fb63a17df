//! Learning a source model on a source instance: MBRL from scratch, then the learned
//! ensemble written as a model file with full metadata.

use std::path::Path;

use anyhow::{Context, Result};
use transam_models::format::{
    EnvironmentMeta, ModelFile, ModelMetadata, timestamp_rfc3339, write_model_file,
};

use crate::envs::EnvChoice;
use crate::mbrl::{EpisodeRecord, Method, SessionConfig, run_session};

/// How a source model is learned.
#[derive(Debug, Clone)]
pub struct SourceTraining {
    /// The scratch MBRL session that collects the data and trains the model.
    pub session: SessionConfig,
    /// Extra epochs over the whole buffer after the last episode.
    pub final_epochs: usize,
    /// Free-text cell / factory-line name stored in the metadata.
    pub cell: Option<String>,
}

/// How a source model is learned, wherever one is learned (`transam source train`,
/// `transam experiment`, the demo): a scratch MBRL session of `episodes` episodes whose
/// model has hidden width `hidden`, then `final_epochs` extra epochs over all its data.
/// A source stands for a line that has run its task for a while: at 20 episodes some
/// source sessions had not yet inserted once (docs/results/README.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SourceSettings {
    pub episodes: usize,
    pub final_epochs: usize,
    pub hidden: usize,
}

impl SourceSettings {
    /// The one definition of a source's settings: 50 episodes, 50 final epochs, hidden
    /// width 200 (what Table I's and Table II's sources and the demo's were learned with).
    pub const DEFAULT: SourceSettings = SourceSettings {
        episodes: 50,
        final_epochs: 50,
        hidden: 200,
    };

    /// The source training of these settings on top of `session` (its method, seed,
    /// episodes and hidden width replaced; the seed is set per source by
    /// [`source_seed`]), naming the cell `cell`.
    pub fn training(&self, session: &SessionConfig, cell: &str) -> SourceTraining {
        let mut session = SessionConfig {
            method: Method::Scratch,
            seed: SOURCE_SEED,
            episodes: self.episodes,
            ..session.clone()
        };
        session.aux.hidden = vec![self.hidden, self.hidden];
        SourceTraining {
            session,
            final_epochs: self.final_epochs,
            cell: Some(cell.into()),
        }
    }
}

impl Default for SourceSettings {
    fn default() -> Self {
        SourceSettings::DEFAULT
    }
}

/// Base of the session seeds of the sources an experiment learns ([`source_seed`]).
pub const SOURCE_SEED: u64 = 1000;

/// The session seed of the source learned for orientation `phi`: each source line has its
/// own (all sources once shared seed 1000, so their episodes shared every random draw).
pub fn source_seed(phi: f64) -> u64 {
    crate::mbrl::derive_seed(SOURCE_SEED, 0, phi.to_bits())
}

/// Where a source session keeps its progress so a failed one can continue.
#[derive(Debug, Clone, Copy)]
pub struct Checkpointing<'a> {
    /// Rewritten after every episode.
    pub path: &'a Path,
    /// Continue from `path` if it exists (it must belong to the same session).
    pub resume: bool,
}

/// Runs the source session, with a checkpoint after every episode: a session on a real cell runs
/// for many minutes, and an episode that ends in an error (a lost link at reset, an
/// operator's stop) must not cost the episodes before it.
pub fn train_source_checkpointed(
    env: &EnvChoice,
    training: &SourceTraining,
    checkpoint: Option<Checkpointing<'_>>,
) -> Result<(ModelFile, crate::mbrl::SessionResult)> {
    train_source_observed(env, training, checkpoint, &mut |r| {
        if env.kind == crate::envs::EnvKind::Ur5 {
            // A session on an arm is slow: say where it is.
            eprintln!(
                "episode {}: return {:.2}, {} steps, {:?}",
                r.episode, r.ret, r.steps, r.termination
            );
        }
    })
}

/// [`train_source_checkpointed`] with a hook called after every finished episode
/// (progress display).
pub fn train_source_observed(
    env: &EnvChoice,
    training: &SourceTraining,
    checkpoint: Option<Checkpointing<'_>>,
    on_episode: &mut dyn FnMut(&EpisodeRecord),
) -> Result<(ModelFile, crate::mbrl::SessionResult)> {
    let mut driver = env.build()?;
    let instance = driver.describe();
    let config = SessionConfig {
        method: Method::Scratch,
        ..training.session.clone()
    };
    let mut outcome = run_session(
        driver.as_mut(),
        Vec::new(),
        &[],
        &config,
        checkpoint.map(|c| c.path),
        checkpoint.is_some_and(|c| c.resume),
        on_episode,
    )?;
    if training.final_epochs > 0 {
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(
            crate::mbrl::derive_seed(config.seed, usize::MAX, 9),
        );
        outcome
            .model
            .train(&outcome.buffer, training.final_epochs, &mut rng)
            .context("final training of the source model")?;
    }
    let params = outcome.model.aux().to_params();
    let mut extra = std::collections::BTreeMap::new();
    if let Some(cell) = &training.cell {
        extra.insert("cell".to_string(), cell.clone());
    }
    extra.insert("transitions".into(), outcome.buffer.len().to_string());
    extra.insert(
        "first_success".into(),
        outcome
            .result
            .first_success
            .map_or("none".into(), |f| f.to_string()),
    );
    let metadata = ModelMetadata {
        format_version: transam_models::format::FORMAT_VERSION,
        state_dim: params.state_dim,
        action_dim: params.action_dim,
        hidden: params.hidden_sizes(),
        ensemble_size: params.members.len(),
        bn_eps: params
            .members
            .first()
            .and_then(|m| m.norms.first())
            .map_or(1e-5, |n| n.eps),
        env: EnvironmentMeta {
            driver: instance.driver.clone(),
            phi: instance.phi,
            params: instance.params.clone(),
        },
        created_at: timestamp_rfc3339(std::time::SystemTime::now())?,
        trainer: format!(
            "transam {} source train seed={} episodes={} epochs={}+{}",
            env!("CARGO_PKG_VERSION"),
            config.seed,
            config.episodes,
            config.train_epochs,
            training.final_epochs
        ),
        extra,
    };
    Ok((ModelFile { metadata, params }, outcome.result))
}

/// Trains a source model and writes it atomically to `path`.
pub fn train_source_file(
    env: &EnvChoice,
    training: &SourceTraining,
    path: &Path,
) -> Result<crate::mbrl::SessionResult> {
    train_source_file_checkpointed(env, training, path, None)
}

/// [`train_source_file`] with a checkpoint after every episode; the checkpoint is removed
/// once the model file is written.
pub fn train_source_file_checkpointed(
    env: &EnvChoice,
    training: &SourceTraining,
    path: &Path,
    checkpoint: Option<Checkpointing<'_>>,
) -> Result<crate::mbrl::SessionResult> {
    let (file, result) = train_source_checkpointed(env, training, checkpoint)?;
    write_model_file(path, &file).with_context(|| format!("writing {}", path.display()))?;
    if let Some(c) = checkpoint
        && let Err(e) = std::fs::remove_file(c.path)
        && e.kind() != std::io::ErrorKind::NotFound
    {
        eprintln!(
            "warning: could not remove the checkpoint {}: {e}",
            c.path.display()
        );
    }
    Ok(result)
}
