//! The lineage of a model on its page: an aggregate's parents in θ row order, the models
//! built on it, and the mark of a model built on a yanked one (docs/registry.md,
//! "Lineage").

use std::fmt::Write;

use super::{esc, fmt_phi, short};
use crate::models::ModelRecord;
use transam_registry_api::models::{Lineage, LineageNode};

/// The mark of a model with yanked ancestors, in a listing row or a page heading.
pub(super) fn built_on_yanked_mark(m: &ModelRecord) -> String {
    if m.yanked_ancestors.is_empty() {
        return String::new();
    }
    let digests: Vec<&str> = m.yanked_ancestors.iter().map(|d| short(d)).collect();
    format!(
        " <span class=\"yanked-mark built-on-yanked\" title=\"built on yanked {}\">built on yanked</span>",
        esc(&digests.join(", "))
    )
}

/// The banner naming the yanked ancestors (empty when there are none).
pub(super) fn built_on_yanked_banner(m: &ModelRecord) -> String {
    if m.yanked_ancestors.is_empty() {
        return String::new();
    }
    let mut b = String::from(
        "<p id=\"built-on-yanked\" class=\"yanked-banner\"><b>Built on a yanked model</b>: ",
    );
    let links: Vec<String> = m
        .yanked_ancestors
        .iter()
        .map(|d| {
            format!(
                "<a href=\"/models/{}\"><code>{}</code></a>",
                esc(d),
                esc(short(d))
            )
        })
        .collect();
    b.push_str(&links.join(", "));
    b.push_str(
        ". It stays listed and downloadable; check what that model was yanked for before \
         choosing this one.</p>",
    );
    b
}

fn node_row(b: &mut String, first: &str, n: &LineageNode) {
    let _ = write!(
        b,
        "<tr class=\"lineage-node\"><td class=\"num\">{first}</td><td><a href=\"/models/{d}\"><code>{s}</code></a>{mark}</td>\
         <td>{kind}</td><td>{cell}</td><td>{driver}</td><td class=\"num\">{phi}</td></tr>",
        d = esc(&n.digest),
        s = esc(short(&n.digest)),
        mark = if n.yanked {
            " <span class=\"yanked-mark\">yanked</span>"
        } else {
            ""
        },
        kind = esc(&n.kind),
        cell = esc(&n.cell),
        driver = esc(&n.driver),
        phi = fmt_phi(n.phi),
    );
}

const HEAD: &str =
    "<th>digest</th><th>kind</th><th>cell</th><th>driver</th><th>φ</th></tr></thead><tbody>";

/// "Parents" (an aggregate's, by θ row) and "Built on it" (every descendant, with its
/// generation); nothing for a source that nothing was built on.
pub(super) fn lineage_section(m: &ModelRecord, l: &Lineage) -> String {
    let mut b = String::new();
    if !m.parents.is_empty() {
        let _ = write!(
            b,
            "<h2>Parents</h2><table id=\"parents\"><thead><tr><th>θ row</th>{HEAD}"
        );
        for (row, digest) in m.parents.iter().enumerate() {
            if let Some(n) = l.ancestors.iter().find(|n| &n.digest == digest) {
                node_row(&mut b, &row.to_string(), n);
            }
        }
        let older = l.ancestors.iter().filter(|n| n.depth > 1).count();
        let _ = write!(
            b,
            "</tbody></table><p class=\"muted\">{older} earlier ancestor(s); the whole graph is \
             <a href=\"/api/v1/models/{}/lineage\">its lineage</a>.</p>",
            esc(&m.digest)
        );
    }
    if !l.descendants.is_empty() {
        let _ = write!(
            b,
            "<h2>Built on it</h2><table id=\"descendants\"><thead><tr><th>generation</th>{HEAD}"
        );
        for n in &l.descendants {
            node_row(&mut b, &n.depth.to_string(), n);
        }
        b.push_str("</tbody></table>");
    }
    b
}
