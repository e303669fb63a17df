//! Cells give back, end to end over loopback with the real registry: a cell learns with two
//! factory lines' sources and publishes its model (`transam run --report --publish`); a
//! second cell on a fresh cache pulls it as one of its nearest sources with its whole
//! closure, predicts bit for bit what the first cell's copy predicts, learns with it and
//! publishes in turn. The registry links each model to its run, and the lineage reads
//! line → cell → cell.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use transam::registry::cache;
use transam_e2e::{digest_of, transam, two_lines};
use transam_models::Dynamics;
use transam_models::dynamics::Batch;
use transam_models::lineage::Closure;
use transam_registry::auth::Scope;
use transam_testkit::registry::Registry;
use transam_testkit::session::TINY_E2E;

/// `transam pull --phi PHI --k 2` into `cache` with `token`.
fn pull(url: &str, token: &str, phi: &str, cache: &Path) {
    let cache = cache.to_str().unwrap();
    transam(&[
        "pull",
        "--phi",
        phi,
        "--k",
        "2",
        "--cache",
        cache,
        "--registry",
        url,
        "--token",
        token,
    ])
    .unwrap();
}

/// Where and as whom a cell reports: (registry URL, token, cell name).
type ReportAs<'a> = (&'a str, &'a str, &'a str);

/// `transam run --publish` at `phi` on `sources`, one 2-episode session, reporting as
/// `report` (none: without --report).
fn run_and_publish(
    report: Option<ReportAs<'_>>,
    phi: &str,
    sources: &[PathBuf],
    out: &Path,
) -> anyhow::Result<()> {
    let sources: Vec<&str> = sources.iter().map(|p| p.to_str().unwrap()).collect();
    let sources = sources.join(",");
    let mut args = vec![
        "run",
        "--phi",
        phi,
        "--sources",
        &sources,
        "--episodes",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--publish",
    ];
    if let Some((url, token, cell)) = report {
        args.extend([
            "--report",
            "--target-cell",
            cell,
            "--registry",
            url,
            "--token",
            token,
        ]);
    }
    args.extend_from_slice(&TINY_E2E);
    transam(&args)
}

/// The model in `file` with its closure from the cache `dir`, evaluated on fixed rows for
/// every member: the bits of its predictions.
fn prediction_bits(file: &Path, dir: &Path) -> Vec<u32> {
    let bytes = std::fs::read(file).unwrap();
    let closure = Closure::resolve(
        &bytes,
        |d| std::fs::read(cache::cached_path(dir, d)).ok(),
        usize::MAX,
    )
    .unwrap();
    let mut model = closure.model().unwrap();
    let (d, a, m) = (model.state_dim(), model.action_dim(), model.ensemble_size());
    let rows = 3 * m;
    let states: Vec<f32> = (0..rows * d).map(|i| (i as f32 * 0.29).sin()).collect();
    let actions: Vec<f32> = (0..rows * a).map(|i| (i as f32 * 0.17).cos()).collect();
    let members: Vec<u32> = (0..rows as u32).map(|r| r % m as u32).collect();
    let mut next = vec![0.0f32; rows * d];
    model
        .predict(Batch::new(&states, &actions, &members), &mut next)
        .unwrap();
    next.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn a_published_model_is_the_next_cells_source_with_its_lineage() {
    let tmp = tempfile::tempdir().unwrap();
    let reg = Registry::start(&tmp.path().join("registry"));
    let url = reg.url();
    let (a, b) = two_lines(&reg, tmp.path());
    let (da, db) = (digest_of(&a), digest_of(&b));

    // Cell 1 at φ = 0.1 learns with both lines' sources and publishes.
    let cell_1 = reg.cell_token("cell-1");
    let cache_1 = tmp.path().join("cache-1");
    pull(&url, &cell_1, "0.1", &cache_1);
    let sources_1 = [
        cache::cached_path(&cache_1, &da),
        cache::cached_path(&cache_1, &db),
    ];
    let out_1 = tmp.path().join("cell-1");
    run_and_publish(Some((&url, &cell_1, "cell-1")), "0.1", &sources_1, &out_1).unwrap();
    let kept_1 = out_1.join("models").join("session-0.safetensors");
    let d1 = digest_of(&kept_1);
    let client = reg.client(&cell_1);
    let record_1 = client.get_model(&d1).unwrap();
    assert_eq!(
        (
            record_1.kind.as_str(),
            record_1.depth,
            record_1.cell.as_str()
        ),
        ("aggregate", 1, "cell-1")
    );
    assert_eq!(record_1.parents, [da.clone(), db.clone()]);
    let run_1 = client
        .get_run(record_1.run.expect("linked to its run"))
        .unwrap();
    assert_eq!(run_1.target_cell, "cell-1");
    assert_eq!(run_1.published_model.as_deref(), Some(d1.as_str()));

    // Cell 2 at φ = 0.2, on a fresh cache: its two nearest are cell 1's model (0.1) and
    // line-b's (0.6); cell 1's comes with its whole closure and predicts the same bits.
    let cell_2 = reg.cell_token("cell-2");
    let cache_2 = tmp.path().join("cache-2");
    pull(&url, &cell_2, "0.2", &cache_2);
    let pulled_1 = cache::cached_path(&cache_2, &d1);
    for d in [&d1, &da, &db] {
        assert_eq!(&digest_of(&cache::cached_path(&cache_2, d)), d);
    }
    assert_eq!(
        prediction_bits(&pulled_1, &cache_2),
        prediction_bits(&kept_1, &cache_1),
        "the registry's copy predicts what cell 1's model predicts"
    );
    let out_2 = tmp.path().join("cell-2");
    let sources_2 = [pulled_1, cache::cached_path(&cache_2, &db)];
    run_and_publish(Some((&url, &cell_2, "cell-2")), "0.2", &sources_2, &out_2).unwrap();
    let d2 = digest_of(&out_2.join("models").join("session-0.safetensors"));
    let record_2 = client.get_model(&d2).unwrap();
    assert_eq!(record_2.depth, 2);
    let run_2 = client
        .get_run(record_2.run.expect("linked to its run"))
        .unwrap();
    let used: Vec<&str> = run_2.sources.iter().map(|s| s.digest.as_str()).collect();
    assert_eq!(
        used,
        [d1.as_str(), db.as_str()],
        "cell 2's run lists cell 1's model"
    );

    // Three generations: line → cell 1 → cell 2.
    let lineage = client.lineage(&d2).unwrap();
    let generation = |d: &str| {
        lineage
            .ancestors
            .iter()
            .find(|n| n.digest == d)
            .map(|n| n.depth)
    };
    assert_eq!(generation(&d1), Some(1));
    assert_eq!(
        generation(&db),
        Some(1),
        "line-b is a parent of both cells' models"
    );
    assert_eq!(generation(&da), Some(2));
    // The command line prints the same (in the table and as JSON).
    for extra in [&[][..], &["--json"][..]] {
        let mut args = vec![
            "models",
            "lineage",
            &d2,
            "--registry",
            &url,
            "--token",
            &cell_2,
        ];
        args.extend_from_slice(extra);
        transam(&args).unwrap();
    }
    let err = transam(&[
        "models",
        "lineage",
        "0123",
        "--registry",
        &url,
        "--token",
        &cell_2,
    ])
    .unwrap_err();
    assert!(format!("{err:#}").contains("0123"), "{err:#}");
    let below_a = client.lineage(&da).unwrap();
    let descendants: Vec<(&str, u32)> = below_a
        .descendants
        .iter()
        .map(|n| (n.digest.as_str(), n.depth))
        .collect();
    assert_eq!(descendants, [(d1.as_str(), 1), (d2.as_str(), 2)]);

    // Refused before anything runs: --publish without --report, and a token that cannot
    // upload models.
    let err = run_and_publish(None, "0.1", &sources_1, &tmp.path().join("no-report")).unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains("--publish needs --report"), "{text}");
    let reader = reg.token("cell-3", &[Scope::ModelsRead, Scope::RunsWrite]);
    let out_3 = tmp.path().join("cell-3");
    let err =
        run_and_publish(Some((&url, &reader, "cell-3")), "0.1", &sources_1, &out_3).unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains("models:write"), "{text}");
    assert!(
        !out_3.join("summary.json").exists(),
        "refused before any session ran"
    );
}
