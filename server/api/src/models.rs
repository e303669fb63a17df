//! Models on the wire: a stored model version (a factory line's source or a cell's
//! aggregate), pages of them, their lineage, and yanks.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// A stored model version (immutable except description, tags, aliases).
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
    /// Set while the model is yanked: it stays downloadable by digest but is left out of
    /// listings and source selection unless asked for. Absent (null) otherwise, and when
    /// an older registry answered.
    #[serde(default)]
    pub yanked: Option<Yank>,
    /// `source` (a factory line's ensemble) or `aggregate` (a cell's learned model, which
    /// names its parents). `source` when an older registry answered.
    #[serde(default = "source_kind")]
    pub kind: String,
    /// An aggregate's parents' digests, in θ_agg's row order; empty for a source.
    #[serde(default)]
    pub parents: Vec<String>,
    /// Generations down to the sources: 0 for a source, 1 + its deepest parent's for an
    /// aggregate. A cell that loads it evaluates that many levels of models.
    #[serde(default)]
    pub depth: u32,
    /// The digests of the yanked models among this model's ancestors (its parents, theirs,
    /// …), sorted; empty when none is. Such a model stays listed and downloadable: it is
    /// marked, so that whoever pulls it can see what it was built on.
    #[serde(default)]
    pub yanked_ancestors: Vec<String>,
    /// The id of the transfer run that learned this aggregate, when the cell that published
    /// it said so (`POST /api/v1/models?run=ID`); the run's `published_model` names it
    /// back. Null for a source, for an aggregate uploaded without `run`, and when an older
    /// registry answered.
    #[serde(default)]
    pub run: Option<i64>,
}

/// [`ModelRecord::kind`] of a source.
pub const SOURCE_KIND: &str = "source";
/// [`ModelRecord::kind`] of an aggregate.
pub const AGGREGATE_KIND: &str = "aggregate";

fn source_kind() -> String {
    SOURCE_KIND.to_string()
}

/// `GET /api/v1/models/{ref}/lineage`: the model's ancestors and descendants, nearest
/// generation first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Lineage {
    pub digest: String,
    /// Its parents, their parents, … (empty for a source).
    pub ancestors: Vec<LineageNode>,
    /// The aggregates built on it, and those built on them, ….
    pub descendants: Vec<LineageNode>,
}

/// One model of a lineage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct LineageNode {
    pub digest: String,
    /// `source` or `aggregate`.
    pub kind: String,
    /// The line or cell that uploaded it.
    pub cell: String,
    pub driver: String,
    pub phi: f64,
    /// The fewest generations between it and the model asked about (1: a parent or a
    /// child).
    pub depth: u32,
    /// Its own parents' digests in θ row order (the graph's edges).
    pub parents: Vec<String>,
    /// Whether it is yanked now.
    pub yanked: bool,
}

/// At most this many characters in a yank's reason.
pub const MAX_YANK_REASON_CHARS: usize = 500;

/// Why, by whom and when a model was yanked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Yank {
    /// What the yanking token's holder wrote (1 to 500 characters).
    pub reason: String,
    /// Name of the token that yanked the model.
    pub by: String,
    /// When, RFC 3339 UTC.
    pub at: String,
}

/// Body of `PUT /api/v1/models/{ref}/yank`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct YankRequest {
    /// Why the model should no longer be chosen: 1 to 500 characters, not only spaces,
    /// no control characters.
    pub reason: String,
}

/// One yank or un-yank of a model, as recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct YankEvent {
    /// `yank` or `unyank`.
    pub action: String,
    /// The yank's reason; null for an un-yank.
    pub reason: Option<String>,
    /// Name of the token that did it.
    pub by: String,
    /// When, RFC 3339 UTC.
    pub at: String,
}

/// `GET /api/v1/models/{ref}/yank`: a model's current yank and every yank and un-yank so
/// far, oldest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct YankHistory {
    pub digest: String,
    /// The current yank, null when the model is not yanked.
    pub yanked: Option<Yank>,
    pub events: Vec<YankEvent>,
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
