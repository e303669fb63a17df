//! A model's transfer memory on its page: the runs that used it as a source, each with its
//! target, the model's mean θ row in it, and its first success next to scratch's at the
//! same target (`runs::uses_of`).

use std::fmt::Write;

use super::{esc, fmt_phi};
use crate::runs::{MAX_USES, ScratchAtTarget, SourceUse};

fn scratch_text(s: &ScratchAtTarget) -> String {
    if s.runs == 0 {
        return "no scratch runs".into();
    }
    let never = s.runs - s.first_successes.len();
    let mean = if s.first_successes.is_empty() {
        "—".to_string()
    } else {
        let sum: u32 = s.first_successes.iter().sum();
        format!("{:.2}", f64::from(sum) / s.first_successes.len() as f64)
    };
    format!("{mean} over {} run(s), {never} never", s.runs)
}

fn first_success_text(u: &SourceUse) -> String {
    match u.first_success {
        Some(f) => f.to_string(),
        None if u.status == "completed" => "never".into(),
        None => "none yet".into(),
    }
}

/// "Used as a source": nothing when no run used the model.
pub(super) fn transfer_section(uses: &[SourceUse]) -> String {
    if uses.is_empty() {
        return String::new();
    }
    let mut b = format!(
        "<h2>Used as a source</h2><p class=\"muted\">The newest {MAX_USES} runs at most. θ row: \
         the mean of this model's row of the run's θ_agg. Scratch: the mean first success of \
         the completed scratch runs at the same target, over those that succeeded.</p>\
         <table id=\"transfer-memory\"><thead><tr><th>run</th><th>target cell</th><th>driver</th>\
         <th>target φ</th><th>method</th><th>θ row</th><th>first success</th><th>scratch at the \
         target</th></tr></thead><tbody>"
    );
    for u in uses {
        let _ = write!(
            b,
            "<tr class=\"source-use\"><td><a href=\"/runs/{id}\">{id}</a></td><td>{cell}</td>\
             <td>{driver}</td><td class=\"num\">{phi}</td><td>{method}</td><td class=\"num\">{row}</td>\
             <td class=\"num\">{first}</td><td>{scratch}</td></tr>",
            id = u.run_id,
            cell = esc(&u.target_cell),
            driver = esc(&u.driver),
            phi = fmt_phi(u.phi),
            method = esc(&u.method),
            row = u.row_mean.map_or("—".into(), |m| format!("{m:.3}")),
            first = esc(&first_success_text(u)),
            scratch = esc(&scratch_text(&u.scratch)),
        );
    }
    b.push_str("</tbody></table>");
    b
}
