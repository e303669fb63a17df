//! Typed `__metadata__`: the scalars of a model file (format version, kind, sizes,
//! environment, provenance), each under one documented `transam.*` key, all values strings.
//!
//! Version 1 files are sources and have no `transam.kind`; version 2 adds `transam.kind`
//! (`source` or `aggregate`) and the aggregate's own keys, which `format::aggregate` reads.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use time::OffsetDateTime;
use time::format_description::well_known::Rfc3339;

use super::FormatError;
use crate::params::EnsembleParams;

/// The version a source file is written as. Sources have not changed since version 1, so
/// writing them as 1 keeps their bytes — and the sha256 the registry addresses them by —
/// those of earlier builds, and keeps them readable by readers that know only version 1.
pub const FORMAT_VERSION: u32 = 1;

/// The version that introduced aggregates (`transam.kind`), and the newest this crate knows.
pub const AGGREGATE_FORMAT_VERSION: u32 = 2;

/// Every version this reader accepts: 1 (sources) and 2 (sources and aggregates).
pub const SUPPORTED_VERSIONS: [u32; 2] = [FORMAT_VERSION, AGGREGATE_FORMAT_VERSION];

/// [`SUPPORTED_VERSIONS`] in words, for error messages.
const SUPPORTED_TEXT: &str = "1 and 2";

/// What a model file holds (`transam.kind` in version 2; version 1 holds sources only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// An ensemble learned on one environment instance.
    Source,
    /// A TRANS-AM target model: θ_agg, an auxiliary ensemble and the parents' digests.
    Aggregate,
}

impl ModelKind {
    /// The value of `transam.kind`.
    pub fn as_str(self) -> &'static str {
        match self {
            ModelKind::Source => "source",
            ModelKind::Aggregate => "aggregate",
        }
    }

    fn described(self) -> &'static str {
        match self {
            ModelKind::Source => "a source model",
            ModelKind::Aggregate => "an aggregate model",
        }
    }
}

/// Prefix of every key this format defines. Keys outside it are free entries
/// ([`ModelMetadata::extra`]); unknown keys inside it are errors.
pub const KEY_PREFIX: &str = "transam.";

/// The metadata keys: [`keys::ALL`] are version 1's (every file has them), [`keys::KIND`]
/// is new in version 2, [`keys::AGGREGATE`] are an aggregate's own.
pub mod keys {
    pub const FORMAT_VERSION: &str = "transam.format_version";
    pub const STATE_DIM: &str = "transam.state_dim";
    pub const ACTION_DIM: &str = "transam.action_dim";
    pub const HIDDEN: &str = "transam.hidden";
    pub const ENSEMBLE_SIZE: &str = "transam.ensemble_size";
    pub const BN_EPS: &str = "transam.bn_eps";
    pub const ENV: &str = "transam.env";
    pub const CREATED_AT: &str = "transam.created_at";
    pub const TRAINER: &str = "transam.trainer";
    /// Version 2: `source` or `aggregate`.
    pub const KIND: &str = "transam.kind";
    /// Aggregates: the parents' sha256 digests, a JSON array in θ row order.
    pub const PARENTS: &str = "transam.parents";
    /// Aggregates: `full`, `no_aux` or `mean_agg`.
    pub const AGGREGATION_MODE: &str = "transam.aggregation_mode";
    /// An aggregate's own keys.
    pub const AGGREGATE: [&str; 2] = [PARENTS, AGGREGATION_MODE];
    /// The keys of version 1, which every file has, in the order they are documented.
    pub const ALL: [&str; 9] = [
        FORMAT_VERSION,
        STATE_DIM,
        ACTION_DIM,
        HIDDEN,
        ENSEMBLE_SIZE,
        BN_EPS,
        ENV,
        CREATED_AT,
        TRAINER,
    ];
}

/// The environment instance a source model was trained on, stored as one JSON object
/// under `transam.env`, e.g. `{"driver":"sim","phi":-0.3,"params":{"seed":3}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvironmentMeta {
    /// Environment driver id (`sim`, `ur5`, ...). Not empty.
    pub driver: String,
    /// Hole orientation φ in radians.
    pub phi: f64,
    /// Further driver parameters; optional in the JSON (absent = empty).
    #[serde(default)]
    pub params: serde_json::Map<String, serde_json::Value>,
}

/// The typed content of a model file's `__metadata__`: for a source, its ensemble; for an
/// aggregate, its auxiliary ensemble, the target environment and provenance (the
/// aggregate's own keys are `format::AggregateFile`'s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMetadata {
    /// `transam.format_version`: [`FORMAT_VERSION`] for a source as this crate writes it
    /// (2 is accepted too), [`AGGREGATE_FORMAT_VERSION`] for an aggregate.
    pub format_version: u32,
    /// `transam.state_dim`: D.
    pub state_dim: usize,
    /// `transam.action_dim`: A.
    pub action_dim: usize,
    /// `transam.hidden`: widths of the hidden layers, as a JSON array, e.g. `[200,200]`.
    pub hidden: Vec<usize>,
    /// `transam.ensemble_size`: E, the number of members.
    pub ensemble_size: usize,
    /// `transam.bn_eps`: the ε of every batch-norm layer.
    pub bn_eps: f32,
    /// `transam.env`: the environment instance, as a JSON object.
    pub env: EnvironmentMeta,
    /// `transam.created_at`: RFC 3339 timestamp.
    pub created_at: String,
    /// `transam.trainer`: free text saying what produced the file.
    pub trainer: String,
    /// Every key outside the `transam.` namespace (e.g. `description`, `cell`).
    pub extra: BTreeMap<String, String>,
}

/// Formats a point in time as RFC 3339 in UTC (what `transam.created_at` holds).
pub fn timestamp_rfc3339(at: std::time::SystemTime) -> Result<String, FormatError> {
    OffsetDateTime::from(at)
        .format(&Rfc3339)
        .map_err(|e| invalid(keys::CREATED_AT, "", e.to_string()))
}

impl ModelMetadata {
    /// Metadata describing `params` (sizes and ε taken from them), with no extra entries.
    pub fn for_params(
        params: &EnsembleParams,
        env: EnvironmentMeta,
        created_at: impl Into<String>,
        trainer: impl Into<String>,
    ) -> Self {
        let bn_eps = params
            .members
            .first()
            .and_then(|m| m.norms.first())
            .map_or(DEFAULT_BN_EPS, |n| n.eps);
        ModelMetadata {
            format_version: FORMAT_VERSION,
            state_dim: params.state_dim,
            action_dim: params.action_dim,
            hidden: params.hidden_sizes(),
            ensemble_size: params.members.len(),
            bn_eps,
            env,
            created_at: created_at.into(),
            trainer: trainer.into(),
            extra: BTreeMap::new(),
        }
    }

    /// [`ModelMetadata::for_params`] of an aggregate's auxiliary ensemble `aux`: version
    /// [`AGGREGATE_FORMAT_VERSION`], `env` the instance the aggregate was learned on.
    pub fn for_aggregate(
        aux: &EnsembleParams,
        env: EnvironmentMeta,
        created_at: impl Into<String>,
        trainer: impl Into<String>,
    ) -> Self {
        ModelMetadata {
            format_version: AGGREGATE_FORMAT_VERSION,
            ..Self::for_params(aux, env, created_at, trainer)
        }
    }

    /// The string map stored as `__metadata__` of a source file (`transam.kind = source`
    /// from version 2 on). Fails, naming the field, on anything the reader would reject, so
    /// a written file always reads back.
    pub fn to_map(&self) -> Result<BTreeMap<String, String>, FormatError> {
        let mut map = self.common_map()?;
        if self.format_version >= AGGREGATE_FORMAT_VERSION {
            map.insert(keys::KIND.into(), ModelKind::Source.as_str().into());
        }
        // The writer accepts exactly what the reader accepts.
        self.check_reads_back(&Self::from_map(&map)?)?;
        Ok(map)
    }

    /// The keys every file has, and the free entries (not `transam.kind` nor an aggregate's
    /// keys).
    pub(crate) fn common_map(&self) -> Result<BTreeMap<String, String>, FormatError> {
        let env = serde_json::to_string(&self.env)
            .map_err(|e| invalid(keys::ENV, "", format!("cannot encode: {e}")))?;
        let hidden = serde_json::to_string(&self.hidden)
            .map_err(|e| invalid(keys::HIDDEN, "", format!("cannot encode: {e}")))?;
        let mut map = BTreeMap::new();
        for (key, value) in &self.extra {
            if key.starts_with(KEY_PREFIX) {
                return Err(invalid(
                    key,
                    value,
                    format!("extra keys must not start with `{KEY_PREFIX}`"),
                ));
            }
            if key.is_empty() || key.contains('\0') {
                return Err(FormatError::InvalidName {
                    name: key.clone(),
                    reason: "metadata keys must be non-empty and free of NUL",
                });
            }
            map.insert(key.clone(), value.clone());
        }
        for (key, value) in [
            (keys::FORMAT_VERSION, self.format_version.to_string()),
            (keys::STATE_DIM, self.state_dim.to_string()),
            (keys::ACTION_DIM, self.action_dim.to_string()),
            (keys::HIDDEN, hidden),
            (keys::ENSEMBLE_SIZE, self.ensemble_size.to_string()),
            // `Display` of f32 prints the shortest string that parses back to the same value.
            (keys::BN_EPS, self.bn_eps.to_string()),
            (keys::ENV, env),
            (keys::CREATED_AT, self.created_at.clone()),
            (keys::TRAINER, self.trainer.clone()),
        ] {
            map.insert(key.to_string(), value);
        }
        Ok(map)
    }

    /// Fails unless `back`, parsed from the map this metadata wrote, equals it.
    pub(crate) fn check_reads_back(&self, back: &ModelMetadata) -> Result<(), FormatError> {
        if back != self {
            return Err(invalid(
                super::header::METADATA_KEY,
                "",
                "the encoded metadata does not read back to the same value",
            ));
        }
        Ok(())
    }

    /// Parses and checks a source file's raw `__metadata__` map.
    pub fn from_map(map: &BTreeMap<String, String>) -> Result<Self, FormatError> {
        Self::parse(map, ModelKind::Source)
    }

    /// Parses and checks the keys every file has, for a file of kind `expected`: the
    /// version first, then the kind, then that no `transam.*` key is unknown to that
    /// version and kind, then each value.
    pub(crate) fn parse(
        map: &BTreeMap<String, String>,
        expected: ModelKind,
    ) -> Result<Self, FormatError> {
        let format_version = version(map)?;
        let found = kind(map, format_version)?;
        if found != expected {
            return Err(FormatError::WrongKind {
                expected: expected.described(),
                found: found.described(),
            });
        }
        let known = |k: &str| {
            keys::ALL.contains(&k)
                || (format_version >= AGGREGATE_FORMAT_VERSION && k == keys::KIND)
                || (found == ModelKind::Aggregate && keys::AGGREGATE.contains(&k))
        };
        if let Some(key) = map
            .keys()
            .find(|k| k.starts_with(KEY_PREFIX) && !known(k.as_str()))
        {
            return Err(FormatError::UnknownMetadataKey {
                key: key.clone(),
                version: format_version,
            });
        }

        let state_dim = parse_positive(keys::STATE_DIM, get(map, keys::STATE_DIM)?)?;
        let raw_action = get(map, keys::ACTION_DIM)?;
        let action_dim = parse_positive(keys::ACTION_DIM, raw_action)?;
        if state_dim.checked_add(action_dim).is_none() {
            return Err(invalid(
                keys::ACTION_DIM,
                raw_action,
                "state_dim + action_dim overflows",
            ));
        }
        let raw_hidden = get(map, keys::HIDDEN)?;
        let hidden: Vec<usize> = serde_json::from_str(raw_hidden).map_err(|e| {
            invalid(
                keys::HIDDEN,
                raw_hidden,
                format!("expected a JSON array of layer widths: {e}"),
            )
        })?;
        if let Some(i) = hidden.iter().position(|&h| h == 0) {
            return Err(invalid(
                keys::HIDDEN,
                raw_hidden,
                format!("hidden layer {i} has width 0"),
            ));
        }
        let ensemble_size = parse_positive(keys::ENSEMBLE_SIZE, get(map, keys::ENSEMBLE_SIZE)?)?;

        let raw_eps = get(map, keys::BN_EPS)?;
        let bn_eps: f32 = raw_eps
            .parse()
            .map_err(|e| invalid(keys::BN_EPS, raw_eps, format!("not a number: {e}")))?;
        if !(bn_eps.is_finite() && bn_eps > 0.0) {
            return Err(invalid(
                keys::BN_EPS,
                raw_eps,
                "must be a positive finite number",
            ));
        }

        let raw_env = get(map, keys::ENV)?;
        let env: EnvironmentMeta = serde_json::from_str(raw_env).map_err(|e| {
            invalid(
                keys::ENV,
                raw_env,
                format!(
                    "expected {{\"driver\": string, \"phi\": number, \"params\": object}}: {e}"
                ),
            )
        })?;
        if env.driver.is_empty() {
            return Err(invalid(keys::ENV, raw_env, "`driver` must not be empty"));
        }
        if !env.phi.is_finite() {
            return Err(invalid(keys::ENV, raw_env, "`phi` must be finite"));
        }

        let created_at = get(map, keys::CREATED_AT)?;
        OffsetDateTime::parse(created_at, &Rfc3339).map_err(|e| {
            invalid(
                keys::CREATED_AT,
                created_at,
                format!("not an RFC 3339 timestamp: {e}"),
            )
        })?;
        let trainer = get(map, keys::TRAINER)?;

        let extra = map
            .iter()
            .filter(|(k, _)| !k.starts_with(KEY_PREFIX))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        Ok(ModelMetadata {
            format_version,
            state_dim,
            action_dim,
            hidden,
            ensemble_size,
            bn_eps,
            env,
            created_at: created_at.to_string(),
            trainer: trainer.to_string(),
            extra,
        })
    }

    /// Checks that these sizes and ε describe `params`, naming the first field that differs.
    pub fn check_matches(&self, params: &EnsembleParams) -> Result<(), FormatError> {
        let mismatch = |field, metadata: String, params: String| {
            Err(FormatError::MetadataMismatch {
                field,
                metadata,
                params,
            })
        };
        if self.state_dim != params.state_dim {
            return mismatch(
                "state_dim",
                self.state_dim.to_string(),
                params.state_dim.to_string(),
            );
        }
        if self.action_dim != params.action_dim {
            return mismatch(
                "action_dim",
                self.action_dim.to_string(),
                params.action_dim.to_string(),
            );
        }
        if self.ensemble_size != params.members.len() {
            return mismatch(
                "ensemble_size",
                self.ensemble_size.to_string(),
                format!("{} members", params.members.len()),
            );
        }
        for (e, m) in params.members.iter().enumerate() {
            let hidden: Vec<usize> = m.norms.iter().map(|n| n.gamma.len()).collect();
            if hidden != self.hidden {
                return mismatch(
                    "hidden",
                    format!("{:?}", self.hidden),
                    format!("{hidden:?} in member {e}"),
                );
            }
            if let Some((l, n)) = m
                .norms
                .iter()
                .enumerate()
                .find(|(_, n)| n.eps.to_bits() != self.bn_eps.to_bits())
            {
                return mismatch(
                    "bn_eps",
                    self.bn_eps.to_string(),
                    format!("{} in member {e} batch norm {l}", n.eps),
                );
            }
        }
        Ok(())
    }
}

/// ε used when a model has no batch-norm layer (PyTorch's default).
pub const DEFAULT_BN_EPS: f32 = 1e-5;

/// `transam.format_version`, checked before anything else: a newer file should say so, not
/// fail on its new keys.
pub(crate) fn version(map: &BTreeMap<String, String>) -> Result<u32, FormatError> {
    let raw = get(map, keys::FORMAT_VERSION)?;
    let found = parse_count(keys::FORMAT_VERSION, raw)?;
    SUPPORTED_VERSIONS
        .into_iter()
        .find(|&v| v as usize == found)
        .ok_or_else(|| FormatError::UnsupportedVersion {
            found: raw.to_string(),
            supported: SUPPORTED_TEXT,
        })
}

/// The kind of a file of `version`: always a source in version 1 (where `transam.kind` is
/// an unknown key), `transam.kind` from version 2 on.
pub(crate) fn kind(map: &BTreeMap<String, String>, version: u32) -> Result<ModelKind, FormatError> {
    if version < AGGREGATE_FORMAT_VERSION {
        return Ok(ModelKind::Source);
    }
    let raw = get(map, keys::KIND)?;
    [ModelKind::Source, ModelKind::Aggregate]
        .into_iter()
        .find(|k| k.as_str() == raw)
        .ok_or_else(|| invalid(keys::KIND, raw, "expected `source` or `aggregate`"))
}

pub(crate) fn get<'m>(
    map: &'m BTreeMap<String, String>,
    key: &'static str,
) -> Result<&'m str, FormatError> {
    map.get(key)
        .map(String::as_str)
        .ok_or(FormatError::MissingMetadataKey { key })
}

pub(crate) fn invalid(key: &str, value: &str, reason: impl Into<String>) -> FormatError {
    FormatError::InvalidMetadataValue {
        key: key.to_string(),
        value: value.to_string(),
        reason: reason.into(),
    }
}

/// A plain decimal count: ASCII digits only (no sign, spaces or exponent).
fn parse_count(key: &str, value: &str) -> Result<usize, FormatError> {
    if value.is_empty() || !value.bytes().all(|b| b.is_ascii_digit()) {
        return Err(invalid(key, value, "expected a decimal integer"));
    }
    value
        .parse()
        .map_err(|e| invalid(key, value, format!("out of range: {e}")))
}

fn parse_positive(key: &str, value: &str) -> Result<usize, FormatError> {
    match parse_count(key, value)? {
        0 => Err(invalid(key, value, "must be at least 1")),
        n => Ok(n),
    }
}
