//! Yanking a model over real HTTP: a yanked model leaves listings (unless
//! `include_yanked=true`) but stays downloadable by digest and alias, keeps its place in
//! runs, and every yank and un-yank is recorded; bad requests are problems.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::model_bytes;
use reqwest::Method;
use serde_json::{Value, json};
use sha2::{Digest, Sha256};
use transam_testkit::registry::TestRegistry;
use transam_testkit::requests::run_body;

fn assert_problem(status: u16, body: &Value, want_status: u16, type_suffix: &str, field: &str) {
    assert_eq!(status, want_status, "body: {body}");
    assert_eq!(body["status"], want_status, "body: {body}");
    assert_eq!(
        body["type"],
        format!("urn:transam:problem:{type_suffix}"),
        "body: {body}"
    );
    assert_eq!(body["field"], field, "body: {body}");
    assert!(
        !body["detail"].as_str().unwrap_or_default().is_empty(),
        "body: {body}"
    );
}

/// Uploads one model per φ for the writer's line; returns their digests in upload order.
async fn upload_models(reg: &TestRegistry, phis: &[f64]) -> Vec<String> {
    let mut digests = Vec::new();
    for (i, phi) in phis.iter().enumerate() {
        let r = reg
            .upload(model_bytes(i as u64, *phi, 8, &[8], 1), "cell=line-1")
            .await;
        assert_eq!(r.status(), 201);
        let m: Value = r.json().await.unwrap();
        digests.push(m["digest"].as_str().unwrap().to_string());
    }
    digests
}

fn digests_of(page: &Value) -> Vec<String> {
    page["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["digest"].as_str().unwrap().to_string())
        .collect()
}

#[tokio::test]
async fn yanked_model_leaves_listings_but_stays_downloadable_and_is_recorded() {
    let reg = TestRegistry::start().await;
    let d = upload_models(&reg, &[-0.3, 0.0, 0.3, 0.6]).await;
    let bad = d[1].clone();

    // Yank: the record says by whom, when and why.
    let (s, m) = reg
        .yank(&bad, &reg.writer, "  calibration drift on line-1 ")
        .await;
    assert_eq!(s, 200, "{m}");
    assert_eq!(m["digest"], bad);
    assert_eq!(m["yanked"]["reason"], "calibration drift on line-1");
    assert_eq!(m["yanked"]["by"], "line-1");
    assert!(m["yanked"]["at"].as_str().unwrap().ends_with('Z'));
    let (s, got) = reg
        .get_json(&format!("/api/v1/models/{bad}"), &reg.cell)
        .await;
    assert_eq!(s, 200);
    assert_eq!(got["yanked"], m["yanked"]);
    // Other models say they are not yanked.
    let (_, other) = reg
        .get_json(&format!("/api/v1/models/{}", d[0]), &reg.cell)
        .await;
    assert_eq!(other["yanked"], Value::Null);

    // Listings leave it out, filters and pages alike, unless asked for.
    let (_, page) = reg.get_json("/api/v1/models", &reg.cell).await;
    assert_eq!(digests_of(&page), [d[3].as_str(), &d[2], &d[0]]);
    let (_, page) = reg
        .get_json("/api/v1/models?phi_min=-0.1&phi_max=0.1", &reg.cell)
        .await;
    assert!(digests_of(&page).is_empty());
    let (_, page) = reg
        .get_json(
            "/api/v1/models?phi_min=-0.1&phi_max=0.1&include_yanked=true",
            &reg.cell,
        )
        .await;
    assert_eq!(digests_of(&page), [bad.as_str()]);
    assert_eq!(page["models"][0]["yanked"]["by"], "line-1");
    let (_, page) = reg
        .get_json("/api/v1/models?include_yanked=false", &reg.cell)
        .await;
    assert_eq!(digests_of(&page).len(), 3);
    let mut seen = Vec::new();
    let mut path = "/api/v1/models?limit=2&include_yanked=true".to_string();
    loop {
        let (s, p) = reg.get_json(&path, &reg.cell).await;
        assert_eq!(s, 200, "{p}");
        seen.extend(digests_of(&p));
        match p["next_page_token"].as_str() {
            Some(t) => path = format!("/api/v1/models?limit=2&include_yanked=true&page_token={t}"),
            None => break,
        }
    }
    assert_eq!(seen, [d[3].as_str(), &d[2], &d[1], &d[0]]);

    // Still downloadable by digest (and by alias), bytes verified.
    let bytes = reg
        .get(&format!("/api/v1/models/{bad}/download"), &reg.cell)
        .await;
    assert_eq!(bytes.status(), 200);
    let body = bytes.bytes().await.unwrap();
    assert_eq!(hex::encode(Sha256::digest(&body)), bad);
    let (s, _) = reg
        .send_json(
            Method::PATCH,
            &format!("/api/v1/models/{bad}"),
            &reg.writer,
            &json!({"aliases": ["old-line-1"]}),
        )
        .await;
    assert_eq!(s, 200);
    let by_alias = reg
        .send(Method::GET, "/api/v1/models/old-line-1/download", &reg.cell)
        .await;
    assert_eq!(by_alias.status(), 200);
    assert_eq!(by_alias.bytes().await.unwrap(), body);

    // A run may name it (a cell that pinned it before the yank still reports), and shows
    // the yank on its source.
    let body = run_body("cell-7", 0.1, &[d[0].clone(), bad.clone()], "transam");
    let (s, run) = reg.post("/api/v1/runs", &reg.cell, &body).await;
    assert_eq!(s, 201, "{run}");
    assert_eq!(run["sources"][0]["yanked"], Value::Null);
    assert_eq!(
        run["sources"][1]["yanked"]["reason"],
        "calibration drift on line-1"
    );

    // Un-yank (by another token): listed again; the run's source is no longer marked.
    let (s, m) = reg.unyank(&bad, &reg.admin).await;
    assert_eq!(s, 200, "{m}");
    assert_eq!(m["yanked"], Value::Null);
    let (_, page) = reg.get_json("/api/v1/models", &reg.cell).await;
    assert_eq!(digests_of(&page).len(), 4);
    let id = run["id"].as_i64().unwrap();
    let (_, run) = reg.get_json(&format!("/api/v1/runs/{id}"), &reg.cell).await;
    assert_eq!(run["sources"][1]["yanked"], Value::Null);

    // Yanked again with another reason: the history has all three, oldest first.
    let (s, _) = reg.yank(&bad, &reg.writer, "still drifting").await;
    assert_eq!(s, 200);
    let (s, h) = reg
        .get_json(&format!("/api/v1/models/{bad}/yank"), &reg.cell)
        .await;
    assert_eq!(s, 200, "{h}");
    assert_eq!(h["digest"], bad);
    assert_eq!(h["yanked"]["reason"], "still drifting");
    let events = h["events"].as_array().unwrap();
    let summary: Vec<(&str, Option<&str>, &str)> = events
        .iter()
        .map(|e| {
            (
                e["action"].as_str().unwrap(),
                e["reason"].as_str(),
                e["by"].as_str().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        summary,
        [
            ("yank", Some("calibration drift on line-1"), "line-1"),
            ("unyank", None, "admin"),
            ("yank", Some("still drifting"), "line-1"),
        ]
    );
    assert!(
        events
            .iter()
            .all(|e| e["at"].as_str().unwrap().ends_with('Z'))
    );
    // The history by alias is the same; a model never yanked has none.
    let (_, by_alias) = reg
        .get_json("/api/v1/models/old-line-1/yank", &reg.cell)
        .await;
    assert_eq!(by_alias, h);
    let (s, none) = reg
        .get_json(&format!("/api/v1/models/{}/yank", d[0]), &reg.cell)
        .await;
    assert_eq!(s, 200);
    assert_eq!(none["yanked"], Value::Null);
    assert_eq!(none["events"], json!([]));

    // The rows as stored: one current yank, three events numbered 1, 2, 3.
    let db = &reg.server.state().db;
    let current: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM model_yanks")
        .fetch_one(db)
        .await
        .unwrap();
    assert_eq!(current, 1);
    let seqs: Vec<i64> = sqlx::query_scalar("SELECT seq FROM model_yank_events ORDER BY seq")
        .fetch_all(db)
        .await
        .unwrap();
    assert_eq!(seqs, [1, 2, 3]);
}

#[tokio::test]
async fn bad_yanks_are_problems() {
    let reg = TestRegistry::start().await;
    let d = upload_models(&reg, &[0.0, 0.5]).await;
    let unknown = "e".repeat(64);

    // Unknown digest, alias, malformed reference.
    let (s, b) = reg.yank(&unknown, &reg.writer, "x").await;
    assert_problem(s, &b, 404, "not-found", "ref");
    let (s, b) = reg.unyank(&unknown, &reg.writer).await;
    assert_problem(s, &b, 404, "not-found", "ref");
    let (s, b) = reg
        .get_json(&format!("/api/v1/models/{unknown}/yank"), &reg.cell)
        .await;
    assert_problem(s, &b, 404, "not-found", "ref");
    let (s, b) = reg.yank("latest", &reg.writer, "x").await;
    assert_problem(s, &b, 400, "invalid-field", "ref");
    assert!(b["detail"].as_str().unwrap().contains("alias"), "{b}");

    // Reasons: empty, blank, too long, control characters.
    for reason in [
        String::new(),
        "   ".into(),
        "x".repeat(501),
        "two\nlines".into(),
    ] {
        let (s, b) = reg.yank(&d[0], &reg.writer, &reason).await;
        assert_problem(s, &b, 422, "invalid-field", "reason");
    }
    let (s, _) = reg.yank(&d[0], &reg.writer, &"é".repeat(500)).await;
    assert_eq!(s, 200, "500 characters are allowed");
    let (s, _) = reg.unyank(&d[0], &reg.writer).await;
    assert_eq!(s, 200);
    // A body that is not {"reason"}.
    for body in [
        json!({}),
        json!({"reason": "x", "by": "me"}),
        json!({"reason": 3}),
    ] {
        let (s, b) = reg
            .send_json(
                Method::PUT,
                &format!("/api/v1/models/{}/yank", d[0]),
                &reg.writer,
                &body,
            )
            .await;
        assert_eq!(s, 422, "{body} → {b}");
        assert_eq!(b["field"], "body", "{b}");
    }
    let path = format!("/api/v1/models/{}/yank", d[0]);
    let r = reg
        .send_untyped(Method::PUT, &path, &reg.writer, "reason=x")
        .await;
    assert_eq!(r.status(), 415);

    // Yanking twice is a conflict; the first reason stands.
    let (s, _) = reg.yank(&d[0], &reg.writer, "first").await;
    assert_eq!(s, 200);
    let (s, b) = reg.yank(&d[0], &reg.admin, "second").await;
    assert_problem(s, &b, 409, "already-yanked", "ref");
    assert!(b["detail"].as_str().unwrap().contains("\"first\""), "{b}");
    let (_, m) = reg
        .get_json(&format!("/api/v1/models/{}", d[0]), &reg.cell)
        .await;
    assert_eq!(m["yanked"]["reason"], "first");
    // Un-yanking a model that is not yanked is a conflict too.
    let (s, b) = reg.unyank(&d[1], &reg.writer).await;
    assert_problem(s, &b, 409, "not-yanked", "ref");

    // Scopes: models:write (or admin) yanks; a cell's token reads the history only.
    let (s, b) = reg.yank(&d[1], &reg.cell, "x").await;
    assert_problem(s, &b, 403, "insufficient-scope", "scope");
    let (s, b) = reg.unyank(&d[0], &reg.cell).await;
    assert_problem(s, &b, 403, "insufficient-scope", "scope");
    let r = reg
        .http
        .put(reg.url(&format!("/api/v1/models/{}/yank", d[1])))
        .json(&json!({"reason": "x"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);
    let (s, h) = reg
        .get_json(&format!("/api/v1/models/{}/yank", d[0]), &reg.cell)
        .await;
    assert_eq!(s, 200);
    // Nothing refused was recorded: yank, un-yank, yank.
    assert_eq!(h["events"].as_array().unwrap().len(), 3, "{h}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_yanks_of_one_model_record_exactly_one() {
    let reg = TestRegistry::start().await;
    let d = upload_models(&reg, &[0.0]).await;
    let url = reg.url(&format!("/api/v1/models/{}/yank", d[0]));
    let tasks: Vec<_> = (0..8)
        .map(|i| {
            let (http, url, token) = (reg.http.clone(), url.clone(), reg.writer.clone());
            tokio::spawn(async move {
                http.put(&url)
                    .bearer_auth(token)
                    .json(&json!({"reason": format!("reason {i}")}))
                    .send()
                    .await
                    .unwrap()
                    .status()
                    .as_u16()
            })
        })
        .collect();
    let mut statuses = Vec::new();
    for t in tasks {
        statuses.push(t.await.unwrap());
    }
    statuses.sort();
    assert_eq!(statuses, [200, 409, 409, 409, 409, 409, 409, 409]);
    let (_, h) = reg
        .get_json(&format!("/api/v1/models/{}/yank", d[0]), &reg.cell)
        .await;
    let events = h["events"].as_array().unwrap();
    assert_eq!(events.len(), 1, "{h}");
    assert_eq!(events[0]["reason"], h["yanked"]["reason"]);
}
