//! One target instance's page (`/targets`): its runs grouped by method and sources, and
//! the methods compared; the run list links each run that was published to its model.

use std::collections::BTreeMap;
use std::fmt::Write;

use axum::extract::State;
use axum::response::Response;
use serde::Deserialize;
use utoipa::IntoParams;

use super::{compare, esc, first_success_text, fmt_phi, page, row_labels, short, state_names, svg};
use crate::auth::WebViewer;
use crate::error::ApiResult;
use crate::error::responses::{BadRequest, Forbidden, Unauthorized};
use crate::extract::ApiQuery;
use crate::runs::{self, RunFilter, RunRecord, SUCCESS_HORIZONS};
use crate::state::AppState;

/// "best-fit (ranks 1, 2 of 5)" for the target page's run table; "—" without a selection.
fn selected_by(r: &RunRecord) -> String {
    match &r.selection {
        None => "—".into(),
        Some(sel) => {
            let ranks: Vec<String> = r
                .sources
                .iter()
                .filter_map(|s| sel.candidates.iter().find(|c| c.digest == s.digest))
                .map(|c| c.rank.to_string())
                .collect();
            format!(
                "{} (rank {} of {})",
                sel.method,
                ranks.join(", "),
                sel.candidates.len()
            )
        }
    }
}

/// A link to the model the run was published as, for the target page's run table; "—"
/// when it was not published.
fn published_link(r: &RunRecord) -> String {
    match &r.published_model {
        None => "—".into(),
        Some(d) => format!(
            "<a href=\"/models/{}\"><code>{}</code></a>",
            esc(d),
            esc(short(d))
        ),
    }
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct TargetQuery {
    /// Target driver, e.g. `sim`.
    pub driver: String,
    /// Target φ in radians.
    pub phi: f64,
}

fn mean_std(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    Some((mean, var.sqrt()))
}

/// All runs for one target instance, grouped by method and sources.
#[utoipa::path(get, path = "/targets", tag = "web", params(TargetQuery),
    security((), ("bearer" = ["models:read"])),
    responses((status = 200, description = "HTML page", content_type = "text/html"),
        BadRequest, Unauthorized, Forbidden))]
pub(super) async fn targets_page(
    _viewer: WebViewer,
    State(state): State<AppState>,
    ApiQuery(q): ApiQuery<TargetQuery>,
) -> ApiResult<Response> {
    let mut all = Vec::new();
    let mut filter = RunFilter {
        driver: Some(q.driver.clone()),
        phi: Some(q.phi),
        limit: Some(500),
        ..RunFilter::default()
    };
    loop {
        let p = runs::list(&state, &filter).await?;
        all.extend(p.runs);
        match p.next_page_token {
            Some(t) if all.len() < 5000 => filter.page_token = Some(t),
            _ => break,
        }
    }
    all.reverse();
    let mut b = String::new();
    let _ = write!(
        b,
        "<h1>Target {} φ={}</h1><p>{} run(s). First success is the 1-based index of the first \
         successful episode; “success ≤ e” is the fraction of runs whose first success is at most e; \
         ± is the sample standard deviation over runs that succeeded.</p>",
        esc(&q.driver),
        fmt_phi(q.phi),
        all.len()
    );
    b.push_str(&methods_comparison(&all));
    // Group by method + sources (row order matters for θ_agg).
    let mut groups: BTreeMap<(String, Vec<String>), Vec<&RunRecord>> = BTreeMap::new();
    for r in &all {
        let key = (
            r.method.clone(),
            r.sources.iter().map(|s| s.digest.clone()).collect(),
        );
        groups.entry(key).or_default().push(r);
    }
    b.push_str("<h2>By method and sources</h2><table id=\"groups\"><thead><tr><th>method</th><th>sources</th>\
        <th>runs</th><th>first success (mean ± sd)</th><th>never</th>");
    for e in SUCCESS_HORIZONS {
        let _ = write!(b, "<th>success ≤ {e}</th>");
    }
    b.push_str("</tr></thead><tbody>");
    let mut mean_maps = Vec::new();
    for ((method, _), runs_in) in &groups {
        let first = runs_in[0];
        let srcs: Vec<String> = first
            .sources
            .iter()
            .map(|s| format!("{} φ={}", s.cell, fmt_phi(s.phi)))
            .collect();
        let fs: Vec<f64> = runs_in
            .iter()
            .filter_map(|r| r.first_success)
            .map(f64::from)
            .collect();
        let never = runs_in
            .iter()
            .filter(|r| r.first_success.is_none() && r.status == "completed")
            .count();
        // One success has no sample sd: say so rather than print ± 0.00.
        let ms = match mean_std(&fs) {
            None => "—".to_string(),
            Some((m, _)) if fs.len() == 1 => format!("{m:.2} (1 run)"),
            Some((m, s)) => format!("{m:.2} ± {s:.2}"),
        };
        let _ = write!(
            b,
            "<tr class=\"group\"><td>{}</td><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{ms}</td><td class=\"num\">{never}</td>",
            esc(method),
            esc(if srcs.is_empty() {
                "(none)".into()
            } else {
                srcs.join("; ")
            }
            .as_str()),
            runs_in.len()
        );
        for e in SUCCESS_HORIZONS {
            let hit = runs_in
                .iter()
                .filter(|r| r.first_success.is_some_and(|f| f <= e))
                .count();
            let _ = write!(
                b,
                "<td class=\"num\">{:.2}</td>",
                hit as f64 / runs_in.len() as f64
            );
        }
        b.push_str("</tr>");
        // Mean θ_agg over the group's completed runs.
        let done: Vec<&Vec<Vec<f64>>> = runs_in
            .iter()
            .filter_map(|r| r.theta_agg.as_ref())
            .collect();
        if let Some(shape) = done.first() {
            let mut mean: Vec<Vec<f64>> = shape.iter().map(|r| vec![0.0; r.len()]).collect();
            for t in &done {
                for (mr, tr) in mean.iter_mut().zip(t.iter()) {
                    for (m, v) in mr.iter_mut().zip(tr) {
                        *m += v / done.len() as f64;
                    }
                }
            }
            mean_maps.push((
                method.clone(),
                done.len(),
                mean,
                row_labels(first),
                state_names(first),
            ));
        }
    }
    b.push_str("</tbody></table>");
    for (i, (method, n, mean, labels, cols)) in mean_maps.iter().enumerate() {
        let _ = write!(
            b,
            "<h3>Mean θ<sub>agg</sub> — {} over {n} completed run(s)</h3>",
            esc(method)
        );
        b.push_str(&svg::heatmap(
            &format!("mean-heatmap-{i}"),
            mean,
            labels,
            cols,
        ));
    }
    b.push_str(
        "<h2>Runs</h2><table id=\"runs\"><thead><tr><th>run</th><th>method</th><th>sources</th>\
        <th>selected by</th><th>status</th><th>episodes</th><th>first success</th><th>cell</th>\
        <th>published as</th></tr></thead><tbody>",
    );
    for r in &all {
        let srcs: Vec<String> = r
            .sources
            .iter()
            .map(|s| format!("{} φ={}", s.cell, fmt_phi(s.phi)))
            .collect();
        let _ = write!(
            b,
            "<tr class=\"run\"><td><a href=\"/runs/{id}\">{id}</a></td><td>{}</td><td>{}</td><td class=\"selected-by\">{}</td>\
             <td class=\"status-{st}\">{st}</td><td class=\"num\">{}</td><td class=\"num first-success\">{}</td><td>{}</td>\
             <td class=\"published\">{}</td></tr>",
            esc(&r.method),
            esc(&srcs.join("; ")),
            esc(&selected_by(r)),
            r.episodes.len(),
            esc(&first_success_text(r, true)),
            esc(&r.target_cell),
            published_link(r),
            id = r.id,
            st = esc(&r.status),
        );
    }
    b.push_str("</tbody></table>");
    Ok(page(
        &format!("Target {} φ={}", q.driver, fmt_phi(q.phi)),
        false,
        &b,
    ))
}

/// The target page's comparison of methods over their completed runs: success by episode
/// (step curves) and mean return per episode (± standard error), one colour per method.
fn methods_comparison(all: &[RunRecord]) -> String {
    let groups = compare::by_method(all);
    let n = compare::episode_count(&groups);
    let running = all.iter().filter(|r| r.status != "completed").count();
    let mut b = String::from("<h2>Methods compared</h2>");
    if groups.is_empty() || n == 0 {
        b.push_str(
            "<p class=\"muted\" id=\"compare-pending\">Shown once a run at this target has completed.</p>",
        );
        return b;
    }
    let _ = write!(
        b,
        "<p>Over each method's completed runs (n = number of runs), episodes 1 to {n}. \
         Success by episode e: the fraction of runs whose first success is at most e \
         (a run that never succeeded counts as not succeeded at every e). \
         Return: mean over the runs with that episode, band ± one standard error.{}</p>",
        if running > 0 {
            format!(" {running} running run(s) are not included yet.")
        } else {
            String::new()
        }
    );
    let mut success = Vec::new();
    let mut returns = Vec::new();
    for g in &groups {
        let (colour, dash) = compare::style(g.method);
        let label = format!("{} (n = {})", g.method, g.runs.len());
        let firsts: Vec<Option<u32>> = g.runs.iter().map(|r| r.first_success).collect();
        let frac = compare::success_by_episode(&firsts, n);
        let fmt = |v: &[String]| v.join(",");
        success.push(svg::Series {
            label: label.clone(),
            colour,
            dash,
            points: frac
                .iter()
                .enumerate()
                .map(|(i, &f)| (i as f64 + 1.0, f))
                .collect(),
            band: Vec::new(),
            data: vec![
                ("method", g.method.to_string()),
                ("runs", g.runs.len().to_string()),
                (
                    "values",
                    fmt(&frac.iter().map(|f| format!("{f:.4}")).collect::<Vec<_>>()),
                ),
            ],
        });
        let eps: Vec<&[runs::Episode]> = g.runs.iter().map(|r| r.episodes.as_slice()).collect();
        let stats = compare::mean_return_by_episode(&eps, n);
        let present: Vec<(f64, compare::EpisodeStat)> = stats
            .iter()
            .enumerate()
            .filter_map(|(i, st)| st.map(|st| (i as f64 + 1.0, st)))
            .collect();
        returns.push(svg::Series {
            label,
            colour,
            dash,
            points: present.iter().map(|(e, st)| (*e, st.mean)).collect(),
            band: present
                .iter()
                .filter_map(|(e, st)| st.se.map(|se| (*e, st.mean - se, st.mean + se)))
                .collect(),
            data: vec![
                ("method", g.method.to_string()),
                ("runs", g.runs.len().to_string()),
                (
                    "values",
                    fmt(&stats
                        .iter()
                        .map(|st| st.map_or("".into(), |st| format!("{:.4}", st.mean)))
                        .collect::<Vec<_>>()),
                ),
                (
                    "counts",
                    fmt(&stats
                        .iter()
                        .map(|st| st.map_or(0, |st| st.count).to_string())
                        .collect::<Vec<_>>()),
                ),
            ],
        });
    }
    b.push_str("<div class=\"charts\">");
    b.push_str(&svg::line_chart(&svg::LineChart {
        id: "success-by-episode",
        title: "Success by episode: fraction of runs with first success ≤ e",
        y_label: "fraction of runs",
        x_max: n,
        y_range: Some((0.0, 1.0)),
        step: true,
        series: &success,
    }));
    b.push_str(&svg::line_chart(&svg::LineChart {
        id: "mean-return",
        title: "Mean episodic return (± standard error)",
        y_label: "return",
        x_max: n,
        y_range: None,
        step: false,
        series: &returns,
    }));
    b.push_str("</div>");
    b
}
