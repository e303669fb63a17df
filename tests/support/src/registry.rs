//! The registry in-process on loopback, over a data directory of the test's.
//!
//! [`Server`] is the one way the tests start it (127.0.0.1, a free port, tokens minted
//! straight into its database, graceful stop, restart on the same address and data);
//! [`TestRegistry`] is it for async tests (the server's `#[tokio::test]`s: its own temp
//! dir, the three usual tokens, JSON over reqwest), [`Registry`] for blocking ones (the
//! end-to-end tests: a private runtime, so the blocking client can run on the test
//! thread). With `TRANSAM_TEST_DATABASE=postgres` a server keeps its metadata in a
//! database of the test PostgreSQL cluster ([`crate::postgres`]), one per data directory;
//! with `TRANSAM_TEST_BLOB_STORE=s3` each server keeps its blobs in a bucket of its own on
//! the test process's moto server ([`crate::s3`]).

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use transam_registry::auth::Scope;
use transam_registry::db::DatabaseUrl;
use transam_registry::tokens::create_token;
use transam_registry::{AppState, Config, RunningRegistry};

/// A registry serving a data directory on 127.0.0.1.
pub struct Server {
    config: Config,
    s3: Option<crate::s3::S3Bucket>,
    addr: SocketAddr,
    running: Option<RunningRegistry>,
}

impl Server {
    /// Serves `data` on 127.0.0.1 at a free port; `tweak` adjusts the configuration first.
    pub async fn start(data: &Path, tweak: impl FnOnce(&mut Config)) -> Server {
        let mut config = Config::new(data);
        config.bind = SocketAddr::from(([127, 0, 0, 1], 0));
        let s3 = crate::s3::enabled().then(crate::s3::S3Bucket::new);
        config.blob_store = s3.as_ref().map(crate::s3::S3Bucket::spec);
        tweak(&mut config);
        if config.database_url.is_none() && crate::postgres::enabled() {
            let url = crate::postgres::database_for(&config.data_dir).await;
            config.database_url = Some(DatabaseUrl::parse(&url).unwrap());
        }
        let running = transam_registry::spawn(config.clone()).await.unwrap();
        Server {
            config,
            s3,
            addr: running.addr(),
            running: Some(running),
        }
    }

    /// The bound address (kept over a restart).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// `http://ADDR`.
    pub fn base_url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// The bucket of this server's blobs, when the tests run on S3.
    pub fn s3(&self) -> Option<&crate::s3::S3Bucket> {
        self.s3.as_ref()
    }

    /// The running service's state (database, blob cache).
    pub fn state(&self) -> &AppState {
        self.running().state()
    }

    fn running(&self) -> &RunningRegistry {
        self.running.as_ref().expect("registry is running")
    }

    /// Mints a token with these scopes.
    pub async fn token(&self, name: &str, scopes: &[Scope]) -> String {
        create_token(&self.state().db, name, scopes).await.unwrap()
    }

    /// Graceful shutdown: the port stops answering.
    pub async fn stop(&mut self) {
        if let Some(r) = self.running.take() {
            r.shutdown().await.unwrap();
        }
    }

    /// Serves again on the same address and data directory.
    pub async fn restart(&mut self) {
        let mut config = self.config.clone();
        config.bind = self.addr;
        // The old socket may linger briefly; retry the bind.
        for _ in 0..50 {
            match transam_registry::spawn(config.clone()).await {
                Ok(r) => {
                    self.running = Some(r);
                    return;
                }
                Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        }
        panic!("could not restart the registry on {}", self.addr);
    }
}

/// A registry for async tests, on its own temp dir.
pub struct TestRegistry {
    pub dir: tempfile::TempDir,
    pub server: Server,
    pub http: reqwest::Client,
    /// Tokens: admin, factory line `line-1` (models:write + models:read), cell `cell-7`
    /// (models:read + runs:write); each acts for its name.
    pub admin: String,
    pub writer: String,
    pub cell: String,
}

impl TestRegistry {
    pub async fn start() -> Self {
        Self::start_with(|_| {}).await
    }

    pub async fn start_with(tweak: impl FnOnce(&mut Config)) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let server = Server::start(dir.path(), tweak).await;
        let admin = server.token("admin", &[Scope::Admin]).await;
        let writer = server
            .token("line-1", &[Scope::ModelsWrite, Scope::ModelsRead])
            .await;
        let cell = server
            .token("cell-7", &[Scope::ModelsRead, Scope::RunsWrite])
            .await;
        TestRegistry {
            dir,
            server,
            http: reqwest::Client::new(),
            admin,
            writer,
            cell,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.server.base_url())
    }

    /// POSTs a model file with the writer's token (principal `line-1`: its uploads are
    /// for `cell=line-1`).
    pub async fn upload(&self, bytes: Vec<u8>, query: &str) -> reqwest::Response {
        self.upload_with(&self.writer, bytes, query).await
    }

    /// POSTs a model file with `token` (the admin's uploads for any `cell`).
    pub async fn upload_with(&self, token: &str, bytes: Vec<u8>, query: &str) -> reqwest::Response {
        let url = self.url(&format!("/api/v1/models?{query}"));
        crate::requests::model_upload(&self.http, url, token, bytes)
            .send()
            .await
            .unwrap()
    }

    /// `method` on `path` with `token` and no body.
    pub async fn send(
        &self,
        method: reqwest::Method,
        path: &str,
        token: &str,
    ) -> reqwest::Response {
        let request = self.http.request(method, self.url(path)).bearer_auth(token);
        request.send().await.unwrap()
    }

    /// `method` on `path` with `token` and a body with no content type (for the 415s).
    pub async fn send_untyped(
        &self,
        method: reqwest::Method,
        path: &str,
        token: &str,
        body: &'static str,
    ) -> reqwest::Response {
        let request = self.http.request(method, self.url(path)).bearer_auth(token);
        request.body(body).send().await.unwrap()
    }

    /// GET `path` with `token`: the response, whatever its status.
    pub async fn get(&self, path: &str, token: &str) -> reqwest::Response {
        self.send(reqwest::Method::GET, path, token).await
    }

    /// [`upload`](Self::upload)s a model file that must be accepted (201, or 200 when the
    /// same bytes are already stored): its digest.
    pub async fn upload_model(&self, bytes: Vec<u8>, query: &str) -> String {
        self.upload_model_with(&self.writer, bytes, query).await
    }

    /// [`upload_model`](Self::upload_model) with `token`.
    pub async fn upload_model_with(&self, token: &str, bytes: Vec<u8>, query: &str) -> String {
        let r = self.upload_with(token, bytes, query).await;
        let status = r.status().as_u16();
        let body: serde_json::Value = r.json().await.unwrap();
        assert!(
            status == 201 || status == 200,
            "upload refused: {status} {body}"
        );
        body["digest"].as_str().unwrap().to_string()
    }

    /// GET `path` with `token`: the status and the JSON body (null if there is none).
    pub async fn get_json(&self, path: &str, token: &str) -> (u16, serde_json::Value) {
        let request = self.http.get(self.url(path)).bearer_auth(token);
        status_and_json(request).await
    }

    /// `method` on `path` with `token` and a JSON `body`: the status and the JSON answer.
    pub async fn send_json(
        &self,
        method: reqwest::Method,
        path: &str,
        token: &str,
        body: &serde_json::Value,
    ) -> (u16, serde_json::Value) {
        let request = self.http.request(method, self.url(path)).bearer_auth(token);
        status_and_json(request.json(body)).await
    }

    /// POST `path` with `token` and a JSON `body`: the status and the JSON answer.
    pub async fn post(
        &self,
        path: &str,
        token: &str,
        body: &serde_json::Value,
    ) -> (u16, serde_json::Value) {
        self.send_json(reqwest::Method::POST, path, token, body)
            .await
    }

    /// Number of stored blobs and temp files (objects, on S3).
    pub fn stored_files(&self) -> (usize, usize) {
        if let Some(s3) = self.server.s3() {
            return (s3.keys("blobs/").len(), s3.keys("tmp/").len());
        }
        let blobs = walk(&self.dir.path().join("blobs"));
        let tmp = walk(&self.dir.path().join("tmp"));
        (blobs, tmp)
    }
}

/// Sends `request`: the status and the JSON body (null if there is none).
pub async fn status_and_json(request: reqwest::RequestBuilder) -> (u16, serde_json::Value) {
    let r = request.send().await.unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(serde_json::Value::Null))
}

fn walk(dir: &Path) -> usize {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return 0;
    };
    rd.map(|e| {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            walk(&e.path())
        } else {
            1
        }
    })
    .sum()
}

/// A registry served by a private tokio runtime; the test thread stays outside the
/// runtime so the blocking client can run on it. Stops when dropped.
pub struct Registry {
    runtime: tokio::runtime::Runtime,
    server: Server,
}

impl Registry {
    /// Starts a registry on 127.0.0.1 with a free port and data under `data`.
    pub fn start(data: &Path) -> Registry {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let server = runtime.block_on(Server::start(data, |_| {}));
        Registry { runtime, server }
    }

    /// The bound address (kept over a restart).
    pub fn addr(&self) -> SocketAddr {
        self.server.addr()
    }

    pub fn url(&self) -> String {
        self.server.base_url()
    }

    /// Mints a token with these scopes.
    pub fn token(&self, name: &str, scopes: &[Scope]) -> String {
        self.runtime.block_on(self.server.token(name, scopes))
    }

    /// A token that can do everything a cell and a factory line do.
    pub fn cell_token(&self, name: &str) -> String {
        self.token(
            name,
            &[Scope::ModelsRead, Scope::ModelsWrite, Scope::RunsWrite],
        )
    }

    /// Graceful shutdown: the port stops answering.
    pub fn stop(&mut self) {
        self.runtime.block_on(self.server.stop());
    }

    /// Serves again on the same address and data directory.
    pub fn restart(&mut self) {
        self.runtime.block_on(self.server.restart());
    }

    /// The cell's blocking client for this registry with `token`.
    #[cfg(feature = "cli")]
    pub fn client(&self, token: &str) -> transam::registry::RegistryClient {
        transam::registry::RegistryClient::new(&self.url(), Some(token)).unwrap()
    }
}

impl Drop for Registry {
    fn drop(&mut self) {
        self.stop();
    }
}
