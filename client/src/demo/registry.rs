//! Step 1 of the demo: a registry to talk to — the one given (checked for its scopes) or
//! one started in-process — and the lines' and the cell's clients.

use std::net::SocketAddr;
use std::path::Path;

use anyhow::{Context, Result, bail};
use transam_registry_api::auth::Scope;

use super::{DemoConfig, NEEDED_SCOPES};
use crate::embedded::Embedded;
use crate::registry::RegistryClient;

/// The registry the demo uses.
pub struct Connected {
    /// The in-process registry, when the demo started one.
    pub embedded: Option<Embedded>,
    pub url: String,
    /// Pushes the factory lines' models (models:write).
    pub lines: RegistryClient,
    /// Pulls for the target cell and reports its runs (models:read, runs:write).
    pub cell: RegistryClient,
}

/// Connects to `config.registry`, or starts a registry in `data/registry`.
pub fn connect(config: &DemoConfig, data: &Path, announce: impl Fn(&str)) -> Result<Connected> {
    let (embedded, url, line_token, cell_token) = match &config.registry {
        Some(url) => {
            announce(&format!("checking the registry at {url}"));
            let token = config.token.clone().with_context(|| {
                format!(
                    "--registry {url} needs --token (or TRANSAM_TOKEN) with the scopes {}",
                    scope_list(&NEEDED_SCOPES)
                )
            })?;
            let client = RegistryClient::new(url, Some(&token))?;
            check_registry(&client)?;
            let url = client.base_url().to_string();
            (None, url, token.clone(), token)
        }
        None => {
            announce(&format!(
                "starting the registry on {} (data {})",
                config.bind,
                data.display()
            ));
            let (registry, line_token, cell_token) = start_embedded(data, config.bind)?;
            let url = registry.base_url();
            (Some(registry), url, line_token, cell_token)
        }
    };
    Ok(Connected {
        lines: RegistryClient::new(&url, Some(&line_token))?,
        cell: RegistryClient::new(&url, Some(&cell_token))?,
        embedded,
        url,
    })
}

fn scope_list(scopes: &[Scope]) -> String {
    scopes
        .iter()
        .map(|s| s.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Proves `client` talks to a registry and that its token holds [`NEEDED_SCOPES`].
fn check_registry(client: &RegistryClient) -> Result<()> {
    let url = client.base_url();
    client.health()?;
    let mut missing = Vec::new();
    for scope in NEEDED_SCOPES {
        if !client.has_scope(scope)? {
            missing.push(scope);
        }
    }
    if !missing.is_empty() {
        bail!(
            "the token for {url} lacks the scope(s) {} (the demo needs {}: the lines push models, \
             the cell pulls them and reports runs); mint one with \
             `transam-registry token create --scope models:read,models:write,runs:write --name demo-cell`",
            scope_list(&missing),
            scope_list(&NEEDED_SCOPES)
        );
    }
    Ok(())
}

/// Starts the in-process registry in `data/registry` and mints the lines' and the cell's
/// tokens in it.
#[cfg(feature = "embedded-registry")]
fn start_embedded(data: &Path, bind: SocketAddr) -> Result<(Embedded, String, String)> {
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
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0);
    let mint = |name: &str, scopes: &[Scope]| -> Result<String> {
        registry
            .mint_token(&format!("{name}-{stamp}"), scopes)
            .map_err(|e| anyhow!("minting the {name} token: {e}"))
    };
    let line_token = mint("demo-lines", &[Scope::ModelsRead, Scope::ModelsWrite])?;
    let cell_token = mint("demo-cell", &[Scope::ModelsRead, Scope::RunsWrite])?;
    Ok((registry, line_token, cell_token))
}

/// Without the embedded registry the demo needs a running one.
#[cfg(not(feature = "embedded-registry"))]
fn start_embedded(_data: &Path, _bind: SocketAddr) -> Result<(Embedded, String, String)> {
    bail!(
        "this transam was built without the embedded registry (cargo feature \
         `embedded-registry`); pass --registry URL and --token of a running transam-registry"
    )
}
