//! Limits against hostile and broken clients: the body timeouts, the cap on concurrent
//! uploads and the rate limit, as one router middleware ([`guard`] with its [`Guard`]
//! state), plus their configuration and their place in the OpenAPI document
//! ([`document`]). The header and idle keep-alive bound is the serving loop's
//! (`crate::connections`), configured here too.
//!
//! One middleware, not three: each `from_fn` layer clones and boxes what is below it on
//! every request, which a read pays for (docs/registry.md, "Read path A/B"). Its steps,
//! in order: rate limit (429) → body timeouts (408) → upload cap (503) → the handlers.
//! Every refusal is problem+json; 429 and 503 say when to retry in `Retry-After`
//! (seconds).
//!
//! - **Rate limit**: one GCRA bucket (governor) per client — the sha256 of its bearer token
//!   when that token authenticates, otherwise its address (IPv6 by /64). A request with an
//!   unknown token therefore counts against its address, so a client cannot dodge the
//!   limit by sending random tokens. Refused requests do not drain the bucket further: a
//!   client that keeps sending keeps getting 429 until its bucket refills, and nobody
//!   else's bucket is touched. Tokens are never logged.
//! - **Body timeouts**: tower-http's `TimeoutBody` (no byte for `body_idle_timeout`) inside
//!   its `DeadlineBody` (the whole body within `body_timeout` of the request's head). The
//!   handler reading the body sees an error and returns; an upload's temp file is removed
//!   by `storage::Upload`'s drop guard. The response becomes 408 with `Connection: close`.
//! - **Upload cap**: at most `max_concurrent_uploads` `POST /api/v1/models` run at once
//!   (each holds its whole body in memory, so the cap bounds that memory at cap ×
//!   `max_body_bytes`); one more is refused at once with 503 rather than queued, since a
//!   queue would hold connections and bodies without bound and the client can retry.

use std::error::Error as StdError;
use std::net::{IpAddr, Ipv6Addr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use axum::body::Body;
use axum::extract::{Request, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use governor::clock::Clock;
use governor::{DefaultKeyedRateLimiter, RateLimiter};
use http_body_util::BodyExt;
use hyper::body::Body as _;
use tokio::sync::Semaphore;
use tower_http::timeout::{DeadlineBody, TimeoutBody, TimeoutError};

use crate::auth;
use crate::error::ApiError;
use crate::state::AppState;

pub mod config;

pub use config::{
    DEFAULT_BODY_IDLE_TIMEOUT, DEFAULT_BODY_TIMEOUT, DEFAULT_HEADER_TIMEOUT,
    DEFAULT_MAX_CONCURRENT_UPLOADS, DEFAULT_RATE_BURST, DEFAULT_RATE_PER_SECOND, LimitsConfig,
    RateLimit,
};

/// `Retry-After` of a refused upload: uploads are short, a slot frees soon.
pub const UPLOAD_RETRY_AFTER_SECS: u64 = 1;

/// The path whose `POST` the upload cap counts.
const UPLOAD_PATH: &str = "/api/v1/models";

/// Who a rate-limit bucket belongs to.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
enum Client {
    /// The sha256 (hex) of a bearer token that authenticated.
    Token(String),
    /// A peer address (IPv6: its /64, which one host usually owns whole).
    Peer(IpAddr),
    /// No peer address (the router called directly, as in some tests).
    Unknown,
}

impl Client {
    fn describe(&self) -> &'static str {
        match self {
            Client::Token(_) => "this token",
            Client::Peer(_) | Client::Unknown => {
                "this client address (requests without a valid token)"
            }
        }
    }
}

fn peer_bucket(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V4(_) => ip,
        IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
            Some(v4) => IpAddr::V4(v4),
            None => IpAddr::V6(Ipv6Addr::from(u128::from(v6) & !(u64::MAX as u128))),
        },
    }
}

/// The limits' shared state: the buckets and the upload slots.
struct Limits {
    config: LimitsConfig,
    rate: Option<DefaultKeyedRateLimiter<Client>>,
    upload_slots: Option<Arc<Semaphore>>,
    checks: AtomicU64,
}

impl Limits {
    fn new(config: LimitsConfig) -> Self {
        Limits {
            rate: config.rate_limit.map(|r| RateLimiter::keyed(r.quota)),
            upload_slots: (config.max_concurrent_uploads > 0)
                .then(|| Arc::new(Semaphore::new(config.max_concurrent_uploads))),
            config,
            checks: AtomicU64::new(0),
        }
    }
}

/// The state of [`guard`]: the service's state (the rate limiter authenticates tokens)
/// and the limits' buckets and slots.
#[derive(Clone)]
pub struct Guard {
    app: AppState,
    limits: Arc<Limits>,
}

impl Guard {
    pub fn new(state: &AppState) -> Self {
        Guard {
            app: state.clone(),
            limits: Arc::new(Limits::new(state.config.limits.clone())),
        }
    }
}

/// Middleware: the rate limit, the body timeouts and the upload cap, in this order (see
/// the module documentation). Its place is `crate::router`'s layer stack.
pub async fn guard(State(g): State<Guard>, req: Request, next: Next) -> Response {
    if g.limits.rate.is_some() {
        // Nothing borrowed from the request lives across an await (its body is not `Sync`).
        let (token, peer) = credentials(&req);
        if let Some(refused) = rate_limit(&g, token, peer).await {
            return refused;
        }
    }
    let (req, timed_out) = time_body(&g.limits.config, req);
    let res = cap_uploads(&g.limits, req, next).await;
    match timed_out {
        Some(flag) if flag.load(Ordering::Relaxed) => body_timeout(&g.limits.config),
        _ => res,
    }
}

/// The bearer token and the peer of a request.
fn credentials(req: &Request) -> (Option<String>, Option<SocketAddr>) {
    let token = req
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| {
            v.strip_prefix("Bearer ")
                .or_else(|| v.strip_prefix("bearer "))
        })
        .map(|t| t.trim().to_string());
    (token, crate::connections::peer_addr(req))
}

/// The bucket of a request: its bearer token's if that token is valid, else its peer's.
async fn client_of(app: &AppState, token: Option<String>, peer: Option<SocketAddr>) -> Client {
    if let Some(token) = token
        && auth::is_valid(app, &token).await
    {
        return Client::Token(crate::tokens::hash_token(&token));
    }
    match peer {
        Some(addr) => Client::Peer(peer_bucket(addr.ip())),
        None => Client::Unknown,
    }
}

/// The 429 of a request (its bearer token and peer) over its client's rate, if it is.
async fn rate_limit(
    s: &Guard,
    token: Option<String>,
    peer: Option<SocketAddr>,
) -> Option<Response> {
    let (Some(limiter), Some(limit)) = (&s.limits.rate, s.limits.config.rate_limit) else {
        return None;
    };
    let client = client_of(&s.app, token, peer).await;
    let verdict = limiter.check_key(&client);
    // Forget full buckets now and then (they are the same as absent ones), so that many
    // one-off clients do not grow the map without bound.
    if s.limits.checks.fetch_add(1, Ordering::Relaxed) % 4096 == 4095 && limiter.len() > 1024 {
        limiter.retain_recent();
        limiter.shrink_to_fit();
    }
    match verdict {
        Ok(()) => None,
        Err(not_until) => {
            let wait = not_until.wait_time_from(limiter.clock().now());
            let retry_after = retry_after_secs(wait);
            if let Client::Peer(ip) = &client {
                tracing::debug!(%ip, retry_after, "rate limited");
            } else {
                tracing::debug!(retry_after, "rate limited (a token's bucket)");
            }
            let detail = format!(
                "too many requests from {}: the limit is {} requests per second with bursts of {}; retry after {retry_after} s",
                client.describe(),
                limit.per_second(),
                limit.burst()
            );
            Some(refusal(
                ApiError::new(StatusCode::TOO_MANY_REQUESTS, "rate-limited", detail),
                retry_after,
            ))
        }
    }
}

/// Whole seconds, rounded up, at least 1 (`Retry-After: 0` would invite a busy loop).
fn retry_after_secs(wait: Duration) -> u64 {
    let secs = wait.as_secs() + u64::from(wait.subsec_nanos() > 0);
    secs.max(1)
}

/// A problem response with `Retry-After`.
fn refusal(error: ApiError, retry_after: u64) -> Response {
    let mut res = error.into_response();
    res.headers_mut()
        .insert(header::RETRY_AFTER, HeaderValue::from(retry_after));
    res
}

fn is_body_timeout(e: &(dyn StdError + 'static)) -> bool {
    let mut cur = Some(e);
    while let Some(err) = cur {
        if err.is::<TimeoutError>() {
            return true;
        }
        cur = err.source();
    }
    false
}

/// The request with its body under the timeouts, and the flag its body sets when one
/// strikes (none when there is nothing to time).
fn time_body(config: &LimitsConfig, req: Request) -> (Request, Option<Arc<AtomicBool>>) {
    let (idle, total) = (config.body_idle_timeout, config.body_timeout);
    // A request without a body (a GET, `Content-Length: 0`) has nothing to time.
    if (idle.is_none() && total.is_none()) || req.body().is_end_stream() {
        return (req, None);
    }
    let timed_out = Arc::new(AtomicBool::new(false));
    let flag = timed_out.clone();
    let req = req.map(|body| {
        let body = match total {
            Some(t) => Body::new(DeadlineBody::new(t, body)),
            None => body,
        };
        let body = match idle {
            Some(t) => Body::new(TimeoutBody::new(t, body)),
            None => body,
        };
        Body::new(body.map_err(move |e: axum::Error| {
            if is_body_timeout(&e) {
                flag.store(true, Ordering::Relaxed);
            }
            e
        }))
    });
    (req, Some(timed_out))
}

/// The 408 of a request whose body did not arrive in time; it closes the connection.
fn body_timeout(config: &LimitsConfig) -> Response {
    let (idle, total) = (config.body_idle_timeout, config.body_timeout);
    let mut bounds = Vec::new();
    if let Some(t) = idle {
        bounds.push(format!("{} s for the next byte", t.as_secs_f64()));
    }
    if let Some(t) = total {
        bounds.push(format!("{} s for the whole body", t.as_secs_f64()));
    }
    let mut res = ApiError::new(
        StatusCode::REQUEST_TIMEOUT,
        "request-timeout",
        format!(
            "the request body did not arrive in time: the server waits at most {}",
            bounds.join(" and ")
        ),
    )
    .field("body")
    .into_response();
    res.headers_mut()
        .insert(header::CONNECTION, HeaderValue::from_static("close"));
    res
}

/// Runs the rest of the stack, holding an upload slot if the request is an upload (503
/// when none is free).
async fn cap_uploads(limits: &Limits, req: Request, next: Next) -> Response {
    let Some(slots) = &limits.upload_slots else {
        return next.run(req).await;
    };
    if req.method() != Method::POST || req.uri().path() != UPLOAD_PATH {
        return next.run(req).await;
    }
    match slots.clone().try_acquire_owned() {
        Ok(permit) => {
            let res = next.run(req).await;
            drop(permit);
            res
        }
        Err(_) => refusal(
            ApiError::unavailable(
                "too-many-uploads",
                format!(
                    "{} uploads are in progress, the most this registry accepts at once; retry after {UPLOAD_RETRY_AFTER_SECS} s",
                    limits.config.max_concurrent_uploads
                ),
            ),
            UPLOAD_RETRY_AFTER_SECS,
        ),
    }
}

/// Documents the limits' refusals on the operations they apply to: 429 on every one (the
/// rate limit sees every request), 408 on every one that takes a body. The upload cap's
/// 503 is in `POST /api/v1/models`'s own annotation.
pub fn document(doc: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::{Content, Object, Ref, ResponseBuilder, Type, header::Header};
    let problem = || Content::new(Some(Ref::from_schema_name("Problem")));
    let retry_after = || {
        let mut h = Header::new(Object::with_type(Type::Integer));
        h.description = Some("Seconds to wait before retrying".into());
        h
    };
    let too_many = ResponseBuilder::new()
        .description("Rate limit exceeded (per token, or per client address without a valid token); `type` `rate-limited`")
        .content("application/problem+json", problem())
        .header("Retry-After", retry_after())
        .build();
    let timeout = ResponseBuilder::new()
        .description("The request body did not arrive in time (`--body-idle-timeout-secs`, `--body-timeout-secs`); `type` `request-timeout`; the connection is closed")
        .content("application/problem+json", problem())
        .build();
    for item in doc.paths.paths.values_mut() {
        let ops = [
            &mut item.get,
            &mut item.put,
            &mut item.post,
            &mut item.delete,
            &mut item.options,
            &mut item.head,
            &mut item.patch,
            &mut item.trace,
        ];
        for op in ops.into_iter().flatten() {
            let responses = &mut op.responses.responses;
            responses.insert("429".into(), too_many.clone().into());
            if op.request_body.is_some() {
                responses.insert("408".into(), timeout.clone().into());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retry_after_rounds_up_to_whole_seconds_and_never_says_zero() {
        assert_eq!(retry_after_secs(Duration::ZERO), 1);
        assert_eq!(retry_after_secs(Duration::from_millis(10)), 1);
        assert_eq!(retry_after_secs(Duration::from_secs(2)), 2);
        assert_eq!(retry_after_secs(Duration::from_millis(2001)), 3);
    }

    #[test]
    fn an_ipv6_host_is_one_client_per_64_and_mapped_ipv4_is_ipv4() {
        let a: IpAddr = "2001:db8:1:2:aaaa::1".parse().unwrap();
        let b: IpAddr = "2001:db8:1:2:bbbb::2".parse().unwrap();
        let c: IpAddr = "2001:db8:1:3::1".parse().unwrap();
        assert_eq!(peer_bucket(a), peer_bucket(b));
        assert_ne!(peer_bucket(a), peer_bucket(c));
        let mapped: IpAddr = "::ffff:10.0.0.7".parse().unwrap();
        assert_eq!(peer_bucket(mapped), "10.0.0.7".parse::<IpAddr>().unwrap());
        let v4: IpAddr = "10.0.0.8".parse().unwrap();
        assert_eq!(peer_bucket(v4), v4);
    }
}
