//! `transam-registry`: serve, migrate, mint tokens, read the audit log, back up and restore.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use transam_registry::blob_cache::DEFAULT_BLOB_CACHE_BYTES;
use transam_registry::db::DatabaseUrl;
use transam_registry::limits::{self, LimitsConfig, RateLimit};
use transam_registry::ownership::Actor;
use transam_registry::storage::{BlobStoreSpec, DEFAULT_SWEEP_GRACE};
use transam_registry::{Config, DEFAULT_MAX_BODY_BYTES, audit, auth, tokens};

#[derive(Parser)]
#[command(
    name = "transam-registry",
    version,
    about = "The TRANS-AM model registry"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Args)]
struct DataArg {
    /// Data directory (SQLite database, blobs, temp files).
    #[arg(long, env = "TRANSAM_DATA", default_value = "./registry-data")]
    data: PathBuf,
    /// The metadata database: sqlite://PATH or postgres://USER:PASSWORD@HOST:PORT/DB
    /// (plain TCP, no TLS). Default: the SQLite file registry.db in --data.
    #[arg(long, env = "TRANSAM_DATABASE_URL", value_parser = DatabaseUrlParser)]
    database_url: Option<DatabaseUrl>,
}

impl DataArg {
    async fn open(&self) -> anyhow::Result<transam_registry::db::Pool> {
        Ok(transam_registry::open_database(&self.data, self.database_url.as_ref()).await?)
    }

    /// For the commands that copy the data directory's files (backup, restore): refuses
    /// PostgreSQL and any blob store but the directory's own; the directory.
    fn files_only(&self, blob_store: &BlobStoreArg, command: &str) -> anyhow::Result<&Path> {
        self.sqlite_only(command)?;
        blob_store.require_file_store(&self.data, command)?;
        Ok(&self.data)
    }

    /// Refuses PostgreSQL for the commands that copy the SQLite file.
    fn sqlite_only(&self, command: &str) -> anyhow::Result<()> {
        match &self.database_url {
            Some(url @ DatabaseUrl::Postgres(_)) => Err(anyhow::anyhow!(
                "--database-url {}: `transam-registry {command}` copies the SQLite database \
                 file and cannot {command} PostgreSQL; use pg_dump / pg_restore for the \
                 database and copy the blobs/ directory of --data (docs/registry.md, \"Backups\")",
                url.redacted()
            )),
            Some(DatabaseUrl::Sqlite(file))
                if *file != self.data.join(transam_registry::db::DATABASE_FILE) =>
            {
                Err(anyhow::anyhow!(
                    "--database-url sqlite://{}: `transam-registry {command}` works on the \
                     database file of --data ({}); leave --database-url out",
                    file.display(),
                    self.data
                        .join(transam_registry::db::DATABASE_FILE)
                        .display()
                ))
            }
            _ => Ok(()),
        }
    }
}

/// `--database-url`, checked by clap (so a bad scheme fails before anything starts). Not a
/// plain parse function: clap would quote the rejected value, password and all, in its
/// message; this one prints only [`DatabaseUrl::parse`]'s, which redacts it.
#[derive(Clone)]
struct DatabaseUrlParser;

impl clap::builder::TypedValueParser for DatabaseUrlParser {
    type Value = DatabaseUrl;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        _arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<DatabaseUrl, clap::Error> {
        let refuse = |why: String| {
            clap::Error::raw(
                clap::error::ErrorKind::ValueValidation,
                format!("invalid value for '--database-url': {why}\n"),
            )
            .with_cmd(cmd)
        };
        let s = value
            .to_str()
            .ok_or_else(|| refuse("the URL is not valid UTF-8".into()))?;
        DatabaseUrl::parse(s).map_err(refuse)
    }
}

#[derive(Args)]
struct BlobStoreArg {
    /// Where model blobs live: file://DIR (DIR/blobs, DIR/tmp; default: the --data
    /// directory) or s3://BUCKET/PREFIX (endpoint, region and credentials from
    /// AWS_ENDPOINT_URL, AWS_REGION, AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY,
    /// AWS_ALLOW_HTTP).
    #[arg(long, env = "TRANSAM_BLOB_STORE", value_parser = BlobStoreSpec::parse)]
    blob_store: Option<BlobStoreSpec>,
}

impl BlobStoreArg {
    /// The backup and restore commands read and write the file layout directly.
    fn require_file_store(&self, data: &Path, command: &str) -> anyhow::Result<()> {
        match &self.blob_store {
            None => Ok(()),
            Some(BlobStoreSpec::File(dir)) if dir == data => Ok(()),
            Some(spec) => Err(anyhow::anyhow!(
                "--blob-store {spec}: `{command}` supports only the data directory's own file \
                 store (file://{}); back up an object store with its own tools",
                data.display()
            )),
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Run the HTTP service until SIGINT/SIGTERM.
    Serve {
        #[command(flatten)]
        data: DataArg,
        #[command(flatten)]
        blob_store: BlobStoreArg,
        /// Seconds an unreferenced blob or temp upload must have existed before the
        /// orphan sweep removes it (another replica may be in the middle of uploading it).
        #[arg(long, env = "TRANSAM_BLOB_SWEEP_GRACE_SECS", default_value_t = DEFAULT_SWEEP_GRACE.as_secs())]
        blob_sweep_grace_secs: u64,
        /// Address to listen on (port 0 picks a free one; the bound address is printed).
        #[arg(long, env = "TRANSAM_BIND", default_value = "127.0.0.1:8080")]
        bind: SocketAddr,
        /// Largest accepted request body in bytes.
        #[arg(long, env = "TRANSAM_MAX_BODY_BYTES", default_value_t = DEFAULT_MAX_BODY_BYTES)]
        max_body_bytes: usize,
        /// Require a token with models:read for the HTML web view.
        #[arg(long, env = "TRANSAM_WEB_REQUIRES_TOKEN")]
        web_requires_token: bool,
        /// Bound of the in-memory cache of model blobs for downloads, in bytes (filled on
        /// demand, least recently used evicted; 0 disables it).
        #[arg(long, env = "TRANSAM_BLOB_CACHE_BYTES", default_value_t = DEFAULT_BLOB_CACHE_BYTES)]
        blob_cache_bytes: usize,
        /// Require a token with metrics:read (or admin) for /metrics.
        #[arg(long, env = "TRANSAM_METRICS_REQUIRES_TOKEN")]
        metrics_requires_token: bool,
        #[command(flatten)]
        limits: LimitArgs,
    },
    /// Create or upgrade the database schema, then exit.
    Migrate {
        #[command(flatten)]
        data: DataArg,
    },
    /// Manage bearer tokens.
    Token {
        #[command(subcommand)]
        command: TokenCommand,
    },
    /// Print the audit log, newest first: every write that succeeded and every ownership
    /// refusal (read from the database, like `token list`).
    Audit {
        #[command(flatten)]
        data: DataArg,
        /// Only the records of this principal (a line or cell; `cli` for this command line).
        #[arg(long)]
        principal: Option<String>,
        /// Only the records of this object: a model digest, an alias, a run id, a token id.
        #[arg(long)]
        object: Option<String>,
        /// Only the records of this action (e.g. model.yank, run.complete).
        #[arg(long)]
        action: Option<String>,
        /// At most this many records (the newest).
        #[arg(long, default_value_t = 50)]
        limit: usize,
    },
    /// Take a consistent backup of a registry, also while its server runs: the database
    /// snapshot, every model blob it references (verified) and a manifest.
    Backup {
        #[command(flatten)]
        data: DataArg,
        #[command(flatten)]
        blob_store: BlobStoreArg,
        /// The backup directory to create (it must not exist yet).
        #[arg(long)]
        to: PathBuf,
    },
    /// Restore a backup into a data directory (with no server running on it), after
    /// verifying the manifest, the database and every blob's sha256.
    Restore {
        /// The backup directory (`transam-registry backup --to`).
        #[arg(long)]
        from: PathBuf,
        #[command(flatten)]
        data: DataArg,
        #[command(flatten)]
        blob_store: BlobStoreArg,
        /// Replace the registry in a data directory that is not empty (its database,
        /// blobs and temp files; nothing else there is touched).
        #[arg(long)]
        force: bool,
    },
}

/// Bounds against hostile and broken clients (docs/registry.md, "Limits"); 0 removes one.
#[derive(Args)]
struct LimitArgs {
    /// Seconds a connection may take to send a request's headers, counted from its opening
    /// or the end of the previous response (so also the idle keep-alive bound).
    #[arg(long, env = "TRANSAM_HEADER_TIMEOUT_SECS", default_value_t = limits::DEFAULT_HEADER_TIMEOUT.as_secs())]
    header_timeout_secs: u64,
    /// Seconds a request body may pause between two bytes (408 after).
    #[arg(long, env = "TRANSAM_BODY_IDLE_TIMEOUT_SECS", default_value_t = limits::DEFAULT_BODY_IDLE_TIMEOUT.as_secs())]
    body_idle_timeout_secs: u64,
    /// Seconds a whole request body may take after the headers (408 after).
    #[arg(long, env = "TRANSAM_BODY_TIMEOUT_SECS", default_value_t = limits::DEFAULT_BODY_TIMEOUT.as_secs())]
    body_timeout_secs: u64,
    /// Uploads in progress at once; one more gets 503 with Retry-After.
    #[arg(long, env = "TRANSAM_MAX_CONCURRENT_UPLOADS", default_value_t = limits::DEFAULT_MAX_CONCURRENT_UPLOADS)]
    max_concurrent_uploads: usize,
    /// Sustained requests per second per token (per client address without a valid
    /// token); more get 429 with Retry-After. Fractions allowed.
    #[arg(long, env = "TRANSAM_RATE_LIMIT_PER_SEC", default_value_t = limits::DEFAULT_RATE_PER_SECOND)]
    rate_limit_per_sec: f64,
    /// Requests a client may send at once before the sustained rate applies.
    #[arg(long, env = "TRANSAM_RATE_LIMIT_BURST", default_value_t = limits::DEFAULT_RATE_BURST)]
    rate_limit_burst: u32,
}

impl LimitArgs {
    fn config(&self) -> anyhow::Result<LimitsConfig> {
        let secs = |s: u64| (s > 0).then(|| Duration::from_secs(s));
        let rate_limit = if self.rate_limit_per_sec == 0.0 {
            None
        } else {
            Some(
                RateLimit::new(self.rate_limit_per_sec, self.rate_limit_burst)
                    .map_err(|e| anyhow::anyhow!("--rate-limit-per-sec/--rate-limit-burst: {e}"))?,
            )
        };
        Ok(LimitsConfig {
            header_timeout: secs(self.header_timeout_secs),
            body_idle_timeout: secs(self.body_idle_timeout_secs),
            body_timeout: secs(self.body_timeout_secs),
            max_concurrent_uploads: self.max_concurrent_uploads,
            rate_limit,
        })
    }
}

#[derive(Subcommand)]
enum TokenCommand {
    /// Mint a token and print it once (only its sha256 is stored).
    Create {
        #[command(flatten)]
        data: DataArg,
        /// Comma-separated scopes: models:read, models:write, runs:write, metrics:read, admin.
        #[arg(long)]
        scope: String,
        /// The line or cell the token acts for: it uploads models only for this `cell`,
        /// reports runs only for this `target_cell` and changes only what belongs to it
        /// (unless it is admin). Required: a token always acts for someone.
        #[arg(long)]
        principal: String,
        /// A label for the token (default: the principal).
        #[arg(long)]
        name: Option<String>,
        /// Lifetime: a positive number and a unit s, m, h or d (e.g. 30d); at most ten
        /// years. Without it (or --expires-at) the token never expires.
        #[arg(long, conflicts_with = "expires_at", allow_hyphen_values = true)]
        expires_in: Option<String>,
        /// Expiry as an RFC 3339 time (e.g. 2027-06-30T00:00:00Z), in the future.
        #[arg(long, allow_hyphen_values = true)]
        expires_at: Option<String>,
    },
    /// List the tokens, newest first: id, name, scopes, created, last used (to within a
    /// minute), expires, revoked. Never the token or its hash.
    List {
        #[command(flatten)]
        data: DataArg,
    },
    /// Revoke a token by id. A running server refuses it within its token cache TTL
    /// (10 s); revoking a revoked token changes nothing.
    Revoke {
        #[command(flatten)]
        data: DataArg,
        /// The token's id (see `token list`).
        id: i64,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let rt = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match rt.block_on(run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Serve {
            data,
            blob_store,
            blob_sweep_grace_secs,
            bind,
            max_body_bytes,
            web_requires_token,
            blob_cache_bytes,
            metrics_requires_token,
            limits,
        } => {
            let config = Config {
                blob_store: blob_store.blob_store,
                blob_sweep_grace: Duration::from_secs(blob_sweep_grace_secs),
                bind,
                max_body_bytes,
                web_requires_token,
                blob_cache_bytes,
                metrics_requires_token,
                limits: limits.config()?,
                database_url: data.database_url,
                ..Config::new(data.data)
            };
            transam_registry::serve(config, |addr| {
                // Machine-readable line for scripts and tests that bind port 0.
                println!("listening on http://{addr}");
            })
            .await?;
        }
        Command::Migrate { data } => {
            let db = data.open().await?;
            db.close().await;
            match &data.database_url {
                Some(url) => println!("database {} is up to date", url.redacted()),
                None => println!("database in {} is up to date", data.data.display()),
            }
        }
        Command::Token { command } => token_command(command).await?,
        Command::Audit {
            data,
            principal,
            object,
            action,
            limit,
        } => {
            let db = data.open().await?;
            let filter = audit::AuditFilter {
                principal,
                object,
                action,
                ..audit::AuditFilter::default()
            };
            let records = audit_records(&db, filter, limit).await;
            db.close().await;
            print!("{}", audit_table(&records?));
        }
        Command::Backup {
            data,
            blob_store,
            to,
        } => {
            let dir = data.files_only(&blob_store, "backup")?;
            let m = transam_registry::backup::backup(dir, &to).await?;
            eprintln!(
                "backup of {} in {}: {}",
                dir.display(),
                to.display(),
                summary(&m)
            );
            println!("{}", to.display());
        }
        Command::Restore {
            from,
            data,
            blob_store,
            force,
        } => {
            let dir = data.files_only(&blob_store, "restore")?;
            let m = transam_registry::backup::restore(&from, dir, force).await?;
            eprintln!(
                "restored {} into {}: {} (taken {})",
                from.display(),
                dir.display(),
                summary(&m),
                m.created_at
            );
        }
    }
    Ok(())
}

async fn token_command(command: TokenCommand) -> anyhow::Result<()> {
    match command {
        TokenCommand::Create {
            data,
            scope,
            principal,
            name,
            expires_in,
            expires_at,
        } => {
            let scopes = auth::parse_scopes(&scope).map_err(|e| anyhow::anyhow!("--scope: {e}"))?;
            let now = transam_registry::time::now_millis();
            let expiry = match (expires_in, expires_at) {
                (Some(lifetime), _) => {
                    let secs = tokens::parse_lifetime(&lifetime)
                        .map_err(|e| anyhow::anyhow!("--expires-in: {e}"))?;
                    Some(
                        tokens::expires_in("--expires-in", secs, now)
                            .map_err(|e| anyhow::anyhow!("{}", e.detail))?,
                    )
                }
                (None, Some(at)) => {
                    let at = tokens::parse_rfc3339(&at)
                        .map_err(|e| anyhow::anyhow!("--expires-at: {e}"))?;
                    tokens::check_expires_at("--expires-at", at, now)
                        .map_err(|e| anyhow::anyhow!("{}", e.detail))?;
                    Some(at)
                }
                (None, None) => None,
            };
            let db = data.open().await?;
            let new = tokens::NewToken {
                principal,
                name,
                scopes: scopes.clone(),
                expires_at: expiry,
            };
            let minted = tokens::mint(&db, &Actor::cli(), &new).await;
            db.close().await;
            let (id, token) = minted.map_err(|e| match e.field.as_deref() {
                Some(field @ ("name" | "principal")) => anyhow::anyhow!("--{field}: {}", e.detail),
                _ => anyhow::anyhow!("{}", e.detail),
            })?;
            let name = new.name.as_deref().unwrap_or(&new.principal);
            let principal = &new.principal;
            let expiry = expiry.map_or("never expires".to_string(), |at| {
                format!("expires {}", transam_registry::time::rfc3339(at))
            });
            eprintln!(
                "token {id} {name:?} acting for {principal:?} with scopes [{}], {expiry} (shown once; only its sha256 is stored):",
                auth::scopes_to_string(&scopes)
            );
            println!("{token}");
        }
        TokenCommand::List { data } => {
            let db = data.open().await?;
            let all = list_all(&db).await;
            db.close().await;
            print!("{}", token_table(&all?));
        }
        TokenCommand::Revoke { data, id } => {
            let db = data.open().await?;
            let done = tokens::revoke(&db, &Actor::cli(), id).await;
            db.close().await;
            match done.map_err(|e| anyhow::anyhow!("{}", e.detail))? {
                tokens::Revocation::Revoked(_) => println!(
                    "token {id} revoked (a running server refuses it within {} s)",
                    auth::TOKEN_CACHE_TTL.as_secs()
                ),
                tokens::Revocation::AlreadyRevoked(at) => println!(
                    "token {id} was already revoked at {}",
                    transam_registry::time::rfc3339(at)
                ),
            }
        }
    }
    Ok(())
}

/// The newest `limit` records that match `filter`, page by page.
async fn audit_records(
    db: &transam_registry::db::Pool,
    mut filter: audit::AuditFilter,
    limit: usize,
) -> anyhow::Result<Vec<audit::AuditRecord>> {
    let mut all = Vec::new();
    while all.len() < limit {
        let page_size =
            (limit - all.len()).min(transam_registry::pagination::MAX_PAGE_LIMIT as usize);
        filter.limit = Some(page_size as u32);
        let page = audit::list(db, &filter)
            .await
            .map_err(|e| match e.field.as_deref() {
                Some(field @ ("principal" | "object" | "action")) => {
                    anyhow::anyhow!("--{field}: {}", e.detail)
                }
                _ => anyhow::anyhow!("{}", e.detail),
            })?;
        all.extend(page.records);
        match page.next_page_token {
            Some(t) => filter.page_token = Some(t),
            None => break,
        }
    }
    Ok(all)
}

/// The audit records as an aligned table, one line each, header first.
fn audit_table(records: &[audit::AuditRecord]) -> String {
    let columns: [Column<audit::AuditRecord>; 9] = [
        ("ID", |r| r.id.to_string()),
        ("AT", |r| r.at.clone()),
        ("PRINCIPAL", |r| r.principal.clone()),
        ("TOKEN", |r| {
            r.token_id.map_or("-".to_string(), |t| t.to_string())
        }),
        ("ACTION", |r| r.action.clone()),
        ("OBJECT", |r| format!("{} {}", r.object_kind, r.object)),
        ("OUTCOME", |r| r.outcome.clone()),
        ("REQUEST", |r| {
            r.request_id.clone().unwrap_or_else(|| "-".to_string())
        }),
        ("DETAIL", |r| r.detail.clone()),
    ];
    aligned(&columns, records)
}

/// Every token, page by page.
async fn list_all(db: &transam_registry::db::Pool) -> anyhow::Result<Vec<tokens::TokenRecord>> {
    let mut all = Vec::new();
    let mut filter = tokens::TokenFilter {
        limit: Some(transam_registry::pagination::MAX_PAGE_LIMIT),
        page_token: None,
    };
    loop {
        let page = tokens::list(db, &filter)
            .await
            .map_err(|e| anyhow::anyhow!("{}", e.detail))?;
        all.extend(page.tokens);
        match page.next_page_token {
            Some(t) => filter.page_token = Some(t),
            None => return Ok(all),
        }
    }
}

/// The tokens as an aligned table, one line each, header first.
fn token_table(all: &[tokens::TokenRecord]) -> String {
    fn or(t: &Option<String>, none: &str) -> String {
        t.clone().unwrap_or_else(|| none.to_string())
    }
    let columns: [Column<tokens::TokenRecord>; 8] = [
        ("ID", |t| t.id.to_string()),
        ("NAME", |t| format!("{:?}", t.name)),
        ("PRINCIPAL", |t| format!("{:?}", t.principal)),
        ("SCOPES", |t| t.scopes.join(",")),
        ("CREATED", |t| t.created_at.clone()),
        ("LAST USED", |t| or(&t.last_used_at, "never")),
        ("EXPIRES", |t| or(&t.expires_at, "never")),
        ("REVOKED", |t| or(&t.revoked_at, "-")),
    ];
    aligned(&columns, all)
}

/// A table column: its header and how a row's cell is written (side by side, so that a
/// header cannot drift from its cells).
type Column<T> = (&'static str, fn(&T) -> String);

/// `rows` under `columns`' headers, each column padded to its widest cell, two spaces apart.
fn aligned<T>(columns: &[Column<T>], rows: &[T]) -> String {
    let header = columns.iter().map(|(h, _)| h.to_string()).collect();
    let cells = rows
        .iter()
        .map(|r| columns.iter().map(|(_, cell)| cell(r)).collect());
    let table: Vec<Vec<String>> = std::iter::once(header).chain(cells).collect();
    let mut widths = vec![0usize; columns.len()];
    for row in &table {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut out = String::new();
    for row in &table {
        let line: Vec<String> = row
            .iter()
            .zip(&widths)
            .map(|(cell, &w)| format!("{cell:<w$}"))
            .collect();
        out.push_str(line.join("  ").trim_end());
        out.push('\n');
    }
    out
}

/// "3 models (3 blobs, 123 bytes), 2 runs, 4 tokens, schema 20261215000002".
fn summary(m: &transam_registry::backup::Manifest) -> String {
    let count = |t: &str| m.counts.get(t).copied().unwrap_or(0);
    let bytes: u64 = m.blobs.iter().map(|b| b.size_bytes).sum();
    format!(
        "{} models ({} blobs, {bytes} bytes), {} runs, {} tokens, schema {}",
        count("models"),
        m.blobs.len(),
        count("runs"),
        count("tokens"),
        m.database.schema_version
    )
}
