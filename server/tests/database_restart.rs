//! PostgreSQL restarted under a serving replica (a file of its own: it stops this test
//! process's whole cluster; the blobs are on S3, as in the scale-out deployment). While
//! the database is down, replica B keeps serving the
//! downloads it has cached (a cached blob is a registered model's, and the token is in
//! its cache), answers metadata reads and writes with 503 `database-unavailable`, and
//! `/health` names the database; once it is back, B serves and accepts writes again
//! without a restart of its own.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::time::Duration;

use common::model_bytes;
use serde_json::Value;
use transam_registry::auth::Scope;
use transam_registry::db::DatabaseUrl;
use transam_testkit::postgres;
use transam_testkit::registry::Server;
use transam_testkit::s3::S3Bucket;

#[tokio::test]
async fn the_database_restarted_while_b_serves_reads_from_its_cache() {
    let dir = tempfile::tempdir().unwrap();
    let database_url = postgres::fresh_database().await;
    let bucket = S3Bucket::new();
    let url = DatabaseUrl::parse(&database_url).unwrap();
    let spec = bucket.spec();
    let b = Server::start(&dir.path().join("b"), move |c| {
        c.database_url = Some(url);
        c.blob_store = Some(spec);
        // Long enough that the outage below stays within it on a slow machine: the
        // cached tokens are what let B authenticate without its database.
        c.token_cache_ttl = Duration::from_secs(120);
    })
    .await;
    let writer = b.token("line-1", &[Scope::ModelsWrite]).await;
    let reader = b.token("cell-7", &[Scope::ModelsRead]).await;
    let http = reqwest::Client::new();
    let get = |url: String, token: &str| http.get(url).bearer_auth(token.to_string()).send();
    let post_model = |base: String, bytes: Vec<u8>| {
        http.post(format!("{base}/api/v1/models?cell=line-1"))
            .bearer_auth(&writer)
            .header("content-type", "application/octet-stream")
            .body(bytes)
            .send()
    };

    let model = model_bytes(31, 0.5, 8, &[64, 64], 3);
    let r = post_model(b.base_url(), model.clone()).await.unwrap();
    assert_eq!(r.status(), 201);
    let digest = r.json::<Value>().await.unwrap()["digest"]
        .as_str()
        .unwrap()
        .to_string();
    let download = format!("{}/api/v1/models/{digest}/download", b.base_url());
    // B's first download reads the store and fills its cache (and its token cache). The
    // cache is filled as the body streams, so the body must be read to its end before the
    // database stops (a status-only read raced with the fill: 503 instead of 200).
    let r = get(download.clone(), &reader).await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.bytes().await.unwrap().as_ref(), model.as_slice());

    postgres::cluster().stop();

    // Cached: served without the database, bytes intact.
    let r = get(download.clone(), &reader).await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.bytes().await.unwrap().as_ref(), model.as_slice());
    // A read that needs the database: retried, then a 503 problem naming it.
    let r = get(format!("{}/api/v1/models/{digest}", b.base_url()), &reader)
        .await
        .unwrap();
    assert_eq!(r.status(), 503);
    let problem: Value = r.json().await.unwrap();
    assert!(
        problem["type"]
            .as_str()
            .unwrap()
            .ends_with("database-unavailable"),
        "{problem}"
    );
    // A write: refused with the same problem, and no row appears later.
    let other = model_bytes(32, -0.5, 8, &[64, 64], 3);
    let r = post_model(b.base_url(), other.clone()).await.unwrap();
    assert_eq!(r.status(), 503);
    let r = http
        .get(format!("{}/health", b.base_url()))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 503);
    let problem: Value = r.json().await.unwrap();
    assert_eq!(problem["field"], "database", "{problem}");

    postgres::cluster().start_again();

    // Back: B reads metadata and accepts the write it refused, with no restart of its own.
    let r = get(format!("{}/api/v1/models/{digest}", b.base_url()), &reader)
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let r = http
        .get(format!("{}/health", b.base_url()))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let page: Value = get(format!("{}/api/v1/models", b.base_url()), &reader)
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(
        page["models"].as_array().unwrap().len(),
        1,
        "the refused write left a row: {page}"
    );
    let r = post_model(b.base_url(), other).await.unwrap();
    assert_eq!(r.status(), 201);
}
