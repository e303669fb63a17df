//! Token scopes: what a bearer token may do; and who a token is (`GET /api/v1/whoami`).

use serde::{Deserialize, Serialize};

/// Answer of `GET /api/v1/whoami`: the calling token, so that a cell can check before it
/// learns that it reports for the cell its token acts for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct WhoAmI {
    pub token_id: i64,
    /// The token's label.
    pub name: String,
    /// The line or cell the token acts for: a cell reports runs only for this
    /// `target_cell`, a line uploads models only for this `cell` (unless `admin`).
    pub principal: String,
    pub scopes: Vec<String>,
}

/// What a token may do. `admin` implies every other scope.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scope {
    ModelsRead,
    ModelsWrite,
    RunsWrite,
    /// Scraping `/metrics` when the registry runs with `--metrics-requires-token`.
    MetricsRead,
    Admin,
}

impl Scope {
    pub const ALL: [Scope; 5] = [
        Scope::ModelsRead,
        Scope::ModelsWrite,
        Scope::RunsWrite,
        Scope::MetricsRead,
        Scope::Admin,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Scope::ModelsRead => "models:read",
            Scope::ModelsWrite => "models:write",
            Scope::RunsWrite => "runs:write",
            Scope::MetricsRead => "metrics:read",
            Scope::Admin => "admin",
        }
    }

    pub fn parse(s: &str) -> Option<Scope> {
        Scope::ALL.into_iter().find(|x| x.as_str() == s)
    }
}

/// Parses a comma- or space-separated scope list, naming the first unknown scope.
pub fn parse_scopes(list: &str) -> Result<Vec<Scope>, String> {
    let mut out = Vec::new();
    for s in list.split([',', ' ']).filter(|s| !s.is_empty()) {
        let scope = Scope::parse(s).ok_or_else(|| {
            let known: Vec<&str> = Scope::ALL.iter().map(|s| s.as_str()).collect();
            format!("unknown scope {s:?} (known: {})", known.join(", "))
        })?;
        if !out.contains(&scope) {
            out.push(scope);
        }
    }
    if out.is_empty() {
        return Err("at least one scope is required".into());
    }
    Ok(out)
}

pub fn scopes_to_string(scopes: &[Scope]) -> String {
    scopes
        .iter()
        .map(|s| s.as_str())
        .collect::<Vec<_>>()
        .join(" ")
}
