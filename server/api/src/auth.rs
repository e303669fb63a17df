//! Token scopes: what a bearer token may do.

/// What a token may do. `admin` implies every other scope.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scope {
    ModelsRead,
    ModelsWrite,
    RunsWrite,
    Admin,
}

impl Scope {
    pub const ALL: [Scope; 4] = [
        Scope::ModelsRead,
        Scope::ModelsWrite,
        Scope::RunsWrite,
        Scope::Admin,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Scope::ModelsRead => "models:read",
            Scope::ModelsWrite => "models:write",
            Scope::RunsWrite => "runs:write",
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
            format!("unknown scope {s:?} (known: models:read, models:write, runs:write, admin)")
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
