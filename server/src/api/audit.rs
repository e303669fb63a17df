//! `/api/v1/audit` (admin): the audit log, newest first; and `/api/v1/whoami` (any
//! token): who the calling token is.

use axum::Json;
use axum::extract::State;

use crate::audit::{self, AuditFilter, AuditPage};
use crate::auth::scope::Admin;
use crate::auth::{Authenticated, Authorized};
use crate::error::ApiResult;
use crate::error::responses::{BadRequest, Forbidden, Unauthorized};
use crate::extract::ApiQuery;
use crate::state::AppState;
use transam_registry_api::auth::WhoAmI;

/// The audit log (admin only), newest first, filtered, with keyset pagination: one
/// record per write that succeeded and per ownership refusal. No API changes or deletes a
/// record. An unknown query parameter is a 400 naming it.
#[utoipa::path(get, path = "/api/v1/audit", tag = "auth", params(AuditFilter),
    security(("bearer" = ["admin"])),
    responses((status = 200, body = AuditPage), BadRequest, Unauthorized, Forbidden))]
pub async fn list_audit(
    _auth: Authorized<Admin>,
    State(state): State<AppState>,
    ApiQuery(filter): ApiQuery<AuditFilter>,
) -> ApiResult<Json<AuditPage>> {
    Ok(Json(audit::list(&state.db, &filter).await?))
}

/// The calling token: id, name, the principal it acts for, its scopes. Any valid token.
#[utoipa::path(get, path = "/api/v1/whoami", tag = "auth",
    security(("bearer" = [])),
    responses((status = 200, body = WhoAmI), Unauthorized))]
pub async fn whoami(auth: Authenticated) -> Json<WhoAmI> {
    let c = auth.caller;
    Json(WhoAmI {
        token_id: c.id,
        name: c.name,
        principal: c.principal,
        scopes: c.scopes.iter().map(|s| s.as_str().to_string()).collect(),
    })
}
