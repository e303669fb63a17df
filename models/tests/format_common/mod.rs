//! Helpers shared by the format tests: sample metadata and files, and an editable raw
//! file for files the writer would refuse to produce (random parameters and the raw
//! byte layout are `transam_testkit`'s).

// Test helpers: a panic is the right failure here.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use transam_models::format::{EnvironmentMeta, ModelFile, ModelMetadata, inspect, write_model};
use transam_testkit::ensemble::random_ensemble;
use transam_testkit::raw;

pub fn sample_env(phi: f64) -> EnvironmentMeta {
    let mut params = serde_json::Map::new();
    params.insert("seed".into(), 3.into());
    params.insert("episode_steps".into(), 100.into());
    EnvironmentMeta {
        driver: "sim".into(),
        phi,
        params,
    }
}

pub fn sample_file(seed: u64) -> ModelFile {
    let params = random_ensemble(seed, 8, 3, &[16, 12], 3);
    let mut metadata = ModelMetadata::for_params(
        &params,
        sample_env(-0.3),
        "2026-12-14T04:05:06Z",
        "transam 0.1.0 source train seed=3",
    );
    metadata
        .extra
        .insert("description".into(), "test source φ=−0.3".into());
    ModelFile { metadata, params }
}

pub fn sample_bytes(seed: u64) -> Vec<u8> {
    write_model(&sample_file(seed)).expect("the sample file is valid")
}

/// One tensor of a raw file: name, dtype, shape, little-endian bytes.
#[derive(Debug, Clone)]
pub struct RawTensor {
    pub name: String,
    pub dtype: String,
    pub shape: Vec<u64>,
    pub data: Vec<u8>,
}

/// A decoded file, editable, re-encodable with [`RawFile::encode`].
#[derive(Debug, Clone)]
pub struct RawFile {
    pub metadata: BTreeMap<String, String>,
    pub tensors: Vec<RawTensor>,
}

impl RawFile {
    pub fn decode(bytes: &[u8]) -> RawFile {
        let listing = inspect(bytes).expect("a valid file");
        let start = listing.data_start() as usize;
        let tensors = listing
            .tensors
            .iter()
            .map(|t| RawTensor {
                name: t.name.clone(),
                dtype: t.dtype.clone(),
                shape: t.shape.clone(),
                data: bytes[start + t.begin as usize..start + t.end as usize].to_vec(),
            })
            .collect();
        RawFile {
            metadata: listing.metadata,
            tensors,
        }
    }

    pub fn tensor_mut(&mut self, name: &str) -> &mut RawTensor {
        self.tensors
            .iter_mut()
            .find(|t| t.name == name)
            .unwrap_or_else(|| panic!("no tensor {name}"))
    }

    pub fn remove(&mut self, name: &str) {
        self.tensors.retain(|t| t.name != name);
    }

    /// Tensors laid out contiguously in their current order; spans from their data.
    pub fn encode(&self) -> Vec<u8> {
        let mut offset = 0u64;
        let mut entries = Vec::new();
        for t in &self.tensors {
            let end = offset + t.data.len() as u64;
            entries.push(format!(
                "{}:{{\"dtype\":{},\"shape\":{},\"data_offsets\":[{offset},{end}]}}",
                serde_json::to_string(&t.name).unwrap(),
                serde_json::to_string(&t.dtype).unwrap(),
                serde_json::to_string(&t.shape).unwrap(),
            ));
            offset = end;
        }
        let mut json = format!(
            "{{\"__metadata__\":{}",
            serde_json::to_string(&self.metadata).unwrap()
        );
        for e in entries {
            json.push(',');
            json.push_str(&e);
        }
        json.push('}');
        let data: Vec<u8> = self.tensors.iter().flat_map(|t| t.data.clone()).collect();
        raw::join(json.as_bytes(), &data)
    }
}

pub fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}
