//! Transfer runs: create, append, complete, validation, immutability, listing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::model_bytes;
use reqwest::Method;
use serde_json::{Value, json};
use transam_testkit::registry::TestRegistry;

async fn upload(reg: &TestRegistry, seed: u64, phi: f64, d: usize) -> String {
    // The admin uploads for any line.
    let r = reg
        .upload_with(
            &reg.admin,
            model_bytes(seed, phi, d, &[8], 1),
            &format!("cell=line-{seed}"),
        )
        .await;
    assert!(r.status().is_success());
    let m: Value = r.json().await.unwrap();
    m["digest"].as_str().unwrap().to_string()
}

fn create_body(sources: &[String], method: &str) -> Value {
    json!({
        "target_cell": "cell-7",
        "instance": {"driver": "sim", "phi": 0.0, "params": {"seed": 3}},
        "sources": sources,
        "method": method,
        "client_version": "transam 0.1.0",
        "state_dim": 8
    })
}

fn ep(i: u32, ret: f64, success: bool) -> Value {
    json!({"index": i, "return": ret, "success": success, "steps": 100})
}

#[tokio::test]
async fn run_lifecycle() {
    let reg = TestRegistry::start().await;
    let a = upload(&reg, 1, -0.3, 8).await;
    let b = upload(&reg, 2, 0.3, 8).await;
    let (s, run) = reg
        .post(
            "/api/v1/runs",
            &reg.cell,
            &create_body(&[a.clone(), b.clone()], "transam"),
        )
        .await;
    assert_eq!(s, 201, "{run}");
    assert_eq!(run["status"], "running");
    assert_eq!(run["sources"][0]["digest"], a);
    assert_eq!(run["sources"][1]["phi"], 0.3);
    let id = run["id"].as_i64().unwrap();
    let eps = format!("/api/v1/runs/{id}/episodes");

    reg.add_episodes(id, &[ep(1, -40.0, false), ep(2, -30.0, false)])
        .await;
    // Retry of the last one, identical: idempotent.
    let (s, r) = reg
        .send_json(Method::POST, &eps, &reg.cell, &ep(2, -30.0, false))
        .await;
    assert_eq!(s, 200);
    assert_eq!(r["episodes"].as_array().unwrap().len(), 2);
    // Same index, other content; a gap; an old index: 409.
    for bad in [ep(2, -31.0, false), ep(4, -1.0, true), ep(1, -40.0, false)] {
        let (s, b) = reg.send_json(Method::POST, &eps, &reg.cell, &bad).await;
        assert_eq!(s, 409, "{bad}: {b}");
        assert_eq!(b["type"], "urn:transam:problem:conflict");
    }
    reg.add_episodes(id, &[ep(3, -5.0, true), ep(4, -2.0, true)])
        .await;

    let complete = format!("/api/v1/runs/{id}/complete");
    let labels = json!(["line-1 φ=-0.3", "line-2 φ=+0.3", "aux"]);
    let theta = |rows: usize, cols: usize| -> Value {
        json!(
            (0..rows)
                .map(|r| (0..cols).map(|c| 0.1 * (r + c) as f64).collect::<Vec<_>>())
                .collect::<Vec<_>>()
        )
    };
    // Wrong shapes: K rows instead of K+1; a short row.
    let (s, b) = reg
        .post(
            &complete,
            &reg.cell,
            &json!({"theta_agg": theta(2, 8), "row_labels": labels}),
        )
        .await;
    assert_eq!(s, 422, "{b}");
    assert_eq!(b["field"], "theta_agg");
    assert!(b["detail"].as_str().unwrap().contains("K = 2"));
    let mut short = theta(3, 8);
    short[1].as_array_mut().unwrap().pop();
    let (s, b) = reg
        .post(
            &complete,
            &reg.cell,
            &json!({"theta_agg": short, "row_labels": labels}),
        )
        .await;
    assert_eq!(s, 422);
    assert_eq!(b["field"], "theta_agg[1]");
    // Claims that disagree with the episodes.
    let (s, b) = reg
        .post(
            &complete,
            &reg.cell,
            &json!({"theta_agg": theta(3, 8), "row_labels": labels, "first_success": 2}),
        )
        .await;
    assert_eq!(s, 422);
    assert_eq!(b["field"], "first_success");
    // NaN is not JSON: a 400 problem, not a crash.
    let r = reg
        .http
        .post(reg.url(&complete))
        .bearer_auth(&reg.cell)
        .header("content-type", "application/json")
        .body(r#"{"theta_agg": [[NaN]], "row_labels": ["aux"]}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
    assert_eq!(r.headers()["content-type"], "application/problem+json");

    let body = json!({"theta_agg": theta(3, 8), "row_labels": labels, "first_success": 3,
        "success_up_to": {"5": 1.0, "10": 1.0, "15": 1.0, "20": 1.0}});
    let (s, done) = reg
        .send_json(Method::POST, &complete, &reg.cell, &body)
        .await;
    assert_eq!(s, 200, "{done}");
    assert_eq!(done["status"], "completed");
    assert_eq!(done["first_success"], 3);
    assert_eq!(done["success_up_to"]["5"], 1.0);
    assert_eq!(done["theta_agg"][2][7], 0.9);
    // Identical retry is fine; anything else on a completed run is 409.
    assert_eq!(
        reg.send_json(Method::POST, &complete, &reg.cell, &body)
            .await
            .0,
        200
    );
    let (s, _) = reg
        .send_json(Method::POST, &complete, &reg.cell, &json!({"theta_agg": theta(3, 8).as_array().unwrap().iter().map(|r| r.as_array().unwrap().iter().map(|v| v.as_f64().unwrap() + 1.0).collect::<Vec<_>>()).collect::<Vec<_>>(), "row_labels": labels}))
        .await;
    assert_eq!(s, 409);
    let (s, _) = reg
        .send_json(Method::POST, &eps, &reg.cell, &ep(5, -1.0, true))
        .await;
    assert_eq!(s, 409);

    let (s, got) = reg.get_json(&format!("/api/v1/runs/{id}"), &reg.cell).await;
    assert_eq!(s, 200);
    assert_eq!(got["episodes"].as_array().unwrap().len(), 4);
    assert_eq!(got["episodes"][2]["success"], true);

    // Listing by target.
    let (_, scratch) = reg
        .post("/api/v1/runs", &reg.cell, &create_body(&[], "scratch"))
        .await;
    let sid = scratch["id"].as_i64().unwrap();
    let (s, _) = reg
        .post(
            &format!("/api/v1/runs/{sid}/complete"),
            &reg.cell,
            &json!({"theta_agg": theta(1, 8), "row_labels": ["aux"]}),
        )
        .await;
    assert_eq!(s, 200);
    let (_, page) = reg
        .get_json("/api/v1/runs?driver=sim&phi=0.0", &reg.cell)
        .await;
    let ids: Vec<i64> = page["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["id"].as_i64().unwrap())
        .collect();
    assert_eq!(ids, vec![sid, id]);
    let (_, page) = reg
        .get_json("/api/v1/runs?driver=sim&phi=0.3", &reg.cell)
        .await;
    assert!(page["runs"].as_array().unwrap().is_empty());
    let (_, page) = reg.get_json("/api/v1/runs?method=scratch", &reg.cell).await;
    assert_eq!(page["runs"].as_array().unwrap().len(), 1);
    let (_, page) = reg.get_json("/api/v1/runs?limit=1", &reg.cell).await;
    let t = page["next_page_token"].as_str().unwrap();
    let (_, page2) = reg
        .get_json(&format!("/api/v1/runs?limit=1&page_token={t}"), &reg.cell)
        .await;
    assert_eq!(page2["runs"][0]["id"], id);
    // Tokens this server never issued: tests/pagination.rs (both listings).
}

#[tokio::test]
async fn run_creation_validation() {
    let reg = TestRegistry::start().await;
    let a = upload(&reg, 1, -0.3, 8).await;
    let small = upload(&reg, 2, 0.3, 4).await;
    let unknown = "ab".repeat(32);
    let cases: Vec<(Value, &str)> = vec![
        (
            create_body(std::slice::from_ref(&unknown), "transam"),
            "sources[0]",
        ),
        (
            create_body(&[a.clone(), small.clone()], "transam"),
            "sources[1]",
        ),
        (
            create_body(&[a.clone(), a.clone()], "transam"),
            "sources[1]",
        ),
        (create_body(&["../etc".into()], "transam"), "sources[0]"),
        (create_body(&[], "transam"), "sources"),
        (create_body(std::slice::from_ref(&a), "scratch"), "sources"),
        (create_body(std::slice::from_ref(&a), "magic"), "method"),
        (
            {
                let mut b = create_body(std::slice::from_ref(&a), "transam");
                b["state_dim"] = json!(0);
                b
            },
            "state_dim",
        ),
    ];
    for (body, field) in cases {
        let (s, b) = reg
            .send_json(Method::POST, "/api/v1/runs", &reg.cell, &body)
            .await;
        assert_eq!(s, 422, "{body}: {b}");
        assert_eq!(b["field"], field, "{b}");
        assert_eq!(b["type"], "urn:transam:problem:invalid-field");
    }
    // Unknown fields and wrong types are 4xx problems too.
    let mut extra = create_body(std::slice::from_ref(&a), "transam");
    extra["colour"] = json!("red");
    let (s, b) = reg
        .send_json(Method::POST, "/api/v1/runs", &reg.cell, &extra)
        .await;
    assert_eq!(s, 422, "{b}");
    let mut wrong = create_body(std::slice::from_ref(&a), "transam");
    wrong["state_dim"] = json!("eight");
    let (s, _) = reg
        .send_json(Method::POST, "/api/v1/runs", &reg.cell, &wrong)
        .await;
    assert_eq!(s, 422);
    // A writer without runs:write may not report.
    let one_source = create_body(std::slice::from_ref(&a), "transam");
    let (s, _) = reg.post("/api/v1/runs", &reg.writer, &one_source).await;
    assert_eq!(s, 403);
    let (_, page) = reg.get_json("/api/v1/runs", &reg.cell).await;
    assert!(page["runs"].as_array().unwrap().is_empty());
    let (s, _) = reg
        .post("/api/v1/runs/999/episodes", &reg.cell, &ep(1, 0.0, false))
        .await;
    assert_eq!(s, 404);
}

fn best_fit(candidates: &[(&str, f64)]) -> Value {
    json!({
        "method": "best-fit",
        "seed": 7,
        "transitions": 99,
        "candidates": candidates
            .iter()
            .enumerate()
            .map(|(i, (d, e))| json!({"rank": i + 1, "digest": d, "one_step_error": e}))
            .collect::<Vec<_>>()
    })
}

#[tokio::test]
async fn a_source_selection_is_stored_returned_and_validated() {
    let reg = TestRegistry::start().await;
    let a = upload(&reg, 1, -0.3, 8).await;
    let b = upload(&reg, 2, 0.3, 8).await;
    let c = upload(&reg, 3, 0.9, 8).await;

    // Accepted and returned: every candidate with its cell, φ, error, and θ_agg row.
    let mut body = create_body(&[b.clone(), a.clone()], "transam");
    body["selection"] = best_fit(&[(&a, 0.0125), (&b, 0.02), (&c, 0.5)]);
    let (s, run) = reg
        .send_json(Method::POST, "/api/v1/runs", &reg.cell, &body)
        .await;
    assert_eq!(s, 201, "{run}");
    let id = run["id"].as_i64().unwrap();
    let (s, got) = reg.get_json(&format!("/api/v1/runs/{id}"), &reg.cell).await;
    assert_eq!(s, 200);
    let sel = &got["selection"];
    assert_eq!(sel["method"], "best-fit");
    assert_eq!(
        (sel["seed"].as_u64(), sel["transitions"].as_u64()),
        (Some(7), Some(99))
    );
    let cands = sel["candidates"].as_array().unwrap();
    assert_eq!(cands.len(), 3);
    assert_eq!(
        cands
            .iter()
            .map(|c| c["digest"].as_str().unwrap())
            .collect::<Vec<_>>(),
        [a.as_str(), b.as_str(), c.as_str()]
    );
    assert_eq!(cands[0]["rank"], 1);
    assert_eq!(cands[0]["one_step_error"], 0.0125);
    assert_eq!(cands[0]["cell"], "line-1");
    assert_eq!(cands[1]["phi"], 0.3);
    // b is θ_agg row 0, a row 1, c unused.
    assert_eq!(cands[0]["source_position"], 1);
    assert_eq!(cands[1]["source_position"], 0);
    assert_eq!(cands[2]["source_position"], Value::Null);
    // Listing returns it too; a run without one has none.
    let one_source = create_body(std::slice::from_ref(&a), "transam");
    let (_, plain) = reg.post("/api/v1/runs", &reg.cell, &one_source).await;
    assert_eq!(plain["selection"], Value::Null);
    let (_, page) = reg.get_json("/api/v1/runs", &reg.cell).await;
    assert_eq!(page["runs"][1]["selection"]["candidates"][2]["digest"], c);
    // nearest and explicit carry no errors.
    let mut near = create_body(std::slice::from_ref(&b), "no-aux");
    near["selection"] = json!({"method": "nearest", "candidates": [
        {"rank": 1, "digest": b}, {"rank": 2, "digest": a}]});
    let (s, r) = reg
        .send_json(Method::POST, "/api/v1/runs", &reg.cell, &near)
        .await;
    assert_eq!(s, 201, "{r}");
    assert_eq!(r["selection"]["method"], "nearest");
    assert_eq!(
        r["selection"]["candidates"][1]["one_step_error"],
        Value::Null
    );

    // Bad values: 422 problem+json naming the field, and nothing stored.
    let unknown = "ab".repeat(32);
    let with = |sources: &[String], method: &str, selection: Value| {
        let mut body = create_body(sources, method);
        body["selection"] = selection;
        body
    };
    let two = [b.clone(), a.clone()];
    let mut cases: Vec<(Value, &str)> = vec![
        (
            with(&two, "transam", best_fit(&[(&a, 0.1), (&b, -0.5)])),
            "selection.candidates[1].one_step_error",
        ),
        (
            with(&two, "transam", best_fit(&[(&a, 0.3), (&b, 0.2)])),
            "selection.candidates[1].one_step_error",
        ),
        (
            with(&two, "transam", best_fit(&[(&a, 0.1), ("ABC", 0.2)])),
            "selection.candidates[1].digest",
        ),
        (
            with(
                &two,
                "transam",
                best_fit(&[(&a, 0.1), (&b, 0.2), (&unknown, 0.3)]),
            ),
            "selection.candidates[2].digest",
        ),
        (
            with(&two, "transam", best_fit(&[(&a, 0.1), (&a, 0.2)])),
            "selection.candidates[1].digest",
        ),
        (
            with(&two, "transam", best_fit(&[(&a, 0.1), (&c, 0.2)])),
            "selection.candidates",
        ),
        (with(&two, "transam", best_fit(&[])), "selection.candidates"),
        (with(&[], "scratch", best_fit(&[(&a, 0.1)])), "selection"),
    ];
    let mut gap = best_fit(&[(&a, 0.1), (&b, 0.2)]);
    gap["candidates"][1]["rank"] = json!(3);
    cases.push((with(&two, "transam", gap), "selection.candidates[1].rank"));
    let mut no_error = best_fit(&[(&a, 0.1), (&b, 0.2)]);
    no_error["candidates"][0]
        .as_object_mut()
        .unwrap()
        .remove("one_step_error");
    cases.push((
        with(&two, "transam", no_error),
        "selection.candidates[0].one_step_error",
    ));
    let mut method = best_fit(&[(&a, 0.1), (&b, 0.2)]);
    method["method"] = json!("lucky");
    cases.push((with(&two, "transam", method), "selection.method"));
    let mut no_seed = best_fit(&[(&a, 0.1), (&b, 0.2)]);
    no_seed.as_object_mut().unwrap().remove("seed");
    cases.push((with(&two, "transam", no_seed), "selection.seed"));
    let mut huge_seed = best_fit(&[(&a, 0.1), (&b, 0.2)]);
    huge_seed["seed"] = json!(u64::MAX);
    cases.push((with(&two, "transam", huge_seed), "selection.seed"));
    let mut zero = best_fit(&[(&a, 0.1), (&b, 0.2)]);
    zero["transitions"] = json!(0);
    cases.push((with(&two, "transam", zero), "selection.transitions"));
    cases.push((
        with(
            &two,
            "transam",
            json!({"method": "nearest", "candidates": [
                {"rank": 1, "digest": b, "one_step_error": 0.1}, {"rank": 2, "digest": a}]}),
        ),
        "selection.candidates[0].one_step_error",
    ));
    cases.push((
        with(
            &two,
            "transam",
            json!({"method": "explicit", "seed": 3, "candidates": [
                {"rank": 1, "digest": b}, {"rank": 2, "digest": a}]}),
        ),
        "selection.seed",
    ));
    let (_, before) = reg.get_json("/api/v1/runs?limit=500", &reg.cell).await;
    for (body, field) in cases {
        let r = reg
            .http
            .post(reg.url("/api/v1/runs"))
            .bearer_auth(&reg.cell)
            .json(&body)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 422, "{body}");
        assert_eq!(r.headers()["content-type"], "application/problem+json");
        let p: Value = r.json().await.unwrap();
        assert_eq!(p["field"], field, "{body}: {p}");
        assert_eq!(p["type"], "urn:transam:problem:invalid-field");
    }
    // An unknown key inside the selection is refused like any other.
    let mut extra = best_fit(&[(&a, 0.1), (&b, 0.2)]);
    extra["colour"] = json!("red");
    let (s, _) = reg
        .post("/api/v1/runs", &reg.cell, &with(&two, "transam", extra))
        .await;
    assert_eq!(s, 422);
    let (_, after) = reg.get_json("/api/v1/runs?limit=500", &reg.cell).await;
    assert_eq!(
        before["runs"].as_array().unwrap().len(),
        after["runs"].as_array().unwrap().len(),
        "a refused run is not stored"
    );
}
