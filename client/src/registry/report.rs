//! Reporting a run's sessions to the registry: one registry run per session seed, created
//! up front, its episodes streamed as they finish and θ_agg sent at the end, all through
//! the on-disk outbox so that nothing is lost when the network is.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Result, bail};
use transam_env::InstanceDescription;
use transam_registry_api::auth::Scope;
use transam_registry_api::runs::{Episode, Instance, SourceSelection};

use crate::mbrl::{EpisodeRecord, Method, SessionResult};
use crate::registry::outbox::{self, Backoff, Delivery, Entry, Line, Outbox, Sender};
use crate::registry::{RegistryClient, client::CompletedRun, client::NewRun, client_version};
use crate::sources::{LoadedSource, row_labels};

/// Checks, before any learning starts, that the registry will accept reports for
/// `target_cell` from this token: its principal must be that cell (or it must be admin),
/// else an error naming the cell the token acts for (its reports would be refused however
/// often they were sent). With `publish` (`run --publish`) the token must also hold
/// models:write, since the learned models are uploaded as that cell's. A registry that
/// cannot be reached now, or that refuses the token, is no reason to stop: the run keeps
/// its results, its outbox and its models, which `transam report --resume` and `transam
/// push --run` send later (with a corrected token), so that is a warning.
pub fn check_reporting_as(client: &RegistryClient, target_cell: &str, publish: bool) -> Result<()> {
    let me = match client.whoami() {
        Ok(me) => me,
        Err(e) => {
            eprintln!(
                "warning: could not check whom the token acts for ({e}); the reports queue in \
                 the outbox"
            );
            return Ok(());
        }
    };
    let has = |scope: Scope| me.scopes.iter().any(|s| s == scope.as_str());
    let admin = has(Scope::Admin);
    if !admin && me.principal != target_cell {
        bail!(
            "--target-cell {target_cell:?}: the token (id {}) acts for {:?}, and the registry \
             accepts a cell's reports only for its own cell; pass --target-cell {:?}, or use a \
             token minted with `transam-registry token create --principal {target_cell} …`",
            me.token_id,
            me.principal,
            me.principal
        );
    }
    if publish && !admin && !has(Scope::ModelsWrite) {
        bail!(
            "--publish uploads the learned models, which needs a token with {}; the token \
             (id {}) has {}",
            Scope::ModelsWrite.as_str(),
            me.token_id,
            me.scopes.join(", ")
        );
    }
    Ok(())
}

/// What a run reports besides its episodes.
pub struct RunHeader<'a> {
    pub target_cell: &'a str,
    pub instance: &'a InstanceDescription,
    pub sources: &'a [LoadedSource],
    pub method: Method,
    pub state_dim: usize,
    /// How the sources were chosen (`run --selection`), reported with every session.
    pub selection: Option<&'a SourceSelection>,
}

/// Streams a run's sessions to the registry through the outbox of OUT.
pub struct Reporter {
    /// θ_agg's row labels, from the header's sources.
    row_labels: Vec<String>,
    outbox: Arc<Outbox>,
    sender: Sender,
    client: RegistryClient,
}

impl Reporter {
    /// Opens the outbox (`resume` continues an existing one), queues the creation of one
    /// registry run per session seed, and starts the background sender.
    pub fn start(
        out: &Path,
        client: RegistryClient,
        resume: bool,
        header: &RunHeader<'_>,
        seeds: &[u64],
        backoff: Backoff,
    ) -> Result<Reporter> {
        let outbox = Outbox::open(out, client.base_url(), !resume)?;
        let state = outbox.state();
        for &seed in seeds {
            if outbox.has_create(seed)? {
                continue;
            }
            let mut params = header.instance.params.clone();
            params.insert("report_key".into(), state.report_key(seed).into());
            params.insert("session_seed".into(), seed.into());
            let run = NewRun {
                target_cell: header.target_cell.to_string(),
                instance: Instance {
                    driver: header.instance.driver.clone(),
                    phi: header.instance.phi,
                    params,
                },
                sources: header.sources.iter().map(|s| s.digest.clone()).collect(),
                method: header.method.name().to_string(),
                client_version: client_version(),
                state_dim: u32::try_from(header.state_dim)?,
                selection: header.selection.cloned(),
            };
            outbox.push(&Line {
                session: seed,
                entry: Entry::Create(run),
            })?;
        }
        let sender = Sender::start(Arc::clone(&outbox), client.clone(), backoff);
        Ok(Reporter {
            row_labels: row_labels(header.sources.iter().map(LoadedSource::label)),
            outbox,
            sender,
            client,
        })
    }

    /// Queues one finished episode (called from the session threads).
    pub fn episode(&self, seed: u64, record: &EpisodeRecord) -> Result<()> {
        let episode = Episode {
            index: u32::try_from(record.episode)?,
            ep_return: record.ret,
            success: record.success,
            steps: u32::try_from(record.steps)?,
        };
        self.outbox.push(&Line {
            session: seed,
            entry: Entry::Episode(episode),
        })
    }

    /// Queues the completion of every session.
    pub fn complete(&self, results: &[SessionResult]) -> Result<()> {
        for r in results {
            self.outbox.push(&Line {
                session: r.seed,
                entry: Entry::Complete(completion(r, &self.row_labels)?),
            })?;
        }
        Ok(())
    }

    /// Waits for delivery to end; prints the runs' pages on success. Returns how it ended
    /// and the registry run id of every session created so far.
    pub fn finish(self) -> Result<(Delivery, std::collections::BTreeMap<u64, i64>)> {
        self.finish_listing(true)
    }

    /// [`Reporter::finish`] without the list of run pages (failures are still printed).
    pub fn finish_quiet(self) -> Result<(Delivery, std::collections::BTreeMap<u64, i64>)> {
        self.finish_listing(false)
    }

    fn finish_listing(
        self,
        list_runs: bool,
    ) -> Result<(Delivery, std::collections::BTreeMap<u64, i64>)> {
        let delivery = self.sender.finish()?;
        let state = self.outbox.state();
        if list_runs || !matches!(delivery, Delivery::Complete) {
            print_delivery(&self.client, &state, &delivery);
        }
        Ok((delivery, state.runs))
    }
}

/// θ_agg as rows, first success and success up to e (the server re-checks both).
pub fn completion(r: &SessionResult, row_labels: &[String]) -> Result<CompletedRun> {
    if r.weights.len() != r.weight_rows * r.weight_cols || row_labels.len() != r.weight_rows {
        bail!(
            "session {}: θ_agg has {} values for {}×{} and {} row labels",
            r.seed,
            r.weights.len(),
            r.weight_rows,
            r.weight_cols,
            row_labels.len()
        );
    }
    let theta_agg = r
        .weights
        .chunks(r.weight_cols.max(1))
        .map(|row| row.iter().map(|&w| f64::from(w)).collect())
        .collect();
    let first = r.first_success.map(u32::try_from).transpose()?;
    let success_up_to = transam_registry_api::runs::success_up_to(first);
    Ok(CompletedRun {
        theta_agg,
        row_labels: row_labels.to_vec(),
        first_success: first,
        success_up_to: Some(success_up_to),
    })
}

fn print_delivery(client: &RegistryClient, state: &outbox::State, delivery: &Delivery) {
    match delivery {
        Delivery::Complete => {
            for (seed, id) in &state.runs {
                println!(
                    "  reported session seed {seed} as run {id}: {}",
                    client.run_page_url(*id)
                );
            }
        }
        Delivery::Unsent {
            pending,
            last_error,
        } => {
            eprintln!("error: {pending} report(s) not sent to the registry ({last_error})");
        }
        Delivery::Refused { pending, error } => {
            eprintln!(
                "error: the registry refused a report; {pending} report(s) not sent ({error})"
            );
        }
    }
}

/// The error a command exits with when reports remain unsent.
pub fn unsent_error(out: &Path, delivery: &Delivery) -> Option<anyhow::Error> {
    match delivery {
        Delivery::Complete => None,
        Delivery::Unsent { pending, .. } | Delivery::Refused { pending, .. } => {
            Some(anyhow::anyhow!(
                "{pending} report(s) are still queued in {}; local results are kept in {} — send them with \
             `transam report --resume {}` (add --token/--registry if they were the problem)",
                outbox::report_dir(out).join("outbox.jsonl").display(),
                out.display(),
                out.display()
            ))
        }
    }
}

/// Sends what the outbox of OUT (a `transam run --report`'s output directory) still
/// holds, retrying transient failures for `grace`. Returns how many reports were queued
/// and how delivery ended.
pub fn resend(
    out: &Path,
    registry: Option<&str>,
    token: Option<&str>,
    grace: Duration,
) -> Result<(usize, Delivery, RegistryClient)> {
    let dir = outbox::report_dir(out);
    if !dir.join("state.json").exists() {
        bail!(
            "{} has no report outbox (was it written by `transam run --report`?)",
            out.display()
        );
    }
    let state = outbox::load_state(&dir)?;
    let url = registry.map_or(state.registry.clone(), str::to_owned);
    let client = RegistryClient::new(&url, token)?;
    let outbox = Outbox::open(out, client.base_url(), false)?;
    let before = outbox.pending()?;
    outbox.finish();
    let backoff = Backoff {
        grace,
        ..Backoff::default()
    };
    let delivery = outbox::deliver(&outbox, &client, backoff)?;
    print_delivery(&client, &outbox.state(), &delivery);
    Ok((before, delivery, client))
}
