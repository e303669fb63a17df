//! A registry inside another program: the one entry point the `transam demo` uses. It owns
//! its runtime, so the caller stays synchronous and needs neither tokio nor the database.

use std::net::SocketAddr;
use std::path::PathBuf;

use crate::auth::Scope;
use crate::startup::{RunningRegistry, StartError};
use crate::state::Config;
use crate::tokens::create_token;

/// A registry serving on its own runtime (one worker thread) until shut down.
pub struct EmbeddedRegistry {
    runtime: tokio::runtime::Runtime,
    running: RunningRegistry,
}

impl EmbeddedRegistry {
    /// Opens (or creates) `data_dir`, runs the migrations and binds `bind` (port 0: any
    /// free port).
    pub fn start(data_dir: impl Into<PathBuf>, bind: SocketAddr) -> Result<Self, StartError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(StartError::Serve)?;
        let mut config = Config::new(data_dir);
        config.bind = bind;
        let running = runtime.block_on(crate::startup::spawn(config))?;
        Ok(EmbeddedRegistry { runtime, running })
    }

    /// `http://ADDR`, with the real port.
    pub fn base_url(&self) -> String {
        self.running.base_url()
    }

    /// Mints a token named `name` with `scopes` straight in the database (what
    /// `transam-registry token create` does); returns the secret, shown only here.
    pub fn mint_token(&self, name: &str, scopes: &[Scope]) -> Result<String, String> {
        let db = self.running.state().db.clone();
        self.runtime
            .block_on(create_token(&db, name, scopes))
            .map_err(|e| e.detail)
    }

    /// Serves until Ctrl-C, then shuts down gracefully.
    pub fn serve_until_ctrl_c(self) -> Result<(), StartError> {
        self.runtime.block_on(async {
            let _ = tokio::signal::ctrl_c().await;
        });
        self.shutdown()
    }

    /// Stops accepting and finishes in-flight requests.
    pub fn shutdown(self) -> Result<(), StartError> {
        let EmbeddedRegistry { runtime, running } = self;
        runtime.block_on(running.shutdown())
    }
}
