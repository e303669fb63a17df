//! The S3 blob store against a real S3 server on loopback (moto, `transam_testkit::s3`):
//! round trip with Range and 304, the store failing mid-upload (503, no row, no object),
//! a download that misses the cache while the store is down (503; cached ones still 200),
//! the orphan sweep's grace, start-up errors, and two replicas on one bucket and one
//! database.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use common::model_bytes;
use sha2::{Digest, Sha256};
use transam_registry::auth::Scope;
use transam_registry::storage::BlobStoreSpec;
use transam_registry::{Config, StartError};
use transam_testkit::registry::{Server, TestRegistry};
use transam_testkit::requests::{assert_problem, assert_range, assert_serves, get_as, uploaded};
use transam_testkit::s3::{Moto, S3Bucket, spec};

/// A registry on `bucket`, without the download cache (every download reads the store).
async fn on_bucket(bucket: &S3Bucket) -> TestRegistry {
    let spec = bucket.spec();
    TestRegistry::start_with(move |c| {
        c.blob_store = Some(spec);
        c.blob_cache_bytes = 0;
    })
    .await
}

#[tokio::test]
async fn upload_and_download_on_s3_keep_etag_range_and_304() {
    let bucket = S3Bucket::new();
    let reg = on_bucket(&bucket).await;
    let model = model_bytes(1, 0.4, 8, &[32], 2);
    let digest = reg.upload_model(model.clone(), "cell=line-1").await;
    assert_eq!(digest, hex::encode(Sha256::digest(&model)));
    let s = digest.as_str();
    assert_eq!(
        bucket.keys("blobs/"),
        [format!("reg/blobs/sha256/{}/{}", &s[..2], &s[2..])]
    );
    assert!(bucket.keys("tmp/").is_empty(), "{:?}", bucket.keys("tmp/"));

    let path = format!("/api/v1/models/{digest}/download");
    let r = reg.get(&path, &reg.cell).await;
    assert_eq!(r.headers()["etag"], format!("\"{digest}\"").as_str());
    assert_serves(r, &model).await;
    let r = reg
        .http
        .get(reg.url(&path))
        .bearer_auth(&reg.cell)
        .header("range", "bytes=10-19")
        .send()
        .await
        .unwrap();
    assert_range(r, 10, 19, &model).await;
    let r = reg
        .http
        .get(reg.url(&path))
        .bearer_auth(&reg.cell)
        .header("if-none-match", format!("\"{digest}\""))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 304);

    // The same bytes again: the same version, still one object.
    assert_eq!(reg.upload(model, "cell=line-1").await.status(), 200);
    assert_eq!(bucket.keys("blobs/").len(), 1);

    let (status, health) = reg.get_json("/health", "").await;
    assert_eq!(status, 200, "{health}");
    assert_eq!(health["database"]["status"], "ok");
    assert_eq!(health["blob_store"]["status"], "ok");
    assert_eq!(
        health["blob_store"]["name"],
        format!("s3://{}/reg", bucket.bucket)
    );
}

#[tokio::test]
async fn a_store_cut_mid_upload_is_503_with_no_row_and_no_object() {
    let bucket = S3Bucket::new();
    let reg = on_bucket(&bucket).await;
    let model = model_bytes(2, 0.1, 8, &[256, 256], 3);
    let head = format!(
        "POST /api/v1/models?cell=line-1 HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {}\r\n\
         Content-Type: application/octet-stream\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        reg.writer,
        model.len()
    );
    let addr = reg.server.addr();
    let half = model.len() / 2;
    let (first, rest) = (model[..half].to_vec(), model[half..].to_vec());
    let mut s = TcpStream::connect(addr).unwrap();
    s.write_all(head.as_bytes()).unwrap();
    s.write_all(&first).unwrap();
    // The upload has begun (its multipart upload created); now the store goes away.
    tokio::time::sleep(Duration::from_millis(300)).await;
    bucket.proxy.cut();
    let answer = tokio::task::spawn_blocking(move || {
        s.write_all(&rest).unwrap();
        let mut out = String::new();
        s.read_to_string(&mut out).unwrap();
        out
    })
    .await
    .unwrap();
    assert!(answer.starts_with("HTTP/1.1 503"), "{answer}");
    assert!(answer.contains("application/problem+json"), "{answer}");
    assert!(answer.contains("blob-store-unavailable"), "{answer}");
    assert!(answer.contains(&bucket.bucket), "names the store: {answer}");

    // /health names the store while it is unreachable.
    let (status, problem) = reg.get_json("/health", "").await;
    assert_eq!(status, 503, "{problem}");
    assert_eq!(problem["field"], "blob_store");
    assert!(
        problem["detail"].as_str().unwrap().contains("s3://"),
        "{problem}"
    );

    bucket.proxy.restore();
    let (_, page) = reg.get_json("/api/v1/models", &reg.cell).await;
    assert_eq!(page["models"].as_array().unwrap().len(), 0, "{page}");
    assert!(bucket.keys("").is_empty(), "{:?}", bucket.keys(""));
    assert_eq!(reg.get_json("/health", "").await.0, 200);
    // And the store works again.
    reg.upload_model(model, "cell=line-1").await;
}

#[tokio::test]
async fn a_download_that_misses_the_cache_while_the_store_is_down_is_503() {
    let bucket = S3Bucket::new();
    let spec = bucket.spec();
    let reg = TestRegistry::start_with(move |c| c.blob_store = Some(spec)).await;
    let cached = model_bytes(3, 0.2, 8, &[64], 2);
    let streamed = model_bytes(4, 0.3, 8, &[64], 2);
    let a = reg.upload_model(cached.clone(), "cell=line-1").await;
    let b = reg.upload_model(streamed.clone(), "cell=line-1").await;
    let reg = &reg;
    let download = |digest: &str| {
        let path = format!("/api/v1/models/{digest}/download");
        async move { reg.get(&path, &reg.cell).await }
    };
    // Streamed from the store on the miss, and cached as it passed.
    assert_serves(download(&a).await, &cached).await;
    let cache = &reg.server.state().blob_cache;
    assert!(cache.contains(&transam_registry::storage::Sha256Hex::parse(&a).unwrap()));

    bucket.proxy.cut();
    let r = download(&a).await;
    assert_eq!(r.status(), 200, "a cached blob needs no store");
    assert_eq!(r.bytes().await.unwrap().as_ref(), cached.as_slice());
    let problem = assert_problem(download(&b).await, 503, "blob-store-unavailable").await;
    assert!(
        problem["detail"].as_str().unwrap().contains(&bucket.bucket),
        "{problem}"
    );

    bucket.proxy.restore();
    assert_serves(download(&b).await, &streamed).await;
}

#[tokio::test]
async fn the_sweep_removes_only_orphans_older_than_the_grace() {
    let bucket = S3Bucket::new();
    let moto = Moto::shared();
    let reg = TestRegistry::start_with({
        let spec = bucket.spec();
        move |c| {
            c.blob_store = Some(spec);
            c.blob_sweep_grace = Duration::from_secs(2);
        }
    })
    .await;
    let kept = reg
        .upload_model(model_bytes(3, 0.2, 8, &[16], 1), "cell=line-1")
        .await;
    let orphan = |n: u8| {
        let d = hex::encode(Sha256::digest([n]));
        format!("reg/blobs/sha256/{}/{}", &d[..2], &d[2..])
    };
    moto.put(&bucket.bucket, &orphan(1), b"old orphan");
    moto.put(
        &bucket.bucket,
        "reg/tmp/upload-1-0.part",
        b"stale temp upload",
    );
    tokio::time::sleep(Duration::from_millis(2500)).await;
    moto.put(&bucket.bucket, &orphan(2), b"fresh orphan");
    moto.put(
        &bucket.bucket,
        "reg/tmp/upload-2-0.part",
        b"upload in progress",
    );

    let state = reg.server.state();
    transam_registry::sweep(&state.db, &state.blobs)
        .await
        .unwrap();
    let mut left = bucket.keys("");
    left.sort();
    let mut expected = vec![
        orphan(2),
        format!("reg/blobs/sha256/{}/{}", &kept[..2], &kept[2..]),
        "reg/tmp/upload-2-0.part".to_string(),
    ];
    expected.sort();
    assert_eq!(left, expected);
}

/// The start-up error of a registry on `store`, which must not have started.
async fn start_error(store: BlobStoreSpec) -> (String, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let mut config = Config::new(dir.path());
    config.bind = "127.0.0.1:0".parse().unwrap();
    config.blob_store = Some(store);
    let e = match transam_registry::spawn(config).await {
        Ok(_) => panic!("the registry started"),
        Err(e) => e,
    };
    assert!(matches!(e, StartError::BlobStore(_)), "{e:?}");
    // Checked before anything else: not even the database was created.
    assert!(!dir.path().join("registry.db").exists());
    (e.to_string(), dir)
}

#[tokio::test]
async fn start_up_errors_name_the_blob_store() {
    let moto = Moto::shared();
    let endpoint = format!("http://{}", moto.addr());

    let (e, _d) = start_error(spec("no-such-bucket", "reg", &endpoint, "test", "test")).await;
    assert!(e.contains("--blob-store s3://no-such-bucket/reg"), "{e}");
    assert!(e.contains("NoSuchBucket") || e.contains("not found"), "{e}");

    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let nowhere = format!("http://127.0.0.1:{port}");
    let (e, _d) = start_error(spec("models", "reg", &nowhere, "test", "test")).await;
    assert!(e.contains("--blob-store s3://models/reg"), "{e}");

    let strict = Moto::with_auth();
    let strict_endpoint = format!("http://{}", strict.addr());
    let (e, _d) = start_error(spec(
        "models",
        "reg",
        &strict_endpoint,
        "AKIAWRONG",
        "wrong",
    ))
    .await;
    assert!(e.contains("--blob-store s3://models/reg"), "{e}");
    assert!(
        e.contains("403") || e.contains("InvalidAccessKeyId") || e.contains("Forbidden"),
        "{e}"
    );
}

#[test]
fn the_binary_refuses_an_unknown_scheme_and_a_backup_of_s3() {
    let bin = env!("CARGO_BIN_EXE_transam-registry");
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(bin)
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--blob-store",
            "gs://models/x",
        ])
        .arg("--data")
        .arg(dir.path())
        .output()
        .unwrap();
    let err = transam_testkit::process::failed(&out);
    assert!(err.contains("--blob-store"), "{err}");
    assert!(err.contains("unknown scheme \"gs\""), "{err}");

    let out = std::process::Command::new(bin)
        .args(["backup", "--blob-store", "s3://models/reg", "--to"])
        .arg(dir.path().join("backup"))
        .arg("--data")
        .arg(dir.path())
        .output()
        .unwrap();
    let err = transam_testkit::process::failed(&out);
    assert!(
        err.contains("--blob-store s3://models/reg") && err.contains("backup"),
        "{err}"
    );
}

#[tokio::test]
async fn two_replicas_on_one_bucket_and_one_database() {
    let bucket = S3Bucket::new();
    let dir = tempfile::tempdir().unwrap();
    let tweak = |c: &mut Config| {
        c.blob_store = Some(bucket.spec());
        c.blob_cache_bytes = 0;
    };
    let a = Server::start(dir.path(), tweak).await;
    let b = Server::start(dir.path(), tweak).await;
    let writer = a.token("line-1", &[Scope::ModelsWrite]).await;
    let reader = a.token("cell-7", &[Scope::ModelsRead]).await;
    let http = reqwest::Client::new();
    let model = model_bytes(4, 0.7, 8, &[32], 2);
    let models = format!("{}/api/v1/models?cell=line-1", a.base_url());
    let digest = uploaded(&http, models, &writer, model.clone()).await;
    let download = format!("{}/api/v1/models/{digest}/download", b.base_url());
    assert_serves(get_as(&http, download, &reader).await, &model).await;
}
