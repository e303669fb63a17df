//! A cell pulls another cell's aggregate like any source, over loopback with the real
//! registry: the whole parent closure lands verified in the cache, `transam run` learns
//! with it as a source, `--max-depth` bounds what is pulled, and a parent missing from the
//! cache is named when the aggregate is loaded.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use transam::registry::cache;
use transam_e2e::{digest_of, tiny_source, transam};
use transam_models::format::{AggregateFile, ModelMetadata, read_model, write_aggregate};
use transam_models::transam::AggregationMode;
use transam_registry::auth::Scope;
use transam_testkit::ensemble::random_ensemble;
use transam_testkit::registry::Registry;
use transam_testkit::session::TINY_E2E;

/// `transam run` at φ = 0.1 on `sources` for one short session into `out`.
fn run_with(sources: &Path, out: &Path) -> anyhow::Result<()> {
    let mut args = vec![
        "run",
        "--phi",
        "0.1",
        "--sources",
        sources.to_str().unwrap(),
        "--episodes",
        "2",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(&TINY_E2E);
    transam(&args)
}

/// An aggregate over the source files `parents` (by digest, in row order), learned at `phi`
/// by `cell`, with an auxiliary ensemble shaped like the first parent.
fn aggregate_over(parents: &[&Path], phi: f64, cell: &str) -> Vec<u8> {
    let first = read_model(&std::fs::read(parents[0]).unwrap()).unwrap();
    let m = &first.metadata;
    let aux = random_ensemble(5, m.state_dim, m.action_dim, &m.hidden, m.ensemble_size);
    let mut env = m.env.clone();
    env.phi = phi;
    let mut metadata = ModelMetadata::for_aggregate(&aux, env, "2026-12-25T00:00:00Z", "e2e");
    metadata.extra.insert("cell".into(), cell.into());
    let k = parents.len();
    let weights = (0..(k + 1) * m.state_dim)
        .map(|i| 0.5 + 0.01 * i as f32)
        .collect();
    write_aggregate(&AggregateFile {
        metadata,
        mode: AggregationMode::Full,
        parents: parents.iter().map(|p| digest_of(p)).collect(),
        weights,
        aux,
    })
    .unwrap()
}

#[test]
fn a_cell_pulls_an_aggregate_with_its_closure() {
    let tmp = tempfile::tempdir().unwrap();
    let reg = Registry::start(&tmp.path().join("registry"));
    let url = reg.url();
    let (a, b) = (
        tiny_source(tmp.path(), -0.6, "line-a"),
        tiny_source(tmp.path(), 0.6, "line-b"),
    );
    for (file, line) in [(&a, "line-a"), (&b, "line-b")] {
        let token = reg.token(line, &[Scope::ModelsRead, Scope::ModelsWrite]);
        reg.client(&token)
            .upload(std::fs::read(file).unwrap(), line, None, &[], None)
            .unwrap();
    }
    let cell_3 = reg.token("cell-3", &[Scope::ModelsRead, Scope::ModelsWrite]);
    let bytes = aggregate_over(&[&a, &b], 0.1, "cell-3");
    let (record, created) = reg
        .client(&cell_3)
        .upload(bytes, "cell-3", None, &[], None)
        .unwrap();
    assert!(created);
    assert_eq!((record.kind.as_str(), record.depth), ("aggregate", 1));
    let agg = record.digest;

    // Nearest at φ = 0.1 with K = 1 chooses the aggregate; its parents come along.
    let cell_7 = reg.cell_token("cell-7");
    // `transam pull --phi 0.1 --k 1` into `cache` as cell-7, with `extra` flags.
    let pull = |cache: &Path, extra: &[&str]| {
        let cache = cache.to_str().unwrap();
        let mut args = vec!["pull", "--phi", "0.1", "--k", "1", "--cache", cache];
        args.extend_from_slice(extra);
        args.extend(["--registry", url.as_str(), "--token", cell_7.as_str()]);
        transam(&args)
    };
    let cache_dir = tmp.path().join("cache");
    pull(&cache_dir, &[]).unwrap();
    for d in [&agg, &digest_of(&a), &digest_of(&b)] {
        let p = cache::cached_path(&cache_dir, d);
        assert_eq!(&digest_of(&p), d, "{} verified in the cache", p.display());
    }
    let out = tmp.path().join("run");
    run_with(&cache::cached_path(&cache_dir, &agg), &out).unwrap();
    let result = std::fs::read_to_string(out.join("summary.json")).unwrap();
    assert!(
        result.contains(&agg) && result.contains("cell-3"),
        "{result}"
    );

    // --max-depth 0 takes sources only: nearest skips the aggregate, and pinning it fails
    // naming the depth.
    let fresh = tmp.path().join("cache-0");
    pull(&fresh, &["--max-depth", "0"]).unwrap();
    assert!(!cache::cached_path(&fresh, &agg).exists());
    let err = pull(&fresh, &["--max-depth", "0", "--select", &agg]).unwrap_err();
    let text = format!("{err:#}");
    assert!(
        text.contains("--max-depth 0") && text.contains("depth"),
        "{text}"
    );

    // Loaded where a parent is missing: the error names it.
    let lone = tmp.path().join("lone");
    std::fs::create_dir_all(&lone).unwrap();
    let copy = cache::cached_path(&lone, &agg);
    std::fs::copy(cache::cached_path(&cache_dir, &agg), &copy).unwrap();
    std::fs::copy(&a, cache::cached_path(&lone, &digest_of(&a))).unwrap();
    let err = run_with(&copy, &tmp.path().join("run-lone")).unwrap_err();
    let text = format!("{err:#}");
    assert!(
        text.contains(&digest_of(&b)) && text.contains("transam pull"),
        "{text}"
    );
}
