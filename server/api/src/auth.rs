//! Token scopes: what a bearer token may do.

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
