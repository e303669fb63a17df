//! The requests the registry tests send most: runs as a cell reports them (a create-run
//! body; a run created, given episodes and completed, each step asserted accepted), a
//! yank and an un-yank, and token creation; for the tests that hold a plain client (replicas, a load balancer): a
//! model upload, a GET with a token, and the answers they check most (a whole download,
//! a range of one, a problem).

use reqwest::{Client, IntoUrl, RequestBuilder, Response};
use serde_json::{Value, json};

use crate::registry::{TestRegistry, status_and_json};

/// A create-run body for a simulator instance with state dimension 8.
pub fn run_body(target_cell: &str, phi: f64, sources: &[String], method: &str) -> Value {
    json!({"target_cell": target_cell, "instance": {"driver": "sim", "phi": phi},
        "sources": sources, "method": method, "client_version": "transam 0.1.0",
        "state_dim": 8})
}

/// An episode body (`index` counts from 1).
pub fn episode(index: u32, ret: f64, success: bool, steps: u32) -> Value {
    json!({"index": index, "return": ret, "success": success, "steps": steps})
}

impl TestRegistry {
    /// Creates a run with the cell's token that must be accepted: its id.
    pub async fn create_run(&self, body: &Value) -> i64 {
        let (s, run) = self.post("/api/v1/runs", &self.cell, body).await;
        assert_eq!(s, 201, "create run refused: {run}");
        run["id"].as_i64().unwrap()
    }

    /// Appends these episodes to run `id`; each must be accepted.
    pub async fn add_episodes(&self, id: i64, episodes: &[Value]) {
        let path = format!("/api/v1/runs/{id}/episodes");
        for e in episodes {
            let (s, b) = self.post(&path, &self.cell, e).await;
            assert_eq!(s, 201, "episode {e} refused: {b}");
        }
    }

    /// Yanks the model `digest` with `token` and `reason`: the status and the answer.
    pub async fn yank(&self, digest: &str, token: &str, reason: &str) -> (u16, Value) {
        let path = format!("/api/v1/models/{digest}/yank");
        self.send_json(
            reqwest::Method::PUT,
            &path,
            token,
            &json!({ "reason": reason }),
        )
        .await
    }

    /// Un-yanks the model `digest` with `token`: the status and the answer.
    pub async fn unyank(&self, digest: &str, token: &str) -> (u16, Value) {
        let path = format!("/api/v1/models/{digest}/yank");
        status_and_json(self.http.delete(self.url(&path)).bearer_auth(token)).await
    }

    /// Completes run `id` with this θ_agg and its row labels; it must be accepted.
    pub async fn complete_run(&self, id: i64, theta_agg: &Value, row_labels: &[&str]) {
        let body = json!({"theta_agg": theta_agg, "row_labels": row_labels});
        let (s, b) = self
            .post(&format!("/api/v1/runs/{id}/complete"), &self.cell, &body)
            .await;
        assert_eq!(s, 200, "complete refused: {b}");
    }

    /// Asks for a token acting for `principal` (also its name) with these scopes, as
    /// `as_token`: the status and the answer.
    pub async fn post_token(
        &self,
        as_token: &str,
        principal: &str,
        scopes: &[&str],
    ) -> (u16, Value) {
        let body = json!({"principal": principal, "scopes": scopes});
        self.post("/api/v1/tokens", as_token, &body).await
    }

    /// GETs the listing `path?query` with `token` for each `(query, field)` of `cases` and
    /// of the refusals every listing shares (a limit out of range, a forged page token):
    /// each must be a 400 that names `field`.
    pub async fn assert_listing_refuses(&self, path: &str, token: &str, cases: &[(&str, &str)]) {
        let paging = [
            ("limit=0", "limit"),
            ("limit=501", "limit"),
            ("page_token=!!!", "page_token"),
        ];
        for (query, field) in cases.iter().chain(&paging) {
            let (s, b) = self.get_json(&format!("{path}?{query}"), token).await;
            assert_eq!(s, 400, "{path}?{query}: {b}");
            assert_eq!(b["field"], *field, "{path}?{query}: {b}");
        }
    }
}

/// A model file POSTed to `url` (`…/api/v1/models?…`) with `token`, not yet sent.
pub fn model_upload(
    http: &Client,
    url: impl IntoUrl,
    token: &str,
    bytes: Vec<u8>,
) -> RequestBuilder {
    http.post(url)
        .bearer_auth(token)
        .header("content-type", "application/octet-stream")
        .body(bytes)
}

/// Uploads a model file to `url` with `token`: the status and the JSON answer (null if
/// there is none).
pub async fn upload_to(
    http: &Client,
    url: impl IntoUrl,
    token: &str,
    bytes: Vec<u8>,
) -> (u16, Value) {
    status_and_json(model_upload(http, url, token, bytes)).await
}

/// Uploads a model file to `url` with `token` that must be created (201): its digest.
pub async fn uploaded(http: &Client, url: impl IntoUrl, token: &str, bytes: Vec<u8>) -> String {
    let (status, answer) = upload_to(http, url, token, bytes).await;
    assert_eq!(status, 201, "{answer}");
    answer["digest"].as_str().unwrap().to_string()
}

/// Sends `n` requests at once, each on its own task (`request(i)` is the `i`th): their
/// statuses and JSON answers (null where there is none), in order.
pub async fn at_once(n: usize, request: impl Fn(usize) -> RequestBuilder) -> Vec<(u16, Value)> {
    let tasks: Vec<_> = (0..n)
        .map(|i| tokio::spawn(status_and_json(request(i))))
        .collect();
    let mut out = Vec::new();
    for t in tasks {
        out.push(t.await.unwrap());
    }
    out
}

/// GET `url` with `token`: the response, whatever its status.
pub async fn get_as(http: &Client, url: impl IntoUrl, token: &str) -> Response {
    http.get(url).bearer_auth(token).send().await.unwrap()
}

/// GET `url` with `token`: the JSON answer, whatever the status.
pub async fn get_json_as(http: &Client, url: impl IntoUrl, token: &str) -> Value {
    get_as(http, url, token).await.json().await.unwrap()
}

/// `r` is a 200 whose body is `want`, byte for byte.
pub async fn assert_serves(r: Response, want: &[u8]) {
    assert_eq!(r.status(), 200);
    assert_eq!(r.bytes().await.unwrap().as_ref(), want);
}

/// `r` is the 206 of bytes `first..=last` of `whole`: its `content-range` and its body.
pub async fn assert_range(r: Response, first: usize, last: usize, whole: &[u8]) {
    assert_eq!(r.status(), 206);
    assert_eq!(
        r.headers()["content-range"].to_str().unwrap(),
        format!("bytes {first}-{last}/{}", whole.len())
    );
    assert_eq!(r.bytes().await.unwrap().as_ref(), &whole[first..=last]);
}

/// `r` is a `status` problem (`application/problem+json`) whose type ends with
/// `type_suffix`: the problem.
pub async fn assert_problem(r: Response, status: u16, type_suffix: &str) -> Value {
    assert_eq!(r.status(), status);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let problem: Value = r.json().await.unwrap();
    assert!(
        problem["type"].as_str().unwrap().ends_with(type_suffix),
        "{problem}"
    );
    problem
}
