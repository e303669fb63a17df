//! Tenancy (issue 38): a token acts for one principal, the ownership rules refuse what
//! belongs to another (403 naming the owner), and the audit log holds exactly one record
//! of every write that succeeded and of every refusal, in the write's own transaction.
//! Real registry over loopback on SQLite, or PostgreSQL with `TRANSAM_TEST_DATABASE`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::model_bytes;
use reqwest::Method;
use serde_json::{Value, json};
use transam_registry::auth::Scope;
use transam_testkit::registry::TestRegistry;
use transam_testkit::requests::{episode, run_body, upload_to};

/// The tokens of the issue: two lines, two cells.
struct Plant {
    reg: TestRegistry,
    line_a: String,
    line_b: String,
    cell_7: String,
    cell_8: String,
}

async fn plant() -> Plant {
    // Room for the concurrent writers' uploads at once (the default admits 8).
    let reg = TestRegistry::start_with(|c| c.limits.max_concurrent_uploads = 64).await;
    let line = [Scope::ModelsWrite, Scope::ModelsRead];
    let cell = [Scope::RunsWrite, Scope::ModelsRead];
    let line_a = reg.server.token("line-a", &line).await;
    let line_b = reg.server.token("line-b", &line).await;
    let cell_7 = reg.server.token("cell-7", &cell).await;
    let cell_8 = reg.server.token("cell-8", &cell).await;
    Plant {
        reg,
        line_a,
        line_b,
        cell_7,
        cell_8,
    }
}

impl Plant {
    async fn upload(&self, token: &str, cell: &str, seed: u64) -> (u16, Value) {
        let url = self.reg.url(&format!("/api/v1/models?cell={cell}"));
        let bytes = model_bytes(seed, 0.1 * seed as f64, 8, &[8], 1);
        upload_to(&self.reg.http, url, token, bytes).await
    }

    /// The audit records that match `query`, newest first (one page of up to 500).
    async fn audit(&self, query: &str) -> Vec<Value> {
        let (s, page) = self
            .reg
            .get_json(&format!("/api/v1/audit?limit=500&{query}"), &self.reg.admin)
            .await;
        assert_eq!(s, 200, "{page}");
        page["records"].as_array().unwrap().clone()
    }
}

/// `answer` is a 403 `not-owner` whose detail names both principals.
fn assert_not_owner(status: u16, answer: &Value, owner: &str, acting: &str) {
    assert_eq!(status, 403, "{answer}");
    assert_eq!(answer["type"], "urn:transam:problem:not-owner", "{answer}");
    let detail = answer["detail"].as_str().unwrap();
    assert!(
        detail.contains(owner) && detail.contains(&format!("acts for {acting}")),
        "{detail}"
    );
}

/// The one record of `action` on `object` with `outcome`.
fn one<'a>(records: &'a [Value], action: &str, object: &str, outcome: &str) -> &'a Value {
    let found: Vec<_> = records
        .iter()
        .filter(|r| r["action"] == action && r["object"] == object && r["outcome"] == outcome)
        .collect();
    assert_eq!(found.len(), 1, "{action} {object} {outcome}: {records:?}");
    found[0]
}

#[tokio::test]
async fn the_five_hostile_requests_are_refused_and_everything_is_on_the_record() {
    let p = plant().await;
    let reg = &p.reg;

    // 1. line-a uploads as line-b.
    let (s, b) = p.upload(&p.line_a, "line-b", 1).await;
    assert_not_owner(s, &b, "line-b", "line-a");
    assert_eq!(b["field"], "cell");
    let (s, listed) = reg.get_json("/api/v1/models?cell=line-b", &p.line_a).await;
    assert_eq!((s, listed["models"].as_array().unwrap().len()), (200, 0));
    // Its own upload is fine.
    let (s, model) = p.upload(&p.line_a, "line-a", 1).await;
    assert_eq!(s, 201, "{model}");
    let digest = model["digest"].as_str().unwrap().to_string();

    // 2. line-b yanks, un-yanks and patches line-a's model.
    let yank = format!("/api/v1/models/{digest}/yank");
    let (s, b) = reg
        .send_json(
            Method::PUT,
            &yank,
            &p.line_b,
            &json!({"reason": "mine now"}),
        )
        .await;
    assert_not_owner(s, &b, "line-a", "line-b");
    let model_path = format!("/api/v1/models/{digest}");
    for patch in [
        json!({"description": "hijacked"}),
        json!({"tags": ["bad"]}),
        json!({"aliases": ["stolen"]}),
    ] {
        let (s, b) = reg
            .send_json(Method::PATCH, &model_path, &p.line_b, &patch)
            .await;
        assert_not_owner(s, &b, "line-a", "line-b");
    }
    // line-a yanks and un-yanks its own; line-b cannot un-yank it meanwhile.
    let (s, b) = reg
        .send_json(Method::PUT, &yank, &p.line_a, &json!({"reason": "bad φ"}))
        .await;
    assert_eq!(s, 200, "{b}");
    let (s, b) = reg
        .send_json(Method::DELETE, &yank, &p.line_b, &Value::Null)
        .await;
    assert_not_owner(s, &b, "line-a", "line-b");
    let (s, b) = reg
        .send_json(Method::DELETE, &yank, &p.line_a, &Value::Null)
        .await;
    assert_eq!(s, 200, "{b}");

    // 3. cell-8 completes cell-7's running run; 4. and appends to it.
    let run = run_body("cell-7", 0.1, std::slice::from_ref(&digest), "transam");
    let (s, created) = reg.post("/api/v1/runs", &p.cell_7, &run).await;
    assert_eq!(s, 201, "{created}");
    let id = created["id"].as_i64().unwrap();
    let episodes = format!("/api/v1/runs/{id}/episodes");
    let (s, b) = reg
        .post(&episodes, &p.cell_8, &episode(1, 9.0, true, 5))
        .await;
    assert_not_owner(s, &b, "cell-7", "cell-8");
    let (s, b) = reg
        .post(&episodes, &p.cell_7, &episode(1, 1.0, false, 100))
        .await;
    assert_eq!(s, 201, "{b}");
    let complete = format!("/api/v1/runs/{id}/complete");
    let fake = json!({"theta_agg": [vec![3.4; 8], vec![3.5; 8]], "row_labels": ["a", "aux"]});
    let (s, b) = reg.post(&complete, &p.cell_8, &fake).await;
    assert_not_owner(s, &b, "cell-7", "cell-8");
    let honest = json!({"theta_agg": [vec![0.6; 8], vec![0.4; 8]], "row_labels": ["a", "aux"]});
    let (s, b) = reg.post(&complete, &p.cell_7, &honest).await;
    assert_eq!(s, 200, "{b}");
    assert_eq!(b["theta_agg"][0][0], 0.6);

    // 5. cell-8 creates a run for cell-99.
    let (s, b) = reg
        .post(
            "/api/v1/runs",
            &p.cell_8,
            &run_body("cell-99", 0.1, std::slice::from_ref(&digest), "transam"),
        )
        .await;
    assert_not_owner(s, &b, "cell-99", "cell-8");
    assert_eq!(b["field"], "target_cell");

    // An admin acts for anyone: it uploads for line-b, which then owns the model.
    let (s, b) = p.upload(&reg.admin, "line-b", 2).await;
    assert_eq!(s, 201, "{b}");
    let for_b = b["digest"].as_str().unwrap().to_string();
    let (s, b) = reg
        .send_json(
            Method::PATCH,
            &format!("/api/v1/models/{for_b}"),
            &p.line_b,
            &json!({"description": "ours"}),
        )
        .await;
    assert_eq!(s, 200, "{b}");

    // The record: each refusal and each legitimate write, with principal and token.
    let all = p.audit("").await;
    let refused = |action: &str, object: &str, principal: &str| {
        let r = one(&all, action, object, "refused");
        assert_eq!(r["principal"], principal, "{r}");
        assert!(
            r["request_id"].as_str().is_some_and(|id| !id.is_empty()),
            "{r}"
        );
    };
    refused("model.upload", "line-b", "line-a");
    refused("model.yank", &digest, "line-b");
    refused("model.unyank", &digest, "line-b");
    let patches: Vec<_> = all
        .iter()
        .filter(|r| r["action"] == "model.patch" && r["outcome"] == "refused")
        .collect();
    assert_eq!(patches.len(), 3, "{patches:?}");
    refused("run.episode", &id.to_string(), "cell-8");
    refused("run.complete", &id.to_string(), "cell-8");
    refused("run.create", "cell-99", "cell-8");
    for (action, object, principal) in [
        ("model.upload", digest.as_str(), "line-a"),
        ("model.yank", &digest, "line-a"),
        ("model.unyank", &digest, "line-a"),
        ("run.create", &id.to_string(), "cell-7"),
        ("run.episode", &id.to_string(), "cell-7"),
        ("run.complete", &id.to_string(), "cell-7"),
        ("model.upload", &for_b, "admin"),
        ("model.patch", &for_b, "line-b"),
    ] {
        let r = one(&all, action, object, "ok");
        assert_eq!(r["principal"], principal, "{r}");
    }
    let tokens = all.iter().filter(|r| r["action"] == "token.create").count();
    assert_eq!(tokens, 7, "three usual tokens and the plant's four");

    // The model's page and the run's page show their history.
    let html = |path: String| async move {
        let r = reg.http.get(reg.url(&path)).send().await.unwrap();
        r.text().await.unwrap()
    };
    let page = html(format!("/models/{digest}")).await;
    assert!(page.contains("id=\"history\""), "{page}");
    assert_eq!(
        page.matches("<tr class=\"audit-refused\">").count(),
        5,
        "{page}"
    );
    assert_eq!(page.matches("<tr class=\"audit-ok\">").count(), 3, "{page}");
    let page = html(format!("/runs/{id}")).await;
    assert_eq!(
        page.matches("<tr class=\"audit-refused\">").count(),
        2,
        "{page}"
    );
    assert_eq!(page.matches("<tr class=\"audit-ok\">").count(), 3, "{page}");
    assert!(
        page.contains("run.complete") && page.contains("cell-8"),
        "{page}"
    );
}

#[tokio::test]
async fn aliases_are_global_and_cannot_be_taken_from_another_line() {
    let p = plant().await;
    let reg = &p.reg;
    let (_, a) = p.upload(&p.line_a, "line-a", 1).await;
    let (_, b) = p.upload(&p.line_b, "line-b", 2).await;
    let (a, b) = (a["digest"].as_str().unwrap(), b["digest"].as_str().unwrap());
    let patch = |token: &str, digest: &str, aliases: &[&str]| {
        let path = format!("/api/v1/models/{digest}");
        let body = json!({ "aliases": aliases });
        let token = token.to_string();
        async move { reg.send_json(Method::PATCH, &path, &token, &body).await }
    };
    let (s, r) = patch(&p.line_a, a, &["peg-latest"]).await;
    assert_eq!(s, 200, "{r}");
    // line-b points line-a's alias at its own model: taking it from line-a.
    let (s, r) = patch(&p.line_b, b, &["peg-latest", "b-only"]).await;
    assert_not_owner(s, &r, "line-a", "line-b");
    assert_eq!(r["field"], "aliases");
    // Nothing of the refused patch happened.
    let (_, model) = reg.get_json("/api/v1/models/peg-latest", &p.cell_7).await;
    assert_eq!(model["digest"], a);
    let (s, _) = reg.get_json("/api/v1/models/b-only", &p.cell_7).await;
    assert_eq!(s, 404);
    let records = p.audit("action=alias.move").await;
    assert_eq!(records.len(), 1);
    assert_eq!(records[0]["object"], "peg-latest");
    assert_eq!(records[0]["object_kind"], "alias");
    // line-a moves it between its own models, and removes it; an admin may take it.
    let (_, a2) = p.upload(&p.line_a, "line-a", 3).await;
    let a2 = a2["digest"].as_str().unwrap();
    let (s, r) = patch(&p.line_a, a2, &["peg-latest"]).await;
    assert_eq!(s, 200, "{r}");
    let (s, r) = patch(&reg.admin, b, &["peg-latest"]).await;
    assert_eq!(s, 200, "{r}");
    let (_, model) = reg.get_json("/api/v1/models/peg-latest", &p.cell_7).await;
    assert_eq!(model["digest"], b);
    let moved = p.audit(&format!("object={b}&action=model.patch")).await;
    assert!(
        moved[0]["detail"]
            .as_str()
            .unwrap()
            .contains(&format!("alias peg-latest from {a2}")),
        "{moved:?}"
    );
}

#[tokio::test]
async fn the_audit_log_pages_filters_and_refuses_unknown_filters() {
    let p = plant().await;
    let reg = &p.reg;
    for seed in 1..=5 {
        let (s, b) = p.upload(&p.line_a, "line-a", seed).await;
        assert_eq!(s, 201, "{b}");
    }
    let (s, _) = p.upload(&p.line_b, "line-a", 9).await;
    assert_eq!(s, 403);
    // Pages of two, newest first, no record twice or missing.
    let mut seen = Vec::new();
    let mut path = "/api/v1/audit?limit=2&principal=line-a".to_string();
    loop {
        let (s, page) = reg.get_json(&path, &reg.admin).await;
        assert_eq!(s, 200, "{page}");
        for r in page["records"].as_array().unwrap() {
            assert_eq!(r["principal"], "line-a");
            seen.push(r["id"].as_i64().unwrap());
        }
        match page["next_page_token"].as_str() {
            Some(t) => path = format!("/api/v1/audit?limit=2&principal=line-a&page_token={t}"),
            None => break,
        }
    }
    assert_eq!(seen.len(), 5);
    assert!(seen.windows(2).all(|w| w[0] > w[1]), "{seen:?}");
    // Filters combine.
    let refused = p.audit("principal=line-b&action=model.upload").await;
    assert_eq!(refused.len(), 1);
    assert_eq!(refused[0]["outcome"], "refused");
    assert_eq!(refused[0]["object"], "line-a");
    assert!(
        p.audit("principal=line-b&action=model.yank")
            .await
            .is_empty()
    );
    // Unknown filters and values are 400s naming them.
    let (s, b) = reg.get_json("/api/v1/audit?colour=red", &reg.admin).await;
    assert_eq!(s, 400, "{b}");
    assert!(b["detail"].as_str().unwrap().contains("colour"), "{b}");
    let (s, b) = reg
        .get_json("/api/v1/audit?action=model.delete", &reg.admin)
        .await;
    assert_eq!((s, b["field"].as_str()), (400, Some("action")), "{b}");
    reg.assert_listing_refuses("/api/v1/audit", &reg.admin, &[])
        .await;
    // Admin only; and no method changes it.
    let (s, _) = reg.get_json("/api/v1/audit", &p.line_a).await;
    assert_eq!(s, 403);
    for method in [Method::POST, Method::PUT, Method::PATCH, Method::DELETE] {
        let (s, _) = reg
            .send_json(method.clone(), "/api/v1/audit", &reg.admin, &json!({}))
            .await;
        assert_eq!(s, 405, "{method}");
    }
}

#[tokio::test]
async fn a_write_that_fails_leaves_no_record_and_a_repeat_records_nothing() {
    let p = plant().await;
    let reg = &p.reg;
    let before = p.audit("").await.len();
    // A file the strict reader refuses, a bad yank reason, a bad episode, a 409.
    let url = reg.url("/api/v1/models?cell=line-a");
    let (s, _) = upload_to(&reg.http, url, &p.line_a, b"not a model".to_vec()).await;
    assert_eq!(s, 422);
    let (s, model) = p.upload(&p.line_a, "line-a", 1).await;
    assert_eq!(s, 201);
    let digest = model["digest"].as_str().unwrap();
    let yank = format!("/api/v1/models/{digest}/yank");
    let (s, _) = reg
        .send_json(Method::PUT, &yank, &p.line_a, &json!({"reason": " "}))
        .await;
    assert_eq!(s, 422);
    let (s, _) = reg
        .send_json(Method::DELETE, &yank, &p.line_a, &Value::Null)
        .await;
    assert_eq!(s, 409);
    // The same bytes again: 200, nothing written.
    let (s, _) = p.upload(&p.line_a, "line-a", 1).await;
    assert_eq!(s, 200);
    let run = run_body("cell-7", 0.1, &[digest.to_string()], "transam");
    let (_, created) = reg.post("/api/v1/runs", &p.cell_7, &run).await;
    let episodes = format!("/api/v1/runs/{}/episodes", created["id"]);
    let (s, _) = reg
        .post(&episodes, &p.cell_7, &episode(2, 1.0, false, 9))
        .await;
    assert_eq!(s, 409);
    let (s, _) = reg
        .post(&episodes, &p.cell_7, &episode(1, 1.0, false, 9))
        .await;
    assert_eq!(s, 201);
    let (s, _) = reg
        .post(&episodes, &p.cell_7, &episode(1, 1.0, false, 9))
        .await;
    assert_eq!(s, 200);
    let after = p.audit("").await;
    let new: Vec<_> = after[..after.len() - before]
        .iter()
        .map(|r| r["action"].clone())
        .collect();
    assert_eq!(
        new,
        ["run.episode", "run.create", "model.upload"],
        "{after:?}"
    );
}

#[tokio::test]
async fn records_are_exactly_the_successful_writes_and_refusals_of_concurrent_writers() {
    let p = plant().await;
    let reg = &p.reg;
    let (_, model) = p.upload(&p.line_a, "line-a", 1).await;
    let digest = model["digest"].as_str().unwrap().to_string();
    let run = run_body("cell-7", 0.1, std::slice::from_ref(&digest), "transam");
    let (_, created) = reg.post("/api/v1/runs", &p.cell_7, &run).await;
    let id = created["id"].as_i64().unwrap();
    let before = p.audit("").await.len();
    // 48 writers at once: uploads by both lines (each also as the other), description
    // patches by both, episodes by both cells (only cell-7's can land, one per index).
    let n = 48;
    let results = transam_testkit::requests::at_once(n, |i| {
        let (token, path, body): (&str, String, Option<Value>) = match i % 6 {
            0 => (&p.line_a, "/api/v1/models?cell=line-a".into(), None),
            1 => (&p.line_b, "/api/v1/models?cell=line-a".into(), None),
            2 => (
                &p.line_a,
                format!("/api/v1/models/{digest}"),
                Some(json!({"description": format!("v{i}")})),
            ),
            3 => (
                &p.line_b,
                format!("/api/v1/models/{digest}"),
                Some(json!({"description": "x"})),
            ),
            4 => (
                &p.cell_7,
                format!("/api/v1/runs/{id}/episodes"),
                Some(episode(1 + (i / 6) as u32, 1.0, false, 5)),
            ),
            _ => (
                &p.cell_8,
                format!("/api/v1/runs/{id}/episodes"),
                Some(episode(1, 1.0, false, 5)),
            ),
        };
        let url = reg.url(&path);
        match body {
            None => transam_testkit::requests::model_upload(
                &reg.http,
                url,
                token,
                model_bytes(100 + i as u64, 0.0, 8, &[8], 1),
            ),
            Some(b) if i % 6 < 4 => reg.http.patch(url).bearer_auth(token).json(&b),
            Some(b) => reg.http.post(url).bearer_auth(token).json(&b),
        }
    })
    .await;
    let written = results
        .iter()
        .filter(|(s, _)| *s == 200 || *s == 201)
        .count();
    let refused = results.iter().filter(|(s, _)| *s == 403).count();
    let others: Vec<_> = results
        .iter()
        .filter(|(s, _)| ![200, 201, 403, 409].contains(s))
        .collect();
    assert!(others.is_empty(), "{others:?}");
    assert_eq!(refused, n / 2, "every request of line-b and cell-8");
    let after = p.audit("").await;
    let new = &after[..after.len() - before];
    let ok = new.iter().filter(|r| r["outcome"] == "ok").count();
    let no = new.iter().filter(|r| r["outcome"] == "refused").count();
    assert_eq!((ok, no), (written, refused));
    // Each record names a distinct request.
    let mut ids: Vec<_> = new
        .iter()
        .map(|r| r["request_id"].as_str().unwrap())
        .collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), new.len());
}

#[tokio::test]
async fn whoami_tells_a_token_its_principal() {
    let p = plant().await;
    let (s, me) = p.reg.get_json("/api/v1/whoami", &p.cell_8).await;
    assert_eq!(s, 200, "{me}");
    assert_eq!(me["principal"], "cell-8");
    assert_eq!(me["name"], "cell-8");
    assert_eq!(me["scopes"], json!(["runs:write", "models:read"]));
    let (s, _) = p.reg.get_json("/api/v1/whoami", "tam_nope").await;
    assert_eq!(s, 401);
}

#[tokio::test]
async fn a_token_needs_a_principal_and_a_name_defaults_to_it() {
    let p = plant().await;
    let reg = &p.reg;
    let (s, b) = reg
        .post(
            "/api/v1/tokens",
            &reg.admin,
            &json!({"name": "x", "scopes": ["models:read"]}),
        )
        .await;
    assert_eq!(s, 422, "{b}");
    assert!(b["detail"].as_str().unwrap().contains("principal"), "{b}");
    let (s, b) = reg
        .post(
            "/api/v1/tokens",
            &reg.admin,
            &json!({"principal": "", "scopes": ["models:read"]}),
        )
        .await;
    assert_eq!((s, b["field"].as_str()), (422, Some("principal")), "{b}");
    let (s, b) = reg
        .post(
            "/api/v1/tokens",
            &reg.admin,
            &json!({"principal": "line-c", "name": "line-c nightly", "scopes": ["models:write"]}),
        )
        .await;
    assert_eq!(s, 201, "{b}");
    assert_eq!(
        (b["principal"].as_str(), b["name"].as_str()),
        (Some("line-c"), Some("line-c nightly"))
    );
    let token = b["token"].as_str().unwrap();
    let (_, me) = reg.get_json("/api/v1/whoami", token).await;
    assert_eq!(me["principal"], "line-c");
    let created = p.audit("action=token.create&principal=admin").await;
    assert_eq!(created.len(), 1);
    assert_eq!(created[0]["object"], b["id"].to_string());
    // Revoking is on the record too, once.
    for _ in 0..2 {
        let r = reg
            .send(
                Method::DELETE,
                &format!("/api/v1/tokens/{}", b["id"]),
                &reg.admin,
            )
            .await;
        assert_eq!(r.status(), 204);
    }
    assert_eq!(p.audit("action=token.revoke").await.len(), 1);
}

#[tokio::test]
async fn tokens_minted_before_the_migration_act_for_their_name() {
    use transam_registry::db::DatabaseUrl;
    let dir = tempfile::tempdir().unwrap();
    let postgres = transam_testkit::postgres::enabled();
    let url = if postgres {
        transam_testkit::postgres::database_for(dir.path()).await
    } else {
        format!("sqlite://{}", dir.path().join("registry.db").display())
    };
    let url = DatabaseUrl::parse(&url).unwrap();
    // The schema as the previous release left it: every migration before tenancy's.
    let source = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../migrations")
        .join(if postgres { "postgres" } else { "" });
    let old = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(&source).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.ends_with(".sql") && name.as_str() < "20261224000001" {
            std::fs::copy(&path, old.path().join(&name)).unwrap();
        }
    }
    let pool = transam_registry::db::open(&url).await.unwrap();
    let migrator = sqlx::migrate::Migrator::new(old.path()).await.unwrap();
    migrator.run(&pool).await.unwrap();
    let secret = transam_registry::tokens::generate_token().unwrap();
    sqlx::query(
        "INSERT INTO tokens (name, token_hash, scopes, created_at) VALUES ($1, $2, $3, $4)",
    )
    .bind("line-a")
    .bind(transam_registry::tokens::hash_token(&secret))
    .bind("models:read models:write")
    .bind(1_797_220_756_000_i64)
    .execute(&pool)
    .await
    .unwrap();
    pool.close().await;

    let server =
        transam_testkit::registry::Server::start(dir.path(), |c| c.database_url = Some(url)).await;
    let http = reqwest::Client::new();
    let me = transam_testkit::requests::get_json_as(
        &http,
        format!("{}/api/v1/whoami", server.base_url()),
        &secret,
    )
    .await;
    assert_eq!(me["principal"], "line-a", "{me}");
    let upload = |cell: &str| format!("{}/api/v1/models?cell={cell}", server.base_url());
    let bytes = || model_bytes(1, 0.0, 8, &[8], 1);
    let (s, b) = upload_to(&http, upload("line-b"), &secret, bytes()).await;
    assert_eq!(s, 403, "{b}");
    let (s, b) = upload_to(&http, upload("line-a"), &secret, bytes()).await;
    assert_eq!(s, 201, "{b}");
    let listed = transam_registry::tokens::get(&server.state().db, 1)
        .await
        .unwrap();
    assert_eq!(
        (listed.name.as_str(), listed.principal.as_str()),
        ("line-a", "line-a")
    );
}
