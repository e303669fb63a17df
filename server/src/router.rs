//! The one place the service is assembled: the JSON API's routes, the web view's, the
//! service's own (health, the OpenAPI document), the fallbacks and the layers (the
//! limits' among them: `crate::limits::apply`). The OpenAPI document comes from the same
//! `utoipa_axum::routes!` that build the router, so the two cannot drift apart.

use std::sync::OnceLock;

use axum::extract::{DefaultBodyLimit, State};
use axum::http::{Method, StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use tower::ServiceBuilder;
use tower_http::sensitive_headers::SetSensitiveRequestHeadersLayer;
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};
use utoipa::{Modify, OpenApi, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::auth::MetricsViewer;
use crate::error::responses::{Forbidden, InternalError, Unauthorized};
use crate::error::{self, ApiError, ApiResult, Problem};
use crate::state::AppState;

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

/// Every route of the service (health, OpenAPI document, API, web view) with its
/// OpenAPI description.
pub fn openapi_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(health))
        .routes(routes!(openapi_json))
        .routes(routes!(metrics))
        .merge(crate::api::routes())
        .merge(crate::web::routes())
}

/// The OpenAPI document (built once).
pub fn openapi_document() -> &'static str {
    static DOC: OnceLock<String> = OnceLock::new();
    DOC.get_or_init(|| {
        let mut doc = openapi_router().into_openapi();
        // The limits' layers answer on every route: their refusals are documented once.
        crate::limits::document(&mut doc);
        let mut doc = match serde_json::to_value(&doc) {
            Ok(doc) => doc,
            Err(e) => return format!("{{\"error\": \"{e}\"}}"),
        };
        // The value rules, refusals and links the types cannot carry.
        crate::contract::apply(&mut doc);
        serde_json::to_string_pretty(&doc).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    })
}

/// The full router: API, OpenAPI document, web view, problem+json for every error.
pub fn router(state: AppState) -> Router {
    let limit = state.config.max_body_bytes;
    let (router, _) = openapi_router().split_for_parts();
    // One `Router::layer` with one stack, not one call per layer: each call boxes every
    // route once more, and a request clones the boxes below each `from_fn` layer, so ten
    // calls cost a read some eighty allocations (docs/registry.md, "Read path A/B").
    // `Router::layer` wraps every route (and the fallbacks) after routing, so the metrics
    // see the matched path template. Outermost first: credentials are marked sensitive
    // before the trace layer (or anything else) could log a header; the limits
    // (`crate::limits::guard`) sit just outside the handlers.
    let layers = ServiceBuilder::new()
        .layer(SetSensitiveRequestHeadersLayer::new([
            header::AUTHORIZATION,
            header::COOKIE,
        ]))
        .layer(axum::middleware::from_fn(crate::request_id::tag))
        .layer(tower_http::trace::TraceLayer::new_for_http())
        .layer(axum::middleware::from_fn_with_state(
            state.metrics.clone(),
            crate::metrics::track,
        ))
        .layer(tower_http::catch_panic::CatchPanicLayer::new())
        .layer(axum::middleware::from_fn(error::problem_for_bare_errors))
        .layer(axum::middleware::from_fn_with_state(
            crate::limits::Guard::new(&state),
            crate::limits::guard,
        ))
        .layer(DefaultBodyLimit::max(limit));
    router
        .fallback(unknown_route)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(layers)
        .with_state(state)
}

async fn unknown_route(method: Method, uri: Uri) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "route-not-found",
        format!("no route for {method} {}", uri.path()),
    )
}

async fn method_not_allowed(method: Method, uri: Uri) -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method-not-allowed",
        format!("{method} is not allowed on {}", uri.path()),
    )
}

#[derive(Serialize, Deserialize, ToSchema)]
pub struct Health {
    /// `ok` when every component is.
    pub status: String,
    pub database: ComponentHealth,
    pub blob_store: ComponentHealth,
}

/// One component of [`Health`].
#[derive(Serialize, Deserialize, ToSchema)]
pub struct ComponentHealth {
    /// `ok` or `unavailable`.
    pub status: String,
    /// What it is (the blob store's `--blob-store`: `file://…`, `s3://…`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
}

/// Liveness, and a check of the database and of the blob store. A failing component is
/// a 503 problem (`database-unavailable`, `blob-store-unavailable`) naming it.
#[utoipa::path(get, path = "/health", tag = "service",
    responses((status = 200, body = Health), InternalError,
        (status = 503, description = "The database or the blob store does not answer", body = Problem, content_type = "application/problem+json")))]
async fn health(State(state): State<AppState>) -> ApiResult<Json<Health>> {
    let store = state.blobs.spec().to_string();
    let (db, blobs) = tokio::join!(crate::db::ping(&state.db), state.blobs.check());
    if let Err(e) = db {
        let detail = format!("database: {e}");
        return Err(ApiError::unavailable("database-unavailable", detail).field("database"));
    }
    if let Err(e) = blobs {
        let detail = format!("blob store {store}: {e}");
        return Err(ApiError::unavailable("blob-store-unavailable", detail).field("blob_store"));
    }
    let ok = |name: Option<String>| ComponentHealth {
        status: "ok".into(),
        name,
    };
    Ok(Json(Health {
        status: "ok".into(),
        database: ok(None),
        blob_store: ok(Some(store)),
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

/// Prometheus metrics (text exposition format 0.0.4): requests by route template and
/// status, latency, blob-cache hits and misses, upload bytes, token refusals. Open unless
/// the registry runs with `--metrics-requires-token`, which asks for `metrics:read`.
#[utoipa::path(get, path = "/metrics", tag = "service",
    security((), ("bearer" = ["metrics:read"])),
    responses((status = 200, description = "Prometheus text format", content_type = "text/plain"),
        Unauthorized, Forbidden))]
async fn metrics(_viewer: MetricsViewer, State(state): State<AppState>) -> Response {
    let text = state.metrics.render(state.blob_cache.stats());
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    )
        .into_response()
}

#[cfg(test)]
mod tests {
    #[test]
    fn contract_rules_all_land() {
        // `contract::apply` panics on a rule or link without a place; the document applies it.
        let doc: serde_json::Value =
            serde_json::from_str(super::openapi_document()).unwrap_or_default();
        assert_eq!(
            doc["components"]["schemas"]["Episode"]["properties"]["index"]["minimum"],
            1
        );
        let run = &doc["paths"]["/api/v1/runs"]["post"]["responses"]["201"]["links"]["GetRun"];
        assert_eq!(run["operationId"], "get_run");
        let limit = serde_json::json!({"minimum": 1, "maximum": 500});
        let params = doc["paths"]["/api/v1/models"]["get"]["parameters"]
            .as_array()
            .cloned();
        let limit_schema = params
            .unwrap_or_default()
            .into_iter()
            .find(|p| p["name"] == "limit")
            .map(|p| p["schema"].clone())
            .unwrap_or_default();
        assert_eq!(limit_schema["minimum"], limit["minimum"]);
        assert_eq!(limit_schema["maximum"], limit["maximum"]);
    }
}
