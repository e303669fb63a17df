//! Backup and restore of a registry's data directory (`transam-registry backup` and
//! `restore`).
//!
//! A backup is a new directory `OUT` holding
//!
//! - `registry.db`: a consistent snapshot of the metadata, taken online while the server
//!   keeps writing (SQLite's `VACUUM INTO` over a connection of its own reads one
//!   committed state; WAL lets writers go on meanwhile), turned into a self-contained
//!   rollback-journal file;
//! - `blobs/sha256/ab/cdef…`: the blob of every model *in that snapshot* (its rows are
//!   read from the snapshot, not from the live database, so the two agree), each verified
//!   against its digest and size after copying. A blob is on disk before its row is
//!   committed and is never changed or deleted afterwards, so every row of the snapshot
//!   finds its bytes;
//! - `manifest.json`, written last (temp file, fsync, rename): format and schema version,
//!   rows per table, and every blob's digest and size. A directory without it is not a
//!   finished backup.
//!
//! A restore verifies everything before it writes anything: the manifest, the database
//! file's sha256 and integrity, that the snapshot's models are exactly the manifest's
//! blobs, and every blob's sha256. Then it copies the blobs (verified again), then the
//! database (blobs before rows, as uploads do), and applies the migrations of this build,
//! so an older backup is upgraded on restore.
//!
//! Storage backends: everything specific to SQLite is in [`sqlite`] (the snapshot, reading
//! a snapshot's schema version, counts and models); the blob side goes through
//! [`storage::blob_path`]. A PostgreSQL backend would replace `sqlite` (a snapshot from a
//! repeatable-read transaction, or `pg_dump`) and an S3 blob store the two blob copies;
//! the manifest, the verification and the order of the steps stay.
//!
//! Every error names the command-line flag whose directory it concerns (`--to`, `--from`,
//! `--data`, `--force`), since the two commands are the only callers.

use std::collections::{BTreeMap, BTreeSet};
use std::io;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::storage::{self, Sha256Hex, sync_dir};

/// The manifest's file name inside a backup.
pub const MANIFEST_FILE: &str = "manifest.json";
/// The manifest's `format`.
pub const FORMAT: &str = "transam-registry-backup";
/// The manifest's `format_version` this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// The database file, in a data directory and in a backup.
pub const DATABASE_FILE: &str = "registry.db";

/// `OUT/manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// When the backup was taken, RFC 3339 UTC.
    pub created_at: String,
    /// The `transam-registry` version that took it.
    pub registry_version: String,
    pub database: DatabaseEntry,
    /// Rows per table of the snapshot.
    pub counts: BTreeMap<String, u64>,
    /// The blob of every model in the snapshot, by digest.
    pub blobs: Vec<BlobEntry>,
}

/// The metadata snapshot of a backup.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatabaseEntry {
    /// `sqlite`.
    pub engine: String,
    /// Its file name inside the backup ([`DATABASE_FILE`]).
    pub file: String,
    /// The newest migration applied to it.
    pub schema_version: i64,
    /// Lowercase hex sha256 of the file.
    pub sha256: String,
    pub size_bytes: u64,
}

/// One blob of a backup.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlobEntry {
    pub digest: String,
    pub size_bytes: u64,
}

/// Why a backup or restore failed; the message names the flag concerned.
#[derive(Debug, thiserror::Error)]
pub enum BackupError {
    #[error(
        "--to {}: already exists; a backup goes into a new directory (remove it or name another)",
        .0.display()
    )]
    TargetExists(PathBuf),
    #[error("--to {}: cannot write the backup there: {source}", path.display())]
    TargetNotWritable { path: PathBuf, source: io::Error },
    #[error(
        "--data {}: not empty (it holds {entries}); restore into an empty or new directory, \
         or pass --force to replace the registry there (stop its server first)",
        path.display()
    )]
    DataDirNotEmpty { path: PathBuf, entries: String },
    #[error(
        "{flag}: blob {digest} is corrupted: {} holds {size_bytes} bytes hashing to {actual}",
        file.display()
    )]
    CorruptBlob {
        flag: &'static str,
        /// The blob's file (inside the directory the flag names).
        file: PathBuf,
        digest: String,
        actual: String,
        size_bytes: u64,
    },
    #[error("{flag} {}: {detail}", path.display())]
    Invalid {
        flag: &'static str,
        path: PathBuf,
        detail: String,
    },
    #[error("{flag} {}: {what}: {source}", path.display())]
    Io {
        flag: &'static str,
        path: PathBuf,
        what: String,
        source: io::Error,
    },
}

impl BackupError {
    fn invalid(flag: &'static str, path: &Path, detail: impl Into<String>) -> Self {
        BackupError::Invalid {
            flag,
            path: path.to_path_buf(),
            detail: detail.into(),
        }
    }

    /// A closure turning an I/O error into one naming `flag`, its directory and `what`.
    fn io(
        flag: &'static str,
        path: &Path,
        what: impl Into<String>,
    ) -> impl FnOnce(io::Error) -> Self {
        let path = path.to_path_buf();
        let what = what.into();
        move |source| BackupError::Io {
            flag,
            path,
            what,
            source,
        }
    }
}

/// Takes a backup of the registry in `data_dir` (which a server may be using) into the new
/// directory `out`. On failure `out` is removed again.
pub async fn backup(data_dir: &Path, out: &Path) -> Result<Manifest, BackupError> {
    let live = data_dir.join(DATABASE_FILE);
    if !live.is_file() {
        return Err(BackupError::invalid(
            "--data",
            data_dir,
            format!("no registry database ({DATABASE_FILE}) here: not a registry data directory"),
        ));
    }
    if std::fs::symlink_metadata(out).is_ok() {
        return Err(BackupError::TargetExists(out.to_path_buf()));
    }
    std::fs::create_dir_all(out).map_err(|source| BackupError::TargetNotWritable {
        path: out.to_path_buf(),
        source,
    })?;
    let result = write_backup(data_dir, &live, out).await;
    if result.is_err() {
        // The directory is this call's own: leave no half-written backup behind.
        let _ = std::fs::remove_dir_all(out);
    }
    result
}

async fn write_backup(data_dir: &Path, live: &Path, out: &Path) -> Result<Manifest, BackupError> {
    let created_at = crate::time::rfc3339(crate::time::now_millis());
    let snapshot = out.join(DATABASE_FILE);
    sqlite::snapshot(live, &snapshot).await.map_err(|e| {
        BackupError::invalid(
            "--data",
            data_dir,
            format!("snapshot of {DATABASE_FILE}: {e}"),
        )
    })?;
    let contents = sqlite::inspect(&snapshot)
        .await
        .map_err(|e| BackupError::invalid("--data", data_dir, format!("the snapshot: {e}")))?;
    let data = data_dir.to_path_buf();
    let dest = out.to_path_buf();
    let models = contents.models.clone();
    let (db_digest, db_size) = tokio::task::spawn_blocking(move || -> Result<_, BackupError> {
        let snapshot = dest.join(DATABASE_FILE);
        std::fs::File::open(&snapshot)
            .and_then(|f| f.sync_all())
            .map_err(BackupError::io(
                "--to",
                &dest,
                "syncing the database snapshot",
            ))?;
        let hashed = storage::hash_file(&snapshot).map_err(BackupError::io(
            "--to",
            &dest,
            "reading the database snapshot",
        ))?;
        copy_blobs(&models, &data, "--data", &dest, "--to")?;
        Ok(hashed)
    })
    .await
    .map_err(|e| BackupError::invalid("--to", out, format!("copy task failed: {e}")))??;
    let manifest = Manifest {
        format: FORMAT.into(),
        format_version: FORMAT_VERSION,
        created_at,
        registry_version: env!("CARGO_PKG_VERSION").into(),
        database: DatabaseEntry {
            engine: "sqlite".into(),
            file: DATABASE_FILE.into(),
            schema_version: contents.schema_version,
            sha256: db_digest.to_string(),
            size_bytes: db_size,
        },
        counts: contents.counts,
        blobs: contents
            .models
            .iter()
            .map(|(digest, size_bytes)| BlobEntry {
                digest: digest.to_string(),
                size_bytes: *size_bytes,
            })
            .collect(),
    };
    write_manifest(out, &manifest)?;
    Ok(manifest)
}

/// Writes the manifest last and atomically: a backup directory without one is unfinished.
fn write_manifest(out: &Path, manifest: &Manifest) -> Result<(), BackupError> {
    let text = serde_json::to_string_pretty(manifest)
        .map_err(|e| BackupError::invalid("--to", out, format!("encoding the manifest: {e}")))?;
    write_atomically(out, MANIFEST_FILE, text.as_bytes()).map_err(BackupError::io(
        "--to",
        out,
        "writing the manifest",
    ))
}

/// `dir/name` through a temp file: write, fsync, rename, fsync the directory.
fn write_atomically(dir: &Path, name: &str, bytes: &[u8]) -> io::Result<()> {
    use std::io::Write;
    let part = dir.join(format!("{name}.part"));
    let mut f = std::fs::File::create(&part)?;
    f.write_all(bytes)?;
    f.sync_all()?;
    std::fs::rename(&part, dir.join(name))?;
    sync_dir(dir)
}

/// What a failed blob copy found.
enum CopyError {
    Missing(io::Error),
    Mismatch { actual: Sha256Hex, len: u64 },
    Write(io::Error),
}

/// Copies the blob `digest` from `src` to `dst` through a temp file next to `dst`,
/// verifying the copy's sha256 and length before it is renamed into place.
fn copy_verified(src: &Path, dst: &Path, digest: &Sha256Hex, size: u64) -> Result<(), CopyError> {
    let fan = dst
        .parent()
        .ok_or_else(|| CopyError::Write(io::Error::other("blob path has no parent")))?;
    std::fs::create_dir_all(fan).map_err(CopyError::Write)?;
    let name = dst
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let part = fan.join(format!(".{name}.part"));
    match std::fs::copy(src, &part) {
        Ok(_) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound && !src.exists() => {
            return Err(CopyError::Missing(e));
        }
        Err(e) => return Err(CopyError::Write(e)),
    }
    let verified = install_verified(&part, dst, digest, size);
    if verified.is_err() {
        let _ = std::fs::remove_file(&part);
    }
    verified
}

/// Renames the copy `part` to `dst` once its sha256 and length are `digest` and `size`
/// and it is on disk.
fn install_verified(
    part: &Path,
    dst: &Path,
    digest: &Sha256Hex,
    size: u64,
) -> Result<(), CopyError> {
    let (actual, len) = storage::hash_file(part).map_err(CopyError::Write)?;
    if &actual != digest || len != size {
        return Err(CopyError::Mismatch { actual, len });
    }
    std::fs::File::open(part)
        .and_then(|f| f.sync_all())
        .and_then(|()| std::fs::rename(part, dst))
        .map_err(CopyError::Write)
}

/// Copies every blob of `models` from the directory `from` (named by flag `from_flag`) to
/// `to` (flag `to_flag`), verified, then fsyncs the directories they went into.
fn copy_blobs(
    models: &[(Sha256Hex, u64)],
    from: &Path,
    from_flag: &'static str,
    to: &Path,
    to_flag: &'static str,
) -> Result<(), BackupError> {
    let mut fans = BTreeSet::new();
    for (digest, size) in models {
        let src = storage::blob_path(from, digest);
        let dst = storage::blob_path(to, digest);
        match copy_verified(&src, &dst, digest, *size) {
            Ok(()) => {}
            Err(CopyError::Missing(_)) => {
                return Err(BackupError::invalid(
                    from_flag,
                    from,
                    format!(
                        "the blob of model {digest} is missing: no file {}",
                        src.display()
                    ),
                ));
            }
            Err(CopyError::Mismatch { actual, len }) => {
                return Err(BackupError::CorruptBlob {
                    flag: from_flag,
                    file: src,
                    digest: digest.to_string(),
                    actual: actual.to_string(),
                    size_bytes: len,
                });
            }
            Err(CopyError::Write(e)) => {
                return Err(BackupError::io(
                    to_flag,
                    to,
                    format!("copying blob {digest} to {}", dst.display()),
                )(e));
            }
        }
        if let Some(fan) = dst.parent() {
            fans.insert(fan.to_path_buf());
        }
    }
    sync_blob_dirs(&fans, to).map_err(BackupError::io(to_flag, to, "syncing the blob directories"))
}

/// fsyncs the fan-out directories blobs went into, `blobs/sha256` and the directory itself.
fn sync_blob_dirs(fans: &BTreeSet<PathBuf>, dir: &Path) -> io::Result<()> {
    for fan in fans {
        sync_dir(fan)?;
    }
    let root = dir.join("blobs").join("sha256");
    if root.exists() {
        sync_dir(&root)?;
    }
    sync_dir(dir)
}

/// Reads and checks `from/manifest.json`.
pub fn read_manifest(from: &Path) -> Result<Manifest, BackupError> {
    let path = from.join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| {
        BackupError::invalid(
            "--from",
            from,
            format!(
                "cannot read {MANIFEST_FILE} ({e}): not a backup of `transam-registry backup`, \
                 or one that did not finish"
            ),
        )
    })?;
    let manifest: Manifest = serde_json::from_str(&text).map_err(|e| {
        BackupError::invalid(
            "--from",
            from,
            format!("{MANIFEST_FILE} is not a backup manifest: {e}"),
        )
    })?;
    if manifest.format != FORMAT || manifest.format_version != FORMAT_VERSION {
        return Err(BackupError::invalid(
            "--from",
            from,
            format!(
                "{MANIFEST_FILE} has format {:?} version {}; this build reads {FORMAT:?} version {FORMAT_VERSION}",
                manifest.format, manifest.format_version
            ),
        ));
    }
    if manifest.database.engine != "sqlite" || manifest.database.file != DATABASE_FILE {
        return Err(BackupError::invalid(
            "--from",
            from,
            format!(
                "{MANIFEST_FILE} names a {:?} database in {:?}; this build restores sqlite in {DATABASE_FILE:?}",
                manifest.database.engine, manifest.database.file
            ),
        ));
    }
    Ok(manifest)
}

/// Verifies the backup in `from` completely, without writing anything: the manifest, the
/// database file (sha256, size, integrity, schema version this build knows), that its
/// models are exactly the manifest's blobs, and every blob's sha256 and size.
pub async fn verify(from: &Path) -> Result<Manifest, BackupError> {
    let manifest = read_manifest(from)?;
    let db = from.join(DATABASE_FILE);
    let (digest, size) = storage::hash_file(&db).map_err(BackupError::io(
        "--from",
        from,
        format!("reading {DATABASE_FILE}"),
    ))?;
    if digest.as_str() != manifest.database.sha256 || size != manifest.database.size_bytes {
        return Err(BackupError::invalid(
            "--from",
            from,
            format!(
                "{DATABASE_FILE} ({size} bytes, sha256 {digest}) is not the file the manifest \
                 names ({} bytes, sha256 {}): the backup is damaged",
                manifest.database.size_bytes, manifest.database.sha256
            ),
        ));
    }
    let latest = crate::db::latest_schema_version();
    if manifest.database.schema_version > latest {
        return Err(BackupError::invalid(
            "--from",
            from,
            format!(
                "the backup's schema version {} is newer than this transam-registry knows ({latest}); \
                 restore it with the version that took it ({})",
                manifest.database.schema_version, manifest.registry_version
            ),
        ));
    }
    let contents = sqlite::inspect(&db)
        .await
        .map_err(|e| BackupError::invalid("--from", from, format!("{DATABASE_FILE}: {e}")))?;
    if contents.schema_version != manifest.database.schema_version {
        return Err(BackupError::invalid(
            "--from",
            from,
            format!(
                "{DATABASE_FILE} has schema version {} but the manifest says {}",
                contents.schema_version, manifest.database.schema_version
            ),
        ));
    }
    if contents.counts != manifest.counts {
        return Err(BackupError::invalid(
            "--from",
            from,
            format!(
                "{DATABASE_FILE} has rows {:?} but the manifest counts {:?}",
                contents.counts, manifest.counts
            ),
        ));
    }
    let in_db: BTreeSet<BlobEntry> = contents
        .models
        .iter()
        .map(|(d, s)| BlobEntry {
            digest: d.to_string(),
            size_bytes: *s,
        })
        .collect();
    let listed: BTreeSet<BlobEntry> = manifest.blobs.iter().cloned().collect();
    if let Some(b) = in_db.difference(&listed).next() {
        return Err(BackupError::invalid(
            "--from",
            from,
            format!(
                "model {} ({} bytes) is in {DATABASE_FILE} but not among the manifest's blobs",
                b.digest, b.size_bytes
            ),
        ));
    }
    if let Some(b) = listed.difference(&in_db).next() {
        return Err(BackupError::invalid(
            "--from",
            from,
            format!(
                "the manifest lists blob {} ({} bytes), which no model in {DATABASE_FILE} has",
                b.digest, b.size_bytes
            ),
        ));
    }
    let dir = from.to_path_buf();
    let models = contents.models;
    tokio::task::spawn_blocking(move || -> Result<(), BackupError> {
        for (digest, size) in &models {
            let file = storage::blob_path(&dir, digest);
            let (actual, len) = storage::hash_file(&file).map_err(|e| {
                BackupError::invalid(
                    "--from",
                    &dir,
                    format!("cannot read blob {digest} at {} ({e})", file.display()),
                )
            })?;
            if &actual != digest || len != *size {
                return Err(BackupError::CorruptBlob {
                    flag: "--from",
                    file,
                    digest: digest.to_string(),
                    actual: actual.to_string(),
                    size_bytes: len,
                });
            }
        }
        Ok(())
    })
    .await
    .map_err(|e| {
        BackupError::invalid("--from", from, format!("verification task failed: {e}"))
    })??;
    Ok(manifest)
}

/// The registry's own entries of a data directory (what `--force` replaces).
const REGISTRY_ENTRIES: [&str; 6] = [
    DATABASE_FILE,
    "registry.db-wal",
    "registry.db-shm",
    "registry.db-journal",
    "blobs",
    "tmp",
];

/// Restores the backup in `from` into `data_dir`, which must be empty or missing unless
/// `force` (then the registry's own entries there are replaced; nothing else is touched).
/// No server may be using `data_dir`.
pub async fn restore(from: &Path, data_dir: &Path, force: bool) -> Result<Manifest, BackupError> {
    let manifest = verify(from).await?;
    if let (Ok(f), Ok(d)) = (from.canonicalize(), data_dir.canonicalize())
        && (f == d || REGISTRY_ENTRIES.iter().any(|e| f.starts_with(d.join(e))))
    {
        return Err(BackupError::invalid(
            "--data",
            data_dir,
            format!(
                "the backup {} is inside it; restore into another directory",
                from.display()
            ),
        ));
    }
    prepare_target(data_dir, force)?;
    let models: Vec<(Sha256Hex, u64)> = manifest
        .blobs
        .iter()
        .map(|b| {
            Sha256Hex::parse(&b.digest)
                .map(|d| (d, b.size_bytes))
                .ok_or_else(|| {
                    BackupError::invalid("--from", from, format!("bad digest {:?}", b.digest))
                })
        })
        .collect::<Result<_, _>>()?;
    let src = from.to_path_buf();
    let dst = data_dir.to_path_buf();
    let db_sha = manifest.database.sha256.clone();
    let db_size = manifest.database.size_bytes;
    tokio::task::spawn_blocking(move || -> Result<(), BackupError> {
        storage::BlobStore::open(&dst).map_err(BackupError::io(
            "--data",
            &dst,
            "creating blobs/ and tmp/",
        ))?;
        // Blobs before rows: a row never points at missing bytes.
        copy_blobs(&models, &src, "--from", &dst, "--data")?;
        let part = dst.join("tmp").join(format!("{DATABASE_FILE}.restore"));
        let db_digest = Sha256Hex::parse(&db_sha).ok_or_else(|| {
            BackupError::invalid(
                "--from",
                &src,
                "the manifest's database sha256 is malformed",
            )
        })?;
        match copy_verified(&src.join(DATABASE_FILE), &part, &db_digest, db_size) {
            Ok(()) => {}
            Err(CopyError::Mismatch { actual, .. }) => {
                return Err(BackupError::invalid(
                    "--from",
                    &src,
                    format!("{DATABASE_FILE} changed while it was restored (sha256 now {actual})"),
                ));
            }
            Err(CopyError::Missing(e) | CopyError::Write(e)) => {
                return Err(BackupError::io(
                    "--data",
                    &dst,
                    format!("copying {DATABASE_FILE}"),
                )(e));
            }
        }
        std::fs::rename(&part, dst.join(DATABASE_FILE))
            .and_then(|()| sync_dir(&dst))
            .map_err(BackupError::io(
                "--data",
                &dst,
                format!("installing {DATABASE_FILE}"),
            ))
    })
    .await
    .map_err(|e| BackupError::invalid("--data", data_dir, format!("restore task failed: {e}")))??;
    // Upgrade an older backup to this build's schema.
    let db = crate::startup::open_database(data_dir, None)
        .await
        .map_err(|e| {
            BackupError::invalid(
                "--data",
                data_dir,
                format!("opening the restored database: {e}"),
            )
        })?;
    db.close().await;
    Ok(manifest)
}

/// Creates `data_dir` if missing; refuses a non-empty one unless `force`, which removes the
/// registry's own entries there.
fn prepare_target(data_dir: &Path, force: bool) -> Result<(), BackupError> {
    std::fs::create_dir_all(data_dir).map_err(BackupError::io(
        "--data",
        data_dir,
        "cannot create the data directory",
    ))?;
    let mut entries: Vec<String> = std::fs::read_dir(data_dir)
        .map_err(BackupError::io(
            "--data",
            data_dir,
            "cannot list the data directory",
        ))?
        .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect::<io::Result<_>>()
        .map_err(BackupError::io(
            "--data",
            data_dir,
            "cannot list the data directory",
        ))?;
    if entries.is_empty() {
        return Ok(());
    }
    if !force {
        entries.sort();
        let shown = entries
            .iter()
            .take(5)
            .cloned()
            .collect::<Vec<_>>()
            .join(", ");
        let more = entries.len().saturating_sub(5);
        return Err(BackupError::DataDirNotEmpty {
            path: data_dir.to_path_buf(),
            entries: if more > 0 {
                format!("{shown} and {more} more")
            } else {
                shown
            },
        });
    }
    for name in REGISTRY_ENTRIES {
        let path = data_dir.join(name);
        let removed = match std::fs::symlink_metadata(&path) {
            Ok(m) if m.is_dir() => std::fs::remove_dir_all(&path),
            Ok(_) => std::fs::remove_file(&path),
            Err(_) => Ok(()),
        };
        removed.map_err(BackupError::io(
            "--force",
            data_dir,
            format!("removing {name}"),
        ))?;
    }
    sync_dir(data_dir).map_err(BackupError::io(
        "--data",
        data_dir,
        "syncing the data directory",
    ))
}

mod sqlite;
