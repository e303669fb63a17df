//! Hostile and broken clients (issue 15, item 5), over real sockets: a body that stalls or
//! never ends is cut with 408 and leaves no temp file, a dropped upload leaves none either,
//! slow headers and idle keep-alive connections are closed at the header timeout while
//! normal requests go on, a client over its rate gets 429 with `Retry-After` (and keeps
//! getting it) without touching anyone else's, and uploads beyond the cap get 503.
//!
//! Bounds are small here (1–2 s) so the file runs in seconds; every time check is a lower
//! bound the server cannot beat (tokio timers never fire early) or a generous upper one.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use common::model_bytes;
use reqwest::Method;
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use transam_registry::limits::RateLimit;
use transam_testkit::registry::TestRegistry;

/// Far more than any bound below; reaching it means the server never acted.
const PATIENCE: Duration = Duration::from_secs(30);

fn model(seed: u64) -> Vec<u8> {
    model_bytes(seed, 0.1, 4, &[8], 2)
}

/// Opens a connection and sends the head of an upload announcing `content_length` bytes.
async fn upload_head(addr: SocketAddr, token: &str, content_length: usize) -> TcpStream {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let head = format!(
        "POST /api/v1/models?cell=line-1 HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {token}\r\n\
         Content-Type: application/octet-stream\r\nContent-Length: {content_length}\r\n\r\n"
    );
    s.write_all(head.as_bytes()).await.unwrap();
    s
}

/// A response read to the end of the connection: status, head, body.
struct RawResponse {
    status: u16,
    head: String,
    body: Vec<u8>,
}

impl RawResponse {
    fn header(&self, name: &str) -> Option<String> {
        self.head.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.eq_ignore_ascii_case(name).then(|| v.trim().to_string())
        })
    }

    fn problem(&self) -> Value {
        assert_eq!(
            self.header("content-type").as_deref(),
            Some("application/problem+json")
        );
        serde_json::from_slice(&self.body).unwrap()
    }
}

/// Reads until the server closes the connection (panics after [`PATIENCE`]).
async fn read_until_closed(s: &mut TcpStream) -> RawResponse {
    let mut buf = Vec::new();
    tokio::time::timeout(PATIENCE, s.read_to_end(&mut buf))
        .await
        .expect("the server closed the connection")
        .unwrap();
    let split = buf.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8_lossy(&buf[..split]).into_owned();
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    RawResponse {
        status,
        head,
        body: buf[split + 4..].to_vec(),
    }
}

/// Waits (at most [`PATIENCE`]) until `tmp/` holds `n` files.
async fn wait_for_temp_files(reg: &TestRegistry, n: usize) {
    let start = Instant::now();
    while reg.stored_files().1 != n {
        assert!(
            start.elapsed() < PATIENCE,
            "tmp/ holds {} files, expected {n}",
            reg.stored_files().1
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn still_serves(reg: &TestRegistry, seed: u64) {
    let (status, _) = reg.get_json("/health", "").await;
    assert_eq!(status, 200);
    assert_eq!(reg.upload(model(seed), "cell=line-1").await.status(), 201);
}

#[tokio::test]
async fn a_stalled_upload_body_gets_408_and_leaves_no_temp_file() {
    let idle = Duration::from_secs(1);
    let reg = TestRegistry::start_with(|c| {
        c.limits.body_idle_timeout = Some(idle);
        c.limits.body_timeout = None;
    })
    .await;
    let bytes = model(1);
    // Announce the whole file, send a tenth of it, then stall. (Every instant a bound is
    // measured from is taken before the event that starts the server's clock.)
    let mut s = upload_head(reg.server.addr(), &reg.writer, bytes.len()).await;
    let sent = Instant::now();
    s.write_all(&bytes[..bytes.len() / 10]).await.unwrap();
    wait_for_temp_files(&reg, 1).await;
    let res = read_until_closed(&mut s).await;
    assert!(sent.elapsed() >= idle, "cut before the idle timeout");
    assert_eq!(res.status, 408, "{}", res.head);
    assert_eq!(res.header("connection").as_deref(), Some("close"));
    let p = res.problem();
    assert_eq!(p["type"], "urn:transam:problem:request-timeout");
    assert_eq!(p["field"], "body");
    assert!(p["detail"].as_str().unwrap().contains("1 s"), "{p}");
    wait_for_temp_files(&reg, 0).await;
    assert_eq!(reg.stored_files(), (0, 0));
    still_serves(&reg, 2).await;
}

#[tokio::test]
async fn a_body_that_trickles_for_ever_is_cut_at_the_body_deadline() {
    let total = Duration::from_secs(2);
    let reg = TestRegistry::start_with(|c| {
        c.limits.body_idle_timeout = Some(Duration::from_secs(5));
        c.limits.body_timeout = Some(total);
    })
    .await;
    let bytes = model(3);
    let start = Instant::now();
    let mut s = upload_head(reg.server.addr(), &reg.writer, bytes.len()).await;
    // One byte every 100 ms: never idle for long, never finished in time.
    let mut response = Vec::new();
    for b in &bytes {
        if s.write_all(&[*b]).await.is_err() {
            break;
        }
        let mut buf = [0u8; 4096];
        match tokio::time::timeout(Duration::from_millis(100), s.read(&mut buf)).await {
            Err(_) => continue,
            Ok(Ok(0)) | Ok(Err(_)) => break,
            Ok(Ok(n)) => {
                response.extend_from_slice(&buf[..n]);
                break;
            }
        }
    }
    assert!(start.elapsed() >= total, "cut before the deadline");
    assert!(
        start.elapsed() < PATIENCE,
        "the trickle was not cut ({} bytes sent in {:?})",
        bytes.len(),
        start.elapsed()
    );
    let head = String::from_utf8_lossy(&response).into_owned();
    assert!(head.starts_with("HTTP/1.1 408"), "{head:?}");
    wait_for_temp_files(&reg, 0).await;
    still_serves(&reg, 4).await;
}

#[tokio::test]
async fn an_upload_whose_client_goes_away_leaves_no_temp_file() {
    let reg = TestRegistry::start().await;
    let bytes = model(5);
    let mut s = upload_head(reg.server.addr(), &reg.writer, bytes.len()).await;
    s.write_all(&bytes[..bytes.len() / 2]).await.unwrap();
    wait_for_temp_files(&reg, 1).await;
    drop(s);
    wait_for_temp_files(&reg, 0).await;
    assert_eq!(reg.stored_files(), (0, 0));
    still_serves(&reg, 6).await;
}

/// Sends `head` one byte per `pace` until the server closes; returns when it did, or None
/// if the whole head went out first.
async fn send_slowly(addr: SocketAddr, head: &[u8], pace: Duration) -> Option<Instant> {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let mut buf = [0u8; 1024];
    for b in head {
        if s.write_all(&[*b]).await.is_err() {
            return Some(Instant::now());
        }
        match tokio::time::timeout(pace, s.read(&mut buf)).await {
            Err(_) => {}
            // Closed (EOF or reset), or an error response before the close.
            Ok(Ok(0) | Err(_)) => return Some(Instant::now()),
            Ok(Ok(_)) => {
                let mut rest = Vec::new();
                let _ = tokio::time::timeout(PATIENCE, s.read_to_end(&mut rest)).await;
                return Some(Instant::now());
            }
        }
    }
    None
}

#[tokio::test]
async fn slow_headers_are_cut_at_the_header_timeout_while_others_are_served() {
    let header_timeout = Duration::from_secs(2);
    let reg = TestRegistry::start_with(|c| c.limits.header_timeout = Some(header_timeout)).await;
    let addr = reg.server.addr();
    // 40 bytes at one a second would take 40 s; the server must cut each at ~2 s.
    let head = b"GET /health HTTP/1.1\r\nHost: x\r\nX-Slow: aaaaaaaaa\r\n\r\n";
    let start = Instant::now();
    let slow: Vec<_> = (0..20)
        .map(|_| tokio::spawn(send_slowly(addr, head, Duration::from_secs(1))))
        .collect();
    // Meanwhile normal clients are served, on new connections and on a kept-alive one.
    for _ in 0..10 {
        let (status, body) = reg.get_json("/health", "").await;
        assert_eq!((status, body["status"].as_str()), (200, Some("ok")));
        let fresh = reqwest::Client::new();
        let r = fresh.get(reg.url("/health")).send().await.unwrap();
        assert_eq!(r.status(), 200);
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    for task in slow {
        let closed = task
            .await
            .unwrap()
            .expect("a slow client sent its whole head");
        let after = closed - start;
        assert!(after >= header_timeout, "closed after {after:?}");
        assert!(after < PATIENCE, "closed after {after:?}");
    }
    still_serves(&reg, 7).await;
}

#[tokio::test]
async fn idle_and_silent_connections_are_closed_at_the_header_timeout() {
    let header_timeout = Duration::from_secs(1);
    let reg = TestRegistry::start_with(|c| c.limits.header_timeout = Some(header_timeout)).await;
    let addr = reg.server.addr();

    // A silent connection.
    let opened = Instant::now();
    let silent = TcpStream::connect(addr).await.unwrap();

    // A keep-alive connection after one answered request.
    let mut kept = TcpStream::connect(addr).await.unwrap();
    let asked = Instant::now();
    kept.write_all(b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 1024];
    while !(got.windows(4).any(|w| w == b"\r\n\r\n") && got.ends_with(b"}")) {
        let n = tokio::time::timeout(PATIENCE, kept.read(&mut buf))
            .await
            .unwrap()
            .unwrap();
        assert!(n > 0, "closed before answering");
        got.extend_from_slice(&buf[..n]);
    }
    assert!(String::from_utf8_lossy(&got).starts_with("HTTP/1.1 200"));

    for (mut s, since) in [(silent, opened), (kept, asked)] {
        let mut rest = Vec::new();
        tokio::time::timeout(PATIENCE, s.read_to_end(&mut rest))
            .await
            .expect("the server closed the connection")
            .unwrap();
        assert!(since.elapsed() >= header_timeout, "{:?}", since.elapsed());
        assert!(
            rest.is_empty() || rest.starts_with(b"HTTP/1.1 408"),
            "{:?}",
            String::from_utf8_lossy(&rest)
        );
    }
    still_serves(&reg, 8).await;
}

async fn status_and_retry_after(reg: &TestRegistry, token: &str) -> (u16, Option<u64>, Value) {
    let r = reg.send(Method::GET, "/api/v1/models", token).await;
    let status = r.status().as_u16();
    let retry = r
        .headers()
        .get("retry-after")
        .map(|v| v.to_str().unwrap().parse().unwrap());
    (status, retry, r.json().await.unwrap_or(Value::Null))
}

#[tokio::test]
async fn a_client_over_its_rate_gets_429_with_retry_after_and_others_do_not() {
    // Three at once, then one every 1000 s: nothing refills while the test runs.
    let burst = 3;
    let reg = TestRegistry::start_with(|c| {
        c.limits.rate_limit = Some(RateLimit::new(0.001, burst).unwrap());
    })
    .await;
    for _ in 0..burst {
        assert_eq!(status_and_retry_after(&reg, &reg.writer).await.0, 200);
    }
    // It keeps getting 429 for as long as it keeps sending.
    for _ in 0..10 {
        let (status, retry, p) = status_and_retry_after(&reg, &reg.writer).await;
        assert_eq!(status, 429, "{p}");
        let retry = retry.expect("Retry-After");
        assert!((1..=1000).contains(&retry), "Retry-After: {retry}");
        assert_eq!(p["type"], "urn:transam:problem:rate-limited");
        let detail = p["detail"].as_str().unwrap();
        assert!(
            detail.contains("this token") && detail.contains("bursts of 3"),
            "{detail}"
        );
        assert!(!detail.contains(&reg.writer), "the token is never echoed");
    }
    // Another token has its own bucket.
    for _ in 0..burst {
        assert_eq!(status_and_retry_after(&reg, &reg.cell).await.0, 200);
    }
    // Without a valid token a request counts against its address: fresh random tokens
    // share one bucket, so they cannot dodge the limit.
    for i in 0..burst {
        let (status, _, _) = status_and_retry_after(&reg, &format!("tam_bogus{i}")).await;
        assert_eq!(status, 401);
    }
    let (status, retry, p) = status_and_retry_after(&reg, "tam_bogus-fresh").await;
    assert_eq!(status, 429, "{p}");
    assert!(retry.is_some());
    assert!(
        p["detail"].as_str().unwrap().contains("client address"),
        "{p}"
    );
    // ...and that bucket is not the tokens': the admin, from the same address, is served.
    assert_eq!(status_and_retry_after(&reg, &reg.admin).await.0, 200);
}

#[tokio::test]
async fn uploads_beyond_the_cap_get_503_with_retry_after() {
    let reg = TestRegistry::start_with(|c| c.limits.max_concurrent_uploads = 1).await;
    let first = model(9);
    let mut s = upload_head(reg.server.addr(), &reg.writer, first.len()).await;
    s.write_all(&first[..first.len() / 2]).await.unwrap();
    // The first upload holds the one slot once its temp file exists.
    wait_for_temp_files(&reg, 1).await;

    let r = reg.upload(model(10), "cell=line-1").await;
    assert_eq!(r.status(), 503);
    assert_eq!(r.headers()["retry-after"], "1");
    let p: Value = r.json().await.unwrap();
    assert_eq!(p["type"], "urn:transam:problem:too-many-uploads");
    assert!(p["detail"].as_str().unwrap().contains('1'), "{p}");
    // Everything else is served meanwhile.
    let (status, _) = reg.get_json("/api/v1/models", &reg.writer).await;
    assert_eq!(status, 200);

    // The first finishes; its slot frees, and the refused upload goes through on retry.
    s.write_all(&first[first.len() / 2..]).await.unwrap();
    let mut buf = vec![0u8; 64];
    let n = tokio::time::timeout(PATIENCE, s.read(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert!(buf[..n].starts_with(b"HTTP/1.1 201"), "{:?}", &buf[..n]);
    drop(s);
    assert_eq!(reg.upload(model(10), "cell=line-1").await.status(), 201);
    assert_eq!(reg.stored_files(), (2, 0));
}

#[tokio::test]
async fn the_document_names_every_refusal_of_the_limits() {
    let reg = TestRegistry::start().await;
    let (status, doc) = reg.get_json("/api/v1/openapi.json", "").await;
    assert_eq!(status, 200);
    let mut operations = 0;
    for (path, item) in doc["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            operations += 1;
            let responses = &op["responses"];
            let r429 = &responses["429"];
            assert!(
                r429["content"].get("application/problem+json").is_some(),
                "{method} {path}"
            );
            assert!(
                r429["headers"].get("Retry-After").is_some(),
                "{method} {path}"
            );
            assert_eq!(
                responses.get("408").is_some(),
                op.get("requestBody").is_some(),
                "{method} {path}: 408 exactly where there is a body"
            );
            let upload = path == "/api/v1/models" && method == "post";
            // Every operation has a 503 (its database or blob store down); the upload
            // cap's also says when to retry.
            assert!(responses.get("503").is_some(), "{method} {path}");
            if upload {
                assert!(responses["503"]["headers"].get("Retry-After").is_some());
            }
        }
    }
    assert!(operations > 10);
}

#[test]
fn the_bounds_are_flags_with_env_vars_and_bad_values_are_refused() {
    const BIN: &str = env!("CARGO_BIN_EXE_transam-registry");
    let help = std::process::Command::new(BIN)
        .args(["serve", "--help"])
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&help.stdout).into_owned();
    for (flag, env) in [
        ("--header-timeout-secs", "TRANSAM_HEADER_TIMEOUT_SECS"),
        ("--body-idle-timeout-secs", "TRANSAM_BODY_IDLE_TIMEOUT_SECS"),
        ("--body-timeout-secs", "TRANSAM_BODY_TIMEOUT_SECS"),
        ("--max-concurrent-uploads", "TRANSAM_MAX_CONCURRENT_UPLOADS"),
        ("--rate-limit-per-sec", "TRANSAM_RATE_LIMIT_PER_SEC"),
        ("--rate-limit-burst", "TRANSAM_RATE_LIMIT_BURST"),
    ] {
        assert!(
            help.contains(flag) && help.contains(env),
            "{flag} / {env}:\n{help}"
        );
    }
    let dir = tempfile::tempdir().unwrap();
    for (var, value) in [
        ("TRANSAM_RATE_LIMIT_PER_SEC", "-5"),
        ("TRANSAM_RATE_LIMIT_PER_SEC", "NaN"),
        ("TRANSAM_RATE_LIMIT_BURST", "0"),
    ] {
        let out = std::process::Command::new(BIN)
            .args(["serve", "--bind", "127.0.0.1:0", "--data"])
            .arg(dir.path())
            .env(var, value)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{var}={value} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--rate-limit"), "{var}={value}: {err}");
    }
}
