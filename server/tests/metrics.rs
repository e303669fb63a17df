//! `/metrics`: Prometheus text with requests by route template and status, the latency
//! histogram, blob-cache hits and misses, upload bytes and token refusals by reason;
//! open by default, `metrics:read` with `--metrics-requires-token`. Each registry has its
//! own recorder, so the counts below are exactly this test's requests.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeMap;

use common::model_bytes;
use reqwest::Method;
use transam_registry::auth::Scope;
use transam_testkit::registry::TestRegistry;

/// One sample line: name, labels, value.
#[derive(Debug)]
struct Sample {
    name: String,
    labels: BTreeMap<String, String>,
    value: f64,
}

/// Parses the text exposition format (the subset the exporter writes: no escapes in
/// label values here, no timestamps).
fn parse(text: &str) -> Vec<Sample> {
    let mut out = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (series, value) = line.rsplit_once(' ').unwrap();
        let value: f64 = value
            .parse()
            .unwrap_or_else(|_| panic!("value of {line:?}"));
        let (name, labels) = match series.split_once('{') {
            Some((name, rest)) => {
                let inner = rest.strip_suffix('}').unwrap();
                let mut labels = BTreeMap::new();
                for pair in inner.split("\",").filter(|p| !p.is_empty()) {
                    let (k, v) = pair.split_once("=\"").unwrap();
                    labels.insert(k.to_string(), v.trim_end_matches('"').to_string());
                }
                (name.to_string(), labels)
            }
            None => (series.to_string(), BTreeMap::new()),
        };
        out.push(Sample {
            name,
            labels,
            value,
        });
    }
    out
}

/// The sum of the samples named `name` whose labels include `labels`.
fn value(samples: &[Sample], name: &str, labels: &[(&str, &str)]) -> f64 {
    samples
        .iter()
        .filter(|s| s.name == name)
        .filter(|s| {
            labels
                .iter()
                .all(|(k, v)| s.labels.get(*k).map(String::as_str) == Some(*v))
        })
        .map(|s| s.value)
        .sum()
}

async fn scrape(reg: &TestRegistry) -> (String, Vec<Sample>) {
    let r = reg.http.get(reg.url("/metrics")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let media = r.headers()["content-type"].to_str().unwrap().to_string();
    assert!(media.starts_with("text/plain; version=0.0.4"), "{media}");
    let text = r.text().await.unwrap();
    let samples = parse(&text);
    (text, samples)
}

const REQUESTS: &str = "transam_http_requests_total";

#[tokio::test]
async fn requests_are_counted_by_route_template_and_status() {
    let reg = TestRegistry::start().await;
    let digest = reg
        .upload_model(model_bytes(1, 0.0, 8, &[8], 1), "cell=line-1")
        .await;
    let (_, before) = scrape(&reg).await;
    let route = [("method", "GET"), ("route", "/api/v1/models/{ref}")];
    let ok = [route[0], route[1], ("status", "200")];
    let missing = [route[0], route[1], ("status", "404")];
    assert_eq!(value(&before, REQUESTS, &ok), 0.0);
    assert_eq!(
        value(
            &before,
            REQUESTS,
            &[
                ("method", "POST"),
                ("route", "/api/v1/models"),
                ("status", "201")
            ]
        ),
        1.0
    );

    for _ in 0..3 {
        let (s, _) = reg
            .get_json(&format!("/api/v1/models/{digest}"), &reg.cell)
            .await;
        assert_eq!(s, 200);
    }
    let (s, _) = reg
        .get_json(&format!("/api/v1/models/{}", "0".repeat(64)), &reg.cell)
        .await;
    assert_eq!(s, 404);
    let (s, _) = reg.get_json("/no/such/route", &reg.cell).await;
    assert_eq!(s, 404);

    let (text, after) = scrape(&reg).await;
    assert_eq!(value(&after, REQUESTS, &ok), 3.0);
    assert_eq!(value(&after, REQUESTS, &missing), 1.0);
    assert_eq!(
        value(
            &after,
            REQUESTS,
            &[("route", "unmatched"), ("status", "404")]
        ),
        1.0
    );
    // The first scrape is counted once it has answered.
    assert_eq!(
        value(
            &after,
            REQUESTS,
            &[("method", "GET"), ("route", "/metrics"), ("status", "200")]
        ),
        1.0
    );
    // Templates only: neither the digest nor the unknown path becomes a label.
    assert!(!text.contains(&digest) && !text.contains("/no/such/route"));

    // The latency histogram saw the same four requests of that route.
    let count = value(
        &after,
        "transam_http_request_duration_seconds_count",
        &route,
    );
    assert_eq!(count, 4.0);
    let le_inf = value(
        &after,
        "transam_http_request_duration_seconds_bucket",
        &[route[0], route[1], ("le", "+Inf")],
    );
    assert_eq!(le_inf, 4.0);
    assert!(value(&after, "transam_http_request_duration_seconds_sum", &route) > 0.0);
    assert!(text.contains("# TYPE transam_http_request_duration_seconds histogram"));
}

#[tokio::test]
async fn blob_cache_upload_bytes_and_token_refusals_are_counted() {
    let reg = TestRegistry::start().await;
    let bytes = model_bytes(2, 0.5, 8, &[8], 2);
    let size = bytes.len() as f64;
    let digest = reg.upload_model(bytes, "cell=line-1").await;
    let (_, s0) = scrape(&reg).await;
    assert_eq!(value(&s0, "transam_upload_bytes_total", &[]), size);
    assert_eq!(value(&s0, "transam_blob_cache_hits_total", &[]), 0.0);

    // The first download misses the cache and fills it as its body streams (so it is read
    // to the end before the second starts), the second one hits.
    for _ in 0..2 {
        let r = reg
            .get(&format!("/api/v1/models/{digest}/download"), &reg.cell)
            .await;
        assert_eq!(r.status(), 200);
        assert_eq!(r.bytes().await.unwrap().len() as f64, size);
    }
    let (_, s1) = scrape(&reg).await;
    assert_eq!(value(&s1, "transam_blob_cache_misses_total", &[]), 1.0);
    assert_eq!(value(&s1, "transam_blob_cache_hits_total", &[]), 1.0);
    assert_eq!(value(&s1, "transam_blob_cache_entries", &[]), 1.0);
    assert_eq!(value(&s1, "transam_blob_cache_bytes", &[]), size);

    // Refusals, one of each reason.
    let models = reg.url("/api/v1/models");
    let send = |r: reqwest::RequestBuilder| async move { r.send().await.unwrap().status() };
    assert_eq!(send(reg.http.get(&models)).await, 401);
    assert_eq!(
        send(reg.http.get(&models).bearer_auth("tam_nope")).await,
        401
    );
    assert_eq!(
        send(reg.http.get(&models).header("authorization", "Basic eDp5")).await,
        401
    );
    assert_eq!(
        send(
            reg.http
                .post(reg.url("/api/v1/models?cell=x"))
                .bearer_auth(&reg.cell)
        )
        .await,
        403
    );
    let (s, b) = reg.post_token(&reg.admin, "gone", &["models:read"]).await;
    assert_eq!(s, 201);
    let (id, gone) = (
        b["id"].as_i64().unwrap(),
        b["token"].as_str().unwrap().to_string(),
    );
    let r = reg
        .send(Method::DELETE, &format!("/api/v1/tokens/{id}"), &reg.admin)
        .await;
    assert_eq!(r.status(), 204);
    assert_eq!(send(reg.http.get(&models).bearer_auth(&gone)).await, 401);
    let expired = reg.server.token("expired", &[Scope::ModelsRead]).await;
    sqlx::query("UPDATE tokens SET expires_at = 1 WHERE name = 'expired'")
        .execute(&reg.server.state().db)
        .await
        .unwrap();
    assert_eq!(send(reg.http.get(&models).bearer_auth(&expired)).await, 401);

    let (_, s2) = scrape(&reg).await;
    let refusals = "transam_auth_refusals_total";
    for (status, reason) in [
        ("401", "missing"),
        ("401", "unknown"),
        ("401", "malformed"),
        ("401", "revoked"),
        ("401", "expired"),
        ("403", "insufficient-scope"),
    ] {
        assert_eq!(
            value(&s2, refusals, &[("status", status), ("reason", reason)]),
            1.0,
            "{status} {reason}"
        );
    }
    assert_eq!(value(&s2, refusals, &[]), 6.0);
    // The refused upload sent no body; the byte count is unchanged.
    assert_eq!(value(&s2, "transam_upload_bytes_total", &[]), size);
}

#[tokio::test]
async fn metrics_can_require_a_token_with_metrics_read() {
    let reg = TestRegistry::start_with(|c| c.metrics_requires_token = true).await;
    let get = |token: Option<&str>| {
        let r = reg.http.get(reg.url("/metrics"));
        let r = match token {
            Some(t) => r.bearer_auth(t),
            None => r,
        };
        async move {
            let r = r.send().await.unwrap();
            (r.status().as_u16(), r.text().await.unwrap())
        }
    };
    let (s, b) = get(None).await;
    assert_eq!(s, 401, "{b}");
    let (s, b) = get(Some(&reg.cell)).await;
    assert_eq!(s, 403, "{b}");
    assert!(b.contains("metrics:read"), "{b}");
    let scraper = reg.server.token("prometheus", &[Scope::MetricsRead]).await;
    let (s, b) = get(Some(&scraper)).await;
    assert_eq!(s, 200, "{b}");
    assert!(b.contains(REQUESTS));
    let (s, _) = get(Some(&reg.admin)).await;
    assert_eq!(s, 200);
    // metrics:read opens nothing else.
    let (s, _) = reg.get_json("/api/v1/models", &scraper).await;
    assert_eq!(s, 403);

    // Without the flag anyone may scrape.
    let open = TestRegistry::start().await;
    let r = open.http.get(open.url("/metrics")).send().await.unwrap();
    assert_eq!(r.status(), 200);
}
