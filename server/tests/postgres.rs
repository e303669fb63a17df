//! The registry on PostgreSQL specifically (the rest of the suite runs on it too with
//! `TRANSAM_TEST_DATABASE=postgres`): start-up errors that name `--database-url`, and the
//! invariants concurrent writers could break on a server with real concurrency (one model
//! per digest, distinct run ids, alias moves without deadlocks). These start the test
//! cluster whatever `TRANSAM_TEST_DATABASE` says.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::HashSet;
use std::process::Command;
use std::time::{Duration, Instant};

use common::model_bytes;
use serde_json::{Value, json};
use transam_registry::db::DatabaseUrl;
use transam_registry::{Config, StartError};
use transam_testkit::postgres;
use transam_testkit::registry::TestRegistry;
use transam_testkit::requests::{at_once, model_upload, run_body};

const BIN: &str = env!("CARGO_BIN_EXE_transam-registry");

async fn pg_registry() -> TestRegistry {
    let url = postgres::fresh_database().await;
    TestRegistry::start_with(move |c| c.database_url = Some(DatabaseUrl::parse(&url).unwrap()))
        .await
}

/// Uploads a small model (8 → 8, hidden 8, 2 members) from line-1: its digest.
async fn upload_small(reg: &TestRegistry, seed: u64, phi: f64) -> String {
    reg.upload_model(model_bytes(seed, phi, 8, &[8], 2), "cell=line-1")
        .await
}

/// Starting on `url`: the error, which must name `--database-url` and not the password.
async fn start_error(url: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let mut config = Config::new(dir.path());
    config.bind = "127.0.0.1:0".parse().unwrap();
    config.database_url = Some(DatabaseUrl::parse(url).unwrap());
    let started = Instant::now();
    let err = match transam_registry::spawn(config).await {
        Ok(_) => panic!("the registry started on {url}"),
        Err(e) => e,
    };
    assert!(matches!(err, StartError::Database { .. }), "{err:?}");
    assert!(started.elapsed() < Duration::from_secs(30));
    let msg = err.to_string();
    assert!(msg.contains("--database-url"), "{msg}");
    assert!(!msg.contains(postgres::PASSWORD), "{msg}");
    msg
}

#[tokio::test]
async fn start_up_refuses_an_unreachable_database_and_a_wrong_password() {
    // Nothing listens on a port just freed.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let msg = start_error(&format!("postgres://u:pw@127.0.0.1:{port}/db")).await;
    assert!(msg.contains(&format!("127.0.0.1:{port}")), "{msg}");

    let good = postgres::fresh_database().await;
    let bad = good.replace(postgres::PASSWORD, "not-the-password");
    let msg = start_error(&bad).await;
    assert!(msg.contains("password"), "{msg}");
}

#[test]
fn the_commands_refuse_other_schemes_and_pg_backups_before_starting() {
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let out = Command::new(BIN).args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(out.stdout.is_empty(), "{args:?}: {out:?}");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let data = dir.path().to_str().unwrap();
    for cmd in [
        vec!["serve", "--bind", "127.0.0.1:0"],
        vec!["migrate"],
        vec!["token", "list"],
    ] {
        let mut args = cmd.clone();
        args.extend([
            "--data",
            data,
            "--database-url",
            "mysql://root:hunter2@127.0.0.1/r",
        ]);
        let err = run(&args);
        assert!(
            err.contains("--database-url") && err.contains("unsupported database URL"),
            "{cmd:?}: {err}"
        );
        // Not echoed by the argument parser either.
        assert!(!err.contains("hunter2"), "{cmd:?}: {err}");
    }
    let pg = "postgres://u:secret@127.0.0.1:1/r";
    let err = run(&[
        "backup",
        "--data",
        data,
        "--database-url",
        pg,
        "--to",
        "/tmp/nope",
    ]);
    assert!(
        err.contains("pg_dump") && err.contains("--database-url") && !err.contains("secret"),
        "{err}"
    );
    assert!(!std::path::Path::new("/tmp/nope").exists());
}

#[test]
fn migrate_and_tokens_work_on_postgres_from_the_command_line() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let url = rt.block_on(postgres::fresh_database());
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().to_str().unwrap();
    let run = |args: &[&str]| {
        let out = Command::new(BIN)
            .args(args)
            .args(["--data", data, "--database-url", &url])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "{args:?}: {err}");
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    assert!(run(&["migrate"]).contains("up to date"));
    assert!(run(&["migrate"]).contains("up to date"));
    let token = run(&["token", "create", "--scope", "admin", "--principal", "ops"]);
    assert!(token.trim().starts_with("tam_"));
    let list = run(&["token", "list"]);
    assert!(list.contains("\"ops\""), "{list}");
    // Nothing of the database went to the data directory.
    assert!(!dir.path().join("registry.db").exists());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_uploads_of_the_same_bytes_make_one_model() {
    let reg = pg_registry().await;
    let bytes = model_bytes(3, 0.2, 8, &[8], 2);
    let url = reg.url("/api/v1/models?cell=line-1&tags=a,b");
    let mut statuses: Vec<u16> = at_once(8, |_| {
        model_upload(&reg.http, &url, &reg.writer, bytes.clone())
    })
    .await
    .into_iter()
    .map(|(s, _)| s)
    .collect();
    statuses.sort();
    assert_eq!(statuses[..7], [200; 7], "{statuses:?}");
    assert_eq!(statuses[7], 201, "{statuses:?}");
    let (s, page) = reg.get_json("/api/v1/models", &reg.cell).await;
    assert_eq!(s, 200);
    assert_eq!(page["models"].as_array().unwrap().len(), 1, "{page}");
    assert_eq!(page["models"][0]["tags"], json!(["a", "b"]));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_run_creation_gives_distinct_ids() {
    let reg = pg_registry().await;
    let digest = upload_small(&reg, 4, 0.1).await;
    let body = run_body("cell-7", 0.4, &[digest], "transam");
    let url = reg.url("/api/v1/runs");
    let ids: HashSet<i64> = at_once(16, |_| {
        reg.http.post(&url).bearer_auth(&reg.cell).json(&body)
    })
    .await
    .into_iter()
    .map(|(s, run)| {
        assert_eq!(s, 201, "{run}");
        run["id"].as_i64().unwrap()
    })
    .collect();
    assert_eq!(ids.len(), 16);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_alias_swaps_neither_deadlock_nor_split_an_alias() {
    let reg = pg_registry().await;
    let a = upload_small(&reg, 5, 0.1).await;
    let b = upload_small(&reg, 6, 0.2).await;
    let patch = |digest: String, aliases: Value| {
        let reg = &reg;
        async move {
            let body = json!({ "aliases": aliases });
            reg.send_json(
                reqwest::Method::PATCH,
                &format!("/api/v1/models/{digest}"),
                &reg.writer,
                &body,
            )
            .await
        }
    };
    for round in 0..10 {
        // Both models claim both aliases, in opposite orders, at once.
        let (x, y) = tokio::join!(
            patch(a.clone(), json!(["blue", "green"])),
            patch(b.clone(), json!(["green", "blue"])),
        );
        assert_eq!(x.0, 200, "round {round}: {}", x.1);
        assert_eq!(y.0, 200, "round {round}: {}", y.1);
        for alias in ["blue", "green"] {
            let (s, m) = reg
                .get_json(&format!("/api/v1/models/{alias}"), &reg.cell)
                .await;
            assert_eq!(s, 200, "{m}");
        }
        // Each alias names exactly one model.
        let (_, page) = reg.get_json("/api/v1/models", &reg.cell).await;
        let mut all: Vec<String> = page["models"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|m| m["aliases"].as_array().unwrap().clone())
            .map(|v| v.as_str().unwrap().to_string())
            .collect();
        all.sort();
        assert_eq!(all, ["blue", "green"], "round {round}: {page}");
    }
}

#[tokio::test]
async fn reads_survive_the_database_dropping_every_connection() {
    let url = postgres::fresh_database().await;
    let db = url.rsplit('/').next().unwrap().to_string();
    let reg = TestRegistry::start_with({
        let url = url.clone();
        move |c| c.database_url = Some(DatabaseUrl::parse(&url).unwrap())
    })
    .await;
    let digest = reg
        .upload_model(model_bytes(7, 0.3, 8, &[8], 2), "cell=line-1")
        .await;
    // What a PostgreSQL restart does to the pool: every session of the database ends.
    let admin = transam_registry::db::open(
        &DatabaseUrl::parse(&postgres::cluster().url("postgres")).unwrap(),
    )
    .await
    .unwrap();
    for _ in 0..3 {
        let ended = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = '{db}'"
        )))
        .fetch_all(&admin)
        .await
        .unwrap();
        assert!(!ended.is_empty());
        let (s, m) = reg
            .get_json(&format!("/api/v1/models/{digest}"), &reg.cell)
            .await;
        assert_eq!(s, 200, "{m}");
        let (s, page) = reg.get_json("/api/v1/models", &reg.cell).await;
        assert_eq!(s, 200, "{page}");
    }
    admin.close().await;
}
