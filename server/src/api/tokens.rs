//! `/api/v1/tokens`: minting bearer tokens (admin only).

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::AppState;
use crate::auth::{self, Caller, Scope};
use crate::error::responses::{Forbidden, Unauthorized, Unprocessable};
use crate::error::{ApiError, ApiResult};
use crate::extract::ApiJson;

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
    responses((status = 201, body = CreatedToken), Unauthorized, Forbidden, Unprocessable))]
pub async fn create_token(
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
