//! `GET /api/v1/models/{ref}/download`: the bytes, with a strong ETag (the digest),
//! If-None-Match → 304, a single byte Range → 206 (416 when unsatisfiable or malformed),
//! Content-Length, and the digest as `Repr-Digest` (RFC 9530) and `X-Content-SHA256`.

use axum::body::Body;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::Response;
use base64::Engine;

use crate::auth::Authorized;
use crate::auth::scope::ModelsRead;
use crate::error::responses::{BadRequest, Forbidden, NotFound, RangeNotSatisfiable, Unauthorized};
use crate::error::{ApiError, ApiResult};
use crate::extract::ApiPath;
use crate::models::{self, ModelRef};
use crate::state::AppState;

/// True when an `If-None-Match` / `If-Range` list matches the strong tag `etag`.
fn etag_matches(list: &str, etag: &str, weak_ok: bool) -> bool {
    list.split(',')
        .map(str::trim)
        .any(|t| t == "*" || t == etag || (weak_ok && t.strip_prefix("W/") == Some(etag)))
}

/// Parses `bytes=a-b`, `bytes=a-`, `bytes=-n` against a length; `Err` → 416.
pub fn parse_range(value: &str, len: u64) -> Result<(u64, u64), String> {
    let spec = value
        .get(..6)
        .filter(|u| u.eq_ignore_ascii_case("bytes="))
        .map(|_| &value[6..])
        .ok_or_else(|| format!("Range {value:?} must use the bytes unit"))?;
    if spec.contains(',') {
        return Err("only a single byte range is supported".into());
    }
    let (a, b) = spec
        .split_once('-')
        .ok_or_else(|| format!("Range {value:?} is not bytes=first-last"))?;
    let num = |s: &str| {
        s.trim()
            .parse::<u64>()
            .map_err(|_| format!("Range {value:?} has a bad number {s:?}"))
    };
    let (start, end) = match (a.trim().is_empty(), b.trim().is_empty()) {
        (true, true) => return Err(format!("Range {value:?} has no bounds")),
        (true, false) => {
            let n = num(b)?;
            if n == 0 {
                return Err("a suffix range of 0 bytes is unsatisfiable".into());
            }
            (len.saturating_sub(n), len.saturating_sub(1))
        }
        (false, true) => (num(a)?, len.saturating_sub(1)),
        (false, false) => {
            let (s, e) = (num(a)?, num(b)?);
            if e < s {
                return Err(format!("Range {value:?} ends before it starts"));
            }
            (s, e.min(len.saturating_sub(1)))
        }
    };
    if len == 0 || start >= len {
        return Err(format!("Range {value:?} starts beyond the {len}-byte file"));
    }
    Ok((start, end))
}

/// Download the model file.
#[utoipa::path(get, path = "/api/v1/models/{ref}/download", tag = "models",
    params(("ref" = String, Path, description = "sha256 digest (64 hex) or alias"),
        ("Range" = Option<String>, Header, description = "A single byte range, e.g. bytes=0-1023"),
        ("If-None-Match" = Option<String>, Header, description = "The ETag from an earlier download")),
    security(("bearer" = ["models:read"])),
    responses((status = 200, description = "The safetensors file", content_type = "application/octet-stream", body = Vec<u8>),
        (status = 206, description = "The requested byte range", content_type = "application/octet-stream", body = Vec<u8>),
        (status = 304, description = "Not modified (ETag matched)"),
        BadRequest, Unauthorized, Forbidden, NotFound, RangeNotSatisfiable))]
pub async fn download_model(
    _auth: Authorized<ModelsRead>,
    State(state): State<AppState>,
    ApiPath(r): ApiPath<String>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    // A cached blob is a registered model's (only those are inserted, and models are
    // never deleted), so a hit by digest needs no database round trip. An alias can move,
    // so it is always resolved; an orphan blob on disk is never served.
    let model_ref = ModelRef::parse(&r)?;
    let (digest, blob) = match &model_ref {
        ModelRef::Digest(d) => match state.blob_cache.get(d) {
            Some(bytes) => (d.clone(), Blob::Cached(bytes)),
            None => {
                let (d, len) = models::registered_blob(&state, &model_ref).await?;
                (d, Blob::InStore(len))
            }
        },
        ModelRef::Alias(_) => {
            let (d, len) = models::registered_blob(&state, &model_ref).await?;
            match state.blob_cache.get(&d) {
                Some(bytes) => (d, Blob::Cached(bytes)),
                None => (d, Blob::InStore(len)),
            }
        }
    };
    let etag = format!("\"{digest}\"");
    let repr_digest = format!(
        "sha-256=:{}:",
        base64::engine::general_purpose::STANDARD.encode(digest.to_bytes())
    );
    let mut builder = Response::builder()
        .header(header::ETAG, &etag)
        .header(header::CACHE_CONTROL, "public, max-age=31536000, immutable")
        .header(header::ACCEPT_RANGES, "bytes")
        .header("repr-digest", &repr_digest)
        .header("x-content-sha256", digest.as_str());
    if let Some(inm) = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        && etag_matches(inm, &etag, true)
    {
        return builder
            .status(StatusCode::NOT_MODIFIED)
            .body(Body::empty())
            .map_err(|e| ApiError::internal(e.to_string()));
    }
    let len = blob.len();
    builder = builder.header(header::CONTENT_TYPE, "application/octet-stream");
    let range = headers
        .get(header::RANGE)
        .map(|v| v.to_str().unwrap_or("\u{0}"));
    let if_range_ok = headers
        .get(header::IF_RANGE)
        .and_then(|v| v.to_str().ok())
        .is_none_or(|v| etag_matches(v, &etag, false));
    // A range in a unit other than bytes is ignored, as RFC 9110 §14.2 requires: the
    // whole file is served.
    let bytes_unit = |r: &&str| r.get(..6).is_some_and(|u| u.eq_ignore_ascii_case("bytes="));
    if let Some(range) = range.filter(|_| if_range_ok).filter(bytes_unit) {
        return match parse_range(range, len) {
            Ok((start, end)) => {
                let body = match blob {
                    // A view of the same memory: no copy of the cached blob.
                    Blob::Cached(bytes) => Body::from(bytes.slice(start as usize..=end as usize)),
                    // A range (a resumed download) is fetched as a range and not cached:
                    // the cache fills from whole downloads.
                    Blob::InStore(_) => {
                        Body::from_stream(state.blobs.read_stream(&digest, start..end + 1).await?)
                    }
                };
                builder
                    .status(StatusCode::PARTIAL_CONTENT)
                    .header(header::CONTENT_RANGE, format!("bytes {start}-{end}/{len}"))
                    .header(header::CONTENT_LENGTH, end - start + 1)
                    .body(body)
                    .map_err(|e| ApiError::internal(e.to_string()))
            }
            Err(why) => {
                let mut res = axum::response::IntoResponse::into_response(
                    ApiError::new(
                        StatusCode::RANGE_NOT_SATISFIABLE,
                        "range-not-satisfiable",
                        why,
                    )
                    .field("Range"),
                );
                if let Ok(v) = HeaderValue::from_str(&format!("bytes */{len}")) {
                    res.headers_mut().insert(header::CONTENT_RANGE, v);
                }
                Ok(res)
            }
        };
    }
    let body = match blob {
        Blob::Cached(bytes) => Body::from(bytes),
        Blob::InStore(_) => {
            let stream = state.blobs.read_stream(&digest, 0..len).await?;
            Body::from_stream(state.blob_cache.fill_from(digest.clone(), len, stream))
        }
    };
    builder
        .status(StatusCode::OK)
        .header(header::CONTENT_LENGTH, len)
        .body(body)
        .map_err(|e| ApiError::internal(e.to_string()))
}

/// Where a download's bytes come from.
enum Blob {
    /// The per-replica cache: served from memory.
    Cached(axum::body::Bytes),
    /// The store, streamed; the registered size.
    InStore(u64),
}

impl Blob {
    fn len(&self) -> u64 {
        match self {
            Blob::Cached(bytes) => bytes.len() as u64,
            Blob::InStore(len) => *len,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::parse_range;

    #[test]
    fn ranges() {
        assert_eq!(parse_range("bytes=0-9", 100), Ok((0, 9)));
        assert_eq!(parse_range("bytes=90-", 100), Ok((90, 99)));
        assert_eq!(parse_range("bytes=-10", 100), Ok((90, 99)));
        assert_eq!(parse_range("bytes=50-500", 100), Ok((50, 99)));
        assert!(parse_range("bytes=100-", 100).is_err());
        assert!(parse_range("bytes=5-1", 100).is_err());
        assert!(parse_range("bytes=0-1,3-4", 100).is_err());
        assert!(parse_range("items=0-1", 100).is_err());
        assert!(parse_range("bytes=-0", 100).is_err());
        assert!(parse_range("bytes=x-1", 100).is_err());
    }
}
