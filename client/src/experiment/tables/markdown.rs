//! A table's rows as markdown, in the paper's layout.

use std::fmt::Write as _;

use super::rows::{Decisive, Row};

/// "0.0123 (earlier)", "3.2e-5 (later)" or "—".
fn p_text(p: Option<f64>, earlier: Option<bool>) -> String {
    p.map_or("—".into(), |p| {
        let way = match earlier {
            Some(true) => " (earlier)",
            Some(false) => " (later)",
            None => "",
        };
        if p < 1e-4 {
            format!("{p:.1e}{way}")
        } else {
            format!("{p:.4}{way}")
        }
    })
}

/// Markdown in the paper's layout — first success as mean ± standard error over the
/// sessions that succeeded, its s.d., the success rates — plus the never-succeeded and
/// session counts and the three tests against the baseline, and, when given, Table II's
/// decisive comparison.
pub fn markdown(title: &str, rows: &[Row], decisive: Option<&Decisive>, episodes: usize) -> String {
    let mut s = format!("### {title}\n\n| | First success (mean ± SE) | SD | ");
    let es: Vec<usize> = rows
        .first()
        .map(|r| r.success.success_rate.iter().map(|(e, _)| *e).collect())
        .unwrap_or_default();
    for e in &es {
        let _ = write!(s, "e = {e} | ");
    }
    s.push_str(
        "never | sessions | p Mann–Whitney | p Wilcoxon (paired) | pairs earlier/tied/later | p log-rank |\n|---|---|---|",
    );
    for _ in &es {
        s.push_str("---|");
    }
    s.push_str("---|---|---|---|---|---|\n");
    for r in rows {
        let fs = match (r.success.first_success_mean, r.success.first_success_se) {
            (Some(m), Some(se)) => format!("{m:.2} ± {se:.2}"),
            _ => "—".into(),
        };
        let sd = r
            .success
            .first_success_sd
            .map_or("—".into(), |sd| format!("{sd:.2}"));
        let _ = write!(s, "| {} | {fs} | {sd} | ", r.name);
        for (_, rate) in &r.success.success_rate {
            let _ = write!(s, "{rate:.2} | ");
        }
        let mw = p_text(r.p_value, r.earlier_than_baseline);
        let (wx, counts) = r.paired_vs_baseline.map_or(("—".into(), "—".into()), |p| {
            (
                p_text(Some(p.wilcoxon.p_value), p.wilcoxon.earlier),
                format!("{}/{}/{}", p.earlier, p.tied, p.later),
            )
        });
        let lr = r
            .logrank_vs_baseline
            .map_or("—".into(), |l| p_text(Some(l.p_value), l.earlier));
        let _ = writeln!(
            s,
            "{} | {} | {mw} | {wx} | {counts} | {lr} |",
            r.success.never, r.sessions
        );
    }
    let n1 = episodes + 1;
    let _ = write!(
        s,
        "\nFirst success: mean ± standard error (SE = SD/√n) of the first successful episode over \
         the n sessions that succeeded, as in the paper; SD: their sample standard deviation; \
         e = k: fraction of all sessions whose first success is ≤ k; never: sessions without a \
         success in {episodes} episodes (left out of the mean). Tests against the baseline, all \
         two-sided, with the direction the row lies (earlier/later): Mann–Whitney U, unpaired, \
         against the baseline sessions on the row's targets (each target once), never counted \
         as episode {n1}; Wilcoxon signed-rank, paired: each (target, seed) is one pair, the \
         row's sessions on it (one per source set) averaged and compared with the baseline \
         session with the same seed, which met the same initial conditions — never counted as \
         {n1}, tied pairs dropped, normal approximation with tie correction; pairs \
         earlier/tied/later: how many pairs went each way; log-rank: the same samples as \
         Mann–Whitney's as times to first success, a session that never succeeded censored \
         after episode {episodes}.\n"
    );
    stops_markdown(&mut s, rows);
    if let Some(d) = decisive {
        s.push_str("\n#### Pre-registered decisive comparison");
        comparison_markdown(&mut s, d, "source set, target, seed", episodes);
    }
    s
}

/// The rows' safety stops and what the planning models foresaw of them, as a markdown
/// block (omitted when no row recorded a foresight: results written before it was).
fn stops_markdown(s: &mut String, rows: &[Row]) {
    if rows.iter().all(|r| r.stops.planned_episodes == 0) {
        return;
    }
    s.push_str(
        "\n#### Safety stops and the model's foresight of them\n\n\
         | | planned episodes | safety stops | share | foreseen by ≥ 1 member | member share on stops | false stops | foreseen 2 steps ahead | 3 steps ahead |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    let pct = |x: Option<f64>, digits: usize| {
        x.map_or("—".into(), |x| format!("{:.digits$} %", 100.0 * x))
    };
    for r in rows {
        let st = &r.stops;
        let foreseen = if st.safety_stops > 0 {
            format!(
                "{} ({:.0} %)",
                st.stops_foreseen,
                100.0 * st.stops_foreseen as f64 / st.safety_stops as f64
            )
        } else {
            "—".into()
        };
        let ahead = |i: usize| match st.stops_with_lead[i] {
            0 => "—".to_string(),
            n => format!("{} of {n}", st.stops_foreseen_ahead[i]),
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {foreseen} | {} | {} | {} | {} |",
            r.name,
            st.planned_episodes,
            st.safety_stops,
            pct(st.stop_share(), 0),
            pct(st.stop_member_share, 0),
            pct(st.false_stop_share, 2),
            ahead(0),
            ahead(1),
        );
    }
    s.push_str(
        "\nPlanned episodes: all but the random first ones. Safety stops: planned episodes that \
         ended in one. Foresight, prequential: each member of the model the episode was planned \
         with (trained on the episodes before it) predicts every transition of the episode one \
         step ahead from the true state and action, and the driver's termination predicate — \
         the planner's, at the session's safety margin — judges the prediction. Foreseen by ≥ 1 \
         member: stops whose last transition at least one member predicted as a stop; member \
         share: the mean share of members that did; false stops: the share of member \
         predictions of the episodes' other transitions that predicted a stop; foreseen k \
         steps ahead: stops (of those with k steps) for which at least one member, rolling \
         the episode's own actions out from the true state k steps before the stop, \
         predicted a stop on one of those steps.\n",
    );
}

/// A paired comparison of two rows as a markdown block: a heading's tail (": A vs B"), the
/// table and how it was computed; `unit` names what one pair shares.
pub(crate) fn comparison_markdown(s: &mut String, d: &Decisive, unit: &str, episodes: usize) {
    let n1 = episodes + 1;
    let _ = write!(
        s,
        ": {} vs {}\n\n\
         | | pairs | {} earlier | tied | {} later | p Wilcoxon (paired) | p log-rank | mean, never = {n1} |\n\
         |---|---|---|---|---|---|---|---|\n",
        d.a, d.b, d.a, d.a
    );
    let (pairs, e, t, l, wx) = d.paired.map_or(
        ("0".into(), "—".into(), "—".into(), "—".into(), "—".into()),
        |p| {
            (
                p.pairs.to_string(),
                p.earlier.to_string(),
                p.tied.to_string(),
                p.later.to_string(),
                p_text(Some(p.wilcoxon.p_value), p.wilcoxon.earlier),
            )
        },
    );
    let lr = d
        .logrank
        .map_or("—".into(), |l| p_text(Some(l.p_value), l.earlier));
    let means = match (d.a_censored_mean, d.b_censored_mean) {
        (Some(a), Some(b)) => format!("{a:.2} vs {b:.2}"),
        _ => "—".into(),
    };
    let _ = writeln!(
        s,
        "| {} vs {} | {pairs} | {e} | {t} | {l} | {wx} | {lr} | {means} |",
        d.a, d.b
    );
    let _ = writeln!(
        s,
        "\nOne pair per ({unit}): the two rows' sessions with the same {unit}; earlier/tied/later count the pairs by which of the two \
         first succeeded earlier (both never: tied). Wilcoxon signed-rank on the paired \
         differences (never = {n1}, tied pairs dropped, tie-corrected normal approximation) \
         and log-rank on the two rows' sessions (never censored after episode \
         {episodes}), both two-sided; the direction is {}'s. Printed whatever it shows.",
        d.a
    );
}
