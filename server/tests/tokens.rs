//! The token lifecycle: expiry, revocation (through the API at once, from another process
//! within the cache TTL), the last-use record, the admin API's list and its bad cases,
//! the CLI (`token create --expires-in|--expires-at`, `token list`, `token revoke`), and
//! that no token ever reaches the server's log.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use reqwest::Method;
use serde_json::{Value, json};
use transam_registry::auth::Scope;
use transam_registry::tokens::{self, hash_token};
use transam_testkit::registry::TestRegistry;

const BIN: &str = env!("CARGO_BIN_EXE_transam-registry");

fn now_millis() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_millis() as i64
}

/// Mints a token through the API: (id, token, the whole answer).
async fn create(reg: &TestRegistry, body: Value) -> (i64, String, Value) {
    let (s, b) = reg
        .send_json(Method::POST, "/api/v1/tokens", &reg.admin, &body)
        .await;
    assert_eq!(s, 201, "{b}");
    (
        b["id"].as_i64().unwrap(),
        b["token"].as_str().unwrap().to_string(),
        b,
    )
}

async fn status_with(reg: &TestRegistry, token: &str) -> (u16, Value) {
    reg.get_json("/api/v1/models?limit=1", token).await
}

async fn delete(reg: &TestRegistry, path: &str) -> (u16, Value) {
    let r = reg.send(Method::DELETE, path, &reg.admin).await;
    let status = r.status().as_u16();
    let text = r.text().await.unwrap();
    (status, serde_json::from_str(&text).unwrap_or(Value::Null))
}

/// All tokens through the API, following the pages.
async fn list_all(reg: &TestRegistry, limit: u32) -> Vec<Value> {
    let mut out = Vec::new();
    let mut path = format!("/api/v1/tokens?limit={limit}");
    loop {
        let (s, page) = reg.get_json(&path, &reg.admin).await;
        assert_eq!(s, 200, "{page}");
        let items = page["tokens"].as_array().unwrap();
        assert!(items.len() <= limit as usize);
        out.extend(items.iter().cloned());
        match page["next_page_token"].as_str() {
            Some(t) => path = format!("/api/v1/tokens?limit={limit}&page_token={t}"),
            None => return out,
        }
    }
}

#[tokio::test]
async fn the_list_is_paginated_shows_last_use_and_never_a_secret() {
    let reg = TestRegistry::start().await;
    let (id, token, created) = create(
        &reg,
        json!({"principal": "cell-9", "scopes": ["models:read"], "expires_in_seconds": 3600}),
    )
    .await;
    let expires = tokens::parse_rfc3339(created["expires_at"].as_str().unwrap()).unwrap();
    assert!(
        (expires - now_millis() - 3_600_000).abs() < 600_000,
        "{created}"
    );

    let all = list_all(&reg, 2).await;
    let names: Vec<&str> = all.iter().map(|t| t["name"].as_str().unwrap()).collect();
    // Newest first: the testkit's admin, line-1, cell-7, then this one.
    assert_eq!(names, ["cell-9", "cell-7", "line-1", "admin"]);
    let ids: Vec<i64> = all.iter().map(|t| t["id"].as_i64().unwrap()).collect();
    assert!(ids.windows(2).all(|w| w[0] > w[1]), "{ids:?}");
    let mine = &all[0];
    assert_eq!(mine["id"], id);
    assert_eq!(mine["scopes"], json!(["models:read"]));
    assert_eq!(mine["expires_at"], created["expires_at"]);
    assert_eq!(mine["last_used_at"], Value::Null);
    assert_eq!(mine["revoked_at"], Value::Null);
    let keys: Vec<&String> = mine.as_object().unwrap().keys().collect();
    assert_eq!(
        keys,
        [
            "created_at",
            "expires_at",
            "id",
            "last_used_at",
            "name",
            "principal",
            "revoked_at",
            "scopes"
        ]
    );
    let text = serde_json::to_string(&all).unwrap();
    for secret in [&token, &reg.admin, &reg.writer, &reg.cell] {
        assert!(!text.contains(secret.as_str()));
        assert!(!text.contains(&hash_token(secret)));
    }

    // A use is recorded (the first one at once; later ones at most once a minute).
    let before = now_millis();
    assert_eq!(status_with(&reg, &token).await.0, 200);
    let all = list_all(&reg, 50).await;
    let used = all[0]["last_used_at"].as_str().expect("last use recorded");
    let used = tokens::parse_rfc3339(used).unwrap();
    assert!(
        used >= before - 1 && used <= now_millis(),
        "{used} vs {before}"
    );
    assert!(
        all[3]["last_used_at"].is_string(),
        "the admin listed: {}",
        all[3]
    );
    assert_eq!(all[2]["last_used_at"], Value::Null, "line-1 was never used");

    // The list takes the pagination of the other listings, and nothing else.
    let cases = [
        ("name=cell-9", "query"),
        ("page_token=garbage", "page_token"),
    ];
    reg.assert_listing_refuses("/api/v1/tokens", &reg.admin, &cases)
        .await;
}

#[tokio::test]
async fn revoking_through_the_api_refuses_the_token_at_once_and_again_is_harmless() {
    // The default cache TTL: the API's revocation evicts the entry, so no wait.
    let reg = TestRegistry::start().await;
    let (id, token, _) = create(&reg, json!({"principal": "c", "scopes": ["models:read"]})).await;
    assert_eq!(status_with(&reg, &token).await.0, 200);
    let (s, b) = delete(&reg, &format!("/api/v1/tokens/{id}")).await;
    assert_eq!((s, b), (204, Value::Null));
    let (s, b) = status_with(&reg, &token).await;
    assert_eq!(s, 401, "{b}");
    assert!(b["detail"].as_str().unwrap().contains("revoked"), "{b}");
    let revoked_at = list_all(&reg, 50).await[0]["revoked_at"].clone();
    assert!(revoked_at.is_string());

    // Twice: 204 again, and the first revocation time stays.
    let (s, _) = delete(&reg, &format!("/api/v1/tokens/{id}")).await;
    assert_eq!(s, 204);
    assert_eq!(list_all(&reg, 50).await[0]["revoked_at"], revoked_at);

    // Unknown and malformed ids.
    let (s, b) = delete(&reg, "/api/v1/tokens/999999").await;
    assert_eq!(s, 404, "{b}");
    assert_eq!(b["type"], "urn:transam:problem:not-found");
    assert_eq!(b["field"], "id");
    assert!(b["detail"].as_str().unwrap().contains("999999"));
    let (s, b) = delete(&reg, "/api/v1/tokens/seven").await;
    assert_eq!(s, 400, "{b}");
    assert_eq!(b["field"], "path");

    // Only an admin revokes.
    let r = reg
        .send(Method::DELETE, "/api/v1/tokens/1", &reg.writer)
        .await;
    assert_eq!(r.status(), 403);
    assert_eq!(status_with(&reg, &reg.admin).await.0, 200);
}

#[tokio::test]
async fn a_token_revoked_by_another_process_is_refused_within_the_cache_ttl() {
    // What `transam-registry token revoke` does: the database only, no cache eviction.
    let ttl = Duration::from_millis(300);
    let reg = TestRegistry::start_with(|c| c.token_cache_ttl = ttl).await;
    let (id, token, _) = create(&reg, json!({"principal": "c", "scopes": ["models:read"]})).await;
    assert_eq!(status_with(&reg, &token).await.0, 200);
    tokens::revoke(
        &reg.server.state().db,
        &transam_registry::ownership::Actor::cli(),
        id,
    )
    .await
    .unwrap();
    // The entry was cached before the revocation, so after one TTL it is stale.
    tokio::time::sleep(ttl).await;
    let (s, b) = status_with(&reg, &token).await;
    assert_eq!(s, 401, "{b}");
    assert!(b["detail"].as_str().unwrap().contains("revoked"), "{b}");

    // That is the cache's doing: with an hour-long TTL the revoked token still passes,
    // and with none it is refused at once.
    let reg = TestRegistry::start_with(|c| c.token_cache_ttl = Duration::from_secs(3600)).await;
    let (id, token, _) = create(&reg, json!({"principal": "c", "scopes": ["models:read"]})).await;
    assert_eq!(status_with(&reg, &token).await.0, 200);
    tokens::revoke(
        &reg.server.state().db,
        &transam_registry::ownership::Actor::cli(),
        id,
    )
    .await
    .unwrap();
    assert_eq!(status_with(&reg, &token).await.0, 200);

    let reg = TestRegistry::start_with(|c| c.token_cache_ttl = Duration::ZERO).await;
    let (id, token, _) = create(&reg, json!({"principal": "c", "scopes": ["models:read"]})).await;
    assert_eq!(status_with(&reg, &token).await.0, 200);
    tokens::revoke(
        &reg.server.state().db,
        &transam_registry::ownership::Actor::cli(),
        id,
    )
    .await
    .unwrap();
    assert_eq!(status_with(&reg, &token).await.0, 401);
}

#[tokio::test]
async fn an_expired_token_is_refused_even_from_the_cache() {
    // A cache that would keep the entry for an hour: expiry is checked on every hit.
    let reg = TestRegistry::start_with(|c| c.token_cache_ttl = Duration::from_secs(3600)).await;
    let (_, token, created) = create(
        &reg,
        json!({"principal": "short", "scopes": ["models:read"], "expires_in_seconds": 3}),
    )
    .await;
    let expires = tokens::parse_rfc3339(created["expires_at"].as_str().unwrap()).unwrap();
    let (s, b) = status_with(&reg, &token).await;
    assert_eq!(s, 200, "a 3 s token refused at once: {b}");
    while now_millis() <= expires {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let (s, b) = status_with(&reg, &token).await;
    assert_eq!(s, 401, "{b}");
    assert_eq!(b["type"], "urn:transam:problem:unauthorized");
    assert!(b["detail"].as_str().unwrap().contains("expired"), "{b}");

    // One that expired before its first use (set in the database).
    let (id, token, _) = create(&reg, json!({"principal": "old", "scopes": ["models:read"]})).await;
    sqlx_set_expiry(&reg, id, now_millis() - 1000).await;
    let (s, b) = status_with(&reg, &token).await;
    assert_eq!(s, 401, "{b}");
    assert!(b["detail"].as_str().unwrap().contains("expired"), "{b}");
    assert_eq!(
        tokens::count_tokens(&reg.server.state().db).await.unwrap(),
        3,
        "the testkit's three tokens are the only valid ones"
    );
}

async fn sqlx_set_expiry(reg: &TestRegistry, id: i64, at: i64) {
    let done = sqlx::query("UPDATE tokens SET expires_at = $1 WHERE id = $2")
        .bind(at)
        .bind(id)
        .execute(&reg.server.state().db)
        .await
        .unwrap();
    assert_eq!(done.rows_affected(), 1, "token {id}");
}

#[tokio::test]
async fn bad_expiries_are_422_naming_the_field() {
    let reg = TestRegistry::start().await;
    let in_years = |y: i64| transam_registry::time::rfc3339(now_millis() + y * 366 * 86_400_000);
    for (body, field) in [
        (json!({"expires_in_seconds": 0}), "expires_in_seconds"),
        (json!({"expires_in_seconds": -60}), "expires_in_seconds"),
        (
            json!({"expires_in_seconds": 315_360_001}),
            "expires_in_seconds",
        ),
        (json!({"expires_at": "2020-01-01T00:00:00Z"}), "expires_at"),
        (
            json!({"expires_at": transam_registry::time::rfc3339(now_millis() - 1000)}),
            "expires_at",
        ),
        (json!({"expires_at": in_years(11)}), "expires_at"),
        (json!({"expires_at": "next tuesday"}), "expires_at"),
        (
            json!({"expires_in_seconds": 60, "expires_at": in_years(1)}),
            "expires_at",
        ),
    ] {
        let mut req = json!({"principal": "x", "scopes": ["models:read"]});
        req.as_object_mut()
            .unwrap()
            .extend(body.as_object().unwrap().clone());
        let (s, b) = reg
            .send_json(Method::POST, "/api/v1/tokens", &reg.admin, &req)
            .await;
        assert_eq!(s, 422, "{req}: {b}");
        assert_eq!(b["field"], field, "{req}: {b}");
        assert!(b["detail"].as_str().unwrap().contains(field), "{b}");
    }
    // A lifetime of the wrong type is the body's problem.
    let (s, b) = reg
        .post(
            "/api/v1/tokens",
            &reg.admin,
            &json!({"principal": "x", "scopes": ["models:read"], "expires_in_seconds": "30d"}),
        )
        .await;
    assert_eq!(s, 422, "{b}");
    assert_eq!(b["field"], "body");
    // None of them minted anything.
    assert_eq!(list_all(&reg, 50).await.len(), 3);
    // The longest allowed lifetime and a near absolute expiry are fine.
    create(
        &reg,
        json!({"principal": "decade", "scopes": ["runs:write"], "expires_in_seconds": 315_360_000}),
    )
    .await;
    create(
        &reg,
        json!({"principal": "soon", "scopes": ["metrics:read"], "expires_at": in_years(1)}),
    )
    .await;
}

fn cli(dir: &Path, args: &[&str]) -> (bool, String, String) {
    let out = Command::new(BIN)
        .args(args)
        .arg("--data")
        .arg(dir)
        .envs(transam_testkit::postgres::child_env(dir))
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

/// The lines of a table the CLI printed: `rows` of them, the header naming `columns`.
fn table<'a>(text: &'a str, columns: &[&str], rows: usize) -> Vec<&'a str> {
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), rows, "{text}");
    for column in columns {
        assert!(lines[0].contains(column), "{}", lines[0]);
    }
    lines
}

/// `token create --scope models:read --principal NAME` and `lifetime` (the expiry flags).
fn create_reader(dir: &Path, name: &str, lifetime: &[&str]) -> (bool, String, String) {
    let mut args = vec![
        "token",
        "create",
        "--scope",
        "models:read",
        "--principal",
        name,
    ];
    args.extend_from_slice(lifetime);
    cli(dir, &args)
}

#[test]
fn the_cli_creates_expiring_tokens_lists_and_revokes_them() {
    let dir = tempfile::tempdir().unwrap();
    let dir = dir.path();
    let (ok, month, err) = create_reader(dir, "cell-1", &["--expires-in", "30d"]);
    assert!(ok, "{err}");
    let month = month.trim().to_string();
    assert!(month.starts_with("tam_"));
    assert!(
        err.contains("token 1") && err.contains("expires 20"),
        "{err}"
    );
    let (ok, forever, err) = cli(
        dir,
        &["token", "create", "--scope", "admin", "--principal", "ops"],
    );
    assert!(ok, "{err}");
    assert!(err.contains("never expires"), "{err}");
    let forever = forever.trim().to_string();

    // No principal, or an empty one: refused naming --principal.
    let (ok, out, err) = cli(
        dir,
        &["token", "create", "--scope", "models:read", "--name", "x"],
    );
    assert!(
        !ok && out.is_empty() && err.contains("--principal"),
        "{err}"
    );
    let (ok, _, err) = create_reader(dir, "", &[]);
    assert!(!ok && err.contains("--principal"), "{err}");

    // Lifetimes that are not one: each refused with a message naming the flag.
    for bad in ["0", "0d", "-5d", "5x", "", "1.5h", "3651d", "d30"] {
        let (ok, out, err) = create_reader(dir, "x", &["--expires-in", bad]);
        assert!(!ok, "--expires-in {bad:?} was accepted: {out}");
        assert!(err.contains("--expires-in"), "{bad:?}: {err}");
        assert!(out.is_empty());
    }
    for (bad, why) in [
        ("2020-01-01T00:00:00Z", "not in the future"),
        ("yesterday", "RFC 3339"),
    ] {
        let (ok, _, err) = create_reader(dir, "x", &["--expires-at", bad]);
        assert!(!ok, "--expires-at {bad} was accepted");
        assert!(
            err.contains("--expires-at") && err.contains(why),
            "{bad}: {err}"
        );
    }
    let (ok, _, err) = create_reader(
        dir,
        "x",
        &["--expires-in", "1d", "--expires-at", "2099-01-01T00:00:00Z"],
    );
    assert!(!ok && err.contains("--expires-at"), "{err}");

    // The list: a header and a line a token, newest first, no secret.
    let (ok, list, err) = cli(dir, &["token", "list"]);
    assert!(ok, "{err}");
    let columns = [
        "ID",
        "NAME",
        "PRINCIPAL",
        "SCOPES",
        "CREATED",
        "LAST USED",
        "EXPIRES",
        "REVOKED",
    ];
    let lines = table(&list, &columns, 3);
    assert!(
        lines[1].starts_with("2 ") && lines[1].contains("\"ops\""),
        "{list}"
    );
    assert!(
        lines[2].starts_with("1 ") && lines[2].contains("models:read"),
        "{list}"
    );
    assert!(lines[2].contains("never"), "cell-1 was never used: {list}");
    for secret in [&month, &forever] {
        assert!(!list.contains(secret.as_str()));
        assert!(!list.contains(&hash_token(secret)));
    }

    // Revoke: once, again (harmless), an unknown id, not an id.
    let (ok, out, err) = cli(dir, &["token", "revoke", "1"]);
    assert!(ok && out.contains("token 1 revoked"), "{out}{err}");
    let (ok, out, err) = cli(dir, &["token", "revoke", "1"]);
    assert!(ok && out.contains("already revoked"), "{out}{err}");
    let (ok, _, err) = cli(dir, &["token", "revoke", "99"]);
    assert!(!ok && err.contains("no token has id 99"), "{err}");
    let (ok, _, _) = cli(dir, &["token", "revoke", "one"]);
    assert!(!ok);
    let (_, list, _) = cli(dir, &["token", "list"]);
    let line = list.lines().find(|l| l.starts_with("1 ")).unwrap();
    assert!(
        line.trim_end().ends_with('Z'),
        "revocation time shown: {line}"
    );

    // Every change is on the audit log: two mints and one revocation, newest first, by
    // the command line; the failed and the repeated ones left nothing.
    let (ok, audit, err) = cli(dir, &["audit"]);
    assert!(ok, "{err}");
    let columns = [
        "ID",
        "AT",
        "PRINCIPAL",
        "ACTION",
        "OBJECT",
        "OUTCOME",
        "REQUEST",
    ];
    let lines = table(&audit, &columns, 4);
    assert!(
        lines[1].contains("token.revoke") && lines[1].contains("token 1"),
        "{audit}"
    );
    assert!(
        lines[2].contains("token.create") && lines[2].contains("\"ops\""),
        "{audit}"
    );
    assert!(lines.iter().skip(1).all(|l| l.contains(" cli ")), "{audit}");
    let (ok, audit, _) = cli(dir, &["audit", "--action", "token.create", "--limit", "1"]);
    assert!(ok && audit.lines().count() == 2, "{audit}");
    let (ok, _, err) = cli(dir, &["audit", "--action", "token.burn"]);
    assert!(!ok && err.contains("--action"), "{err}");
}

/// The admin token through the CLI, as an operator mints it.
fn mint(dir: &Path) -> String {
    let (ok, token, err) = cli(
        dir,
        &["token", "create", "--scope", "admin", "--principal", "ops"],
    );
    assert!(ok, "{err}");
    token.trim().to_string()
}

#[test]
fn no_token_appears_in_any_log_line() {
    let dir = tempfile::tempdir().unwrap();
    let admin = mint(dir.path());
    let log_path = dir.path().join("server.log");
    let log = std::fs::File::create(&log_path).unwrap();
    let mut child = Command::new(BIN)
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--web-requires-token",
            "--data",
        ])
        .arg(dir.path())
        .envs(transam_testkit::postgres::child_env(dir.path()))
        .env("RUST_LOG", "trace")
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    let base = line
        .trim()
        .strip_prefix("listening on ")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .to_string();

    let http = reqwest::blocking::Client::new();
    let get = |path: &str| http.get(format!("{base}{path}"));
    let status = |r: reqwest::blocking::RequestBuilder| r.send().unwrap().status().as_u16();
    assert_eq!(status(get("/api/v1/models").bearer_auth(&admin)), 200);
    assert_eq!(
        status(get("/").header("cookie", format!("transam_token={admin}"))),
        200
    );
    assert_eq!(status(get("/metrics").bearer_auth(&admin)), 200);
    // A fresh token through the API: its answer carries it, the log must not.
    let created: Value = http
        .post(format!("{base}/api/v1/tokens"))
        .bearer_auth(&admin)
        .json(&json!({"principal": "cell", "scopes": ["runs:write"], "expires_in_seconds": 600}))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let cell = created["token"].as_str().unwrap().to_string();
    let id = created["id"].as_i64().unwrap();
    assert_eq!(status(get("/api/v1/models").bearer_auth(&cell)), 403);
    assert_eq!(
        status(get("/").header("cookie", format!("a=b; transam_token={cell}"))),
        403
    );
    assert_eq!(
        status(
            http.delete(format!("{base}/api/v1/tokens/{id}"))
                .bearer_auth(&admin)
        ),
        204
    );
    assert_eq!(status(get("/api/v1/runs").bearer_auth(&cell)), 401);
    // Unknown tokens and malformed headers that carry a secret.
    let bogus = "tam_bogusBOGUSbogusBOGUSbogusBOGUSbogusBOGUSbog";
    assert_eq!(status(get("/api/v1/models").bearer_auth(bogus)), 401);
    assert_eq!(
        status(get("/api/v1/models").header("authorization", format!("Token {admin}"))),
        401
    );
    assert_eq!(status(get("/no/such/route").bearer_auth(&admin)), 404);

    child.kill().unwrap();
    child.wait().unwrap();
    let mut logged = std::fs::read_to_string(&log_path).unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut rest).unwrap();
    logged.push_str(&line);
    logged.push_str(&rest);
    assert!(
        logged.contains("finished processing request"),
        "the trace layer logged nothing: {logged}"
    );
    for secret in [admin.as_str(), cell.as_str(), bogus] {
        let body = secret.strip_prefix("tam_").unwrap();
        assert!(
            !logged.contains(body),
            "a token appears in the log:\n{logged}"
        );
    }
}

#[tokio::test]
async fn every_scope_can_be_minted_including_metrics_read() {
    let reg = TestRegistry::start().await;
    for scope in Scope::ALL {
        let (_, token, b) = create(
            &reg,
            json!({"principal": scope.as_str(), "scopes": [scope.as_str()]}),
        )
        .await;
        assert_eq!(b["scopes"], json!([scope.as_str()]));
        assert_eq!(b["expires_at"], Value::Null);
        assert!(token.starts_with("tam_"));
    }
}
