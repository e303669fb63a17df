//! Lineage over real HTTP (docs/registry.md, "Lineage"): an aggregate is accepted only
//! over registered, unyanked parents of its driver and dimensions, and a refused one leaves
//! no blob and no row; the lineage endpoint shows ancestors and descendants over three
//! generations; yanking an ancestor marks its descendants without breaking a pinned
//! download.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{aggregate_bytes, factory_sources, model_bytes, publisher};
use reqwest::Method;
use serde_json::{Value, json};
use transam_testkit::registry::TestRegistry;

/// The (digest, depth) pairs of a lineage direction, in the order given.
fn nodes(lineage: &Value, direction: &str) -> Vec<(String, u64)> {
    lineage[direction]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| {
            (
                n["digest"].as_str().unwrap().to_string(),
                n["depth"].as_u64().unwrap(),
            )
        })
        .collect()
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().to_string())
        .collect()
}

#[tokio::test]
async fn three_generations_line_to_cell_to_cell() {
    let reg = TestRegistry::start().await;
    let [minus, plus] = factory_sources(&reg).await;
    let cell_3 = publisher(&reg, "cell-3").await;
    let cell_4 = publisher(&reg, "cell-4").await;

    // Generation 1: cell-3's model over both factory sources.
    let r = reg
        .upload_with(
            &cell_3,
            aggregate_bytes(3, "sim", 0.1, 8, &[minus.clone(), plus.clone()]),
            "cell=cell-3",
        )
        .await;
    assert_eq!(r.status(), 201);
    let first: Value = r.json().await.unwrap();
    assert_eq!(first["kind"], "aggregate");
    assert_eq!(strings(&first["parents"]), [minus.clone(), plus.clone()]);
    assert_eq!(first["yanked_ancestors"], json!([]));
    assert_eq!(first["depth"], 1);
    assert_eq!(first["metadata"]["transam.kind"], "aggregate");
    let first = first["digest"].as_str().unwrap().to_string();
    // The same parents the other way round are another model, listed in its own row order
    // (one of the two orders is not the digests' sorted order).
    let swapped = reg
        .upload_model_with(
            &cell_3,
            aggregate_bytes(3, "sim", 0.1, 8, &[plus.clone(), minus.clone()]),
            "cell=cell-3",
        )
        .await;
    let (_, m) = reg
        .get_json(&format!("/api/v1/models/{swapped}"), &reg.cell)
        .await;
    assert_eq!(strings(&m["parents"]), [plus.clone(), minus.clone()]);

    // Generation 2: cell-4's over cell-3's and one factory source again (reached by two
    // paths, it is one ancestor at its nearest depth).
    let second = reg
        .upload_model_with(
            &cell_4,
            aggregate_bytes(4, "sim", 0.3, 8, &[first.clone(), minus.clone()]),
            "cell=cell-4",
        )
        .await;
    let (s, m) = reg
        .get_json(&format!("/api/v1/models/{second}"), &reg.cell)
        .await;
    assert_eq!(s, 200, "{m}");
    assert_eq!(strings(&m["parents"]), [first.clone(), minus.clone()]);
    assert_eq!(m["depth"], 2);
    let (_, src) = reg
        .get_json(&format!("/api/v1/models/{minus}"), &reg.cell)
        .await;
    assert_eq!(
        (&src["kind"], &src["parents"], &src["depth"]),
        (&json!("source"), &json!([]), &json!(0))
    );

    let (s, l) = reg
        .get_json(&format!("/api/v1/models/{second}/lineage"), &reg.cell)
        .await;
    assert_eq!(s, 200, "{l}");
    assert_eq!(l["digest"], second.as_str());
    assert_eq!(
        nodes(&l, "ancestors"),
        [(minus.clone(), 1), (first.clone(), 1), (plus.clone(), 2)]
    );
    assert!(nodes(&l, "descendants").is_empty());
    let gen1 = &l["ancestors"][1];
    assert_eq!(
        (&gen1["kind"], &gen1["cell"], &gen1["yanked"]),
        (&json!("aggregate"), &json!("cell-3"), &json!(false))
    );
    assert_eq!(strings(&gen1["parents"]), [minus.clone(), plus.clone()]);

    let (_, l) = reg
        .get_json(&format!("/api/v1/models/{plus}/lineage"), &reg.cell)
        .await;
    assert!(nodes(&l, "ancestors").is_empty());
    assert_eq!(
        nodes(&l, "descendants"),
        [
            (first.clone(), 1),
            (swapped.clone(), 1),
            (second.clone(), 2)
        ]
    );
    let (_, l) = reg
        .get_json(&format!("/api/v1/models/{minus}/lineage"), &reg.cell)
        .await;
    assert_eq!(
        nodes(&l, "descendants"),
        [
            (first.clone(), 1),
            (swapped.clone(), 1),
            (second.clone(), 1)
        ]
    );

    // By alias too; an unknown model is a 404 naming the reference.
    let (s, _) = reg
        .send_json(
            Method::PATCH,
            &format!("/api/v1/models/{second}"),
            &cell_4,
            &json!({"aliases": ["cell-4-latest"]}),
        )
        .await;
    assert_eq!(s, 200);
    let (s, l) = reg
        .get_json("/api/v1/models/cell-4-latest/lineage", &reg.cell)
        .await;
    assert_eq!((s, l["digest"].as_str()), (200, Some(second.as_str())));
    let (s, p) = reg
        .get_json(
            &format!("/api/v1/models/{}/lineage", "0".repeat(64)),
            &reg.cell,
        )
        .await;
    assert_eq!((s, &p["field"]), (404, &json!("ref")), "{p}");
}

#[tokio::test]
async fn an_aggregate_over_a_bad_parent_is_refused_and_leaves_nothing() {
    let reg = TestRegistry::start().await;
    let good = reg
        .upload_model(model_bytes(1, -0.6, 8, &[8], 1), "cell=line-1")
        .await;
    let narrow = reg
        .upload_model(model_bytes(2, 0.6, 6, &[8], 1), "cell=line-1")
        .await;
    let yanked = reg
        .upload_model(model_bytes(3, 0.0, 8, &[8], 1), "cell=line-1")
        .await;
    let (s, _) = reg.yank(&yanked, &reg.writer, "miscalibrated").await;
    assert_eq!(s, 200);
    let cell_3 = publisher(&reg, "cell-3").await;
    let unknown = "ab".repeat(32);
    let files_before = reg.stored_files();
    let (_, page) = reg
        .get_json("/api/v1/models?include_yanked=true", &reg.cell)
        .await;
    let listed_before = page["models"].as_array().unwrap().len();

    let cases = [
        (
            aggregate_bytes(4, "sim", 0.1, 8, &[good.clone(), unknown.clone()]),
            "parent-unknown",
            unknown.clone(),
            "not registered",
        ),
        (
            aggregate_bytes(5, "sim", 0.1, 8, &[yanked.clone(), good.clone()]),
            "parent-yanked",
            yanked.clone(),
            "yanked",
        ),
        (
            aggregate_bytes(6, "sim", 0.1, 8, &[good.clone(), narrow.clone()]),
            "parent-mismatch",
            narrow.clone(),
            "D = 6",
        ),
        (
            aggregate_bytes(7, "ur5", 0.1, 8, std::slice::from_ref(&good)),
            "parent-mismatch",
            good.clone(),
            "sim model",
        ),
    ];
    for (bytes, problem, parent, says) in cases {
        let r = reg.upload_with(&cell_3, bytes, "cell=cell-3").await;
        assert_eq!(r.status(), 422, "{problem}");
        let p: Value = r.json().await.unwrap();
        assert_eq!(p["type"], format!("urn:transam:problem:{problem}"), "{p}");
        assert_eq!(p["field"], "body", "{p}");
        let detail = p["detail"].as_str().unwrap();
        assert!(detail.contains(&parent) && detail.contains(says), "{p}");
    }
    // A file the strict reader refuses (a parent that is not a digest) is refused as such.
    let mut bad = aggregate_bytes(8, "sim", 0.1, 8, std::slice::from_ref(&good));
    let at = bad
        .windows(good.len())
        .position(|w| w == good.as_bytes())
        .unwrap();
    bad[at] = b'G';
    let r = reg.upload_with(&cell_3, bad, "cell=cell-3").await;
    assert_eq!(r.status(), 422);
    let p: Value = r.json().await.unwrap();
    assert!(
        p["type"]
            .as_str()
            .unwrap()
            .starts_with("urn:transam:problem:format/"),
        "{p}"
    );

    // Nothing half-stored: no blob, no temp file, no row, and the registry still serves.
    assert_eq!(reg.stored_files(), files_before);
    let (s, page) = reg
        .get_json("/api/v1/models?include_yanked=true", &reg.cell)
        .await;
    assert_eq!(s, 200);
    assert_eq!(page["models"].as_array().unwrap().len(), listed_before);
    let (_, l) = reg
        .get_json(&format!("/api/v1/models/{good}/lineage"), &reg.cell)
        .await;
    assert!(nodes(&l, "descendants").is_empty(), "{l}");
}

#[tokio::test]
async fn yanking_an_ancestor_marks_its_descendants_and_keeps_them_downloadable() {
    let reg = TestRegistry::start().await;
    let [source, other] = factory_sources(&reg).await;
    let cell_3 = publisher(&reg, "cell-3").await;
    let child = reg
        .upload_model_with(
            &cell_3,
            aggregate_bytes(3, "sim", 0.1, 8, &[source.clone(), other.clone()]),
            "cell=cell-3",
        )
        .await;
    let grandchild = reg
        .upload_model_with(
            &cell_3,
            aggregate_bytes(4, "sim", 0.2, 8, std::slice::from_ref(&child)),
            "cell=cell-3",
        )
        .await;
    let (s, _) = reg
        .yank(
            &source,
            &reg.writer,
            "trained on a miscalibrated force sensor",
        )
        .await;
    assert_eq!(s, 200);

    for digest in [&child, &grandchild] {
        let (_, m) = reg
            .get_json(&format!("/api/v1/models/{digest}"), &reg.cell)
            .await;
        assert_eq!(strings(&m["yanked_ancestors"]), [source.as_str()], "{m}");
        assert_eq!(m["yanked"], Value::Null);
        // A pinned pull still works.
        let r = reg
            .get(&format!("/api/v1/models/{digest}/download"), &reg.cell)
            .await;
        assert_eq!(r.status(), 200);
    }
    // Listings keep the descendants, marked; the yanked source itself is left out.
    let (_, page) = reg.get_json("/api/v1/models", &reg.cell).await;
    let listed: Vec<(String, Vec<String>)> = page["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            (
                m["digest"].as_str().unwrap().to_string(),
                strings(&m["yanked_ancestors"]),
            )
        })
        .collect();
    assert_eq!(
        listed,
        [
            (grandchild.clone(), vec![source.clone()]),
            (child.clone(), vec![source.clone()]),
            (other.clone(), vec![]),
        ]
    );
    let (_, l) = reg
        .get_json(&format!("/api/v1/models/{grandchild}/lineage"), &reg.cell)
        .await;
    let yanked: Vec<bool> = l["ancestors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n["yanked"].as_bool().unwrap())
        .collect();
    assert_eq!(yanked, [false, true, false], "{l}");

    // Un-yanked: the mark goes.
    let (s, _) = reg.unyank(&source, &reg.writer).await;
    assert_eq!(s, 200);
    let (_, m) = reg
        .get_json(&format!("/api/v1/models/{grandchild}"), &reg.cell)
        .await;
    assert_eq!(m["yanked_ancestors"], json!([]));
}
