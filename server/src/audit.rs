//! The audit log (docs/registry.md "Audit log"): one append-only table, `audit_log`, with
//! a record of every write that succeeded and of every ownership refusal. Records are
//! appended only through `crate::ownership` (a success's inside the write's transaction,
//! a refusal's on its own) and read here: the listing of `GET /api/v1/audit` and
//! `transam-registry audit` (newest first, keyset pagination, filters by principal,
//! object and action) and the history on a model's or run's page. Nothing updates or
//! deletes a record.

use serde::{Deserialize, Serialize};
use sqlx::Row;
use utoipa::{IntoParams, ToSchema};

use crate::db::{DbRow, Filter, Pool};
use crate::error::{ApiError, ApiResult};
use crate::ownership::{Action, Actor, Object};
use crate::pagination::{decode_page_token, next_page_token, page_limit};
use crate::time::{now_millis, rfc3339};

/// Whether the write happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Ok,
    /// Refused by an ownership rule (`crate::ownership`).
    Refused,
}

impl Outcome {
    pub fn as_str(self) -> &'static str {
        match self {
            Outcome::Ok => "ok",
            Outcome::Refused => "refused",
        }
    }
}

/// A record to append.
#[derive(Debug)]
pub struct Entry<'a> {
    actor: &'a Actor,
    action: Action,
    object: &'a Object,
    outcome: Outcome,
    detail: &'a str,
}

impl<'a> Entry<'a> {
    pub(crate) fn new(
        actor: &'a Actor,
        action: Action,
        object: &'a Object,
        outcome: Outcome,
        detail: &'a str,
    ) -> Self {
        Entry {
            actor,
            action,
            object,
            outcome,
            detail,
        }
    }
}

/// Appends `entry` through `exec`: a write's transaction, or the pool (a refusal).
pub(crate) async fn append<'e, E>(exec: E, entry: &Entry<'_>) -> Result<(), sqlx::Error>
where
    E: sqlx::Executor<'e, Database = sqlx::Any>,
{
    sqlx::query(
        "INSERT INTO audit_log (at, token_id, principal, action, object_kind, object, outcome, \
         request_id, detail) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)",
    )
    .bind(now_millis())
    .bind(entry.actor.token_id)
    .bind(&entry.actor.principal)
    .bind(entry.action.as_str())
    .bind(entry.object.kind())
    .bind(entry.object.key())
    .bind(entry.outcome.as_str())
    .bind(entry.actor.request_id.as_deref())
    .bind(entry.detail)
    .execute(exec)
    .await
    .map(|_| ())
}

/// One record of the audit log.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct AuditRecord {
    /// Increasing with every record (the pagination key).
    pub id: i64,
    /// RFC 3339 UTC.
    pub at: String,
    /// The token that made the request; null for the command line.
    pub token_id: Option<i64>,
    /// The line or cell the token acts for (`cli` for the command line).
    pub principal: String,
    /// `model.upload`, `model.patch`, `model.yank`, `model.unyank`, `alias.move`,
    /// `run.create`, `run.episode`, `run.complete`, `token.create` or `token.revoke`.
    pub action: String,
    /// `model`, `alias`, `run`, `token` or `cell`.
    pub object_kind: String,
    /// The model's digest, the alias, the run id, the token id or the cell.
    pub object: String,
    /// `ok` or `refused`.
    pub outcome: String,
    /// The request's `x-request-id`; null for the command line.
    pub request_id: Option<String>,
    /// What changed, or why it was refused.
    pub detail: String,
}

/// A page of the audit log, newest first.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct AuditPage {
    pub records: Vec<AuditRecord>,
    /// Pass as `page_token` to get the next page; absent on the last page.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next_page_token: Option<String>,
}

/// Query of `GET /api/v1/audit`: filters combined with AND. An unknown parameter is a 400
/// naming it.
#[derive(Debug, Default, Clone, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct AuditFilter {
    /// Records of this principal.
    pub principal: Option<String>,
    /// Records of this object (a digest, an alias, a run id, a token id, a cell).
    pub object: Option<String>,
    /// Records of this action (e.g. `model.yank`).
    pub action: Option<String>,
    /// Page size, 1–500 (default 50).
    pub limit: Option<u32>,
    /// `next_page_token` of the previous page.
    pub page_token: Option<String>,
}

fn record(r: &DbRow) -> Result<AuditRecord, sqlx::Error> {
    Ok(AuditRecord {
        id: r.try_get("id")?,
        at: rfc3339(r.try_get("at")?),
        token_id: r.try_get("token_id")?,
        principal: r.try_get("principal")?,
        action: r.try_get("action")?,
        object_kind: r.try_get("object_kind")?,
        object: r.try_get("object")?,
        outcome: r.try_get("outcome")?,
        request_id: r.try_get("request_id")?,
        detail: r.try_get("detail")?,
    })
}

/// The records that match `f`, newest first, a page at a time.
pub async fn list(pool: &Pool, f: &AuditFilter) -> ApiResult<AuditPage> {
    let limit = page_limit(f.limit)?;
    if let Some(a) = &f.action
        && !Action::ALL.iter().any(|known| known.as_str() == a)
    {
        let known: Vec<_> = Action::ALL.iter().map(|a| a.as_str()).collect();
        return Err(ApiError::bad_field(
            "action",
            format!("action {a:?} is not one of {}", known.join(", ")),
        ));
    }
    let mut q = Filter::new(
        "SELECT id, at, token_id, principal, action, object_kind, object, outcome, request_id, \
         detail FROM audit_log WHERE 1 = 1",
    );
    if let Some(token) = &f.page_token {
        q.push(" AND id < ").int(decode_page_token(token)?);
    }
    if let Some(v) = &f.principal {
        q.push(" AND principal = ").text(v);
    }
    if let Some(v) = &f.object {
        q.push(" AND object = ").text(v);
    }
    if let Some(v) = &f.action {
        q.push(" AND action = ").text(v);
    }
    q.push(" ORDER BY id DESC LIMIT ").int(limit + 1);
    let rows = q.fetch_all(pool).await?;
    let records = rows
        .iter()
        .take(limit as usize)
        .map(record)
        .collect::<Result<Vec<_>, _>>()?;
    let next_page_token = next_page_token(rows.len(), limit, records.last().map(|r| r.id));
    Ok(AuditPage {
        records,
        next_page_token,
    })
}

/// The newest records of one object (a model's or run's page shows them), at most
/// [`MAX_PAGE_LIMIT`](crate::pagination::MAX_PAGE_LIMIT).
pub async fn history(pool: &Pool, object: &Object) -> ApiResult<Vec<AuditRecord>> {
    let filter = AuditFilter {
        object: Some(object.key()),
        limit: Some(crate::pagination::MAX_PAGE_LIMIT),
        ..AuditFilter::default()
    };
    let page = list(pool, &filter).await?;
    let kind = object.kind();
    Ok(page
        .records
        .into_iter()
        .filter(|r| r.object_kind == kind)
        .collect())
}
