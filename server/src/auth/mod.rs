//! Bearer tokens with scopes, from a request to its [`Caller`]: the token from the header
//! or cookie, its row through a TTL cache, the scope check, and the extractors
//! ([`Authorized`], [`WebViewer`], [`MetricsViewer`]) that do it before anything else is
//! parsed. The tokens themselves (their format, minting, listing, revocation) are
//! `crate::tokens`'s; there is no sign-up: tokens are minted by
//! `transam-registry token create` or by an admin through `POST /api/v1/tokens`.

use std::marker::PhantomData;
use std::time::Instant;

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::{StatusCode, header};
use sqlx::Row;

use crate::db::Pool;
use crate::error::ApiError;
use crate::ownership::Actor;
use crate::state::{AppState, Config};
use crate::tokens::hash_token;

pub mod cache;

use cache::CachedToken;
pub use cache::{Caller, LAST_USED_GRANULARITY, TOKEN_CACHE_TTL, TokenCache};
pub use transam_registry_api::auth::{Scope, parse_scopes, scopes_to_string};

/// Why a request's token was refused: the problem it gets and the `reason` label of
/// `transam_auth_refusals_total`.
struct Refusal {
    reason: &'static str,
    error: ApiError,
}

impl Refusal {
    fn unauthorized(reason: &'static str, detail: impl Into<String>) -> Self {
        let mut error =
            ApiError::new(StatusCode::UNAUTHORIZED, "unauthorized", detail).field("Authorization");
        error.www_authenticate = Some("Bearer realm=\"transam-registry\"");
        Refusal { reason, error }
    }
}

/// Extracts the bearer token from `Authorization`, or from the `transam_token` cookie
/// (so that a browser can view a token-protected web view).
fn token_from_parts(parts: &Parts) -> Result<Option<String>, Refusal> {
    if let Some(value) = parts.headers.get(header::AUTHORIZATION) {
        let value = value.to_str().map_err(|_| {
            Refusal::unauthorized("malformed", "the Authorization header is not valid ASCII")
        })?;
        let token = value
            .strip_prefix("Bearer ")
            .or_else(|| value.strip_prefix("bearer "))
            .ok_or_else(|| {
                Refusal::unauthorized(
                    "malformed",
                    "the Authorization header must be `Bearer <token>`",
                )
            })?;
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

/// Whether `token` authenticates (known, not revoked, not expired): the rate limiter's
/// choice between the token's bucket and the peer address's.
pub(crate) async fn is_valid(state: &AppState, token: &str) -> bool {
    authenticate(state, token).await.is_ok()
}

/// Resolves a token to its caller: refused when unknown, revoked or expired. Expiry is
/// checked on cache hits too; a use is recorded as `last_used_at` at most once per
/// [`LAST_USED_GRANULARITY`].
async fn authenticate(state: &AppState, token: &str) -> Result<Caller, Refusal> {
    let hash = hash_token(token);
    let entry = match state.tokens.get(&hash) {
        Some(entry) => entry,
        None => {
            let entry = lookup(&state.db, &hash).await?;
            state.tokens.put(hash.clone(), entry.clone());
            entry
        }
    };
    let now = crate::time::now_millis();
    if let Some(at) = entry.expires_at.filter(|&at| now >= at) {
        return Err(Refusal::unauthorized(
            "expired",
            format!("the bearer token expired at {}", crate::time::rfc3339(at)),
        ));
    }
    if state.tokens.claim_last_use(&hash, now) {
        let written = sqlx::query("UPDATE tokens SET last_used_at = $1 WHERE id = $2")
            .bind(now)
            .bind(entry.caller.id)
            .execute(&state.db)
            .await;
        if let Err(e) = written {
            // Bookkeeping only: the request goes on.
            tracing::warn!(token_id = entry.caller.id, error = %e, "could not record the token's last use");
        }
    }
    Ok(entry.caller)
}

/// The token row of `hash`, unless there is none or it is revoked.
async fn lookup(db: &Pool, hash: &str) -> Result<CachedToken, Refusal> {
    let internal = |e: sqlx::Error| Refusal {
        reason: "internal",
        error: e.into(),
    };
    let row = crate::db::read(|| {
        sqlx::query(
            "SELECT id, name, principal, scopes, expires_at, last_used_at, revoked_at FROM tokens \
             WHERE token_hash = $1",
        )
        .bind(hash)
        .fetch_optional(db)
    })
    .await
    .map_err(internal)?
    .ok_or_else(|| Refusal::unauthorized("unknown", "the bearer token is not valid"))?;
    if let Some(at) = row
        .try_get::<Option<i64>, _>("revoked_at")
        .map_err(internal)?
    {
        return Err(Refusal::unauthorized(
            "revoked",
            format!(
                "the bearer token was revoked at {}",
                crate::time::rfc3339(at)
            ),
        ));
    }
    let scopes: String = row.try_get("scopes").map_err(internal)?;
    Ok(CachedToken {
        caller: Caller {
            id: row.try_get("id").map_err(internal)?,
            name: row.try_get("name").map_err(internal)?,
            principal: row.try_get("principal").map_err(internal)?,
            scopes: scopes.split(' ').filter_map(Scope::parse).collect(),
        },
        expires_at: row.try_get("expires_at").map_err(internal)?,
        last_used_at: row.try_get("last_used_at").map_err(internal)?,
        fetched: Instant::now(),
    })
}

/// The caller of a request if its token is valid and holds `scope` (or admin); otherwise
/// the 401/403 problem, counted in the metrics by reason.
pub async fn authorize(state: &AppState, parts: &Parts, scope: Scope) -> Result<Caller, ApiError> {
    authorize_for(state, parts, Some(scope)).await
}

/// [`authorize`], with `None`: any valid token.
async fn authorize_for(
    state: &AppState,
    parts: &Parts,
    scope: Option<Scope>,
) -> Result<Caller, ApiError> {
    let outcome = async {
        let token = token_from_parts(parts)?
            .ok_or_else(|| Refusal::unauthorized("missing", "a bearer token is required"))?;
        let caller = authenticate(state, &token).await?;
        if let Some(scope) = scope
            && !caller.has(scope)
        {
            return Err(Refusal {
                reason: "insufficient-scope",
                error: caller.lacks(scope),
            });
        }
        Ok(caller)
    };
    outcome.await.map_err(|refusal| {
        if refusal.reason != "internal" {
            state
                .metrics
                .auth_refused(refusal.error.status.as_u16(), refusal.reason);
        }
        refusal.error
    })
}

/// A scope as a type, for [`Authorized`].
pub trait RequiredScope: Send + Sync + 'static {
    const SCOPE: Scope;
}

/// The scopes as types: `Authorized<scope::RunsWrite>`.
pub mod scope {
    use super::{RequiredScope, Scope};

    macro_rules! scope_types {
        ($($name:ident),* $(,)?) => {$(
            #[doc = concat!("The `", stringify!($name), "` scope as a type.")]
            #[derive(Debug)]
            pub struct $name;
            impl RequiredScope for $name {
                const SCOPE: Scope = Scope::$name;
            }
        )*};
    }

    scope_types!(ModelsRead, ModelsWrite, RunsWrite, MetricsRead, Admin);
}

/// The request's caller, authenticated and holding the scope `S`. Every API handler
/// takes one as its first extractor, and axum runs extractors in order, so the token and
/// its scope are checked before the path, the query or the body is parsed: a request
/// without the right token gets 401/403 whatever else is wrong with it. It is the only
/// way a handler gets a [`Caller`].
#[derive(Debug)]
pub struct Authorized<S: RequiredScope> {
    pub caller: Caller,
    /// The request's `x-request-id` (`crate::request_id`).
    pub request_id: Option<String>,
    scope: PhantomData<fn() -> S>,
}

impl<S: RequiredScope> Authorized<S> {
    /// The caller as the writer of an audit record and the subject of the ownership rules.
    pub fn actor(&self) -> Actor {
        Actor::of(&self.caller, self.request_id.clone())
    }
}

impl<S: RequiredScope> FromRequestParts<AppState> for Authorized<S> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let caller = authorize(state, parts, S::SCOPE).await?;
        let request_id = parts
            .extensions
            .get::<crate::request_id::RequestId>()
            .map(|r| r.0.clone());
        Ok(Authorized {
            caller,
            request_id,
            scope: PhantomData,
        })
    }
}

/// The request's caller, authenticated, whatever its scopes (`GET /api/v1/whoami`).
#[derive(Debug)]
pub struct Authenticated {
    pub caller: Caller,
}

impl FromRequestParts<AppState> for Authenticated {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let caller = authorize_for(state, parts, None).await?;
        Ok(Authenticated { caller })
    }
}

/// A part of the registry open to anyone unless the configuration asks for a token: for
/// [`OpenUnlessFlagged`].
pub trait Gate: Send + Sync + 'static {
    /// The scope the token needs when one is required.
    const SCOPE: Scope;
    /// Whether `config` requires a token.
    fn token_required(config: &Config) -> bool;
}

/// Anyone may pass, unless `G`'s flag is set in the configuration: then a token with
/// `G::SCOPE` (header or cookie) is required. The first extractor of a gated handler,
/// like [`Authorized`] of the API.
pub struct OpenUnlessFlagged<G: Gate>(PhantomData<fn() -> G>);

impl<G: Gate> FromRequestParts<AppState> for OpenUnlessFlagged<G> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        if G::token_required(&state.config) {
            authorize(state, parts, G::SCOPE).await?;
        }
        Ok(OpenUnlessFlagged(PhantomData))
    }
}

/// The web view: `models:read` when `Config::web_requires_token` is set.
pub struct WebView;

impl Gate for WebView {
    const SCOPE: Scope = Scope::ModelsRead;
    fn token_required(config: &Config) -> bool {
        config.web_requires_token
    }
}

/// `/metrics`: `metrics:read` when `Config::metrics_requires_token` is set.
pub struct Metrics;

impl Gate for Metrics {
    const SCOPE: Scope = Scope::MetricsRead;
    fn token_required(config: &Config) -> bool {
        config.metrics_requires_token
    }
}

/// The first extractor of every web page.
pub type WebViewer = OpenUnlessFlagged<WebView>;
/// The first extractor of `/metrics`.
pub type MetricsViewer = OpenUnlessFlagged<Metrics>;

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
}
