//! Model files, sources and aggregates, for the registry tests (the registry itself,
//! tokens and random ensembles are `transam_testkit`'s).
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use transam_models::format::{
    AggregateFile, EnvironmentMeta, ModelFile, ModelMetadata, write_aggregate, write_model,
};
use transam_models::transam::AggregationMode;
use transam_testkit::ensemble::random_ensemble;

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
