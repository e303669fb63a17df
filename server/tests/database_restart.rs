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
use transam_testkit::requests::{
    assert_problem, assert_serves, get_as, get_json_as, upload_to, uploaded,
};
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
    let models = format!("{}/api/v1/models?cell=line-1", b.base_url());
    let metadata = |digest: &str| format!("{}/api/v1/models/{digest}", b.base_url());
    let health = || http.get(format!("{}/health", b.base_url())).send();

    let model = model_bytes(31, 0.5, 8, &[64, 64], 3);
    let digest = uploaded(&http, &models, &writer, model.clone()).await;
    let download = format!("{}/api/v1/models/{digest}/download", b.base_url());
    // B's first download reads the store and fills its cache (and its token cache). The
    // cache is filled as the body streams, so the body must be read to its end before the
    // database stops (a status-only read raced with the fill: 503 instead of 200).
    assert_serves(get_as(&http, &download, &reader).await, &model).await;

    postgres::cluster().stop();

    // Cached: served without the database, bytes intact.
    assert_serves(get_as(&http, &download, &reader).await, &model).await;
    // A read that needs the database: retried, then a 503 problem naming it.
    let r = get_as(&http, metadata(&digest), &reader).await;
    assert_problem(r, 503, "database-unavailable").await;
    // A write: refused with the same problem, and no row appears later.
    let other = model_bytes(32, -0.5, 8, &[64, 64], 3);
    let (status, answer) = upload_to(&http, &models, &writer, other.clone()).await;
    assert_eq!(status, 503, "{answer}");
    let r = health().await.unwrap();
    assert_eq!(r.status(), 503);
    let problem: Value = r.json().await.unwrap();
    assert_eq!(problem["field"], "database", "{problem}");

    postgres::cluster().start_again();

    // Back: B reads metadata and accepts the write it refused, with no restart of its own.
    let r = get_as(&http, metadata(&digest), &reader).await;
    assert_eq!(r.status(), 200);
    assert_eq!(health().await.unwrap().status(), 200);
    let page = get_json_as(&http, format!("{}/api/v1/models", b.base_url()), &reader).await;
    assert_eq!(
        page["models"].as_array().unwrap().len(),
        1,
        "the refused write left a row: {page}"
    );
    uploaded(&http, &models, &writer, other).await;
}
