//! Steps 2 and 3 of the demo: the factory lines' source models — a verified cached file,
//! or learned now exactly as `transam experiment` learns them — pushed to the registry,
//! each with the token of its own line.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use transam_models::format::write_model_file;

use super::{DemoConfig, first_text};
use crate::envs::{EnvChoice, EnvKind};
use crate::experiment::run::Progress;
use crate::mbrl::{SessionConfig, SessionResult};
use crate::registry::RegistryClient;
use crate::registry::push::{PushOptions, push_file};
use crate::sources::{LoadedSource, hex};
use crate::training::{SourceSettings, SourceTraining, source_seed, train_source_observed};

/// How a source model was obtained.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceOrigin {
    /// A verified cached file.
    Reused,
    /// Nothing cached: learned now.
    Trained,
    /// The cached file failed verification (the reason); learned again.
    Relearned(String),
}

/// One factory line's source model.
pub struct Line {
    pub cell: String,
    pub phi: f64,
    env: EnvChoice,
    training: SourceTraining,
    pub path: PathBuf,
    pub origin: SourceOrigin,
}

/// The name of the factory line of orientation `i` of `config.source_phis` (`line-a`,
/// `line-b`, …): the principal of its token and the `cell` of its model.
pub fn line_name(i: usize) -> Result<String> {
    let letter = char::from(b'a' + u8::try_from(i)?);
    Ok(format!("line-{letter}"))
}

/// One line per orientation of `config.source_phis`, its cached file verified (a file that
/// fails is removed, to be learned again).
pub fn plan(config: &DemoConfig, session: &SessionConfig, demo_cache: &Path) -> Result<Vec<Line>> {
    let mut lines = Vec::new();
    for (i, &phi) in config.source_phis.iter().enumerate() {
        let cell = line_name(i)?;
        let mut training = SourceSettings {
            episodes: config.source_episodes,
            hidden: config.hidden,
            ..SourceSettings::DEFAULT
        }
        .training(session, &cell);
        // The seed the experiment learns this orientation's source with.
        training.session.seed = source_seed(phi);
        let env = EnvChoice {
            kind: EnvKind::Sim,
            phi,
            cell: None,
        };
        let key = source_key(&env, &training)?;
        let path = demo_cache.join(format!("source-{cell}-phi{phi:+.2}-{key}.safetensors"));
        let origin = match verify_cached(&path, phi)? {
            Cached::Good => SourceOrigin::Reused,
            Cached::Missing => SourceOrigin::Trained,
            Cached::Bad(reason) => {
                eprintln!(
                    "  cached source {} failed verification ({reason}); relearning it",
                    path.display()
                );
                remove_if_exists(&path)?;
                remove_if_exists(&sidecar(&path))?;
                SourceOrigin::Relearned(reason)
            }
        };
        lines.push(Line {
            cell,
            phi,
            env,
            training,
            path,
            origin,
        });
    }
    Ok(lines)
}

/// Learns the sources of `to_train` in parallel in `pool`, each written beside its sha256.
pub fn learn(to_train: &[&Line], pool: &rayon::ThreadPool, progress: &Progress) -> Result<()> {
    let learned: Vec<Result<(f64, SessionResult)>> = pool.install(|| {
        to_train
            .par_iter()
            .map(|l| learn_source(l, progress))
            .collect()
    });
    for (l, r) in to_train.iter().zip(learned) {
        let (seconds, result) = r.with_context(|| format!("learning the source of {}", l.cell))?;
        progress.println(&format!(
            "  {} φ={:+.2}: learned in {seconds:.0} s ({} episodes, first success {}) → {}",
            l.cell,
            l.phi,
            result.episodes.len(),
            first_text(result.first_success),
            l.path.display()
        ));
    }
    Ok(())
}

/// Every line pushes its model with its own token (`clients`, by line name; an identical
/// file already there is not a new model).
pub fn push(
    lines: &[Line],
    clients: &BTreeMap<String, RegistryClient>,
    progress: &Progress,
) -> Result<()> {
    for l in lines {
        let client = clients
            .get(&l.cell)
            .with_context(|| format!("no token for {}", l.cell))?;
        let pushed = push_file(
            client,
            &l.path,
            &PushOptions {
                cell: Some(&l.cell),
                tags: &["demo".to_string()],
                description: Some("transam demo source line"),
                run: None,
            },
        )?;
        progress.println(&format!(
            "  {}: {} ({})",
            l.cell,
            pushed.digest,
            if pushed.created {
                "new"
            } else {
                "already there"
            }
        ));
    }
    Ok(())
}

/// A short key of everything that changes a learned source: the simulator instance (its
/// parameters), the source session (seed, episodes, models, planner), the final epochs,
/// the line's name (stored in the file) and the client version.
fn source_key(env: &EnvChoice, training: &SourceTraining) -> Result<String> {
    let instance = env.build()?.describe();
    let key = serde_json::json!({
        "client": crate::registry::client_version(),
        "driver": instance.driver,
        "phi": instance.phi,
        "params": instance.params,
        "session": training.session,
        "final_epochs": training.final_epochs,
        "cell": training.cell,
    });
    let bytes = serde_json::to_vec(&key).context("the source cache key")?;
    Ok(hex(&Sha256::digest(&bytes))[..16].to_string())
}

/// The sha256 recorded beside a cached source when it was learned.
fn sidecar(path: &Path) -> PathBuf {
    path.with_extension("safetensors.sha256")
}

enum Cached {
    Good,
    Missing,
    Bad(String),
}

/// Whether the cached source at `path` is the file that was learned there: its sha256 as
/// recorded, a valid model file (strict reader), for the expected instance.
fn verify_cached(path: &Path, phi: f64) -> Result<Cached> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Cached::Missing),
        Err(e) => return Ok(Cached::Bad(format!("unreadable: {e}"))),
    };
    let recorded = match std::fs::read_to_string(sidecar(path)) {
        Ok(s) => s.trim().to_string(),
        Err(e) => {
            return Ok(Cached::Bad(format!(
                "no sha256 recorded in {} ({e})",
                sidecar(path).display()
            )));
        }
    };
    let got = hex(&Sha256::digest(&bytes));
    if got != recorded {
        return Ok(Cached::Bad(format!(
            "its sha256 is {got}, but {recorded} was recorded when it was learned"
        )));
    }
    let source = match LoadedSource::load(path) {
        Ok(s) => s,
        Err(e) => return Ok(Cached::Bad(format!("{e:#}"))),
    };
    let env = &source.metadata().env;
    if env.driver != EnvKind::Sim.driver() || (env.phi - phi).abs() > 1e-9 {
        return Ok(Cached::Bad(format!(
            "it was learned on {} φ={}, not sim φ={phi}",
            env.driver, env.phi
        )));
    }
    Ok(Cached::Good)
}

fn remove_if_exists(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("removing {}", path.display())),
    }
}

/// Learns one line's source, writes it and its sha256; returns the seconds it took.
fn learn_source(line: &Line, progress: &Progress) -> Result<(f64, SessionResult)> {
    let t = Instant::now();
    let (file, result) =
        train_source_observed(&line.env, &line.training, None, &mut |_| progress.episode())?;
    write_model_file(&line.path, &file)
        .with_context(|| format!("writing {}", line.path.display()))?;
    let bytes =
        std::fs::read(&line.path).with_context(|| format!("reading {}", line.path.display()))?;
    let digest = hex(&Sha256::digest(&bytes));
    let side = sidecar(&line.path);
    let tmp = side.with_extension("part");
    std::fs::write(&tmp, format!("{digest}\n"))
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &side).with_context(|| format!("renaming into {}", side.display()))?;
    progress.session(&format!("source {} φ={:+.2}", line.cell, line.phi), &result);
    Ok((t.elapsed().as_secs_f64(), result))
}
