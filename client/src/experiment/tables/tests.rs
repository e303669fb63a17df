use super::rows::Paired;
use super::*;

fn session(seed: u64, first_success: Option<usize>) -> SessionResult {
    SessionResult {
        seed,
        method: Method::Transam,
        episodes: Vec::new(),
        first_success,
        weights: Vec::new(),
        weight_rows: 0,
        weight_cols: 0,
        timing: Timing::default(),
    }
}

fn tag<'a>(set: &'a str, target: &'a str, result: &'a SessionResult) -> Tagged<'a> {
    Tagged {
        set,
        target,
        result,
    }
}

#[test]
fn pairs_average_a_rows_source_sets_per_target_and_seed() {
    let n = 20;
    let (b0, b1, b2) = (session(0, Some(5)), session(1, None), session(0, Some(9)));
    let baseline = [
        tag("none", "p00", &b0),
        tag("none", "p00", &b1),
        tag("none", "p03", &b2),
    ];
    // Two source sets on p00 (seeds 0, 1), one on p03, and a target without a baseline.
    let rs = [
        session(0, Some(3)),
        session(0, Some(4)),
        session(1, Some(8)),
        session(1, None),
        session(0, Some(9)),
        session(0, Some(2)),
    ];
    let row = [
        tag("a", "p00", &rs[0]),
        tag("b", "p00", &rs[1]),
        tag("a", "p00", &rs[2]),
        tag("b", "p00", &rs[3]),
        tag("a", "p03", &rs[4]),
        tag("a", "p09", &rs[5]),
    ];
    // (p00, 0): (3 + 4)/2 − 5; (p00, 1): (8 + 21)/2 − 21; (p03, 0): 9 − 9.
    let d = paired_with_baseline(&row, &baseline, n);
    assert_eq!(d, vec![-1.5, -6.5, 0.0]);
    let p = Paired::of(&d).unwrap();
    assert_eq!((p.pairs, p.earlier, p.tied, p.later), (3, 2, 1, 0));
    assert_eq!((p.wilcoxon.nonzero, p.wilcoxon.zeros), (2, 1));
    assert_eq!(p.wilcoxon.earlier, Some(true));
    assert!(Paired::of(&[]).is_none());
}

#[test]
fn decisive_pairs_on_set_target_and_seed() {
    let n = 20;
    let a: Vec<SessionResult> = [Some(3), None, Some(7), Some(4)]
        .iter()
        .enumerate()
        .map(|(i, &f)| session(i as u64 % 2, f))
        .collect();
    let b: Vec<SessionResult> = [Some(5), None, Some(6), Some(4)]
        .iter()
        .enumerate()
        .map(|(i, &f)| session(i as u64 % 2, f))
        .collect();
    let sets = ["x", "x", "y", "y"];
    let ta: Vec<Tagged<'_>> = a.iter().zip(sets).map(|(r, s)| tag(s, "p00", r)).collect();
    // B's sessions in another order: pairing goes by key, not position.
    let tb: Vec<Tagged<'_>> = b
        .iter()
        .zip(sets)
        .rev()
        .map(|(r, s)| tag(s, "p00", r))
        .collect();
    let d = decisive(("A", &ta), ("B", &tb), n);
    let p = d.paired.unwrap();
    // 3 − 5 earlier, never/never tied, 7 − 6 later, 4 − 4 tied.
    assert_eq!((p.pairs, p.earlier, p.tied, p.later), (4, 1, 2, 1));
    assert_eq!(d.a_censored_mean, Some((3.0 + 21.0 + 7.0 + 4.0) / 4.0));
    assert_eq!(d.b_censored_mean, Some((5.0 + 21.0 + 6.0 + 4.0) / 4.0));
    assert!(d.logrank.is_some());
    let md = markdown("t", &[], Some(&d), n);
    assert!(
        md.contains("Pre-registered decisive comparison: A vs B"),
        "{md}"
    );
    assert!(md.contains("| A vs B | 4 | 1 | 2 | 1 |"), "{md}");
    assert!(md.contains("8.75 vs 9.00"), "{md}");
}

#[test]
fn rows_written_before_the_paired_tests_still_read() {
    // A row of docs/results/table2-10seeds-aux1/table2-rows.json (returns shortened).
    let old = r#"{"name": "TRANS-AM (K = 2)", "method": "transam", "k": 2, "sessions": 150,
        "first_success_mean": 6.008264462809917, "first_success_sd": 3.7538777012768088,
        "never": 29, "success_rate": [[5, 0.46], [10, 0.6866666666666666]],
        "p_value": 0.0014848224333363974, "earlier_than_baseline": true,
        "return_mean": [-104.5, -37.9], "return_se": [2.67, 0.98]}"#;
    let row: Row = serde_json::from_str(old).unwrap();
    assert_eq!(row.success.never, 29);
    assert!(row.success.first_success_se.is_none() && row.paired_vs_baseline.is_none());
    assert!(row.curves.success_curve.is_empty() && row.curves.model_error_mean.is_empty());
    // And the new fields round-trip.
    let results = [session(0, Some(2)), session(1, None), session(2, Some(4))];
    let refs: Vec<&SessionResult> = results.iter().collect();
    let mut new = row_from(
        "r",
        Method::Transam,
        2,
        &refs,
        Some((&refs, &[0.0, 1.0])),
        5,
    );
    // Sessions without episodes have NaN returns (JSON null); not what is under test.
    new.curves.return_mean.clear();
    new.curves.return_se.clear();
    assert_eq!(new.curves.success_curve.len(), 5);
    assert_eq!(
        new.success.first_success_se,
        Some((2f64).sqrt() / (2f64).sqrt())
    );
    let back: Row = serde_json::from_str(&serde_json::to_string(&new).unwrap()).unwrap();
    assert_eq!(back.paired_vs_baseline, new.paired_vs_baseline);
    assert_eq!(back.logrank_vs_baseline, new.logrank_vs_baseline);
    // The same samples: no evidence, no direction.
    assert_eq!(new.earlier_than_baseline, None);
    let md = markdown("t", &[new], None, 5);
    assert!(md.contains("| r | 3.00 ± 1.00 | 1.41 |"), "{md}");
}
