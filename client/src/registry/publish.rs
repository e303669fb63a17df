//! Publishing what a run's sessions learned (`transam run --publish`): each session's kept
//! model ([`crate::learned`]) uploaded as an aggregate and linked to the session's registry
//! run. It happens after the reports are delivered, because the link needs the run to
//! exist; the registry checks that the run is this cell's and used exactly the model's
//! parents.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Result, bail};
use transam_registry_api::auth::Scope;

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

/// Before any session runs: the token can upload models for `cell`. A registry that does
/// not answer now is only a warning (the models are kept, and `transam push --run` uploads
/// them later); a token without the scope or for another principal is an error.
pub fn check_publishing_as(client: &RegistryClient, cell: &str) -> Result<()> {
    match client.whoami() {
        Ok(me) => {
            let admin = me.scopes.iter().any(|s| s == Scope::Admin.as_str());
            if !admin && !me.scopes.iter().any(|s| s == Scope::ModelsWrite.as_str()) {
                bail!(
                    "--publish uploads the learned models, which needs a token with {}; the \
                     token (id {}) has {}",
                    Scope::ModelsWrite.as_str(),
                    me.token_id,
                    me.scopes.join(", ")
                );
            }
            if !admin && me.principal != cell {
                bail!(
                    "--publish: the token (id {}) acts for {:?}, and the registry accepts a \
                     cell's models only from the cell itself; pass --target-cell {:?}",
                    me.token_id,
                    me.principal,
                    me.principal
                );
            }
            Ok(())
        }
        Err(e) => {
            eprintln!(
                "warning: could not check the token's scopes ({e}); the learned models are kept \
                 in OUT/models for `transam push --run`"
            );
            Ok(())
        }
    }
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
