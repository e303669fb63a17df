//! Transfer runs: the reports cells send while and after learning a target instance.
//! Created with their sources (by digest, in θ_agg row order), appended episode by
//! episode, completed with θ_agg; a completed run is immutable.

use serde::Deserialize;
use sqlx::{QueryBuilder, Row, Sqlite};
use utoipa::IntoParams;

use crate::AppState;
use crate::auth::Caller;
use crate::error::{ApiError, ApiResult};
use crate::models::{self, ModelRef};
use crate::pagination::{decode_page_token, next_page_token, page_limit};
use crate::storage::Sha256Hex;

pub use transam_registry_api::runs::{
    CompleteRun, CreateRun, Episode, Instance, MAX_SELECTION_CANDIDATES, METHODS, RankedCandidate,
    RunPage, RunRecord, RunSelection, RunSource, SELECTION_METHODS, SUCCESS_HORIZONS,
    SelectionCandidate, SourceSelection, first_success, success_up_to,
};

/// Filters of `GET /api/v1/runs`.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct RunFilter {
    pub driver: Option<String>,
    /// Target φ (matched within 1e-9).
    pub phi: Option<f64>,
    pub method: Option<String>,
    pub target_cell: Option<String>,
    /// `running` or `completed`.
    pub status: Option<String>,
    pub limit: Option<u32>,
    pub page_token: Option<String>,
}

fn check_method(field: &str, m: &str) -> ApiResult<()> {
    if METHODS.contains(&m) {
        Ok(())
    } else {
        Err(ApiError::unprocessable(
            field,
            format!("method {m:?} is not one of transam, no-aux, mean-agg, scratch"),
        ))
    }
}

fn check_finite(field: &str, v: f64) -> ApiResult<()> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ApiError::unprocessable(
            field,
            format!("{field} must be a finite number"),
        ))
    }
}

/// A selection after validation, ready to store: candidates as (rank, model id, error).
struct CheckedSelection {
    method: String,
    seed: Option<i64>,
    transitions: Option<i64>,
    candidates: Vec<(i64, i64, Option<f64>)>,
}

/// Validates a run's source selection: a known method; seed and transitions exactly for
/// best-fit; ranks 1, 2, … in list order; registered, distinct digests; for best-fit a
/// finite, non-negative error per candidate, non-decreasing with the rank; every run
/// source among the candidates. Errors are 422 naming the field.
async fn check_selection(
    state: &AppState,
    sel: &SourceSelection,
    run_method: &str,
    sources: &[String],
) -> ApiResult<CheckedSelection> {
    if !SELECTION_METHODS.contains(&sel.method.as_str()) {
        return Err(ApiError::unprocessable(
            "selection.method",
            format!(
                "selection method {:?} is not one of nearest, best-fit, explicit",
                sel.method
            ),
        ));
    }
    if run_method == "scratch" {
        return Err(ApiError::unprocessable(
            "selection",
            "a scratch run has no sources, so nothing was selected",
        ));
    }
    let best_fit = sel.method == "best-fit";
    let only_best_fit = |field: &str| {
        ApiError::unprocessable(
            field,
            format!(
                "{field} belongs to best-fit selections only (this one is {})",
                sel.method
            ),
        )
    };
    let seed = match (best_fit, sel.seed) {
        (true, None) => {
            return Err(ApiError::unprocessable(
                "selection.seed",
                "a best-fit selection needs the seed of its random-action episode",
            ));
        }
        (true, Some(seed)) => Some(i64::try_from(seed).map_err(|_| {
            ApiError::unprocessable(
                "selection.seed",
                format!("selection.seed {seed} is larger than {}", i64::MAX),
            )
        })?),
        (false, Some(_)) => return Err(only_best_fit("selection.seed")),
        (false, None) => None,
    };
    let transitions = match (best_fit, sel.transitions) {
        (true, None) | (true, Some(0)) => {
            return Err(ApiError::unprocessable(
                "selection.transitions",
                "a best-fit selection needs the number (≥ 1) of transitions its errors were measured on",
            ));
        }
        (true, Some(t)) => Some(i64::from(t)),
        (false, Some(_)) => return Err(only_best_fit("selection.transitions")),
        (false, None) => None,
    };
    if sel.candidates.is_empty() || sel.candidates.len() > MAX_SELECTION_CANDIDATES {
        return Err(ApiError::unprocessable(
            "selection.candidates",
            format!(
                "a selection has 1 to {MAX_SELECTION_CANDIDATES} candidates, got {}",
                sel.candidates.len()
            ),
        ));
    }
    let mut candidates = Vec::with_capacity(sel.candidates.len());
    let mut previous: Option<f64> = None;
    for (i, c) in sel.candidates.iter().enumerate() {
        let field = |name: &str| format!("selection.candidates[{i}].{name}");
        if c.rank as usize != i + 1 {
            return Err(ApiError::unprocessable(
                &field("rank"),
                format!(
                    "ranks are 1, 2, … in list order: candidate {i} must have rank {}, not {}",
                    i + 1,
                    c.rank
                ),
            ));
        }
        let digest = Sha256Hex::parse(&c.digest).ok_or_else(|| {
            ApiError::unprocessable(
                &field("digest"),
                format!(
                    "{:?} is not a sha256 digest (64 lowercase hex digits)",
                    c.digest
                ),
            )
        })?;
        if sel.candidates[..i].iter().any(|o| o.digest == c.digest) {
            return Err(ApiError::unprocessable(
                &field("digest"),
                format!("candidate {} is listed twice", c.digest),
            ));
        }
        match (best_fit, c.one_step_error) {
            (true, None) => {
                return Err(ApiError::unprocessable(
                    &field("one_step_error"),
                    "every candidate of a best-fit selection needs its one-step error",
                ));
            }
            (true, Some(e)) if !e.is_finite() || e < 0.0 => {
                return Err(ApiError::unprocessable(
                    &field("one_step_error"),
                    format!("a one-step error is a finite number ≥ 0, got {e}"),
                ));
            }
            (true, Some(e)) => {
                if let Some(p) = previous
                    && e < p
                {
                    return Err(ApiError::unprocessable(
                        &field("one_step_error"),
                        format!(
                            "error {e} is smaller than rank {i}'s {p}: candidates are best (lowest error) first"
                        ),
                    ));
                }
                previous = Some(e);
            }
            (false, Some(_)) => return Err(only_best_fit(&field("one_step_error"))),
            (false, None) => {}
        }
        let id: Option<i64> = sqlx::query("SELECT id FROM models WHERE digest = ?")
            .bind(digest.as_str())
            .fetch_optional(&state.db)
            .await?
            .map(|r| r.try_get("id"))
            .transpose()?;
        let id = id.ok_or_else(|| {
            ApiError::unprocessable(&field("digest"), format!("unknown model digest {digest}"))
        })?;
        candidates.push((i as i64 + 1, id, c.one_step_error));
    }
    if let Some((j, s)) = sources
        .iter()
        .enumerate()
        .find(|(_, s)| !sel.candidates.iter().any(|c| &c.digest == *s))
    {
        return Err(ApiError::unprocessable(
            "selection.candidates",
            format!("sources[{j}] ({s}) is not among the selection's candidates"),
        ));
    }
    Ok(CheckedSelection {
        method: sel.method.clone(),
        seed,
        transitions,
        candidates,
    })
}

/// Creates a run after checking its sources exist and agree on D.
pub async fn create(state: &AppState, caller: &Caller, c: CreateRun) -> ApiResult<RunRecord> {
    models::validate_cell("target_cell", &c.target_cell)?;
    check_method("method", &c.method)?;
    if c.instance.driver.is_empty() || c.instance.driver.len() > 64 {
        return Err(ApiError::unprocessable(
            "instance.driver",
            "driver must be 1 to 64 characters",
        ));
    }
    check_finite("instance.phi", c.instance.phi)?;
    if c.client_version.is_empty() || c.client_version.len() > 64 {
        return Err(ApiError::unprocessable(
            "client_version",
            "client_version must be 1 to 64 characters",
        ));
    }
    if c.state_dim == 0 || c.state_dim > 4096 {
        return Err(ApiError::unprocessable(
            "state_dim",
            "state_dim must be between 1 and 4096",
        ));
    }
    match (c.method.as_str(), c.sources.len()) {
        ("scratch", 0) => {}
        ("scratch", _) => {
            return Err(ApiError::unprocessable(
                "sources",
                "a scratch run has no sources",
            ));
        }
        (_, 0) => {
            return Err(ApiError::unprocessable(
                "sources",
                format!("method {} needs at least one source", c.method),
            ));
        }
        (_, n) if n > 64 => return Err(ApiError::unprocessable("sources", "at most 64 sources")),
        _ => {}
    }
    let mut ids = Vec::with_capacity(c.sources.len());
    let mut action_dim = None;
    for (i, s) in c.sources.iter().enumerate() {
        let field = format!("sources[{i}]");
        let d = Sha256Hex::parse(s).ok_or_else(|| {
            ApiError::unprocessable(&field, format!("{s:?} is not a sha256 digest"))
        })?;
        if c.sources[..i].contains(s) {
            return Err(ApiError::unprocessable(
                &field,
                format!("source {s} is listed twice"),
            ));
        }
        let m = models::get(state, &ModelRef::Digest(d))
            .await
            .map_err(|e| {
                if e.status == axum::http::StatusCode::NOT_FOUND {
                    ApiError::unprocessable(&field, format!("unknown source digest {s}"))
                } else {
                    e
                }
            })?;
        if m.state_dim != c.state_dim {
            return Err(ApiError::unprocessable(
                &field,
                format!(
                    "source {s} has state_dim {} but the run has {}",
                    m.state_dim, c.state_dim
                ),
            ));
        }
        if *action_dim.get_or_insert(m.action_dim) != m.action_dim {
            return Err(ApiError::unprocessable(
                &field,
                format!(
                    "source {s} has action_dim {} unlike the run's first source",
                    m.action_dim
                ),
            ));
        }
        let id: i64 = sqlx::query("SELECT id FROM models WHERE digest = ?")
            .bind(s)
            .fetch_one(&state.db)
            .await?
            .try_get("id")?;
        ids.push(id);
    }
    let selection = match &c.selection {
        Some(sel) => Some(check_selection(state, sel, &c.method, &c.sources).await?),
        None => None,
    };
    let instance =
        serde_json::to_string(&c.instance).map_err(|e| ApiError::internal(e.to_string()))?;
    let mut tx = state.db.begin().await?;
    let run_id = sqlx::query(
        "INSERT INTO runs (target_cell, driver, phi, instance, method, client_version, state_dim, \
         status, created_by, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, 'running', ?, ?)",
    )
    .bind(&c.target_cell)
    .bind(&c.instance.driver)
    .bind(c.instance.phi)
    .bind(instance)
    .bind(&c.method)
    .bind(&c.client_version)
    .bind(i64::from(c.state_dim))
    .bind(&caller.name)
    .bind(crate::time::now_millis())
    .execute(&mut *tx)
    .await?
    .last_insert_rowid();
    for (pos, id) in ids.iter().enumerate() {
        sqlx::query("INSERT INTO run_sources (run_id, position, model_id) VALUES (?, ?, ?)")
            .bind(run_id)
            .bind(pos as i64)
            .bind(id)
            .execute(&mut *tx)
            .await?;
    }
    if let Some(sel) = &selection {
        sqlx::query(
            "INSERT INTO run_selections (run_id, method, seed, transitions) VALUES (?, ?, ?, ?)",
        )
        .bind(run_id)
        .bind(&sel.method)
        .bind(sel.seed)
        .bind(sel.transitions)
        .execute(&mut *tx)
        .await?;
        for (rank, model_id, error) in &sel.candidates {
            sqlx::query(
                "INSERT INTO run_selection_candidates (run_id, rank, model_id, one_step_error) \
                 VALUES (?, ?, ?, ?)",
            )
            .bind(run_id)
            .bind(rank)
            .bind(model_id)
            .bind(error)
            .execute(&mut *tx)
            .await?;
        }
    }
    tx.commit().await?;
    get(state, run_id).await
}

fn row_episode(r: &sqlx::sqlite::SqliteRow) -> Result<Episode, sqlx::Error> {
    Ok(Episode {
        index: r.try_get::<i64, _>("idx")? as u32,
        ep_return: r.try_get("ep_return")?,
        success: r.try_get::<i64, _>("success")? == 1,
        steps: r.try_get::<i64, _>("steps")? as u32,
    })
}

/// Appends an episode: the next index → created (true); a repeat of the last index with
/// identical content → not created (false); anything else → 409.
pub async fn append_episode(
    state: &AppState,
    run_id: i64,
    e: Episode,
) -> ApiResult<(bool, RunRecord)> {
    check_finite("return", e.ep_return)?;
    if e.index == 0 {
        return Err(ApiError::unprocessable(
            "index",
            "episode indices start at 1",
        ));
    }
    let inserted = sqlx::query(
        "INSERT INTO run_episodes (run_id, idx, ep_return, success, steps) \
         SELECT ?1, ?2, ?3, ?4, ?5 WHERE \
         (SELECT status FROM runs WHERE id = ?1) = 'running' AND \
         (SELECT COALESCE(MAX(idx), 0) FROM run_episodes WHERE run_id = ?1) = ?2 - 1",
    )
    .bind(run_id)
    .bind(i64::from(e.index))
    .bind(e.ep_return)
    .bind(i64::from(e.success))
    .bind(i64::from(e.steps))
    .execute(&state.db)
    .await;
    match inserted {
        Ok(r) if r.rows_affected() == 1 => return Ok((true, get(state, run_id).await?)),
        Ok(_) => {}
        Err(err) if crate::db::is_unique_violation(&err) => {}
        Err(err) => return Err(err.into()),
    }
    // Not inserted: tell why.
    let run = get(state, run_id).await?;
    let last = run.episodes.last();
    if let Some(last) = last
        && last.index == e.index
    {
        if *last == e {
            return Ok((false, run));
        }
        return Err(ApiError::conflict(format!(
            "episode {} was already recorded with different content",
            e.index
        ))
        .field("index"));
    }
    if run.status == "completed" {
        return Err(ApiError::conflict(format!(
            "run {run_id} is completed and immutable"
        )));
    }
    let next = last.map_or(1, |l| l.index + 1);
    Err(ApiError::conflict(format!(
        "episode index {} is not the next one; expected {next}",
        e.index
    ))
    .field("index"))
}

/// Completes a run with θ_agg. Repeating the identical completion is idempotent.
pub async fn complete(state: &AppState, run_id: i64, c: CompleteRun) -> ApiResult<RunRecord> {
    let run = get(state, run_id).await?;
    let k = run.sources.len();
    let d = run.state_dim as usize;
    if c.theta_agg.len() != k + 1 {
        return Err(ApiError::unprocessable(
            "theta_agg",
            format!(
                "theta_agg has {} rows but the run has K = {k} sources, so it needs K + 1 = {} (the last is aux)",
                c.theta_agg.len(),
                k + 1
            ),
        ));
    }
    for (i, row) in c.theta_agg.iter().enumerate() {
        if row.len() != d {
            return Err(ApiError::unprocessable(
                &format!("theta_agg[{i}]"),
                format!(
                    "row {i} has {} columns but the state dimension D is {d}",
                    row.len()
                ),
            ));
        }
        if let Some(j) = row.iter().position(|v| !v.is_finite()) {
            return Err(ApiError::unprocessable(
                &format!("theta_agg[{i}][{j}]"),
                "every weight must be a finite number",
            ));
        }
    }
    if c.row_labels.len() != k + 1 {
        return Err(ApiError::unprocessable(
            "row_labels",
            format!(
                "row_labels has {} entries but theta_agg has {} rows",
                c.row_labels.len(),
                k + 1
            ),
        ));
    }
    if let Some(i) = c
        .row_labels
        .iter()
        .position(|l| l.is_empty() || l.chars().count() > 100)
    {
        return Err(ApiError::unprocessable(
            &format!("row_labels[{i}]"),
            "a row label must be 1 to 100 characters",
        ));
    }
    let first = first_success(&run.episodes);
    if let Some(claimed) = c.first_success
        && Some(claimed) != first
    {
        return Err(ApiError::unprocessable(
            "first_success",
            format!("first_success is {claimed} but the recorded episodes give {first:?}"),
        ));
    }
    let rates = success_up_to(first);
    if let Some(claimed) = &c.success_up_to {
        for (e, v) in claimed {
            check_finite(&format!("success_up_to.{e}"), *v)?;
            match rates.get(e) {
                None => {
                    return Err(ApiError::unprocessable(
                        &format!("success_up_to.{e}"),
                        "keys must be 5, 10, 15 or 20",
                    ));
                }
                Some(r) if (r - v).abs() > 1e-9 => {
                    return Err(ApiError::unprocessable(
                        &format!("success_up_to.{e}"),
                        format!("success_up_to.{e} is {v} but the recorded episodes give {r}"),
                    ));
                }
                _ => {}
            }
        }
    }
    let theta =
        serde_json::to_string(&c.theta_agg).map_err(|e| ApiError::internal(e.to_string()))?;
    let labels =
        serde_json::to_string(&c.row_labels).map_err(|e| ApiError::internal(e.to_string()))?;
    let updated = sqlx::query(
        "UPDATE runs SET status = 'completed', completed_at = ?, theta_agg = ?, row_labels = ?, \
         first_success = ? WHERE id = ? AND status = 'running'",
    )
    .bind(crate::time::now_millis())
    .bind(&theta)
    .bind(&labels)
    .bind(first.map(i64::from))
    .bind(run_id)
    .execute(&state.db)
    .await?;
    if updated.rows_affected() == 0 {
        let same = run.theta_agg.as_ref() == Some(&c.theta_agg)
            && run.row_labels.as_ref() == Some(&c.row_labels);
        if same {
            return Ok(run);
        }
        return Err(ApiError::conflict(format!(
            "run {run_id} is completed and immutable"
        )));
    }
    get(state, run_id).await
}

/// One run with its sources and episodes.
pub async fn get(state: &AppState, run_id: i64) -> ApiResult<RunRecord> {
    let row = sqlx::query("SELECT * FROM runs WHERE id = ?")
        .bind(run_id)
        .fetch_optional(&state.db)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no run with id {run_id}")).field("id"))?;
    let mut run = run_from_row(&row)?;
    let sources = sqlx::query(
        "SELECT m.digest, m.cell, m.phi, m.driver FROM run_sources s JOIN models m ON m.id = s.model_id \
         WHERE s.run_id = ? ORDER BY s.position",
    )
    .bind(run_id)
    .fetch_all(&state.db)
    .await?;
    run.sources = sources
        .iter()
        .map(|r| {
            Ok(RunSource {
                digest: r.try_get("digest")?,
                cell: r.try_get("cell")?,
                phi: r.try_get("phi")?,
                driver: r.try_get("driver")?,
            })
        })
        .collect::<Result<_, sqlx::Error>>()?;
    let eps = sqlx::query(
        "SELECT idx, ep_return, success, steps FROM run_episodes WHERE run_id = ? ORDER BY idx",
    )
    .bind(run_id)
    .fetch_all(&state.db)
    .await?;
    run.episodes = eps.iter().map(row_episode).collect::<Result<_, _>>()?;
    run.selection = get_selection(state, &run).await?;
    let first = first_success(&run.episodes);
    run.first_success = first;
    if run.status == "completed" {
        run.success_up_to = Some(success_up_to(first));
    }
    Ok(run)
}

/// The stored selection of a run (after its sources are loaded), if any.
async fn get_selection(state: &AppState, run: &RunRecord) -> ApiResult<Option<RunSelection>> {
    let Some(row) =
        sqlx::query("SELECT method, seed, transitions FROM run_selections WHERE run_id = ?")
            .bind(run.id)
            .fetch_optional(&state.db)
            .await?
    else {
        return Ok(None);
    };
    let corrupt = || ApiError::internal(format!("stored selection of run {} is corrupt", run.id));
    let rows = sqlx::query(
        "SELECT c.rank, c.one_step_error, m.digest, m.cell, m.phi FROM run_selection_candidates c \
         JOIN models m ON m.id = c.model_id WHERE c.run_id = ? ORDER BY c.rank",
    )
    .bind(run.id)
    .fetch_all(&state.db)
    .await?;
    let mut candidates = Vec::with_capacity(rows.len());
    for r in &rows {
        let digest: String = r.try_get("digest")?;
        let source_position = run
            .sources
            .iter()
            .position(|s| s.digest == digest)
            .map(|p| u32::try_from(p).map_err(|_| corrupt()))
            .transpose()?;
        candidates.push(RankedCandidate {
            rank: u32::try_from(r.try_get::<i64, _>("rank")?).map_err(|_| corrupt())?,
            cell: r.try_get("cell")?,
            phi: r.try_get("phi")?,
            one_step_error: r.try_get("one_step_error")?,
            source_position,
            digest,
        });
    }
    Ok(Some(RunSelection {
        method: row.try_get("method")?,
        seed: row
            .try_get::<Option<i64>, _>("seed")?
            .map(|s| u64::try_from(s).map_err(|_| corrupt()))
            .transpose()?,
        transitions: row
            .try_get::<Option<i64>, _>("transitions")?
            .map(|t| u32::try_from(t).map_err(|_| corrupt()))
            .transpose()?,
        candidates,
    }))
}

fn run_from_row(row: &sqlx::sqlite::SqliteRow) -> ApiResult<RunRecord> {
    let id: i64 = row.try_get("id")?;
    let corrupt = |what: &str| ApiError::internal(format!("stored {what} of run {id} is corrupt"));
    let instance: String = row.try_get("instance")?;
    let theta: Option<String> = row.try_get("theta_agg")?;
    let labels: Option<String> = row.try_get("row_labels")?;
    Ok(RunRecord {
        id,
        target_cell: row.try_get("target_cell")?,
        instance: serde_json::from_str(&instance).map_err(|_| corrupt("instance"))?,
        method: row.try_get("method")?,
        client_version: row.try_get("client_version")?,
        state_dim: row.try_get::<i64, _>("state_dim")? as u32,
        status: row.try_get("status")?,
        created_by: row.try_get("created_by")?,
        created_at: crate::time::rfc3339(row.try_get("created_at")?),
        completed_at: row
            .try_get::<Option<i64>, _>("completed_at")?
            .map(crate::time::rfc3339),
        sources: Vec::new(),
        episodes: Vec::new(),
        theta_agg: theta
            .map(|t| serde_json::from_str(&t).map_err(|_| corrupt("theta_agg")))
            .transpose()?,
        row_labels: labels
            .map(|t| serde_json::from_str(&t).map_err(|_| corrupt("row_labels")))
            .transpose()?,
        first_success: None,
        success_up_to: None,
        selection: None,
    })
}

/// Lists runs, newest first (keyset pagination on the id).
pub async fn list(state: &AppState, f: &RunFilter) -> ApiResult<RunPage> {
    let limit = page_limit(f.limit)?;
    let mut q: QueryBuilder<Sqlite> = QueryBuilder::new("SELECT id FROM runs WHERE 1 = 1");
    if let Some(t) = &f.page_token {
        // The same keyset token as the model listing's (ids are positive).
        let id = decode_page_token(t)?;
        q.push(" AND id < ").push_bind(id);
    }
    if let Some(v) = &f.driver {
        q.push(" AND driver = ").push_bind(v.clone());
    }
    if let Some(v) = f.phi {
        check_finite("phi", v).map_err(|e| ApiError {
            status: axum::http::StatusCode::BAD_REQUEST,
            ..e
        })?;
        q.push(" AND abs(phi - ").push_bind(v).push(") < 1e-9");
    }
    if let Some(v) = &f.method {
        check_method("method", v).map_err(|e| ApiError {
            status: axum::http::StatusCode::BAD_REQUEST,
            ..e
        })?;
        q.push(" AND method = ").push_bind(v.clone());
    }
    if let Some(v) = &f.target_cell {
        q.push(" AND target_cell = ").push_bind(v.clone());
    }
    if let Some(v) = &f.status {
        if v != "running" && v != "completed" {
            return Err(ApiError::bad_field(
                "status",
                "status must be running or completed",
            ));
        }
        q.push(" AND status = ").push_bind(v.clone());
    }
    q.push(" ORDER BY id DESC LIMIT ").push_bind(limit + 1);
    let ids: Vec<i64> = q
        .build()
        .fetch_all(&state.db)
        .await?
        .iter()
        .map(|r| r.try_get("id"))
        .collect::<Result<_, _>>()?;
    let mut runs = Vec::new();
    for id in ids.iter().take(limit as usize) {
        runs.push(get(state, *id).await?);
    }
    let next_page_token = next_page_token(ids.len(), limit, runs.last().map(|r| r.id));
    Ok(RunPage {
        runs,
        next_page_token,
    })
}
