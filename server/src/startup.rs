//! Starting and stopping the service: open the blob store and the database (migrations,
//! the orphan sweep), bind, serve in the background ([`spawn`]) or until a signal
//! ([`serve`]), and the periodic upkeep of a running server.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::oneshot;

use crate::auth::cache::TokenCache;
use crate::router::router;
use crate::state::{AppState, Config};
use crate::{blob_cache, connections, db, storage};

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
        tokens: Arc::new(TokenCache::new(config.token_cache_ttl)),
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
