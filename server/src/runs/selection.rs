//! The checks of the source selection a run may report (how its sources were chosen:
//! nearest φ, best-fit by one-step error, or explicit), before it is stored.

use super::{MAX_SELECTION_CANDIDATES, SELECTION_METHODS, SourceSelection};
use crate::error::{ApiError, ApiResult};
use crate::models;
use crate::state::AppState;
use crate::storage::Sha256Hex;

/// A selection after validation, ready to store: candidates as (rank, model id, error).
pub(super) struct CheckedSelection {
    pub(super) method: String,
    pub(super) seed: Option<i64>,
    pub(super) transitions: Option<i64>,
    pub(super) candidates: Vec<(i64, i64, Option<f64>)>,
}

/// Validates a run's source selection: a known method; seed and transitions exactly for
/// best-fit; ranks 1, 2, … in list order; registered, distinct digests; for best-fit a
/// finite, non-negative error per candidate, non-decreasing with the rank; every run
/// source among the candidates. Errors are 422 naming the field.
pub(super) async fn check_selection(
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
        let id = models::id_by_digest(state, &digest).await?;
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
