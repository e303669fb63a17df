//! Errors as RFC 9457 `application/problem+json`.
//!
//! Every error the service returns goes through [`ApiError`]; a response middleware
//! ([`problem_for_bare_errors`]) rewrites any error response produced elsewhere (axum
//! rejections, tower layers) so that no client ever sees a non-problem error body.

use axum::Json;
use axum::extract::Request;
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

/// Media type of problem details (RFC 9457 §3).
pub const PROBLEM_JSON: &str = "application/problem+json";

/// Prefix of every problem `type`; the suffix is a stable machine-readable code.
pub const PROBLEM_TYPE_PREFIX: &str = "urn:transam:problem:";

/// A problem details document (RFC 9457).
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Problem {
    /// `urn:transam:problem:<code>`; the code is stable.
    #[serde(rename = "type")]
    pub type_uri: String,
    /// Short summary of the problem kind.
    pub title: String,
    /// HTTP status code.
    pub status: u16,
    /// What exactly is wrong, naming the field or parameter.
    pub detail: String,
    /// The offending field, parameter or header, when there is one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// An error returned by a handler.
#[derive(Debug, Clone)]
pub struct ApiError {
    pub status: StatusCode,
    /// Stable machine code, e.g. `not-found`, `format/duplicate-tensor`.
    pub code: String,
    pub detail: String,
    pub field: Option<String>,
    /// Sent as `WWW-Authenticate` (401 responses).
    pub www_authenticate: Option<&'static str>,
}

pub type ApiResult<T> = Result<T, ApiError>;

impl ApiError {
    pub fn new(status: StatusCode, code: impl Into<String>, detail: impl Into<String>) -> Self {
        ApiError {
            status,
            code: code.into(),
            detail: detail.into(),
            field: None,
            www_authenticate: None,
        }
    }

    /// Attaches the name of the offending field.
    pub fn field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    /// 400 with code `invalid-field`, naming `field`.
    pub fn bad_field(field: &str, detail: impl Into<String>) -> Self {
        ApiError::new(StatusCode::BAD_REQUEST, "invalid-field", detail).field(field)
    }

    /// 422 with code `invalid-field`: the request parsed but its content is not acceptable.
    pub fn unprocessable(field: &str, detail: impl Into<String>) -> Self {
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid-field", detail).field(field)
    }

    pub fn not_found(detail: impl Into<String>) -> Self {
        ApiError::new(StatusCode::NOT_FOUND, "not-found", detail)
    }

    pub fn conflict(detail: impl Into<String>) -> Self {
        ApiError::new(StatusCode::CONFLICT, "conflict", detail)
    }

    pub fn internal(detail: impl Into<String>) -> Self {
        ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", detail)
    }

    /// A 503: a component (`code` names it: `database-unavailable`, …) does not answer,
    /// or the registry is at a limit; the client may try again.
    pub fn unavailable(code: &str, detail: impl Into<String>) -> Self {
        ApiError::new(StatusCode::SERVICE_UNAVAILABLE, code, detail)
    }

    pub fn problem(&self) -> Problem {
        Problem {
            type_uri: format!("{PROBLEM_TYPE_PREFIX}{}", self.code),
            title: self
                .status
                .canonical_reason()
                .unwrap_or("Error")
                .to_string(),
            status: self.status.as_u16(),
            detail: self.detail.clone(),
            field: self.field.clone(),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if self.status.is_server_error() {
            tracing::error!(code = %self.code, detail = %self.detail, "request failed");
        }
        let mut res = (self.status, Json(self.problem())).into_response();
        res.headers_mut()
            .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
        if let Some(challenge) = self.www_authenticate {
            res.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static(challenge),
            );
        }
        res
    }
}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> Self {
        if crate::db::is_unavailable(&e) {
            // Not the request's fault and not a bug: the database is down or restarting
            // (reads were retried already); the client may try again.
            return ApiError::unavailable(
                "database-unavailable",
                format!("the database is unavailable: {e}"),
            );
        }
        ApiError::internal(format!("database error: {e}"))
    }
}

impl From<std::io::Error> for ApiError {
    fn from(e: std::io::Error) -> Self {
        ApiError::internal(format!("storage error: {e}"))
    }
}

/// The problem responses of the OpenAPI document, one type a status, for the
/// `responses(...)` of a handler whose problem needs no description of its own (a
/// doc comment here would become the response's description, so there is none).
pub mod responses {
    use utoipa::IntoResponses;

    use super::Problem;

    macro_rules! problem_responses {
        ($($name:ident = $status:literal),* $(,)?) => {$(
            #[derive(IntoResponses)]
            #[response(status = $status, content_type = "application/problem+json")]
            pub struct $name(pub Problem);
        )*};
    }

    /// The token lacks the scope (`insufficient-scope`, `field` `scope`), or what the request would change belongs to another principal (`not-owner`: the detail names the owner and the principal the token acts for); an admin token acts for anyone.
    #[derive(IntoResponses)]
    #[response(status = 403, content_type = "application/problem+json")]
    pub struct NotOwner(pub Problem);

    problem_responses! {
        BadRequest = 400,
        Unauthorized = 401,
        Forbidden = 403,
        NotFound = 404,
        Conflict = 409,
        PayloadTooLarge = 413,
        UnsupportedMediaType = 415,
        RangeNotSatisfiable = 416,
        Unprocessable = 422,
        InternalError = 500,
    }
}

/// Maps an axum rejection (JSON, query, path, body) to a problem keeping its status.
pub fn from_rejection(field: &str, status: StatusCode, text: String) -> ApiError {
    let code = match status {
        StatusCode::PAYLOAD_TOO_LARGE => "payload-too-large",
        StatusCode::UNSUPPORTED_MEDIA_TYPE => "unsupported-media-type",
        _ => "invalid-request",
    };
    ApiError::new(status, code, text).field(field)
}

/// Response middleware: any 4xx/5xx response that is not already problem+json (a
/// rejection from a layer, the body limit, a caught panic) is replaced by one.
pub async fn problem_for_bare_errors(req: Request, next: Next) -> Response {
    let method = req.method().clone();
    let path = req.uri().path().to_string();
    let res = next.run(req).await;
    let status = res.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return res;
    }
    let is_problem = res
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(PROBLEM_JSON.as_bytes()));
    if is_problem {
        return res;
    }
    let (code, detail) = match status {
        StatusCode::NOT_FOUND => ("route-not-found", format!("no route for {method} {path}")),
        StatusCode::METHOD_NOT_ALLOWED => (
            "method-not-allowed",
            format!("{method} is not allowed on {path}"),
        ),
        StatusCode::PAYLOAD_TOO_LARGE => (
            "payload-too-large",
            "the request body exceeds the configured size limit".to_string(),
        ),
        s if s.is_server_error() => ("internal", "internal server error".to_string()),
        s => ("http-error", format!("{method} {path} failed with {s}")),
    };
    let allow = res.headers().get(header::ALLOW).cloned();
    let mut out = ApiError::new(status, code, detail).into_response();
    if let Some(allow) = allow {
        out.headers_mut().insert(header::ALLOW, allow);
    }
    out
}
