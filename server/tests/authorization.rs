//! Authorization comes first: every operation of the OpenAPI document checks the token and
//! its scope before it parses the path, the query or the body. The operations and their
//! scopes are read from `transam_registry::router::openapi_document()` (the document the
//! router is built from), so a new route is walked without anyone adding it here; a route
//! without a token check fails unless it is listed below as public.
//!
//! For each protected operation and one request that is malformed everywhere it can be (a
//! path parameter that does not parse, an unknown and a mistyped query parameter, a
//! truncated JSON body): no token → 401, a token lacking the documented scope → 403
//! naming it (in the header and in the cookie), a token holding exactly that scope → the
//! request's own, documented 4xx (so the malformation was real and only authorization
//! hid it).
//!
//! Then ownership: every write operation of the document, sent well-formed with a token
//! of another principal that holds the scope → 403 `not-owner` naming the owner (and a
//! refused record in the audit log); with the owner's token → its documented success.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeSet;

use reqwest::Method;
use serde_json::Value;
use transam_registry::auth::Scope;
use transam_testkit::registry::TestRegistry;

/// Operations anyone may call, whatever the flags.
const PUBLIC: [&str; 2] = ["GET /health", "GET /api/v1/openapi.json"];

/// Operations open unless the registry runs with the flag that protects them
/// (`--web-requires-token` for the web view, `--metrics-requires-token` for /metrics);
/// the document says so with an empty security requirement beside the bearer one.
const OPEN_UNLESS_FLAGGED: [&str; 5] = [
    "GET /",
    "GET /models/{ref}",
    "GET /runs/{id}",
    "GET /targets",
    "GET /metrics",
];

/// Operations any valid token may call, whatever its scopes (the document's bearer
/// requirement names no scope).
const ANY_TOKEN: [&str; 1] = ["GET /api/v1/whoami"];

const METHODS: [&str; 5] = ["get", "post", "put", "patch", "delete"];

#[derive(Debug)]
struct Operation {
    method: Method,
    path: String,
    /// The bearer scope the document asks for.
    scope: Option<String>,
    /// Whether the document also allows no token at all.
    optional: bool,
    /// The documented status codes.
    statuses: BTreeSet<u16>,
}

impl Operation {
    fn name(&self) -> String {
        format!("{} {}", self.method, self.path)
    }

    /// The path with every parameter replaced by something that does not parse.
    fn malformed_path(&self) -> String {
        let mut out = String::new();
        let mut rest = self.path.as_str();
        while let Some(start) = rest.find('{') {
            out.push_str(&rest[..start]);
            let end = rest[start..].find('}').unwrap() + start;
            out.push_str("%20not%20an%20id%21");
            rest = &rest[end + 1..];
        }
        out.push_str(rest);
        out
    }
}

fn operations() -> Vec<Operation> {
    let doc: Value = serde_json::from_str(transam_registry::router::openapi_document()).unwrap();
    let mut ops = Vec::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for m in METHODS {
            let Some(op) = item.get(m) else { continue };
            let requirements = op["security"].as_array().cloned().unwrap_or_default();
            let optional = requirements
                .iter()
                .any(|r| r.as_object().is_some_and(|o| o.is_empty()));
            let scopes: Vec<String> = requirements
                .iter()
                .filter_map(|r| r.get("bearer"))
                .flat_map(|s| s.as_array().cloned().unwrap_or_default())
                .map(|s| s.as_str().unwrap().to_string())
                .collect();
            assert!(scopes.len() <= 1, "{m} {path} documents several scopes");
            ops.push(Operation {
                method: Method::from_bytes(m.to_uppercase().as_bytes()).unwrap(),
                path: path.clone(),
                scope: scopes.into_iter().next(),
                optional,
                statuses: op["responses"]
                    .as_object()
                    .unwrap()
                    .keys()
                    .map(|k| k.parse().unwrap())
                    .collect(),
            });
        }
    }
    ops
}

/// `op` answered `status` past authorization (neither 401 nor 403), a status it documents.
fn assert_let_through(op: &Operation, status: u16, how: &str) {
    let name = op.name();
    assert!(
        status != 401 && status != 403,
        "{name} refused {status} {how}"
    );
    assert!(
        op.statuses.contains(&status),
        "{name} answered the undocumented {status} {how}"
    );
}

/// The request of `op` with everything malformed, with `auth` applied.
async fn malformed(
    reg: &TestRegistry,
    op: &Operation,
    auth: impl FnOnce(reqwest::RequestBuilder) -> reqwest::RequestBuilder,
) -> (u16, Option<String>, Value) {
    let url = reg.url(&format!(
        "{}?limit=many&no_such_parameter=1",
        op.malformed_path()
    ));
    let request = reg
        .http
        .request(op.method.clone(), url)
        .header("content-type", "application/json")
        .body("{\"truncated\": ");
    let r = auth(request).send().await.unwrap();
    let status = r.status().as_u16();
    let media = r
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_string());
    (status, media, r.json().await.unwrap_or(Value::Null))
}

fn is_problem(media: &Option<String>) -> bool {
    media
        .as_deref()
        .is_some_and(|m| m.starts_with("application/problem+json"))
}

/// Every scope but `scope` and admin (which implies them all).
fn all_but(scope: Scope) -> Vec<Scope> {
    Scope::ALL
        .into_iter()
        .filter(|&s| s != scope && s != Scope::Admin)
        .collect()
}

#[tokio::test]
async fn every_route_checks_the_token_and_its_scope_before_parsing_anything() {
    let reg = TestRegistry::start_with(|c| {
        c.web_requires_token = true;
        c.metrics_requires_token = true;
    })
    .await;
    let ops = operations();
    assert!(ops.len() >= 20, "only {} operations documented", ops.len());
    let mut walked = 0;
    for op in &ops {
        let name = op.name();
        if PUBLIC.contains(&name.as_str()) {
            assert_eq!(op.scope, None, "{name} is public but documents a scope");
            continue;
        }
        if ANY_TOKEN.contains(&name.as_str()) {
            assert_eq!(op.scope, None, "{name} documents a scope");
            let (status, _, body) = malformed(&reg, op, |r| r).await;
            assert_eq!(status, 401, "{name} without a token: {body}");
            let anyone = reg.server.token("anyone", &[Scope::MetricsRead]).await;
            let (status, _, body) = malformed(&reg, op, |r| r.bearer_auth(&anyone)).await;
            assert_eq!(status, 200, "{name} with a token: {body}");
            walked += 1;
            continue;
        }
        let scope = op.scope.as_deref().unwrap_or_else(|| {
            panic!("{name} documents no bearer scope; list it in PUBLIC if it is meant to be open")
        });
        let required = Scope::parse(scope).unwrap_or_else(|| panic!("{name}: scope {scope}"));
        assert_eq!(
            op.optional,
            OPEN_UNLESS_FLAGGED.contains(&name.as_str()),
            "{name}: optional security in the document and OPEN_UNLESS_FLAGGED disagree"
        );
        for status in [401, 403] {
            assert!(
                op.statuses.contains(&status),
                "{name} does not document {status}"
            );
        }

        // (a) No token.
        let (status, media, body) = malformed(&reg, op, |r| r).await;
        assert_eq!(status, 401, "{name} without a token: {body}");
        assert!(is_problem(&media), "{name}: {media:?}");
        assert_eq!(body["type"], "urn:transam:problem:unauthorized", "{name}");

        // (b) A valid token without the scope, as a header and as the cookie.
        let lacking = reg
            .server
            .token(&format!("lacks-{scope}"), &all_but(required))
            .await;
        let header = |r: reqwest::RequestBuilder| r.bearer_auth(&lacking);
        let cookie =
            |r: reqwest::RequestBuilder| r.header("cookie", format!("transam_token={lacking}"));
        for (how, (status, media, body)) in [
            ("header", malformed(&reg, op, header).await),
            ("cookie", malformed(&reg, op, cookie).await),
        ] {
            assert_eq!(
                status, 403,
                "{name} with a token lacking {scope} ({how}): {body}"
            );
            assert!(is_problem(&media), "{name}: {media:?}");
            assert_eq!(body["type"], "urn:transam:problem:insufficient-scope");
            assert_eq!(body["field"], "scope");
            let detail = body["detail"].as_str().unwrap();
            assert!(detail.contains(scope), "{name}: {detail}");
        }

        // (c) The scope itself: past authorization, the request fails on its own merits.
        let holder = reg
            .server
            .token(&format!("holds-{scope}"), &[required])
            .await;
        let (status, _, body) = malformed(&reg, op, |r| r.bearer_auth(&holder)).await;
        assert_let_through(op, status, &format!("with a token holding {scope}: {body}"));
        walked += 1;
    }
    assert_eq!(walked, ops.len() - PUBLIC.len());
}

#[tokio::test]
async fn public_routes_and_the_unflagged_web_view_and_metrics_need_no_token() {
    let reg = TestRegistry::start().await;
    let ops = operations();
    for name in PUBLIC.iter().chain(&OPEN_UNLESS_FLAGGED) {
        let op = ops
            .iter()
            .find(|o| o.name() == *name)
            .unwrap_or_else(|| panic!("{name} is listed as an exception but not documented"));
        assert!(
            op.scope.is_none() || op.optional,
            "{name} is listed as open but the document requires a token"
        );
        let r = reg
            .http
            .request(
                op.method.clone(),
                reg.url(&op.path.replace("{ref}", "x").replace("{id}", "1")),
            )
            .send()
            .await
            .unwrap();
        assert_let_through(op, r.status().as_u16(), "without a token");
    }
    // A protected one, for contrast.
    let (s, _) = reg.get_json("/api/v1/models", "").await;
    assert_eq!(s, 401);
}

/// A well-formed write, by operation: path and body (`None`: a model upload), given the
/// owner's model digest and run id. In the order they are walked (a yank before its
/// un-yank, episodes before the completion).
fn write_request(name: &str, digest: &str, run: i64, seed: u64) -> (String, Option<Value>) {
    use transam_testkit::requests::{episode, run_body};
    match name {
        "POST /api/v1/models" => (
            format!("/api/v1/models?cell=line-1&description=s{seed}"),
            None,
        ),
        "PATCH /api/v1/models/{ref}" => (
            format!("/api/v1/models/{digest}"),
            Some(serde_json::json!({"description": "patched"})),
        ),
        "PUT /api/v1/models/{ref}/yank" => (
            format!("/api/v1/models/{digest}/yank"),
            Some(serde_json::json!({"reason": "walk"})),
        ),
        "DELETE /api/v1/models/{ref}/yank" => {
            (format!("/api/v1/models/{digest}/yank"), Some(Value::Null))
        }
        "POST /api/v1/runs" => (
            "/api/v1/runs".to_string(),
            Some(run_body("cell-7", 0.0, &[digest.to_string()], "transam")),
        ),
        "POST /api/v1/runs/{id}/episodes" => (
            format!("/api/v1/runs/{run}/episodes"),
            Some(episode(1, 1.0, false, 10)),
        ),
        "POST /api/v1/runs/{id}/complete" => (
            format!("/api/v1/runs/{run}/complete"),
            Some(
                serde_json::json!({"theta_agg": [vec![0.5; 8], vec![0.5; 8]], "row_labels": ["s", "aux"]}),
            ),
        ),
        other => panic!("{other} is a write without a request in write_request: add one"),
    }
}

const WRITES: [&str; 7] = [
    "POST /api/v1/models",
    "PATCH /api/v1/models/{ref}",
    "PUT /api/v1/models/{ref}/yank",
    "DELETE /api/v1/models/{ref}/yank",
    "POST /api/v1/runs",
    "POST /api/v1/runs/{id}/episodes",
    "POST /api/v1/runs/{id}/complete",
];

#[tokio::test]
async fn every_write_refuses_another_principal_and_lets_the_owner_through() {
    let reg = TestRegistry::start().await;
    let ops = operations();
    // Every write that is not admin-only (those belong to no principal) is walked.
    let documented: BTreeSet<String> = ops
        .iter()
        .filter(|o| o.method != Method::GET && o.scope.as_deref() != Some("admin"))
        .map(Operation::name)
        .collect();
    assert_eq!(documented, WRITES.iter().map(|w| w.to_string()).collect());
    let line_2 = reg
        .server
        .token("line-2", &[Scope::ModelsWrite, Scope::ModelsRead])
        .await;
    let cell_8 = reg
        .server
        .token("cell-8", &[Scope::RunsWrite, Scope::ModelsRead])
        .await;
    let digest = reg
        .upload_model(common::model_bytes(1, 0.0, 8, &[8], 1), "cell=line-1")
        .await;
    let run = reg
        .create_run(&transam_testkit::requests::run_body(
            "cell-7",
            0.0,
            std::slice::from_ref(&digest),
            "transam",
        ))
        .await;
    for (i, name) in WRITES.iter().enumerate() {
        let op = ops.iter().find(|o| o.name() == *name).unwrap();
        let (owner, owner_token, other, other_name) = match op.scope.as_deref() {
            Some("models:write") => ("line-1", &reg.writer, &line_2, "line-2"),
            Some("runs:write") => ("cell-7", &reg.cell, &cell_8, "cell-8"),
            s => panic!("{name}: scope {s:?}"),
        };
        let send = |token: &str| {
            let (path, body) = write_request(name, &digest, run, i as u64);
            let request = reg
                .http
                .request(op.method.clone(), reg.url(&path))
                .bearer_auth(token);
            let request = match body {
                None => request
                    .header("content-type", "application/octet-stream")
                    .body(common::model_bytes(100 + i as u64, 0.0, 8, &[8], 1)),
                Some(Value::Null) => request,
                Some(b) => request.json(&b),
            };
            transam_testkit::registry::status_and_json(request)
        };
        let (status, body) = send(other).await;
        assert_eq!(status, 403, "{name} by {other_name}: {body}");
        assert_eq!(
            body["type"], "urn:transam:problem:not-owner",
            "{name}: {body}"
        );
        let detail = body["detail"].as_str().unwrap();
        assert!(
            detail.contains(owner) && detail.contains(&format!("acts for {other_name}")),
            "{name}: {detail}"
        );
        let (status, body) = send(owner_token).await;
        assert!(
            (200..300).contains(&status) && op.statuses.contains(&status),
            "{name} by {owner}: {status} {body}"
        );
    }
    // Each refusal is on the record, by the principal refused.
    let (_, page) = reg.get_json("/api/v1/audit?limit=500", &reg.admin).await;
    let refused: Vec<_> = page["records"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["outcome"] == "refused")
        .map(|r| r["principal"].as_str().unwrap())
        .collect();
    assert_eq!(refused.len(), WRITES.len(), "{refused:?}");
    assert!(refused.iter().all(|p| ["line-2", "cell-8"].contains(p)));
}
