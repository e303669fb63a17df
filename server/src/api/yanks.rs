//! `/api/v1/models/{ref}/yank`: yank (PUT), un-yank (DELETE), the history (GET).

use axum::Json;
use axum::extract::State;

use crate::auth::Authorized;
use crate::auth::scope::{ModelsRead, ModelsWrite};
use crate::error::ApiResult;
use crate::error::Problem;
use crate::error::responses::{
    BadRequest, Forbidden, NotFound, NotOwner, PayloadTooLarge, Unauthorized, UnsupportedMediaType,
};
use crate::extract::{ApiJson, ApiPath};
use crate::models::{ModelRecord, ModelRef};
use crate::state::AppState;
use crate::yanks::{self, YankHistory, YankRequest};

/// Yank a model: it stays downloadable by digest (runs that used it stay reproducible)
/// but leaves listings and source selection unless they ask for yanked models. Recorded
/// with the token's name, the time and the reason. For the model's owner or admin (403
/// `not-owner`).
#[utoipa::path(put, path = "/api/v1/models/{ref}/yank", tag = "models",
    params(("ref" = String, Path, description = "sha256 digest (64 hex); not an alias")),
    request_body = YankRequest,
    security(("bearer" = ["models:write"])),
    responses((status = 200, body = ModelRecord, description = "Yanked; the record's `yanked` says by whom, when and why"),
        BadRequest, Unauthorized, NotOwner, NotFound,
        (status = 409, body = Problem, content_type = "application/problem+json", description = "Already yanked (`already-yanked`); the first yank's reason stands"),
        PayloadTooLarge, UnsupportedMediaType,
        (status = 422, body = Problem, content_type = "application/problem+json", description = "Empty, over-long (> 500 characters) or control-character reason, or a body that is not {\"reason\"}")))]
pub async fn yank_model(
    auth: Authorized<ModelsWrite>,
    State(state): State<AppState>,
    ApiPath(r): ApiPath<String>,
    ApiJson(req): ApiJson<YankRequest>,
) -> ApiResult<Json<ModelRecord>> {
    let digest = yanks::parse_digest(&r)?;
    let yanked = yanks::yank(&state, &auth.actor(), &digest, &req.reason).await?;
    Ok(Json(yanked))
}

/// Un-yank a model: listings and source selection see it again. Recorded like a yank;
/// for the model's owner or admin.
#[utoipa::path(delete, path = "/api/v1/models/{ref}/yank", tag = "models",
    params(("ref" = String, Path, description = "sha256 digest (64 hex); not an alias")),
    security(("bearer" = ["models:write"])),
    responses((status = 200, body = ModelRecord, description = "Un-yanked; `yanked` is null"),
        BadRequest, Unauthorized, NotOwner, NotFound,
        (status = 409, body = Problem, content_type = "application/problem+json", description = "The model is not yanked (`not-yanked`)")))]
pub async fn unyank_model(
    auth: Authorized<ModelsWrite>,
    State(state): State<AppState>,
    ApiPath(r): ApiPath<String>,
) -> ApiResult<Json<ModelRecord>> {
    let digest = yanks::parse_digest(&r)?;
    Ok(Json(yanks::unyank(&state, &auth.actor(), &digest).await?))
}

/// A model's current yank and every yank and un-yank so far (who, when, why), oldest first.
#[utoipa::path(get, path = "/api/v1/models/{ref}/yank", tag = "models",
    params(("ref" = String, Path, description = "sha256 digest (64 hex) or alias")),
    security(("bearer" = ["models:read"])),
    responses((status = 200, body = YankHistory), BadRequest, Unauthorized, Forbidden, NotFound))]
pub async fn yank_history(
    _auth: Authorized<ModelsRead>,
    State(state): State<AppState>,
    ApiPath(r): ApiPath<String>,
) -> ApiResult<Json<YankHistory>> {
    Ok(Json(yanks::history(&state, &ModelRef::parse(&r)?).await?))
}
