//! Publishing what a run's sessions learned (`transam run --publish`): each session's kept
//! model ([`crate::learned`]) uploaded as an aggregate and linked to the session's registry
//! run. It happens after the reports are delivered, because the link needs the run to
//! exist; the registry checks that the run is this cell's and used exactly the model's
//! parents. Whether the token may publish is checked before any session runs, with the
//! reporting check (`report::check_reporting_as`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Result, bail};

use crate::learned::{KeepModels, session_model_path};
use crate::registry::RegistryClient;
use crate::registry::push::{PushOptions, push_file};

/// One session's published model.
#[derive(Debug, Clone)]
pub struct Published {
    pub seed: u64,
    pub run: i64,
    pub digest: String,
    /// False when the registry already had these bytes.
    pub created: bool,
    pub path: PathBuf,
}

/// Uploads the model each of `seeds` kept in `keep.dir`, linked to its run in `runs`
/// (session seed → run id). A session whose run was not created has its model left on
/// disk, and the error says how to publish it later.
pub fn publish_sessions(
    client: &RegistryClient,
    keep: &KeepModels,
    runs: &BTreeMap<u64, i64>,
    seeds: &[u64],
) -> Result<Vec<Published>> {
    let mut published = Vec::with_capacity(seeds.len());
    let mut without_run = Vec::new();
    for &seed in seeds {
        let path = session_model_path(&keep.dir, seed);
        let Some(&run) = runs.get(&seed) else {
            without_run.push(path);
            continue;
        };
        let pushed = push_file(
            client,
            &path,
            &PushOptions {
                cell: Some(&keep.cell),
                tags: &[],
                description: Some("a cell's learned model"),
                run: Some(run),
            },
        )?;
        published.push(Published {
            seed,
            run,
            digest: pushed.digest,
            created: pushed.created,
            path,
        });
    }
    if !without_run.is_empty() {
        let files: Vec<String> = without_run
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        bail!(
            "not published, because their runs never reached the registry: {}; deliver the \
             reports with `transam report --resume`, then `transam push FILE --run ID` with \
             the run ids it prints",
            files.join(", ")
        );
    }
    Ok(published)
}
