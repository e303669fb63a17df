//! Yanking a model, as crates.io yanks a version: the model stays stored and downloadable
//! by digest (a run that used it stays reproducible, and a cell that pinned its digest
//! still gets it), but listings and source selection leave it out unless asked for.
//!
//! `model_yanks` holds the current yank of each yanked model (one row while yanked);
//! `model_yank_events` records every yank and un-yank in order, with who (the token's name),
//! when and why. Only the model's owner or an admin may do either (`crate::ownership`).
//! Both tables and the audit record change in one transaction whose first statement
//! writes, so two concurrent yanks of one model cannot both succeed: the second is a 409.

use axum::http::StatusCode;
use sqlx::Row;

use crate::db::Connection;

use crate::error::{ApiError, ApiResult};
use crate::models::{self, ModelRecord, ModelRef};
use crate::ownership::{self, Action, Actor, Object, Owner, Permit};
use crate::state::AppState;
use crate::storage::Sha256Hex;

pub use transam_registry_api::models::{
    MAX_YANK_REASON_CHARS, Yank, YankEvent, YankHistory, YankRequest,
};

/// A yank's reason: at most [`MAX_YANK_REASON_CHARS`] characters, not only white space,
/// no control characters anywhere (422 naming `reason`; the OpenAPI document states the
/// same rule as a pattern). Returns it trimmed.
pub fn validate_reason(reason: &str) -> ApiResult<&str> {
    let trimmed = reason.trim();
    if trimmed.is_empty() {
        return Err(ApiError::unprocessable(
            "reason",
            "a yank needs a reason: say why the model should no longer be chosen",
        ));
    }
    let n = reason.chars().count();
    if n > MAX_YANK_REASON_CHARS {
        return Err(ApiError::unprocessable(
            "reason",
            format!("the reason has {n} characters; at most {MAX_YANK_REASON_CHARS} are allowed"),
        ));
    }
    if reason.chars().any(char::is_control) {
        return Err(ApiError::unprocessable(
            "reason",
            "the reason must not contain control characters (newlines, tabs, …)",
        ));
    }
    Ok(trimmed)
}

/// The model a yank or un-yank names: a digest only (400 naming `ref` otherwise), since an
/// alias can move to another model between looking and yanking.
pub fn parse_digest(r: &str) -> ApiResult<Sha256Hex> {
    Sha256Hex::parse(r).ok_or_else(|| {
        ApiError::bad_field(
            "ref",
            format!(
                "{r:?} is not a sha256 digest (64 lowercase hex digits); a model is yanked by \
                 digest, never by alias, since an alias can move to another model"
            ),
        )
    })
}

/// Appends an event to the model's history, inside the caller's transaction.
async fn record_event(
    conn: &mut Connection,
    model_id: i64,
    action: &str,
    reason: Option<&str>,
    actor: &str,
    at: i64,
) -> Result<(), sqlx::Error> {
    sqlx::query(
        "INSERT INTO model_yank_events (model_id, seq, action, reason, actor, at) \
         SELECT $1, COALESCE(MAX(seq), 0) + 1, $2, $3, $4, $5 FROM model_yank_events \
         WHERE model_id = $1",
    )
    .bind(model_id)
    .bind(action)
    .bind(reason)
    .bind(actor)
    .bind(at)
    .execute(conn)
    .await
    .map(|_| ())
}

/// The row id of the model with this digest, inside a transaction (404 naming `ref`).
async fn model_id(conn: &mut Connection, digest: &Sha256Hex) -> ApiResult<i64> {
    let row = sqlx::query("SELECT id FROM models WHERE digest = $1")
        .bind(digest.as_str())
        .fetch_optional(conn)
        .await?;
    match row {
        Some(row) => Ok(row.try_get("id")?),
        None => Err(models::not_found(&ModelRef::Digest(digest.clone()))),
    }
}

/// The permit of `actor` to yank or un-yank (`action`) the model with this digest: its
/// owner or admin (403 naming the owner otherwise, recorded), 404 naming `ref` when there
/// is no such model. A model's owner never changes, so it is read before the write.
async fn claim_model<'a>(
    state: &AppState,
    actor: &'a Actor,
    action: Action,
    digest: &Sha256Hex,
) -> ApiResult<Permit<'a>> {
    let row = sqlx::query("SELECT cell FROM models WHERE digest = $1")
        .bind(digest.as_str())
        .fetch_optional(&state.db)
        .await?
        .ok_or_else(|| models::not_found(&ModelRef::Digest(digest.clone())))?;
    let owner: String = row.try_get("cell")?;
    let object = Object::Model(digest.to_string());
    ownership::claim(&state.db, actor, action, object, Owner::Principal(&owner)).await
}

/// Yanks a model, for its owner or admin. 404 when no model has this digest, 409 when it is already yanked (the
/// first yank's reason stands; un-yank first to change it), 422 for a bad reason.
pub async fn yank(
    state: &AppState,
    actor: &Actor,
    digest: &Sha256Hex,
    reason: &str,
) -> ApiResult<ModelRecord> {
    let reason = validate_reason(reason)?;
    let permit = claim_model(state, actor, Action::ModelYank, digest).await?;
    let now = crate::time::now_millis();
    let mut tx = crate::db::begin_write(&state.db).await?;
    // Writing first takes the write lock before anything is read.
    let inserted = sqlx::query(
        "INSERT INTO model_yanks (model_id, reason, yanked_by, yanked_at) \
         SELECT id, $1, $2, $3 FROM models WHERE digest = $4 ON CONFLICT (model_id) DO NOTHING",
    )
    .bind(reason)
    .bind(&actor.name)
    .bind(now)
    .bind(digest.as_str())
    .execute(&mut *tx)
    .await?;
    let id = model_id(&mut tx, digest).await?;
    if inserted.rows_affected() == 0 {
        let row = sqlx::query(
            "SELECT reason AS yank_reason, yanked_by, yanked_at FROM model_yanks WHERE model_id = $1",
        )
        .bind(id)
        .fetch_one(&mut *tx)
        .await?;
        let detail = match models::yank_from_row(&row)? {
            Some(y) => format!(
                "model {digest} is already yanked (by {:?} at {}: {:?}); un-yank it first to \
                 yank it with another reason",
                y.by, y.at, y.reason
            ),
            None => format!("model {digest} is already yanked"),
        };
        return Err(ApiError::new(StatusCode::CONFLICT, "already-yanked", detail).field("ref"));
    }
    record_event(&mut tx, id, "yank", Some(reason), &actor.name, now).await?;
    let object = Object::Model(digest.to_string());
    permit.record(&mut tx, &object, reason).await?;
    tx.commit().await?;
    models::get(state, &ModelRef::Digest(digest.clone())).await
}

/// Un-yanks a model, for its owner or admin: listings and source selection see it again. 404 when no model has
/// this digest, 409 when it is not yanked.
pub async fn unyank(state: &AppState, actor: &Actor, digest: &Sha256Hex) -> ApiResult<ModelRecord> {
    let permit = claim_model(state, actor, Action::ModelUnyank, digest).await?;
    let now = crate::time::now_millis();
    let mut tx = crate::db::begin_write(&state.db).await?;
    let deleted = sqlx::query(
        "DELETE FROM model_yanks WHERE model_id = (SELECT id FROM models WHERE digest = $1)",
    )
    .bind(digest.as_str())
    .execute(&mut *tx)
    .await?;
    let id = model_id(&mut tx, digest).await?;
    if deleted.rows_affected() == 0 {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "not-yanked",
            format!("model {digest} is not yanked, so there is nothing to un-yank"),
        )
        .field("ref"));
    }
    record_event(&mut tx, id, "unyank", None, &actor.name, now).await?;
    let object = Object::Model(digest.to_string());
    permit.record(&mut tx, &object, "").await?;
    tx.commit().await?;
    models::get(state, &ModelRef::Digest(digest.clone())).await
}

/// A model's current yank and its every yank and un-yank, oldest first.
pub async fn history(state: &AppState, r: &ModelRef) -> ApiResult<YankHistory> {
    let record = models::get(state, r).await?;
    let rows = sqlx::query(
        "SELECT e.action, e.reason, e.actor, e.at FROM model_yank_events e \
         JOIN models m ON m.id = e.model_id WHERE m.digest = $1 ORDER BY e.seq",
    )
    .bind(&record.digest)
    .fetch_all(&state.db)
    .await?;
    let events = rows
        .iter()
        .map(|r| {
            Ok(YankEvent {
                action: r.try_get("action")?,
                reason: r.try_get("reason")?,
                by: r.try_get("actor")?,
                at: crate::time::rfc3339(r.try_get("at")?),
            })
        })
        .collect::<Result<_, sqlx::Error>>()?;
    Ok(YankHistory {
        digest: record.digest,
        yanked: record.yanked,
        events,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasons() {
        assert_eq!(
            validate_reason("  bad φ calibration ").ok(),
            Some("bad φ calibration")
        );
        assert!(validate_reason("").is_err());
        assert!(validate_reason("   ").is_err());
        assert!(validate_reason("a\nb").is_err());
        assert!(validate_reason(&"x".repeat(MAX_YANK_REASON_CHARS)).is_ok());
        let long = validate_reason(&"é".repeat(MAX_YANK_REASON_CHARS + 1)).unwrap_err();
        assert_eq!(long.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(long.field.as_deref(), Some("reason"));
    }

    #[test]
    fn only_digests_are_yanked() {
        assert!(parse_digest(&"a".repeat(64)).is_ok());
        let e = parse_digest("latest").unwrap_err();
        assert_eq!(e.status, StatusCode::BAD_REQUEST);
        assert!(e.detail.contains("alias"));
    }
}
