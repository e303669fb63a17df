//! Statistics of the evaluation protocol (SPEC §5): first success, success rate up to e,
//! mean ± standard deviation / standard error, and the Mann–Whitney U test.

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

/// Fraction of sessions whose first success is at or before episode `e` (SPEC §5).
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
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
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
fn normal_sf(z: f64) -> f64 {
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// Complementary error function (W. J. Cody's rational Chebyshev approximation as in
/// Numerical Recipes `erfcc`, relative error below 1.2e-7 everywhere).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    if x >= 0.0 { r } else { 2.0 - r }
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

    #[test]
    fn erfc_reference_values() {
        assert!((erfc(0.0) - 1.0).abs() < 1e-7);
        assert!((erfc(1.0) - 0.157_299_207).abs() < 1e-7);
        assert!((erfc(-1.0) - 1.842_700_793).abs() < 1e-7);
        assert!((erfc(3.0) - 2.209_049_7e-5).abs() < 1e-9);
    }
}
