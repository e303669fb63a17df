//! `/api/v1/tokens`: mint, list and revoke bearer tokens (admin only). The lifecycle is
//! `crate::tokens`'.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

use crate::auth::Authorized;
use crate::auth::scope::Admin;
use crate::error::ApiResult;
use crate::error::responses::{BadRequest, Forbidden, NotFound, Unauthorized, Unprocessable};
use crate::extract::{ApiJson, ApiPath, ApiQuery};
use crate::state::AppState;
use crate::tokens::{self, CreateToken, CreatedToken, TokenFilter, TokenPage};

/// Mint a token (admin only; there is no sign-up), optionally expiring.
#[utoipa::path(post, path = "/api/v1/tokens", tag = "auth", request_body = CreateToken,
    security(("bearer" = ["admin"])),
    responses((status = 201, body = CreatedToken), BadRequest, Unauthorized, Forbidden, Unprocessable))]
pub async fn create_token(
    auth: Authorized<Admin>,
    State(state): State<AppState>,
    ApiJson(req): ApiJson<CreateToken>,
) -> ApiResult<Response> {
    let created = tokens::create(&state.db, &auth.actor(), req).await?;
    Ok((StatusCode::CREATED, Json(created)).into_response())
}

/// List tokens, newest first, revoked and expired ones included (never a token or its
/// hash), with keyset pagination.
#[utoipa::path(get, path = "/api/v1/tokens", tag = "auth", params(TokenFilter),
    security(("bearer" = ["admin"])),
    responses((status = 200, body = TokenPage), BadRequest, Unauthorized, Forbidden))]
pub async fn list_tokens(
    _auth: Authorized<Admin>,
    State(state): State<AppState>,
    ApiQuery(filter): ApiQuery<TokenFilter>,
) -> ApiResult<Json<TokenPage>> {
    Ok(Json(tokens::list(&state.db, &filter).await?))
}

/// Revoke a token: refused from now on by this server, and by others within their token
/// cache TTL. Revoking a revoked token changes nothing and is 204 again.
#[utoipa::path(delete, path = "/api/v1/tokens/{id}", tag = "auth",
    params(("id" = i64, Path, description = "Token id (from the list or the creation)")),
    security(("bearer" = ["admin"])),
    responses((status = 204, description = "Revoked (now or before)"),
        BadRequest, Unauthorized, Forbidden, NotFound))]
pub async fn revoke_token(
    auth: Authorized<Admin>,
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<StatusCode> {
    tokens::revoke_in(&state, &auth.actor(), id).await?;
    Ok(StatusCode::NO_CONTENT)
}
