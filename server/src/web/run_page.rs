//! One run's page (`/runs/{id}`): the model it was published as (if any), θ_agg heatmap,
//! return curve, the source selection and the episodes, and its history from the audit log.

use std::fmt::Write;

use axum::extract::State;
use axum::response::Response;

use super::{
    esc, first_success_text, fmt_phi, history_table, page, qv, row_labels, short, state_names, svg,
    yanked_mark,
};
use crate::auth::WebViewer;
use crate::error::ApiResult;
use crate::error::responses::{BadRequest, Forbidden, NotFound, Unauthorized};
use crate::extract::ApiPath;
use crate::ownership::Object;
use crate::runs::{self, RunSelection};
use crate::state::AppState;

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
pub(super) async fn run_page(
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
    if let Some(digest) = &run.published_model {
        let _ = write!(
            b,
            "<p id=\"published-model\">Published as model <a href=\"/models/{}\"><code>{}</code></a></p>",
            esc(digest),
            esc(short(digest))
        );
    }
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
    let audit = crate::audit::history(&state.db, &Object::Run(id)).await?;
    b.push_str(&history_table(&audit));
    Ok(page(&format!("Run {id}"), running, &b))
}
