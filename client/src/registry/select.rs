//! Choosing K source models for a target from the registry's candidates: by metadata
//! (`nearest` φ) or by data (`best-fit`: one-step prediction error on one random-action
//! episode of the target).

use std::path::Path;

use anyhow::{Context, Result, bail};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use transam_env::Environment;
use transam_models::data::Transitions;
use transam_registry::models::ModelRecord;

use crate::sources::LoadedSource;

/// One line of a listing of what exists, for error messages.
pub fn describe(models: &[ModelRecord]) -> String {
    if models.is_empty() {
        return "none".into();
    }
    models
        .iter()
        .map(|m| {
            format!(
                "{} φ={:+.3} cell={}",
                &m.digest[..12.min(m.digest.len())],
                m.phi,
                m.cell
            )
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// The K candidates whose φ is closest to `phi` (ties: older upload first, then digest).
pub fn nearest(candidates: &[ModelRecord], phi: f64, k: usize) -> Result<Vec<ModelRecord>> {
    check_k(candidates, k)?;
    let mut sorted: Vec<&ModelRecord> = candidates.iter().collect();
    sorted.sort_by(|a, b| {
        (a.phi - phi)
            .abs()
            .total_cmp(&(b.phi - phi).abs())
            .then_with(|| a.created_at.cmp(&b.created_at))
            .then_with(|| a.digest.cmp(&b.digest))
    });
    Ok(sorted.into_iter().take(k).cloned().collect())
}

pub fn check_k(candidates: &[ModelRecord], k: usize) -> Result<()> {
    if k == 0 {
        bail!("--k must be at least 1");
    }
    if k > candidates.len() {
        bail!(
            "--k {k} but the registry has only {} matching model(s): {}",
            candidates.len(),
            describe(candidates)
        );
    }
    Ok(())
}

/// One candidate's one-step prediction error on the target's data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ranked {
    pub digest: String,
    pub phi: f64,
    pub cell: String,
    /// Mean squared error of predicted vs real next state, over steps and state dims.
    pub error: f64,
}

/// The best-fit ranking as written to disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ranking {
    pub target_driver: String,
    pub target_phi: f64,
    /// Seed of the random-action episode.
    pub seed: u64,
    pub transitions: usize,
    /// Best first.
    pub candidates: Vec<Ranked>,
}

/// One episode of uniformly random actions on the target, seeded.
pub fn random_episode(env: &mut dyn Environment, seed: u64) -> Result<Transitions> {
    let spec = env.spec().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut state = env
        .reset(seed)
        .context("resetting the target for the best-fit episode")?;
    let mut data = Transitions::new(spec.state_dim, spec.action_dim);
    let mut action = vec![0.0f32; spec.action_dim];
    for _ in 0..spec.max_steps {
        for (i, v) in action.iter_mut().enumerate() {
            *v = rng.random_range(spec.action_low[i]..=spec.action_high[i]);
        }
        let step = env
            .step(&action)
            .context("stepping the target in the best-fit episode")?;
        data.push(&state, &action, &step.state)?;
        state = step.state;
        if step.done {
            break;
        }
    }
    Ok(data)
}

/// Mean squared one-step error of a source on `data` (mean prediction over members).
pub fn one_step_error(source: &LoadedSource, data: &Transitions) -> Result<f64> {
    let mut model = source.instantiate()?;
    let mut predicted = vec![0.0f32; data.next_states.len()];
    model
        .predict(&data.states, &data.actions, &[], &mut predicted)
        .with_context(|| format!("predicting with source {}", source.path.display()))?;
    let n = predicted.len().max(1) as f64;
    Ok(predicted
        .iter()
        .zip(&data.next_states)
        .map(|(p, r)| {
            let e = f64::from(*p) - f64::from(*r);
            e * e
        })
        .sum::<f64>()
        / n)
}

/// Ranks downloaded candidates (`(record, local path)`) by one-step error, best first.
pub fn rank(
    candidates: &[(ModelRecord, std::path::PathBuf)],
    data: &Transitions,
) -> Result<Vec<Ranked>> {
    let mut out = Vec::with_capacity(candidates.len());
    for (record, path) in candidates {
        let source = LoadedSource::load(path)?;
        let error = one_step_error(&source, data)?;
        if !error.is_finite() {
            bail!(
                "source {} predicts non-finite states on the target",
                record.digest
            );
        }
        out.push(Ranked {
            digest: record.digest.clone(),
            phi: record.phi,
            cell: record.cell.clone(),
            error,
        });
    }
    out.sort_by(|a, b| {
        a.error
            .total_cmp(&b.error)
            .then_with(|| a.digest.cmp(&b.digest))
    });
    Ok(out)
}

pub fn write_ranking(path: &Path, ranking: &Ranking) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let text = serde_json::to_string_pretty(ranking)?;
    std::fs::write(path, text).with_context(|| format!("writing the ranking {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(digest: &str, phi: f64) -> ModelRecord {
        ModelRecord {
            digest: digest.into(),
            size_bytes: 1,
            cell: "c".into(),
            description: String::new(),
            tags: vec![],
            aliases: vec![],
            driver: "sim".into(),
            phi,
            state_dim: 6,
            action_dim: 2,
            hidden: vec![16],
            ensemble_size: 2,
            environment: serde_json::Value::Null,
            metadata: Default::default(),
            uploaded_by: "t".into(),
            created_at: "2026-01-01T00:00:00Z".into(),
            download_url: String::new(),
        }
    }

    #[test]
    fn nearest_takes_the_closest_orientations() {
        let all = [
            record("a", -0.6),
            record("b", 0.6),
            record("c", 0.2),
            record("d", 1.2),
        ];
        let chosen = nearest(&all, 0.3, 2).unwrap();
        let digests: Vec<&str> = chosen.iter().map(|m| m.digest.as_str()).collect();
        assert_eq!(digests, ["c", "b"]);
    }

    #[test]
    fn k_larger_than_the_candidates_lists_what_exists() {
        let all = [record("aaaa", -0.6)];
        let err = nearest(&all, 0.0, 2).unwrap_err().to_string();
        assert!(err.contains("only 1 matching"), "{err}");
        assert!(err.contains("aaaa"), "{err}");
        assert!(nearest(&all, 0.0, 0).is_err());
    }
}
