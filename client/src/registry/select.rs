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
use transam_models::dynamics::Batch;
use transam_registry_api::models::ModelRecord;
use transam_registry_api::runs::{SelectionCandidate, SourceSelection};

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
        .predict(Batch::mean(&data.states, &data.actions), &mut predicted)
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

/// Reads a best-fit ranking written by `transam pull --select best-fit` and turns it into
/// the `selection` of the run report, after checking it against the run: the same target
/// (driver and φ), well-formed digests, finite non-negative errors in ranking order, and
/// every source of the run among the ranked candidates. Every error names the file.
pub fn load_selection(
    path: &Path,
    target_driver: &str,
    target_phi: f64,
    sources: &[String],
) -> Result<SourceSelection> {
    let name = path.display();
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--selection {name}: cannot read the ranking"))?;
    let ranking: Ranking = serde_json::from_str(&text).with_context(|| {
        format!("--selection {name}: not a ranking written by `transam pull --select best-fit`")
    })?;
    selection_from_ranking(&ranking, target_driver, target_phi, sources)
        .with_context(|| format!("--selection {name}"))
}

/// The checks of [`load_selection`] on a parsed ranking (errors name the JSON field).
pub fn selection_from_ranking(
    ranking: &Ranking,
    target_driver: &str,
    target_phi: f64,
    sources: &[String],
) -> Result<SourceSelection> {
    if ranking.target_driver != target_driver {
        bail!(
            "target_driver is {:?} but this run's target is {target_driver:?}",
            ranking.target_driver
        );
    }
    if !ranking.target_phi.is_finite() || (ranking.target_phi - target_phi).abs() > 1e-9 {
        bail!(
            "target_phi is {} but this run's target has φ = {target_phi}",
            ranking.target_phi
        );
    }
    if ranking.candidates.is_empty() {
        bail!("candidates is empty");
    }
    if i64::try_from(ranking.seed).is_err() {
        bail!("seed {} is larger than {}", ranking.seed, i64::MAX);
    }
    let transitions = u32::try_from(ranking.transitions)
        .ok()
        .filter(|&t| t > 0)
        .with_context(|| {
            format!(
                "transitions must be between 1 and {}, got {}",
                u32::MAX,
                ranking.transitions
            )
        })?;
    let mut candidates = Vec::with_capacity(ranking.candidates.len());
    let mut previous = 0.0f64;
    for (i, c) in ranking.candidates.iter().enumerate() {
        let well_formed = c.digest.len() == 64
            && c.digest
                .bytes()
                .all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'));
        if !well_formed {
            bail!(
                "candidates[{i}].digest {:?} is not a sha256 digest (64 lowercase hex digits)",
                c.digest
            );
        }
        if ranking.candidates[..i].iter().any(|o| o.digest == c.digest) {
            bail!("candidates[{i}].digest {} is listed twice", c.digest);
        }
        if !c.error.is_finite() || c.error < 0.0 {
            bail!(
                "candidates[{i}].error is {}; a one-step error is a finite number ≥ 0",
                c.error
            );
        }
        if c.error < previous {
            bail!(
                "candidates[{i}].error {} is smaller than the error before it ({previous}): the candidates must be best first",
                c.error
            );
        }
        previous = c.error;
        candidates.push(SelectionCandidate {
            rank: u32::try_from(i + 1)?,
            digest: c.digest.clone(),
            one_step_error: Some(c.error),
        });
    }
    if let Some((i, s)) = sources
        .iter()
        .enumerate()
        .find(|(_, s)| !ranking.candidates.iter().any(|c| &c.digest == *s))
    {
        bail!(
            "source {} (--sources entry {}) is not among the ranked candidates: the ranking belongs to another pull",
            s,
            i + 1
        );
    }
    Ok(SourceSelection {
        method: "best-fit".into(),
        seed: Some(ranking.seed),
        transitions: Some(transitions),
        candidates,
    })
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
            yanked: None,
            kind: "source".into(),
            parents: vec![],
            depth: 0,
            yanked_ancestors: vec![],
            run: None,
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

    fn ranking(errors: &[f64]) -> Ranking {
        Ranking {
            target_driver: "sim".into(),
            target_phi: 0.3,
            seed: 7,
            transitions: 99,
            candidates: errors
                .iter()
                .enumerate()
                .map(|(i, &error)| Ranked {
                    digest: format!("{:064x}", i + 1),
                    phi: 0.1 * i as f64,
                    cell: format!("line-{i}"),
                    error,
                })
                .collect(),
        }
    }

    #[test]
    fn a_ranking_becomes_the_reported_selection() {
        let r = ranking(&[0.01, 0.02, 0.5]);
        let sources = vec![
            r.candidates[1].digest.clone(),
            r.candidates[0].digest.clone(),
        ];
        let s = selection_from_ranking(&r, "sim", 0.3, &sources).unwrap();
        assert_eq!(s.method, "best-fit");
        assert_eq!((s.seed, s.transitions), (Some(7), Some(99)));
        let ranks: Vec<u32> = s.candidates.iter().map(|c| c.rank).collect();
        assert_eq!(ranks, [1, 2, 3]);
        assert_eq!(s.candidates[2].one_step_error, Some(0.5));
        assert_eq!(s.candidates[0].digest, r.candidates[0].digest);
    }

    #[test]
    fn a_ranking_that_does_not_fit_the_run_is_refused_naming_the_field() {
        let ok = ranking(&[0.01, 0.02]);
        let src = vec![ok.candidates[0].digest.clone()];
        let err = |r: &Ranking, driver: &str, phi: f64, s: &[String]| {
            selection_from_ranking(r, driver, phi, s)
                .unwrap_err()
                .to_string()
        };
        assert!(err(&ok, "ur5", 0.3, &src).contains("target_driver"));
        assert!(err(&ok, "sim", 0.0, &src).contains("target_phi"));
        assert!(err(&ok, "sim", 0.3, &["f".repeat(64)]).contains("not among the ranked"));
        let mut bad = ok.clone();
        bad.candidates[1].error = -1.0;
        assert!(err(&bad, "sim", 0.3, &src).contains("candidates[1].error"));
        let mut bad = ok.clone();
        bad.candidates[1].error = f64::NAN;
        assert!(err(&bad, "sim", 0.3, &src).contains("candidates[1].error"));
        let unsorted = ranking(&[0.5, 0.1]);
        assert!(err(&unsorted, "sim", 0.3, &src).contains("best first"));
        let mut bad = ok.clone();
        bad.candidates[0].digest = "ABC".into();
        assert!(err(&bad, "sim", 0.3, &[]).contains("candidates[0].digest"));
        let mut bad = ok.clone();
        bad.candidates[1].digest = bad.candidates[0].digest.clone();
        assert!(err(&bad, "sim", 0.3, &[]).contains("twice"));
        let mut bad = ok.clone();
        bad.transitions = 0;
        assert!(err(&bad, "sim", 0.3, &src).contains("transitions"));
        let empty = ranking(&[]);
        assert!(err(&empty, "sim", 0.3, &[]).contains("empty"));
    }

    #[test]
    fn a_malformed_file_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rank.json");
        std::fs::write(&path, "{\"candidates\": 3}").unwrap();
        let e = format!("{:#}", load_selection(&path, "sim", 0.3, &[]).unwrap_err());
        assert!(e.contains("rank.json"), "{e}");
        let missing = dir.path().join("missing.json");
        let e = format!(
            "{:#}",
            load_selection(&missing, "sim", 0.3, &[]).unwrap_err()
        );
        assert!(e.contains("missing.json"), "{e}");
    }
}
