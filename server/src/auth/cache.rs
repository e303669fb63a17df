//! Who a token belongs to ([`Caller`]) and the positive lookups of tokens, cached for
//! [`Config::token_cache_ttl`](crate::state::Config) ([`TokenCache`], one per server, in
//! its `AppState`).

use std::collections::HashMap;
use std::sync::RwLock;
use std::time::{Duration, Instant};

use axum::http::StatusCode;

use transam_registry_api::auth::{Scope, scopes_to_string};

use crate::error::ApiError;

/// The authenticated caller of a request. Handlers get one only through [`Authorized`],
/// which has checked the scope already.
#[derive(Debug, Clone)]
pub struct Caller {
    /// The token's row id.
    pub id: i64,
    /// The token's label.
    pub name: String,
    /// The line or cell the token acts for (`crate::ownership`).
    pub principal: String,
    pub scopes: Vec<Scope>,
}

impl Caller {
    /// Whether the token holds `admin`, which acts for every principal.
    pub fn is_admin(&self) -> bool {
        self.scopes.contains(&Scope::Admin)
    }

    pub fn has(&self, scope: Scope) -> bool {
        self.scopes.contains(&Scope::Admin) || self.scopes.contains(&scope)
    }

    pub(super) fn lacks(&self, scope: Scope) -> ApiError {
        ApiError::new(
            StatusCode::FORBIDDEN,
            "insufficient-scope",
            format!(
                "token {:?} lacks the scope {} (it has: {})",
                self.name,
                scope.as_str(),
                scopes_to_string(&self.scopes)
            ),
        )
        .field("scope")
    }
}

/// Default lifetime of a token cache entry: how long a token revoked by another process
/// (`transam-registry token revoke`) may still be accepted. A revocation through the API
/// evicts the entry at once, and expiry is checked on every request, cached or not.
pub const TOKEN_CACHE_TTL: Duration = Duration::from_secs(10);

/// `last_used_at` is written at most once per this interval per token (and server
/// process), so a busy token costs one write a minute, not one a request.
pub const LAST_USED_GRANULARITY: Duration = Duration::from_secs(60);

#[derive(Debug, Clone)]
pub(super) struct CachedToken {
    pub(super) caller: Caller,
    /// Unix ms; checked on every hit.
    pub(super) expires_at: Option<i64>,
    /// Unix ms of the last write of `last_used_at` known to this process.
    pub(super) last_used_at: Option<i64>,
    pub(super) fetched: Instant,
}

/// Positive lookups, cached for [`Config::token_cache_ttl`](crate::state::Config) so that hot
/// paths do not query the token table on every request.
#[derive(Debug)]
pub struct TokenCache {
    ttl: Duration,
    entries: RwLock<HashMap<String, CachedToken>>,
}

impl TokenCache {
    pub fn new(ttl: Duration) -> Self {
        TokenCache {
            ttl,
            entries: RwLock::default(),
        }
    }

    pub(super) fn get(&self, hash: &str) -> Option<CachedToken> {
        let map = self.entries.read().ok()?;
        let entry = map.get(hash)?;
        (entry.fetched.elapsed() < self.ttl).then(|| entry.clone())
    }

    pub(super) fn put(&self, hash: String, entry: CachedToken) {
        if let Ok(mut map) = self.entries.write() {
            if map.len() > 10_000 {
                map.clear();
            }
            map.insert(hash, entry);
        }
    }

    /// Drops the entry of token `id` (after it was revoked in this process).
    pub fn evict(&self, id: i64) {
        if let Ok(mut map) = self.entries.write() {
            map.retain(|_, e| e.caller.id != id);
        }
    }

    /// Whether this use of the token should be written as its `last_used_at` (at most once
    /// per [`LAST_USED_GRANULARITY`]); if so, the entry now says it was.
    pub(super) fn claim_last_use(&self, hash: &str, now: i64) -> bool {
        let Ok(mut map) = self.entries.write() else {
            return false;
        };
        let Some(entry) = map.get_mut(hash) else {
            return false;
        };
        let due = entry
            .last_used_at
            .is_none_or(|t| now.saturating_sub(t) >= LAST_USED_GRANULARITY.as_millis() as i64);
        if due {
            entry.last_used_at = Some(now);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn admin_implies_everything() {
        let c = Caller {
            id: 1,
            name: "a".into(),
            principal: "a".into(),
            scopes: vec![Scope::Admin],
        };
        assert!(Scope::ALL.iter().all(|&s| c.has(s)));
        let r = Caller {
            id: 2,
            name: "r".into(),
            principal: "r".into(),
            scopes: vec![Scope::ModelsRead],
        };
        assert!(!r.has(Scope::ModelsWrite));
        let e = r.lacks(Scope::ModelsWrite);
        assert_eq!(e.status, StatusCode::FORBIDDEN);
        assert!(e.detail.contains("models:write"));
    }

    #[test]
    fn last_use_is_claimed_once_per_granularity() {
        let cache = TokenCache::new(TOKEN_CACHE_TTL);
        let entry = CachedToken {
            caller: Caller {
                id: 7,
                name: "c".into(),
                principal: "c".into(),
                scopes: vec![Scope::ModelsRead],
            },
            expires_at: None,
            last_used_at: None,
            fetched: Instant::now(),
        };
        cache.put("h".into(), entry);
        let minute = LAST_USED_GRANULARITY.as_millis() as i64;
        assert!(cache.claim_last_use("h", 1_000));
        assert!(!cache.claim_last_use("h", 1_000 + minute - 1));
        assert!(cache.claim_last_use("h", 1_000 + minute));
        assert!(!cache.claim_last_use("unknown", 0));
        cache.evict(7);
        assert!(cache.get("h").is_none());
    }
}
