//! The writes of a run: create it, append an episode, complete it. Each checks first
//! (`validate`, `selection`, and the ownership rules: a run belongs to its `target_cell`),
//! writes in one transaction with its audit record, and returns the run as stored.

use super::query::get;
use super::validate::{
    check_completion, check_create, check_episode, check_sources, episode_refusal,
};
use super::{CompleteRun, CreateRun, Episode, RunRecord, selection};
use sqlx::Row;

use crate::error::{ApiError, ApiResult};
use crate::ownership::{self, Action, Actor, Object, Owner, Permit};
use crate::state::AppState;

/// The permit of `actor` to write to run `run_id` (`action`): the principal of its
/// `target_cell`, or admin (403 naming the owner, recorded); 404 naming `id` when there is
/// no such run. A run's target never changes, so it is read before the write.
async fn claim_run<'a>(
    state: &AppState,
    actor: &'a Actor,
    action: Action,
    run_id: i64,
) -> ApiResult<Permit<'a>> {
    let row = sqlx::query("SELECT target_cell FROM runs WHERE id = $1")
        .bind(run_id)
        .fetch_optional(&state.db)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no run with id {run_id}")).field("id"))?;
    let owner: String = row.try_get("target_cell")?;
    let object = Object::Run(run_id);
    ownership::claim(&state.db, actor, action, object, Owner::Principal(&owner)).await
}

/// Creates a run after checking its sources exist and agree on D, for a `target_cell` that
/// is the token's principal (or any, for admin).
pub async fn create(state: &AppState, actor: &Actor, c: CreateRun) -> ApiResult<RunRecord> {
    check_create(&c)?;
    let permit = ownership::claim(
        &state.db,
        actor,
        Action::RunCreate,
        Object::Cell(c.target_cell.clone()),
        Owner::Principal(&c.target_cell),
    )
    .await?;
    let ids = check_sources(state, &c).await?;
    let selection = match &c.selection {
        Some(sel) => Some(selection::check_selection(state, sel, &c.method, &c.sources).await?),
        None => None,
    };
    let instance =
        serde_json::to_string(&c.instance).map_err(|e| ApiError::internal(e.to_string()))?;
    let mut tx = crate::db::begin_write(&state.db).await?;
    let run_id = sqlx::query(
        "INSERT INTO runs (target_cell, driver, phi, instance, method, client_version, state_dim, \
         status, created_by, created_at) VALUES ($1, $2, $3, $4, $5, $6, $7, 'running', $8, $9) \
         RETURNING id",
    )
    .bind(&c.target_cell)
    .bind(&c.instance.driver)
    .bind(c.instance.phi)
    .bind(instance)
    .bind(&c.method)
    .bind(&c.client_version)
    .bind(i64::from(c.state_dim))
    .bind(&actor.name)
    .bind(crate::time::now_millis())
    .fetch_one(&mut *tx)
    .await?
    .try_get::<i64, _>("id")?;
    for (pos, id) in ids.iter().enumerate() {
        sqlx::query("INSERT INTO run_sources (run_id, position, model_id) VALUES ($1, $2, $3)")
            .bind(run_id)
            .bind(pos as i64)
            .bind(id)
            .execute(&mut *tx)
            .await?;
    }
    if let Some(sel) = &selection {
        sqlx::query(
            "INSERT INTO run_selections (run_id, method, seed, transitions) VALUES ($1, $2, $3, $4)",
        )
        .bind(run_id)
        .bind(&sel.method)
        .bind(sel.seed)
        .bind(sel.transitions)
        .execute(&mut *tx)
        .await?;
        for (rank, model_id, error) in &sel.candidates {
            sqlx::query(
                "INSERT INTO run_selection_candidates (run_id, rank, model_id, one_step_error) \
                 VALUES ($1, $2, $3, $4)",
            )
            .bind(run_id)
            .bind(rank)
            .bind(model_id)
            .bind(error)
            .execute(&mut *tx)
            .await?;
        }
    }
    let detail = format!("target_cell {}, method {}", c.target_cell, c.method);
    permit
        .record(&mut tx, &Object::Run(run_id), &detail)
        .await?;
    tx.commit().await?;
    get(state, run_id).await
}

/// Appends an episode: the next index → created (true); a repeat of the last index with
/// identical content → not created (false); anything else → 409.
pub async fn append_episode(
    state: &AppState,
    actor: &Actor,
    run_id: i64,
    e: Episode,
) -> ApiResult<(bool, RunRecord)> {
    check_episode(&e)?;
    let permit = claim_run(state, actor, Action::RunEpisode, run_id).await?;
    let mut tx = crate::db::begin_write(&state.db).await?;
    let inserted = sqlx::query(
        "INSERT INTO run_episodes (run_id, idx, ep_return, success, steps) \
         SELECT $1, $2, $3, $4, $5 WHERE \
         (SELECT status FROM runs WHERE id = $1) = 'running' AND \
         (SELECT COALESCE(MAX(idx), 0) FROM run_episodes WHERE run_id = $1) = $2 - 1",
    )
    .bind(run_id)
    .bind(i64::from(e.index))
    .bind(e.ep_return)
    .bind(i64::from(e.success))
    .bind(i64::from(e.steps))
    .execute(&mut *tx)
    .await;
    match inserted {
        Ok(r) if r.rows_affected() == 1 => {
            let detail = format!("episode {}", e.index);
            permit
                .record(&mut tx, &Object::Run(run_id), &detail)
                .await?;
            tx.commit().await?;
            return Ok((true, get(state, run_id).await?));
        }
        Ok(_) => {}
        Err(err) if crate::db::is_unique_violation(&err) => {}
        Err(err) => return Err(err.into()),
    }
    drop(tx);
    // Not inserted: tell why.
    episode_refusal(get(state, run_id).await?, &e)
}

/// Completes a run with θ_agg. Repeating the identical completion is idempotent.
pub async fn complete(
    state: &AppState,
    actor: &Actor,
    run_id: i64,
    c: CompleteRun,
) -> ApiResult<RunRecord> {
    let permit = claim_run(state, actor, Action::RunComplete, run_id).await?;
    let run = get(state, run_id).await?;
    let first = check_completion(&run, &c)?;
    let theta =
        serde_json::to_string(&c.theta_agg).map_err(|e| ApiError::internal(e.to_string()))?;
    let labels =
        serde_json::to_string(&c.row_labels).map_err(|e| ApiError::internal(e.to_string()))?;
    let mut tx = crate::db::begin_write(&state.db).await?;
    let updated = sqlx::query(
        "UPDATE runs SET status = 'completed', completed_at = $1, theta_agg = $2, row_labels = $3, \
         first_success = $4 WHERE id = $5 AND status = 'running'",
    )
    .bind(crate::time::now_millis())
    .bind(&theta)
    .bind(&labels)
    .bind(first.map(i64::from))
    .bind(run_id)
    .execute(&mut *tx)
    .await?;
    if updated.rows_affected() == 0 {
        tx.rollback().await?;
        let same = run.theta_agg.as_ref() == Some(&c.theta_agg)
            && run.row_labels.as_ref() == Some(&c.row_labels);
        if same {
            return Ok(run);
        }
        return Err(ApiError::conflict(format!(
            "run {run_id} is completed and immutable"
        )));
    }
    let detail = format!("first_success {first:?}");
    permit
        .record(&mut tx, &Object::Run(run_id), &detail)
        .await?;
    tx.commit().await?;
    get(state, run_id).await
}
