//! The TRANS-AM model registry (docs/reference.md "Product", "Model files"): source models and transfer runs over HTTP,
//! stored in SQLite (WAL) or PostgreSQL (`db`) with content-addressed blobs, bearer-token auth with scopes,
//! RFC 9457 problem details for every error, an OpenAPI document generated from the
//! handlers, and a server-rendered web view of weight matrices and learning curves.
//!
//! Start it in-process with [`spawn`] (tests, `transam demo`) or run it until a signal
//! with [`serve`] (both in `startup`); [`router()`] builds the axum router around an
//! [`AppState`] (`state`, with the [`Config`]). `api` (JSON
//! handlers) and `web` (HTML pages) go through the domain modules (`models`, `yanks`,
//! `runs`, `auth`), share the extractors of `extract` and the cursors of `pagination`, and
//! never import each other. `backup` is the `backup` and `restore` commands.

pub mod api;
pub mod audit;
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
pub mod lineage;
pub mod metrics;
pub mod models;
pub mod ownership;
pub mod pagination;
pub mod request_id;
pub mod router;
pub mod runs;
pub mod startup;
pub mod state;
pub mod storage;
pub mod time;
pub mod tokens;
pub mod web;
pub mod yanks;

pub use error::{ApiError, Problem};
pub use router::router;
pub use startup::{RunningRegistry, StartError, open, open_database, serve, spawn, sweep};
pub use state::{AppState, Config, DEFAULT_MAX_BODY_BYTES};
