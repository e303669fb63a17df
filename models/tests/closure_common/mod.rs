//! Helpers shared by the closure-model tests and benchmark: a content-addressed store of
//! model files that builds random sources and aggregates over stored parents, as a cell
//! would have built them (a TransAm over the loaded parents), and random rows.

// Test helpers: a panic is the right failure here.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::Dynamics;
use transam_models::ensemble::Ensemble;
use transam_models::format::{
    AggregateFile, AnyModelFile, EnvironmentMeta, ModelFile, ModelMetadata, read_any,
    write_aggregate, write_model,
};
use transam_models::lineage::{load_aggregate, sha256_hex};
use transam_models::transam::{AggregationMode, TransAm};
use transam_testkit::ensemble::random_ensemble;

/// Model files by sha256, all of one state dimension, action dimension and architecture.
pub struct Store {
    pub files: HashMap<String, Vec<u8>>,
    pub d: usize,
    pub a: usize,
    pub hidden: Vec<usize>,
    pub env: EnvironmentMeta,
}

impl Store {
    pub fn new(d: usize, a: usize, hidden: &[usize], env: EnvironmentMeta) -> Self {
        Store {
            files: HashMap::new(),
            d,
            a,
            hidden: hidden.to_vec(),
            env,
        }
    }

    fn put(&mut self, bytes: Vec<u8>) -> Vec<u8> {
        self.files.insert(sha256_hex(&bytes), bytes.clone());
        bytes
    }

    pub fn fetch(&self) -> impl FnMut(&str) -> Option<Vec<u8>> + '_ {
        |digest| self.files.get(digest).cloned()
    }

    /// A random source ensemble of `members` members, stored.
    pub fn source(&mut self, members: usize, seed: u64) -> Vec<u8> {
        let params = random_ensemble(seed, self.d, self.a, &self.hidden, members);
        let metadata =
            ModelMetadata::for_params(&params, self.env.clone(), "2026-12-24T00:00:00Z", "test");
        self.put(write_model(&ModelFile { metadata, params }).unwrap())
    }

    /// An aggregate in `mode` over `parents` (stored files) with θ = `weights` and a random
    /// auxiliary ensemble of `aux_members`, stored.
    pub fn aggregate(
        &mut self,
        parents: &[&[u8]],
        aux_members: usize,
        mode: AggregationMode,
        weights: Vec<f32>,
        seed: u64,
    ) -> Vec<u8> {
        let sources: Vec<Box<dyn Dynamics + Send>> = parents
            .iter()
            .map(|bytes| -> Box<dyn Dynamics + Send> {
                match read_any(bytes).unwrap() {
                    AnyModelFile::Source(f) => Box::new(Ensemble::from_params(f.params).unwrap()),
                    AnyModelFile::Aggregate(_) => {
                        Box::new(load_aggregate(bytes, self.fetch(), 8).unwrap())
                    }
                }
            })
            .collect();
        let aux = random_ensemble(seed, self.d, self.a, &self.hidden, aux_members);
        let aux = Ensemble::from_params(aux).unwrap();
        let model = TransAm::from_parts(sources, mode, weights, aux).unwrap();
        let digests = parents.iter().map(|b| sha256_hex(b)).collect();
        let file = AggregateFile::from_model(
            &model,
            digests,
            self.env.clone(),
            "2026-12-24T00:00:00Z",
            "test",
        )
        .unwrap();
        self.put(write_aggregate(&file).unwrap())
    }
}

/// Random θ_agg for `k` parents, `(k + 1) × d`; the auxiliary row 0 in `NoAux`, as the
/// format requires.
pub fn random_weights(k: usize, d: usize, mode: AggregationMode, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut weights: Vec<f32> = (0..(k + 1) * d)
        .map(|_| rng.random_range(-0.5..1.2))
        .collect();
    if mode == AggregationMode::NoAux {
        weights[k * d..].fill(0.0);
    }
    weights
}

/// `n` random rows: `(states, actions)`.
pub fn rows(n: usize, d: usize, a: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let states = (0..n * d).map(|_| rng.random_range(-1.5..1.5)).collect();
    let actions = (0..n * a).map(|_| rng.random_range(-1.0..1.0)).collect();
    (states, actions)
}
