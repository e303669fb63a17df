//! Statistics of docs/reference.md "Evaluation protocol": first success, success rate up to e,
//! mean ± standard deviation / standard error, and tests that fit its data — the
//! Mann–Whitney U test (unpaired), the Wilcoxon signed-rank test (paired: two methods'
//! sessions on the same target with the same seed share every episode's initial
//! condition), the log-rank test and the Kaplan–Meier curve (censored: a session that never
//! succeeded is known only not to have succeeded by its last episode).

/// Mean of a sample; `None` when empty.
pub fn mean(xs: &[f64]) -> Option<f64> {
    if xs.is_empty() {
        None
    } else {
        Some(xs.iter().sum::<f64>() / xs.len() as f64)
    }
}

/// Sample standard deviation (n − 1 in the denominator); 0 for a single value.
pub fn std_dev(xs: &[f64]) -> Option<f64> {
    let m = mean(xs)?;
    if xs.len() < 2 {
        return Some(0.0);
    }
    let ss: f64 = xs.iter().map(|x| (x - m) * (x - m)).sum();
    Some((ss / (xs.len() - 1) as f64).sqrt())
}

/// Standard error of the mean: `std_dev / sqrt(n)`.
pub fn std_err(xs: &[f64]) -> Option<f64> {
    Some(std_dev(xs)? / (xs.len() as f64).sqrt())
}

/// 1-based index of the first successful episode.
pub fn first_success(successes: &[bool]) -> Option<usize> {
    successes.iter().position(|&s| s).map(|i| i + 1)
}

/// Fraction of sessions whose first success is at or before episode `e`
/// (docs/reference.md "Evaluation protocol").
pub fn success_rate_up_to(first_successes: &[Option<usize>], e: usize) -> f64 {
    if first_successes.is_empty() {
        return 0.0;
    }
    let hits = first_successes
        .iter()
        .filter(|f| f.is_some_and(|f| f <= e))
        .count();
    hits as f64 / first_successes.len() as f64
}

/// Result of a two-sided Mann–Whitney U test.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MannWhitney {
    /// U statistic of the first sample.
    pub u: f64,
    /// Two-sided p-value (normal approximation with tie and continuity correction).
    pub p_value: f64,
}

/// Two-sided Mann–Whitney U test of `a` against `b`.
///
/// Uses the normal approximation with tie correction and a continuity correction of 0.5,
/// which is accurate for the sample sizes of the protocol (tens of sessions per row). When
/// every value is tied the test has no information and the p-value is 1.
pub fn mann_whitney_u(a: &[f64], b: &[f64]) -> Option<MannWhitney> {
    let (n1, n2) = (a.len(), b.len());
    if n1 == 0 || n2 == 0 {
        return None;
    }
    let mut all: Vec<(f64, usize)> = a
        .iter()
        .map(|&x| (x, 0))
        .chain(b.iter().map(|&x| (x, 1)))
        .collect();
    all.sort_by(|x, y| x.0.total_cmp(&y.0));
    let n = all.len();
    let mut rank_sum_a = 0.0;
    let mut tie_term = 0.0;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && all[j + 1].0 == all[i].0 {
            j += 1;
        }
        // Ranks i+1..=j+1 share their average.
        let avg = (i + j + 2) as f64 / 2.0;
        let t = (j - i + 1) as f64;
        tie_term += t * t * t - t;
        for item in &all[i..=j] {
            if item.1 == 0 {
                rank_sum_a += avg;
            }
        }
        i = j + 1;
    }
    let (n1f, n2f, nf) = (n1 as f64, n2 as f64, n as f64);
    let u = rank_sum_a - n1f * (n1f + 1.0) / 2.0;
    let mean_u = n1f * n2f / 2.0;
    let var_u = n1f * n2f / 12.0 * ((nf + 1.0) - tie_term / (nf * (nf - 1.0)));
    if var_u <= 0.0 {
        return Some(MannWhitney { u, p_value: 1.0 });
    }
    let z = ((u - mean_u).abs() - 0.5).max(0.0) / var_u.sqrt();
    let p_value = (2.0 * normal_sf(z)).min(1.0);
    Some(MannWhitney { u, p_value })
}

/// Survival function of the standard normal, `P(Z > z)`.
pub fn normal_sf(z: f64) -> f64 {
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// Survival function of the χ² distribution with one degree of freedom, `P(X > x)`.
pub fn chi2_1_sf(x: f64) -> f64 {
    if x <= 0.0 {
        1.0
    } else {
        erfc((x / 2.0).sqrt())
    }
}

/// Complementary error function to about 1e-15 relative error (checked against
/// `scipy.special.erfc`): below 2.5 as `1 − erf` from the all-positive Maclaurin series
/// `erf x = 2/√π · e^{−x²} Σ 2ⁿ x^{2n+1} / (1·3···(2n+1))` (no cancellation), from 2.5 on the
/// continued fraction `erfc x = e^{−x²}/√π · 1/(x + ½/(x + 1/(x + 3/2/(x + …))))` evaluated
/// by the modified Lentz method. (The previous Numerical Recipes `erfcc` was good to only
/// 1.2e-7, too coarse to match scipy's p-values digit for digit.)
fn erfc(x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    let inv_sqrt_pi = 1.0 / std::f64::consts::PI.sqrt();
    if x < 2.5 {
        let x2 = x * x;
        let mut term = x;
        let mut sum = x;
        let mut n = 0.0;
        while term > sum * 1e-17 {
            term *= 2.0 * x2 / (2.0 * n + 3.0);
            sum += term;
            n += 1.0;
        }
        return 1.0 - 2.0 * inv_sqrt_pi * (-x2).exp() * sum;
    }
    if x > 27.3 {
        return 0.0; // below the smallest subnormal
    }
    // f = b0 + a1/(b1 + a2/(b2 + …)), a_n = n/2, b_n = x.
    let tiny = 1e-300;
    let mut f = x;
    let mut c = x;
    let mut d = 0.0;
    for n in 1..500 {
        let a = n as f64 / 2.0;
        d = x + a * d;
        d = if d.abs() < tiny { tiny } else { d };
        c = x + a / c;
        c = if c.abs() < tiny { tiny } else { c };
        d = 1.0 / d;
        let delta = c * d;
        f *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    (-x * x).exp() * inv_sqrt_pi / f
}

/// The paper's "first success" statistic and what it leaves out.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FirstSuccess {
    pub sessions: usize,
    /// Sessions with a success (the sample the mean is over).
    pub succeeded: usize,
    /// Sessions without one (left out of the mean).
    pub never: usize,
    /// Mean first-success episode over the sessions that succeeded.
    pub mean: Option<f64>,
    /// Sample standard deviation (n − 1) over the same sessions.
    pub sd: Option<f64>,
    /// Standard error of the mean, `sd / √succeeded` — the paper's "±" in Tables I–II.
    pub se: Option<f64>,
}

/// Mean ± standard error (and sample s.d.) of the first success over the sessions that
/// succeeded, and how many never did (docs/reference.md "Evaluation protocol", the
/// paper's Tables I–II).
pub fn first_success_summary(first_successes: &[Option<usize>]) -> FirstSuccess {
    let succeeded: Vec<f64> = first_successes
        .iter()
        .flatten()
        .map(|&f| f as f64)
        .collect();
    FirstSuccess {
        sessions: first_successes.len(),
        succeeded: succeeded.len(),
        never: first_successes.len() - succeeded.len(),
        mean: mean(&succeeded),
        sd: std_dev(&succeeded),
        se: std_err(&succeeded),
    }
}

/// Result of a two-sided Wilcoxon signed-rank test of paired samples `x`, `y`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Wilcoxon {
    /// `min(W⁺, W⁻)`: scipy's two-sided `statistic`.
    pub statistic: f64,
    /// Rank sum of the pairs with `x > y` (x later) and with `x < y` (x earlier).
    pub w_plus: f64,
    pub w_minus: f64,
    /// `(W⁺ − n(n+1)/4) / σ` (sign: positive when x tends to be larger).
    pub z: f64,
    pub p_value: f64,
    /// Pairs with a non-zero difference (the n of the test) and with a zero one (dropped).
    pub nonzero: usize,
    pub zeros: usize,
    /// Whether x tends to be smaller (earlier) than y: `W⁻ > W⁺`; `None` when they are equal.
    pub earlier: Option<bool>,
}

/// The test on two paired samples (the unit tests' entry point).
#[cfg(test)]
pub fn wilcoxon_signed_rank(x: &[f64], y: &[f64]) -> Option<Wilcoxon> {
    if x.len() != y.len() || x.is_empty() {
        return None;
    }
    let d: Vec<f64> = x.iter().zip(y).map(|(a, b)| a - b).collect();
    Some(wilcoxon_of_differences(&d))
}

/// The paired Wilcoxon signed-rank test on the differences `x[i] − y[i]`, computed exactly
/// by the caller (so equal magnitudes tie bit for bit).
///
/// Matches `scipy.stats.wilcoxon(x, y, zero_method="wilcox", correction=False,
/// method="approx")` (scipy ≥ 1.9; "approx" is the older name of "asymptotic"): zero
/// differences are dropped (Wilcoxon's rule), the absolute differences that remain get
/// average ranks, and the normal approximation uses the tie-corrected variance
/// `(n(n+1)(2n+1) − ½ Σ (t³ − t)) / 24` without a continuity correction. The exact null
/// distribution does not hold with ties, and censored first successes tie heavily, so the
/// approximation is the honest choice at our n (tens to hundreds of pairs).
///
/// Why "wilcox" and not "pratt" or "zsplit": a zero difference here is a pair that
/// succeeded at the same episode or where both sessions never succeeded; it carries no
/// evidence of which way the methods differ. Pratt's rule ranks the zeros and then drops
/// their ranks, so the test's answer about the non-zero pairs would move with the number of
/// "both never" pairs; zsplit splits the zeros' ranks between the sides, which pulls the
/// statistic towards the middle by an amount set by the same count. Dropping them keeps the
/// test about the pairs that differ, and the count of zeros is reported beside it. When no
/// pair differs there is no evidence either way and the p-value is 1 (scipy: NaN).
pub fn wilcoxon_of_differences(d: &[f64]) -> Wilcoxon {
    let zeros = d.iter().filter(|&&v| v == 0.0).count();
    let mut nz: Vec<f64> = d.iter().copied().filter(|&v| v != 0.0).collect();
    nz.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    let n = nz.len();
    let (mut w_plus, mut w_minus, mut tie_term) = (0.0, 0.0, 0.0);
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && nz[j + 1].abs() == nz[i].abs() {
            j += 1;
        }
        let avg = (i + j + 2) as f64 / 2.0;
        let t = (j - i + 1) as f64;
        tie_term += t * t * t - t;
        for &v in &nz[i..=j] {
            if v > 0.0 {
                w_plus += avg;
            } else {
                w_minus += avg;
            }
        }
        i = j + 1;
    }
    let nf = n as f64;
    let mean_w = nf * (nf + 1.0) / 4.0;
    let var = (nf * (nf + 1.0) * (2.0 * nf + 1.0) - tie_term / 2.0) / 24.0;
    let (z, p_value) = if var > 0.0 {
        let z = (w_plus - mean_w) / var.sqrt();
        (z, (2.0 * normal_sf(z.abs())).min(1.0))
    } else {
        (0.0, 1.0)
    };
    Wilcoxon {
        statistic: w_plus.min(w_minus),
        w_plus,
        w_minus,
        z,
        p_value,
        nonzero: n,
        zeros,
        earlier: (w_plus != w_minus).then_some(w_minus > w_plus),
    }
}

/// One time to event under right censoring: the event (first success) at `time`, or, with
/// `event == false`, none up to and including `time`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeToEvent {
    pub time: f64,
    pub event: bool,
}

/// A session's time to first success: its first-success episode, or censored after the
/// last episode `episodes` when it never succeeded.
pub fn time_to_first_success(first_success: Option<usize>, episodes: usize) -> TimeToEvent {
    match first_success {
        Some(f) => TimeToEvent {
            time: f as f64,
            event: true,
        },
        None => TimeToEvent {
            time: episodes as f64,
            event: false,
        },
    }
}

/// Distinct event times of `obs` in increasing order with, at each, the number at risk
/// (time ≥ t: a censoring at t is still at risk at t) and the number of events.
fn risk_table(obs: &[TimeToEvent]) -> Vec<(f64, usize, usize)> {
    let mut times: Vec<f64> = obs.iter().filter(|o| o.event).map(|o| o.time).collect();
    times.sort_by(f64::total_cmp);
    times.dedup();
    times
        .into_iter()
        .map(|t| {
            let at_risk = obs.iter().filter(|o| o.time >= t).count();
            let events = obs.iter().filter(|o| o.event && o.time == t).count();
            (t, at_risk, events)
        })
        .collect()
}

/// Kaplan–Meier estimate of `P(T ≤ t)` (the fraction that has had its event by `t`, here:
/// succeeded by episode t) at each `t` of `at`: `1 − Π_{t_i ≤ t} (1 − d_i / n_i)` over the
/// distinct event times `t_i` with `d_i` events and `n_i` at risk. Without censoring before
/// the last time, this is the empirical fraction ([`success_rate_up_to`]). Empty `obs`: 0.
/// Matches `scipy.stats.ecdf(CensoredData(...)).cdf.evaluate(t)`.
pub fn kaplan_meier_cdf(obs: &[TimeToEvent], at: &[f64]) -> Vec<f64> {
    let table = risk_table(obs);
    at.iter()
        .map(|&t| {
            let survival: f64 = table
                .iter()
                .take_while(|(ti, _, _)| *ti <= t)
                .map(|&(_, n, d)| 1.0 - d as f64 / n as f64)
                .product();
            if obs.is_empty() { 0.0 } else { 1.0 - survival }
        })
        .collect()
}

/// Success by episode e = 1..=episodes (Kaplan–Meier, a never-succeeded session censored
/// after the last episode).
pub fn success_curve(first_successes: &[Option<usize>], episodes: usize) -> Vec<f64> {
    let obs: Vec<TimeToEvent> = first_successes
        .iter()
        .map(|&f| time_to_first_success(f, episodes))
        .collect();
    let at: Vec<f64> = (1..=episodes).map(|e| e as f64).collect();
    kaplan_meier_cdf(&obs, &at)
}

/// Result of a two-sided two-sample log-rank test.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LogRank {
    /// `(O − E) / √V` for the first sample: scipy's `statistic` (positive: more events in
    /// the first sample than expected under equal hazards, i.e. earlier successes).
    pub z: f64,
    /// `z²`, χ² with one degree of freedom.
    pub chi2: f64,
    pub p_value: f64,
    /// Events observed in the first sample and expected there under the null.
    pub observed: f64,
    pub expected: f64,
    /// Whether the first sample's events come earlier (`O > E`); `None` when equal.
    pub earlier: Option<bool>,
}

/// Two-sided log-rank (Mantel–Cox) test of `a` against `b` under right censoring.
///
/// At every distinct event time of the pooled sample with `n` at risk (`n_a` of them in
/// `a`) and `d` events, `E += n_a d / n` and `V += n_a n_b d (n − d) / (n² (n − 1))`
/// (hypergeometric variance; times with a single subject at risk add none); `z = (O_a −
/// E) / √V`, `p = P(χ²₁ > z²)`. Matches `scipy.stats.logrank(x=CensoredData(...),
/// y=CensoredData(...), alternative="two-sided")` (scipy ≥ 1.11). Unlike a rank test on
/// first successes with "never" coded as N + 1, it treats a session that never succeeded
/// as what it is — no success observed up to N — rather than as a success at N + 1.
/// Without any variance (no events, or all at one subject at risk) the p-value is 1
/// (scipy: NaN). `None` when either sample is empty.
pub fn logrank(a: &[TimeToEvent], b: &[TimeToEvent]) -> Option<LogRank> {
    if a.is_empty() || b.is_empty() {
        return None;
    }
    let pooled: Vec<TimeToEvent> = a.iter().chain(b).copied().collect();
    let observed = a.iter().filter(|o| o.event).count() as f64;
    let (mut expected, mut var) = (0.0, 0.0);
    for (t, n, d) in risk_table(&pooled) {
        let n_a = a.iter().filter(|o| o.time >= t).count() as f64;
        let (n, d) = (n as f64, d as f64);
        expected += n_a * d / n;
        if n > 1.0 {
            var += n_a * (n - n_a) * d * (n - d) / (n * n * (n - 1.0));
        }
    }
    let (z, p_value) = if var > 0.0 {
        let z = (observed - expected) / var.sqrt();
        (z, chi2_1_sf(z * z))
    } else {
        (0.0, 1.0)
    };
    Some(LogRank {
        z,
        chi2: z * z,
        p_value,
        observed,
        expected,
        earlier: (observed != expected).then_some(observed > expected),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_statistics() {
        let xs = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0];
        assert_eq!(mean(&xs), Some(5.0));
        let sd = std_dev(&xs).unwrap();
        assert!((sd - 2.138_089_935).abs() < 1e-9, "{sd}");
        assert!((std_err(&xs).unwrap() - sd / 8f64.sqrt()).abs() < 1e-12);
        assert_eq!(mean(&[]), None);
    }

    #[test]
    fn first_success_and_rates() {
        assert_eq!(first_success(&[false, false, true, true]), Some(3));
        assert_eq!(first_success(&[false; 4]), None);
        let fs = [Some(3), Some(7), None, Some(12), Some(5)];
        assert_eq!(success_rate_up_to(&fs, 5), 0.4);
        assert_eq!(success_rate_up_to(&fs, 10), 0.6);
        assert_eq!(success_rate_up_to(&fs, 20), 0.8);
    }

    #[test]
    fn mann_whitney_matches_scipy() {
        // Reference values from scipy 1.x: mannwhitneyu(a, b, alternative="two-sided",
        // method="asymptotic", use_continuity=True).
        let cases: [(&[f64], &[f64], f64, f64); 3] = [
            (
                &[1.0, 2.0, 3.0, 4.0, 5.0],
                &[4.0, 6.0, 7.0, 8.0, 9.0, 10.0],
                1.5,
                0.017_365_464,
            ),
            (
                &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
                &[20.0, 21.0, 22.0, 23.0, 24.0, 25.0, 26.0, 27.0, 28.0, 29.0],
                0.0,
                0.000_182_671_79,
            ),
            (
                &[5.0, 7.0, 7.0, 21.0, 3.0, 9.0, 21.0, 4.0],
                &[8.0, 12.0, 21.0, 21.0, 15.0, 9.0, 11.0, 21.0, 6.0],
                19.5,
                0.118_574_615,
            ),
        ];
        for (a, b, u, p) in cases {
            let r = mann_whitney_u(a, b).unwrap();
            assert_eq!(r.u, u);
            assert!((r.p_value - p).abs() < 1e-6, "p {} vs scipy {p}", r.p_value);
            // Swapping the samples keeps the two-sided p-value.
            let swapped = mann_whitney_u(b, a).unwrap();
            assert!((swapped.p_value - r.p_value).abs() < 1e-12);
        }
        // Identical samples carry no evidence.
        let r = mann_whitney_u(&[3.0; 4], &[3.0; 5]).unwrap();
        assert_eq!(r.p_value, 1.0);
    }

    /// `got` is within `rel` (relative) of `want`.
    #[track_caller]
    fn assert_close(got: f64, want: f64, rel: f64) {
        assert!(
            (got - want).abs() <= rel * want.abs().max(1e-300),
            "{got} is not within {rel:e} of {want}"
        );
    }

    #[test]
    fn erfc_matches_scipy() {
        // scipy 1.17.1: scipy.special.erfc(x).
        let cases = [
            (0.0, 1.0),
            (0.3, 0.671_373_240_540_872_6),
            (1.0, 0.157_299_207_050_285_16),
            (2.0, 0.004_677_734_981_047_266),
            (2.49, 0.000_429_287_867_733_913_03),
            (2.5, 0.000_406_952_017_444_958_86),
            (3.0, 2.209_049_699_858_544_5e-5),
            (5.0, 1.537_459_794_428_034_7e-12),
            (10.0, 2.088_487_583_762_544_6e-45),
            (-1.5, 1.966_105_146_475_310_8),
        ];
        for (x, want) in cases {
            assert_close(erfc(x), want, 1e-13);
        }
        assert_eq!(erfc(40.0), 0.0);
        // scipy.stats.chi2.sf(3.2, 1), scipy.stats.norm.sf(1.7).
        assert_close(chi2_1_sf(3.2), 0.073_638_270_120_302_58, 1e-13);
        assert_close(normal_sf(1.7), 0.044_565_462_758_543_04, 1e-13);
    }

    #[test]
    fn first_success_summary_is_mean_and_se_over_successes() {
        // numpy/scipy over the successes [3, 7, 12, 5]: np.mean → 6.75,
        // np.std(F, ddof=1) → 3.8622100754188224, scipy.stats.sem(F) → 1.9311050377094112.
        let s = first_success_summary(&[Some(3), Some(7), None, Some(12), Some(5), None]);
        assert_eq!((s.sessions, s.succeeded, s.never), (6, 4, 2));
        assert_eq!(s.mean, Some(6.75));
        assert_close(s.sd.unwrap(), 3.862_210_075_418_822_4, 1e-14);
        assert_close(s.se.unwrap(), 1.931_105_037_709_411_2, 1e-14);
        let none = first_success_summary(&[None, None]);
        assert_eq!((none.never, none.mean, none.se), (2, None, None));
    }

    #[test]
    fn wilcoxon_matches_scipy() {
        // scipy 1.17.1: r = scipy.stats.wilcoxon(x, y, zero_method="wilcox",
        // correction=False, method="approx"); (r.statistic, r.pvalue, r.zstatistic).
        // 1: no ties, no zeros.
        let x = [1.83, 0.50, 1.62, 2.48, 1.68, 1.88, 1.55, 3.06, 1.30];
        let y = [0.878, 0.647, 0.598, 2.05, 1.06, 1.29, 1.06, 3.13, 1.29];
        // 2: first successes with never = 21 (N = 20): 7 zero pairs, tied |differences|.
        let fx = [
            3., 21., 5., 7., 21., 2., 9., 12., 21., 4., 6., 8., 21., 5., 3., 10., 21., 7., 2., 15.,
        ];
        let fy = [
            8., 21., 5., 11., 14., 9., 9., 21., 21., 10., 3., 12., 21., 7., 8., 6., 21., 13., 9.,
            15.,
        ];
        // 3: fractional differences (means over source sets) against 0: ties of 1/3, zeros.
        let d = [
            1.0 / 3.0,
            -1.0 / 3.0,
            2.0 / 3.0,
            1.0,
            -1.0,
            0.0,
            0.5,
            -0.5,
            4.0 / 3.0,
            1.0 / 3.0,
            2.0,
            -2.0 / 3.0,
            1.0 / 3.0,
            0.0,
            3.5,
        ];
        let zeros = [0.0; 15];
        // (x, y, statistic, p, |z|, non-zero pairs)
        type Case<'a> = (&'a [f64], &'a [f64], f64, f64, f64, usize);
        let cases: [Case<'_>; 3] = [
            (
                &x,
                &y,
                5.0,
                0.038_151_710_173_415_135,
                2.073_221_072_156_823,
                9,
            ),
            (
                &fx,
                &fy,
                17.0,
                0.045_733_036_857_642_55,
                1.997_848_966_113_427_5,
                13,
            ),
            (
                &d,
                &zeros,
                25.0,
                0.150_327_639_065_173_3,
                1.438_375_151_663_528,
                13,
            ),
        ];
        for (x, y, stat, p, z, nonzero) in cases {
            let r = wilcoxon_signed_rank(x, y).unwrap();
            assert_eq!(r.statistic, stat);
            assert_close(r.p_value, p, 1e-12);
            assert_close(r.z.abs(), z, 1e-12);
            assert_eq!((r.nonzero, r.zeros), (nonzero, x.len() - nonzero));
            assert_eq!(r.w_plus + r.w_minus, (nonzero * (nonzero + 1)) as f64 / 2.0);
            // Swapping the samples: the same p, the other direction.
            let s = wilcoxon_signed_rank(y, x).unwrap();
            assert_close(s.p_value, r.p_value, 1e-14);
            assert_eq!(s.earlier, r.earlier.map(|e| !e));
        }
        // fx succeeds earlier than fy; x lies above y.
        assert_eq!(wilcoxon_signed_rank(&fx, &fy).unwrap().earlier, Some(true));
        assert_eq!(wilcoxon_signed_rank(&x, &y).unwrap().earlier, Some(false));
        // No pair differs: no evidence.
        let r = wilcoxon_signed_rank(&[21.0, 4.0], &[21.0, 4.0]).unwrap();
        assert_eq!(
            (r.p_value, r.nonzero, r.zeros, r.earlier),
            (1.0, 0, 2, None)
        );
        assert!(wilcoxon_signed_rank(&[1.0], &[1.0, 2.0]).is_none());
    }

    fn obs(events: &[f64], censored: &[f64]) -> Vec<TimeToEvent> {
        let ev = events.iter().map(|&time| TimeToEvent { time, event: true });
        let ce = censored
            .iter()
            .map(|&time| TimeToEvent { time, event: false });
        ev.chain(ce).collect()
    }

    #[test]
    fn logrank_matches_scipy() {
        // scipy 1.17.1: r = scipy.stats.logrank(x=CensoredData(uncensored=xu, right=xc),
        // y=CensoredData(uncensored=yu, right=yc), alternative="two-sided");
        // (r.statistic, r.pvalue).
        // 1: the first successes of `wilcoxon_matches_scipy` case 2, never censored at 20.
        let fx: [Option<usize>; 20] = [
            3, 0, 5, 7, 0, 2, 9, 12, 0, 4, 6, 8, 0, 5, 3, 10, 0, 7, 2, 15,
        ]
        .map(|f| (f > 0).then_some(f));
        let fy: [Option<usize>; 20] = [
            8, 0, 5, 11, 14, 9, 9, 0, 0, 10, 3, 12, 0, 7, 8, 6, 0, 13, 9, 15,
        ]
        .map(|f| (f > 0).then_some(f));
        let a: Vec<TimeToEvent> = fx.iter().map(|&f| time_to_first_success(f, 20)).collect();
        let b: Vec<TimeToEvent> = fy.iter().map(|&f| time_to_first_success(f, 20)).collect();
        let r = logrank(&a, &b).unwrap();
        assert_close(r.z, 0.755_460_789_391_879_9, 1e-12);
        assert_close(r.p_value, 0.449_972_550_662_805_95, 1e-12);
        assert_close(r.chi2, r.z * r.z, 1e-15);
        assert_eq!((r.observed, r.earlier), (15.0, Some(true)));
        // 2: censoring before the end, and tied with events (xu = [1,3,3,6,8,9,12],
        // xc = [3,5,9,15], yu = [2,4,6,6,10,13,14,18], yc = [6,11,20]).
        let a = obs(&[1., 3., 3., 6., 8., 9., 12.], &[3., 5., 9., 15.]);
        let b = obs(&[2., 4., 6., 6., 10., 13., 14., 18.], &[6., 11., 20.]);
        let r = logrank(&a, &b).unwrap();
        assert_close(r.z, 0.868_808_412_124_390_2, 1e-12);
        assert_close(r.p_value, 0.384_951_931_209_690_2, 1e-12);
        let s = logrank(&b, &a).unwrap();
        assert_close(s.z, -r.z, 1e-12);
        assert_close(s.p_value, r.p_value, 1e-12);
        assert_eq!(s.earlier, Some(false));
        // Nothing ever happens: no evidence.
        let none = obs(&[], &[20.0, 20.0]);
        assert_eq!(logrank(&none, &none).unwrap().p_value, 1.0);
        assert!(logrank(&[], &none).is_none());
    }

    #[test]
    fn kaplan_meier_matches_scipy_and_the_empirical_rate() {
        // scipy 1.17.1: scipy.stats.ecdf(CensoredData(uncensored=[1,3,3,6,8,9,12],
        // right=[3,5,9,15])).cdf.evaluate([0,1,2,3,4,5,6,8,9,10,12,15,20]).
        let sample = obs(&[1., 3., 3., 6., 8., 9., 12.], &[3., 5., 9., 15.]);
        let at = [0., 1., 2., 3., 4., 5., 6., 8., 9., 10., 12., 15., 20.];
        let want = [
            0.0,
            0.090_909_090_909_090_94,
            0.090_909_090_909_090_94,
            0.272_727_272_727_272_7,
            0.272_727_272_727_272_7,
            0.272_727_272_727_272_7,
            0.393_939_393_939_393_9,
            0.515_151_515_151_515_1,
            0.636_363_636_363_636_4,
            0.636_363_636_363_636_4,
            0.818_181_818_181_818_1,
            0.818_181_818_181_818_1,
            0.818_181_818_181_818_1,
        ];
        for (got, want) in kaplan_meier_cdf(&sample, &at).iter().zip(want) {
            assert!((got - want).abs() < 1e-14, "{got} vs {want}");
        }
        // Censored only after the last episode, it is the empirical success rate up to e.
        let fs = [
            Some(3),
            Some(7),
            None,
            Some(12),
            Some(5),
            Some(3),
            None,
            Some(20),
        ];
        let curve = success_curve(&fs, 20);
        assert_eq!(curve.len(), 20);
        for (e, c) in (1..=20).zip(&curve) {
            assert!((c - success_rate_up_to(&fs, e)).abs() < 1e-14, "e = {e}");
        }
        assert!(success_curve(&[], 5).iter().all(|&c| c == 0.0));
    }
}
