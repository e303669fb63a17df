//! `/api/v1/models`: list, upload, metadata, patch (the download is `download.rs`).

use axum::Json;
use axum::body::Body;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};

use super::created_or_ok;
use crate::auth::Authorized;
use crate::auth::scope::{ModelsRead, ModelsWrite};
use crate::error::responses::{
    BadRequest, Forbidden, NotFound, NotOwner, PayloadTooLarge, Unauthorized, Unprocessable,
    UnsupportedMediaType,
};
use crate::error::{ApiError, ApiResult, Problem};
use crate::extract::{ApiJson, ApiPath, ApiQuery};
use crate::lineage;
use crate::models::{
    self, ModelFilter, ModelPage, ModelPatch, ModelRecord, ModelRef, UploadParams,
};
use crate::state::AppState;
use transam_registry_api::models::Lineage;

/// List models, newest first, filtered, with keyset pagination.
#[utoipa::path(get, path = "/api/v1/models", tag = "models", params(ModelFilter),
    security(("bearer" = ["models:read"])),
    responses((status = 200, body = ModelPage), BadRequest, Unauthorized, Forbidden))]
pub async fn list_models(
    _auth: Authorized<ModelsRead>,
    State(state): State<AppState>,
    ApiQuery(filter): ApiQuery<ModelFilter>,
) -> ApiResult<Json<ModelPage>> {
    Ok(Json(models::list(&state, &filter).await?))
}

/// Upload a model file (raw safetensors bytes): a source, or an aggregate whose parents
/// are registered. 201 for a new version, 200 when the same bytes were already stored
/// (idempotent; nothing is written twice, and `run` is ignored: the stored record wins).
/// `cell` must be the token's principal unless the token is admin (403 `not-owner`).
/// With `run`, the aggregate is linked to the run that learned it, once the link is checked.
#[utoipa::path(post, path = "/api/v1/models", tag = "models", params(UploadParams),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "The safetensors file"),
    security(("bearer" = ["models:write"])),
    responses((status = 201, body = ModelRecord, description = "Stored a new version"),
        (status = 200, body = ModelRecord, description = "These bytes were already stored"),
        BadRequest, Unauthorized, NotOwner, PayloadTooLarge, UnsupportedMediaType,
        (status = 422, body = Problem, content_type = "application/problem+json", description = "The file breaks a strict-reader rule, or an aggregate's parent is not registered, yanked, or of another driver or dimension (`parent-unknown`, `parent-yanked`, `parent-mismatch`, naming the parent), or the `run` it names is not the run that learned it (`field` `run`: `run-unknown`, `run-not-aggregate` for a source, `run-other-cell`, `run-sources-mismatch` when the run's sources are not the aggregate's parents in θ row order); `type` names it, and nothing was stored"),
        (status = 409, body = Problem, content_type = "application/problem+json", description = "Another model already names this `run` (`run-already-published`, `field` `run`, naming that model); nothing was stored"),
        (status = 503, body = Problem, content_type = "application/problem+json",
            description = "As many uploads as the registry accepts at once (`--max-concurrent-uploads`) are in progress, `type` `too-many-uploads`; or the blob store or the database does not answer (`blob-store-unavailable`, `database-unavailable`; no row was inserted)",
            headers(("Retry-After" = u64, description = "Seconds to wait before retrying")))))]
pub async fn upload_model(
    auth: Authorized<ModelsWrite>,
    State(state): State<AppState>,
    ApiQuery(params): ApiQuery<UploadParams>,
    headers: HeaderMap,
    body: Body,
) -> ApiResult<Response> {
    if let Some(ct) = headers.get(header::CONTENT_TYPE)
        && !ct.as_bytes().starts_with(b"application/octet-stream")
    {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported-media-type",
            "upload the raw file with Content-Type: application/octet-stream",
        )
        .field("Content-Type"));
    }
    let content_length = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    let (created, record) =
        models::upload(&state, &auth.actor(), params, content_length, body).await?;
    let status = created_or_ok(created);
    let location = format!("/api/v1/models/{}", record.digest);
    Ok((status, [(header::LOCATION, location)], Json(record)).into_response())
}

/// Metadata of one model, by digest or alias.
#[utoipa::path(get, path = "/api/v1/models/{ref}", tag = "models",
    params(("ref" = String, Path, description = "sha256 digest (64 hex) or alias")),
    security(("bearer" = ["models:read"])),
    responses((status = 200, body = ModelRecord), BadRequest, Unauthorized, Forbidden, NotFound))]
pub async fn get_model(
    _auth: Authorized<ModelsRead>,
    State(state): State<AppState>,
    ApiPath(r): ApiPath<String>,
) -> ApiResult<Json<ModelRecord>> {
    Ok(Json(models::get(&state, &ModelRef::parse(&r)?).await?))
}

/// The model's lineage: its ancestors (an aggregate's parents, theirs, …) and its
/// descendants (the aggregates built on it, …), nearest generation first.
#[utoipa::path(get, path = "/api/v1/models/{ref}/lineage", tag = "models",
    params(("ref" = String, Path, description = "sha256 digest (64 hex) or alias")),
    security(("bearer" = ["models:read"])),
    responses((status = 200, body = Lineage), BadRequest, Unauthorized, Forbidden, NotFound))]
pub async fn model_lineage(
    _auth: Authorized<ModelsRead>,
    State(state): State<AppState>,
    ApiPath(r): ApiPath<String>,
) -> ApiResult<Json<Lineage>> {
    Ok(Json(lineage::lineage(&state, &ModelRef::parse(&r)?).await?))
}

/// Change description, tags or aliases (nothing else is mutable): for the model's owner
/// (its `cell`) or admin. An alias that names a model of another principal cannot be
/// taken (403 `not-owner` naming its owner).
#[utoipa::path(patch, path = "/api/v1/models/{ref}", tag = "models",
    params(("ref" = String, Path, description = "sha256 digest (64 hex) or alias")),
    request_body = ModelPatch,
    security(("bearer" = ["models:write"])),
    responses((status = 200, body = ModelRecord), BadRequest, Unauthorized, NotOwner, NotFound,
        Unprocessable))]
pub async fn patch_model(
    auth: Authorized<ModelsWrite>,
    State(state): State<AppState>,
    ApiPath(r): ApiPath<String>,
    ApiJson(p): ApiJson<ModelPatch>,
) -> ApiResult<Json<ModelRecord>> {
    let r = ModelRef::parse(&r)?;
    Ok(Json(models::patch(&state, &auth.actor(), &r, p).await?))
}
