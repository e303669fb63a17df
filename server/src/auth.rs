//! Bearer tokens with scopes. Tokens are random, shown once, and stored only as the hex
//! sha256 of the token string. There is no sign-up: tokens are minted by
//! `transam-registry token create` or by an admin through `POST /api/v1/tokens`.

use std::collections::HashMap;
use std::sync::RwLock;
use std::time::{Duration, Instant};

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::{StatusCode, header};
use base64::Engine;
use sha2::{Digest, Sha256};
use sqlx::{Row, SqlitePool};

use crate::AppState;
use crate::error::ApiError;

pub use transam_registry_api::auth::{Scope, parse_scopes, scopes_to_string};

/// Hex sha256 of a token string: what the database stores.
pub fn hash_token(token: &str) -> String {
    hex::encode(Sha256::digest(token.as_bytes()))
}

/// A fresh token: `tam_` + 32 random bytes, base64url.
pub fn generate_token() -> Result<String, getrandom::Error> {
    let mut buf = [0u8; 32];
    getrandom::fill(&mut buf)?;
    Ok(format!(
        "tam_{}",
        base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(buf)
    ))
}

/// Mints a token, stores its hash, returns the token (to be shown once).
pub async fn create_token(
    pool: &SqlitePool,
    name: &str,
    scopes: &[Scope],
) -> Result<String, ApiError> {
    validate_token_name(name)?;
    let token =
        generate_token().map_err(|e| ApiError::internal(format!("no OS randomness: {e}")))?;
    sqlx::query("INSERT INTO tokens (name, token_hash, scopes, created_at) VALUES (?, ?, ?, ?)")
        .bind(name)
        .bind(hash_token(&token))
        .bind(scopes_to_string(scopes))
        .bind(crate::time::now_millis())
        .execute(pool)
        .await?;
    Ok(token)
}

pub fn validate_token_name(name: &str) -> Result<(), ApiError> {
    if name.is_empty() || name.len() > 100 || name.chars().any(char::is_control) {
        return Err(ApiError::unprocessable(
            "name",
            "a token name must be 1 to 100 printable characters",
        ));
    }
    Ok(())
}

/// The authenticated caller of a request.
#[derive(Debug, Clone)]
pub struct Caller {
    pub name: String,
    pub scopes: Vec<Scope>,
}

impl Caller {
    pub fn has(&self, scope: Scope) -> bool {
        self.scopes.contains(&Scope::Admin) || self.scopes.contains(&scope)
    }

    /// 403 unless the caller holds `scope` (or admin).
    pub fn require(&self, scope: Scope) -> Result<(), ApiError> {
        if self.has(scope) {
            Ok(())
        } else {
            Err(ApiError::new(
                StatusCode::FORBIDDEN,
                "insufficient-scope",
                format!(
                    "token {:?} lacks the scope {} (it has: {})",
                    self.name,
                    scope.as_str(),
                    scopes_to_string(&self.scopes)
                ),
            )
            .field("scope"))
        }
    }
}

/// Positive lookups are cached briefly so that hot read paths do not query the token
/// table on every request; a revoked token stops working within [`TOKEN_CACHE_TTL`].
pub const TOKEN_CACHE_TTL: Duration = Duration::from_secs(10);

#[derive(Debug, Default)]
pub struct TokenCache {
    entries: RwLock<HashMap<String, (Caller, Instant)>>,
}

impl TokenCache {
    fn get(&self, hash: &str) -> Option<Caller> {
        let map = self.entries.read().ok()?;
        let (caller, at) = map.get(hash)?;
        (at.elapsed() < TOKEN_CACHE_TTL).then(|| caller.clone())
    }

    fn put(&self, hash: String, caller: Caller) {
        if let Ok(mut map) = self.entries.write() {
            if map.len() > 10_000 {
                map.clear();
            }
            map.insert(hash, (caller, Instant::now()));
        }
    }
}

fn unauthorized(detail: &str) -> ApiError {
    let mut e =
        ApiError::new(StatusCode::UNAUTHORIZED, "unauthorized", detail).field("Authorization");
    e.www_authenticate = Some("Bearer realm=\"transam-registry\"");
    e
}

/// Extracts the bearer token from `Authorization`, or from the `transam_token` cookie
/// (so that a browser can view a token-protected web view).
fn token_from_parts(parts: &Parts) -> Result<Option<String>, ApiError> {
    if let Some(value) = parts.headers.get(header::AUTHORIZATION) {
        let value = value
            .to_str()
            .map_err(|_| unauthorized("the Authorization header is not valid ASCII"))?;
        let token = value
            .strip_prefix("Bearer ")
            .or_else(|| value.strip_prefix("bearer "))
            .ok_or_else(|| unauthorized("the Authorization header must be `Bearer <token>`"))?;
        return Ok(Some(token.trim().to_string()));
    }
    for cookie in parts.headers.get_all(header::COOKIE) {
        let Ok(cookie) = cookie.to_str() else {
            continue;
        };
        for pair in cookie.split(';') {
            if let Some(v) = pair.trim().strip_prefix("transam_token=") {
                return Ok(Some(v.to_string()));
            }
        }
    }
    Ok(None)
}

/// Resolves a token to its caller: 401 when unknown or revoked.
pub async fn authenticate(state: &AppState, token: &str) -> Result<Caller, ApiError> {
    let hash = hash_token(token);
    if let Some(c) = state.tokens.get(&hash) {
        return Ok(c);
    }
    let row =
        sqlx::query("SELECT name, scopes FROM tokens WHERE token_hash = ? AND revoked_at IS NULL")
            .bind(&hash)
            .fetch_optional(&state.db)
            .await?;
    let row = row.ok_or_else(|| unauthorized("the bearer token is not valid"))?;
    let name: String = row.try_get("name")?;
    let scopes: String = row.try_get("scopes")?;
    let caller = Caller {
        name,
        scopes: scopes.split(' ').filter_map(Scope::parse).collect(),
    };
    state.tokens.put(hash, caller.clone());
    Ok(caller)
}

impl FromRequestParts<AppState> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let token =
            token_from_parts(parts)?.ok_or_else(|| unauthorized("a bearer token is required"))?;
        authenticate(state, &token).await
    }
}

/// For the web view: the caller if the view needs a token (checked for `models:read`),
/// nothing otherwise.
pub struct WebViewer;

impl FromRequestParts<AppState> for WebViewer {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        if !state.config.web_requires_token {
            return Ok(WebViewer);
        }
        let caller = Caller::from_request_parts(parts, state).await?;
        caller.require(Scope::ModelsRead)?;
        Ok(WebViewer)
    }
}

/// Loads every valid token's hash, for tests and diagnostics.
pub async fn count_tokens(pool: &SqlitePool) -> Result<i64, sqlx::Error> {
    let row = sqlx::query("SELECT COUNT(*) AS n FROM tokens WHERE revoked_at IS NULL")
        .fetch_one(pool)
        .await?;
    row.try_get("n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scopes_parse_and_reject_unknown() {
        assert_eq!(
            parse_scopes("models:read,runs:write").unwrap(),
            vec![Scope::ModelsRead, Scope::RunsWrite]
        );
        assert!(
            parse_scopes("models:delete")
                .unwrap_err()
                .contains("models:delete")
        );
        assert!(parse_scopes("").is_err());
    }

    #[test]
    fn tokens_are_random_and_hash_is_hex() {
        let a = generate_token().unwrap();
        let b = generate_token().unwrap();
        assert_ne!(a, b);
        assert!(a.starts_with("tam_") && a.len() == 4 + 43);
        assert_eq!(hash_token(&a).len(), 64);
    }

    #[test]
    fn admin_implies_everything() {
        let c = Caller {
            name: "a".into(),
            scopes: vec![Scope::Admin],
        };
        assert!(Scope::ALL.iter().all(|&s| c.has(s)));
        let r = Caller {
            name: "r".into(),
            scopes: vec![Scope::ModelsRead],
        };
        assert!(r.require(Scope::ModelsWrite).is_err());
    }
}
