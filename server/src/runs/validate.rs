//! The rules of a run's fields, checked before anything is written: a new run's fields
//! and sources, an episode, a completion. Errors are 422 naming the field (the conflicts
//! of an episode that was not appended are 409).

use super::{CompleteRun, CreateRun, Episode, METHODS, RunRecord, first_success, success_up_to};
use crate::error::{ApiError, ApiResult};
use crate::models::{self, ModelRef};
use crate::state::AppState;
use crate::storage::Sha256Hex;

pub(super) fn check_method(field: &str, m: &str) -> ApiResult<()> {
    if METHODS.contains(&m) {
        Ok(())
    } else {
        Err(ApiError::unprocessable(
            field,
            format!("method {m:?} is not one of transam, no-aux, mean-agg, scratch"),
        ))
    }
}

pub(super) fn check_finite(field: &str, v: f64) -> ApiResult<()> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ApiError::unprocessable(
            field,
            format!("{field} must be a finite number"),
        ))
    }
}

/// The fields of a new run that need no lookup: target cell, method, instance, client
/// version, state dimension, and a source count that fits the method.
pub(super) fn check_create(c: &CreateRun) -> ApiResult<()> {
    models::validate_cell("target_cell", &c.target_cell)?;
    check_method("method", &c.method)?;
    if !(1..=64).contains(&c.instance.driver.chars().count()) {
        return Err(ApiError::unprocessable(
            "instance.driver",
            "driver must be 1 to 64 characters",
        ));
    }
    check_finite("instance.phi", c.instance.phi)?;
    if !(1..=64).contains(&c.client_version.chars().count()) {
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
    Ok(())
}

/// The sources of a new run: distinct sha256 digests of registered models, each of the
/// run's state dimension and all of one action dimension. Returns their model ids, in
/// θ_agg row order.
pub(super) async fn check_sources(state: &AppState, c: &CreateRun) -> ApiResult<Vec<i64>> {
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
        let m = models::get(state, &ModelRef::Digest(d.clone()))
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
        // Found just above, so the id is there (models are never deleted).
        let id = models::id_by_digest(state, &d)
            .await?
            .ok_or(sqlx::Error::RowNotFound)?;
        ids.push(id);
    }
    Ok(ids)
}

/// An episode's own fields: a finite return and a 1-based index.
pub(super) fn check_episode(e: &Episode) -> ApiResult<()> {
    check_finite("return", e.ep_return)?;
    if e.index == 0 {
        return Err(ApiError::unprocessable(
            "index",
            "episode indices start at 1",
        ));
    }
    Ok(())
}

/// Why an episode was not appended to `run` (read after the refused insert): a repeat of
/// the last episode with identical content is fine (not created); a different repeat, an
/// append to a completed run, or an index that is not the next one is a 409.
pub(super) fn episode_refusal(run: RunRecord, e: &Episode) -> ApiResult<(bool, RunRecord)> {
    let last = run.episodes.last();
    if let Some(last) = last
        && last.index == e.index
    {
        if last == e {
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
            "run {} is completed and immutable",
            run.id
        )));
    }
    let next = last.map_or(1, |l| l.index + 1);
    Err(ApiError::conflict(format!(
        "episode index {} is not the next one; expected {next}",
        e.index
    ))
    .field("index"))
}

/// A completion agrees with its run: θ_agg is (K+1)×D of finite numbers, one row label per
/// row, and a claimed first success or success rates match the recorded episodes.
/// Returns the first success of those episodes.
pub(super) fn check_completion(run: &RunRecord, c: &CompleteRun) -> ApiResult<Option<u32>> {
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
    Ok(first)
}
