//! The model pages: the list with its filter form (`/`) and one model (`/models/{ref}`).

use std::fmt::Write;

use axum::extract::State;
use axum::response::Response;

use super::lineage_section::{built_on_yanked_banner, built_on_yanked_mark, lineage_section};
use super::transfer_section::transfer_section;
use super::{esc, fmt_phi, history_table, page, qv, short, yanked_mark};
use crate::auth::WebViewer;
use crate::error::ApiResult;
use crate::error::responses::{BadRequest, Forbidden, NotFound, Unauthorized};
use crate::extract::{ApiPath, FormQuery};
use crate::models::{self, ModelFilter, ModelRef};
use crate::ownership::Object;
use crate::runs;
use crate::state::AppState;
use crate::yanks;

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
pub(super) async fn index(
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
            mark =
                m.yanked.as_ref().map(yanked_mark).unwrap_or_default() + &built_on_yanked_mark(m),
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

/// One model: the run that learned it (if its cell said), its lineage, the runs that used
/// it as a source, metadata, tensors and shapes, download link, history.
#[utoipa::path(get, path = "/models/{ref}", tag = "web",
    params(("ref" = String, Path, description = "sha256 digest (64 hex) or alias")),
    security((), ("bearer" = ["models:read"])),
    responses((status = 200, description = "HTML page", content_type = "text/html"),
        BadRequest, Unauthorized, Forbidden, NotFound))]
pub(super) async fn model_page(
    _viewer: WebViewer,
    State(state): State<AppState>,
    ApiPath(r): ApiPath<String>,
) -> ApiResult<Response> {
    let m = models::get(&state, &ModelRef::parse(&r)?).await?;
    let digest = crate::storage::Sha256Hex::of_hex(&m.digest)?;
    let bytes = state.model_blob(&digest).await?;
    let listing = transam_models::format::inspect(&bytes).map_err(models::format_error)?;
    let history = yanks::history(&state, &ModelRef::Digest(digest.clone())).await?;
    let lineage = crate::lineage::lineage(&state, &ModelRef::Digest(digest.clone())).await?;
    let uses = match models::id_by_digest(&state, &digest).await? {
        Some(id) => runs::uses_of(&state, id).await?,
        None => Vec::new(),
    };
    let mut b = String::new();
    let _ = write!(
        b,
        "<h1>{} <code>{}</code>{}{}</h1>",
        if m.parents.is_empty() {
            "Model"
        } else {
            "Aggregate"
        },
        esc(short(&m.digest)),
        m.yanked.as_ref().map(yanked_mark).unwrap_or_default(),
        built_on_yanked_mark(&m)
    );
    b.push_str(&built_on_yanked_banner(&m));
    if let Some(run_id) = m.run {
        let run = runs::get(&state, run_id).await?;
        let _ = write!(
            b,
            "<p id=\"learned-in\">Learned in <a href=\"/runs/{run_id}\">run #{run_id}</a> by \
             target cell {} at {} φ={}</p>",
            esc(&run.target_cell),
            esc(&run.instance.driver),
            fmt_phi(run.instance.phi)
        );
    }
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
    b.push_str(&lineage_section(&m, &lineage));
    b.push_str(&transfer_section(&uses));
    b.push_str("<h2>Metadata</h2><table id=\"metadata\"><tbody>");
    for (k, v) in [
        ("kind", m.kind.clone()),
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
    let audit = crate::audit::history(&state.db, &Object::Model(m.digest.clone())).await?;
    b.push_str(&history_table(&audit));
    Ok(page(&format!("Model {}", short(&m.digest)), false, &b))
}
