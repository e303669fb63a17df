//! HTTP handlers of the JSON API (thin: parse, authorise, call the domain module) and the
//! OpenAPI document, which `utoipa-axum` builds from the same `routes!` that build the
//! router, so the two cannot drift apart.

mod download;

use std::sync::OnceLock;

use axum::Json;
use axum::body::Body;
use axum::extract::{FromRequest, FromRequestParts, Request, State};
use axum::http::request::Parts;
use axum::http::{HeaderMap, Method, StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};
use utoipa::{Modify, OpenApi, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::AppState;
use crate::auth::{self, Caller, Scope};
use crate::error::{ApiError, ApiResult, Problem, from_rejection};
use crate::models::{
    self, ModelFilter, ModelPage, ModelPatch, ModelRecord, ModelRef, UploadParams,
};
use crate::runs::{self, CompleteRun, CreateRun, Episode, RunFilter, RunPage, RunRecord};

/// JSON body extractor whose rejections are problem+json naming the body.
pub struct ApiJson<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        match Json::<T>::from_request(req, state).await {
            Ok(Json(v)) => Ok(ApiJson(v)),
            Err(r) => Err(from_rejection("body", r.status(), r.body_text())),
        }
    }
}

/// Query extractor with problem+json rejections (unknown or mistyped parameters → 400).
pub struct ApiQuery<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequestParts<S> for ApiQuery<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(q) => Ok(ApiQuery(q.0)),
            Err(r) => Err(from_rejection(
                "query",
                StatusCode::BAD_REQUEST,
                r.body_text(),
            )),
        }
    }
}

/// Path extractor with problem+json rejections.
pub struct ApiPath<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned + Send> FromRequestParts<S> for ApiPath<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        match axum::extract::Path::<T>::from_request_parts(parts, state).await {
            Ok(p) => Ok(ApiPath(p.0)),
            Err(r) => Err(from_rejection(
                "path",
                StatusCode::BAD_REQUEST,
                r.body_text(),
            )),
        }
    }
}

struct SecurityAddon;

impl Modify for SecurityAddon {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(Http::new(HttpAuthScheme::Bearer)),
        );
    }
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "TRANS-AM model registry",
        description = "Source dynamics models and transfer runs. Errors are RFC 9457 application/problem+json."
    ),
    modifiers(&SecurityAddon),
    components(schemas(Problem))
)]
struct ApiDoc;

/// Every route of the service (API, OpenAPI document, health, web view) with its
/// OpenAPI description.
pub fn openapi_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(health))
        .routes(routes!(openapi_json))
        .routes(routes!(list_models, upload_model))
        .routes(routes!(get_model, patch_model))
        .routes(routes!(download::download_model))
        .routes(routes!(list_runs, create_run))
        .routes(routes!(get_run))
        .routes(routes!(append_episode))
        .routes(routes!(complete_run))
        .routes(routes!(create_token))
        .merge(crate::web::routes())
}

/// The OpenAPI document (built once).
pub fn openapi_document() -> &'static str {
    static DOC: OnceLock<String> = OnceLock::new();
    DOC.get_or_init(|| {
        openapi_router()
            .into_openapi()
            .to_pretty_json()
            .unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    })
}

pub async fn unknown_route(method: Method, uri: Uri) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "route-not-found",
        format!("no route for {method} {}", uri.path()),
    )
}

pub async fn method_not_allowed(method: Method, uri: Uri) -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method-not-allowed",
        format!("{method} is not allowed on {}", uri.path()),
    )
}

#[derive(Serialize, Deserialize, ToSchema)]
pub struct Health {
    pub status: String,
}

/// Liveness and database check.
#[utoipa::path(get, path = "/health", tag = "service",
    responses((status = 200, body = Health), (status = 500, body = Problem, content_type = "application/problem+json")))]
async fn health(State(state): State<AppState>) -> ApiResult<Json<Health>> {
    sqlx::query("SELECT 1").execute(&state.db).await?;
    Ok(Json(Health {
        status: "ok".into(),
    }))
}

/// This document.
#[utoipa::path(get, path = "/api/v1/openapi.json", tag = "service",
    responses((status = 200, description = "The OpenAPI 3.1 document", content_type = "application/json")))]
async fn openapi_json() -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        openapi_document(),
    )
        .into_response()
}

/// List models, newest first, filtered, with keyset pagination.
#[utoipa::path(get, path = "/api/v1/models", tag = "models", params(ModelFilter),
    security(("bearer" = ["models:read"])),
    responses((status = 200, body = ModelPage),
        (status = 400, body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 403, body = Problem, content_type = "application/problem+json")))]
async fn list_models(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(filter): ApiQuery<ModelFilter>,
) -> ApiResult<Json<ModelPage>> {
    caller.require(Scope::ModelsRead)?;
    Ok(Json(models::list(&state, &filter).await?))
}

/// Upload a model file (raw safetensors bytes). 201 for a new version, 200 when the same
/// bytes were already stored (idempotent; nothing is written twice).
#[utoipa::path(post, path = "/api/v1/models", tag = "models", params(UploadParams),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "The safetensors file"),
    security(("bearer" = ["models:write"])),
    responses((status = 201, body = ModelRecord, description = "Stored a new version"),
        (status = 200, body = ModelRecord, description = "These bytes were already stored"),
        (status = 400, body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 403, body = Problem, content_type = "application/problem+json"),
        (status = 413, body = Problem, content_type = "application/problem+json"),
        (status = 415, body = Problem, content_type = "application/problem+json"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "The file breaks a strict-reader rule; `type` names it")))]
async fn upload_model(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(params): ApiQuery<UploadParams>,
    headers: HeaderMap,
    body: Body,
) -> ApiResult<Response> {
    caller.require(Scope::ModelsWrite)?;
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
    let (created, record) = models::upload(&state, &caller, params, content_length, body).await?;
    let status = if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    let location = format!("/api/v1/models/{}", record.digest);
    Ok((status, [(header::LOCATION, location)], Json(record)).into_response())
}

/// Metadata of one model, by digest or alias.
#[utoipa::path(get, path = "/api/v1/models/{ref}", tag = "models",
    params(("ref" = String, Path, description = "sha256 digest (64 hex) or alias")),
    security(("bearer" = ["models:read"])),
    responses((status = 200, body = ModelRecord),
        (status = 400, body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 404, body = Problem, content_type = "application/problem+json")))]
async fn get_model(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(r): ApiPath<String>,
) -> ApiResult<Json<ModelRecord>> {
    caller.require(Scope::ModelsRead)?;
    Ok(Json(models::get(&state, &ModelRef::parse(&r)?).await?))
}

/// Change description, tags or aliases (nothing else is mutable).
#[utoipa::path(patch, path = "/api/v1/models/{ref}", tag = "models",
    params(("ref" = String, Path, description = "sha256 digest (64 hex) or alias")),
    request_body = ModelPatch,
    security(("bearer" = ["models:write"])),
    responses((status = 200, body = ModelRecord),
        (status = 400, body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 403, body = Problem, content_type = "application/problem+json"),
        (status = 404, body = Problem, content_type = "application/problem+json")))]
async fn patch_model(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(r): ApiPath<String>,
    ApiJson(p): ApiJson<ModelPatch>,
) -> ApiResult<Json<ModelRecord>> {
    caller.require(Scope::ModelsWrite)?;
    Ok(Json(models::patch(&state, &ModelRef::parse(&r)?, p).await?))
}

/// List transfer runs, newest first (e.g. by target `driver` + `phi`).
#[utoipa::path(get, path = "/api/v1/runs", tag = "runs", params(RunFilter),
    security(("bearer" = ["models:read"])),
    responses((status = 200, body = RunPage),
        (status = 400, body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json")))]
async fn list_runs(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(f): ApiQuery<RunFilter>,
) -> ApiResult<Json<RunPage>> {
    caller.require(Scope::ModelsRead)?;
    Ok(Json(runs::list(&state, &f).await?))
}

/// Start a transfer run.
#[utoipa::path(post, path = "/api/v1/runs", tag = "runs", request_body = CreateRun,
    security(("bearer" = ["runs:write"])),
    responses((status = 201, body = RunRecord),
        (status = 400, body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 403, body = Problem, content_type = "application/problem+json"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "Unknown source digest, D mismatch, bad method, bad selection (the field is named)")))]
async fn create_run(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(c): ApiJson<CreateRun>,
) -> ApiResult<Response> {
    caller.require(Scope::RunsWrite)?;
    let run = runs::create(&state, &caller, c).await?;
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
    responses((status = 200, body = RunRecord),
        (status = 400, body = Problem, content_type = "application/problem+json"),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 404, body = Problem, content_type = "application/problem+json")))]
async fn get_run(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<RunRecord>> {
    caller.require(Scope::ModelsRead)?;
    Ok(Json(runs::get(&state, id).await?))
}

/// Append the next episode (201); repeating the last one identically is idempotent (200);
/// anything else, or any append to a completed run, is 409.
#[utoipa::path(post, path = "/api/v1/runs/{id}/episodes", tag = "runs",
    params(("id" = i64, Path, description = "Run id")),
    request_body = Episode,
    security(("bearer" = ["runs:write"])),
    responses((status = 201, body = RunRecord), (status = 200, body = RunRecord),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 403, body = Problem, content_type = "application/problem+json"),
        (status = 404, body = Problem, content_type = "application/problem+json"),
        (status = 409, body = Problem, content_type = "application/problem+json"),
        (status = 422, body = Problem, content_type = "application/problem+json")))]
async fn append_episode(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJson(e): ApiJson<Episode>,
) -> ApiResult<Response> {
    caller.require(Scope::RunsWrite)?;
    let (created, run) = runs::append_episode(&state, id, e).await?;
    let status = if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, Json(run)).into_response())
}

/// Complete a run with θ_agg ((K+1)×D); a completed run is immutable.
#[utoipa::path(post, path = "/api/v1/runs/{id}/complete", tag = "runs",
    params(("id" = i64, Path, description = "Run id")),
    request_body = CompleteRun,
    security(("bearer" = ["runs:write"])),
    responses((status = 200, body = RunRecord),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 403, body = Problem, content_type = "application/problem+json"),
        (status = 404, body = Problem, content_type = "application/problem+json"),
        (status = 409, body = Problem, content_type = "application/problem+json"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "Wrong matrix shape, non-finite number")))]
async fn complete_run(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJson(c): ApiJson<CompleteRun>,
) -> ApiResult<Json<RunRecord>> {
    caller.require(Scope::RunsWrite)?;
    Ok(Json(runs::complete(&state, id, c).await?))
}

#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateToken {
    pub name: String,
    /// Any of `models:read`, `models:write`, `runs:write`, `admin`.
    pub scopes: Vec<String>,
}

#[derive(Serialize, Deserialize, ToSchema)]
pub struct CreatedToken {
    pub name: String,
    pub scopes: Vec<String>,
    /// The bearer token. It is shown only here; the server keeps its sha256 only.
    pub token: String,
}

/// Mint a token (admin only; there is no sign-up).
#[utoipa::path(post, path = "/api/v1/tokens", tag = "auth", request_body = CreateToken,
    security(("bearer" = ["admin"])),
    responses((status = 201, body = CreatedToken),
        (status = 401, body = Problem, content_type = "application/problem+json"),
        (status = 403, body = Problem, content_type = "application/problem+json"),
        (status = 422, body = Problem, content_type = "application/problem+json")))]
async fn create_token(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(req): ApiJson<CreateToken>,
) -> ApiResult<Response> {
    caller.require(Scope::Admin)?;
    let scopes = auth::parse_scopes(&req.scopes.join(" "))
        .map_err(|e| ApiError::unprocessable("scopes", e))?;
    let token = auth::create_token(&state.db, &req.name, &scopes).await?;
    let body = CreatedToken {
        name: req.name,
        scopes: scopes.iter().map(|s| s.as_str().to_string()).collect(),
        token,
    };
    Ok((StatusCode::CREATED, Json(body)).into_response())
}
