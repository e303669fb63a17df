//! The SQLite-specific part of backup and restore: snapshot a live database, read what a
//! snapshot holds.

use std::collections::BTreeMap;
use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode};
use sqlx::{ConnectOptions, Connection, Row};

use crate::storage::Sha256Hex;

/// What a snapshot holds.
pub struct Contents {
    /// The newest migration applied.
    pub schema_version: i64,
    /// Rows per table (not SQLite's nor sqlx's own tables).
    pub counts: BTreeMap<String, u64>,
    /// Every model's digest and size, by digest.
    pub models: Vec<(Sha256Hex, u64)>,
}

fn options(file: &Path) -> Result<SqliteConnectOptions, sqlx::Error> {
    Ok(SqliteConnectOptions::from_str("sqlite:")?
        .filename(file)
        .create_if_missing(false)
        .busy_timeout(Duration::from_secs(30)))
}

/// Writes a consistent snapshot of the live database `live` into the new file `to`:
/// `VACUUM INTO` over a connection of its own reads one committed state while the
/// server goes on writing. The copy is then switched to a rollback journal, so that it
/// is one self-contained file.
pub async fn snapshot(live: &Path, to: &Path) -> Result<(), String> {
    let target = to
        .to_str()
        .ok_or_else(|| format!("the path {} is not UTF-8", to.display()))?;
    let mut conn = options(live)
        .map_err(|e| e.to_string())?
        .connect()
        .await
        .map_err(|e| format!("opening {}: {e}", live.display()))?;
    sqlx::query("VACUUM INTO ?")
        .bind(target)
        .execute(&mut conn)
        .await
        .map_err(|e| format!("VACUUM INTO {target}: {e}"))?;
    conn.close().await.map_err(|e| e.to_string())?;
    let snap = options(to)
        .map_err(|e| e.to_string())?
        .journal_mode(SqliteJournalMode::Delete)
        .connect()
        .await
        .map_err(|e| format!("opening the snapshot: {e}"))?;
    snap.close().await.map_err(|e| e.to_string())
}

/// Reads a snapshot without changing it: integrity, schema version, rows per table and
/// the models' digests and sizes.
pub async fn inspect(file: &Path) -> Result<Contents, String> {
    let mut conn = options(file)
        .map_err(|e| e.to_string())?
        .read_only(true)
        .immutable(true)
        .connect()
        .await
        .map_err(|e| format!("cannot open it as an SQLite database: {e}"))?;
    let check: String = sqlx::query_scalar("PRAGMA integrity_check")
        .fetch_one(&mut conn)
        .await
        .map_err(|e| format!("integrity check: {e}"))?;
    if check != "ok" {
        return Err(format!("fails SQLite's integrity check: {check}"));
    }
    let version: Option<i64> =
        sqlx::query_scalar("SELECT MAX(version) FROM _sqlx_migrations WHERE success = 1")
            .fetch_one(&mut conn)
            .await
            .map_err(|e| format!("not a registry database (no migration table: {e})"))?;
    let schema_version =
        version.ok_or_else(|| "not a registry database (no migration applied)".to_string())?;
    let tables: Vec<String> =
        sqlx::query_scalar("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")
            .fetch_all(&mut conn)
            .await
            .map_err(|e| e.to_string())?;
    let mut counts = BTreeMap::new();
    for t in tables
        .iter()
        .filter(|t| !t.starts_with("sqlite_") && !t.starts_with("_sqlx"))
    {
        // The name comes from the schema itself; quoted as an identifier.
        let sql = format!("SELECT COUNT(*) FROM \"{}\"", t.replace('"', "\"\""));
        let n: i64 = sqlx::query_scalar(sqlx::AssertSqlSafe(sql))
            .fetch_one(&mut conn)
            .await
            .map_err(|e| format!("counting {t}: {e}"))?;
        counts.insert(t.clone(), u64::try_from(n).unwrap_or(0));
    }
    let rows = sqlx::query("SELECT digest, size_bytes FROM models ORDER BY digest")
        .fetch_all(&mut conn)
        .await
        .map_err(|e| format!("reading the models: {e}"))?;
    let mut models = Vec::with_capacity(rows.len());
    for r in &rows {
        let digest: String = r.try_get("digest").map_err(|e| e.to_string())?;
        let size: i64 = r.try_get("size_bytes").map_err(|e| e.to_string())?;
        let d = Sha256Hex::parse(&digest)
            .ok_or_else(|| format!("a model has the malformed digest {digest:?}"))?;
        let size =
            u64::try_from(size).map_err(|_| format!("model {digest} has the size {size}"))?;
        models.push((d, size));
    }
    conn.close().await.map_err(|e| e.to_string())?;
    Ok(Contents {
        schema_version,
        counts,
        models,
    })
}
