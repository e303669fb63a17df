//! One cursor format for both listings: `/api/v1/models` and `/api/v1/runs` issue and
//! accept the same `page_token`, and refuse one this server could not have issued
//! (garbage, or a well-formed token for id 0 or a negative id) with a 400 problem naming
//! `page_token`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use base64::Engine as _;
use common::model_bytes;
use reqwest::Method;
use serde_json::json;
use transam_testkit::registry::TestRegistry;

fn forged(s: &str) -> String {
    base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(s)
}

#[tokio::test]
async fn both_listings_share_the_token_format_and_refuse_forged_tokens() {
    let reg = TestRegistry::start().await;
    for seed in 1..=2 {
        let r = reg
            .upload(
                model_bytes(seed, 0.1 * seed as f64, 8, &[8], 1),
                "cell=line-1",
            )
            .await;
        assert!(r.status().is_success());
        let body = json!({"target_cell": "cell-7", "instance": {"driver": "sim", "phi": 0.0},
            "sources": [], "method": "scratch", "client_version": "transam 0.1.0", "state_dim": 8});
        let (s, b) = reg
            .send_json(Method::POST, "/api/v1/runs", &reg.cell, &body)
            .await;
        assert_eq!(s, 201, "{b}");
    }

    for (listing, items) in [("/api/v1/models", "models"), ("/api/v1/runs", "runs")] {
        // The first page of one ends at row 2; its token is `id:2` and leads to row 1.
        let (s, page) = reg.get_json(&format!("{listing}?limit=1"), &reg.cell).await;
        assert_eq!(s, 200, "{listing}: {page}");
        let token = page["next_page_token"].as_str().unwrap();
        assert_eq!(token, forged("id:2"), "{listing}");
        let (s, next) = reg
            .get_json(&format!("{listing}?limit=1&page_token={token}"), &reg.cell)
            .await;
        assert_eq!(s, 200, "{listing}: {next}");
        assert_eq!(
            next[items].as_array().unwrap().len(),
            1,
            "{listing}: {next}"
        );
        assert!(next["next_page_token"].is_null(), "{listing}: {next}");

        for token in [
            forged("id:0"),
            forged("id:-1"),
            forged("id:x"),
            "!!!".into(),
        ] {
            let r = reg
                .http
                .get(reg.url(&format!("{listing}?page_token={token}")))
                .bearer_auth(&reg.cell)
                .send()
                .await
                .unwrap();
            assert_eq!(r.status().as_u16(), 400, "{listing} {token}");
            assert_eq!(
                r.headers()["content-type"],
                "application/problem+json",
                "{listing} {token}"
            );
            let b: serde_json::Value = r.json().await.unwrap();
            assert_eq!(b["field"], "page_token", "{listing} {token}: {b}");
            assert_eq!(b["status"], 400, "{listing} {token}: {b}");
        }
    }
}
