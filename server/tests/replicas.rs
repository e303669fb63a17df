//! Two registry replicas sharing a real PostgreSQL (the testkit's throw-away cluster) and
//! a real S3 server (moto), each with a data directory of its own, as the compose file's
//! `scale` profile runs them: upload on A and download on B, the same bytes uploaded to
//! both at once, runs created on both at once, and replica A — the real binary — killed
//! halfway through an upload. (The database restarted under a replica is
//! `server/tests/database_restart.rs`: it stops this process's whole cluster.)
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::io::Write;
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::model_bytes;
use serde_json::Value;
use transam_registry::Config;
use transam_registry::auth::Scope;
use transam_registry::db::DatabaseUrl;
use transam_testkit::postgres;
use transam_testkit::registry::Server;
use transam_testkit::requests::{
    assert_range, assert_serves, at_once, get_as, get_json_as, model_upload, run_body, uploaded,
};
use transam_testkit::s3::S3Bucket;

/// The shared stores of a replica set: a fresh database and a fresh bucket.
struct Stores {
    dir: tempfile::TempDir,
    database_url: String,
    bucket: S3Bucket,
}

impl Stores {
    async fn new() -> Stores {
        let dir = tempfile::tempdir().unwrap();
        let database_url = postgres::fresh_database().await;
        Stores {
            dir,
            database_url,
            bucket: S3Bucket::new(),
        }
    }

    /// An in-process replica named `name` (its own data directory) on these stores.
    async fn replica(&self, name: &str) -> Server {
        let url = DatabaseUrl::parse(&self.database_url).unwrap();
        let spec = self.bucket.spec();
        Server::start(&self.dir.path().join(name), move |c: &mut Config| {
            c.database_url = Some(url);
            c.blob_store = Some(spec);
        })
        .await
    }
}

fn digest_of(answer: &Value) -> String {
    answer["digest"].as_str().unwrap().to_string()
}

/// `{base}/api/v1/models?cell=line-1`: where the tests upload, on replica `base`.
fn models_on(base: &str) -> String {
    format!("{base}/api/v1/models?cell=line-1")
}

#[tokio::test]
async fn upload_on_a_download_on_b_and_the_same_bytes_on_both_at_once_give_one_model() {
    let stores = Stores::new().await;
    let (a, b) = (stores.replica("a").await, stores.replica("b").await);
    let writer = a.token("line-1", &[Scope::ModelsWrite]).await;
    let reader = b.token("cell-7", &[Scope::ModelsRead]).await;
    let http = reqwest::Client::new();

    // Upload on A, download on B: the bytes, the ETag and a Range.
    let model = model_bytes(11, 0.3, 8, &[64, 64], 3);
    let digest = uploaded(&http, models_on(&a.base_url()), &writer, model.clone()).await;
    let url = format!("{}/api/v1/models/{digest}/download", b.base_url());
    let r = get_as(&http, &url, &reader).await;
    assert_eq!(r.headers()["etag"], format!("\"{digest}\"").as_str());
    assert_serves(r, &model).await;
    let r = http
        .get(&url)
        .bearer_auth(&reader)
        .header("range", "bytes=10-19")
        .send()
        .await
        .unwrap();
    assert_range(r, 10, 19, &model).await;

    // The same new bytes, four times on each replica at once: one model, one object.
    let same = model_bytes(12, -0.4, 8, &[64, 64], 3);
    let bases = [a.base_url(), b.base_url()];
    let answers = at_once(8, |i| {
        model_upload(&http, models_on(&bases[i % 2]), &writer, same.clone())
    })
    .await;
    let mut statuses = Vec::new();
    let mut digests = std::collections::HashSet::new();
    for (status, answer) in answers {
        statuses.push(status);
        digests.insert(digest_of(&answer));
    }
    statuses.sort_unstable();
    assert_eq!(statuses, [200, 200, 200, 200, 200, 200, 200, 201]);
    assert_eq!(digests.len(), 1, "{digests:?}");
    let page = get_json_as(&http, format!("{}/api/v1/models", a.base_url()), &reader).await;
    assert_eq!(page["models"].as_array().unwrap().len(), 2, "{page}");
    assert_eq!(stores.bucket.keys("blobs/").len(), 2);
    assert!(stores.bucket.keys("tmp/").is_empty());
}

#[tokio::test]
async fn runs_created_on_both_replicas_at_once_get_distinct_ids() {
    let stores = Stores::new().await;
    let (a, b) = (stores.replica("a").await, stores.replica("b").await);
    let cell = a
        .token("cell-7", &[Scope::RunsWrite, Scope::ModelsRead])
        .await;
    let http = reqwest::Client::new();
    let bases = [a.base_url(), b.base_url()];
    let answers = at_once(16, |i| {
        let body = run_body("cell-7", 0.1 * i as f64, &[], "scratch");
        let runs = format!("{}/api/v1/runs", bases[i % 2]);
        http.post(runs).bearer_auth(&cell).json(&body)
    })
    .await;
    let mut ids = Vec::new();
    for (status, run) in answers {
        assert_eq!(status, 201, "{run}");
        ids.push(run["id"].as_i64().unwrap());
    }
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), 16, "{ids:?}");
}

/// Kills the child when dropped (a failing assertion must not leave a server running).
struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[tokio::test]
async fn a_replica_killed_halfway_through_an_upload_leaves_no_row_no_object_and_b_serves() {
    let stores = Stores::new().await;
    let b = stores.replica("b").await;
    let writer = b.token("line-1", &[Scope::ModelsWrite]).await;
    let reader = b.token("cell-7", &[Scope::ModelsRead]).await;
    let http = reqwest::Client::new();
    let kept = model_bytes(21, 0.2, 8, &[64], 2);
    let kept_digest = uploaded(&http, models_on(&b.base_url()), &writer, kept.clone()).await;

    // Replica A: the real binary, configured as a deployment would be (environment).
    let data_a = stores.dir.path().join("a");
    let endpoint = stores.bucket.proxy.endpoint();
    let mut child = Child(
        Command::new(env!("CARGO_BIN_EXE_transam-registry"))
            .args(["serve", "--bind", "127.0.0.1:0", "--data"])
            .arg(&data_a)
            .env("TRANSAM_DATABASE_URL", &stores.database_url)
            .env(
                "TRANSAM_BLOB_STORE",
                format!("s3://{}/reg", stores.bucket.bucket),
            )
            .env("AWS_ENDPOINT_URL", &endpoint)
            .env("AWS_ALLOW_HTTP", "true")
            .env("AWS_REGION", "us-east-1")
            .env("AWS_ACCESS_KEY_ID", "test")
            .env("AWS_SECRET_ACCESS_KEY", "test")
            .env("AWS_VIRTUAL_HOSTED_STYLE_REQUEST", "false")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.0.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let addr = line.trim().strip_prefix("listening on http://").unwrap();

    // ~13 MB: more than two 5 MiB parts, so the multipart upload is under way when A dies.
    let big = model_bytes(22, -0.2, 8, &[800, 800], 5);
    assert!(big.len() > 11 << 20, "{}", big.len());
    let head = format!(
        "POST /api/v1/models?cell=line-1 HTTP/1.1\r\nHost: a\r\nAuthorization: Bearer {writer}\r\n\
         Content-Type: application/octet-stream\r\nContent-Length: {}\r\n\r\n",
        big.len()
    );
    let mut s = TcpStream::connect(addr).unwrap();
    s.write_all(head.as_bytes()).unwrap();
    s.write_all(&big[..big.len() * 3 / 4]).unwrap();
    s.flush().unwrap();
    // Time for A to hash and send parts of it to the store, then SIGKILL.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    child.0.kill().unwrap();
    child.0.wait().unwrap();
    drop(s);

    // No row: B does not know the digest; no object: nothing under blobs/ but the kept
    // model's, nothing under tmp/ (an unfinished multipart upload is no object).
    let big_digest = transam_registry::storage::Sha256Hex::of(&big);
    let r = get_as(
        &http,
        format!("{}/api/v1/models/{}", b.base_url(), big_digest.as_str()),
        &reader,
    )
    .await;
    assert_eq!(r.status(), 404);
    let blobs = stores.bucket.keys("blobs/");
    assert_eq!(blobs.len(), 1, "{blobs:?}");
    // Keys are blobs/sha256/ab/cdef…: the digest split after its first two digits.
    assert!(blobs[0].ends_with(&kept_digest[2..]), "{blobs:?}");
    assert!(
        stores.bucket.keys("tmp/").is_empty(),
        "{:?}",
        stores.bucket.keys("tmp/")
    );

    // B still serves the kept model, and the retried upload succeeds on B.
    let download = format!("{}/api/v1/models/{kept_digest}/download", b.base_url());
    assert_serves(get_as(&http, download, &reader).await, &kept).await;
    let digest = uploaded(&http, models_on(&b.base_url()), &writer, big).await;
    assert_eq!(digest, big_digest.as_str());
}
