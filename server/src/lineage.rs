//! Lineage: an aggregate model names its parents (a cell's learned model over the sources
//! it aggregated). At upload, [`check_parents`] accepts the parents only if each is
//! registered, not yanked, and of the aggregate's driver and dimensions; [`record`] then
//! writes the parent rows and the closure of ancestors in the upload's transaction.
//! [`lineage`] reads both directions for `GET /api/v1/models/{ref}/lineage`. An aggregate
//! uploaded with `?run=ID` names the run that learned it: [`check_run`] accepts the link only
//! if it is true (the run exists, belongs to the upload's cell, has the aggregate's parents
//! as its sources in θ row order, and no other model names it), and the upload writes
//! `models.run_id` in its transaction.
//!
//! The graph is acyclic by construction: a child's digest covers its parents' digests, and
//! a parent must be registered before its child, so no model can be its own ancestor. The
//! closure table `model_ancestors` (one row per descendant and ancestor, with the fewest
//! generations between them) is derived from the parents' own rows at upload and never
//! changes afterwards, so reads need no recursive query: a model's yanked ancestors, its
//! ancestors and its descendants are each one indexed lookup.

use axum::http::StatusCode;
use sqlx::Row;

use crate::db::{Connection, DbRow};
use crate::error::{ApiError, ApiResult};
use crate::models::{Extracted, ModelRef, registered_blob};
use crate::state::AppState;
use transam_registry_api::models::{Lineage, LineageNode};

/// A 422 problem of type `type_` about the upload's body.
fn refused(type_: &str, detail: String) -> ApiError {
    ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, type_, detail).field("body")
}

/// An aggregate's checked parents: their row ids in θ row order, and the aggregate's
/// depth (1 + the deepest parent's; 0 for a source, which has none).
#[derive(Debug, Default)]
pub struct Parents {
    pub ids: Vec<i64>,
    pub depth: i64,
}

/// The aggregate's parents, in θ row order (none for a source). Refuses,
/// naming the parent by its row and digest: one that is not registered (422
/// `parent-unknown`), yanked (`parent-yanked`), or of another driver or state or action
/// dimension than the aggregate (`parent-mismatch`).
pub async fn check_parents(state: &AppState, ex: &Extracted) -> ApiResult<Parents> {
    let mut parents = Parents::default();
    for (row, digest) in ex.parents.iter().enumerate() {
        let found = crate::db::read(|| {
            sqlx::query(
                "SELECT m.id, m.driver, m.state_dim, m.action_dim, m.depth, y.model_id AS yanked \
                 FROM models m LEFT JOIN model_yanks y ON y.model_id = m.id WHERE m.digest = $1",
            )
            .bind(digest.as_str())
            .fetch_optional(&state.db)
        })
        .await?;
        let Some(p) = found else {
            return Err(refused(
                "parent-unknown",
                format!("parent {row} ({digest}) is not registered: upload it before its child"),
            ));
        };
        if p.try_get::<Option<i64>, _>("yanked")?.is_some() {
            return Err(refused(
                "parent-yanked",
                format!("parent {row} ({digest}) is yanked: an aggregate cannot build on it"),
            ));
        }
        let driver: String = p.try_get("driver")?;
        let (d, a) = (
            p.try_get::<i64, _>("state_dim")?,
            p.try_get::<i64, _>("action_dim")?,
        );
        if driver != ex.driver || d != ex.state_dim as i64 || a != ex.action_dim as i64 {
            return Err(refused(
                "parent-mismatch",
                format!(
                    "parent {row} ({digest}) is a {driver} model with D = {d}, A = {a}; \
                     this aggregate is {} with D = {}, A = {}",
                    ex.driver, ex.state_dim, ex.action_dim
                ),
            ));
        }
        parents.ids.push(p.try_get("id")?);
        parents.depth = parents.depth.max(p.try_get::<i64, _>("depth")? + 1);
    }
    Ok(parents)
}

/// Writes the parents of the new model `child` (in θ row order) and its closure of
/// ancestors, inside the upload's transaction. Nothing for a source.
pub async fn record(conn: &mut Connection, child: i64, parents: &Parents) -> ApiResult<()> {
    if parents.ids.is_empty() {
        return Ok(());
    }
    for (position, parent) in parents.ids.iter().enumerate() {
        sqlx::query(
            "INSERT INTO model_parents (child_id, position, parent_id) VALUES ($1, $2, $3)",
        )
        .bind(child)
        .bind(position as i64)
        .bind(parent)
        .execute(&mut *conn)
        .await?;
    }
    // The parents at depth 1, and each parent's ancestors one generation further; an
    // ancestor reached by several paths keeps its nearest.
    sqlx::query(
        "INSERT INTO model_ancestors (descendant_id, ancestor_id, depth) \
         SELECT $1, c.ancestor_id, MIN(c.depth) FROM ( \
           SELECT parent_id AS ancestor_id, 1 AS depth FROM model_parents WHERE child_id = $1 \
           UNION ALL \
           SELECT a.ancestor_id, a.depth + 1 FROM model_parents p \
           JOIN model_ancestors a ON a.descendant_id = p.parent_id WHERE p.child_id = $1 \
         ) AS c GROUP BY c.ancestor_id",
    )
    .bind(child)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

/// The columns of a [`LineageNode`] for the models `n` joined to `model_ancestors x`.
const NODE: &str = "SELECT n.digest, n.kind, n.cell, n.driver, n.phi, x.depth, \
     (SELECT string_agg(p.digest, ',' ORDER BY mp.position) FROM model_parents mp \
      JOIN models p ON p.id = mp.parent_id WHERE mp.child_id = n.id) AS parents, \
     y.model_id AS yanked \
     FROM model_ancestors x";

fn node(row: &DbRow) -> ApiResult<LineageNode> {
    let parents: Option<String> = row.try_get("parents")?;
    Ok(LineageNode {
        digest: row.try_get("digest")?,
        kind: row.try_get("kind")?,
        cell: row.try_get("cell")?,
        driver: row.try_get("driver")?,
        phi: row.try_get("phi")?,
        depth: u32::try_from(row.try_get::<i64, _>("depth")?)
            .map_err(|_| ApiError::internal("a lineage depth out of range"))?,
        parents: parents
            .map(|p| p.split(',').map(str::to_string).collect())
            .unwrap_or_default(),
        yanked: row.try_get::<Option<i64>, _>("yanked")?.is_some(),
    })
}

/// The ancestors and descendants of the model `r`, nearest generation first (then oldest
/// upload first). 404 naming `ref` when there is no such model.
pub async fn lineage(state: &AppState, r: &ModelRef) -> ApiResult<Lineage> {
    let (digest, _) = registered_blob(state, r).await?;
    let id = crate::models::id_by_digest(state, &digest)
        .await?
        .ok_or_else(|| crate::models::not_found(r))?;
    let ancestors = format!(
        "{NODE} JOIN models n ON n.id = x.ancestor_id LEFT JOIN model_yanks y ON y.model_id = n.id \
         WHERE x.descendant_id = $1 ORDER BY x.depth, n.id"
    );
    let descendants = format!(
        "{NODE} JOIN models n ON n.id = x.descendant_id LEFT JOIN model_yanks y ON y.model_id = n.id \
         WHERE x.ancestor_id = $1 ORDER BY x.depth, n.id"
    );
    let mut out = Vec::with_capacity(2);
    for sql in [ancestors, descendants] {
        let rows = crate::db::read(|| {
            sqlx::query(sqlx::AssertSqlSafe(sql.clone()))
                .bind(id)
                .fetch_all(&state.db)
        })
        .await?;
        out.push(rows.iter().map(node).collect::<ApiResult<Vec<_>>>()?);
    }
    let descendants = out.pop().unwrap_or_default();
    let ancestors = out.pop().unwrap_or_default();
    Ok(Lineage {
        digest: digest.to_string(),
        ancestors,
        descendants,
    })
}

/// A 422 problem of type `type_` about the upload's `run`.
fn refused_run(type_: &str, detail: String) -> ApiError {
    ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, type_, detail).field("run")
}

/// The 409 of an upload naming run `run`, which the model `by` (when known) names already.
pub fn run_already_published(run: i64, by: Option<&str>) -> ApiError {
    let by = by.map_or(String::new(), |d| format!(" as model {d}"));
    ApiError::new(
        StatusCode::CONFLICT,
        "run-already-published",
        format!("run {run} is published already{by}: a run's final model is one model"),
    )
    .field("run")
}

/// Whether the upload `ex` for `cell` may name run `run_id` as the run that learned it,
/// checked before anything is stored. Refuses with `field` `run`: no such run (422
/// `run-unknown`), a source file (`run-not-aggregate`), a run of another target cell
/// (`run-other-cell`), a run whose sources are not exactly the aggregate's parents in θ
/// row order (`run-sources-mismatch`), a run another model names (409
/// `run-already-published`).
pub async fn check_run(state: &AppState, ex: &Extracted, cell: &str, run_id: i64) -> ApiResult<()> {
    let found = crate::db::read(|| {
        sqlx::query(
            "SELECT target_cell, (SELECT digest FROM models WHERE run_id = $1) AS published \
             FROM runs WHERE id = $1",
        )
        .bind(run_id)
        .fetch_optional(&state.db)
    })
    .await?;
    let Some(run) = found else {
        return Err(refused_run(
            "run-unknown",
            format!("there is no run with id {run_id}"),
        ));
    };
    if ex.kind != crate::models::AGGREGATE_KIND {
        return Err(refused_run(
            "run-not-aggregate",
            format!(
                "the file is a source model; only an aggregate (a model learned in a run, \
                 naming its parents) can name run {run_id}"
            ),
        ));
    }
    let target_cell: String = run.try_get("target_cell")?;
    if target_cell != cell {
        return Err(refused_run(
            "run-other-cell",
            format!("run {run_id} belongs to target cell {target_cell:?}, not to {cell:?}"),
        ));
    }
    let sources: Vec<String> = crate::db::read(|| {
        sqlx::query_scalar(
            "SELECT m.digest FROM run_sources s JOIN models m ON m.id = s.model_id \
             WHERE s.run_id = $1 ORDER BY s.position",
        )
        .bind(run_id)
        .fetch_all(&state.db)
    })
    .await?;
    if sources != ex.parents {
        return Err(refused_run(
            "run-sources-mismatch",
            format!(
                "run {run_id}'s sources are [{}] but the aggregate's parents are [{}]: they must \
                 be the same models in the same θ row order",
                sources.join(", "),
                ex.parents.join(", ")
            ),
        ));
    }
    if let Some(by) = run.try_get::<Option<String>, _>("published")? {
        return Err(run_already_published(run_id, Some(&by)));
    }
    Ok(())
}
