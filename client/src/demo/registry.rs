//! Step 1 of the demo: a registry to talk to — the one given (its token must be admin) or
//! one started in-process — and the lines' and the cell's clients, each with a token of
//! its own principal (the registry lets a line upload only as itself and a cell report
//! only for itself): minted straight into the in-process registry's database, or through
//! `POST /api/v1/tokens` with the admin token given, expiring after a day.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;

use anyhow::{Context, Result, bail};
use transam_registry_api::auth::Scope;

use super::{DemoConfig, TARGET_CELL};
use crate::embedded::Embedded;
use crate::registry::RegistryClient;

/// The registry the demo uses.
pub struct Connected {
    /// The in-process registry, when the demo started one.
    pub embedded: Option<Embedded>,
    pub url: String,
    /// One client per factory line, by line name: pushes that line's model with a token
    /// acting for it (models:read, models:write).
    pub lines: BTreeMap<String, RegistryClient>,
    /// Pulls for the target cell and reports its runs with a token acting for
    /// [`TARGET_CELL`] (models:read, runs:write).
    pub cell: RegistryClient,
}

/// The scopes of a line's token.
const LINE_SCOPES: [Scope; 2] = [Scope::ModelsRead, Scope::ModelsWrite];
/// The scopes of the cell's token: it pulls, reports and publishes what it learned.
const CELL_SCOPES: [Scope; 3] = [Scope::ModelsRead, Scope::RunsWrite, Scope::ModelsWrite];
/// How long the tokens the demo mints through the API live: the demo's run, with room.
const MINTED_LIFETIME_SECS: u64 = 86_400;

/// Connects to `config.registry`, or starts a registry in `data/registry`, and mints a
/// token for each of `line_names` and for the cell.
pub fn connect(
    config: &DemoConfig,
    data: &Path,
    line_names: &[String],
    announce: impl Fn(&str),
) -> Result<Connected> {
    let mut tokens = BTreeMap::new();
    let (embedded, url, cell_token) = match &config.registry {
        Some(url) => {
            announce(&format!("checking the registry at {url}"));
            let token = config.token.clone().with_context(|| {
                format!(
                    "--registry {url} needs --token (or TRANSAM_TOKEN) of an admin: the demo \
                     mints a token for each factory line and one for the cell"
                )
            })?;
            let admin = RegistryClient::new(url, Some(&token))?;
            check_registry(&admin)?;
            for line in line_names {
                let minted = admin.mint_token(line, &LINE_SCOPES, MINTED_LIFETIME_SECS)?;
                tokens.insert(line.clone(), minted);
            }
            let cell = admin.mint_token(TARGET_CELL, &CELL_SCOPES, MINTED_LIFETIME_SECS)?;
            (None, admin.base_url().to_string(), cell)
        }
        None => {
            announce(&format!(
                "starting the registry on {} (data {})",
                config.bind,
                data.display()
            ));
            let registry = start_embedded(data, config.bind)?;
            for line in line_names {
                tokens.insert(line.clone(), mint(&registry, line, &LINE_SCOPES)?);
            }
            let cell = mint(&registry, TARGET_CELL, &CELL_SCOPES)?;
            let url = registry.base_url();
            (Some(registry), url, cell)
        }
    };
    let lines = tokens
        .iter()
        .map(|(line, token)| Ok((line.clone(), RegistryClient::new(&url, Some(token))?)))
        .collect::<Result<_>>()?;
    Ok(Connected {
        lines,
        cell: RegistryClient::new(&url, Some(&cell_token))?,
        embedded,
        url,
    })
}

/// Proves `client` talks to a registry and that its token is admin's.
fn check_registry(client: &RegistryClient) -> Result<()> {
    let url = client.base_url();
    client.health()?;
    if !client.has_scope(Scope::Admin)? {
        let me = client.whoami()?;
        bail!(
            "the token for {url} (acting for {:?}) is not admin: the demo mints a token for \
             each factory line and one for the cell, since the registry lets a line upload \
             only as itself and a cell report only for itself; mint one with \
             `transam-registry token create --scope admin --principal ops`",
            me.principal
        );
    }
    Ok(())
}

/// Mints a token acting for `principal` straight into the in-process registry.
#[cfg(feature = "embedded-registry")]
fn mint(registry: &Embedded, principal: &str, scopes: &[Scope]) -> Result<String> {
    registry
        .mint_token(principal, scopes)
        .map_err(|e| anyhow::anyhow!("minting the token of {principal}: {e}"))
}

#[cfg(not(feature = "embedded-registry"))]
fn mint(_registry: &Embedded, _principal: &str, _scopes: &[Scope]) -> Result<String> {
    bail!("this transam was built without the embedded registry")
}

/// Starts the in-process registry in `data/registry`.
#[cfg(feature = "embedded-registry")]
fn start_embedded(data: &Path, bind: SocketAddr) -> Result<Embedded> {
    use crate::embedded::StartError;
    use anyhow::anyhow;
    let registry = Embedded::start(data.join("registry"), bind).map_err(|e| match &e {
        StartError::Bind { addr, source } if source.kind() == std::io::ErrorKind::AddrInUse => {
            anyhow!(
                "port {} on {} is already in use (another registry or demo?); pass --bind {}:PORT \
                 with a free port, or --bind {}:0 for any free one",
                addr.port(),
                addr.ip(),
                addr.ip(),
                addr.ip()
            )
        }
        _ => anyhow!("starting the registry on {bind}: {e}"),
    })?;
    Ok(registry)
}

/// Without the embedded registry the demo needs a running one.
#[cfg(not(feature = "embedded-registry"))]
fn start_embedded(_data: &Path, _bind: SocketAddr) -> Result<Embedded> {
    bail!(
        "this transam was built without the embedded registry (cargo feature \
         `embedded-registry`); pass --registry URL and --token of a running transam-registry"
    )
}
