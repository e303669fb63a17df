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
