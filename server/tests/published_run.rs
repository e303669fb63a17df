//! A published model names the run that learned it, over real HTTP (docs/registry.md,
//! "Lineage", "The run that learned it"): `POST /api/v1/models?cell=C&run=ID` links an
//! aggregate to its run only if the link is true, the model record carries `run` and the
//! run record `published_model`, and every refusal leaves no blob, no temp file and no row.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{aggregate_bytes, learned_run, model_bytes};
use serde_json::{Value, json};
use transam_testkit::registry::TestRegistry;
use transam_testkit::requests::run_body;

/// Uploads `bytes` for `cell` with `token` and `query` appended: the status and the answer.
async fn upload(reg: &TestRegistry, token: &str, bytes: Vec<u8>, query: &str) -> (u16, Value) {
    let r = reg.upload_with(token, bytes, query).await;
    let status = r.status().as_u16();
    (status, r.json().await.unwrap())
}

#[tokio::test]
async fn a_published_model_and_the_run_that_learned_it_name_each_other() {
    let reg = TestRegistry::start().await;
    let (sources, run, cell_7) = learned_run(&reg).await;
    // A run nothing names yet.
    let (_, r) = reg
        .get_json(&format!("/api/v1/runs/{run}"), &reg.cell)
        .await;
    assert_eq!(r["published_model"], Value::Null, "{r}");

    let bytes = aggregate_bytes(3, "sim", 0.1, 8, &sources);
    let (s, m) = upload(
        &reg,
        &cell_7,
        bytes.clone(),
        &format!("cell=cell-7&run={run}"),
    )
    .await;
    assert_eq!(s, 201, "{m}");
    assert_eq!(m["run"], run);
    let digest = m["digest"].as_str().unwrap().to_string();

    let (_, got) = reg
        .get_json(&format!("/api/v1/models/{digest}"), &reg.cell)
        .await;
    assert_eq!(got["run"], run, "{got}");
    let (_, page) = reg.get_json("/api/v1/models", &reg.cell).await;
    let listed: Vec<(&str, &Value)> = page["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["digest"].as_str().unwrap(), &m["run"]))
        .collect();
    let unlinked = Value::Null;
    let (sid, rid) = (json!(run), &unlinked);
    assert_eq!(
        listed,
        [
            (digest.as_str(), &sid),
            (sources[1].as_str(), rid),
            (sources[0].as_str(), rid)
        ]
    );
    let (_, r) = reg
        .get_json(&format!("/api/v1/runs/{run}"), &reg.cell)
        .await;
    assert_eq!(r["published_model"], digest.as_str(), "{r}");
    let (_, runs) = reg.get_json("/api/v1/runs", &reg.cell).await;
    assert_eq!(runs["runs"][0]["published_model"], digest.as_str());

    // The upload's audit record names the run.
    let (_, audit) = reg
        .get_json(
            &format!("/api/v1/audit?object={digest}&action=model.upload"),
            &reg.admin,
        )
        .await;
    let detail = audit["records"][0]["detail"].as_str().unwrap();
    assert!(detail.ends_with(&format!("run {run}")), "{detail}");

    // Known bytes: 200 with the stored record, whatever `run` says now.
    let other = reg
        .create_run(&run_body("cell-7", 0.1, &sources, "transam"))
        .await;
    for query in [format!("cell=cell-7&run={other}"), "cell=cell-7".into()] {
        let (s, again) = upload(&reg, &cell_7, bytes.clone(), &query).await;
        assert_eq!((s, &again["run"]), (200, &json!(run)), "{query}: {again}");
    }
    let (_, r) = reg
        .get_json(&format!("/api/v1/runs/{other}"), &reg.cell)
        .await;
    assert_eq!(r["published_model"], Value::Null, "{r}");

    // An aggregate may still be uploaded without a run.
    let (s, m) = upload(
        &reg,
        &cell_7,
        aggregate_bytes(4, "sim", 0.1, 8, &sources),
        "cell=cell-7",
    )
    .await;
    assert_eq!((s, &m["run"]), (201, &Value::Null), "{m}");
}

#[tokio::test]
async fn a_link_that_is_not_true_is_refused_and_leaves_nothing() {
    let reg = TestRegistry::start().await;
    let (sources, run, cell_7) = learned_run(&reg).await;
    let [minus, plus] = sources.clone();
    // A run of another cell (the admin reports for any cell), over the same sources.
    let (s, theirs) = reg
        .post(
            "/api/v1/runs",
            &reg.admin,
            &run_body("cell-8", 0.1, &sources, "transam"),
        )
        .await;
    assert_eq!(s, 201, "{theirs}");
    let theirs = theirs["id"].as_i64().unwrap();
    // The run is published once, by a first aggregate.
    let (s, first) = upload(
        &reg,
        &cell_7,
        aggregate_bytes(3, "sim", 0.1, 8, &sources),
        &format!("cell=cell-7&run={run}"),
    )
    .await;
    assert_eq!(s, 201, "{first}");
    let first = first["digest"].as_str().unwrap().to_string();

    let files_before = reg.stored_files();
    let (_, page) = reg.get_json("/api/v1/models", &reg.cell).await;
    let listed_before = page["models"].as_array().unwrap().len();
    let agg = |seed, parents: &[String]| aggregate_bytes(seed, "sim", 0.1, 8, parents);
    let cases = [
        (
            agg(4, &sources),
            "run=999999".to_string(),
            422,
            "run-unknown",
            "999999",
        ),
        (
            model_bytes(5, 0.1, 8, &[8], 1),
            format!("run={run}"),
            422,
            "run-not-aggregate",
            "source",
        ),
        (
            agg(6, &sources),
            format!("run={theirs}"),
            422,
            "run-other-cell",
            "cell-8",
        ),
        (
            agg(7, &[plus.clone(), minus.clone()]),
            format!("run={run}"),
            422,
            "run-sources-mismatch",
            "θ row order",
        ),
        (
            agg(8, std::slice::from_ref(&minus)),
            format!("run={run}"),
            422,
            "run-sources-mismatch",
            plus.as_str(),
        ),
        (
            agg(9, &sources),
            format!("run={run}"),
            409,
            "run-already-published",
            first.as_str(),
        ),
    ];
    for (bytes, query, status, problem, says) in cases {
        let (s, p) = upload(&reg, &cell_7, bytes, &format!("cell=cell-7&{query}")).await;
        assert_eq!(s, status, "{problem}: {p}");
        assert_eq!(p["type"], format!("urn:transam:problem:{problem}"), "{p}");
        assert_eq!(p["field"], "run", "{p}");
        assert!(p["detail"].as_str().unwrap().contains(says), "{p}");
    }
    // Not an integer: a 400 before the body is read.
    let (s, p) = upload(&reg, &cell_7, agg(10, &sources), "cell=cell-7&run=seven").await;
    assert_eq!(s, 400, "{p}");

    // Nothing half-stored: no blob, no temp file, no row; the link is unchanged.
    assert_eq!(reg.stored_files(), files_before);
    let (_, page) = reg.get_json("/api/v1/models", &reg.cell).await;
    assert_eq!(page["models"].as_array().unwrap().len(), listed_before);
    for (id, published) in [(run, json!(first)), (theirs, Value::Null)] {
        let (_, r) = reg.get_json(&format!("/api/v1/runs/{id}"), &reg.cell).await;
        assert_eq!(r["published_model"], published, "{r}");
    }
}

#[tokio::test]
async fn two_models_racing_for_one_run_publish_one() {
    let reg = TestRegistry::start().await;
    let (sources, run, cell_7) = learned_run(&reg).await;
    let query = format!("cell=cell-7&run={run}");
    let up = |seed| {
        upload(
            &reg,
            &cell_7,
            aggregate_bytes(seed, "sim", 0.1, 8, &sources),
            &query,
        )
    };
    let (a, b, c, d) = tokio::join!(up(10), up(11), up(12), up(13));
    let answers = [a, b, c, d];
    let mut statuses: Vec<u16> = answers.iter().map(|(s, _)| *s).collect();
    statuses.sort_unstable();
    assert_eq!(statuses, [201, 409, 409, 409], "{answers:?}");
    let winner = answers.iter().find(|(s, _)| *s == 201).unwrap();
    let (_, r) = reg
        .get_json(&format!("/api/v1/runs/{run}"), &reg.cell)
        .await;
    assert_eq!(r["published_model"], winner.1["digest"]);
    let winner = winner.1["digest"].as_str().unwrap();
    for (s, p) in &answers {
        if *s == 409 {
            assert_eq!(p["type"], "urn:transam:problem:run-already-published");
            assert!(p["detail"].as_str().unwrap().contains(winner), "{p}");
        }
    }
}

#[tokio::test]
async fn the_openapi_document_describes_the_link() {
    let reg = TestRegistry::start().await;
    let (s, doc) = reg.get_json("/api/v1/openapi.json", "").await;
    assert_eq!(s, 200);
    let upload = &doc["paths"]["/api/v1/models"]["post"];
    let run = upload["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "run")
        .expect("the upload's `run` parameter");
    assert_eq!(
        (&run["in"], &run["required"]),
        (&json!("query"), &json!(false))
    );
    assert_eq!(run["schema"]["type"], "integer", "{run}");
    let refusals = format!(
        "{} {}",
        upload["responses"]["422"], upload["responses"]["409"]
    );
    for problem in [
        "run-unknown",
        "run-not-aggregate",
        "run-other-cell",
        "run-sources-mismatch",
        "run-already-published",
    ] {
        assert!(refusals.contains(problem), "{problem}: {refusals}");
    }
    let schemas = &doc["components"]["schemas"];
    for (schema, field) in [("ModelRecord", "run"), ("RunRecord", "published_model")] {
        let property = &schemas[schema]["properties"][field];
        assert!(
            property["description"].is_string(),
            "{schema}.{field}: {property}"
        );
        let required = schemas[schema]["required"].as_array().unwrap();
        assert!(
            !required.contains(&json!(field)),
            "{schema}.{field} is optional"
        );
    }
}
