//! HTTP handlers of the JSON API, thin: authorise (an
//! [`Authorized`](crate::auth::Authorized) scope as the first extractor, so before
//! anything is parsed), parse (with [`crate::extract`]), call the domain module, shape the
//! response. [`routes`] lists them with their OpenAPI descriptions; [`crate::router`]
//! assembles the service.

mod audit;
mod download;
mod models;
mod runs;
mod tokens;
mod yanks;

use axum::http::StatusCode;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::state::AppState;

/// The routes of `/api/v1` (models, their yanks, runs, tokens, the audit log, whoami), in the order the document lists them.
pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(models::list_models, models::upload_model))
        .routes(routes!(models::get_model, models::patch_model))
        .routes(routes!(models::model_lineage))
        .routes(routes!(download::download_model))
        .routes(routes!(
            yanks::yank_history,
            yanks::yank_model,
            yanks::unyank_model
        ))
        .routes(routes!(runs::list_runs, runs::create_run))
        .routes(routes!(runs::get_run))
        .routes(routes!(runs::append_episode))
        .routes(routes!(runs::complete_run))
        .routes(routes!(tokens::list_tokens, tokens::create_token))
        .routes(routes!(tokens::revoke_token))
        .routes(routes!(audit::list_audit))
        .routes(routes!(audit::whoami))
}

/// 201 when the request stored something new, 200 when it repeated what was stored.
fn created_or_ok(created: bool) -> StatusCode {
    if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    }
}
