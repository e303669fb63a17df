//! Model files for the registry tests (the registry itself, tokens and random ensembles
//! are `transam_testkit`'s).
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use transam_models::format::{EnvironmentMeta, ModelFile, ModelMetadata, write_model};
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
