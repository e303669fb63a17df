//! Reports to the registry through an on-disk outbox, so a lost network loses nothing.
//!
//! `OUT/report/outbox.jsonl` is an append-only log of what the registry must receive, one
//! JSON entry per line: a session's run creation, each of its episodes as it finishes, its
//! completion with θ_agg. `OUT/report/state.json` holds the cursor (how many lines the
//! registry has acknowledged), the registry URL and the run id of every session; it is
//! replaced atomically after every acknowledged line. A [`Sender`] thread delivers lines
//! in order and retries transient failures with exponential backoff; `transam report
//! --resume OUT` delivers whatever is left.
//!
//! Duplicates: re-sending an episode the server already has is answered 200 (same content),
//! so a line whose acknowledgement was lost is simply sent again. Run creation is made safe
//! by a report key: every create carries `instance.params.report_key` (random per OUT and
//! session), and before creating, the sender looks for an existing run with that key — a
//! create whose response was lost is found instead of created twice. The run id is stored
//! in the state before any episode is sent.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use transam_registry_api::runs::Episode;

use crate::registry::client::{CompletedRun, NewRun, RegistryClient, RegistryError};
use crate::sources::hex;

/// What one outbox line asks the registry to do.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Entry {
    Create(NewRun),
    Episode(Episode),
    Complete(CompletedRun),
}

/// One outbox line: an entry of one session.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Line {
    pub session: u64,
    pub entry: Entry,
}

/// Delivery state, replaced atomically.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct State {
    pub registry: String,
    /// Random key of this OUT; a session's report key is `<key>-s<seed>`.
    pub key: String,
    /// Lines acknowledged by the registry.
    pub sent: usize,
    /// Session seed → registry run id.
    pub runs: BTreeMap<u64, i64>,
}

impl State {
    pub fn report_key(&self, session: u64) -> String {
        format!("{}-s{session}", self.key)
    }
}

/// The outbox directory of an output directory.
pub fn report_dir(out: &Path) -> PathBuf {
    out.join("report")
}

/// The outbox of one output directory.
pub struct Outbox {
    dir: PathBuf,
    log: Mutex<std::fs::File>,
    state: Mutex<State>,
    /// Signalled when a line is appended or the producer finishes.
    wake: Condvar,
    finished: Mutex<bool>,
}

impl Outbox {
    /// Opens the outbox of `out`. `fresh` starts a new one (a new run); otherwise an
    /// existing outbox is continued (resume) or a new one started if there is none.
    pub fn open(out: &Path, registry: &str, fresh: bool) -> Result<Arc<Outbox>> {
        let dir = report_dir(out);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let log_path = dir.join("outbox.jsonl");
        let state_path = dir.join("state.json");
        let state = if !fresh && state_path.exists() {
            let mut s = load_state(&dir)?;
            s.registry = registry.to_string();
            s
        } else {
            let seed = format!(
                "{}:{}:{:?}",
                out.display(),
                std::process::id(),
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .unwrap_or_default()
            );
            let key = hex(&Sha256::digest(seed.as_bytes()))[..16].to_string();
            if log_path.exists() {
                std::fs::remove_file(&log_path)
                    .with_context(|| format!("removing the old {}", log_path.display()))?;
            }
            State {
                registry: registry.to_string(),
                key,
                sent: 0,
                runs: BTreeMap::new(),
            }
        };
        save_state(&dir, &state)?;
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .with_context(|| format!("opening {}", log_path.display()))?;
        Ok(Arc::new(Outbox {
            dir,
            log: Mutex::new(log),
            state: Mutex::new(state),
            wake: Condvar::new(),
            finished: Mutex::new(false),
        }))
    }

    pub fn state(&self) -> State {
        self.state.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Whether the log already holds a create for `session` (resumed runs).
    pub fn has_create(&self, session: u64) -> Result<bool> {
        Ok(read_lines(&self.dir)?
            .iter()
            .any(|l| l.session == session && matches!(l.entry, Entry::Create(_))))
    }

    /// Appends a line and wakes the sender.
    pub fn push(&self, line: &Line) -> Result<()> {
        let mut text = serde_json::to_string(line)?;
        text.push('\n');
        {
            let mut log = self.log.lock().unwrap_or_else(|e| e.into_inner());
            log.write_all(text.as_bytes())
                .context("appending to the report outbox")?;
            log.flush().context("flushing the report outbox")?;
        }
        self.wake.notify_all();
        Ok(())
    }

    /// Tells the sender that no more lines will come.
    pub fn finish(&self) {
        *self.finished.lock().unwrap_or_else(|e| e.into_inner()) = true;
        self.wake.notify_all();
    }

    /// Lines in the log not yet acknowledged.
    pub fn pending(&self) -> Result<usize> {
        let total = read_lines(&self.dir)?.len();
        Ok(total.saturating_sub(self.state().sent))
    }

    fn wait(&self, timeout: Duration) {
        let finished = self.finished.lock().unwrap_or_else(|e| e.into_inner());
        if !*finished {
            let _ = self.wake.wait_timeout(finished, timeout);
        }
    }

    fn is_finished(&self) -> bool {
        *self.finished.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn acknowledge(&self, update: impl FnOnce(&mut State)) -> Result<()> {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        update(&mut state);
        save_state(&self.dir, &state)
    }
}

/// Reads the complete lines of the log (a torn last line from a kill is ignored).
pub fn read_lines(dir: &Path) -> Result<Vec<Line>> {
    let path = dir.join("outbox.jsonl");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let complete = match text.rfind('\n') {
        Some(end) => &text[..end],
        None => return Ok(Vec::new()),
    };
    complete
        .split('\n')
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l).with_context(|| {
                format!("{} line {} is not an outbox entry", path.display(), i + 1)
            })
        })
        .collect()
}

pub fn load_state(dir: &Path) -> Result<State> {
    let path = dir.join("state.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{} is not a report state file", path.display()))
}

fn save_state(dir: &Path, state: &State) -> Result<()> {
    let path = dir.join("state.json");
    let tmp = dir.join("state.json.tmp");
    std::fs::write(&tmp, serde_json::to_vec_pretty(state)?)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("renaming into {}", path.display()))
}

/// Retry policy of the sender.
#[derive(Debug, Clone, Copy)]
pub struct Backoff {
    pub initial: Duration,
    pub max: Duration,
    /// After the producer finished, how long to keep retrying before giving up.
    pub grace: Duration,
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff {
            initial: Duration::from_millis(250),
            max: Duration::from_secs(8),
            grace: Duration::from_secs(30),
        }
    }
}

/// How delivery ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Delivery {
    /// Every line acknowledged.
    Complete,
    /// Gave up on a transient failure after the grace period; lines remain.
    Unsent { pending: usize, last_error: String },
    /// The registry refused a line; retrying will not help without a change.
    Refused { pending: usize, error: String },
}

/// Delivers the outbox until it is drained and the producer finished, or until it must
/// give up. Runs on the calling thread.
pub fn deliver(outbox: &Outbox, client: &RegistryClient, backoff: Backoff) -> Result<Delivery> {
    let mut lines: Vec<Line> = Vec::new();
    let mut delay = backoff.initial;
    let mut finished_at: Option<Instant> = None;
    loop {
        let sent = outbox.state().sent;
        // Read `finished` before the log: the producer pushes its last line before it
        // finishes, so a log read after seeing `finished` holds every line. (Checked the
        // other way round, a line pushed between the read and the check was never sent.)
        let finished = outbox.is_finished();
        if sent >= lines.len() {
            lines = read_lines(&outbox.dir)?;
        }
        if sent >= lines.len() {
            if finished {
                return Ok(Delivery::Complete);
            }
            outbox.wait(Duration::from_millis(200));
            continue;
        }
        match send_line(outbox, client, &lines[sent]) {
            Ok(()) => {
                outbox.acknowledge(|s| s.sent = sent + 1)?;
                delay = backoff.initial;
            }
            Err(e) if e.is_transient() => {
                if outbox.is_finished() {
                    let since = *finished_at.get_or_insert_with(Instant::now);
                    if since.elapsed() >= backoff.grace {
                        return Ok(Delivery::Unsent {
                            pending: lines.len() - sent,
                            last_error: e.message,
                        });
                    }
                }
                std::thread::sleep(delay);
                delay = (delay * 2).min(backoff.max);
            }
            Err(e) => {
                return Ok(Delivery::Refused {
                    pending: lines.len() - sent,
                    error: e.message,
                });
            }
        }
    }
}

fn send_line(outbox: &Outbox, client: &RegistryClient, line: &Line) -> Result<(), RegistryError> {
    let state = outbox.state();
    let known = state.runs.get(&line.session).copied();
    match &line.entry {
        Entry::Create(run) => {
            if known.is_some() {
                return Ok(());
            }
            let key = state.report_key(line.session);
            let existing = client
                .find_runs(
                    &run.target_cell,
                    &run.instance.driver,
                    run.instance.phi,
                    &run.method,
                )?
                .into_iter()
                .find(|r| {
                    r.instance.params.get("report_key").and_then(|v| v.as_str())
                        == Some(key.as_str())
                });
            let id = match existing {
                Some(r) => r.id,
                None => client.create_run(run)?.id,
            };
            outbox
                .acknowledge(|s| {
                    s.runs.insert(line.session, id);
                })
                .map_err(|e| local_error(&e))?;
            Ok(())
        }
        Entry::Episode(ep) => {
            let id = known.ok_or_else(|| missing_run(line.session))?;
            client.append_episode(id, ep).map(|_| ())
        }
        Entry::Complete(body) => {
            let id = known.ok_or_else(|| missing_run(line.session))?;
            match client.complete_run(id, body) {
                Ok(_) => Ok(()),
                // A completion whose acknowledgement was lost: the run is already complete
                // with exactly this content if the server says so on re-read.
                Err(e) if e.status == Some(409) => {
                    let run = client.get_run(id)?;
                    if run.status == "completed" && run.theta_agg.as_ref() == Some(&body.theta_agg)
                    {
                        Ok(())
                    } else {
                        Err(e)
                    }
                }
                Err(e) => Err(e),
            }
        }
    }
}

fn missing_run(session: u64) -> RegistryError {
    RegistryError {
        kind: crate::registry::client::ErrorKind::Permanent,
        status: None,
        message: format!(
            "the outbox has an entry of session {session} before its run was created; the outbox is damaged"
        ),
    }
}

fn local_error(e: &anyhow::Error) -> RegistryError {
    RegistryError {
        kind: crate::registry::client::ErrorKind::Permanent,
        status: None,
        message: format!("saving the report state: {e:#}"),
    }
}

/// A background thread delivering an outbox while the run produces it.
pub struct Sender {
    outbox: Arc<Outbox>,
    handle: std::thread::JoinHandle<Result<Delivery>>,
}

impl Sender {
    pub fn start(outbox: Arc<Outbox>, client: RegistryClient, backoff: Backoff) -> Sender {
        let ob = Arc::clone(&outbox);
        let handle = std::thread::spawn(move || deliver(&ob, &client, backoff));
        Sender { outbox, handle }
    }

    /// Signals the end of the run and waits for delivery to end.
    pub fn finish(self) -> Result<Delivery> {
        self.outbox.finish();
        match self.handle.join() {
            Ok(r) => r,
            Err(_) => bail!("the report sender thread panicked"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(index: u32) -> Line {
        Line {
            session: 3,
            entry: Entry::Episode(Episode {
                index,
                ep_return: -1.5,
                success: false,
                steps: 50,
            }),
        }
    }

    #[test]
    fn lines_survive_reopening_and_a_torn_tail_is_ignored() {
        let out = tempfile::tempdir().unwrap();
        let ob = Outbox::open(out.path(), "http://x", true).unwrap();
        ob.push(&episode(1)).unwrap();
        ob.push(&episode(2)).unwrap();
        ob.acknowledge(|s| {
            s.sent = 1;
            s.runs.insert(3, 42);
        })
        .unwrap();
        drop(ob);
        // A kill in the middle of an append leaves a partial last line.
        let log = report_dir(out.path()).join("outbox.jsonl");
        let mut text = std::fs::read_to_string(&log).unwrap();
        text.push_str("{\"session\":3,\"entry\":{\"epi");
        std::fs::write(&log, text).unwrap();
        let lines = read_lines(&report_dir(out.path())).unwrap();
        let as_json = |l: &[Line]| serde_json::to_value(l).unwrap();
        assert_eq!(as_json(&lines), as_json(&[episode(1), episode(2)]));
        let reopened = Outbox::open(out.path(), "http://y", false).unwrap();
        let state = reopened.state();
        assert_eq!(
            (
                state.sent,
                state.runs.get(&3).copied(),
                state.registry.as_str()
            ),
            (1, Some(42), "http://y")
        );
        // A fresh outbox forgets the old one and gets a new key.
        let fresh = Outbox::open(out.path(), "http://y", true).unwrap();
        assert_eq!(fresh.state().sent, 0);
        assert_ne!(fresh.state().key, state.key);
        assert!(read_lines(&report_dir(out.path())).unwrap().is_empty());
    }

    #[test]
    fn a_damaged_line_in_the_middle_is_an_error_naming_it() {
        let out = tempfile::tempdir().unwrap();
        let dir = report_dir(out.path());
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("outbox.jsonl"), "garbage\n").unwrap();
        let err = read_lines(&dir).unwrap_err().to_string();
        assert!(err.contains("line 1"), "{err}");
    }
}
