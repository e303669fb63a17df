//! A blocking HTTP client for the registry's `/api/v1` (reqwest). Every failure becomes a
//! [`RegistryError`] that says whether retrying can help (network, 5xx) or not (4xx, a
//! server that is not the registry), with the server's problem+json detail when there is one.

use std::fmt;
use std::time::Duration;

use reqwest::StatusCode;
use reqwest::blocking::{Client, RequestBuilder, Response};
use reqwest::header::{CONTENT_TYPE, ETAG, IF_NONE_MATCH};
use serde::de::DeserializeOwned;
pub use transam_registry_api::auth::WhoAmI;
use transam_registry_api::models::{Lineage, ModelPage, ModelRecord, YankHistory, YankRequest};
use transam_registry_api::runs::{Episode, RunPage, RunRecord};

/// Whether a failed request may succeed when repeated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// No connection, timeout, 5xx: retry later.
    Transient,
    /// The request itself is refused (bad token, missing scope, invalid body, not the registry).
    Permanent,
}

/// A failed registry request.
#[derive(Debug, Clone)]
pub struct RegistryError {
    pub kind: ErrorKind,
    /// HTTP status when the server answered.
    pub status: Option<u16>,
    pub message: String,
}

impl fmt::Display for RegistryError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for RegistryError {}

impl RegistryError {
    pub fn is_transient(&self) -> bool {
        self.kind == ErrorKind::Transient
    }
}

/// Request bodies of the runs API: the registry's own types, so the two cannot drift.
pub use transam_registry_api::runs::{CompleteRun as CompletedRun, CreateRun as NewRun};

/// Filters of `GET /api/v1/models` (the server's `ModelFilter`, as query pairs).
#[derive(Debug, Clone, Default)]
pub struct ModelQuery {
    pub driver: Option<String>,
    pub phi_min: Option<f64>,
    pub phi_max: Option<f64>,
    pub state_dim: Option<usize>,
    pub action_dim: Option<usize>,
    pub tag: Option<String>,
    pub cell: Option<String>,
    /// Also list yanked models (the registry leaves them out by default).
    pub include_yanked: bool,
}

/// What a conditional download found.
pub enum Download {
    /// The cached copy with this ETag is current (304).
    NotModified,
    /// Fresh bytes and the digest the server claims for them.
    Bytes {
        bytes: Vec<u8>,
        claimed_digest: Option<String>,
    },
}

/// A registry at `base` (e.g. `http://127.0.0.1:8080`), with an optional bearer token.
#[derive(Clone)]
pub struct RegistryClient {
    base: String,
    token: Option<String>,
    http: Client,
}

impl RegistryClient {
    pub fn new(base: &str, token: Option<&str>) -> Result<RegistryClient, RegistryError> {
        let base = base.trim().trim_end_matches('/').to_string();
        if !(base.starts_with("http://") || base.starts_with("https://")) {
            return Err(RegistryError {
                kind: ErrorKind::Permanent,
                status: None,
                message: format!("--registry {base:?} is not an http:// URL"),
            });
        }
        let http = Client::builder()
            .connect_timeout(Duration::from_secs(5))
            .timeout(Duration::from_secs(60))
            .build()
            .map_err(|e| RegistryError {
                kind: ErrorKind::Permanent,
                status: None,
                message: format!("building the HTTP client: {e}"),
            })?;
        Ok(RegistryClient {
            base,
            token: token.map(str::to_string),
            http,
        })
    }

    pub fn base_url(&self) -> &str {
        &self.base
    }

    /// The web page of a run.
    pub fn run_page_url(&self, id: i64) -> String {
        format!("{}/runs/{id}", self.base)
    }

    /// The web page of a model.
    pub fn model_page_url(&self, digest: &str) -> String {
        format!("{}/models/{digest}", self.base)
    }

    fn url(&self, path: &str) -> String {
        format!("{}/api/v1{path}", self.base)
    }

    fn auth(&self, req: RequestBuilder) -> RequestBuilder {
        match &self.token {
            Some(t) => req.bearer_auth(t),
            None => req,
        }
    }

    fn send(&self, what: &str, req: RequestBuilder) -> Result<Response, RegistryError> {
        self.auth(req).send().map_err(|e| RegistryError {
            kind: ErrorKind::Transient,
            status: None,
            message: format!(
                "{what}: cannot reach the registry at {}: {}",
                self.base,
                error_chain(&e)
            ),
        })
    }

    /// Turns a non-success response into an error naming what went wrong.
    fn check(&self, what: &str, res: Response) -> Result<Response, RegistryError> {
        let status = res.status();
        if status.is_success() || status == StatusCode::NOT_MODIFIED {
            return Ok(res);
        }
        let content_type = res
            .headers()
            .get(CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
            .to_string();
        let body = res.text().unwrap_or_default();
        let kind = if status.is_server_error() || status == StatusCode::TOO_MANY_REQUESTS {
            ErrorKind::Transient
        } else {
            ErrorKind::Permanent
        };
        let message = if content_type.starts_with("application/problem+json") {
            let problem: serde_json::Value = serde_json::from_str(&body).unwrap_or_default();
            let detail = problem["detail"].as_str().unwrap_or("").to_string();
            let field = problem["field"]
                .as_str()
                .map(|f| format!(" (field {f})"))
                .unwrap_or_default();
            let not_owner = problem["type"] == "urn:transam:problem:not-owner";
            let hint = match status {
                StatusCode::UNAUTHORIZED => " — check --token / TRANSAM_TOKEN",
                // The detail names the owner and the token's principal.
                StatusCode::FORBIDDEN if not_owner => "",
                StatusCode::FORBIDDEN => " — the token lacks the scope this needs",
                _ => "",
            };
            format!("{what}: the registry answered {status}: {detail}{field}{hint}")
        } else {
            let snippet: String = body.chars().take(80).collect();
            format!(
                "{what}: {} does not look like a TRANS-AM registry (HTTP {status}, content type {:?}, body {:?}); \
                 check --registry / TRANSAM_REGISTRY",
                self.base, content_type, snippet
            )
        };
        Err(RegistryError {
            kind,
            status: Some(status.as_u16()),
            message,
        })
    }

    fn json<T: DeserializeOwned>(&self, what: &str, res: Response) -> Result<T, RegistryError> {
        let res = self.check(what, res)?;
        let text = res.text().map_err(|e| RegistryError {
            kind: ErrorKind::Transient,
            status: None,
            message: format!("{what}: reading the response: {}", error_chain(&e)),
        })?;
        serde_json::from_str(&text).map_err(|e| RegistryError {
            kind: ErrorKind::Permanent,
            status: None,
            message: format!(
                "{what}: {} answered something that is not a registry response ({e}); check --registry",
                self.base
            ),
        })
    }

    /// `GET /health`: proves the URL is a registry.
    pub fn health(&self) -> Result<(), RegistryError> {
        let what = "checking the registry";
        let res = self.send(what, self.http.get(format!("{}/health", self.base)))?;
        let v: serde_json::Value = self.json(what, res)?;
        if v.get("status").is_none() {
            return Err(RegistryError {
                kind: ErrorKind::Permanent,
                status: None,
                message: format!(
                    "{what}: {} answered /health without a status; not a TRANS-AM registry",
                    self.base
                ),
            });
        }
        Ok(())
    }

    /// `GET /whoami`: the token's id, name, principal (the line or cell it acts for) and
    /// scopes.
    pub fn whoami(&self) -> Result<WhoAmI, RegistryError> {
        let what = "asking the registry whom the token acts for";
        let res = self.send(what, self.http.get(self.url("/whoami")))?;
        self.json(what, res)
    }

    /// Whether the token holds `scope` (or admin), from [`whoami`](Self::whoami).
    pub fn has_scope(
        &self,
        scope: transam_registry_api::auth::Scope,
    ) -> Result<bool, RegistryError> {
        use transam_registry_api::auth::Scope;
        let me = self.whoami()?;
        Ok(me
            .scopes
            .iter()
            .any(|s| s == scope.as_str() || s == Scope::Admin.as_str()))
    }

    /// `POST /models`: returns the record and whether the bytes were new (201) or known (200).
    /// `run` links an aggregate to the run that learned it (the registry checks the link;
    /// for known bytes it returns the stored record, whatever `run` says).
    pub fn upload(
        &self,
        bytes: Vec<u8>,
        cell: &str,
        description: Option<&str>,
        tags: &[String],
        run: Option<i64>,
    ) -> Result<(ModelRecord, bool), RegistryError> {
        let what = "uploading the model";
        let mut query: Vec<(&str, String)> = vec![("cell", cell.to_string())];
        if let Some(d) = description {
            query.push(("description", d.to_string()));
        }
        if !tags.is_empty() {
            query.push(("tags", tags.join(",")));
        }
        if let Some(run) = run {
            query.push(("run", run.to_string()));
        }
        let req = self
            .http
            .post(self.url("/models"))
            .query(&query)
            .header(CONTENT_TYPE, "application/octet-stream")
            .body(bytes);
        let res = self.send(what, req)?;
        let created = res.status() == StatusCode::CREATED;
        Ok((self.json(what, res)?, created))
    }

    /// `GET /models` with filters, following `next_page_token` to the end.
    pub fn list_models(&self, q: &ModelQuery) -> Result<Vec<ModelRecord>, RegistryError> {
        let what = "listing models";
        let mut pairs: Vec<(&str, String)> = Vec::new();
        if let Some(v) = &q.driver {
            pairs.push(("driver", v.clone()));
        }
        if let Some(v) = q.phi_min {
            pairs.push(("phi_min", v.to_string()));
        }
        if let Some(v) = q.phi_max {
            pairs.push(("phi_max", v.to_string()));
        }
        if let Some(v) = q.state_dim {
            pairs.push(("state_dim", v.to_string()));
        }
        if let Some(v) = q.action_dim {
            pairs.push(("action_dim", v.to_string()));
        }
        if let Some(v) = &q.tag {
            pairs.push(("tag", v.clone()));
        }
        if let Some(v) = &q.cell {
            pairs.push(("cell", v.clone()));
        }
        if q.include_yanked {
            pairs.push(("include_yanked", "true".into()));
        }
        self.all_pages(what, "/models", pairs, |page: ModelPage| {
            (page.models, page.next_page_token)
        })
    }

    /// `GET /models/{ref}`.
    pub fn get_model(&self, reference: &str) -> Result<ModelRecord, RegistryError> {
        let what = format!("looking up model {reference}");
        let res = self.send(
            &what,
            self.http.get(self.url(&format!("/models/{reference}"))),
        )?;
        self.json(&what, res)
    }

    /// `GET /models/{ref}/lineage`: its ancestors and descendants, nearest first.
    pub fn lineage(&self, reference: &str) -> Result<Lineage, RegistryError> {
        let what = format!("looking up the lineage of model {reference}");
        let res = self.send(
            &what,
            self.http
                .get(self.url(&format!("/models/{reference}/lineage"))),
        )?;
        self.json(&what, res)
    }

    /// `PUT /models/{digest}/yank`: the record, now yanked (the registry refuses a model
    /// that is already yanked with 409).
    pub fn yank(&self, digest: &str, reason: &str) -> Result<ModelRecord, RegistryError> {
        let what = format!("yanking model {digest}");
        let body = YankRequest {
            reason: reason.to_string(),
        };
        let req = self
            .http
            .put(self.url(&format!("/models/{digest}/yank")))
            .json(&body);
        let res = self.send(&what, req)?;
        self.json(&what, res)
    }

    /// `DELETE /models/{digest}/yank`: the record, no longer yanked (409 if it was not).
    pub fn unyank(&self, digest: &str) -> Result<ModelRecord, RegistryError> {
        let what = format!("un-yanking model {digest}");
        let req = self
            .http
            .delete(self.url(&format!("/models/{digest}/yank")));
        let res = self.send(&what, req)?;
        self.json(&what, res)
    }

    /// `GET /models/{ref}/yank`: the current yank and every yank and un-yank so far.
    pub fn yank_history(&self, reference: &str) -> Result<YankHistory, RegistryError> {
        let what = format!("reading the yanks of model {reference}");
        let res = self.send(
            &what,
            self.http
                .get(self.url(&format!("/models/{reference}/yank"))),
        )?;
        self.json(&what, res)
    }

    /// `GET /models/{digest}/download`, conditional on `etag` when a cached copy exists.
    pub fn download(&self, digest: &str, etag: Option<&str>) -> Result<Download, RegistryError> {
        let what = format!("downloading model {digest}");
        let mut req = self
            .http
            .get(self.url(&format!("/models/{digest}/download")));
        if let Some(tag) = etag {
            req = req.header(IF_NONE_MATCH, tag);
        }
        let res = self.check(&what, self.send(&what, req)?)?;
        if res.status() == StatusCode::NOT_MODIFIED {
            return Ok(Download::NotModified);
        }
        let claimed_digest = res
            .headers()
            .get("x-content-sha256")
            .or_else(|| res.headers().get(ETAG))
            .and_then(|v| v.to_str().ok())
            .map(|s| s.trim_matches('"').to_string());
        let bytes = res.bytes().map_err(|e| RegistryError {
            kind: ErrorKind::Transient,
            status: None,
            message: format!("{what}: reading the body: {}", error_chain(&e)),
        })?;
        Ok(Download::Bytes {
            bytes: bytes.to_vec(),
            claimed_digest,
        })
    }

    /// `POST /runs`.
    pub fn create_run(&self, run: &NewRun) -> Result<RunRecord, RegistryError> {
        let what = "creating the run";
        let res = self.post_json(what, "/runs", run)?;
        self.json(what, res)
    }

    /// `GET /runs/{id}`.
    pub fn get_run(&self, id: i64) -> Result<RunRecord, RegistryError> {
        let what = format!("reading run {id}");
        let res = self.send(&what, self.http.get(self.url(&format!("/runs/{id}"))))?;
        self.json(&what, res)
    }

    /// `GET /runs` filtered by target cell, driver, φ and method, every page.
    pub fn find_runs(
        &self,
        target_cell: &str,
        driver: &str,
        phi: f64,
        method: &str,
    ) -> Result<Vec<RunRecord>, RegistryError> {
        let what = "listing runs";
        let pairs = vec![
            ("target_cell", target_cell.to_string()),
            ("driver", driver.to_string()),
            ("phi", phi.to_string()),
            ("method", method.to_string()),
        ];
        self.all_pages(what, "/runs", pairs, |page: RunPage| {
            (page.runs, page.next_page_token)
        })
    }

    /// Every item of a paginated list at `path` with the query `pairs`, following the
    /// pages' tokens (500 a page) until the last; `items` takes a page apart.
    fn all_pages<P: serde::de::DeserializeOwned, T>(
        &self,
        what: &str,
        path: &str,
        mut pairs: Vec<(&str, String)>,
        items: impl Fn(P) -> (Vec<T>, Option<String>),
    ) -> Result<Vec<T>, RegistryError> {
        pairs.push(("limit", "500".into()));
        let mut out = Vec::new();
        let mut token: Option<String> = None;
        loop {
            let mut page_pairs = pairs.clone();
            if let Some(t) = &token {
                page_pairs.push(("page_token", t.clone()));
            }
            let res = self.send(what, self.http.get(self.url(path)).query(&page_pairs))?;
            let (page, next) = items(self.json(what, res)?);
            out.extend(page);
            match next {
                Some(t) if Some(&t) != token.as_ref() => token = Some(t),
                _ => break,
            }
        }
        Ok(out)
    }

    /// `POST /runs/{id}/episodes`: true if recorded now, false if it was already there.
    pub fn append_episode(&self, id: i64, episode: &Episode) -> Result<bool, RegistryError> {
        let what = format!("reporting episode {} of run {id}", episode.index);
        let res = self.post_json(&what, &format!("/runs/{id}/episodes"), episode)?;
        let created = res.status() == StatusCode::CREATED;
        let _: serde_json::Value = self.json(&what, res)?;
        Ok(created)
    }

    /// `POST /runs/{id}/complete`.
    pub fn complete_run(&self, id: i64, body: &CompletedRun) -> Result<RunRecord, RegistryError> {
        let what = format!("completing run {id}");
        let res = self.post_json(&what, &format!("/runs/{id}/complete"), body)?;
        self.json(&what, res)
    }

    /// `POST /tokens` (admin): a token acting for `principal` with `scopes`, expiring in
    /// `lifetime_secs`; returns the token (the registry shows it only here).
    pub fn mint_token(
        &self,
        principal: &str,
        scopes: &[transam_registry_api::auth::Scope],
        lifetime_secs: u64,
    ) -> Result<String, RegistryError> {
        let what = format!("minting a token for {principal}");
        let body = serde_json::json!({
            "principal": principal,
            "scopes": scopes.iter().map(|s| s.as_str()).collect::<Vec<_>>(),
            "expires_in_seconds": lifetime_secs,
        });
        let res = self.post_json(&what, "/tokens", &body)?;
        let answer: serde_json::Value = self.json(&what, res)?;
        match answer["token"].as_str() {
            Some(token) => Ok(token.to_string()),
            None => Err(RegistryError {
                kind: ErrorKind::Permanent,
                status: None,
                message: format!("{what}: the answer has no token"),
            }),
        }
    }

    /// `POST path` with a JSON body.
    fn post_json(
        &self,
        what: &str,
        path: &str,
        body: &impl serde::Serialize,
    ) -> Result<Response, RegistryError> {
        self.send(what, self.http.post(self.url(path)).json(body))
    }
}

/// An error with its causes, e.g. "error sending request: connection refused".
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let text = c.to_string();
        if !s.contains(&text) {
            s.push_str(": ");
            s.push_str(&text);
        }
        cur = c.source();
    }
    s
}
