//! Source models on the wire: a stored model version and pages of them.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// A stored source model version (immutable except description, tags, aliases).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ModelRecord {
    /// Lowercase hex sha256 of the file: the version's identity.
    pub digest: String,
    pub size_bytes: u64,
    pub cell: String,
    pub description: String,
    pub tags: Vec<String>,
    pub aliases: Vec<String>,
    /// Environment driver id from `transam.env` (e.g. `sim`, `ur5`).
    pub driver: String,
    /// Hole orientation φ (rad) from `transam.env`.
    pub phi: f64,
    pub state_dim: u32,
    pub action_dim: u32,
    /// Hidden layer widths.
    pub hidden: Vec<u32>,
    pub ensemble_size: u32,
    /// The instance description `{driver, phi, params}` from `transam.env`.
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub environment: serde_json::Value,
    /// The file's raw `__metadata__` map.
    pub metadata: BTreeMap<String, String>,
    /// Name of the token that uploaded it.
    pub uploaded_by: String,
    /// Upload time, RFC 3339 UTC.
    pub created_at: String,
    /// Path of the bytes.
    pub download_url: String,
}

/// A page of models.
#[derive(Debug, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ModelPage {
    pub models: Vec<ModelRecord>,
    /// Pass as `page_token` to get the next page; absent on the last page.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next_page_token: Option<String>,
}

/// Body of `PATCH /api/v1/models/{ref}`: only these fields can change. Absent fields are
/// left as they are; `tags` and `aliases` replace the whole set.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ModelPatch {
    pub description: Option<String>,
    pub tags: Option<Vec<String>>,
    /// Aliases to point at this model; an alias held by another model moves here.
    pub aliases: Option<Vec<String>>,
}
