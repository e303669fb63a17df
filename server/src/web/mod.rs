//! The web view: server-rendered HTML with inline SVG, no JavaScript build chain. Every
//! user-supplied string goes through [`esc`]. Whether a token is needed is
//! `Config::web_requires_token` (then `Authorization: Bearer` or a `transam_token`
//! cookie with `models:read`, checked by the [`WebViewer`] extractor that comes first in
//! every page, before the query or path is parsed). Pages read through the domain functions the API calls
//! (`models::list/get`, `yanks::history`, `runs::list/get/targets`, `audit::history`); there is no SQL here.
//! A yanked model is marked wherever it is shown: its page, the model list (which shows
//! it only with "include yanked"), and the sources of every run that used it; a model
//! built on a yanked one is marked "built on yanked" in the list and on its page, which
//! shows its parents and what was built on it (`lineage_section`). A model's page and a
//! run's page show their history from the audit log ([`history_table`]). A model published
//! by the run that learned it and that run link each other: the model page says "Learned in
//! run #N", the run page "Published as model …", and the target page's run list links it.
//!
//! This module holds what every page shares (escaping, the frame, small formatters); each
//! page has its own file: `model_pages` (the list and one model, with `lineage_section` and
//! `transfer_section`), `run_page`,
//! `target_page` (with `compare` and `svg` under it).

mod compare;
mod lineage_section;
mod model_pages;
mod run_page;
mod svg;
mod target_page;
mod transfer_section;

use std::fmt::Write;

use axum::http::header;
use axum::response::{Html, IntoResponse, Response};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::runs::RunRecord;
use crate::state::AppState;
use crate::yanks::Yank;

pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(model_pages::index))
        .routes(routes!(model_pages::model_page))
        .routes(routes!(run_page::run_page))
        .routes(routes!(target_page::targets_page))
}

/// An object's audit records as the "History" section of its page (nothing when there
/// are none): when, who, what, the outcome and the detail, newest first.
fn history_table(records: &[crate::audit::AuditRecord]) -> String {
    if records.is_empty() {
        return String::new();
    }
    let mut b = String::from(
        "<h2>History</h2><table id=\"history\"><thead><tr><th>when</th><th>principal</th>\
         <th>action</th><th>outcome</th><th>detail</th><th>request</th></tr></thead><tbody>",
    );
    for r in records {
        let _ = write!(
            b,
            "<tr class=\"audit-{outcome}\"><td>{}</td><td>{}</td><td>{}</td><td>{outcome}</td>\
             <td>{}</td><td><code>{}</code></td></tr>",
            esc(&r.at),
            esc(&r.principal),
            esc(&r.action),
            esc(&r.detail),
            esc(r.request_id.as_deref().unwrap_or("—")),
            outcome = esc(&r.outcome),
        );
    }
    b.push_str("</tbody></table>");
    b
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

/// Column names for the state dimensions (docs/reference.md "Simulator" for the simulator).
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

#[cfg(test)]
mod tests {
    #[test]
    fn escapes_markup() {
        assert_eq!(super::esc("<script>\"&'"), "&lt;script&gt;&quot;&amp;&#39;");
        assert_eq!(super::qv("a b&c"), "a%20b%26c");
    }
}
