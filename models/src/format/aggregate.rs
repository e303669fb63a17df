//! The aggregate kind (format version 2): a TRANS-AM target model as a file. It holds
//! θ_agg (`theta_agg`, (K+1) × D), the auxiliary ensemble in the source layout (the same
//! tensor names and metadata keys a source's ensemble has) and, in `transam.parents`, the
//! sha256 of each parent's model file in θ row order. The parents themselves are not in the
//! file; `crate::lineage` fetches and verifies them.
//!
//! Duplicate parents are refused: two rows over the same parent see bit-identical
//! predictions, so they are one row with the summed weight, and a registry could not say
//! which row is "the" weight of that parent.

use std::collections::{BTreeMap, HashMap};

use safetensors::SafeTensors;

use super::metadata::{get, invalid};
use super::{
    AGGREGATE_FORMAT_VERSION, EnvironmentMeta, FormatError, ModelKind, ModelMetadata, TensorEntry,
    TensorListing, encode, keys, layout, parse_both, read_ensemble, tensor_values,
};
use crate::params::EnsembleParams;
use crate::transam::{AggregationMode, TransAm};

/// Name of the θ_agg tensor: F32 `[K + 1, D]`, row k for parent k of `transam.parents`,
/// the last row for the auxiliary ensemble.
pub const THETA_TENSOR: &str = "theta_agg";

/// An aggregate file's content.
#[derive(Debug, Clone, PartialEq)]
pub struct AggregateFile {
    /// The auxiliary ensemble's sizes (D, A, hidden, E, ε), the environment instance the
    /// aggregate was learned on, and provenance; `format_version` is
    /// [`AGGREGATE_FORMAT_VERSION`].
    pub metadata: ModelMetadata,
    /// `transam.aggregation_mode`: how θ_agg was trained, and whether the auxiliary
    /// ensemble is evaluated (not in [`AggregationMode::NoAux`]). Never `Scratch`: a
    /// model without parents is a source.
    pub mode: AggregationMode,
    /// `transam.parents`: the sha256 of each parent's model file (64 lowercase hex
    /// characters), in θ row order; K ≥ 1, no parent twice.
    pub parents: Vec<String>,
    /// θ_agg, `(K + 1) × D` row-major.
    pub weights: Vec<f32>,
    /// The auxiliary ensemble.
    pub aux: EnsembleParams,
}

impl AggregateFile {
    /// The file of `model`, whose sources are the model files with sha256 `parents` (in
    /// the order the model was built with). `env` is the instance it was learned on.
    pub fn from_model(
        model: &TransAm,
        parents: Vec<String>,
        env: EnvironmentMeta,
        created_at: impl Into<String>,
        trainer: impl Into<String>,
    ) -> Result<Self, FormatError> {
        if parents.len() != model.source_count() {
            return Err(FormatError::MetadataMismatch {
                field: "parents",
                metadata: format!("{} digests", parents.len()),
                params: format!("{} sources", model.source_count()),
            });
        }
        let aux = model.aux().to_params();
        Ok(AggregateFile {
            metadata: ModelMetadata::for_aggregate(&aux, env, created_at, trainer),
            mode: model.mode(),
            parents,
            weights: model.weights().to_vec(),
            aux,
        })
    }

    /// K, the number of parents.
    pub fn parent_count(&self) -> usize {
        self.parents.len()
    }

    /// The string map stored as `__metadata__`; checks every metadata rule the reader has.
    pub fn to_map(&self) -> Result<BTreeMap<String, String>, FormatError> {
        if self.metadata.format_version != AGGREGATE_FORMAT_VERSION {
            return Err(invalid(
                keys::FORMAT_VERSION,
                &self.metadata.format_version.to_string(),
                format!("an aggregate is written as format version {AGGREGATE_FORMAT_VERSION}"),
            ));
        }
        let mut map = self.metadata.common_map()?;
        let parents = serde_json::to_string(&self.parents)
            .map_err(|e| invalid(keys::PARENTS, "", format!("cannot encode: {e}")))?;
        map.insert(keys::KIND.into(), ModelKind::Aggregate.as_str().into());
        map.insert(keys::PARENTS.into(), parents);
        map.insert(keys::AGGREGATION_MODE.into(), mode_name(self.mode)?.into());
        // The writer accepts exactly what the reader accepts.
        let meta = ModelMetadata::parse(&map, ModelKind::Aggregate)?;
        self.metadata.check_reads_back(&meta)?;
        parse_parents(&map)?;
        parse_mode(&map)?;
        Ok(map)
    }
}

/// Parses and fully validates an aggregate file (a source is refused as
/// [`FormatError::WrongKind`]).
pub fn read_aggregate(bytes: &[u8]) -> Result<AggregateFile, FormatError> {
    let (listing, tensors) = parse_both(bytes)?;
    aggregate_from(&listing, &tensors)
}

/// Serialises an aggregate file. Fails, naming the field, on anything the reader would
/// refuse; whatever this returns, [`read_aggregate`] accepts. Byte-deterministic, like
/// `write_model`.
pub fn write_aggregate(file: &AggregateFile) -> Result<Vec<u8>, FormatError> {
    let (meta, aux) = (&file.metadata, &file.aux);
    aux.validate().map_err(FormatError::InvalidParams)?;
    meta.check_matches(aux)?;
    let map = file.to_map()?;
    let (k, d) = (file.parents.len(), meta.state_dim);
    if file.weights.len() != (k + 1) * d {
        return Err(FormatError::MetadataMismatch {
            field: "weights",
            metadata: format!("(K + 1) × D = {} × {d} for {k} parents", k + 1),
            params: format!("{} values", file.weights.len()),
        });
    }
    if let Some(index) = crate::error::first_non_finite(&file.weights) {
        return Err(FormatError::NonFinite {
            name: THETA_TENSOR.into(),
            index,
            value: file.weights[index],
        });
    }
    check_aux_row(file.mode, &file.weights, k, d)?;
    let mut tensors: Vec<(String, Vec<u64>, &[f32])> = layout(meta)
        .map(|role| (role.name(), role.shape(meta).0, role.data(aux)))
        .collect();
    tensors.push((
        THETA_TENSOR.into(),
        vec![k as u64 + 1, d as u64],
        &file.weights,
    ));
    encode(&map, tensors)
}

/// Whether `s` is a parent digest as the registry addresses models: the sha256 of the
/// file's bytes as 64 lowercase hex characters.
pub fn is_digest(s: &str) -> bool {
    s.len() == 64 && s.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
}

/// The rules of an aggregate, in the order the docs list them.
pub(super) fn aggregate_from(
    listing: &TensorListing,
    tensors: &SafeTensors<'_>,
) -> Result<AggregateFile, FormatError> {
    let map = &listing.metadata;
    let metadata = ModelMetadata::parse(map, ModelKind::Aggregate)?;
    let parents = parse_parents(map)?;
    let mode = parse_mode(map)?;
    let (k, d) = (parents.len(), metadata.state_dim);

    let theta = listing.tensor(THETA_TENSOR);
    if let Some(entry) = theta {
        check_theta_shape(entry, k, d)?;
    }
    let ensemble: Vec<&TensorEntry> = listing
        .tensors
        .iter()
        .filter(|t| t.name != THETA_TENSOR)
        .collect();
    let aux = read_ensemble(&ensemble, tensors, &metadata)?;
    if theta.is_none() {
        return Err(FormatError::MissingTensor {
            name: THETA_TENSOR.into(),
        });
    }
    let weights = tensor_values(tensors, THETA_TENSOR)?;
    check_aux_row(mode, &weights, k, d)?;
    Ok(AggregateFile {
        metadata,
        mode,
        parents,
        weights,
        aux,
    })
}

/// `theta_agg` is `[K + 1, D]`: a matrix, K + 1 rows, D columns — each its own rule.
fn check_theta_shape(entry: &TensorEntry, k: usize, d: usize) -> Result<(), FormatError> {
    let expected = vec![k as u64 + 1, d as u64];
    let [rows, columns] = entry.shape[..] else {
        return Err(FormatError::ShapeMismatch {
            name: THETA_TENSOR.into(),
            actual: entry.shape.clone(),
            expected,
            from: "transam.parents, transam.state_dim".into(),
        });
    };
    if rows != expected[0] {
        return Err(FormatError::ThetaRowsMismatch {
            rows,
            parents: k,
            expected: expected[0],
        });
    }
    if columns != expected[1] {
        return Err(FormatError::ThetaColumnsMismatch {
            columns,
            state_dim: d,
        });
    }
    Ok(())
}

/// In `no_aux` the auxiliary row (row K) is 0: the model never evaluates the auxiliary
/// ensemble, so any other weight there would be stored and silently ignored.
fn check_aux_row(
    mode: AggregationMode,
    weights: &[f32],
    k: usize,
    d: usize,
) -> Result<(), FormatError> {
    if mode != AggregationMode::NoAux {
        return Ok(());
    }
    match weights[k * d..].iter().position(|&w| w != 0.0) {
        Some(dim) => Err(FormatError::AuxRowNotZero {
            row: k,
            dim,
            value: weights[k * d + dim],
        }),
        None => Ok(()),
    }
}

/// `transam.parents`: a JSON array of K ≥ 1 digests, none twice.
fn parse_parents(map: &BTreeMap<String, String>) -> Result<Vec<String>, FormatError> {
    let raw = get(map, keys::PARENTS)?;
    let parents: Vec<String> = serde_json::from_str(raw).map_err(|e| {
        invalid(
            keys::PARENTS,
            raw,
            format!("expected a JSON array of sha256 digests (strings): {e}"),
        )
    })?;
    if parents.is_empty() {
        return Err(invalid(
            keys::PARENTS,
            raw,
            "an aggregate has at least one parent (a model without parents is a source)",
        ));
    }
    let mut seen: HashMap<&str, usize> = HashMap::with_capacity(parents.len());
    for (index, digest) in parents.iter().enumerate() {
        if !is_digest(digest) {
            return Err(FormatError::InvalidParentDigest {
                index,
                value: digest.clone(),
            });
        }
        if let Some(&first) = seen.get(digest.as_str()) {
            return Err(FormatError::DuplicateParent {
                digest: digest.clone(),
                first,
                second: index,
            });
        }
        seen.insert(digest, index);
    }
    Ok(parents)
}

/// The `transam.aggregation_mode` values, one per mode an aggregate may have.
const MODES: [(AggregationMode, &str); 3] = [
    (AggregationMode::Full, "full"),
    (AggregationMode::NoAux, "no_aux"),
    (AggregationMode::MeanAgg, "mean_agg"),
];

fn mode_name(mode: AggregationMode) -> Result<&'static str, FormatError> {
    MODES
        .iter()
        .find(|(m, _)| *m == mode)
        .map(|(_, name)| *name)
        .ok_or_else(|| {
            invalid(
                keys::AGGREGATION_MODE,
                "scratch",
                "a scratch model has no parents: write its auxiliary ensemble as a source",
            )
        })
}

fn parse_mode(map: &BTreeMap<String, String>) -> Result<AggregationMode, FormatError> {
    let raw = get(map, keys::AGGREGATION_MODE)?;
    MODES
        .iter()
        .find(|(_, name)| *name == raw)
        .map(|(m, _)| *m)
        .ok_or_else(|| {
            invalid(
                keys::AGGREGATION_MODE,
                raw,
                "expected `full`, `no_aux` or `mean_agg`",
            )
        })
}
