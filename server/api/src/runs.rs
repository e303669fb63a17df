//! Transfer runs on the wire: created with their sources (by digest, in θ_agg row order),
//! appended episode by episode, completed with θ_agg.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The values of e for "success rate up to e" (docs/reference.md "Evaluation protocol").
pub const SUCCESS_HORIZONS: [u32; 4] = [5, 10, 15, 20];

pub const METHODS: [&str; 4] = ["transam", "no-aux", "mean-agg", "scratch"];

/// How a run's sources may have been chosen (`transam pull --select`).
pub const SELECTION_METHODS: [&str; 3] = ["nearest", "best-fit", "explicit"];

/// At most this many candidates in a selection.
pub const MAX_SELECTION_CANDIDATES: usize = 1000;

/// The target instance a run learned.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Instance {
    pub driver: String,
    pub phi: f64,
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub params: serde_json::Map<String, serde_json::Value>,
}

/// Body of `POST /api/v1/runs` (also serialised by the cell client).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CreateRun {
    pub target_cell: String,
    pub instance: Instance,
    /// Source model digests in θ_agg row order (empty for `scratch`).
    pub sources: Vec<String>,
    /// `transam`, `no-aux`, `mean-agg` or `scratch`.
    pub method: String,
    pub client_version: String,
    /// State dimension D (must equal every source's).
    #[serde(deserialize_with = "crate::integer::exact")]
    pub state_dim: u32,
    /// How the sources were chosen (optional): every run source must be one of its
    /// candidates.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<SourceSelection>,
}

/// How a run's sources were chosen, as the cell reports it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SourceSelection {
    /// `nearest` (closest φ), `best-fit` (lowest one-step prediction error on the
    /// target's first, random-action episode) or `explicit` (digests chosen by hand).
    pub method: String,
    /// best-fit (required there, absent otherwise): seed of the random-action episode,
    /// at most 2^63 − 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[serde(deserialize_with = "crate::integer::exact_opt")]
    pub seed: Option<u64>,
    /// best-fit (required there, absent otherwise): transitions the errors were measured on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[serde(deserialize_with = "crate::integer::exact_opt")]
    pub transitions: Option<u32>,
    /// Every candidate considered, best first (at most 1000, registered models, each once).
    pub candidates: Vec<SelectionCandidate>,
}

/// One candidate of a [`SourceSelection`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SelectionCandidate {
    /// 1-based and consecutive in list order.
    #[serde(deserialize_with = "crate::integer::exact")]
    pub rank: u32,
    /// sha256 digest of a registered model.
    pub digest: String,
    /// best-fit (required there, absent otherwise): mean squared one-step prediction
    /// error, finite and ≥ 0, non-decreasing with the rank.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub one_step_error: Option<f64>,
}

/// A run's source selection as stored, with each candidate's cell and φ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RunSelection {
    /// `nearest`, `best-fit` or `explicit`.
    pub method: String,
    pub seed: Option<u64>,
    pub transitions: Option<u32>,
    /// Best first.
    pub candidates: Vec<RankedCandidate>,
}

/// One stored candidate of a [`RunSelection`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RankedCandidate {
    pub rank: u32,
    pub digest: String,
    pub cell: String,
    pub phi: f64,
    pub one_step_error: Option<f64>,
    /// The candidate's row in θ_agg (0-based position among the run's sources), if the
    /// run used it.
    pub source_position: Option<u32>,
}

/// One episode of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Episode {
    /// 1-based, consecutive.
    #[serde(deserialize_with = "crate::integer::exact")]
    pub index: u32,
    #[serde(rename = "return")]
    pub ep_return: f64,
    pub success: bool,
    #[serde(deserialize_with = "crate::integer::exact")]
    pub steps: u32,
}

/// Body of `POST /api/v1/runs/{id}/complete` (also serialised by the cell client).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CompleteRun {
    /// θ_agg: K+1 rows (sources in order, then aux) of D finite numbers.
    pub theta_agg: Vec<Vec<f64>>,
    /// K+1 labels, one per row.
    pub row_labels: Vec<String>,
    /// Optional check: must equal the first successful episode's index.
    #[serde(default, deserialize_with = "crate::integer::exact_opt")]
    pub first_success: Option<u32>,
    /// Optional check: e → success indicator (1 if first success ≤ e, else 0) for e in
    /// 5, 10, 15, 20.
    pub success_up_to: Option<BTreeMap<String, f64>>,
}

/// A source of a run as stored.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RunSource {
    pub digest: String,
    pub cell: String,
    pub phi: f64,
    pub driver: String,
    /// Set while the source model is yanked (the run keeps it; it stays downloadable).
    #[serde(default)]
    pub yanked: Option<crate::models::Yank>,
}

/// A transfer run.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RunRecord {
    pub id: i64,
    pub target_cell: String,
    pub instance: Instance,
    pub method: String,
    pub client_version: String,
    pub state_dim: u32,
    /// `running` or `completed`.
    pub status: String,
    pub created_by: String,
    pub created_at: String,
    pub completed_at: Option<String>,
    pub sources: Vec<RunSource>,
    pub episodes: Vec<Episode>,
    pub theta_agg: Option<Vec<Vec<f64>>>,
    pub row_labels: Option<Vec<String>>,
    /// Index of the first successful episode so far.
    pub first_success: Option<u32>,
    /// e → 1 if the first success is ≤ e, else 0 (set once completed).
    pub success_up_to: Option<BTreeMap<String, f64>>,
    /// How the sources were chosen, if the cell reported it.
    #[serde(default)]
    pub selection: Option<RunSelection>,
    /// The digest of the model the run's cell published as this run's final model (the
    /// model whose `run` is this run's id), if one was; null otherwise, and when an older
    /// registry answered.
    #[serde(default)]
    pub published_model: Option<String>,
}

#[derive(Debug, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RunPage {
    pub runs: Vec<RunRecord>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next_page_token: Option<String>,
}

/// Index of the first successful episode.
pub fn first_success(episodes: &[Episode]) -> Option<u32> {
    episodes.iter().find(|e| e.success).map(|e| e.index)
}

/// Per horizon e of [`SUCCESS_HORIZONS`]: 1 if the first success is at or before e, else 0
/// (one session's success rate; cells send it, the registry checks it with this).
pub fn success_up_to(first: Option<u32>) -> BTreeMap<String, f64> {
    SUCCESS_HORIZONS
        .iter()
        .map(|&e| {
            (
                e.to_string(),
                if first.is_some_and(|f| f <= e) {
                    1.0
                } else {
                    0.0
                },
            )
        })
        .collect()
}
