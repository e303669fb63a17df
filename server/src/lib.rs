//! The TRANS-AM model registry (docs/reference.md "Product", "Model files"): source models and transfer runs over HTTP,
//! stored in SQLite (WAL) or PostgreSQL (`db`) with content-addressed blobs, bearer-token auth with scopes,
//! RFC 9457 problem details for every error, an OpenAPI document generated from the
//! handlers, and a server-rendered web view of weight matrices and learning curves.
//!
//! Start it in-process with [`spawn`] (tests, `transam demo`) or run it until a signal
//! with [`serve`]; [`router()`] builds the axum router around an [`AppState`]. `api` (JSON
//! handlers) and `web` (HTML pages) go through the domain modules (`models`, `yanks`,
//! `runs`, `auth`), share the extractors of `extract` and the cursors of `pagination`, and
//! never import each other. `backup` is the `backup` and `restore` commands.

pub mod api;
pub mod auth;
pub mod backup;
pub mod blob_cache;
pub mod connections;
pub mod contract;
pub mod db;
pub mod embedded;
pub mod error;
pub mod extract;
pub mod limits;
pub mod metrics;
pub mod models;
pub mod pagination;
pub mod router;
pub mod runs;
pub mod storage;
pub mod time;
pub mod tokens;
pub mod web;
pub mod yanks;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use axum::body::Bytes;
use tokio::net::TcpListener;
use tokio::sync::oneshot;

pub use error::{ApiError, Problem};
pub use router::router;

/// Default request size limit: 64 MiB (a hidden-200 ensemble of 7 is about 1.3 MB).
pub const DEFAULT_MAX_BODY_BYTES: usize = 64 * 1024 * 1024;

/// Service configuration (flags or environment variables of `transam-registry serve`).
#[derive(Debug, Clone)]
pub struct Config {
    /// Data directory: `registry.db` (unless `database_url` says otherwise), and `blobs/`,
    /// `tmp/` of the default file store.
    pub data_dir: PathBuf,
    /// The metadata database (`--database-url`); `None`: `DIR/registry.db`.
    pub database_url: Option<db::DatabaseUrl>,
    /// `--blob-store`: where model blobs live (`None`: `file://` the data directory).
    pub blob_store: Option<storage::BlobStoreSpec>,
    /// `--blob-sweep-grace-secs`: the sweep removes an unreferenced blob or a temp
    /// upload only once it is older than this (another replica may be uploading it).
    pub blob_sweep_grace: Duration,
    /// Address to listen on; port 0 picks a free port (see [`RunningRegistry::addr`]).
    pub bind: SocketAddr,
    /// Largest accepted request body in bytes (413 above).
    pub max_body_bytes: usize,
    /// Whether the HTML web view needs a token with `models:read`.
    pub web_requires_token: bool,
    /// Bound of the in-memory blob cache for downloads, in bytes (0 disables it).
    pub blob_cache_bytes: usize,
    /// Whether `/metrics` needs a token with `metrics:read` (or admin).
    pub metrics_requires_token: bool,
    /// How long a token lookup is cached ([`auth::TOKEN_CACHE_TTL`] by default; zero
    /// disables the cache): the longest a token revoked by another process (the CLI) is
    /// still accepted here.
    pub token_cache_ttl: Duration,
    /// Timeouts, the upload cap and the rate limit (hostile and broken clients).
    pub limits: limits::LimitsConfig,
}

impl Config {
    pub fn new(data_dir: impl Into<PathBuf>) -> Self {
        Config {
            data_dir: data_dir.into(),
            database_url: None,
            blob_store: None,
            blob_sweep_grace: storage::DEFAULT_SWEEP_GRACE,
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            web_requires_token: false,
            blob_cache_bytes: blob_cache::DEFAULT_BLOB_CACHE_BYTES,
            metrics_requires_token: false,
            token_cache_ttl: auth::TOKEN_CACHE_TTL,
            limits: limits::LimitsConfig::default(),
        }
    }

    /// The database this configuration names (the default: `DIR/registry.db`).
    pub fn database(&self) -> db::DatabaseUrl {
        self.database_url
            .clone()
            .unwrap_or_else(|| db::DatabaseUrl::sqlite_in(&self.data_dir))
    }

    /// The blob store in use: `--blob-store`, else the data directory's.
    pub fn blob_store_spec(&self) -> storage::BlobStoreSpec {
        self.blob_store
            .clone()
            .unwrap_or_else(|| storage::BlobStoreSpec::File(self.data_dir.clone()))
    }
}

/// Shared state handed to every handler.
#[derive(Clone)]
pub struct AppState {
    pub config: Arc<Config>,
    pub db: db::Pool,
    pub blobs: Arc<storage::BlobStore>,
    pub tokens: Arc<auth::TokenCache>,
    pub blob_cache: Arc<blob_cache::BlobCache>,
    pub metrics: Arc<crate::metrics::Metrics>,
}

impl AppState {
    /// The bytes of a registered model's blob, from the cache or else from disk (then
    /// cached). Callers must have checked that `digest` is a registered model: the cache
    /// relies on holding nothing else.
    pub async fn model_blob(
        &self,
        digest: &storage::Sha256Hex,
    ) -> Result<Bytes, storage::StoreError> {
        match self.blob_cache.get(digest) {
            Some(bytes) => Ok(bytes),
            None => self.load_blob(digest).await,
        }
    }

    /// Reads a registered model's blob from the store and caches it (after a cache miss).
    pub async fn load_blob(
        &self,
        digest: &storage::Sha256Hex,
    ) -> Result<Bytes, storage::StoreError> {
        let bytes = self.blobs.read(digest).await?;
        self.blob_cache.insert(digest.clone(), bytes.clone());
        Ok(bytes)
    }
}

/// Why the service could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("data directory {path}: {source}")]
    DataDir {
        path: String,
        source: std::io::Error,
    },
    /// The database could not be opened: unreachable, credentials refused, …
    #[error("--database-url {url}: cannot open the database: {source}")]
    Database { url: String, source: sqlx::Error },
    /// The blob store cannot be opened or does not answer (the message names
    /// `--blob-store`).
    #[error("{0}")]
    BlobStore(String),
    /// A query failed after start-up began (the blob sweep's read).
    #[error("database: {0}")]
    Query(#[from] sqlx::Error),
    #[error("--database-url {url}: migrations: {source}")]
    Migrate {
        url: String,
        source: sqlx::migrate::MigrateError,
    },
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("server: {0}")]
    Serve(std::io::Error),
}

/// Creates the data directory if needed, opens the database (`url`, by default SQLite in
/// `DIR/registry.db`) and applies migrations. Safe to run while a server uses the same
/// database (`migrate`, `token create`).
pub async fn open_database(
    data_dir: &std::path::Path,
    url: Option<&db::DatabaseUrl>,
) -> Result<db::Pool, StartError> {
    std::fs::create_dir_all(data_dir).map_err(|source| StartError::DataDir {
        path: data_dir.display().to_string(),
        source,
    })?;
    let url = url
        .cloned()
        .unwrap_or_else(|| db::DatabaseUrl::sqlite_in(data_dir));
    let db = db::open(&url)
        .await
        .map_err(|source| StartError::Database {
            url: url.redacted(),
            source,
        })?;
    if let Err(source) = db::migrate(&db, &url).await {
        db.close().await;
        return Err(StartError::Migrate {
            url: url.redacted(),
            source,
        });
    }
    Ok(db)
}

/// Opens the blob store (and checks that it answers: nothing else is started if it does
/// not), then [`open_database`], then sweeps leftovers of interrupted uploads older than
/// the sweep grace (temp uploads, unreferenced blobs). Several servers may share one
/// store; the sweep grace keeps them from removing each other's uploads in progress.
pub async fn open(config: Config) -> Result<AppState, StartError> {
    let blobs = storage::BlobStore::connect(&config.blob_store_spec(), config.blob_sweep_grace)
        .await
        .map_err(StartError::BlobStore)?;
    let db = open_database(&config.data_dir, config.database_url.as_ref()).await?;
    sweep(&db, &blobs).await?;
    Ok(AppState {
        db,
        blobs: Arc::new(blobs),
        tokens: Arc::new(auth::TokenCache::new(config.token_cache_ttl)),
        blob_cache: Arc::new(blob_cache::BlobCache::new(config.blob_cache_bytes)),
        metrics: Arc::new(crate::metrics::Metrics::new()),
        config: Arc::new(config),
    })
}

/// One orphan sweep of the blob store against the database's digests.
pub async fn sweep(db: &db::Pool, blobs: &storage::BlobStore) -> Result<(), StartError> {
    // The digests are read before the store is listed: a blob whose row is inserted in
    // between is younger than the grace, so it is not removed.
    let referenced = db::all_digests(db).await?;
    let (tmp, orphans) = blobs
        .sweep(&referenced)
        .await
        .map_err(|e| StartError::BlobStore(format!("--blob-store {}: sweep: {e}", blobs.spec())))?;
    if tmp + orphans > 0 {
        tracing::warn!(
            temp_files = tmp,
            orphan_blobs = orphans,
            "removed leftovers of interrupted uploads"
        );
    }
    Ok(())
}

/// How often a running server sweeps its blob store again (uploads that failed on
/// another replica, or here, after start-up): the grace, at least a minute.
fn sweep_interval(grace: Duration) -> Duration {
    grace.max(Duration::from_secs(60))
}

/// A registry running in the background.
pub struct RunningRegistry {
    addr: SocketAddr,
    state: AppState,
    stop: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<Result<(), std::io::Error>>,
}

impl RunningRegistry {
    /// The bound address (the real port when the config asked for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// `http://ADDR`.
    pub fn base_url(&self) -> String {
        format!("http://{}", self.addr)
    }

    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Graceful shutdown: stops accepting, finishes in-flight requests.
    pub async fn shutdown(mut self) -> Result<(), StartError> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        match self.task.await {
            Ok(r) => r.map_err(StartError::Serve),
            Err(e) => Err(StartError::Serve(std::io::Error::other(e))),
        }
    }
}

/// Opens the data directory, binds, and serves in a background task.
pub async fn spawn(config: Config) -> Result<RunningRegistry, StartError> {
    let bind = config.bind;
    let state = open(config).await?;
    let listener = TcpListener::bind(bind)
        .await
        .map_err(|source| StartError::Bind { addr: bind, source })?;
    let addr = listener
        .local_addr()
        .map_err(|source| StartError::Bind { addr: bind, source })?;
    let (stop, stopped) = oneshot::channel::<()>();
    let app = router(state.clone());
    let metrics = state.metrics.clone();
    let upkeep = tokio::spawn(async move {
        let mut every = tokio::time::interval(crate::metrics::UPKEEP_INTERVAL);
        loop {
            every.tick().await;
            metrics.upkeep();
        }
    });
    let sweeper = {
        let state = state.clone();
        tokio::spawn(async move {
            let mut every = tokio::time::interval(sweep_interval(state.config.blob_sweep_grace));
            every.tick().await; // The first tick is immediate: open() has just swept.
            loop {
                every.tick().await;
                if let Err(e) = sweep(&state.db, &state.blobs).await {
                    tracing::warn!(error = %e, "blob sweep failed");
                }
            }
        })
    };
    let header_timeout = state.config.limits.header_timeout;
    let task = tokio::spawn(async move {
        let served = connections::serve(listener, app, header_timeout, async move {
            let _ = stopped.await;
        })
        .await;
        upkeep.abort();
        sweeper.abort();
        served
    });
    tracing::info!(%addr, "transam-registry listening");
    Ok(RunningRegistry {
        addr,
        state,
        stop: Some(stop),
        task,
    })
}

/// Runs the registry until SIGINT or SIGTERM. `on_bound` receives the bound address.
pub async fn serve(config: Config, on_bound: impl FnOnce(SocketAddr)) -> Result<(), StartError> {
    let running = spawn(config).await?;
    on_bound(running.addr());
    shutdown_signal().await;
    running.shutdown().await
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}
