//! One cursor format for both listings: `/api/v1/models` and `/api/v1/runs` issue and
//! accept the same `page_token` (the decimal id of a page's last row), and refuse anything
//! else (garbage, id 0, a sign or a leading zero, the old base64 tokens) with a 400 problem
//! naming `page_token`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::model_bytes;
use transam_testkit::registry::TestRegistry;
use transam_testkit::requests::run_body;

#[tokio::test]
async fn both_listings_share_the_token_format_and_refuse_other_tokens() {
    let reg = TestRegistry::start().await;
    for seed in 1..=2 {
        let r = reg
            .upload(
                model_bytes(seed, 0.1 * seed as f64, 8, &[8], 1),
                "cell=line-1",
            )
            .await;
        assert!(r.status().is_success());
        reg.create_run(&run_body("cell-7", 0.0, &[], "scratch"))
            .await;
    }

    for (listing, items) in [("/api/v1/models", "models"), ("/api/v1/runs", "runs")] {
        // The first page of one ends at row 2; its token is `2` and leads to row 1.
        let (s, page) = reg.get_json(&format!("{listing}?limit=1"), &reg.cell).await;
        assert_eq!(s, 200, "{listing}: {page}");
        let token = page["next_page_token"].as_str().unwrap();
        assert_eq!(token, "2", "{listing}");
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

        for token in ["0", "-1", "02", "x", "aWQ6Mg", "!!!"] {
            let r = reg
                .get(&format!("{listing}?page_token={token}"), &reg.cell)
                .await;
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
