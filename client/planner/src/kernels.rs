//! The planner's small numeric kernels.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// A standard normal truncated to (−2, 2), by rejection (accepts ≈ 95.4 % of draws).
pub(crate) fn truncated_standard_normal(rng: &mut ChaCha8Rng) -> f32 {
    loop {
        let z: f32 = rng.sample(StandardNormal);
        if z.abs() < 2.0 {
            return z;
        }
    }
}

/// Fills `dst` with repetitions of `pattern` (`dst` at least as long), doubling the
/// filled prefix with each copy instead of one copy per repetition.
pub(crate) fn fill_tiled(dst: &mut [f32], pattern: &[f32]) {
    let first = pattern.len().min(dst.len());
    dst[..first].copy_from_slice(&pattern[..first]);
    // The filled prefix is a whole number of patterns, so copying it on continues the tiling.
    let mut filled = first;
    while filled > 0 && filled < dst.len() {
        let take = filled.min(dst.len() - filled);
        dst.copy_within(..take, filled);
        filled += take;
    }
}

/// Gaussian noise whose power spectrum over a series of `len` steps falls as 1/f^β
/// (Timmer & König 1995), as mbrl-lib's `powerlaw_psd_gaussian` makes it for iCEM: random
/// Fourier coefficients scaled by f^(−β/2) (the zero frequency scaled as the lowest
/// non-zero one), transformed back and divided by the series' theoretical deviation.
/// The horizon is a few steps, so the inverse transform is a small table-driven real DFT
/// (`len × (len/2 + 1)` products per series) rather than an FFT.
#[derive(Debug, Clone)]
pub(crate) struct ColoredNoise {
    len: usize,
    /// Weight of standard-normal draw k in output t, row t: the real parts of the
    /// frequencies, then the imaginary parts that the transform does not drop.
    basis: Vec<f32>,
    /// Draws per series (the basis' row length).
    draws: usize,
    /// The draws of one series.
    z: Vec<f32>,
}

impl ColoredNoise {
    pub(crate) fn new(len: usize, exponent: f32) -> Self {
        if len < 2 {
            // One step has no spectrum: a plain standard normal.
            return ColoredNoise {
                len,
                basis: vec![1.0; len],
                draws: len,
                z: vec![0.0; len],
            };
        }
        let n = len as f64;
        let freqs = len / 2 + 1;
        let beta = f64::from(exponent);
        // f_k = k / len; the cut-off 1 / len replaces f_0.
        let scale: Vec<f64> = (0..freqs)
            .map(|k| (k.max(1) as f64 / n).powf(-beta / 2.0))
            .collect();
        let even = len.is_multiple_of(2);
        // The theoretical deviation mbrl-lib divides by (f = ±0.5 counted once if even).
        let mut w2: f64 = scale[1..].iter().map(|s| s * s).sum();
        if even {
            let last = scale[freqs - 1];
            w2 -= 0.75 * last * last;
        }
        let sigma = 2.0 * w2.sqrt() / n;
        // The imaginary parts that survive: not of f = 0, not of f = 0.5 when len is even.
        let imag: Vec<usize> = (1..freqs).filter(|&k| !(even && k == freqs - 1)).collect();
        let draws = freqs + imag.len();
        let mut basis = Vec::with_capacity(len * draws);
        for t in 0..len {
            // irfft: y_t = (X_0 + Σ c_k (Re X_k cos θ − Im X_k sin θ)) / len, c_k = 2 except
            // at f = 0 and f = 0.5.
            let weight = |k: usize| {
                if k == 0 || (even && k == freqs - 1) {
                    1.0
                } else {
                    2.0
                }
            };
            let theta = |k: usize| 2.0 * std::f64::consts::PI * (k * t) as f64 / n;
            for (k, s) in scale.iter().enumerate() {
                basis.push((weight(k) * s * theta(k).cos() / (n * sigma)) as f32);
            }
            for &k in &imag {
                basis.push((-weight(k) * scale[k] * theta(k).sin() / (n * sigma)) as f32);
            }
        }
        ColoredNoise {
            len,
            basis,
            draws,
            z: vec![0.0; draws],
        }
    }

    /// One series into `out` (`len` values).
    pub(crate) fn fill(&mut self, rng: &mut ChaCha8Rng, out: &mut [f32]) {
        for z in &mut self.z {
            *z = rng.sample(StandardNormal);
        }
        for (y, row) in out[..self.len]
            .iter_mut()
            .zip(self.basis.chunks_exact(self.draws))
        {
            *y = row.iter().zip(&self.z).map(|(w, z)| w * z).sum();
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use rand::SeedableRng;

    /// Variance and lag-1 correlation over many series of `len` steps.
    fn moments(len: usize, exponent: f32) -> (f64, f64) {
        let mut noise = ColoredNoise::new(len, exponent);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut y = vec![0.0f32; len];
        let (mut var, mut lag1, runs) = (0.0f64, 0.0f64, 20_000);
        for _ in 0..runs {
            noise.fill(&mut rng, &mut y);
            var += y.iter().map(|v| f64::from(v * v)).sum::<f64>() / len as f64;
            lag1 += y.windows(2).map(|w| f64::from(w[0] * w[1])).sum::<f64>() / (len - 1) as f64;
        }
        (var / runs as f64, lag1 / var)
    }

    #[test]
    fn white_noise_is_uncorrelated_and_red_noise_is_smooth() {
        // Over 16 steps: β = 0 has (almost) no correlation between neighbours, β = 2 a
        // strong one, and both keep mbrl-lib's scale (its normalisation leaves out the
        // zero frequency: 30/29 for white noise over 16 steps).
        let (var0, corr0) = moments(16, 0.0);
        let (var2, corr2) = moments(16, 2.0);
        assert!((var0 - 30.0 / 29.0).abs() < 0.03, "white variance {var0}");
        assert!(corr0.abs() < 0.05, "white lag-1 correlation {corr0}");
        assert!(corr2 > 0.6, "red lag-1 correlation {corr2}");
        assert!(var2 > 0.9, "red variance {var2}");
    }

    #[test]
    fn the_transform_matches_mbrl_libs_scale_at_the_horizon_of_three() {
        // len 3: frequencies 0 and 1/3 with equal scale; y's variance is
        // (s0² + 4 s1²) / 9 over σ² = 4 s1² / 9, i.e. 1.25 whatever β.
        for beta in [0.0, 2.0, 5.0] {
            let (var, _) = moments(3, beta);
            assert!((var - 1.25).abs() < 0.03, "β {beta}: variance {var}");
        }
    }

    #[test]
    fn one_step_is_a_standard_normal() {
        let mut noise = ColoredNoise::new(1, 2.0);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut y = [0.0f32];
        let mut var = 0.0f64;
        for _ in 0..20_000 {
            noise.fill(&mut rng, &mut y);
            var += f64::from(y[0] * y[0]);
        }
        assert!((var / 20_000.0 - 1.0).abs() < 0.03, "{var}");
    }
}
