//! Crash safety with the real binary: SIGKILL the server in the middle of a slow upload,
//! restart it, and check that no partial model is visible, `tmp/` is clean, orphan blobs
//! are gone, and every stored blob matches its digest.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::model_bytes;
use sha2::{Digest, Sha256};

const BIN: &str = env!("CARGO_BIN_EXE_transam-registry");

fn start(dir: &Path) -> (Child, String) {
    let mut child = Command::new(BIN)
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--blob-sweep-grace-secs",
            "0",
            "--data",
        ])
        .arg(dir)
        .envs(transam_testkit::postgres::child_env(dir))
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix("listening on http://")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .to_string();
    (child, addr)
}

fn token(dir: &Path) -> String {
    let out = Command::new(BIN)
        .args([
            "token",
            "create",
            "--scope",
            "models:write,models:read",
            "--name",
            "line-1",
            "--data",
        ])
        .arg(dir)
        .envs(transam_testkit::postgres::child_env(dir))
        .output()
        .unwrap();
    transam_testkit::process::ok(&out).trim().to_string()
}

/// One HTTP/1.1 request over a fresh socket; returns (status, body).
fn request(addr: &str, method: &str, path: &str, token: &str, body: &[u8]) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {token}\r\n\
         Content-Type: application/octet-stream\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).unwrap();
    s.write_all(body).unwrap();
    let mut resp = Vec::new();
    s.read_to_end(&mut resp).unwrap();
    let split = resp.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let status = String::from_utf8_lossy(&resp[..split])
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    (status, resp[split + 4..].to_vec())
}

fn files_in(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.extend(files_in(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

#[test]
fn sigkill_mid_upload_leaves_no_partial_model() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path();
    let token = token(data);
    let (mut server, addr) = start(data);

    let small: Vec<Vec<u8>> = (0..2)
        .map(|i| model_bytes(i, 0.3 * i as f64, 8, &[16], 1))
        .collect();
    for m in &small {
        assert_eq!(
            request(&addr, "POST", "/api/v1/models?cell=line-1", &token, m).0,
            201
        );
    }

    // A large upload, sent slowly: half the body, then the server dies.
    let big = model_bytes(7, 0.9, 8, &[512, 512], 3);
    let big_digest = hex::encode(Sha256::digest(&big));
    let mut s = TcpStream::connect(&addr).unwrap();
    let head = format!(
        "POST /api/v1/models?cell=line-1 HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {token}\r\n\
         Content-Type: application/octet-stream\r\nContent-Length: {}\r\n\r\n",
        big.len()
    );
    s.write_all(head.as_bytes()).unwrap();
    let half = big.len() / 2;
    for chunk in big[..half].chunks(64 * 1024) {
        s.write_all(chunk).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    // Wait until the server has streamed part of it into tmp/.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let partial: u64 = files_in(&data.join("tmp"))
            .iter()
            .map(|p| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0))
            .sum();
        if partial > 0 {
            break;
        }
        assert!(Instant::now() < deadline, "the upload never reached tmp/");
        std::thread::sleep(Duration::from_millis(20));
    }
    server.kill().unwrap(); // SIGKILL
    server.wait().unwrap();
    drop(s);
    assert!(
        !files_in(&data.join("tmp")).is_empty(),
        "a partial temp file should be left by the crash"
    );

    // Also leave an orphan blob, as a crash between rename and INSERT would.
    let orphan = model_bytes(8, -0.9, 8, &[16], 1);
    let od = hex::encode(Sha256::digest(&orphan));
    let fan = data.join("blobs/sha256").join(&od[..2]);
    std::fs::create_dir_all(&fan).unwrap();
    std::fs::write(fan.join(&od[2..]), &orphan).unwrap();

    let (mut server, addr) = start(data);
    assert!(
        files_in(&data.join("tmp")).is_empty(),
        "tmp/ was not cleaned on start-up"
    );
    let blobs = files_in(&data.join("blobs"));
    assert_eq!(blobs.len(), 2, "{blobs:?}");
    for p in &blobs {
        let name = format!(
            "{}{}",
            p.parent().unwrap().file_name().unwrap().to_string_lossy(),
            p.file_name().unwrap().to_string_lossy()
        );
        assert_eq!(
            hex::encode(Sha256::digest(std::fs::read(p).unwrap())),
            name,
            "blob {p:?} is corrupt"
        );
    }
    let (status, _) = request(
        &addr,
        "GET",
        &format!("/api/v1/models/{big_digest}"),
        &token,
        b"",
    );
    assert_eq!(status, 404);
    let (status, _) = request(&addr, "GET", &format!("/api/v1/models/{od}"), &token, b"");
    assert_eq!(status, 404);
    let (status, body) = request(&addr, "GET", "/api/v1/models", &token, b"");
    assert_eq!(status, 200);
    let page: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(page["models"].as_array().unwrap().len(), 2);
    // The interrupted upload can be retried in full.
    assert_eq!(
        request(&addr, "POST", "/api/v1/models?cell=line-1", &token, &big).0,
        201
    );
    let (status, body) = request(
        &addr,
        "GET",
        &format!("/api/v1/models/{big_digest}/download"),
        &token,
        b"",
    );
    assert_eq!(status, 200);
    assert_eq!(body, big);
    server.kill().unwrap();
    server.wait().unwrap();
}

#[test]
fn migrate_and_token_cli() {
    if transam_testkit::postgres::skip("checks the SQLite file registry.db in the data directory") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(BIN)
        .args(["migrate", "--data"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(dir.path().join("registry.db").exists());
    let t = token(dir.path());
    assert!(t.starts_with("tam_"));
    // The database holds only the hash.
    let db = std::fs::read(dir.path().join("registry.db")).unwrap();
    let wal = std::fs::read(dir.path().join("registry.db-wal")).unwrap_or_default();
    for bytes in [&db, &wal] {
        assert!(
            !bytes.windows(t.len()).any(|w| w == t.as_bytes()),
            "the token itself was stored"
        );
    }
    let out = Command::new(BIN)
        .args([
            "token",
            "create",
            "--scope",
            "models:delete",
            "--name",
            "x",
            "--data",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--scope"));
}
