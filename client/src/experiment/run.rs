//! Running the sessions of a setting (target instance, sources, method), or of many
//! settings at once, in parallel.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::envs::EnvChoice;
use crate::learned::{KeepModels, session_model_path};
use crate::mbrl::{EpisodeRecord, SessionConfig, SessionResult, fingerprint, run_session};
use crate::removed::RemovedOption;
use crate::sources::LoadedSource;

/// One setting, run for `seeds` sessions with session seeds `first_seed..first_seed+seeds`.
pub struct RunSpec<'a> {
    pub env: EnvChoice,
    pub sources: &'a [LoadedSource],
    pub session: SessionConfig,
    pub first_seed: u64,
    pub seeds: usize,
    /// Directory for per-session checkpoints (`session-<seed>.ckpt`, replaced by the
    /// compact `session-<seed>.result.json` once the session has finished); none disables
    /// them.
    pub checkpoint_dir: Option<PathBuf>,
    pub resume: bool,
    /// Short name shown on the progress line.
    pub name: String,
    /// Run the sessions one after another instead of in parallel (a real arm runs one at a
    /// time: `EnvKind::one_session_at_a_time`); the pool's threads then all go to the one
    /// session's planner, which predicts on them (sources, members, row blocks).
    pub one_at_a_time: bool,
    /// Keep each session's learned model as an aggregate file (`learned`), written when
    /// the session ends; a finished session resumed without it is an error.
    pub keep_models: Option<KeepModels>,
}

/// Progress shown while sessions run: a bar on a terminal, plain lines otherwise.
pub struct Progress {
    bar: ProgressBar,
    plain: bool,
    done: Mutex<u64>,
    total: u64,
}

impl Progress {
    pub fn new(total_episodes: u64, label: &str) -> Progress {
        let plain = !std::io::stderr().is_terminal();
        let bar = if plain {
            ProgressBar::hidden()
        } else {
            let bar = ProgressBar::new(total_episodes);
            if let Ok(style) = ProgressStyle::with_template(
                "{prefix:>12} [{bar:40}] {pos}/{len} episodes {elapsed_precise} (eta {eta}) {msg}",
            ) {
                bar.set_style(style.progress_chars("=> "));
            }
            bar.set_prefix(label.to_string());
            bar
        };
        Progress {
            bar,
            plain,
            done: Mutex::new(0),
            total: total_episodes,
        }
    }

    /// Counts one finished episode.
    pub fn episode(&self) {
        self.bar.inc(1);
    }

    /// Reports one finished session.
    pub fn session(&self, name: &str, result: &SessionResult) {
        let first = result
            .first_success
            .map_or("never".to_string(), |f| f.to_string());
        let line = format!(
            "{name}: session seed {} done, first success {first}",
            result.seed
        );
        if self.plain {
            let mut done = self.done.lock().unwrap_or_else(|e| e.into_inner());
            *done += result.episodes.len() as u64;
            eprintln!("[{}/{} episodes] {line}", *done, self.total);
        } else {
            self.bar.set_message(line);
        }
    }

    /// Prints a line to stderr without breaking the bar.
    pub fn println(&self, line: &str) {
        if self.plain {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// Runs every session of `spec` on the current rayon pool, results in seed order, with a
/// hook called after every finished episode with the session seed (streaming reports to
/// the registry).
pub fn run_sessions_with(
    spec: &RunSpec<'_>,
    progress: &Progress,
    on_episode: &(dyn Fn(u64, &EpisodeRecord) + Sync),
) -> Result<Vec<SessionResult>> {
    create_checkpoint_dir(spec)?;
    let run = |i: u64| run_one(spec, spec.first_seed + i, progress, on_episode);
    if spec.one_at_a_time {
        (0..spec.seeds as u64).map(run).collect()
    } else {
        (0..spec.seeds as u64).into_par_iter().map(run).collect()
    }
}

/// The sessions of several settings as one pool of work, so no core idles while the last
/// sessions of a setting finish (an experiment's settings are independent, and a session
/// does not depend on what ran beside it). Results per spec, in seed order.
pub fn run_many(specs: &[RunSpec<'_>], progress: &Progress) -> Result<Vec<Vec<SessionResult>>> {
    run_many_with(specs, progress, &|_, _, _| {})
}

/// [`run_many`] with a hook called after every finished episode with the index of the
/// spec and the session seed (streaming reports of several methods to the registry).
pub fn run_many_with(
    specs: &[RunSpec<'_>],
    progress: &Progress,
    on_episode: &(dyn Fn(usize, u64, &EpisodeRecord) + Sync),
) -> Result<Vec<Vec<SessionResult>>> {
    // Refused before any directory is made, so a refusal leaves nothing behind.
    if let Some(spec) = specs.iter().find(|s| s.one_at_a_time) {
        bail!(
            "{}: sessions that must run one at a time cannot share a pool with others",
            spec.name
        );
    }
    for spec in specs {
        create_checkpoint_dir(spec)?;
    }
    let jobs: Vec<(usize, u64)> = specs
        .iter()
        .enumerate()
        .flat_map(|(i, spec)| (0..spec.seeds as u64).map(move |s| (i, spec.first_seed + s)))
        .collect();
    let mut results = jobs
        .into_par_iter()
        .map(|(i, seed)| {
            run_one(&specs[i], seed, progress, &|seed, record| {
                on_episode(i, seed, record)
            })
        })
        .collect::<Result<Vec<_>>>()?
        .into_iter();
    Ok(specs
        .iter()
        .map(|spec| results.by_ref().take(spec.seeds).collect())
        .collect())
}

fn create_checkpoint_dir(spec: &RunSpec<'_>) -> Result<()> {
    if let Some(dir) = &spec.checkpoint_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    Ok(())
}

/// One session of `spec` with session seed `seed`.
fn run_one(
    spec: &RunSpec<'_>,
    seed: u64,
    progress: &Progress,
    on_episode: &(dyn Fn(u64, &EpisodeRecord) + Sync),
) -> Result<SessionResult> {
    let source_ids: Vec<String> = spec.sources.iter().map(|s| s.digest.clone()).collect();
    let mut env = spec.env.build()?;
    let sources = spec
        .sources
        .iter()
        .map(LoadedSource::instantiate)
        .collect::<Result<Vec<_>>>()?;
    let config = SessionConfig {
        seed,
        ..spec.session.clone()
    };
    let ckpt = spec
        .checkpoint_dir
        .as_deref()
        .map(|d| checkpoint_path(d, seed));
    let finished = spec
        .checkpoint_dir
        .as_deref()
        .map(|d| finished_path(d, seed));
    let instance = env.describe();
    let print = fingerprint(&config, &instance, &source_ids)?;
    if spec.resume
        && let Some(path) = &finished
        && path.exists()
    {
        let result = FinishedSession::load(path, &print, |stored| {
            crate::removed::diagnose(&config, &instance, &source_ids, stored)
        })?;
        if let Some(keep) = &spec.keep_models {
            let model = session_model_path(&keep.dir, seed);
            if !model.exists() {
                bail!(
                    "{}: session seed {seed} finished without keeping its model ({} is \
                     missing); run it again without --resume",
                    spec.name,
                    model.display()
                );
            }
        }
        progress.session(&spec.name, &result);
        return Ok(result);
    }
    let outcome = run_session(
        env.as_mut(),
        sources,
        &source_ids,
        &config,
        ckpt.as_deref(),
        spec.resume,
        &mut |record| {
            on_episode(seed, record);
            progress.episode()
        },
    )
    .with_context(|| format!("{}: session seed {seed}", spec.name))?;
    if let Some(keep) = &spec.keep_models {
        keep.write(&outcome.model, &source_ids, &instance, &config)
            .with_context(|| format!("{}: keeping session seed {seed}'s model", spec.name))?;
    }
    let result = outcome.result;
    if let (Some(path), Some(ckpt)) = (&finished, &ckpt) {
        FinishedSession {
            format: FINISHED_FORMAT.into(),
            fingerprint: print,
            result: result.clone(),
        }
        .save(path)?;
        // The result is all a finished session is resumed for; the checkpoint (replay
        // buffer and model state, ~9 MB) goes.
        if ckpt.exists() {
            std::fs::remove_file(ckpt).with_context(|| format!("removing {}", ckpt.display()))?;
        }
    }
    progress.session(&spec.name, &result);
    Ok(result)
}

const FINISHED_FORMAT: &str = "transam-finished-session-v1";

/// What a finished session keeps: its result and the fingerprint of the session that made
/// it (the same as its checkpoint's), so it is never taken for another session's.
#[derive(serde::Serialize, serde::Deserialize)]
struct FinishedSession {
    format: String,
    fingerprint: String,
    result: SessionResult,
}

impl FinishedSession {
    fn save(&self, path: &Path) -> Result<()> {
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, serde_json::to_vec(self)?)
            .with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))
    }

    /// The result in `path`, refused unless its session's fingerprint is `fingerprint`;
    /// `removed` says which removed option, if any, a file with another fingerprint was
    /// written with ([`crate::removed::diagnose`]).
    fn load(
        path: &Path,
        fingerprint: &str,
        removed: impl FnOnce(&str) -> Result<Option<(&'static RemovedOption, &'static str)>>,
    ) -> Result<SessionResult> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let finished: FinishedSession = serde_json::from_slice(&bytes).map_err(|e| {
            anyhow::anyhow!(
                "{} is corrupt ({e}); delete it to run the session again",
                path.display()
            )
        })?;
        if finished.format != FINISHED_FORMAT {
            anyhow::bail!(
                "{} is a {:?} file, this transam reads {FINISHED_FORMAT:?}; delete it to run the session again",
                path.display(),
                finished.format
            );
        }
        if finished.fingerprint != fingerprint {
            if let Some((option, _)) = removed(&finished.fingerprint)? {
                return Err(option.refusal(path));
            }
            anyhow::bail!(
                "{} belongs to a different session (other config, instance or sources); \
                 remove it or run without --resume",
                path.display()
            );
        }
        Ok(finished.result)
    }
}

/// Where a finished session's result is kept.
pub fn finished_path(dir: &Path, seed: u64) -> PathBuf {
    dir.join(format!("session-{seed}.result.json"))
}

pub fn checkpoint_path(dir: &Path, seed: u64) -> PathBuf {
    dir.join(format!("session-{seed}.ckpt"))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use std::sync::Mutex;

    use super::*;
    use crate::cli::common::session_args;
    use crate::envs::EnvKind;
    use crate::mbrl::Method;

    fn spec(one_at_a_time: bool) -> RunSpec<'static> {
        let session = session_args(&[
            "--episodes",
            "2",
            "--hidden",
            "16",
            "--members",
            "2",
            "--train-epochs",
            "1",
            "--samples",
            "20",
            "--elites",
            "5",
            "--iterations",
            "1",
        ]);
        RunSpec {
            env: EnvChoice {
                kind: EnvKind::Sim,
                phi: 0.3,
                cell: None,
            },
            sources: &[],
            session: session.to_config(Method::Scratch, 0),
            first_seed: 0,
            seeds: 3,
            checkpoint_dir: None,
            resume: false,
            name: "test".into(),
            one_at_a_time,
            keep_models: None,
        }
    }

    #[test]
    fn sessions_one_at_a_time_run_in_seed_order_with_every_thread_and_the_same_results() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let progress = Progress::new(6, "test");
        let log = Mutex::new(Vec::new());
        let one = pool
            .install(|| {
                run_sessions_with(&spec(true), &progress, &|seed, record| {
                    let threads = rayon::current_num_threads();
                    log.lock().unwrap().push((seed, record.episode, threads));
                })
            })
            .unwrap();
        let log = log.into_inner().unwrap();
        let order: Vec<(u64, usize)> = log.iter().map(|&(s, e, _)| (s, e)).collect();
        assert_eq!(order, [(0, 1), (0, 2), (1, 1), (1, 2), (2, 1), (2, 2)]);
        // The planner of the one running session has the whole pool.
        assert!(log.iter().all(|&(_, _, threads)| threads == 2), "{log:?}");
        let side_by_side = pool
            .install(|| run_sessions_with(&spec(false), &progress, &|_, _| {}))
            .unwrap();
        let episodes =
            |r: &[SessionResult]| r.iter().map(|s| s.episodes.clone()).collect::<Vec<_>>();
        assert_eq!(episodes(&one), episodes(&side_by_side));
        // A pool shared with other settings cannot keep sessions one at a time.
        let err = run_many(&[spec(true)], &progress).unwrap_err();
        assert!(err.to_string().contains("one at a time"), "{err}");
    }
}
