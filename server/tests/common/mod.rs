//! Shared test helpers: an in-process registry on a temp dir, tokens, model files.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::format::{EnvironmentMeta, ModelFile, ModelMetadata, write_model};
use transam_models::params::{BatchNormParams, DenseParams, EnsembleParams, MlpParams, Normalizer};
use transam_registry::auth::{Scope, create_token};
use transam_registry::{Config, RunningRegistry};

pub struct TestRegistry {
    pub dir: tempfile::TempDir,
    pub server: RunningRegistry,
    pub http: reqwest::Client,
    /// Tokens: admin, factory line (models:write + models:read), cell (models:read + runs:write).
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
        let mut config = Config::new(dir.path());
        config.bind = "127.0.0.1:0".parse().unwrap();
        tweak(&mut config);
        let server = transam_registry::spawn(config).await.unwrap();
        let db = &server.state().db;
        let admin = create_token(db, "admin", &[Scope::Admin]).await.unwrap();
        let writer = create_token(db, "line-1", &[Scope::ModelsWrite, Scope::ModelsRead])
            .await
            .unwrap();
        let cell = create_token(db, "cell-7", &[Scope::ModelsRead, Scope::RunsWrite])
            .await
            .unwrap();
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

    pub async fn upload(&self, bytes: Vec<u8>, query: &str) -> reqwest::Response {
        self.http
            .post(self.url(&format!("/api/v1/models?{query}")))
            .bearer_auth(&self.writer)
            .header("content-type", "application/octet-stream")
            .body(bytes)
            .send()
            .await
            .unwrap()
    }

    pub async fn get_json(&self, path: &str, token: &str) -> (u16, serde_json::Value) {
        let r = self
            .http
            .get(self.url(path))
            .bearer_auth(token)
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(serde_json::Value::Null))
    }

    pub async fn send_json(
        &self,
        method: reqwest::Method,
        path: &str,
        token: &str,
        body: &serde_json::Value,
    ) -> (u16, serde_json::Value) {
        let r = self
            .http
            .request(method, self.url(path))
            .bearer_auth(token)
            .json(body)
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(serde_json::Value::Null))
    }

    /// Number of stored blob files and temp files.
    pub fn stored_files(&self) -> (usize, usize) {
        let blobs = walk(&self.dir.path().join("blobs"));
        let tmp = walk(&self.dir.path().join("tmp"));
        (blobs, tmp)
    }
}

fn walk(dir: &std::path::Path) -> usize {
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

/// A random ensemble (seeded) of `members` MLPs D+A → hidden… → D.
pub fn ensemble(seed: u64, d: usize, a: usize, hidden: &[usize], members: usize) -> EnsembleParams {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = |n: usize, scale: f32| -> Vec<f32> {
        (0..n)
            .map(|_| (rng.random::<f32>() - 0.5) * scale)
            .collect()
    };
    let mut ms = Vec::new();
    for _ in 0..members {
        let mut layers = Vec::new();
        let mut norms = Vec::new();
        let mut width = d + a;
        for &h in hidden.iter().chain(std::iter::once(&d)) {
            layers.push(DenseParams {
                inputs: width,
                outputs: h,
                weight: v(width * h, 0.2),
                bias: v(h, 0.1),
            });
            width = h;
        }
        for &h in hidden {
            norms.push(BatchNormParams {
                gamma: vec![1.0; h],
                beta: vec![0.0; h],
                running_mean: v(h, 0.1),
                running_var: vec![1.0; h],
                eps: 1e-5,
            });
        }
        ms.push(MlpParams { layers, norms });
    }
    EnsembleParams {
        state_dim: d,
        action_dim: a,
        members: ms,
        input_norm: Normalizer {
            mean: vec![0.0; d + a],
            std: vec![1.0; d + a],
        },
        target_norm: Normalizer {
            mean: vec![0.0; d],
            std: vec![1.0; d],
        },
    }
}

/// A valid model file for the simulator at `phi`.
pub fn model_bytes(seed: u64, phi: f64, d: usize, hidden: &[usize], members: usize) -> Vec<u8> {
    let params = ensemble(seed, d, 3, hidden, members);
    let env = EnvironmentMeta {
        driver: "sim".into(),
        phi,
        params: serde_json::Map::new(),
    };
    let metadata =
        ModelMetadata::for_params(&params, env, "2026-12-14T00:00:00Z", "registry-tests");
    write_model(&ModelFile { metadata, params }).unwrap()
}

/// Splits a safetensors file into (header JSON, data section).
pub fn split(bytes: &[u8]) -> (String, Vec<u8>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    (
        String::from_utf8(bytes[8..8 + n].to_vec()).unwrap(),
        bytes[8 + n..].to_vec(),
    )
}

/// Reassembles a safetensors file from a header and data.
pub fn join(header: &[u8], data: &[u8]) -> Vec<u8> {
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header);
    out.extend_from_slice(data);
    out
}
