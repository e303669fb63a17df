//! Crash safety with the real binary: SIGKILL the server in the middle of a slow upload,
//! restart it, and check that no partial model is visible, `tmp/` is clean, orphan blobs
//! are gone, and every stored blob matches its digest; SIGKILL it under concurrent
//! writers, and check that every write that survived has its audit record and no record
//! lacks its write.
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
    token_for(dir, "models:write,models:read", "line-1")
}

/// `token create --scope SCOPES --principal PRINCIPAL` in `dir`: the token.
fn token_for(dir: &Path, scopes: &str, principal: &str) -> String {
    let out = Command::new(BIN)
        .args([
            "token",
            "create",
            "--scope",
            scopes,
            "--principal",
            principal,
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
    try_request(addr, method, path, token, "application/octet-stream", body)
        .unwrap_or_else(|e| panic!("{method} {path}: {e}"))
}

/// [`request`] with a content type, or the I/O error (the server was killed).
fn try_request(
    addr: &str,
    method: &str,
    path: &str,
    token: &str,
    content_type: &str,
    body: &[u8],
) -> std::io::Result<(u16, Vec<u8>)> {
    let mut s = TcpStream::connect(addr)?;
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {token}\r\n\
         Content-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes())?;
    s.write_all(body)?;
    let mut resp = Vec::new();
    s.read_to_end(&mut resp)?;
    let broken = || std::io::Error::other("no complete response");
    let split = resp
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or_else(broken)?;
    let status = String::from_utf8_lossy(&resp[..split])
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(broken)?;
    Ok((status, resp[split + 4..].to_vec()))
}

/// GET `path` with `token`: the JSON answer.
fn get_json(addr: &str, path: &str, token: &str) -> serde_json::Value {
    let (status, body) = request(addr, "GET", path, token, b"");
    assert_eq!(status, 200, "{path}: {}", String::from_utf8_lossy(&body));
    serde_json::from_slice(&body).unwrap()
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
            "--principal",
            "x",
            "--data",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--scope"));
}

#[test]
fn sigkill_under_concurrent_writers_leaves_every_write_with_exactly_its_record() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path();
    let line = token(data);
    let cell = token_for(data, "models:read,runs:write", "cell-7");
    let admin = token_for(data, "admin", "ops");
    let (mut server, addr) = start(data);
    let (status, body) = request(
        &addr,
        "POST",
        "/api/v1/models?cell=line-1",
        &line,
        &model_bytes(1, 0.0, 8, &[16], 1),
    );
    assert_eq!(status, 201);
    let digest = serde_json::from_slice::<serde_json::Value>(&body).unwrap()["digest"].clone();
    let run = serde_json::json!({"target_cell": "cell-7", "instance": {"driver": "sim", "phi": 0.0},
        "sources": [digest], "method": "transam", "client_version": "t", "state_dim": 8});
    let (status, body) = try_request(
        &addr,
        "POST",
        "/api/v1/runs",
        &cell,
        "application/json",
        run.to_string().as_bytes(),
    )
    .unwrap();
    assert_eq!(status, 201, "{}", String::from_utf8_lossy(&body));
    let run_id = serde_json::from_slice::<serde_json::Value>(&body).unwrap()["id"]
        .as_i64()
        .unwrap();

    // Two uploaders (every third upload as another line's, refused), one cell reporting
    // episodes; all until the server dies under them.
    let dead = Arc::new(AtomicBool::new(false));
    let mut writers = Vec::new();
    for w in 0..2u64 {
        let (addr, line, dead) = (addr.clone(), line.clone(), Arc::clone(&dead));
        writers.push(std::thread::spawn(move || {
            let mut i = 0u64;
            while !dead.load(Ordering::SeqCst) {
                i += 1;
                let cell = if i.is_multiple_of(3) {
                    "line-2"
                } else {
                    "line-1"
                };
                let bytes = model_bytes(1000 * (w + 1) + i, 0.01 * i as f64, 8, &[16], 1);
                let path = format!("/api/v1/models?cell={cell}");
                if try_request(
                    &addr,
                    "POST",
                    &path,
                    &line,
                    "application/octet-stream",
                    &bytes,
                )
                .is_err()
                {
                    break;
                }
            }
        }));
    }
    {
        let (addr, cell, dead) = (addr.clone(), cell.clone(), Arc::clone(&dead));
        writers.push(std::thread::spawn(move || {
            let path = format!("/api/v1/runs/{run_id}/episodes");
            let mut index = 1;
            while !dead.load(Ordering::SeqCst) {
                let episode = serde_json::json!({"index": index, "return": 1.0, "success": false, "steps": 5});
                match try_request(&addr, "POST", &path, &cell, "application/json", episode.to_string().as_bytes()) {
                    Ok((201, _)) => index += 1,
                    Ok(_) => {}
                    Err(_) => break,
                }
            }
        }));
    }
    std::thread::sleep(Duration::from_millis(1500));
    server.kill().unwrap(); // SIGKILL, mid-write
    server.wait().unwrap();
    dead.store(true, Ordering::SeqCst);
    for w in writers {
        w.join().unwrap();
    }

    let (mut server, addr) = start(data);
    let mut models = Vec::new();
    let mut page = get_json(&addr, "/api/v1/models?limit=500", &admin);
    loop {
        models.extend(
            page["models"]
                .as_array()
                .unwrap()
                .iter()
                .map(|m| m["digest"].as_str().unwrap().to_string()),
        );
        match page["next_page_token"].as_str() {
            Some(t) => {
                page = get_json(
                    &addr,
                    &format!("/api/v1/models?limit=500&page_token={t}"),
                    &admin,
                )
            }
            None => break,
        }
    }
    let mut records = Vec::new();
    let mut page = get_json(&addr, "/api/v1/audit?limit=500", &admin);
    loop {
        records.extend(page["records"].as_array().unwrap().iter().cloned());
        match page["next_page_token"].as_str() {
            Some(t) => {
                page = get_json(
                    &addr,
                    &format!("/api/v1/audit?limit=500&page_token={t}"),
                    &admin,
                )
            }
            None => break,
        }
    }
    let mut uploaded: Vec<String> = records
        .iter()
        .filter(|r| r["action"] == "model.upload" && r["outcome"] == "ok")
        .map(|r| r["object"].as_str().unwrap().to_string())
        .collect();
    models.sort();
    uploaded.sort();
    assert!(models.len() > 3, "the writers wrote: {}", models.len());
    assert_eq!(models, uploaded, "each model has exactly its upload record");
    let episodes = get_json(&addr, &format!("/api/v1/runs/{run_id}"), &admin)["episodes"]
        .as_array()
        .unwrap()
        .len();
    let recorded = records
        .iter()
        .filter(|r| r["action"] == "run.episode" && r["outcome"] == "ok")
        .count();
    assert_eq!(episodes, recorded, "each episode has exactly its record");
    assert!(records.iter().any(|r| r["outcome"] == "refused"));
    server.kill().unwrap();
    server.wait().unwrap();
}
