//! The model file format: a source ensemble, or an aggregate (θ_agg, an auxiliary ensemble
//! and its parents' digests), as a safetensors file with typed metadata, and a strict
//! reader that rejects every malformed or inconsistent file with a specific error.
//! `docs/model-format.md` is the user-facing specification; this module implements it.
//!
//! Writing goes `EnsembleParams` + [`ModelMetadata`] → bytes ([`write_model`]; an
//! aggregate: [`write_aggregate`]); reading runs the strict header checks ([`inspect`]), the
//! `safetensors` crate's own parser, the metadata checks (version and kind first), the
//! layout checks (names, shapes against the metadata), the finiteness check per tensor and
//! finally [`EnsembleParams::validate`]. Loading an aggregate with its parents is
//! `crate::lineage`'s.

mod aggregate;
mod error;
mod header;
mod layout;
mod metadata;

use std::collections::{BTreeMap, HashSet};
use std::fs;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use safetensors::SafeTensors;
use serde::Serialize;

pub use aggregate::{AggregateFile, THETA_TENSOR, is_digest, read_aggregate, write_aggregate};
pub use error::FormatError;
pub use header::{ALLOWED_DTYPE, HEADER_CAP, METADATA_KEY, TensorEntry, TensorListing, inspect};
pub use layout::{BnStat, NormStat, TensorRole, layout, layout_len};
pub use metadata::{
    AGGREGATE_FORMAT_VERSION, DEFAULT_BN_EPS, EnvironmentMeta, FORMAT_VERSION, KEY_PREFIX,
    ModelKind, ModelMetadata, SUPPORTED_VERSIONS, keys, timestamp_rfc3339,
};

use crate::params::{BatchNormParams, DenseParams, EnsembleParams, MlpParams, Normalizer};

/// A model file's content: the typed metadata and the ensemble's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFile {
    pub metadata: ModelMetadata,
    pub params: EnsembleParams,
}

/// Parses and fully validates a source model file (an aggregate is refused as
/// [`FormatError::WrongKind`]; [`read_any`] reads either kind).
pub fn read_model(bytes: &[u8]) -> Result<ModelFile, FormatError> {
    let (listing, tensors) = parse_both(bytes)?;
    source_from(&listing, &tensors)
}

/// A model file of either kind, fully validated.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyModelFile {
    Source(ModelFile),
    Aggregate(AggregateFile),
}

impl AnyModelFile {
    /// The metadata every file has (for an aggregate: its auxiliary ensemble's sizes, its
    /// target environment and provenance).
    pub fn metadata(&self) -> &ModelMetadata {
        match self {
            AnyModelFile::Source(f) => &f.metadata,
            AnyModelFile::Aggregate(f) => &f.metadata,
        }
    }

    pub fn kind(&self) -> ModelKind {
        match self {
            AnyModelFile::Source(_) => ModelKind::Source,
            AnyModelFile::Aggregate(_) => ModelKind::Aggregate,
        }
    }
}

/// Parses and fully validates a model file of either kind: the version, then
/// `transam.kind`, decide which rules apply.
pub fn read_any(bytes: &[u8]) -> Result<AnyModelFile, FormatError> {
    let (listing, tensors) = parse_both(bytes)?;
    let version = metadata::version(&listing.metadata)?;
    match metadata::kind(&listing.metadata, version)? {
        ModelKind::Source => source_from(&listing, &tensors).map(AnyModelFile::Source),
        ModelKind::Aggregate => {
            aggregate::aggregate_from(&listing, &tensors).map(AnyModelFile::Aggregate)
        }
    }
}

/// The strict header checks, then the `safetensors` crate's own parser.
fn parse_both(bytes: &[u8]) -> Result<(TensorListing, SafeTensors<'_>), FormatError> {
    let listing = header::parse_strict(bytes)?;
    let tensors = SafeTensors::deserialize(bytes).map_err(rejected)?;
    Ok((listing, tensors))
}

fn rejected(e: safetensors::SafeTensorError) -> FormatError {
    FormatError::RejectedBySafetensors {
        reason: e.to_string(),
    }
}

fn source_from(
    listing: &TensorListing,
    tensors: &SafeTensors<'_>,
) -> Result<ModelFile, FormatError> {
    let metadata = ModelMetadata::from_map(&listing.metadata)?;
    let entries: Vec<&TensorEntry> = listing.tensors.iter().collect();
    let params = read_ensemble(&entries, tensors, &metadata)?;
    Ok(ModelFile { metadata, params })
}

/// The ensemble stored under `meta` in the source layout, from exactly `entries` (a
/// source's tensors; an aggregate's less `theta_agg`): names, shapes, presence, values,
/// then [`EnsembleParams::validate`].
fn read_ensemble(
    entries: &[&TensorEntry],
    tensors: &SafeTensors<'_>,
    meta: &ModelMetadata,
) -> Result<EnsembleParams, FormatError> {
    // Names and shapes first; nothing is allocated from the metadata's sizes until the
    // file's own tensors have shown that those sizes are real.
    let mut roles = Vec::with_capacity(entries.len());
    for t in entries {
        let role = TensorRole::parse(&t.name).ok_or_else(|| FormatError::UnknownTensor {
            name: t.name.clone(),
            reason: "not a tensor name of the layout (see docs/model-format.md)".into(),
        })?;
        if let Some(reason) = role.out_of_range(meta) {
            return Err(FormatError::UnknownTensor {
                name: t.name.clone(),
                reason,
            });
        }
        let (expected, from) = role.shape(meta);
        if t.shape != expected {
            return Err(FormatError::ShapeMismatch {
                name: t.name.clone(),
                actual: t.shape.clone(),
                expected,
                from: from.into(),
            });
        }
        roles.push(role);
    }
    // Names are unique and canonical, so the roles are distinct members of the layout; if
    // there are fewer than the layout has, one is missing among its first `roles.len() + 1`.
    if layout_len(meta) != Some(roles.len()) {
        let present: HashSet<TensorRole> = roles.iter().copied().collect();
        if let Some(missing) = layout(meta).find(|r| !present.contains(r)) {
            return Err(FormatError::MissingTensor {
                name: missing.name(),
            });
        }
    }

    let mut params = empty_params(meta);
    for (t, role) in entries.iter().zip(&roles) {
        *slot(&mut params, role) = tensor_values(tensors, &t.name)?;
    }
    params.validate().map_err(FormatError::InvalidParams)?;
    Ok(params)
}

/// The decoded values of tensor `name` (finite, or [`FormatError::NonFinite`]).
fn tensor_values(tensors: &SafeTensors<'_>, name: &str) -> Result<Vec<f32>, FormatError> {
    let view = tensors.tensor(name).map_err(rejected)?;
    decode_f32(name, view.data())
}

/// Serialises a source model file. Fails, naming the field, if the parameters are invalid
/// or the metadata disagrees with them; whatever this returns, [`read_model`] accepts.
/// With `format_version` 1 ([`FORMAT_VERSION`]) the bytes are those every earlier build
/// wrote for the same model.
pub fn write_model(file: &ModelFile) -> Result<Vec<u8>, FormatError> {
    let (meta, params) = (&file.metadata, &file.params);
    params.validate().map_err(FormatError::InvalidParams)?;
    meta.check_matches(params)?;
    let metadata_map = meta.to_map()?;
    let tensors = layout(meta)
        .map(|role| (role.name(), role.shape(meta).0, role.data(params)))
        .collect();
    encode(&metadata_map, tensors)
}

/// The file of `metadata` and `tensors` (name, shape, values), laid out as the
/// `safetensors` crate lays it out (`__metadata__` first, tensors sorted by name with
/// ascending offsets, padded with spaces to a multiple of 8), but written here with sorted
/// metadata keys: `safetensors::serialize` keeps metadata in a `HashMap`, so two writes of
/// one model would differ in bytes — and so in sha256, which is the registry's version id.
/// The result is checked with both parsers.
fn encode(
    metadata: &BTreeMap<String, String>,
    mut tensors: Vec<(String, Vec<u64>, &[f32])>,
) -> Result<Vec<u8>, FormatError> {
    tensors.sort_by(|a, b| a.0.cmp(&b.0));

    #[derive(Serialize)]
    struct Entry<'a> {
        dtype: &'a str,
        shape: &'a [u64],
        data_offsets: [u64; 2],
    }
    let mut header = String::from("{");
    header.push_str(&json(METADATA_KEY)?);
    header.push(':');
    header.push_str(&json(metadata)?);
    let mut offset = 0u64;
    for (name, shape, data) in &tensors {
        let end = offset + 4 * data.len() as u64;
        header.push(',');
        header.push_str(&json(name.as_str())?);
        header.push(':');
        header.push_str(&json(&Entry {
            dtype: ALLOWED_DTYPE,
            shape,
            data_offsets: [offset, end],
        })?);
        offset = end;
    }
    header.push('}');
    while header.len() % 8 != 0 {
        header.push(' ');
    }
    let header_len = header.len() as u64;
    if header_len > HEADER_CAP {
        return Err(FormatError::HeaderTooLarge {
            header_len,
            cap: HEADER_CAP,
        });
    }

    let mut out = Vec::with_capacity(8 + header.len() + offset as usize);
    out.extend_from_slice(&header_len.to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for (_, _, data) in &tensors {
        for v in data.iter() {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    // Belt and braces: both parsers accept what we wrote.
    parse_both(&out)?;
    Ok(out)
}

/// Reads and validates the model file at `path`.
pub fn read_model_file(path: impl AsRef<Path>) -> Result<ModelFile, FormatError> {
    let path = path.as_ref();
    let bytes = fs::read(path).map_err(|e| io_error("cannot read", path, &e))?;
    read_model(&bytes)
}

/// Writes a source model file to `path` atomically ([`write_file_atomically`]).
pub fn write_model_file(path: impl AsRef<Path>, file: &ModelFile) -> Result<(), FormatError> {
    write_file_atomically(path.as_ref(), &write_model(file)?)
}

/// Writes `bytes` (a model file) to `path` atomically: into a temporary file in the same
/// directory, flushed to disk, then renamed over `path`, so a reader never sees half a file.
pub fn write_file_atomically(path: &Path, bytes: &[u8]) -> Result<(), FormatError> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let Some(name) = path.file_name() else {
        return Err(FormatError::Io {
            op: "cannot write",
            path: path.display().to_string(),
            reason: "the path does not name a file".into(),
        });
    };
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let tmp = dir.join(format!(
        ".{}.{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut f = fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        // The temporary file may or may not exist; there is nothing more to report.
        let _ = fs::remove_file(&tmp);
        io_error("cannot write", path, &e)
    })
}

fn io_error(op: &'static str, path: &Path, e: &std::io::Error) -> FormatError {
    FormatError::Io {
        op,
        path: path.display().to_string(),
        reason: e.to_string(),
    }
}

/// Little-endian F32 bytes to values, rejecting NaN and infinities by tensor name.
fn decode_f32(name: &str, bytes: &[u8]) -> Result<Vec<f32>, FormatError> {
    let mut values = Vec::with_capacity(bytes.len() / 4);
    for (index, chunk) in bytes.chunks_exact(4).enumerate() {
        let value = f32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]);
        if !value.is_finite() {
            return Err(FormatError::NonFinite {
                name: name.into(),
                index,
                value,
            });
        }
        values.push(value);
    }
    Ok(values)
}

/// Parameters with the metadata's structure and empty value vectors, filled by `slot`.
fn empty_params(meta: &ModelMetadata) -> EnsembleParams {
    let mut widths = vec![meta.state_dim + meta.action_dim];
    widths.extend(&meta.hidden);
    widths.push(meta.state_dim);
    let member = MlpParams {
        layers: widths
            .windows(2)
            .map(|w| DenseParams {
                inputs: w[0],
                outputs: w[1],
                weight: Vec::new(),
                bias: Vec::new(),
            })
            .collect(),
        norms: meta
            .hidden
            .iter()
            .map(|_| BatchNormParams {
                gamma: Vec::new(),
                beta: Vec::new(),
                running_mean: Vec::new(),
                running_var: Vec::new(),
                eps: meta.bn_eps,
            })
            .collect(),
    };
    let empty_norm = || Normalizer {
        mean: Vec::new(),
        std: Vec::new(),
    };
    EnsembleParams {
        state_dim: meta.state_dim,
        action_dim: meta.action_dim,
        members: vec![member; meta.ensemble_size],
        input_norm: empty_norm(),
        target_norm: empty_norm(),
    }
}

/// The vector of `params` that `role` fills (indices checked against the metadata).
fn slot<'p>(params: &'p mut EnsembleParams, role: &TensorRole) -> &'p mut Vec<f32> {
    let norm = |n: &'p mut Normalizer, s: NormStat| match s {
        NormStat::Mean => &mut n.mean,
        NormStat::Std => &mut n.std,
    };
    match *role {
        TensorRole::Weight { member, layer } => &mut params.members[member].layers[layer].weight,
        TensorRole::Bias { member, layer } => &mut params.members[member].layers[layer].bias,
        TensorRole::BatchNorm {
            member,
            layer,
            stat,
        } => {
            let bn = &mut params.members[member].norms[layer];
            match stat {
                BnStat::Gamma => &mut bn.gamma,
                BnStat::Beta => &mut bn.beta,
                BnStat::RunningMean => &mut bn.running_mean,
                BnStat::RunningVar => &mut bn.running_var,
            }
        }
        TensorRole::InputNorm(s) => norm(&mut params.input_norm, s),
        TensorRole::TargetNorm(s) => norm(&mut params.target_norm, s),
    }
}

/// `serde_json::to_string` for header pieces (it fails only on non-string map keys, which
/// the types used here do not have).
fn json<T: Serialize + ?Sized>(value: &T) -> Result<String, FormatError> {
    serde_json::to_string(value).map_err(|e| FormatError::InvalidMetadataValue {
        key: METADATA_KEY.into(),
        value: String::new(),
        reason: format!("cannot encode the header: {e}"),
    })
}
