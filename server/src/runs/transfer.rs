//! Transfer memory: how a model did as a source, drawn from the runs the registry already
//! holds. For each run that used the model, its target, the mean of the model's θ_agg row
//! (how much the cell leaned on it), and the run's first success next to scratch's at the
//! same target (same driver, φ within 1e-9).

use sqlx::Row;

use crate::error::{ApiError, ApiResult};
use crate::state::AppState;

/// At most this many runs, newest first, on a model's page.
pub const MAX_USES: i64 = 100;

/// One run that used a model as a source.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceUse {
    pub run_id: i64,
    pub target_cell: String,
    pub driver: String,
    pub phi: f64,
    pub method: String,
    pub status: String,
    /// The mean of the model's θ_agg row; none until the run completes.
    pub row_mean: Option<f64>,
    pub first_success: Option<u32>,
    /// Completed scratch runs at the run's target.
    pub scratch: ScratchAtTarget,
}

/// Completed scratch runs at one target.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ScratchAtTarget {
    pub runs: usize,
    /// Their first successes, those that had one.
    pub first_successes: Vec<u32>,
}

/// The newest [`MAX_USES`] runs that used the model with row id `model_id` as a source.
pub async fn uses_of(state: &AppState, model_id: i64) -> ApiResult<Vec<SourceUse>> {
    let rows = crate::db::read(|| {
        sqlx::query(
            "SELECT r.id, r.target_cell, r.driver, r.phi, r.method, r.status, r.theta_agg, \
             r.first_success, s.position FROM run_sources s JOIN runs r ON r.id = s.run_id \
             WHERE s.model_id = $1 ORDER BY r.id DESC LIMIT $2",
        )
        .bind(model_id)
        .bind(MAX_USES)
        .fetch_all(&state.db)
    })
    .await?;
    let mut uses = Vec::with_capacity(rows.len());
    for row in &rows {
        let run_id: i64 = row.try_get("id")?;
        let theta: Option<String> = row.try_get("theta_agg")?;
        let position: i64 = row.try_get("position")?;
        let row_mean = match theta {
            None => None,
            Some(t) => {
                let theta: Vec<Vec<f64>> = serde_json::from_str(&t).map_err(|_| {
                    ApiError::internal(format!("stored θ_agg of run {run_id} is corrupt"))
                })?;
                let r = usize::try_from(position)
                    .ok()
                    .and_then(|p| theta.get(p))
                    .filter(|r| !r.is_empty())
                    .ok_or_else(|| {
                        ApiError::internal(format!("run {run_id} has no θ row {position}"))
                    })?;
                Some(r.iter().sum::<f64>() / r.len() as f64)
            }
        };
        let first_success: Option<i64> = row.try_get("first_success")?;
        uses.push(SourceUse {
            run_id,
            target_cell: row.try_get("target_cell")?,
            driver: row.try_get("driver")?,
            phi: row.try_get("phi")?,
            method: row.try_get("method")?,
            status: row.try_get("status")?,
            row_mean,
            first_success: first_success.map(|f| f as u32),
            scratch: ScratchAtTarget::default(),
        });
    }
    // Scratch once per distinct target.
    let mut seen: Vec<(String, f64, ScratchAtTarget)> = Vec::new();
    for u in &mut uses {
        if let Some((_, _, s)) = seen
            .iter()
            .find(|(d, p, _)| *d == u.driver && (p - u.phi).abs() < 1e-9)
        {
            u.scratch = s.clone();
            continue;
        }
        let scratch = scratch_at(state, &u.driver, u.phi).await?;
        seen.push((u.driver.clone(), u.phi, scratch.clone()));
        u.scratch = scratch;
    }
    Ok(uses)
}

async fn scratch_at(state: &AppState, driver: &str, phi: f64) -> ApiResult<ScratchAtTarget> {
    let rows = crate::db::read(|| {
        sqlx::query(
            "SELECT first_success FROM runs WHERE driver = $1 AND phi BETWEEN $2 AND $3 \
             AND method = 'scratch' AND status = 'completed'",
        )
        .bind(driver)
        .bind(phi - 1e-9)
        .bind(phi + 1e-9)
        .fetch_all(&state.db)
    })
    .await?;
    let mut s = ScratchAtTarget {
        runs: rows.len(),
        first_successes: Vec::new(),
    };
    for row in &rows {
        if let Some(f) = row.try_get::<Option<i64>, _>("first_success")? {
            s.first_successes.push(f as u32);
        }
    }
    Ok(s)
}
