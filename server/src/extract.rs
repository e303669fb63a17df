//! Request extractors shared by the JSON API and the web view. Each wraps axum's own and
//! turns its rejection into problem+json naming what was wrong (`body`, `query`, `path`).

use axum::Json;
use axum::extract::rejection::QueryRejection;
use axum::extract::{FromRequest, FromRequestParts, Query, Request};
use axum::http::request::Parts;
use axum::http::{StatusCode, Uri};
use serde::de::DeserializeOwned;

use crate::error::{ApiError, from_rejection};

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

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, ApiError> {
        Ok(ApiQuery(parse_query(&parts.uri)?))
    }
}

/// The query of an HTML filter form: like [`ApiQuery`], but the empty fields a form
/// submits (`name=`) are dropped first, since they mean "no filter".
pub struct FormQuery<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequestParts<S> for FormQuery<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, ApiError> {
        let kept: Vec<&str> = parts
            .uri
            .query()
            .unwrap_or("")
            .split('&')
            .filter(|p| !p.is_empty() && !p.ends_with('='))
            .collect();
        let uri: Uri = format!("/?{}", kept.join("&"))
            .parse()
            .map_err(|_| ApiError::bad_field("query", "malformed query string"))?;
        Ok(FormQuery(parse_query(&uri)?))
    }
}

fn parse_query<T: DeserializeOwned>(uri: &Uri) -> Result<T, ApiError> {
    Query::<T>::try_from_uri(uri)
        .map(|q| q.0)
        .map_err(|r: QueryRejection| {
            from_rejection("query", StatusCode::BAD_REQUEST, r.body_text())
        })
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
