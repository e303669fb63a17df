//! The model a session learned, kept as an aggregate model file over the session's sources:
//! what `transam run --publish` uploads and what the fleet experiment's later cells build on.
//!
//! The file is written when the session ends, before its result is, so a session that
//! finished with its model kept always has the file (`session-<seed>.safetensors` in the
//! directory given). It names its parents by the digests the session was built with, in
//! θ_agg's row order, and carries the cell's name as `cell` metadata, the way a line's
//! source does. Loading it needs the parents beside it (the cache's layout); uploading it
//! does not, since the registry checks them itself.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use transam_env::InstanceDescription;
use transam_models::format::{
    AggregateFile, EnvironmentMeta, timestamp_rfc3339, write_aggregate, write_file_atomically,
};
use transam_models::transam::TransAm;

use crate::mbrl::SessionConfig;

/// Where and as whom finished sessions keep their models.
#[derive(Debug, Clone)]
pub struct KeepModels {
    pub dir: PathBuf,
    /// The cell's name, stored as the files' `cell` metadata.
    pub cell: String,
}

/// The file a session with `seed` keeps its model in.
pub fn session_model_path(dir: &Path, seed: u64) -> PathBuf {
    dir.join(format!("session-{seed}.safetensors"))
}

impl KeepModels {
    /// Writes `model`, learned by the session `config` on `instance` over the sources
    /// with digests `parents`, atomically to [`session_model_path`].
    pub fn write(
        &self,
        model: &TransAm,
        parents: &[String],
        instance: &InstanceDescription,
        config: &SessionConfig,
    ) -> Result<PathBuf> {
        if parents.is_empty() {
            bail!(
                "a {} session learns no aggregate (it has no sources), so it keeps no model",
                config.method.name()
            );
        }
        let env = EnvironmentMeta {
            driver: instance.driver.clone(),
            phi: instance.phi,
            params: instance.params.clone(),
        };
        let trainer = format!(
            "transam {} run method={} seed={} episodes={}",
            env!("CARGO_PKG_VERSION"),
            config.method.name(),
            config.seed,
            config.episodes
        );
        let mut file = AggregateFile::from_model(
            model,
            parents.to_vec(),
            env,
            timestamp_rfc3339(std::time::SystemTime::now())?,
            trainer,
        )?;
        file.metadata
            .extra
            .insert("cell".to_string(), self.cell.clone());
        let bytes = write_aggregate(&file)?;
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("creating {}", self.dir.display()))?;
        let path = session_model_path(&self.dir, config.seed);
        write_file_atomically(&path, &bytes)?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use transam_models::Dynamics;
    use transam_models::dynamics::Batch;

    use super::*;
    use crate::cli::common::session_args;
    use crate::envs::{EnvChoice, EnvKind};
    use crate::mbrl::{Method, run_session};
    use crate::sources::{LoadedSource, model_file_in};
    use crate::training::{SourceSettings, train_source_file};

    fn sim(phi: f64) -> EnvChoice {
        EnvChoice {
            kind: EnvKind::Sim,
            phi,
            cell: None,
        }
    }

    /// What the cell publishes is what it planned with: the kept file, read back with its
    /// parents beside it, predicts bit for bit what the session's final model predicts,
    /// for every member.
    #[test]
    fn the_kept_model_predicts_what_the_session_learned_bit_for_bit() {
        let mut argv = vec!["--episodes", "2"];
        argv.extend_from_slice(&transam_testkit::session::TINY);
        let session = session_args(&argv);
        let dir = tempfile::tempdir().unwrap();
        let mut parents = Vec::new();
        for (i, phi) in [-0.6, 0.6].into_iter().enumerate() {
            let scratch = session.to_config(Method::Scratch, i as u64);
            let training = SourceSettings {
                episodes: 2,
                final_epochs: 1,
                hidden: 16,
            }
            .training(&scratch, "line");
            let tmp = dir.path().join("source.safetensors");
            train_source_file(&sim(phi), &training, &tmp).unwrap();
            let source = LoadedSource::load(&tmp).unwrap();
            std::fs::rename(&tmp, model_file_in(dir.path(), &source.digest)).unwrap();
            parents.push(source);
        }
        let digests: Vec<String> = parents.iter().map(|p| p.digest.clone()).collect();
        let config = session.to_config(Method::Transam, 7);
        let mut env = sim(0.1).build().unwrap();
        let instance = env.describe();
        let models = parents.iter().map(|p| p.instantiate().unwrap()).collect();
        let mut outcome = run_session(
            env.as_mut(),
            models,
            &digests,
            &config,
            None,
            false,
            &mut |_| {},
        )
        .unwrap();
        let keep = KeepModels {
            dir: dir.path().to_path_buf(),
            cell: "cell-1".into(),
        };
        let path = keep
            .write(&outcome.model, &digests, &instance, &config)
            .unwrap();
        let kept = LoadedSource::load(&path).unwrap();
        assert_eq!(kept.metadata().extra.get("cell").unwrap(), "cell-1");
        let mut read_back = kept.instantiate().unwrap();

        let (d, a) = (read_back.state_dim(), read_back.action_dim());
        let rows = 4 * read_back.ensemble_size();
        let states: Vec<f32> = (0..rows * d).map(|i| (i as f32 * 0.37).sin()).collect();
        let actions: Vec<f32> = (0..rows * a).map(|i| (i as f32 * 0.11).cos()).collect();
        let members: Vec<u32> = (0..rows as u32)
            .map(|r| r % read_back.ensemble_size() as u32)
            .collect();
        let mut want = vec![0.0f32; rows * d];
        let mut got = vec![1.0f32; rows * d];
        outcome
            .model
            .predict(Batch::new(&states, &actions, &members), &mut want)
            .unwrap();
        read_back
            .predict(Batch::new(&states, &actions, &members), &mut got)
            .unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got), bits(&want));

        // Without its parents beside it, the file is still uploadable but not loadable.
        let lone = tempfile::tempdir().unwrap();
        let copy = lone.path().join("session-7.safetensors");
        std::fs::copy(&path, &copy).unwrap();
        let err = LoadedSource::load(&copy).unwrap_err();
        assert!(format!("{err:#}").contains(&digests[0]), "{err:#}");
    }
}
