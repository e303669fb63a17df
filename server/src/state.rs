//! The service's configuration ([`Config`], the flags of `transam-registry serve`) and the
//! state every handler shares ([`AppState`]): the database pool, the blob store and its
//! cache, the token cache and the metrics recorder.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use axum::body::Bytes;

use crate::auth::cache::{TOKEN_CACHE_TTL, TokenCache};
use crate::limits::config::LimitsConfig;
use crate::{blob_cache, db, storage};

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
    /// Address to listen on; port 0 picks a free port (the running registry's `addr` is the real one).
    pub bind: SocketAddr,
    /// Largest accepted request body in bytes (413 above).
    pub max_body_bytes: usize,
    /// Whether the HTML web view needs a token with `models:read`.
    pub web_requires_token: bool,
    /// Bound of the in-memory blob cache for downloads, in bytes (0 disables it).
    pub blob_cache_bytes: usize,
    /// Whether `/metrics` needs a token with `metrics:read` (or admin).
    pub metrics_requires_token: bool,
    /// How long a token lookup is cached ([`TOKEN_CACHE_TTL`] by default; zero
    /// disables the cache): the longest a token revoked by another process (the CLI) is
    /// still accepted here.
    pub token_cache_ttl: Duration,
    /// Timeouts, the upload cap and the rate limit (hostile and broken clients).
    pub limits: LimitsConfig,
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
            token_cache_ttl: TOKEN_CACHE_TTL,
            limits: LimitsConfig::default(),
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
    pub tokens: Arc<TokenCache>,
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
