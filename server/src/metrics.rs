//! The service's Prometheus metrics, served as text by `GET /metrics` (router.rs).
//!
//! Every `AppState` owns its recorder (`metrics-exporter-prometheus`
//! without its HTTP listener): no global recorder, so two registries in one process (the
//! tests) never count each other's requests. What is recorded:
//!
//! | metric | type | labels |
//! |---|---|---|
//! | `transam_http_requests_total` | counter | `method`, `route` (the matched path template, e.g. `/api/v1/models/{ref}`; `unmatched` for the 404 fallback), `status` |
//! | `transam_http_request_duration_seconds` | histogram | `method`, `route`: time to the response head |
//! | `transam_auth_refusals_total` | counter | `status` (401, 403), `reason` (`missing`, `malformed`, `unknown`, `revoked`, `expired`, `insufficient-scope`) |
//! | `transam_upload_bytes_total` | counter | bytes of model upload bodies received |
//! | `transam_blob_cache_hits_total`, `_misses_total`, `_evictions_total` | counter | the download cache's (blob_cache.rs) |
//! | `transam_blob_cache_bytes`, `transam_blob_cache_entries` | gauge | |

use std::collections::HashMap;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use axum::extract::{MatchedPath, Request, State};
use axum::http::Method;
use axum::middleware::Next;
use axum::response::Response;
use metrics::{Counter, Histogram, Recorder, with_local_recorder};
use metrics_exporter_prometheus::{
    Matcher, PrometheusBuilder, PrometheusHandle, PrometheusRecorder,
};

use crate::blob_cache::BlobCacheStats;

pub const REQUESTS: &str = "transam_http_requests_total";
pub const REQUEST_DURATION: &str = "transam_http_request_duration_seconds";
pub const AUTH_REFUSALS: &str = "transam_auth_refusals_total";
pub const UPLOAD_BYTES: &str = "transam_upload_bytes_total";

/// Upper bounds of the latency histogram's buckets, in seconds.
const LATENCY_BUCKETS: [f64; 14] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
];

/// How often histogram samples are folded into their buckets (the exporter's own
/// default; without it the samples of an unscraped histogram would pile up).
pub const UPKEEP_INTERVAL: Duration = Duration::from_secs(5);

/// Most (route, method, status) series whose handles [`Metrics::request`] keeps; beyond
/// it (hostile clients inventing methods) a request registers its series each time.
const MAX_KEPT_SERIES: usize = 1024;

/// The request counter and latency histogram of one method and status of a route.
struct Series {
    method: Method,
    status: u16,
    requests: Counter,
    duration: Histogram,
}

/// The recorder of one registry and the handle that renders it.
pub struct Metrics {
    recorder: PrometheusRecorder,
    handle: PrometheusHandle,
    /// Handles of the request series by route template, registered once each: a lookup
    /// by labels builds and hashes a key and copies its labels, a few allocations a
    /// request (docs/registry.md, "Read path A/B").
    series: RwLock<HashMap<String, Vec<Series>>>,
}

impl std::fmt::Debug for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Metrics").finish_non_exhaustive()
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Self {
        let builder = PrometheusBuilder::new()
            .set_buckets_for_metric(Matcher::Full(REQUEST_DURATION.into()), &LATENCY_BUCKETS);
        // Only an empty bucket list is refused, and ours is a non-empty constant.
        let recorder = match builder {
            Ok(b) => b.build_recorder(),
            Err(_) => PrometheusBuilder::new().build_recorder(),
        };
        let handle = recorder.handle();
        let metrics = Metrics {
            recorder,
            handle,
            series: RwLock::default(),
        };
        metrics.with(describe);
        metrics
    }

    fn with<T>(&self, f: impl FnOnce() -> T) -> T {
        with_local_recorder(&self.recorder as &dyn Recorder, f)
    }

    /// One finished request.
    pub fn request(&self, method: &Method, route: &str, status: u16, elapsed: Duration) {
        let record = |s: &Series| {
            s.requests.increment(1);
            s.duration.record(elapsed.as_secs_f64());
        };
        let kept = |series: &HashMap<String, Vec<Series>>| {
            series
                .get(route)
                .and_then(|v| v.iter().find(|s| s.method == method && s.status == status))
                .map(record)
                .is_some()
        };
        if self.series.read().is_ok_and(|series| kept(&series)) {
            return;
        }
        let new = self.with(|| {
            let (m, r) = (method.as_str().to_string(), route.to_string());
            Series {
                method: method.clone(),
                status,
                requests: metrics::counter!(REQUESTS, "method" => m.clone(),
                    "route" => r.clone(), "status" => status.to_string()),
                duration: metrics::histogram!(REQUEST_DURATION, "method" => m, "route" => r),
            }
        });
        record(&new);
        if let Ok(mut series) = self.series.write() {
            let count: usize = series.values().map(Vec::len).sum();
            let known = series
                .get(route)
                .is_some_and(|v| v.iter().any(|s| s.method == method && s.status == status));
            if !known && count < MAX_KEPT_SERIES {
                series.entry(route.to_string()).or_default().push(new);
            }
        }
    }

    /// A request refused by authentication (401) or authorization (403).
    pub fn auth_refused(&self, status: u16, reason: &'static str) {
        self.with(|| {
            metrics::counter!(AUTH_REFUSALS, "status" => status.to_string(), "reason" => reason)
                .increment(1);
        });
    }

    /// Bytes of an upload body as they arrive.
    pub fn upload_bytes(&self, n: u64) {
        self.with(|| metrics::counter!(UPLOAD_BYTES).increment(n));
    }

    /// Folds histogram samples into their buckets; a running server (`startup::spawn`) runs it every
    /// [`UPKEEP_INTERVAL`].
    pub fn upkeep(&self) {
        self.handle.run_upkeep();
    }

    /// The Prometheus text exposition of everything, with the blob cache's counters as of
    /// now.
    pub fn render(&self, blob_cache: BlobCacheStats) -> String {
        self.with(|| {
            metrics::counter!("transam_blob_cache_hits_total").absolute(blob_cache.hits);
            metrics::counter!("transam_blob_cache_misses_total").absolute(blob_cache.misses);
            metrics::counter!("transam_blob_cache_evictions_total").absolute(blob_cache.evictions);
            metrics::gauge!("transam_blob_cache_bytes").set(blob_cache.bytes as f64);
            metrics::gauge!("transam_blob_cache_entries").set(blob_cache.entries as f64);
        });
        self.handle.render()
    }
}

fn describe() {
    metrics::describe_counter!(
        REQUESTS,
        "HTTP requests by method, matched route template and status"
    );
    metrics::describe_histogram!(
        REQUEST_DURATION,
        metrics::Unit::Seconds,
        "Time from a request to its response head, by method and route template"
    );
    metrics::describe_counter!(
        AUTH_REFUSALS,
        "Requests refused for their token: 401 (missing, malformed, unknown, revoked, expired) or 403 (insufficient-scope)"
    );
    metrics::describe_counter!(
        UPLOAD_BYTES,
        metrics::Unit::Bytes,
        "Bytes of model upload bodies received"
    );
    metrics::describe_counter!(
        "transam_blob_cache_hits_total",
        "Downloads and model pages served from the in-memory blob cache"
    );
    metrics::describe_counter!(
        "transam_blob_cache_misses_total",
        "Blob cache lookups that went to disk"
    );
    metrics::describe_counter!(
        "transam_blob_cache_evictions_total",
        "Blobs evicted from the cache to keep its byte bound"
    );
    metrics::describe_gauge!(
        "transam_blob_cache_bytes",
        metrics::Unit::Bytes,
        "Sum of the cached blobs' sizes"
    );
    metrics::describe_gauge!("transam_blob_cache_entries", "Blobs in the cache");
}

/// Middleware (on every route, so the matched path is known): counts the request by its
/// route template and final status, and times it to the response head.
pub async fn track(State(metrics): State<Arc<Metrics>>, req: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = req.method().clone();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string());
    let res = next.run(req).await;
    metrics.request(
        &method,
        route.as_deref().unwrap_or("unmatched"),
        res.status().as_u16(),
        started.elapsed(),
    );
    res
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kept_series_count_every_request_under_their_own_labels() {
        let metrics = Metrics::new();
        let ms = Duration::from_millis(1);
        for _ in 0..3 {
            metrics.request(&Method::GET, "/api/v1/models/{ref}", 200, ms);
        }
        metrics.request(&Method::GET, "/api/v1/models/{ref}", 404, ms);
        metrics.request(&Method::PATCH, "/api/v1/models/{ref}", 200, ms);
        let text = metrics.render(BlobCacheStats::default());
        for (series, n) in [
            (
                r#"method="GET",route="/api/v1/models/{ref}",status="200"} 3"#,
                3,
            ),
            (
                r#"method="GET",route="/api/v1/models/{ref}",status="404"} 1"#,
                1,
            ),
            (
                r#"method="PATCH",route="/api/v1/models/{ref}",status="200"} 1"#,
                1,
            ),
        ] {
            assert!(
                text.contains(&format!("{REQUESTS}{{{series}")),
                "{n}: {text}"
            );
        }
        assert!(text.contains(&format!(
            r#"{REQUEST_DURATION}_count{{method="GET",route="/api/v1/models/{{ref}}"}} 4"#
        )));
    }
}
