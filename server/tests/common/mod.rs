//! Model files, sources and aggregates, the token of a cell that publishes them and a run
//! it learned, for the registry tests (the registry itself, tokens and random ensembles are
//! `transam_testkit`'s).
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use serde_json::{Value, json};
use transam_models::format::{
    AggregateFile, EnvironmentMeta, ModelFile, ModelMetadata, write_aggregate, write_model,
};
use transam_models::transam::AggregationMode;
use transam_registry::auth::Scope;
use transam_testkit::ensemble::random_ensemble;
use transam_testkit::registry::TestRegistry;
use transam_testkit::requests::{episode, run_body};

/// A valid model file for the simulator at `phi`.
pub fn model_bytes(seed: u64, phi: f64, d: usize, hidden: &[usize], members: usize) -> Vec<u8> {
    let params = random_ensemble(seed, d, 3, hidden, members);
    let env = EnvironmentMeta {
        driver: "sim".into(),
        phi,
        params: serde_json::Map::new(),
    };
    let metadata =
        ModelMetadata::for_params(&params, env, "2026-12-14T00:00:00Z", "registry-tests");
    write_model(&ModelFile { metadata, params }).unwrap()
}

/// A valid aggregate for `driver` at `phi` over the models `parents` (their digests, in θ
/// row order), with an auxiliary ensemble of D = `d`, A = 3 (as [`model_bytes`]).
pub fn aggregate_bytes(seed: u64, driver: &str, phi: f64, d: usize, parents: &[String]) -> Vec<u8> {
    let aux = random_ensemble(seed, d, 3, &[8], 1);
    let env = EnvironmentMeta {
        driver: driver.into(),
        phi,
        params: serde_json::Map::new(),
    };
    let metadata =
        ModelMetadata::for_aggregate(&aux, env, "2026-12-25T00:00:00Z", "registry-tests");
    let k = parents.len();
    let weights = (0..(k + 1) * d).map(|i| 0.1 * (i % 7) as f32).collect();
    write_aggregate(&AggregateFile {
        metadata,
        mode: AggregationMode::Full,
        parents: parents.to_vec(),
        weights,
        aux,
    })
    .unwrap()
}

/// A token for the cell `name` that publishes its learned models: models:write and
/// models:read, and runs:write to report the runs that learn them.
pub async fn publisher(reg: &TestRegistry, name: &str) -> String {
    reg.server
        .token(
            name,
            &[Scope::ModelsWrite, Scope::ModelsRead, Scope::RunsWrite],
        )
        .await
}

/// Two factory sources of line-1, D = 8, at φ = −0.6 and +0.6: their digests, in that
/// order.
pub async fn factory_sources(reg: &TestRegistry) -> [String; 2] {
    let minus = reg
        .upload_model(model_bytes(1, -0.6, 8, &[8], 1), "cell=line-1")
        .await;
    let plus = reg
        .upload_model(model_bytes(2, 0.6, 8, &[8], 1), "cell=line-1")
        .await;
    [minus, plus]
}

/// The [`factory_sources`], a run of cell-7 at φ = 0.1 over both (in that order,
/// completed), and a token of cell-7 that may publish: (sources, run, token).
pub async fn learned_run(reg: &TestRegistry) -> ([String; 2], i64, String) {
    let sources = factory_sources(reg).await;
    let run = reg
        .create_run(&run_body("cell-7", 0.1, &sources, "transam"))
        .await;
    let eps: Vec<Value> = (1..=3).map(|i| episode(i, -10.0, i == 3, 20)).collect();
    reg.add_episodes(run, &eps).await;
    let (s0, s1, aux) = ([0.5f64; 8], [0.25f64; 8], [1.0f64; 8]);
    let rows = json!([s0, s1, aux]);
    reg.complete_run(run, &rows, &["s0", "s1", "aux"]).await;
    let cell_7 = publisher(reg, "cell-7").await;
    (sources, run, cell_7)
}
