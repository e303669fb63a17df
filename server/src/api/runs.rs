//! `/api/v1/runs`: list, create, get, append an episode, complete.

use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};

use super::created_or_ok;
use crate::auth::Authorized;
use crate::auth::scope::{ModelsRead, RunsWrite};
use crate::error::responses::{
    BadRequest, Conflict, Forbidden, NotFound, NotOwner, Unauthorized, Unprocessable,
};
use crate::error::{ApiResult, Problem};
use crate::extract::{ApiJson, ApiPath, ApiQuery};
use crate::runs::{self, CompleteRun, CreateRun, Episode, RunFilter, RunPage, RunRecord};
use crate::state::AppState;

/// List transfer runs, newest first (e.g. by target `driver` + `phi`).
#[utoipa::path(get, path = "/api/v1/runs", tag = "runs", params(RunFilter),
    security(("bearer" = ["models:read"])),
    responses((status = 200, body = RunPage), BadRequest, Unauthorized, Forbidden))]
pub async fn list_runs(
    _auth: Authorized<ModelsRead>,
    State(state): State<AppState>,
    ApiQuery(f): ApiQuery<RunFilter>,
) -> ApiResult<Json<RunPage>> {
    Ok(Json(runs::list(&state, &f).await?))
}

/// Start a transfer run for the token's own cell: `target_cell` must be its principal
/// unless the token is admin (403 `not-owner`).
#[utoipa::path(post, path = "/api/v1/runs", tag = "runs", request_body = CreateRun,
    security(("bearer" = ["runs:write"])),
    responses((status = 201, body = RunRecord), BadRequest, Unauthorized, NotOwner,
        (status = 422, body = Problem, content_type = "application/problem+json", description = "Unknown source digest, D mismatch, bad method, bad selection (the field is named)")))]
pub async fn create_run(
    auth: Authorized<RunsWrite>,
    State(state): State<AppState>,
    ApiJson(c): ApiJson<CreateRun>,
) -> ApiResult<Response> {
    let run = runs::create(&state, &auth.actor(), c).await?;
    let location = format!("/api/v1/runs/{}", run.id);
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, location)],
        Json(run),
    )
        .into_response())
}

/// One run with sources and episodes.
#[utoipa::path(get, path = "/api/v1/runs/{id}", tag = "runs",
    params(("id" = i64, Path, description = "Run id")),
    security(("bearer" = ["models:read"])),
    responses((status = 200, body = RunRecord), BadRequest, Unauthorized, Forbidden, NotFound))]
pub async fn get_run(
    _auth: Authorized<ModelsRead>,
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<RunRecord>> {
    Ok(Json(runs::get(&state, id).await?))
}

/// Append the next episode (201); repeating the last one identically is idempotent (200);
/// anything else, or any append to a completed run, is 409. Only for the run's cell
/// (its `target_cell`) or admin (403 `not-owner`).
#[utoipa::path(post, path = "/api/v1/runs/{id}/episodes", tag = "runs",
    params(("id" = i64, Path, description = "Run id")),
    request_body = Episode,
    security(("bearer" = ["runs:write"])),
    responses((status = 201, body = RunRecord), (status = 200, body = RunRecord),
        BadRequest, Unauthorized, NotOwner, NotFound, Conflict, Unprocessable))]
pub async fn append_episode(
    auth: Authorized<RunsWrite>,
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiJson(e): ApiJson<Episode>,
) -> ApiResult<Response> {
    let (created, run) = runs::append_episode(&state, &auth.actor(), id, e).await?;
    let status = created_or_ok(created);
    Ok((status, Json(run)).into_response())
}

/// Complete a run with θ_agg ((K+1)×D); a completed run is immutable. Only for the run's
/// cell (its `target_cell`) or admin (403 `not-owner`).
#[utoipa::path(post, path = "/api/v1/runs/{id}/complete", tag = "runs",
    params(("id" = i64, Path, description = "Run id")),
    request_body = CompleteRun,
    security(("bearer" = ["runs:write"])),
    responses((status = 200, body = RunRecord), BadRequest, Unauthorized, NotOwner, NotFound, Conflict,
        (status = 422, body = Problem, content_type = "application/problem+json", description = "Wrong matrix shape, non-finite number")))]
pub async fn complete_run(
    auth: Authorized<RunsWrite>,
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiJson(c): ApiJson<CompleteRun>,
) -> ApiResult<Json<RunRecord>> {
    Ok(Json(runs::complete(&state, &auth.actor(), id, c).await?))
}
