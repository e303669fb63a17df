//! Models, sources and aggregates alike: upload (streamed to a temp file or object of the
//! blob store, validated by the strict reader, an aggregate's parents and the run it names
//! (`?run=ID`) checked by `crate::lineage`, moved to its content address before its row is
//! inserted with its `run_id`), listing
//! with filters and keyset pagination, metadata, patching of the mutable fields
//! (description, tags, aliases). Yanking is `crate::yanks`; every
//! record read here carries its current yank. Uploads and patches follow the ownership
//! rules of `crate::ownership` and commit with their audit record; reads do neither.

use std::collections::BTreeMap;

use crate::db::{Connection, DbRow, Filter};
use axum::body::Body;
use axum::http::StatusCode;
use http_body_util::BodyExt;
use serde::Deserialize;
use sqlx::Row;
use utoipa::IntoParams;

use crate::error::{ApiError, ApiResult};
use crate::ownership::{self, Action, Actor, Object, Owner};
use crate::pagination::{decode_page_token, next_page_token, page_limit};
use crate::state::AppState;
use crate::storage::Sha256Hex;

/// Query parameters of `POST /api/v1/models` (the body is the raw safetensors file).
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct UploadParams {
    /// Factory line / cell that trained the model (1–100 printable characters).
    pub cell: String,
    /// Free text, at most 4096 characters.
    pub description: Option<String>,
    /// Comma-separated tags (each `[A-Za-z0-9][A-Za-z0-9._:-]{0,63}`, at most 32).
    pub tags: Option<String>,
    /// Id of the transfer run that learned this model: the file must be an aggregate
    /// whose parents are the run's sources in θ row order, the run's `target_cell` must
    /// be `cell`, and no other model may name the run already. Ignored when these bytes
    /// are already stored (the stored record is returned as it is).
    pub run: Option<i64>,
}

pub use transam_registry_api::models::{
    AGGREGATE_KIND, ModelPage, ModelPatch, ModelRecord, SOURCE_KIND, Yank,
};

/// Filters of `GET /api/v1/models`; all optional, combined with AND.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ModelFilter {
    pub driver: Option<String>,
    /// Smallest φ (inclusive).
    pub phi_min: Option<f64>,
    /// Largest φ (inclusive).
    pub phi_max: Option<f64>,
    pub state_dim: Option<u32>,
    pub action_dim: Option<u32>,
    pub ensemble_size: Option<u32>,
    /// Models carrying this tag.
    pub tag: Option<String>,
    pub cell: Option<String>,
    /// Also list yanked models (default false: a yanked model is left out).
    pub include_yanked: Option<bool>,
    /// Page size, 1–500 (default 50).
    pub limit: Option<u32>,
    /// `next_page_token` of the previous page.
    pub page_token: Option<String>,
}

/// What the strict reader extracted from a valid file.
#[derive(Debug)]
pub struct Extracted {
    pub driver: String,
    pub phi: f64,
    pub state_dim: usize,
    pub action_dim: usize,
    pub hidden: Vec<usize>,
    pub ensemble_size: usize,
    pub environment: serde_json::Value,
    pub metadata: BTreeMap<String, String>,
    /// [`SOURCE_KIND`] or [`AGGREGATE_KIND`].
    pub kind: &'static str,
    /// An aggregate's parents in θ row order (valid digests: the reader checked them).
    pub parents: Vec<String>,
}

/// Validates a model file of either kind with the `models` crate's strict reader: every
/// safetensors rule, the typed metadata, metadata/tensor agreement and finiteness, and for
/// an aggregate its θ_agg and parent list.
pub fn extract(bytes: &[u8]) -> ApiResult<Extracted> {
    use transam_models::format::AnyModelFile;
    let file = transam_models::format::read_any(bytes).map_err(format_error)?;
    let (metadata, kind, parents) = match &file {
        AnyModelFile::Source(f) => (f.metadata.to_map(), SOURCE_KIND, Vec::new()),
        AnyModelFile::Aggregate(f) => (f.to_map(), AGGREGATE_KIND, f.parents.clone()),
    };
    let metadata = metadata.map_err(format_error)?;
    let meta = file.metadata();
    let environment = serde_json::json!({
        "driver": meta.env.driver,
        "phi": meta.env.phi,
        "params": meta.env.params,
    });
    Ok(Extracted {
        kind,
        parents,
        driver: meta.env.driver.clone(),
        phi: meta.env.phi,
        state_dim: meta.state_dim,
        action_dim: meta.action_dim,
        hidden: meta.hidden.clone(),
        ensemble_size: meta.ensemble_size,
        environment,
        metadata,
    })
}

/// A strict-reader rejection as a 422 problem whose type carries the rule's stable code.
pub fn format_error(e: transam_models::format::FormatError) -> ApiError {
    ApiError::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        format!("format/{}", e.code()),
        format!("invalid model file: {e}"),
    )
    .field("body")
}

pub fn validate_cell(field: &str, cell: &str) -> ApiResult<()> {
    if cell.trim().is_empty() || cell.chars().count() > 100 || cell.chars().any(char::is_control) {
        return Err(ApiError::bad_field(
            field,
            format!("{field} must be 1 to 100 printable characters, got {cell:?}"),
        ));
    }
    Ok(())
}

pub fn validate_description(d: &str) -> ApiResult<()> {
    if d.chars().count() > 4096 {
        return Err(ApiError::bad_field(
            "description",
            "description is longer than 4096 characters",
        ));
    }
    Ok(())
}

pub fn validate_tag(field: &str, t: &str) -> ApiResult<()> {
    let mut chars = t.chars();
    let ok = t.len() <= 64
        && chars.next().is_some_and(|c| c.is_ascii_alphanumeric())
        && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | ':' | '-'));
    if !ok {
        return Err(ApiError::bad_field(
            field,
            format!("tag {t:?} must match [A-Za-z0-9][A-Za-z0-9._:-]{{0,63}}"),
        ));
    }
    Ok(())
}

fn validate_tags(field: &str, tags: &[String]) -> ApiResult<()> {
    if tags.len() > 32 {
        return Err(ApiError::bad_field(field, "at most 32 tags"));
    }
    tags.iter().try_for_each(|t| validate_tag(field, t))
}

/// Aliases: `[a-z][a-z0-9_-]{0,63}`, and never 64 hex digits (that would read as a digest).
pub fn validate_alias(a: &str) -> ApiResult<()> {
    let mut chars = a.chars();
    let ok = a.len() <= 64
        && chars.next().is_some_and(|c| c.is_ascii_lowercase())
        && chars.all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || matches!(c, '_' | '-'))
        && Sha256Hex::parse(a).is_none();
    if !ok {
        return Err(ApiError::bad_field(
            "aliases",
            format!("alias {a:?} must match [a-z][a-z0-9_-]{{0,63}} and not be a digest"),
        ));
    }
    Ok(())
}

/// A model reference in a path: a 64-hex digest or an alias. Anything else (including
/// `..` and percent-encoded traversal) is a 400 naming the parameter.
pub enum ModelRef {
    Digest(Sha256Hex),
    Alias(String),
}

impl ModelRef {
    pub fn parse(s: &str) -> ApiResult<Self> {
        if let Some(d) = Sha256Hex::parse(s) {
            return Ok(ModelRef::Digest(d));
        }
        validate_alias(s).map_err(|_| {
            ApiError::bad_field(
                "ref",
                format!("{s:?} is neither a sha256 digest (64 lowercase hex digits) nor an alias"),
            )
        })?;
        Ok(ModelRef::Alias(s.to_string()))
    }
}

/// The `tags` of an upload: comma-separated, no spaces, no empty items (`""` is none);
/// each item is checked by [`validate_tags`], before duplicates are dropped.
fn split_tags(tags: Option<&str>) -> Vec<String> {
    match tags {
        None | Some("") => Vec::new(),
        Some(list) => list.split(',').map(str::to_string).collect(),
    }
}

/// Sorted, each once (tags and aliases are sets).
fn sorted_set(mut tags: Vec<String>) -> Vec<String> {
    tags.sort();
    tags.dedup();
    tags
}

/// A model row with its tags and aliases, each comma-joined in no particular order
/// ([`list_column`] sorts them), and for an aggregate only (`CASE`, so that a source's read
/// does not look) its parents in θ row order and its yanked ancestors. Not `string_agg(tag, ',' ORDER BY tag)`: SQLite runs an
/// aggregate's ORDER BY through a sorter of its own, a temporary b-tree opened (page cache,
/// zeroed pages) and freed for every row, even where the index already gives the order;
/// with two per model that was a third of the server's instructions per GET by digest
/// (docs/registry.md, "Read path A/B").
const SELECT_MODEL: &str = "SELECT m.id, m.digest, m.size_bytes, m.cell, m.description, m.driver, m.phi, \
     m.state_dim, m.action_dim, m.hidden, m.ensemble_size, m.environment, m.metadata, \
     m.uploaded_by, m.created_at, \
     (SELECT string_agg(tag, ',') FROM model_tags WHERE model_id = m.id) AS tags, \
     (SELECT string_agg(alias, ',') FROM model_aliases WHERE model_id = m.id) AS aliases, \
     y.reason AS yank_reason, y.yanked_by, y.yanked_at, m.kind, m.depth, m.run_id, \
     CASE WHEN m.kind = 'aggregate' THEN (SELECT string_agg(p.digest, ',' ORDER BY mp.position) \
       FROM model_parents mp JOIN models p ON p.id = mp.parent_id WHERE mp.child_id = m.id) END AS parents, \
     CASE WHEN m.kind = 'aggregate' THEN (SELECT string_agg(a.digest, ',') \
       FROM model_ancestors x JOIN model_yanks ay ON ay.model_id = x.ancestor_id \
       JOIN models a ON a.id = x.ancestor_id WHERE x.descendant_id = m.id) END AS yanked_ancestors \
     FROM models m LEFT JOIN model_yanks y ON y.model_id = m.id";

/// A comma-joined column of [`SELECT_MODEL`] as a list in the order the query joined it
/// (an aggregate's parents: θ row order); none of its items holds a comma.
fn ordered_column(row: &DbRow, col: &str) -> Result<Vec<String>, sqlx::Error> {
    let s: Option<&str> = row.try_get(col)?;
    Ok(s.map(|s| s.split(',').map(str::to_string).collect())
        .unwrap_or_default())
}

/// A comma-joined column of [`SELECT_MODEL`] as a sorted list (the database joins tags,
/// aliases and yanked ancestors in any order).
fn list_column(row: &DbRow, col: &str) -> Result<Vec<String>, sqlx::Error> {
    let mut items = ordered_column(row, col)?;
    items.sort_unstable();
    Ok(items)
}

fn record_from_row(row: &DbRow) -> ApiResult<ModelRecord> {
    let digest: String = row.try_get("digest")?;
    // Borrowed: these are parsed, not kept (a copy each would be an allocation a read).
    let hidden: &str = row.try_get("hidden")?;
    let environment: &str = row.try_get("environment")?;
    let metadata: &str = row.try_get("metadata")?;
    let corrupt = |what: &str| ApiError::internal(format!("stored {what} of {digest} is corrupt"));
    Ok(ModelRecord {
        size_bytes: row.try_get::<i64, _>("size_bytes")? as u64,
        cell: row.try_get("cell")?,
        description: row.try_get("description")?,
        tags: list_column(row, "tags")?,
        aliases: list_column(row, "aliases")?,
        driver: row.try_get("driver")?,
        phi: row.try_get("phi")?,
        state_dim: row.try_get::<i64, _>("state_dim")? as u32,
        action_dim: row.try_get::<i64, _>("action_dim")? as u32,
        hidden: hidden
            .split(',')
            .filter(|s| !s.is_empty())
            .map(|s| s.parse::<u32>().map_err(|_| corrupt("hidden")))
            .collect::<ApiResult<_>>()?,
        ensemble_size: row.try_get::<i64, _>("ensemble_size")? as u32,
        environment: serde_json::from_str(environment).map_err(|_| corrupt("environment"))?,
        metadata: serde_json::from_str(metadata).map_err(|_| corrupt("metadata"))?,
        uploaded_by: row.try_get("uploaded_by")?,
        created_at: crate::time::rfc3339(row.try_get("created_at")?),
        download_url: format!("/api/v1/models/{digest}/download"),
        yanked: yank_from_row(row)?,
        kind: row.try_get("kind")?,
        parents: ordered_column(row, "parents")?,
        depth: u32::try_from(row.try_get::<i64, _>("depth")?).map_err(|_| corrupt("depth"))?,
        yanked_ancestors: list_column(row, "yanked_ancestors")?,
        run: row.try_get("run_id")?,
        digest,
    })
}

/// The current yank of a row that selected `yank_reason`, `yanked_by` and `yanked_at`
/// (null columns of the LEFT JOIN: not yanked).
pub fn yank_from_row(row: &DbRow) -> Result<Option<Yank>, sqlx::Error> {
    let reason: Option<String> = row.try_get("yank_reason")?;
    let by: Option<String> = row.try_get("yanked_by")?;
    let at: Option<i64> = row.try_get("yanked_at")?;
    Ok(match (reason, by, at) {
        (Some(reason), Some(by), Some(at)) => Some(Yank {
            reason,
            by,
            at: crate::time::rfc3339(at),
        }),
        _ => None,
    })
}

/// The 404 of a reference to no model, naming `ref`.
pub(crate) fn not_found(r: &ModelRef) -> ApiError {
    ApiError::not_found(match r {
        ModelRef::Digest(d) => format!("no model with digest {d}"),
        ModelRef::Alias(a) => format!("no model with alias {a:?}"),
    })
    .field("ref")
}

/// Looks a model up by digest or alias.
pub async fn get(state: &AppState, r: &ModelRef) -> ApiResult<ModelRecord> {
    // The digest is looked up in a subquery, not as `m.digest = $1` beside the yank's
    // LEFT JOIN: with that JOIN, SQLite's planner marks the bound digest as one that may
    // change the plan, and since sqlx clears the bindings before each use, the cached
    // statement was re-prepared (parsed and planned again) on every request. That took the
    // GET by digest to half the requests per second of `fb0dcc8`, which had no JOIN
    // (docs/registry.md, "Read path A/B").
    let (sql, key) = match r {
        ModelRef::Digest(d) => (
            format!("{SELECT_MODEL} WHERE m.id = (SELECT id FROM models WHERE digest = $1)"),
            d.as_str(),
        ),
        ModelRef::Alias(a) => (
            format!(
                "{SELECT_MODEL} WHERE m.id = (SELECT model_id FROM model_aliases WHERE alias = $1)"
            ),
            a.as_str(),
        ),
    };
    let row = crate::db::read(|| {
        sqlx::query(sqlx::AssertSqlSafe(sql.clone()))
            .bind(key)
            .fetch_optional(&state.db)
    })
    .await?;
    match row {
        Some(row) => record_from_row(&row),
        None => Err(not_found(r)),
    }
}

/// Resolves a reference to the digest and size of a registered model with one indexed
/// lookup (the download path needs neither tags nor aliases). 404 naming `ref` when there
/// is none.
pub async fn registered_blob(state: &AppState, r: &ModelRef) -> ApiResult<(Sha256Hex, u64)> {
    let (sql, key) = match r {
        ModelRef::Digest(d) => (
            "SELECT digest, size_bytes FROM models WHERE digest = $1",
            d.as_str(),
        ),
        ModelRef::Alias(a) => (
            "SELECT m.digest, m.size_bytes FROM model_aliases a JOIN models m \
             ON m.id = a.model_id WHERE a.alias = $1",
            a.as_str(),
        ),
    };
    let row = crate::db::read(|| sqlx::query(sql).bind(key).fetch_optional(&state.db)).await?;
    match row {
        Some(row) => {
            let digest = Sha256Hex::of_hex(&row.try_get::<String, _>("digest")?)?;
            let size = row.try_get::<i64, _>("size_bytes")?;
            let size = u64::try_from(size)
                .map_err(|_| ApiError::internal(format!("model {digest} has size {size}")))?;
            Ok((digest, size))
        }
        None => Err(not_found(r)),
    }
}

/// The row id of the model with this digest, if one is registered (runs refer to their
/// sources and selection candidates by it).
pub async fn id_by_digest(state: &AppState, digest: &Sha256Hex) -> ApiResult<Option<i64>> {
    let row = sqlx::query("SELECT id FROM models WHERE digest = $1")
        .bind(digest.as_str())
        .fetch_optional(&state.db)
        .await?;
    Ok(row.map(|r| r.try_get("id")).transpose()?)
}

/// A model's labels of one kind, one row each: how to add one (`$1` the model id, `$2`
/// the label) and how to remove them all (`$1` the model id).
struct Labels {
    insert: &'static str,
    delete_all: &'static str,
}

/// Tags.
const TAGS: Labels = Labels {
    insert: "INSERT INTO model_tags (model_id, tag) VALUES ($1, $2)",
    delete_all: "DELETE FROM model_tags WHERE model_id = $1",
};
/// Aliases: adding one moves it from any model that had it.
const ALIASES: Labels = Labels {
    insert: "INSERT INTO model_aliases (alias, model_id) VALUES ($2, $1) \
     ON CONFLICT (alias) DO UPDATE SET model_id = excluded.model_id",
    delete_all: "DELETE FROM model_aliases WHERE model_id = $1",
};

/// Inserts one row per value of `kind` for model `id`, inside the caller's transaction.
async fn insert_labels(
    conn: &mut Connection,
    id: i64,
    kind: &Labels,
    values: &[String],
) -> Result<(), sqlx::Error> {
    for v in values {
        sqlx::query(kind.insert)
            .bind(id)
            .bind(v)
            .execute(&mut *conn)
            .await?;
    }
    Ok(())
}

/// Replaces model `id`'s labels of `kind` with `values`, inside the caller's transaction.
async fn replace_labels(
    conn: &mut Connection,
    id: i64,
    kind: &Labels,
    values: &[String],
) -> Result<(), sqlx::Error> {
    sqlx::query(kind.delete_all)
        .bind(id)
        .execute(&mut *conn)
        .await?;
    insert_labels(conn, id, kind, values).await
}

/// Streams an upload into the blob store under a temp name (hashing as it goes),
/// validates it, moves it to its content address, then inserts the row. A store that
/// fails on the way is a 503 `blob-store-unavailable`, and the temp upload is dropped.
/// Returns whether a new version was created (false: these bytes were already stored).
///
/// The `cell` must be the token's principal unless it is admin (a 403 before the body is
/// read); the row (with the run it names, if any) and its `model.upload` audit record
/// commit together. A re-upload of stored bytes writes nothing, so it records nothing, and
/// its `run` is not looked at: the stored record wins.
pub async fn upload(
    state: &AppState,
    actor: &Actor,
    params: UploadParams,
    content_length: Option<u64>,
    body: Body,
) -> ApiResult<(bool, ModelRecord)> {
    validate_cell("cell", &params.cell)?;
    let permit = ownership::claim(
        &state.db,
        actor,
        Action::ModelUpload,
        Object::Cell(params.cell.clone()),
        Owner::Principal(&params.cell),
    )
    .await?;
    let description = params.description.unwrap_or_default();
    validate_description(&description)?;
    let tags = split_tags(params.tags.as_deref());
    validate_tags("tags", &tags)?;
    let tags = sorted_set(tags);
    let limit = state.config.max_body_bytes as u64;
    let too_large = || {
        ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "payload-too-large",
            format!("the model file exceeds the request size limit of {limit} bytes"),
        )
        .field("body")
    };
    if content_length.is_some_and(|n| n > limit) {
        return Err(too_large());
    }

    let mut upload = state.blobs.begin_upload().await?;
    let mut bytes = Vec::with_capacity(content_length.unwrap_or(0).min(limit) as usize);
    let mut body = body;
    while let Some(frame) = body.frame().await {
        let frame = frame.map_err(|e| {
            ApiError::bad_field("body", format!("reading the request body failed: {e}"))
        })?;
        if let Ok(chunk) = frame.into_data() {
            state.metrics.upload_bytes(chunk.len() as u64);
            if upload.len() + chunk.len() as u64 > limit {
                return Err(too_large());
            }
            upload.write(&chunk).await?;
            bytes.extend_from_slice(&chunk);
        }
    }
    let digest = upload.digest();
    let existing = ModelRef::Digest(digest.clone());
    if let Ok(record) = get(state, &existing).await {
        // Idempotent re-upload: same bytes, same version; the temp file is dropped.
        return Ok((false, record));
    }
    let ex = tokio::task::spawn_blocking(move || extract(&bytes).map(|e| (e, bytes.len())))
        .await
        .map_err(|e| ApiError::internal(format!("validation task failed: {e}")))??;
    let (ex, size) = ex;
    // Before anything is stored: an aggregate whose parent is unknown, yanked or of
    // another instance kind leaves no blob and no row.
    let parents = crate::lineage::check_parents(state, &ex).await?;
    // Likewise the run it names: the link must be true before the bytes are kept.
    if let Some(run) = params.run {
        crate::lineage::check_run(state, &ex, &params.cell, run).await?;
    }
    // The blob is complete at its content address before its row exists.
    let digest = upload.persist(&state.blobs).await?;
    let hidden = ex
        .hidden
        .iter()
        .map(|h| h.to_string())
        .collect::<Vec<_>>()
        .join(",");
    let mut tx = crate::db::begin_write(&state.db).await?;
    let inserted = sqlx::query(
        "INSERT INTO models (digest, size_bytes, cell, description, driver, phi, state_dim, \
         action_dim, hidden, ensemble_size, environment, metadata, uploaded_by, created_at, \
         kind, depth, run_id) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17) \
         ON CONFLICT (digest) DO NOTHING RETURNING id",
    )
    .bind(digest.as_str())
    .bind(size as i64)
    .bind(&params.cell)
    .bind(&description)
    .bind(&ex.driver)
    .bind(ex.phi)
    .bind(ex.state_dim as i64)
    .bind(ex.action_dim as i64)
    .bind(hidden)
    .bind(ex.ensemble_size as i64)
    .bind(ex.environment.to_string())
    .bind(serde_json::to_string(&ex.metadata).map_err(|e| ApiError::internal(e.to_string()))?)
    .bind(&actor.name)
    .bind(crate::time::now_millis())
    .bind(ex.kind)
    .bind(parents.depth)
    .bind(params.run)
    .fetch_optional(&mut *tx)
    .await;
    let inserted = match (inserted, params.run) {
        // Another model named the run between the check and this insert (the unique
        // index on `models.run_id` decides); this upload's blob is left as an orphan for
        // the sweep, as after a crash between a blob and its row.
        (Err(e), Some(run)) if crate::db::is_unique_violation(&e) => {
            drop(tx);
            let by: Option<String> =
                sqlx::query_scalar("SELECT digest FROM models WHERE run_id = $1")
                    .bind(run)
                    .fetch_optional(&state.db)
                    .await?;
            return Err(crate::lineage::run_already_published(run, by.as_deref()));
        }
        (inserted, _) => inserted?,
    };
    // No row: a concurrent upload of the same bytes committed first (one model per digest).
    let created = inserted.is_some();
    if let Some(row) = inserted {
        let id = row.try_get("id")?;
        crate::lineage::record(&mut tx, id, &parents).await?;
        insert_labels(&mut tx, id, &TAGS, &tags).await?;
        let detail = match params.run {
            Some(run) => format!("cell {}, {size} bytes, run {run}", params.cell),
            None => format!("cell {}, {size} bytes", params.cell),
        };
        permit
            .record(&mut tx, &Object::Model(digest.to_string()), &detail)
            .await?;
    }
    tx.commit().await?;
    Ok((created, get(state, &ModelRef::Digest(digest)).await?))
}

/// Lists models, newest first, with keyset pagination on the row id.
pub async fn list(state: &AppState, f: &ModelFilter) -> ApiResult<ModelPage> {
    let limit = page_limit(f.limit)?;
    for (name, v) in [("phi_min", f.phi_min), ("phi_max", f.phi_max)] {
        if v.is_some_and(|v| !v.is_finite()) {
            return Err(ApiError::bad_field(name, format!("{name} must be finite")));
        }
    }
    if let Some(t) = &f.tag {
        validate_tag("tag", t)?;
    }
    let mut q = Filter::new(SELECT_MODEL);
    q.push(" WHERE 1 = 1");
    if let Some(token) = &f.page_token {
        q.push(" AND m.id < ").int(decode_page_token(token)?);
    }
    if let Some(v) = &f.driver {
        q.push(" AND m.driver = ").text(v);
    }
    if let Some(v) = f.phi_min {
        q.push(" AND m.phi >= ").real(v);
    }
    if let Some(v) = f.phi_max {
        q.push(" AND m.phi <= ").real(v);
    }
    if let Some(v) = f.state_dim {
        q.push(" AND m.state_dim = ").int(i64::from(v));
    }
    if let Some(v) = f.action_dim {
        q.push(" AND m.action_dim = ").int(i64::from(v));
    }
    if let Some(v) = f.ensemble_size {
        q.push(" AND m.ensemble_size = ").int(i64::from(v));
    }
    if let Some(v) = &f.cell {
        q.push(" AND m.cell = ").text(v);
    }
    if let Some(v) = &f.tag {
        q.push(" AND EXISTS (SELECT 1 FROM model_tags t WHERE t.model_id = m.id AND t.tag = ")
            .text(v)
            .push(")");
    }
    if f.include_yanked != Some(true) {
        q.push(" AND y.model_id IS NULL");
    }
    q.push(" ORDER BY m.id DESC").limit(limit + 1);
    let rows = q.fetch_all(&state.db).await?;
    let mut models = Vec::with_capacity(rows.len());
    let mut last_id = None;
    for row in rows.iter().take(limit as usize) {
        last_id = Some(row.try_get::<i64, _>("id")?);
        models.push(record_from_row(row)?);
    }
    let next_page_token = next_page_token(rows.len(), limit, last_id);
    Ok(ModelPage {
        models,
        next_page_token,
    })
}

/// Applies a patch of the mutable fields, for the model's owner (or admin). Pointing an
/// alias at the model takes it from the model it named, which needs ownership of that
/// model too (403 naming its owner, `alias.move`); everything changes in one transaction
/// with its `model.patch` audit record.
pub async fn patch(
    state: &AppState,
    actor: &Actor,
    r: &ModelRef,
    p: ModelPatch,
) -> ApiResult<ModelRecord> {
    if let Some(d) = &p.description {
        validate_description(d)?;
    }
    if let Some(t) = &p.tags {
        validate_tags("tags", t)?;
    }
    let tags = p.tags.map(sorted_set);
    if let Some(a) = &p.aliases {
        if a.len() > 32 {
            return Err(ApiError::bad_field("aliases", "at most 32 aliases"));
        }
        a.iter().try_for_each(|a| validate_alias(a))?;
    }
    let aliases = p.aliases.map(sorted_set);
    let current = get(state, r).await?;
    let object = Object::Model(current.digest.clone());
    let permit = ownership::claim(
        &state.db,
        actor,
        Action::ModelPatch,
        object.clone(),
        Owner::Principal(&current.cell),
    )
    .await?;
    let mut tx = crate::db::begin_write(&state.db).await?;
    if aliases.is_some() {
        // Moving aliases between models in two concurrent patches would otherwise lock
        // alias rows in opposite orders (a deadlock on PostgreSQL).
        crate::db::lock_aliases(&mut tx).await?;
    }
    let id: i64 = sqlx::query("SELECT id FROM models WHERE digest = $1")
        .bind(&current.digest)
        .fetch_one(&mut *tx)
        .await?
        .try_get("id")?;
    let mut changed = Vec::new();
    if let Some(d) = &p.description {
        sqlx::query("UPDATE models SET description = $1 WHERE id = $2")
            .bind(d)
            .bind(id)
            .execute(&mut *tx)
            .await?;
        changed.push("description".to_string());
    }
    if let Some(tags) = &tags {
        replace_labels(&mut tx, id, &TAGS, tags).await?;
        changed.push(format!("tags [{}]", tags.join(",")));
    }
    if let Some(aliases) = &aliases {
        for alias in aliases {
            let taken = take_alias(&mut tx, actor, id, alias).await;
            match taken {
                Ok(Some(from)) => changed.push(format!("alias {alias} from {from}")),
                Ok(None) => {}
                Err(TakeRefused::Refused(refused)) => {
                    tx.rollback().await?;
                    return Err(refused.record(&state.db).await);
                }
                Err(TakeRefused::Db(e)) => return Err(e.into()),
            }
        }
        replace_labels(&mut tx, id, &ALIASES, aliases).await?;
        changed.push(format!("aliases [{}]", aliases.join(",")));
    }
    permit.record(&mut tx, &object, &changed.join("; ")).await?;
    tx.commit().await?;
    get(
        state,
        &ModelRef::Digest(Sha256Hex::of_hex(&current.digest)?),
    )
    .await
}

/// Why an alias could not be taken.
enum TakeRefused<'a> {
    Refused(ownership::Refused<'a>),
    Db(sqlx::Error),
}

/// Whether `actor` may point `alias` at model `id`, inside the patch's transaction (the
/// aliases locked): the digest of the model it is taken from, if another has it; refused
/// when that model belongs to another principal.
async fn take_alias<'a>(
    conn: &mut Connection,
    actor: &'a Actor,
    id: i64,
    alias: &str,
) -> Result<Option<String>, TakeRefused<'a>> {
    let row = sqlx::query(
        "SELECT m.id, m.digest, m.cell FROM model_aliases a JOIN models m ON m.id = a.model_id \
         WHERE a.alias = $1",
    )
    .bind(alias)
    .fetch_optional(&mut *conn)
    .await
    .map_err(TakeRefused::Db)?;
    let Some(row) = row else {
        return Ok(None);
    };
    let column = |c: &str| row.try_get::<String, _>(c).map_err(TakeRefused::Db);
    if row.try_get::<i64, _>("id").map_err(TakeRefused::Db)? == id {
        return Ok(None);
    }
    let (digest, owner) = (column("digest")?, column("cell")?);
    // The patch's own permit records the move; this one only says it is allowed.
    let _allowed = ownership::decide(
        actor,
        Action::AliasMove,
        Object::Alias(alias.to_string()),
        Owner::Principal(&owner),
    )
    .map_err(TakeRefused::Refused)?;
    Ok(Some(digest))
}

impl Sha256Hex {
    /// Re-validates a digest read back from the database.
    pub fn of_hex(s: &str) -> ApiResult<Sha256Hex> {
        Sha256Hex::parse(s)
            .ok_or_else(|| ApiError::internal(format!("stored digest {s:?} is corrupt")))
    }
}
