//! `transam-registry backup` and `restore` with the real binary: a backup taken while
//! models are uploaded and runs reported restores into a registry whose every model
//! downloads with its digest verified and whose every run is the source's; bad targets and
//! damaged backups are refused with a message naming the flag.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use common::model_bytes;
use reqwest::Method;
use serde_json::{Value, json};
use sha2::{Digest, Sha256};
use transam_registry::backup::{BackupError, Manifest};
use transam_testkit::registry::{Server, TestRegistry};
use transam_testkit::requests::{episode, model_upload, run_body};

const BIN: &str = env!("CARGO_BIN_EXE_transam-registry");

/// Runs the binary: (success, stderr).
fn registry(args: &[&str]) -> (bool, String) {
    let out = Command::new(BIN)
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `backup --data DATA --to OUT` in a blocking task; panics with stderr on failure.
async fn backup(data: &Path, out: &Path) -> Manifest {
    let (data, out) = (data.to_path_buf(), out.to_path_buf());
    tokio::task::spawn_blocking(move || {
        let (ok, err) = registry(&["backup", "--data", path(&data), "--to", path(&out)]);
        assert!(ok, "backup failed: {err}");
        let text = std::fs::read_to_string(out.join("manifest.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    })
    .await
    .unwrap()
}

fn restore(from: &Path, data: &Path) {
    let (ok, err) = registry(&["restore", "--from", path(from), "--data", path(data)]);
    assert!(ok, "restore failed: {err}");
}

/// Every page of `GET path` (a listing with `key` items) from `base`.
async fn all_pages(
    http: &reqwest::Client,
    base: &str,
    path: &str,
    key: &str,
    token: &str,
) -> Vec<Value> {
    let mut out = Vec::new();
    let mut token_q = String::new();
    loop {
        let sep = if path.contains('?') { '&' } else { '?' };
        let page = get(http, format!("{base}{path}{sep}limit=500{token_q}"), token).await;
        out.extend(page[key].as_array().unwrap().iter().cloned());
        match page["next_page_token"].as_str() {
            Some(t) => token_q = format!("&page_token={t}"),
            None => return out,
        }
    }
}

async fn get(http: &reqwest::Client, url: String, token: &str) -> Value {
    let r = http.get(url).bearer_auth(token).send().await.unwrap();
    assert_eq!(r.status(), 200);
    r.json().await.unwrap()
}

/// Checks a restored registry at `restored` against the source one: every model it lists
/// (yanked included) is exactly the manifest's blobs, has the source's record, and
/// downloads with its digest verified; every run equals the source's (`exact`), or — for
/// a backup taken while runs were still being reported — is a state the source's run went
/// through: the same run with a prefix of its episodes, and equal once completed.
/// Returns the number of runs.
async fn check_restored(
    reg: &TestRegistry,
    restored: &str,
    manifest: &Manifest,
    exact: bool,
) -> usize {
    let (http, source, token) = (&reg.http, reg.server.base_url(), &reg.cell);
    let models = all_pages(
        http,
        restored,
        "/api/v1/models?include_yanked=true",
        "models",
        token,
    )
    .await;
    let listed: BTreeSet<String> = models
        .iter()
        .map(|m| m["digest"].as_str().unwrap().to_string())
        .collect();
    let in_manifest: BTreeSet<String> = manifest.blobs.iter().map(|b| b.digest.clone()).collect();
    assert_eq!(listed, in_manifest);
    assert_eq!(manifest.counts["models"], models.len() as u64);
    for m in &models {
        let digest = m["digest"].as_str().unwrap();
        let original = get(http, format!("{source}/api/v1/models/{digest}"), token).await;
        assert_eq!(m, &original, "model {digest}");
        let r = http
            .get(format!("{restored}/api/v1/models/{digest}/download"))
            .bearer_auth(token)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        let bytes = r.bytes().await.unwrap();
        assert_eq!(hex::encode(Sha256::digest(&bytes)), digest);
        assert_eq!(bytes.len() as u64, m["size_bytes"].as_u64().unwrap());
    }
    let runs = all_pages(http, restored, "/api/v1/runs", "runs", token).await;
    assert_eq!(manifest.counts["runs"], runs.len() as u64);
    for run in &runs {
        let id = run["id"].as_i64().unwrap();
        let here = get(http, format!("{restored}/api/v1/runs/{id}"), token).await;
        let there = get(http, format!("{source}/api/v1/runs/{id}"), token).await;
        if exact || here["status"] == "completed" {
            assert_eq!(here, there, "run {id}");
            continue;
        }
        // Taken mid-report: the source's run as it was then.
        let n = here["episodes"].as_array().unwrap().len();
        let mut then = there.clone();
        then["episodes"] = Value::Array(there["episodes"].as_array().unwrap()[..n].to_vec());
        for (k, v) in [
            ("status", json!("running")),
            ("completed_at", Value::Null),
            ("theta_agg", Value::Null),
            ("row_labels", Value::Null),
            ("success_up_to", Value::Null),
        ] {
            then[k] = v;
        }
        then["first_success"] = here["first_success"].clone();
        assert_eq!(
            here, then,
            "run {id} is a state the source's run went through"
        );
        let first = here["episodes"]
            .as_array()
            .unwrap()
            .iter()
            .position(|e| e["success"] == true)
            .map(|i| i as u64 + 1);
        assert_eq!(here["first_success"].as_u64(), first);
    }
    runs.len()
}

/// Creates a run over `sources` for the cell's own target `cell-7`, appends four episodes
/// and completes it.
async fn report_run(reg: &TestRegistry, sources: &[String]) {
    let id = reg
        .create_run(&run_body("cell-7", 0.1, sources, "transam"))
        .await;
    let episodes: Vec<Value> = (1..=4u32)
        .map(|e| episode(e, -10.0 + f64::from(e), e >= 3, 50))
        .collect();
    reg.add_episodes(id, &episodes).await;
    let theta: Vec<Vec<f64>> = (0..sources.len() + 1)
        .map(|r| vec![0.1 * r as f64; 8])
        .collect();
    let labels: Vec<String> = (0..sources.len()).map(|i| format!("s{i}")).collect();
    let mut labels: Vec<&str> = labels.iter().map(String::as_str).collect();
    labels.push("aux");
    reg.complete_run(id, &json!(theta), &labels).await;
}

/// Uploads `n` models from `cell`: their digests.
async fn upload_models(reg: &TestRegistry, n: u64, phi_step: f64, cell: &str) -> Vec<String> {
    let mut digests = Vec::new();
    for i in 0..n {
        let bytes = model_bytes(i, phi_step * i as f64, 8, &[16], 1);
        digests.push(reg.upload_model(bytes, &format!("cell={cell}")).await);
    }
    digests
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn backup_while_writing_restores_every_model_and_run() {
    if transam_testkit::postgres::skip(
        "backup/restore snapshot the SQLite file (pg_dump on PostgreSQL)",
    ) {
        return;
    }
    let reg = Arc::new(TestRegistry::start().await);
    // Before the writers: three models, one yanked, and a completed run over two.
    let seeded = upload_models(&reg, 3, 0.2, "line-1").await;
    let (s, _) = reg
        .send_json(
            Method::PUT,
            &format!("/api/v1/models/{}/yank", seeded[2]),
            &reg.writer,
            &json!({"reason": "bad batch"}),
        )
        .await;
    assert_eq!(s, 200);
    report_run(&reg, &seeded[..2]).await;

    // Writers: three upload models and two report runs, until the backup has finished
    // (and at least a few of each), so the snapshot is taken while they write.
    let stop = Arc::new(AtomicBool::new(false));
    let uploaded = Arc::new(AtomicUsize::new(0));
    let mut writers = Vec::new();
    for w in 0..3u64 {
        let (http, url, token) = (
            reg.http.clone(),
            reg.url("/api/v1/models?cell=line-1"),
            reg.writer.clone(),
        );
        let (stop, uploaded) = (Arc::clone(&stop), Arc::clone(&uploaded));
        writers.push(tokio::spawn(async move {
            for i in 0..200u64 {
                if i >= 3 && stop.load(Ordering::SeqCst) {
                    break;
                }
                let bytes = model_bytes(100 + w * 1000 + i, 0.01 * i as f64, 8, &[32, 32], 2);
                let r = model_upload(&http, &url, &token, bytes).send().await;
                assert_eq!(r.unwrap().status(), 201);
                uploaded.fetch_add(1, Ordering::SeqCst);
            }
        }));
    }
    for w in 0..2usize {
        let (reg, stop, sources) = (Arc::clone(&reg), Arc::clone(&stop), seeded.clone());
        writers.push(tokio::spawn(async move {
            for i in 0..200usize {
                if i >= 2 && stop.load(Ordering::SeqCst) {
                    break;
                }
                report_run(&reg, &sources[..1 + (w + i) % 3]).await;
            }
        }));
    }
    while uploaded.load(Ordering::SeqCst) < 3 {
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    let work = tempfile::tempdir().unwrap();
    let during = work.path().join("during");
    let manifest = backup(reg.dir.path(), &during).await;
    stop.store(true, Ordering::SeqCst);
    for w in writers {
        w.await.unwrap();
    }

    // The manifest agrees with the backup's files.
    assert_eq!(manifest.format, "transam-registry-backup");
    assert_eq!(
        manifest.database.schema_version,
        transam_registry::db::latest_schema_version()
    );
    assert!(manifest.counts["models"] >= 6, "{:?}", manifest.counts);
    assert_eq!(manifest.counts["model_yanks"], 1);
    assert_eq!(manifest.counts["tokens"], 3);
    for b in &manifest.blobs {
        let file = during
            .join("blobs/sha256")
            .join(&b.digest[..2])
            .join(&b.digest[2..]);
        let bytes = std::fs::read(&file).unwrap();
        assert_eq!(hex::encode(Sha256::digest(&bytes)), b.digest);
    }
    assert!(
        !during.join("registry.db-wal").exists(),
        "one self-contained database file"
    );

    // Restored into a fresh directory and served: every model and run is intact, the
    // yank is kept, and the source's tokens work.
    let restored_dir = work.path().join("restored");
    restore(&during, &restored_dir);
    let mut restored = Server::start(&restored_dir, |_| {}).await;
    let runs = check_restored(&reg, &restored.base_url(), &manifest, false).await;
    assert!(runs >= 1);
    let y = get(
        &reg.http,
        format!("{}/api/v1/models/{}/yank", restored.base_url(), seeded[2]),
        &reg.cell,
    )
    .await;
    assert_eq!(y["yanked"]["reason"], "bad batch");
    assert_eq!(y["events"].as_array().unwrap().len(), 1);
    restored.stop().await;

    // Once the writers are done, a second backup is the source exactly.
    let after = work.path().join("after");
    let manifest = backup(reg.dir.path(), &after).await;
    let total = 3 + uploaded.load(Ordering::SeqCst);
    assert_eq!(manifest.blobs.len(), total);
    let again = work.path().join("restored-after");
    restore(&after, &again);
    let mut restored = Server::start(&again, |_| {}).await;
    let runs = check_restored(&reg, &restored.base_url(), &manifest, true).await;
    let (_, source_runs) = reg.get_json("/api/v1/runs?limit=500", &reg.cell).await;
    assert_eq!(runs, source_runs["runs"].as_array().unwrap().len());
    // The audit log comes along, record for record.
    let audit = |base: String| {
        let (http, admin) = (&reg.http, &reg.admin);
        async move { all_pages(http, &base, "/api/v1/audit", "records", admin).await }
    };
    let (here, there) = (
        audit(restored.base_url()).await,
        audit(reg.server.base_url()).await,
    );
    assert_eq!(here, there);
    assert_eq!(manifest.counts["audit_log"], there.len() as u64);
    assert!(there.iter().any(|r| r["action"] == "model.yank"));
    restored.stop().await;
}

/// A directory this process cannot create anything in: a read-only directory, or — when
/// permissions do not bind us (root) — a path in sysfs, where nobody can create one.
fn unwritable_target(base: &Path) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let ro = base.join("read-only");
    std::fs::create_dir(&ro).unwrap();
    std::fs::set_permissions(&ro, std::fs::Permissions::from_mode(0o555)).unwrap();
    if std::fs::write(ro.join("probe"), b"x").is_err() {
        return ro.join("backup");
    }
    PathBuf::from("/sys/fs/transam-backup-test")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_targets_and_damaged_backups_are_refused_naming_the_flag() {
    if transam_testkit::postgres::skip(
        "backup/restore snapshot the SQLite file (pg_dump on PostgreSQL)",
    ) {
        return;
    }
    let reg = TestRegistry::start().await;
    let digests = upload_models(&reg, 2, 0.1, "line-1").await;
    let data = path(reg.dir.path()).to_string();
    let work = tempfile::tempdir().unwrap();
    let w = work.path();

    // Backup targets: one that exists (even empty), one that cannot be written.
    let exists = w.join("exists");
    std::fs::create_dir(&exists).unwrap();
    let (ok, err) = registry(&["backup", "--data", &data, "--to", path(&exists)]);
    assert!(
        !ok && err.contains("--to") && err.contains("already exists"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_dir(&exists).unwrap().count(),
        0,
        "left as it was"
    );
    let ro = unwritable_target(w);
    let (ok, err) = registry(&["backup", "--data", &data, "--to", path(&ro)]);
    assert!(
        !ok && err.contains("--to") && err.contains("cannot write"),
        "{err}"
    );
    assert!(!ro.exists());
    // A data directory without a registry.
    let (ok, err) = registry(&["backup", "--data", path(w), "--to", path(&w.join("x"))]);
    assert!(
        !ok && err.contains("--data") && err.contains("registry.db"),
        "{err}"
    );
    assert!(!w.join("x").exists());

    let good = w.join("good");
    let manifest = backup(reg.dir.path(), &good).await;
    assert_eq!(manifest.blobs.len(), 2);

    // Restoring into a non-empty data directory needs --force, which replaces the
    // registry there and leaves everything else alone.
    let busy = w.join("busy");
    std::fs::create_dir_all(busy.join("blobs")).unwrap();
    std::fs::write(busy.join("registry.db"), b"an old registry").unwrap();
    std::fs::write(busy.join("notes.txt"), b"keep me").unwrap();
    let (ok, err) = registry(&["restore", "--from", path(&good), "--data", path(&busy)]);
    assert!(
        !ok && err.contains("--data") && err.contains("not empty") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(busy.join("registry.db")).unwrap(),
        b"an old registry"
    );
    let (ok, err) = registry(&[
        "restore",
        "--from",
        path(&good),
        "--data",
        path(&busy),
        "--force",
    ]);
    assert!(ok, "{err}");
    assert_eq!(std::fs::read(busy.join("notes.txt")).unwrap(), b"keep me");
    let mut restored = Server::start(&busy, |_| {}).await;
    let url = format!("{}/api/v1/models/{}", restored.base_url(), digests[1]);
    get(&reg.http, url, &reg.cell).await;
    restored.stop().await;

    // A corrupted blob: the restore refuses before writing anything, naming the digest.
    let damaged = w.join("damaged");
    copy_tree(&good, &damaged);
    let victim = &digests[0];
    let file = damaged
        .join("blobs/sha256")
        .join(&victim[..2])
        .join(&victim[2..]);
    let mut bytes = std::fs::read(&file).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x01;
    std::fs::write(&file, &bytes).unwrap();
    let fresh = w.join("fresh");
    let (ok, err) = registry(&["restore", "--from", path(&damaged), "--data", path(&fresh)]);
    assert!(
        !ok && err.contains("--from") && err.contains(victim.as_str()) && err.contains("corrupted"),
        "{err}"
    );
    assert!(!fresh.exists(), "nothing written");
    // The same through the library: the error says which blob.
    match transam_registry::backup::restore(&damaged, &fresh, false).await {
        Err(BackupError::CorruptBlob { flag, digest, .. }) => {
            assert_eq!(flag, "--from");
            assert_eq!(&digest, victim);
        }
        other => panic!("expected a corrupt blob, got {other:?}"),
    }
    // A missing blob, a damaged database, no manifest.
    std::fs::remove_file(&file).unwrap();
    let (ok, err) = registry(&["restore", "--from", path(&damaged), "--data", path(&fresh)]);
    assert!(
        !ok && err.contains("--from") && err.contains(victim.as_str()),
        "{err}"
    );
    let db_damaged = w.join("db-damaged");
    copy_tree(&good, &db_damaged);
    let mut db = std::fs::read(db_damaged.join("registry.db")).unwrap();
    db[200] ^= 0xff;
    std::fs::write(db_damaged.join("registry.db"), &db).unwrap();
    let (ok, err) = registry(&[
        "restore",
        "--from",
        path(&db_damaged),
        "--data",
        path(&fresh),
    ]);
    assert!(
        !ok && err.contains("--from") && err.contains("registry.db"),
        "{err}"
    );
    std::fs::remove_file(good.join("manifest.json")).unwrap();
    let (ok, err) = registry(&["restore", "--from", path(&good), "--data", path(&fresh)]);
    assert!(
        !ok && err.contains("--from") && err.contains("manifest.json"),
        "{err}"
    );
    assert!(!fresh.exists());
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).unwrap();
        }
    }
}
