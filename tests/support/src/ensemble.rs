//! Ensembles for tests: random but valid parameters, and the small training configuration
//! the model tests learn with.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_models::ensemble::EnsembleConfig;
use transam_models::params::{BatchNormParams, DenseParams, EnsembleParams, MlpParams, Normalizer};

/// Random but valid parameters of `members` MLPs `d + a → hidden… → d`, deterministic in
/// `seed`: weights in ±0.5, biases in ±0.1, batch-norm scales, shifts and running
/// statistics around their neutral values with positive variances, and normalizers with
/// positive standard deviations — every value away from its default, so a format test
/// sees each tensor's bytes.
pub fn random_ensemble(
    seed: u64,
    d: usize,
    a: usize,
    hidden: &[usize],
    members: usize,
) -> EnsembleParams {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut vec = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    let mut widths = vec![d + a];
    widths.extend_from_slice(hidden);
    widths.push(d);
    let members = (0..members)
        .map(|_| MlpParams {
            layers: widths
                .windows(2)
                .map(|w| DenseParams {
                    inputs: w[0],
                    outputs: w[1],
                    weight: vec(w[0] * w[1], -0.5, 0.5),
                    bias: vec(w[1], -0.1, 0.1),
                })
                .collect(),
            norms: hidden
                .iter()
                .map(|&h| BatchNormParams {
                    gamma: vec(h, 0.5, 1.5),
                    beta: vec(h, -0.2, 0.2),
                    running_mean: vec(h, -0.3, 0.3),
                    running_var: vec(h, 0.5, 2.0),
                    eps: 1e-5,
                })
                .collect(),
        })
        .collect();
    EnsembleParams {
        state_dim: d,
        action_dim: a,
        members,
        input_norm: Normalizer {
            mean: vec(d + a, -1.0, 1.0),
            std: vec(d + a, 0.5, 2.0),
        },
        target_norm: Normalizer {
            mean: vec(d, -0.1, 0.1),
            std: vec(d, 0.05, 0.5),
        },
    }
}

/// Three bootstrapped members of two hidden layers of 32, learning rate 3·10⁻³, batches
/// of 32: large enough to learn the tests' 2-D systems in tens of epochs, small enough to
/// do it in well under a second.
pub fn small_config() -> EnsembleConfig {
    EnsembleConfig {
        members: 3,
        hidden: vec![32, 32],
        lr: 3e-3,
        batch_size: 32,
        bootstrap: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_follow_the_arguments_and_the_seed_decides_the_values() {
        let p = random_ensemble(1, 4, 2, &[8, 5], 3);
        assert_eq!((p.state_dim, p.action_dim, p.members.len()), (4, 2, 3));
        let widths: Vec<_> = p.members[0]
            .layers
            .iter()
            .map(|l| (l.inputs, l.outputs))
            .collect();
        assert_eq!(widths, vec![(6, 8), (8, 5), (5, 4)]);
        assert_eq!(p.members[0].norms.len(), 2);
        assert!(p.input_norm.std.iter().all(|&s| s > 0.0));
        assert_eq!(p, random_ensemble(1, 4, 2, &[8, 5], 3));
        assert_ne!(p, random_ensemble(2, 4, 2, &[8, 5], 3));
    }
}
