//! A table's figures: success and model-error curves per row, the returns (Fig. 4) and
//! the K = 2 rows' weights against the target (Fig. 5), and where the table's time went.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;

use super::rows::Row;
use crate::mbrl::Timing;
use crate::plots::{self, AUX_COLOR, Curve3, GapCurve, StepCurve};

pub(crate) fn row_plots(out: &Path, prefix: &str, rows: &[Row]) -> Result<()> {
    plots::success_curves(
        &out.join(format!("{prefix}-success.svg")),
        "Success by episode (Kaplan–Meier; never censored after the last episode)",
        &rows
            .iter()
            .map(|r| StepCurve {
                label: r.name.clone(),
                values: r.curves.success_curve.clone(),
            })
            .collect::<Vec<_>>(),
    )?;
    plots::model_error_curves(
        &out.join(format!("{prefix}-model-error.svg")),
        "Prequential one-step model error (model of episodes 1..e−1 on episode e)",
        &rows
            .iter()
            .map(|r| GapCurve {
                label: r.name.clone(),
                points: r
                    .curves
                    .model_error_mean
                    .iter()
                    .zip(&r.curves.model_error_se)
                    .map(|(m, s)| m.zip(*s))
                    .collect(),
            })
            .collect::<Vec<_>>(),
    )
}

/// One point per row of a Fig. 5 plot: the K = 2 sessions of one source set on one target,
/// each row's weight averaged over the compliant dimensions.
pub(super) struct WeightPoint {
    pub(super) set: String,
    pub(super) target: f64,
    pub(super) labels: Vec<String>,
    pub(super) mean: Vec<f64>,
    pub(super) se: Vec<f64>,
}

/// The state dimensions of the bodies behind the springs (gripper, peg): the ones contact
/// changes. The wrist is kinematic — it follows the commanded velocity identically in every
/// instance — so its weights are unidentifiable and stay near their initial value; averaging
/// them in would only dilute Fig. 5.
pub(super) fn compliant_dims() -> Vec<usize> {
    transam_sim::STATE_NAMES
        .iter()
        .enumerate()
        .filter(|(_, name)| !name.starts_with("wrist"))
        .map(|(i, _)| i)
        .collect()
}

/// Where a table's time went. Session times are summed over sessions that ran in
/// parallel (so they add up to about `threads × wall`); sessions restored complete from
/// their checkpoints count zero.
pub(super) fn time_split(wall_s: f64, source_wall_s: f64, t: &Timing) -> serde_json::Value {
    let total = t.plan_s + t.train_s + t.env_s;
    let share = |x: f64| if total > 0.0 { x / total } else { 0.0 };
    serde_json::json!({
        "wall_s": wall_s,
        "source_training_wall_s": source_wall_s,
        "sessions_wall_s": wall_s - source_wall_s,
        "session_thread_s": { "plan": t.plan_s, "train": t.train_s, "env": t.env_s },
        "session_share": { "plan": share(t.plan_s), "train": share(t.train_s), "env": share(t.env_s) },
    })
}

pub(super) fn zip(a: &[f64], b: &[f64]) -> Vec<(f64, f64)> {
    a.iter().copied().zip(b.iter().copied()).collect()
}

/// Fig. 5: per K = 2 source set, each row's weight against the target φ
/// (`{prefix}-weights-{set}.svg`); the dashed start of the auxiliary row is `aux_init`.
pub(super) fn weight_plots(
    out: &Path,
    prefix: &str,
    points: &[WeightPoint],
    aux_init: f32,
) -> Result<()> {
    let mut by_set: BTreeMap<&str, Vec<_>> = BTreeMap::new();
    for point in points {
        by_set.entry(point.set.as_str()).or_default().push(point);
    }
    for (key, points) in &by_set {
        let labels = points.first().map(|p| p.labels.clone()).unwrap_or_default();
        let series: Vec<Curve3> = labels
            .iter()
            .enumerate()
            .map(|(i, label)| Curve3 {
                label: label.clone(),
                color: (i + 1 == labels.len()).then_some(AUX_COLOR),
                // Fig. 5's reference: source rows start at the plain mean 1/K, the
                // auxiliary row at --aux-init.
                start: Some(if i + 1 == labels.len() {
                    f64::from(aux_init)
                } else {
                    1.0 / (labels.len() - 1).max(1) as f64
                }),
                points: points
                    .iter()
                    .map(|p| (p.target, p.mean[i], p.se[i]))
                    .collect(),
            })
            .collect();
        plots::weights_vs_target(
            &out.join(format!("{prefix}-weights-{key}.svg")),
            &format!("Fig. 5: weights over gripper and peg dims, sources {key} (dashed: start)"),
            &series,
        )?;
    }
    Ok(())
}
