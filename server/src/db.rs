//! The database: SQLite (WAL, full sync, foreign keys; the default, `DIR/registry.db`) or
//! PostgreSQL, both through sqlx's `Any` driver so that every query is written once.
//!
//! The queries stick to SQL both accept: numbered placeholders (`$1`; SQLite reads them
//! too), `RETURNING id` instead of the last row id, `ON CONFLICT`, `string_agg`, and only
//! the column types `Any` maps (i64, f64, text; the PostgreSQL schema in
//! `migrations/postgres/` uses BIGINT and DOUBLE PRECISION so that they decode alike).

use std::collections::HashSet;
use std::fmt;
use std::future::Future;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use sqlx::any::{AnyConnectOptions, AnyPoolOptions};
use sqlx::{Connection as _, Executor, Row};

/// The pool every handler shares.
pub type Pool = sqlx::AnyPool;
/// One connection (inside a transaction).
pub type Connection = sqlx::AnyConnection;
/// A result row.
pub type DbRow = sqlx::any::AnyRow;

/// The data directory's database file (the SQLite default).
pub const DATABASE_FILE: &str = "registry.db";

/// Which database a `--database-url` names.
#[derive(Clone, PartialEq, Eq)]
pub enum DatabaseUrl {
    /// A SQLite file (created if missing).
    Sqlite(PathBuf),
    /// A PostgreSQL server (`postgres://` or `postgresql://`), without TLS.
    Postgres(String),
}

impl fmt::Debug for DatabaseUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // The password never goes to logs.
        write!(f, "{}", self.redacted())
    }
}

impl DatabaseUrl {
    /// The default: `DIR/registry.db`.
    pub fn sqlite_in(data_dir: &Path) -> Self {
        DatabaseUrl::Sqlite(data_dir.join(DATABASE_FILE))
    }

    /// Parses a `--database-url`: `sqlite://PATH` (or `sqlite:PATH`), `postgres://…` or
    /// `postgresql://…`. The error says what is accepted.
    pub fn parse(s: &str) -> Result<Self, String> {
        let scheme = s.split_once(':').map(|(scheme, _)| scheme);
        match scheme {
            Some("sqlite") => {
                let rest = s.trim_start_matches("sqlite:");
                let path = rest.strip_prefix("//").unwrap_or(rest);
                if path.is_empty() || path.contains('?') || path == ":memory:" {
                    return Err(format!(
                        "{s:?} is not a SQLite file URL: give sqlite://PATH (no query \
                         parameters, no in-memory database)"
                    ));
                }
                Ok(DatabaseUrl::Sqlite(PathBuf::from(path)))
            }
            Some("postgres" | "postgresql") => {
                if !s.contains("://") {
                    return Err(format!(
                        "{} is not a PostgreSQL URL: give postgres://USER:PASSWORD@HOST:PORT/DB",
                        redact(s)
                    ));
                }
                Ok(DatabaseUrl::Postgres(s.to_string()))
            }
            _ => Err(format!(
                "unsupported database URL {}: give sqlite://PATH or postgres://USER:PASSWORD@HOST:PORT/DB",
                redact(s)
            )),
        }
    }

    pub fn is_postgres(&self) -> bool {
        matches!(self, DatabaseUrl::Postgres(_))
    }

    /// The URL with any password replaced by `***` (for messages and logs).
    pub fn redacted(&self) -> String {
        match self {
            DatabaseUrl::Sqlite(p) => format!("sqlite://{}", p.display()),
            DatabaseUrl::Postgres(u) => redact(u),
        }
    }

    /// The URL sqlx connects with.
    fn connect_url(&self) -> String {
        match self {
            DatabaseUrl::Sqlite(p) => {
                // mode=rwc: create the file if missing, as the registry always did.
                format!(
                    "sqlite://{}?mode=rwc",
                    percent_encode_path(&p.to_string_lossy())
                )
            }
            DatabaseUrl::Postgres(u) => u.clone(),
        }
    }
}

impl FromStr for DatabaseUrl {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        DatabaseUrl::parse(s)
    }
}

/// `scheme://user:***@host…` for `scheme://user:password@host…`.
fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    let (authority, tail) = match rest.find('/') {
        Some(i) => rest.split_at(i),
        None => (rest, ""),
    };
    match authority.rsplit_once('@') {
        Some((userinfo, host)) => match userinfo.split_once(':') {
            Some((user, _password)) => format!("{scheme}://{user}:***@{host}{tail}"),
            None => url.to_string(),
        },
        None => url.to_string(),
    }
}

/// Percent-encodes what a URL path cannot hold as is (`?`, `#`, `%`, spaces, …).
fn percent_encode_path(path: &str) -> String {
    let mut out = String::with_capacity(path.len());
    for b in path.bytes() {
        if b.is_ascii_alphanumeric() || b"/._-~".contains(&b) {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// How long opening the database at start-up may take (an unreachable host).
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

/// How long a request may wait for a pooled connection. While the database is down the
/// pool keeps trying to reconnect for this long, which is what carries a request over a
/// restart of a second or two; beyond it the request gets its 503 instead of hanging (a
/// load balancer or a cell would have given up on it anyway).
const ACQUIRE_TIMEOUT: Duration = Duration::from_secs(3);

/// Opens a pool on the database (creating a SQLite file if missing). Fails when the
/// database cannot be reached or refuses the credentials: the pool connects once here.
pub async fn open(url: &DatabaseUrl) -> Result<Pool, sqlx::Error> {
    sqlx::any::install_default_drivers();
    let options = AnyConnectOptions::from_str(&url.connect_url())?;
    // One connection first, for its error: the pool retries a refused connection until its
    // acquire timeout and then reports only that it timed out.
    let probe = tokio::time::timeout(CONNECT_TIMEOUT, sqlx::AnyConnection::connect_with(&options))
        .await
        .map_err(|_| {
            sqlx::Error::Io(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                format!("no answer within {} s", CONNECT_TIMEOUT.as_secs()),
            ))
        })??;
    probe.close().await?;
    let sqlite = !url.is_postgres();
    AnyPoolOptions::new()
        .max_connections(8)
        .min_connections(1)
        .acquire_timeout(ACQUIRE_TIMEOUT)
        // A ping before each acquire finds a PostgreSQL connection the server dropped; a
        // SQLite connection is a file in this process and cannot be dropped, and its ping
        // is a round trip to the connection's worker thread on every query.
        .test_before_acquire(!sqlite)
        .after_connect(move |conn, _meta| {
            Box::pin(async move {
                if sqlite {
                    // WAL; FULL: a committed row survives power loss, which the upload
                    // protocol relies on; foreign keys; wait for a writer, not fail.
                    conn.execute(
                        "PRAGMA journal_mode = WAL; PRAGMA synchronous = FULL; \
                         PRAGMA foreign_keys = ON; PRAGMA busy_timeout = 10000;",
                    )
                    .await?;
                }
                Ok(())
            })
        })
        .connect_with(options)
        .await
}

/// The migrations embedded from `migrations/` (SQLite).
static SQLITE_MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("../migrations");
/// The same schema versions for PostgreSQL, from `migrations/postgres/`.
static POSTGRES_MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("../migrations/postgres");

/// Applies the embedded migrations of the database's kind.
pub async fn migrate(pool: &Pool, url: &DatabaseUrl) -> Result<(), sqlx::migrate::MigrateError> {
    match url {
        DatabaseUrl::Sqlite(_) => SQLITE_MIGRATOR.run(pool).await,
        DatabaseUrl::Postgres(_) => POSTGRES_MIGRATOR.run(pool).await,
    }
}

/// The version of the newest migration this build knows (a database's schema version is
/// that of the newest migration applied to it; both backends have the same versions).
pub fn latest_schema_version() -> i64 {
    SQLITE_MIGRATOR.iter().map(|m| m.version).max().unwrap_or(0)
}

/// A round trip to the database (the health check).
pub async fn ping(pool: &Pool) -> Result<(), sqlx::Error> {
    sqlx::query("SELECT 1").execute(pool).await.map(|_| ())
}

/// Every model digest in the database (for the start-up blob sweep).
pub async fn all_digests(pool: &Pool) -> Result<HashSet<String>, sqlx::Error> {
    let rows = read(|| sqlx::query("SELECT digest FROM models").fetch_all(pool)).await?;
    rows.iter()
        .map(|r| r.try_get::<String, _>("digest"))
        .collect()
}

/// A transaction that writes: on SQLite it takes the write lock at once (`BEGIN
/// IMMEDIATE`), so that a transaction that reads before it writes waits for another writer
/// instead of failing with SQLITE_BUSY when its snapshot is stale; PostgreSQL's rows lock
/// as they are written.
pub async fn begin_write(
    pool: &Pool,
) -> Result<sqlx::Transaction<'static, sqlx::Any>, sqlx::Error> {
    if pool.connect_options().database_url.scheme() == "sqlite" {
        pool.begin_with("BEGIN IMMEDIATE").await
    } else {
        pool.begin().await
    }
}

/// Serialises the alias changes of concurrent transactions on PostgreSQL (a lock held until
/// the transaction ends); SQLite serialises every write already.
pub async fn lock_aliases(conn: &mut Connection) -> Result<(), sqlx::Error> {
    if conn.backend_name() == "PostgreSQL" {
        // An arbitrary key of the registry's own: "alias" in ASCII.
        sqlx::query("SELECT pg_advisory_xact_lock(418430478707)")
            .execute(&mut *conn)
            .await?;
    }
    Ok(())
}

/// True when the error is a UNIQUE / PRIMARY KEY violation (SQLite's and PostgreSQL's
/// codes alike: sqlx maps both).
pub fn is_unique_violation(e: &sqlx::Error) -> bool {
    matches!(e, sqlx::Error::Database(d) if d.is_unique_violation())
}

/// True when the error says the database could not be reached or dropped the connection
/// (not that the statement was wrong): worth a retry for a read, a 503 for a write.
pub fn is_unavailable(e: &sqlx::Error) -> bool {
    match e {
        sqlx::Error::Io(_)
        | sqlx::Error::PoolTimedOut
        | sqlx::Error::PoolClosed
        | sqlx::Error::WorkerCrashed
        | sqlx::Error::Protocol(_)
        | sqlx::Error::Tls(_) => true,
        sqlx::Error::Database(d) => d.code().is_some_and(|c| {
            // PostgreSQL: class 08 (connection exception), 57P01-57P03 (shutdown, cannot
            // connect now); SQLite: SQLITE_BUSY (5) / SQLITE_LOCKED (6) past the timeout.
            c.starts_with("08") || c.starts_with("57P") || c == "5" || c == "6"
        }),
        _ => false,
    }
}

/// Delays before the retries of a read (then it fails): about 1.5 s in all.
const READ_RETRY_DELAYS: [Duration; 3] = [
    Duration::from_millis(100),
    Duration::from_millis(400),
    Duration::from_millis(1000),
];

/// Runs an idempotent read, retrying with backoff while the database is unavailable (a
/// PostgreSQL restart drops every pooled connection; the pool reconnects).
pub async fn read<T, F, Fut>(mut f: F) -> Result<T, sqlx::Error>
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Result<T, sqlx::Error>>,
{
    let mut delays = READ_RETRY_DELAYS.iter();
    loop {
        match f().await {
            // The pool already spent its acquire timeout reconnecting: no second wait.
            Err(e @ sqlx::Error::PoolTimedOut) => return Err(e),
            Err(e) if is_unavailable(&e) => match delays.next() {
                Some(d) => {
                    tracing::warn!(error = %e, "database unavailable; retrying the read");
                    tokio::time::sleep(*d).await;
                }
                None => return Err(e),
            },
            other => return other,
        }
    }
}

/// A statement assembled from optional filters, with numbered placeholders (`QueryBuilder`
/// writes `?` for the `Any` driver, which PostgreSQL does not read).
#[derive(Default)]
pub struct Filter {
    sql: String,
    args: Vec<Arg>,
}

enum Arg {
    Int(i64),
    Real(f64),
    Text(String),
}

impl Filter {
    pub fn new(sql: &str) -> Self {
        Filter {
            sql: sql.to_string(),
            args: Vec::new(),
        }
    }

    /// Appends SQL.
    pub fn push(&mut self, sql: &str) -> &mut Self {
        self.sql.push_str(sql);
        self
    }

    fn placeholder(&mut self, arg: Arg) -> &mut Self {
        self.args.push(arg);
        let n = self.args.len();
        self.sql.push_str(&format!("${n}"));
        self
    }

    pub fn int(&mut self, v: i64) -> &mut Self {
        self.placeholder(Arg::Int(v))
    }

    /// Appends ` LIMIT n` with `n` written out, not bound: SQLite re-plans a statement
    /// whose LIMIT is a parameter each time a value is bound to it, and sqlx clears and
    /// rebinds every parameter on each use, so a bound LIMIT re-prepared the listing's
    /// cached statement on every request. `n` is the server's own integer.
    pub fn limit(&mut self, n: i64) -> &mut Self {
        self.sql.push_str(&format!(" LIMIT {n}"));
        self
    }

    pub fn real(&mut self, v: f64) -> &mut Self {
        self.placeholder(Arg::Real(v))
    }

    /// A text argument. Every stored text is validated printable, so one with a NUL can
    /// match no row; it is written as SQL `NULL` (a comparison with it is never true),
    /// because PostgreSQL refuses to bind a NUL at all (a 500 where an empty page is right).
    pub fn text(&mut self, v: &str) -> &mut Self {
        if v.contains('\0') {
            self.sql.push_str("NULL");
            return self;
        }
        self.placeholder(Arg::Text(v.to_string()))
    }

    /// Every row (a read: retried while the database is unavailable).
    pub async fn fetch_all(&self, pool: &Pool) -> Result<Vec<DbRow>, sqlx::Error> {
        read(|| {
            let mut q = sqlx::query(sqlx::AssertSqlSafe(self.sql.clone()));
            for a in &self.args {
                q = match a {
                    Arg::Int(v) => q.bind(*v),
                    Arg::Real(v) => q.bind(*v),
                    Arg::Text(v) => q.bind(v.clone()),
                };
            }
            q.fetch_all(pool)
        })
        .await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_redacts_urls() {
        assert_eq!(
            DatabaseUrl::parse("sqlite:///tmp/r.db"),
            Ok(DatabaseUrl::Sqlite("/tmp/r.db".into()))
        );
        assert_eq!(
            DatabaseUrl::parse("sqlite:r.db"),
            Ok(DatabaseUrl::Sqlite("r.db".into()))
        );
        assert!(DatabaseUrl::parse("postgresql://u:p@127.0.0.1:5/db").is_ok());
        let e = DatabaseUrl::parse("mysql://root:secret@h/db").unwrap_err();
        assert!(
            e.contains("mysql://root:***@h/db") && !e.contains("secret"),
            "{e}"
        );
        assert!(DatabaseUrl::parse("sqlite::memory:").is_err());
        assert_eq!(
            DatabaseUrl::Postgres("postgres://u:pw@h:1/d".into()).redacted(),
            "postgres://u:***@h:1/d"
        );
        assert_eq!(percent_encode_path("/a b/c?.db"), "/a%20b/c%3F.db");
    }
}
