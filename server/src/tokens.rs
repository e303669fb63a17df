//! The token lifecycle: mint (optionally expiring), list, revoke, and the token format
//! (`tam_` + 32 random bytes, stored only as its hex sha256). The CLI
//! (`transam-registry token create|list|revoke`) and the admin API (`/api/v1/tokens`)
//! both call these; `crate::auth` turns a request's token into a caller with
//! [`hash_token`]. Neither the token nor its hash ever leaves this module otherwise: a
//! [`TokenRecord`] has the id, name, principal, scopes and times only.
//!
//! A token acts for one principal: the line or cell it writes for (`crate::ownership`);
//! its name is a label and defaults to the principal. Minting and revoking are writes on
//! the audit log like any other (`token.create`, `token.revoke`).
//!
//! Times are unix milliseconds in the database (`tokens.created_at`, `expires_at`,
//! `last_used_at`, `revoked_at`) and RFC 3339 UTC on the wire.

use base64::Engine;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use sqlx::Row;
use transam_registry_api::auth::{Scope, parse_scopes, scopes_to_string};
use utoipa::{IntoParams, ToSchema};

use crate::db::Pool;
use crate::error::{ApiError, ApiResult};
use crate::ownership::{Action, Actor, Object, Owner};
use crate::pagination::{decode_page_token, next_page_token, page_limit};
use crate::state::AppState;
use crate::time::{now_millis, rfc3339};

/// The longest lifetime a token may be given: ten years (365-day years).
pub const MAX_LIFETIME_SECS: i64 = 10 * 365 * 86_400;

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

/// A token's name or principal (`field`): 1 to 100 printable characters, else a 422
/// naming it.
pub fn validate_token_name(field: &str, name: &str) -> Result<(), ApiError> {
    if name.is_empty() || name.chars().count() > 100 || name.chars().any(char::is_control) {
        return Err(ApiError::unprocessable(
            field,
            format!("a token's {field} must be 1 to 100 printable characters"),
        ));
    }
    Ok(())
}

/// A token to mint.
#[derive(Debug, Clone)]
pub struct NewToken {
    /// The line or cell it acts for.
    pub principal: String,
    /// Its label; `None`: the principal.
    pub name: Option<String>,
    pub scopes: Vec<Scope>,
    /// Unix ms; `None`: never expires.
    pub expires_at: Option<i64>,
}

/// Body of `POST /api/v1/tokens`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateToken {
    /// The line or cell the token acts for (1–100 printable characters): it may upload
    /// models only for this `cell`, create runs only for this `target_cell`, and change
    /// only what belongs to it, unless it holds `admin`.
    pub principal: String,
    /// A label (1–100 printable characters); absent: the principal.
    pub name: Option<String>,
    /// Any of `models:read`, `models:write`, `runs:write`, `metrics:read`, `admin`.
    pub scopes: Vec<String>,
    /// Lifetime in seconds, 1 to 315360000 (ten years). Absent (and no `expires_at`):
    /// the token never expires.
    #[schema(minimum = 1, maximum = 315_360_000)]
    #[serde(default, deserialize_with = "transam_registry_api::integer::exact_opt")]
    pub expires_in_seconds: Option<i64>,
    /// Expiry as an RFC 3339 time, in the future and at most ten years ahead. At most one
    /// of `expires_in_seconds` and `expires_at`.
    pub expires_at: Option<String>,
}

/// Answer of `POST /api/v1/tokens`.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct CreatedToken {
    /// For `DELETE /api/v1/tokens/{id}`.
    pub id: i64,
    pub name: String,
    pub principal: String,
    pub scopes: Vec<String>,
    /// RFC 3339 UTC; null: never expires.
    pub expires_at: Option<String>,
    /// The bearer token. It is shown only here; the server keeps its sha256 only.
    pub token: String,
}

/// A token as listed: never the token or its hash.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TokenRecord {
    pub id: i64,
    pub name: String,
    /// The line or cell the token acts for.
    pub principal: String,
    pub scopes: Vec<String>,
    /// RFC 3339 UTC.
    pub created_at: String,
    /// The last authenticated use, RFC 3339 UTC, to within a minute (it is written at
    /// most once a minute per token); null: never used.
    pub last_used_at: Option<String>,
    /// Null: never expires.
    pub expires_at: Option<String>,
    /// Null: not revoked.
    pub revoked_at: Option<String>,
}

/// A page of tokens, newest first.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct TokenPage {
    pub tokens: Vec<TokenRecord>,
    /// Pass as `page_token` to get the next page; absent on the last page.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next_page_token: Option<String>,
}

/// Query of `GET /api/v1/tokens`.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct TokenFilter {
    /// Page size, 1–500 (default 50).
    pub limit: Option<u32>,
    /// `next_page_token` of the previous page.
    pub page_token: Option<String>,
}

/// Mints `new` (its expiry checked with [`check_expires_at`]), stores its hash and the
/// audit record of the minting by `actor` in one transaction, and returns the new row's id
/// and the token (to be shown once).
pub async fn mint(pool: &Pool, actor: &Actor, new: &NewToken) -> ApiResult<(i64, String)> {
    validate_token_name("principal", &new.principal)?;
    let name = new.name.as_deref().unwrap_or(&new.principal);
    validate_token_name("name", name)?;
    let now = now_millis();
    if let Some(at) = new.expires_at {
        check_expires_at("expires_at", at, now)?;
    }
    let permit = claim(pool, actor, Action::TokenCreate, Owner::AdminOnly).await?;
    let token =
        generate_token().map_err(|e| ApiError::internal(format!("no OS randomness: {e}")))?;
    let scopes = scopes_to_string(&new.scopes);
    let mut tx = crate::db::begin_write(pool).await?;
    let row = sqlx::query(
        "INSERT INTO tokens (name, principal, token_hash, scopes, created_at, expires_at) \
         VALUES ($1, $2, $3, $4, $5, $6) RETURNING id",
    )
    .bind(name)
    .bind(&new.principal)
    .bind(hash_token(&token))
    .bind(&scopes)
    .bind(now)
    .bind(new.expires_at)
    .fetch_one(&mut *tx)
    .await?;
    let id: i64 = row.try_get("id")?;
    let detail = format!(
        "name {name:?}, principal {:?}, scopes {scopes}",
        new.principal
    );
    permit.record(&mut tx, &Object::Token(id), &detail).await?;
    tx.commit().await?;
    Ok((id, token))
}

/// Whether `actor` may change tokens (the admin API and the command line), recorded when not.
async fn claim<'a>(
    pool: &Pool,
    actor: &'a Actor,
    action: Action,
    owner: Owner<'_>,
) -> ApiResult<crate::ownership::Permit<'a>> {
    crate::ownership::claim(
        pool,
        actor,
        action,
        Object::Cell(actor.principal.clone()),
        owner,
    )
    .await
}

/// Mints a token for principal `name` (also its label) that never expires, by the command
/// line; returns the token (to be shown once). [`mint`] is the same with more choices.
pub async fn create_token(pool: &Pool, name: &str, scopes: &[Scope]) -> Result<String, ApiError> {
    let new = NewToken {
        principal: name.to_string(),
        name: None,
        scopes: scopes.to_vec(),
        expires_at: None,
    };
    mint(pool, &Actor::cli(), &new)
        .await
        .map(|(_, token)| token)
}

/// `POST /api/v1/tokens`: checks the request and mints the token.
pub async fn create(pool: &Pool, actor: &Actor, req: CreateToken) -> ApiResult<CreatedToken> {
    let scopes =
        parse_scopes(&req.scopes.join(" ")).map_err(|e| ApiError::unprocessable("scopes", e))?;
    let now = now_millis();
    let expires_at = match (req.expires_in_seconds, &req.expires_at) {
        (Some(_), Some(_)) => {
            return Err(ApiError::unprocessable(
                "expires_at",
                "give at most one of expires_in_seconds and expires_at",
            ));
        }
        (Some(secs), None) => Some(expires_in("expires_in_seconds", secs, now)?),
        (None, Some(at)) => {
            let at = parse_rfc3339(at)
                .map_err(|e| ApiError::unprocessable("expires_at", format!("expires_at {e}")))?;
            check_expires_at("expires_at", at, now)?;
            Some(at)
        }
        (None, None) => None,
    };
    let new = NewToken {
        name: req.name,
        principal: req.principal,
        scopes,
        expires_at,
    };
    let (id, token) = mint(pool, actor, &new).await?;
    Ok(CreatedToken {
        id,
        name: new.name.unwrap_or_else(|| new.principal.clone()),
        principal: new.principal,
        scopes: new.scopes.iter().map(|s| s.as_str().to_string()).collect(),
        expires_at: expires_at.map(rfc3339),
        token,
    })
}

/// The expiry (unix ms) `secs` seconds after `now`: 1 to [`MAX_LIFETIME_SECS`], else a 422
/// naming `field`.
pub fn expires_in(field: &str, secs: i64, now: i64) -> ApiResult<i64> {
    if !(1..=MAX_LIFETIME_SECS).contains(&secs) {
        return Err(ApiError::unprocessable(
            field,
            format!(
                "{field} must be between 1 and {MAX_LIFETIME_SECS} seconds (ten years), got {secs}"
            ),
        ));
    }
    Ok(now + secs * 1000)
}

/// An absolute expiry must lie in the future and at most ten years ahead.
pub fn check_expires_at(field: &str, at: i64, now: i64) -> ApiResult<()> {
    if at <= now {
        return Err(ApiError::unprocessable(
            field,
            format!(
                "{field} {} is not in the future (now is {})",
                rfc3339(at),
                rfc3339(now)
            ),
        ));
    }
    if at - now > MAX_LIFETIME_SECS * 1000 {
        return Err(ApiError::unprocessable(
            field,
            format!("{field} {} is more than ten years ahead", rfc3339(at)),
        ));
    }
    Ok(())
}

/// A lifetime such as `90s`, `15m`, `12h`, `30d` in seconds: a positive whole number and
/// one unit; anything else (0, a sign, no or another unit, overflow) is an error saying
/// what was expected.
pub fn parse_lifetime(s: &str) -> Result<i64, String> {
    let expected = || {
        format!(
            "{s:?} is not a lifetime: give a positive whole number and a unit s, m, h or d (e.g. 30d)"
        )
    };
    let s_trim = s.trim();
    let unit_at = s_trim
        .char_indices()
        .last()
        .map(|(i, _)| i)
        .ok_or_else(expected)?;
    let (digits, unit) = s_trim.split_at(unit_at);
    let factor = match unit {
        "s" => 1,
        "m" => 60,
        "h" => 3600,
        "d" => 86_400,
        _ => return Err(expected()),
    };
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(expected());
    }
    let n: i64 = digits.parse().map_err(|_| expected())?;
    if n == 0 {
        return Err(format!("{s:?}: a token's lifetime must be more than zero"));
    }
    n.checked_mul(factor)
        .filter(|&secs| secs <= MAX_LIFETIME_SECS)
        .ok_or_else(|| format!("{s:?} is longer than the ten years a token may live"))
}

/// Unix milliseconds of an RFC 3339 time (`2027-01-31T12:00:00Z`, any offset).
pub fn parse_rfc3339(s: &str) -> Result<i64, String> {
    let t = time::OffsetDateTime::parse(s, &time::format_description::well_known::Rfc3339)
        .map_err(|e| format!("{s:?} is not an RFC 3339 time such as 2027-01-31T12:00:00Z: {e}"))?;
    i64::try_from(t.unix_timestamp_nanos() / 1_000_000)
        .map_err(|_| format!("{s:?} is out of range"))
}

fn record(r: &crate::db::DbRow) -> Result<TokenRecord, sqlx::Error> {
    let scopes: String = r.try_get("scopes")?;
    let time = |col: &str| -> Result<Option<String>, sqlx::Error> {
        Ok(r.try_get::<Option<i64>, _>(col)?.map(rfc3339))
    };
    Ok(TokenRecord {
        id: r.try_get("id")?,
        name: r.try_get("name")?,
        principal: r.try_get("principal")?,
        scopes: scopes
            .split(' ')
            .filter(|s| !s.is_empty())
            .map(String::from)
            .collect(),
        created_at: rfc3339(r.try_get("created_at")?),
        last_used_at: time("last_used_at")?,
        expires_at: time("expires_at")?,
        revoked_at: time("revoked_at")?,
    })
}

/// The columns of a [`TokenRecord`] (never `token_hash`), then `$rest`.
macro_rules! select_token {
    ($rest:literal) => {
        concat!(
            "SELECT id, name, principal, scopes, created_at, last_used_at, expires_at, revoked_at \
             FROM tokens ",
            $rest
        )
    };
}

/// Tokens newest first, revoked and expired ones included, with the keyset pagination of
/// the other listings.
pub async fn list(pool: &Pool, f: &TokenFilter) -> ApiResult<TokenPage> {
    let limit = page_limit(f.limit)?;
    let after = match &f.page_token {
        Some(t) => decode_page_token(t)?,
        None => i64::MAX,
    };
    let rows = sqlx::query(select_token!("WHERE id < $1 ORDER BY id DESC LIMIT $2"))
        .bind(after)
        .bind(limit + 1)
        .fetch_all(pool)
        .await?;
    let mut tokens = Vec::with_capacity(rows.len());
    for r in rows.iter().take(limit as usize) {
        tokens.push(record(r)?);
    }
    let next_page_token = next_page_token(rows.len(), limit, tokens.last().map(|t| t.id));
    Ok(TokenPage {
        tokens,
        next_page_token,
    })
}

/// One token's record; 404 when there is no token `id`.
pub async fn get(pool: &Pool, id: i64) -> ApiResult<TokenRecord> {
    let row = sqlx::query(select_token!("WHERE id = $1"))
        .bind(id)
        .fetch_optional(pool)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no token has id {id}")).field("id"))?;
    Ok(record(&row)?)
}

/// Number of tokens that are neither revoked nor expired, for tests and diagnostics.
pub async fn count_tokens(pool: &Pool) -> Result<i64, sqlx::Error> {
    let row = sqlx::query(
        "SELECT COUNT(*) AS n FROM tokens WHERE revoked_at IS NULL \
         AND (expires_at IS NULL OR expires_at > $1)",
    )
    .bind(now_millis())
    .fetch_one(pool)
    .await?;
    row.try_get("n")
}

/// What [`revoke`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Revocation {
    /// Revoked now (unix ms).
    Revoked(i64),
    /// It had been revoked already, at this time; nothing changed.
    AlreadyRevoked(i64),
}

/// Revokes token `id` in the database (404 when there is none), by `actor`, with its
/// audit record in the same transaction. Revoking a revoked token changes nothing (and
/// records nothing), so a retried revocation is harmless. Servers that have the token
/// cached refuse it once their entry is older than the cache TTL; [`revoke_in`] also
/// evicts it from this server's cache at once.
pub async fn revoke(pool: &Pool, actor: &Actor, id: i64) -> ApiResult<Revocation> {
    let permit = claim(pool, actor, Action::TokenRevoke, Owner::AdminOnly).await?;
    let now = now_millis();
    let mut tx = crate::db::begin_write(pool).await?;
    let updated =
        sqlx::query("UPDATE tokens SET revoked_at = $1 WHERE id = $2 AND revoked_at IS NULL")
            .bind(now)
            .bind(id)
            .execute(&mut *tx)
            .await?;
    if updated.rows_affected() == 1 {
        permit.record(&mut tx, &Object::Token(id), "").await?;
        tx.commit().await?;
        return Ok(Revocation::Revoked(now));
    }
    tx.rollback().await?;
    let row = sqlx::query("SELECT revoked_at FROM tokens WHERE id = $1")
        .bind(id)
        .fetch_optional(pool)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no token has id {id}")).field("id"))?;
    match row.try_get::<Option<i64>, _>("revoked_at")? {
        Some(at) => Ok(Revocation::AlreadyRevoked(at)),
        // Neither revoked nor updated: the row changed in between (another revocation
        // wins the race and sets revoked_at, so this is not expected in practice).
        None => Err(ApiError::conflict(format!(
            "token {id} changed while being revoked; retry"
        ))),
    }
}

/// [`revoke`] by this server (the API): its token cache forgets the token at once.
pub async fn revoke_in(state: &AppState, actor: &Actor, id: i64) -> ApiResult<Revocation> {
    let done = revoke(&state.db, actor, id).await?;
    state.tokens.evict(id);
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_random_and_hash_is_hex() {
        let a = generate_token().unwrap();
        let b = generate_token().unwrap();
        assert_ne!(a, b);
        assert!(a.starts_with("tam_") && a.len() == 4 + 43);
        assert_eq!(hash_token(&a).len(), 64);
    }

    #[test]
    fn lifetimes() {
        assert_eq!(parse_lifetime("90s"), Ok(90));
        assert_eq!(parse_lifetime("15m"), Ok(900));
        assert_eq!(parse_lifetime("12h"), Ok(43_200));
        assert_eq!(parse_lifetime("30d"), Ok(2_592_000));
        assert_eq!(parse_lifetime("3650d"), Ok(MAX_LIFETIME_SECS));
        for bad in [
            "",
            "0",
            "0d",
            "-5d",
            "+5d",
            "5",
            "d",
            "5x",
            "5 d",
            "1.5h",
            "5D",
            "3651d",
            "99999999999999999999d",
            "30dd",
            "é",
        ] {
            assert!(parse_lifetime(bad).is_err(), "{bad:?} was accepted");
        }
        assert!(parse_lifetime("0s").unwrap_err().contains("more than zero"));
    }

    #[test]
    fn absolute_expiry_must_be_ahead_and_within_ten_years() {
        let now = 1_797_220_756_000;
        assert!(check_expires_at("expires_at", now + 1, now).is_ok());
        assert!(check_expires_at("expires_at", now, now).is_err());
        assert!(check_expires_at("expires_at", now - 1, now).is_err());
        assert!(check_expires_at("expires_at", now + MAX_LIFETIME_SECS * 1000 + 1, now).is_err());
        assert_eq!(expires_in("x", 1, now).ok(), Some(now + 1000));
        for bad in [0, -1, MAX_LIFETIME_SECS + 1, i64::MAX, i64::MIN] {
            let e = expires_in("expires_in_seconds", bad, now).err();
            assert_eq!(
                e.and_then(|e| e.field).as_deref(),
                Some("expires_in_seconds"),
                "{bad}"
            );
        }
    }

    #[test]
    fn rfc3339_times() {
        assert_eq!(
            parse_rfc3339("2026-12-14T03:59:16.123Z"),
            Ok(1_797_220_756_123)
        );
        assert_eq!(
            parse_rfc3339("2026-12-14T04:59:16.123+01:00"),
            Ok(1_797_220_756_123)
        );
        assert!(parse_rfc3339("2026-12-14").is_err());
        assert!(parse_rfc3339("tomorrow").is_err());
    }
}
