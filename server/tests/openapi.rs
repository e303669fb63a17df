//! The OpenAPI document and the router agree: every documented operation is routed (it
//! never reaches the fallback), every other method on a documented path is 405, and the
//! set of operations is exactly the expected one. Routes are registered only through
//! `utoipa_axum::routes!`, which is what keeps code and document in step; the last check
//! guards against a plain `.route(` sneaking in.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;

use serde_json::Value;
use transam_testkit::registry::TestRegistry;

const METHODS: [&str; 5] = ["get", "post", "put", "patch", "delete"];

fn concrete(path: &str) -> String {
    path.replace("{ref}", &"a".repeat(64)).replace("{id}", "1")
}

#[tokio::test]
async fn every_route_is_documented_and_every_documented_route_exists() {
    let reg = TestRegistry::start().await;
    let (status, doc) = reg.get_json("/api/v1/openapi.json", "").await;
    assert_eq!(status, 200, "{doc}");
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    let mut documented = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for m in METHODS {
            if item.get(m).is_some() {
                documented.insert(format!("{} {path}", m.to_uppercase()));
            }
        }
    }
    let expected: BTreeSet<String> = [
        "GET /",
        "GET /health",
        "GET /api/v1/openapi.json",
        "GET /metrics",
        "GET /api/v1/models",
        "POST /api/v1/models",
        "GET /api/v1/models/{ref}",
        "PATCH /api/v1/models/{ref}",
        "GET /api/v1/models/{ref}/lineage",
        "GET /api/v1/models/{ref}/download",
        "GET /api/v1/models/{ref}/yank",
        "PUT /api/v1/models/{ref}/yank",
        "DELETE /api/v1/models/{ref}/yank",
        "GET /api/v1/runs",
        "POST /api/v1/runs",
        "GET /api/v1/runs/{id}",
        "POST /api/v1/runs/{id}/episodes",
        "POST /api/v1/runs/{id}/complete",
        "GET /api/v1/tokens",
        "POST /api/v1/tokens",
        "DELETE /api/v1/tokens/{id}",
        "GET /api/v1/audit",
        "GET /api/v1/whoami",
        "GET /models/{ref}",
        "GET /runs/{id}",
        "GET /targets",
    ]
    .into_iter()
    .map(String::from)
    .collect();
    assert_eq!(documented, expected);

    for (path, item) in doc["paths"].as_object().unwrap() {
        let url = reg.url(&concrete(path));
        for m in METHODS {
            let method = reqwest::Method::from_bytes(m.to_uppercase().as_bytes()).unwrap();
            let r = reg.http.request(method, &url).send().await.unwrap();
            let status = r.status().as_u16();
            let body: Value = r.json().await.unwrap_or(Value::Null);
            let t = body["type"].as_str().unwrap_or("");
            if item.get(m).is_some() {
                assert_ne!(t, "urn:transam:problem:route-not-found", "{m} {path}");
                assert_ne!(status, 405, "{m} {path}");
            } else {
                assert_eq!(status, 405, "{m} {path} should not be routed: {body}");
                assert_eq!(t, "urn:transam:problem:method-not-allowed");
            }
        }
        // Every operation documents its problem responses' media type.
        for m in METHODS {
            if let Some(op) = item.get(m) {
                for (code, resp) in op["responses"].as_object().unwrap() {
                    if code.starts_with('4') || code.starts_with('5') {
                        assert!(
                            resp["content"].get("application/problem+json").is_some(),
                            "{m} {path} {code}"
                        );
                    }
                }
            }
        }
    }

    // Every write that a principal owns documents its ownership refusal.
    for (path, item) in doc["paths"].as_object().unwrap() {
        for m in ["post", "put", "patch", "delete"] {
            let Some(op) = item.get(m) else { continue };
            if op["security"][0]["bearer"][0] == "admin" {
                continue;
            }
            let forbidden = op["responses"]["403"]["description"].as_str().unwrap_or("");
            assert!(forbidden.contains("not-owner"), "{m} {path}: {forbidden}");
        }
    }

    // No route registered outside `routes!`.
    let src = concat!(env!("CARGO_MANIFEST_DIR"), "/src");
    for file in walk(std::path::Path::new(src)) {
        let text = std::fs::read_to_string(&file).unwrap();
        assert!(
            !text.contains(".route("),
            "{} registers a route bypassing the OpenAPI document",
            file.display()
        );
    }
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
    out
}
