//! The reads of runs: one run with its sources, episodes, selection and published model; the listing with
//! filters and keyset pagination; the targets that have runs.

use serde::Deserialize;
use sqlx::Row;

use crate::db::Filter;
use utoipa::IntoParams;

use super::validate::{check_finite, check_method};
use super::{
    Episode, RankedCandidate, RunPage, RunRecord, RunSelection, RunSource, first_success,
    success_up_to,
};
use crate::error::{ApiError, ApiResult};
use crate::pagination::{decode_page_token, next_page_token, page_limit};
use crate::state::AppState;

/// Filters of `GET /api/v1/runs`.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct RunFilter {
    pub driver: Option<String>,
    /// Target φ (matched within 1e-9).
    pub phi: Option<f64>,
    pub method: Option<String>,
    pub target_cell: Option<String>,
    /// `running` or `completed`.
    pub status: Option<String>,
    pub limit: Option<u32>,
    pub page_token: Option<String>,
}

/// A target instance that has runs, with how many.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetRuns {
    pub driver: String,
    pub phi: f64,
    pub runs: i64,
}

/// Every target (driver, φ) that has runs, by driver then φ, with its number of runs.
pub async fn targets(state: &AppState) -> ApiResult<Vec<TargetRuns>> {
    let rows = sqlx::query_as::<_, (String, f64, i64)>(
        "SELECT driver, phi, COUNT(*) FROM runs GROUP BY driver, phi ORDER BY driver, phi",
    )
    .fetch_all(&state.db)
    .await?;
    Ok(rows
        .into_iter()
        .map(|(driver, phi, runs)| TargetRuns { driver, phi, runs })
        .collect())
}

/// One run with its sources and episodes.
pub async fn get(state: &AppState, run_id: i64) -> ApiResult<RunRecord> {
    let row = crate::db::read(|| {
        // The published model through the unique index on `models.run_id`: one probe.
        sqlx::query(
            "SELECT r.*, (SELECT digest FROM models WHERE run_id = r.id) AS published_model \
             FROM runs r WHERE r.id = $1",
        )
        .bind(run_id)
        .fetch_optional(&state.db)
    })
    .await?
    .ok_or_else(|| ApiError::not_found(format!("no run with id {run_id}")).field("id"))?;
    let mut run = run_from_row(&row)?;
    let sources = sqlx::query(
        "SELECT m.digest, m.cell, m.phi, m.driver, y.reason AS yank_reason, y.yanked_by, y.yanked_at \
         FROM run_sources s JOIN models m ON m.id = s.model_id \
         LEFT JOIN model_yanks y ON y.model_id = m.id WHERE s.run_id = $1 ORDER BY s.position",
    )
    .bind(run_id)
    .fetch_all(&state.db)
    .await?;
    run.sources = sources
        .iter()
        .map(|r| {
            Ok(RunSource {
                digest: r.try_get("digest")?,
                cell: r.try_get("cell")?,
                phi: r.try_get("phi")?,
                driver: r.try_get("driver")?,
                yanked: crate::models::yank_from_row(r)?,
            })
        })
        .collect::<Result<_, sqlx::Error>>()?;
    let eps = sqlx::query(
        "SELECT idx, ep_return, success, steps FROM run_episodes WHERE run_id = $1 ORDER BY idx",
    )
    .bind(run_id)
    .fetch_all(&state.db)
    .await?;
    run.episodes = eps.iter().map(row_episode).collect::<Result<_, _>>()?;
    run.selection = get_selection(state, &run).await?;
    let first = first_success(&run.episodes);
    run.first_success = first;
    if run.status == "completed" {
        run.success_up_to = Some(success_up_to(first));
    }
    Ok(run)
}

/// The stored selection of a run (after its sources are loaded), if any.
async fn get_selection(state: &AppState, run: &RunRecord) -> ApiResult<Option<RunSelection>> {
    let Some(row) =
        sqlx::query("SELECT method, seed, transitions FROM run_selections WHERE run_id = $1")
            .bind(run.id)
            .fetch_optional(&state.db)
            .await?
    else {
        return Ok(None);
    };
    let corrupt = || ApiError::internal(format!("stored selection of run {} is corrupt", run.id));
    let rows = sqlx::query(
        "SELECT c.rank, c.one_step_error, m.digest, m.cell, m.phi FROM run_selection_candidates c \
         JOIN models m ON m.id = c.model_id WHERE c.run_id = $1 ORDER BY c.rank",
    )
    .bind(run.id)
    .fetch_all(&state.db)
    .await?;
    let mut candidates = Vec::with_capacity(rows.len());
    for r in &rows {
        let digest: String = r.try_get("digest")?;
        let source_position = run
            .sources
            .iter()
            .position(|s| s.digest == digest)
            .map(|p| u32::try_from(p).map_err(|_| corrupt()))
            .transpose()?;
        candidates.push(RankedCandidate {
            rank: u32::try_from(r.try_get::<i64, _>("rank")?).map_err(|_| corrupt())?,
            cell: r.try_get("cell")?,
            phi: r.try_get("phi")?,
            one_step_error: r.try_get("one_step_error")?,
            source_position,
            digest,
        });
    }
    Ok(Some(RunSelection {
        method: row.try_get("method")?,
        seed: row
            .try_get::<Option<i64>, _>("seed")?
            .map(|s| u64::try_from(s).map_err(|_| corrupt()))
            .transpose()?,
        transitions: row
            .try_get::<Option<i64>, _>("transitions")?
            .map(|t| u32::try_from(t).map_err(|_| corrupt()))
            .transpose()?,
        candidates,
    }))
}

fn run_from_row(row: &crate::db::DbRow) -> ApiResult<RunRecord> {
    let id: i64 = row.try_get("id")?;
    let corrupt = |what: &str| ApiError::internal(format!("stored {what} of run {id} is corrupt"));
    let instance: String = row.try_get("instance")?;
    let theta: Option<String> = row.try_get("theta_agg")?;
    let labels: Option<String> = row.try_get("row_labels")?;
    Ok(RunRecord {
        id,
        target_cell: row.try_get("target_cell")?,
        instance: serde_json::from_str(&instance).map_err(|_| corrupt("instance"))?,
        method: row.try_get("method")?,
        client_version: row.try_get("client_version")?,
        state_dim: row.try_get::<i64, _>("state_dim")? as u32,
        status: row.try_get("status")?,
        created_by: row.try_get("created_by")?,
        created_at: crate::time::rfc3339(row.try_get("created_at")?),
        completed_at: row
            .try_get::<Option<i64>, _>("completed_at")?
            .map(crate::time::rfc3339),
        sources: Vec::new(),
        episodes: Vec::new(),
        theta_agg: theta
            .map(|t| serde_json::from_str(&t).map_err(|_| corrupt("theta_agg")))
            .transpose()?,
        row_labels: labels
            .map(|t| serde_json::from_str(&t).map_err(|_| corrupt("row_labels")))
            .transpose()?,
        first_success: None,
        success_up_to: None,
        selection: None,
        published_model: row.try_get("published_model")?,
    })
}

/// Lists runs, newest first (keyset pagination on the id).
pub async fn list(state: &AppState, f: &RunFilter) -> ApiResult<RunPage> {
    let limit = page_limit(f.limit)?;
    let mut q = Filter::new("SELECT id FROM runs WHERE 1 = 1");
    if let Some(t) = &f.page_token {
        // The same keyset token as the model listing's (ids are positive).
        let id = decode_page_token(t)?;
        q.push(" AND id < ").int(id);
    }
    if let Some(v) = &f.driver {
        q.push(" AND driver = ").text(v);
    }
    if let Some(v) = f.phi {
        check_finite("phi", v).map_err(|e| ApiError {
            status: axum::http::StatusCode::BAD_REQUEST,
            ..e
        })?;
        q.push(" AND abs(phi - ").real(v).push(") < 1e-9");
    }
    if let Some(v) = &f.method {
        check_method("method", v).map_err(|e| ApiError {
            status: axum::http::StatusCode::BAD_REQUEST,
            ..e
        })?;
        q.push(" AND method = ").text(v);
    }
    if let Some(v) = &f.target_cell {
        q.push(" AND target_cell = ").text(v);
    }
    if let Some(v) = &f.status {
        if v != "running" && v != "completed" {
            return Err(ApiError::bad_field(
                "status",
                "status must be running or completed",
            ));
        }
        q.push(" AND status = ").text(v);
    }
    q.push(" ORDER BY id DESC").limit(limit + 1);
    let ids: Vec<i64> = q
        .fetch_all(&state.db)
        .await?
        .iter()
        .map(|r| r.try_get("id"))
        .collect::<Result<_, _>>()?;
    let mut runs = Vec::new();
    for id in ids.iter().take(limit as usize) {
        runs.push(get(state, *id).await?);
    }
    let next_page_token = next_page_token(ids.len(), limit, runs.last().map(|r| r.id));
    Ok(RunPage {
        runs,
        next_page_token,
    })
}

fn row_episode(r: &crate::db::DbRow) -> Result<Episode, sqlx::Error> {
    Ok(Episode {
        index: r.try_get::<i64, _>("idx")? as u32,
        ep_return: r.try_get("ep_return")?,
        success: r.try_get::<i64, _>("success")? == 1,
        steps: r.try_get::<i64, _>("steps")? as u32,
    })
}
