//! The requests the registry tests send most: runs as a cell reports them (a create-run
//! body; a run created, given episodes and completed, each step asserted accepted) and
//! token creation.

use serde_json::{Value, json};

use crate::registry::TestRegistry;

/// A create-run body for a simulator instance with state dimension 8.
pub fn run_body(target_cell: &str, phi: f64, sources: &[String], method: &str) -> Value {
    json!({"target_cell": target_cell, "instance": {"driver": "sim", "phi": phi},
        "sources": sources, "method": method, "client_version": "transam 0.1.0",
        "state_dim": 8})
}

/// An episode body (`index` counts from 1).
pub fn episode(index: u32, ret: f64, success: bool, steps: u32) -> Value {
    json!({"index": index, "return": ret, "success": success, "steps": steps})
}

impl TestRegistry {
    /// Creates a run with the cell's token that must be accepted: its id.
    pub async fn create_run(&self, body: &Value) -> i64 {
        let (s, run) = self.post("/api/v1/runs", &self.cell, body).await;
        assert_eq!(s, 201, "create run refused: {run}");
        run["id"].as_i64().unwrap()
    }

    /// Appends these episodes to run `id`; each must be accepted.
    pub async fn add_episodes(&self, id: i64, episodes: &[Value]) {
        let path = format!("/api/v1/runs/{id}/episodes");
        for e in episodes {
            let (s, b) = self.post(&path, &self.cell, e).await;
            assert_eq!(s, 201, "episode {e} refused: {b}");
        }
    }

    /// Completes run `id` with this θ_agg and its row labels; it must be accepted.
    pub async fn complete_run(&self, id: i64, theta_agg: &Value, row_labels: &[&str]) {
        let body = json!({"theta_agg": theta_agg, "row_labels": row_labels});
        let (s, b) = self
            .post(&format!("/api/v1/runs/{id}/complete"), &self.cell, &body)
            .await;
        assert_eq!(s, 200, "complete refused: {b}");
    }

    /// Asks for a token `name` with these scopes, as `as_token`: the status and the answer.
    pub async fn post_token(&self, as_token: &str, name: &str, scopes: &[&str]) -> (u16, Value) {
        let body = json!({"name": name, "scopes": scopes});
        self.post("/api/v1/tokens", as_token, &body).await
    }

    /// GETs the listing `path?query` with `token` for each `(query, field)` of `cases` and
    /// of the refusals every listing shares (a limit out of range, a forged page token):
    /// each must be a 400 that names `field`.
    pub async fn assert_listing_refuses(&self, path: &str, token: &str, cases: &[(&str, &str)]) {
        let paging = [
            ("limit=0", "limit"),
            ("limit=501", "limit"),
            ("page_token=!!!", "page_token"),
        ];
        for (query, field) in cases.iter().chain(&paging) {
            let (s, b) = self.get_json(&format!("{path}?{query}"), token).await;
            assert_eq!(s, 400, "{path}?{query}: {b}");
            assert_eq!(b["field"], *field, "{path}?{query}: {b}");
        }
    }
}
