//! The web view: server-rendered HTML with inline SVG, no JavaScript build chain. Every
//! user-supplied string goes through [`esc`]. Whether a token is needed is
//! `Config::web_requires_token` (then `Authorization: Bearer` or a `transam_token`
//! cookie with `models:read`, checked by the [`WebViewer`] extractor that comes first in
//! every page, before the query or path is parsed). Pages read through the domain functions the API calls
//! (`models::list/get`, `yanks::history`, `runs::list/get/targets`); there is no SQL here.
//! A yanked model is marked wherever it is shown: its page, the model list (which shows
//! it only with "include yanked"), and the sources of every run that used it.

mod compare;
mod svg;

use std::collections::BTreeMap;
use std::fmt::Write;

use axum::extract::State;
use axum::http::header;
use axum::response::{Html, IntoResponse, Response};
use serde::Deserialize;
use utoipa::IntoParams;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::auth::WebViewer;
use crate::error::ApiResult;
use crate::error::responses::{BadRequest, Forbidden, NotFound, Unauthorized};
use crate::extract::{ApiPath, ApiQuery, FormQuery};
use crate::models::{self, ModelFilter, ModelRef};
use crate::runs::{self, RunFilter, RunRecord, RunSelection, SUCCESS_HORIZONS};
use crate::state::AppState;
use crate::yanks::{self, Yank};

pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(index))
        .routes(routes!(model_page))
        .routes(routes!(run_page))
        .routes(routes!(targets_page))
}

/// HTML-escapes text for element content and attribute values.
pub fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Percent-encodes a query value.
fn qv(s: &str) -> String {
    let mut out = String::new();
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.' | b'~') {
            out.push(b as char);
        } else {
            let _ = write!(out, "%{b:02X}");
        }
    }
    out
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:0;color:#1d2330;background:#f6f7f9}\
header{background:#1d2330;color:#fff;padding:10px 24px}header a{color:#fff;text-decoration:none;margin-right:18px}\
main{padding:16px 24px;max-width:1200px}table{border-collapse:collapse;background:#fff;margin:8px 0 18px}\
th,td{border:1px solid #d5d9e0;padding:4px 8px;text-align:left;font-size:14px}th{background:#eceff3}\
td.num{text-align:right;font-variant-numeric:tabular-nums}code{font-size:13px}\
form.filters{display:flex;flex-wrap:wrap;gap:8px;align-items:end;background:#fff;padding:10px;border:1px solid #d5d9e0}\
form.filters label{display:flex;flex-direction:column;font-size:12px}form.filters input{width:110px}\
.status-running{color:#b35c00;font-weight:bold}.status-completed{color:#1a7f37;font-weight:bold}\
svg{background:#fff;border:1px solid #d5d9e0}.muted{color:#6b7280}\
div.charts{display:flex;flex-wrap:wrap;gap:16px}\
caption{text-align:left;font-weight:600;padding:4px 0}tr.chosen{background:#eef6ee}\
form.filters input[type=checkbox]{width:auto}tr.yanked{background:#fdf3f2}\
.yanked-mark{background:#b42318;color:#fff;border-radius:3px;padding:0 5px;font-size:12px;font-weight:600}\
.yanked-banner{background:#fdecea;border:1px solid #b42318;padding:8px 12px}";

fn page(title: &str, refresh: bool, body: &str) -> Response {
    let refresh = if refresh {
        "<meta http-equiv=\"refresh\" content=\"3\">"
    } else {
        ""
    };
    let html = format!(
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">{refresh}\
         <title>{} · TRANS-AM registry</title><style>{STYLE}</style></head><body>\
         <header><a href=\"/\"><b>TRANS-AM registry</b></a><a href=\"/\">Models</a>\
         <a href=\"/api/v1/openapi.json\">API</a></header><main>{body}</main></body></html>",
        esc(title)
    );
    ([(header::CACHE_CONTROL, "no-store")], Html(html)).into_response()
}

fn fmt_phi(phi: f64) -> String {
    format!("{phi:+.2}")
}

/// A run's first success for the pages: "episode 4" (or "4" with `bare`); a completed run
/// that never succeeded reads "never (N episodes)", a running one "none yet".
fn first_success_text(run: &RunRecord, bare: bool) -> String {
    match run.first_success {
        Some(f) if bare => f.to_string(),
        Some(f) => format!("episode {f}"),
        None if run.status == "completed" => format!("never ({} episodes)", run.episodes.len()),
        None => "none yet".into(),
    }
}

fn short(digest: &str) -> &str {
    &digest[..12.min(digest.len())]
}

/// The mark of a yanked model: "yanked", with the reason as its tooltip.
fn yanked_mark(y: &Yank) -> String {
    format!(
        " <span class=\"yanked-mark\" title=\"{}\">yanked</span>",
        esc(&format!("yanked by {} at {}: {}", y.by, y.at, y.reason))
    )
}

/// The model list's filter form, field by field: parameter name, label, current value.
/// The next-page link carries the same fields.
fn filter_fields(f: &ModelFilter) -> [(&'static str, &'static str, Option<String>); 7] {
    let num = |v: Option<u32>| v.map(|v| v.to_string());
    [
        ("driver", "driver", f.driver.clone()),
        ("phi_min", "φ min", f.phi_min.map(|v| v.to_string())),
        ("phi_max", "φ max", f.phi_max.map(|v| v.to_string())),
        ("state_dim", "state dim", num(f.state_dim)),
        ("action_dim", "action dim", num(f.action_dim)),
        ("tag", "tag", f.tag.clone()),
        ("cell", "cell", f.cell.clone()),
    ]
}

/// Model list with a filter form.
#[utoipa::path(get, path = "/", tag = "web", params(ModelFilter),
    security((), ("bearer" = ["models:read"])),
    responses((status = 200, description = "HTML page", content_type = "text/html"),
        BadRequest, Unauthorized, Forbidden))]
async fn index(
    _viewer: WebViewer,
    State(state): State<AppState>,
    FormQuery(filter): FormQuery<ModelFilter>,
) -> ApiResult<Response> {
    let page_data = models::list(&state, &filter).await?;
    let mut b = String::new();
    b.push_str(
        "<h1>Source models</h1><form class=\"filters\" method=\"get\" action=\"/\" id=\"filters\">",
    );
    for (name, label, value) in filter_fields(&filter) {
        let _ = write!(
            b,
            "<label>{label}<input name=\"{name}\" value=\"{}\"></label>",
            esc(&value.unwrap_or_default())
        );
    }
    let include_yanked = filter.include_yanked == Some(true);
    let _ = write!(
        b,
        "<label>include yanked<input type=\"checkbox\" name=\"include_yanked\" value=\"true\"{}></label>",
        if include_yanked { " checked" } else { "" }
    );
    b.push_str("<button type=\"submit\">Filter</button> <a href=\"/\">clear</a></form>");
    let _ = write!(
        b,
        "<table id=\"models\"><thead><tr><th>digest</th><th>cell</th><th>driver</th><th>φ</th>\
         <th>D</th><th>A</th><th>hidden</th><th>ensemble</th><th>tags</th><th>aliases</th>\
         <th>uploaded</th><th></th></tr></thead><tbody>"
    );
    for m in &page_data.models {
        let hidden: Vec<String> = m.hidden.iter().map(|h| h.to_string()).collect();
        let _ = write!(
            b,
            "<tr class=\"model{row_class}\"><td><a href=\"/models/{d}\"><code>{s}</code></a>{mark}</td><td>{cell}</td>\
             <td>{driver}</td><td class=\"num\">{phi}</td><td class=\"num\">{sd}</td><td class=\"num\">{ad}</td>\
             <td>{hidden}</td><td class=\"num\">{ens}</td><td>{tags}</td><td>{aliases}</td><td>{at}</td>\
             <td><a href=\"/targets?driver={qd}&amp;phi={phi_raw}\">runs at this φ</a></td></tr>",
            d = esc(&m.digest),
            s = esc(short(&m.digest)),
            row_class = if m.yanked.is_some() { " yanked" } else { "" },
            mark = m.yanked.as_ref().map(yanked_mark).unwrap_or_default(),
            cell = esc(&m.cell),
            driver = esc(&m.driver),
            phi = fmt_phi(m.phi),
            sd = m.state_dim,
            ad = m.action_dim,
            hidden = esc(&hidden.join("×")),
            ens = m.ensemble_size,
            tags = esc(&m.tags.join(", ")),
            aliases = esc(&m.aliases.join(", ")),
            at = esc(&m.created_at),
            qd = esc(&qv(&m.driver)),
            phi_raw = m.phi,
        );
    }
    b.push_str("</tbody></table>");
    if page_data.models.is_empty() {
        b.push_str("<p class=\"muted\">No models match.</p>");
    }
    if let Some(next) = &page_data.next_page_token {
        let mut q = String::new();
        for (k, _, v) in filter_fields(&filter) {
            if let Some(v) = v {
                let _ = write!(q, "{k}={}&", qv(&v));
            }
        }
        if include_yanked {
            q.push_str("include_yanked=true&");
        }
        let _ = write!(
            b,
            "<p><a id=\"next-page\" href=\"/?{}page_token={}\">next page →</a></p>",
            esc(&q),
            esc(&qv(next))
        );
    }
    let targets = runs::targets(&state).await?;
    if !targets.is_empty() {
        b.push_str("<h2>Targets with transfer runs</h2><ul id=\"targets\">");
        for t in targets {
            let _ = write!(
                b,
                "<li><a href=\"/targets?driver={}&amp;phi={}\">{} φ={}</a> — {} run(s)</li>",
                esc(&qv(&t.driver)),
                t.phi,
                esc(&t.driver),
                fmt_phi(t.phi),
                t.runs
            );
        }
        b.push_str("</ul>");
    }
    Ok(page("Models", false, &b))
}

/// One model: metadata, tensors and shapes, download link.
#[utoipa::path(get, path = "/models/{ref}", tag = "web",
    params(("ref" = String, Path, description = "sha256 digest (64 hex) or alias")),
    security((), ("bearer" = ["models:read"])),
    responses((status = 200, description = "HTML page", content_type = "text/html"),
        BadRequest, Unauthorized, Forbidden, NotFound))]
async fn model_page(
    _viewer: WebViewer,
    State(state): State<AppState>,
    ApiPath(r): ApiPath<String>,
) -> ApiResult<Response> {
    let m = models::get(&state, &ModelRef::parse(&r)?).await?;
    let digest = crate::storage::Sha256Hex::of_hex(&m.digest)?;
    let bytes = state.model_blob(&digest).await?;
    let listing = transam_models::format::inspect(&bytes).map_err(models::format_error)?;
    let history = yanks::history(&state, &ModelRef::Digest(digest.clone())).await?;
    let mut b = String::new();
    let _ = write!(
        b,
        "<h1>Model <code>{}</code>{}</h1>",
        esc(short(&m.digest)),
        m.yanked.as_ref().map(yanked_mark).unwrap_or_default()
    );
    if let Some(y) = &m.yanked {
        let _ = write!(
            b,
            "<p id=\"yanked\" class=\"yanked-banner\"><b>Yanked</b> by {} at {}: \
             <q id=\"yank-reason\">{}</q><br>It stays downloadable by digest, so runs that used it stay reproducible, but model lists and \
             source selection leave it out.</p>",
            esc(&y.by),
            esc(&y.at),
            esc(&y.reason)
        );
    }
    let _ = write!(
        b,
        "<p><a id=\"download\" href=\"/api/v1/models/{}/download\">Download</a> \
         ({} bytes, sha256 <code>{}</code>)</p>",
        esc(&m.digest),
        m.size_bytes,
        esc(&m.digest)
    );
    let hidden: Vec<String> = m.hidden.iter().map(|h| h.to_string()).collect();
    b.push_str("<h2>Metadata</h2><table id=\"metadata\"><tbody>");
    for (k, v) in [
        ("cell", m.cell.clone()),
        ("description", m.description.clone()),
        ("driver", m.driver.clone()),
        ("φ (rad)", fmt_phi(m.phi)),
        ("state dim D", m.state_dim.to_string()),
        ("action dim A", m.action_dim.to_string()),
        ("hidden", hidden.join(" × ")),
        ("ensemble size", m.ensemble_size.to_string()),
        ("tags", m.tags.join(", ")),
        ("aliases", m.aliases.join(", ")),
        ("uploaded by", m.uploaded_by.clone()),
        ("uploaded at", m.created_at.clone()),
        ("environment", m.environment.to_string()),
    ] {
        let _ = write!(b, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(&v));
    }
    b.push_str("</tbody></table><h2>File metadata</h2><table id=\"file-metadata\"><tbody>");
    for (k, v) in &m.metadata {
        let _ = write!(
            b,
            "<tr><th><code>{}</code></th><td><code>{}</code></td></tr>",
            esc(k),
            esc(v)
        );
    }
    let _ = write!(
        b,
        "</tbody></table><h2>Tensors ({})</h2><table id=\"tensors\"><thead><tr><th>name</th>\
         <th>dtype</th><th>shape</th><th>elements</th><th>bytes</th></tr></thead><tbody>",
        listing.tensors.len()
    );
    for t in &listing.tensors {
        let shape: Vec<String> = t.shape.iter().map(|s| s.to_string()).collect();
        let _ = write!(
            b,
            "<tr class=\"tensor\"><td><code>{}</code></td><td>{}</td><td>[{}]</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            esc(&t.name),
            esc(&t.dtype),
            esc(&shape.join(", ")),
            t.elements(),
            t.end - t.begin
        );
    }
    b.push_str("</tbody></table>");
    if !history.events.is_empty() {
        b.push_str(
            "<h2>Yanks</h2><table id=\"yank-history\"><thead><tr><th>when</th><th>what</th>\
             <th>by</th><th>reason</th></tr></thead><tbody>",
        );
        for e in &history.events {
            let _ = write!(
                b,
                "<tr class=\"yank-event\"><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                esc(&e.at),
                esc(&e.action),
                esc(&e.by),
                esc(e.reason.as_deref().unwrap_or("—"))
            );
        }
        b.push_str("</tbody></table>");
    }
    Ok(page(&format!("Model {}", short(&m.digest)), false, &b))
}

/// Column names for the state dimensions (SPEC §4 for the simulator).
fn state_names(run: &RunRecord) -> Vec<String> {
    let d = run.state_dim as usize;
    if run.instance.driver == "sim" && d == 8 {
        [
            "wrs.x", "wrs.y", "btm.x", "btm.y", "grp.x", "grp.y", "peg.x", "peg.y",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    } else {
        (0..d).map(|j| format!("s{j}")).collect()
    }
}

/// Row labels for θ_agg: each source by its cell and φ, then "aux".
fn row_labels(run: &RunRecord) -> Vec<String> {
    run.sources
        .iter()
        .map(|s| format!("{} φ={}", s.cell, fmt_phi(s.phi)))
        .chain(std::iter::once("aux".to_string()))
        .collect()
}

/// The run's source selection: every candidate by rank, with its one-step error for
/// best-fit, and which θ_agg row it became.
fn selection_table(sel: &RunSelection) -> String {
    let best_fit = sel.method == "best-fit";
    let caption = match sel.method.as_str() {
        "best-fit" => format!(
            "Source selection: best-fit by one-step error on episode 1 (random actions, seed {}, {} transitions)",
            sel.seed.map_or("?".into(), |s| s.to_string()),
            sel.transitions.map_or("?".into(), |t| t.to_string()),
        ),
        "nearest" => "Source selection: nearest φ to the target".into(),
        other => format!("Source selection: {other}"),
    };
    let mut b = String::new();
    let _ = write!(
        b,
        "<table id=\"selection\"><caption>{}</caption><thead><tr><th>rank</th><th>model</th>\
         <th>cell</th><th>φ</th>{}<th>used as</th></tr></thead><tbody>",
        esc(&caption),
        if best_fit {
            "<th>one-step MSE</th>"
        } else {
            ""
        }
    );
    for c in &sel.candidates {
        let _ = write!(
            b,
            "<tr class=\"candidate{chosen}\"><td class=\"num\">{rank}</td><td><a href=\"/models/{d}\"><code>{s}</code></a></td>\
             <td>{cell}</td><td class=\"num\">{phi}</td>",
            chosen = if c.source_position.is_some() {
                " chosen"
            } else {
                ""
            },
            rank = c.rank,
            d = esc(&c.digest),
            s = esc(short(&c.digest)),
            cell = esc(&c.cell),
            phi = fmt_phi(c.phi),
        );
        if best_fit {
            let _ = write!(
                b,
                "<td class=\"num\">{}</td>",
                c.one_step_error.map_or("—".into(), |e| format!("{e:.6}"))
            );
        }
        let _ = write!(
            b,
            "<td>{}</td></tr>",
            c.source_position
                .map_or("—".into(), |p| format!("source row {}", p + 1))
        );
    }
    b.push_str("</tbody></table>");
    b
}

/// One run: θ_agg heatmap, return curve, episodes; refreshes while the run is open.
#[utoipa::path(get, path = "/runs/{id}", tag = "web",
    params(("id" = i64, Path, description = "Run id")),
    security((), ("bearer" = ["models:read"])),
    responses((status = 200, description = "HTML page", content_type = "text/html"),
        BadRequest, Unauthorized, Forbidden, NotFound))]
async fn run_page(
    _viewer: WebViewer,
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Response> {
    let run = runs::get(&state, id).await?;
    let running = run.status == "running";
    let mut b = String::new();
    let _ = write!(
        b,
        "<h1>Run {id}</h1><p>Status: <span id=\"status\" class=\"status-{st}\">{st}</span>{live}</p>\
         <table id=\"run-info\"><tbody><tr><th>target</th><td><a href=\"/targets?driver={qd}&amp;phi={phi}\">{driver} φ={fphi}</a></td></tr>\
         <tr><th>target cell</th><td>{cell}</td></tr><tr><th>method</th><td>{method}</td></tr>\
         <tr><th>client</th><td>{client}</td></tr><tr><th>episodes</th><td>{n}</td></tr>\
         <tr><th>first success</th><td id=\"first-success\">{first}</td></tr></tbody></table>",
        st = esc(&run.status),
        live = if running {
            " <span class=\"muted\">(live: this page refreshes every 3 s)</span>"
        } else {
            ""
        },
        qd = esc(&qv(&run.instance.driver)),
        phi = run.instance.phi,
        driver = esc(&run.instance.driver),
        fphi = fmt_phi(run.instance.phi),
        cell = esc(&run.target_cell),
        method = esc(&run.method),
        client = esc(&run.client_version),
        n = run.episodes.len(),
        first = esc(&first_success_text(&run, false)),
    );
    let yanked = run.sources.iter().filter(|s| s.yanked.is_some()).count();
    if yanked > 0 {
        let _ = write!(
            b,
            "<p id=\"yanked-sources\" class=\"yanked-banner\">{yanked} of this run's {} sources \
             {} been yanked since (marked below). The run keeps them, and they stay downloadable \
             by digest.</p>",
            run.sources.len(),
            if yanked == 1 { "has" } else { "have" }
        );
    }
    if let Some(sel) = &run.selection {
        b.push_str(&selection_table(sel));
    }
    b.push_str("<h2>Aggregation weights θ<sub>agg</sub></h2>");
    match &run.theta_agg {
        Some(theta) => {
            b.push_str(&svg::heatmap(
                "theta-heatmap",
                theta,
                &row_labels(&run),
                &state_names(&run),
            ));
        }
        None => b.push_str(
            "<p class=\"muted\" id=\"theta-pending\">Reported when the run completes.</p>",
        ),
    }
    b.push_str("<h2>Episodic return</h2>");
    b.push_str(&svg::return_curve("return-curve", &run.episodes));
    b.push_str("<h2>Sources</h2><ol id=\"sources\">");
    for s in &run.sources {
        let _ = write!(
            b,
            "<li{}><a href=\"/models/{}\"><code>{}</code></a> {} φ={}{}</li>",
            if s.yanked.is_some() {
                " class=\"yanked-source\""
            } else {
                ""
            },
            esc(&s.digest),
            esc(short(&s.digest)),
            esc(&s.cell),
            fmt_phi(s.phi),
            s.yanked
                .as_ref()
                .map(|y| format!("{} {}", yanked_mark(y), esc(&y.reason)))
                .unwrap_or_default()
        );
    }
    b.push_str("</ol><h2>Episodes</h2><table id=\"episodes\"><thead><tr><th>#</th><th>return</th><th>success</th><th>steps</th></tr></thead><tbody>");
    for e in &run.episodes {
        let _ = write!(
            b,
            "<tr><td class=\"num\">{}</td><td class=\"num\">{:.3}</td><td>{}</td><td class=\"num\">{}</td></tr>",
            e.index,
            e.ep_return,
            if e.success { "✔" } else { "" },
            e.steps
        );
    }
    b.push_str("</tbody></table>");
    Ok(page(&format!("Run {id}"), running, &b))
}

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
async fn targets_page(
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
        <th>selected by</th><th>status</th><th>episodes</th><th>first success</th><th>cell</th></tr></thead><tbody>",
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
             <td class=\"status-{st}\">{st}</td><td class=\"num\">{}</td><td class=\"num first-success\">{}</td><td>{}</td></tr>",
            esc(&r.method),
            esc(&srcs.join("; ")),
            esc(&selected_by(r)),
            r.episodes.len(),
            esc(&first_success_text(r, true)),
            esc(&r.target_cell),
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

#[cfg(test)]
mod tests {
    #[test]
    fn escapes_markup() {
        assert_eq!(super::esc("<script>\"&'"), "&lt;script&gt;&quot;&amp;&#39;");
        assert_eq!(super::qv("a b&c"), "a%20b%26c");
    }
}
