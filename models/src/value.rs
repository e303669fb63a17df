//! A learned function of the state alone, fitted to one target per state: the MBRL loop's
//! stop risk beyond the planner's horizon (its targets: 1 for a state that came at most a
//! few steps before a real safety stop, else 0), or any other value of what a state leads
//! to (docs/results/planner-pilots, "A learned term beyond the horizon", also tried the
//! Monte Carlo return per step left).
//!
//! It is fitted from scratch (a fresh network from a given seed), so it is a pure function
//! of its data and the seed: a caller that refits it on the same buffer needs nothing of it
//! checkpointed. Predictions are clamped to the range of the training targets.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::adam::AdamConfig;
use crate::ensemble::{fit_columns, shuffle};
use crate::error::ModelError;
use crate::linalg::ensure_len;
use crate::mlp::Mlp;
use crate::params::Normalizer;

/// How the value network is shaped and trained.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueConfig {
    /// Hidden layer widths (batch norm and ReLU between layers, as the dynamics models).
    pub hidden: Vec<usize>,
    /// Epochs over the whole buffer per fit.
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f32,
}

impl Default for ValueConfig {
    fn default() -> Self {
        ValueConfig {
            hidden: vec![64, 64],
            epochs: 50,
            batch_size: 32,
            lr: 1e-3,
        }
    }
}

/// A fitted state value (see the module documentation).
#[derive(Debug, Clone)]
pub struct StateValue {
    state_dim: usize,
    mlp: Mlp,
    input: Normalizer,
    target: Normalizer,
    /// The range of the training targets: predictions are clamped to it, so the value
    /// never promises more (or threatens worse) than some episode met — away from the data
    /// a network extrapolates freely, and a planner would chase that.
    range: (f32, f32),
    /// Normalised inputs of a prediction (rows × state_dim) and its outputs (rows).
    x: Vec<f32>,
    z: Vec<f32>,
}

impl StateValue {
    /// Fits a value to `targets` (one per row of `states`, row-major `rows × state_dim`)
    /// with a network initialised and shuffled from `seed`. The mean-squared error is
    /// taken on z-scored targets.
    pub fn fit(
        state_dim: usize,
        states: &[f32],
        targets: &[f32],
        config: &ValueConfig,
        seed: u64,
    ) -> Result<StateValue, ModelError> {
        if state_dim == 0 {
            return Err(ModelError::InvalidConfig {
                field: "value state_dim".into(),
                reason: "must be at least 1".into(),
            });
        }
        let rows = targets.len();
        if states.len() != rows * state_dim {
            return Err(ModelError::dim(
                "value training states length",
                states.len(),
                format!("{rows} targets × state_dim {state_dim}"),
                rows * state_dim,
            ));
        }
        if rows < 2 {
            return Err(ModelError::InvalidConfig {
                field: "value training rows".into(),
                reason: format!("need at least 2 rows, got {rows}"),
            });
        }
        if let Some(i) = states.iter().chain(targets).position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                what: "value training data".into(),
                index: i,
            });
        }
        if config.batch_size < 2 {
            return Err(ModelError::InvalidConfig {
                field: "value batch_size".into(),
                reason: format!(
                    "batch norm needs at least 2 rows, got {}",
                    config.batch_size
                ),
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut sizes = vec![state_dim];
        sizes.extend(&config.hidden);
        sizes.push(1);
        let adam = AdamConfig {
            lr: config.lr,
            ..AdamConfig::default()
        };
        let mlp = Mlp::new(&sizes, adam, &mut rng)?;
        let input = fit_columns(states.iter().copied(), state_dim, rows);
        let target = fit_columns(targets.iter().copied(), 1, rows);
        let range = targets
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &t| {
                (lo.min(t), hi.max(t))
            });
        let mut value = StateValue {
            state_dim,
            mlp,
            input,
            target,
            range,
            x: Vec::new(),
            z: Vec::new(),
        };
        let mut x = Vec::with_capacity(rows * state_dim);
        for row in states.chunks_exact(state_dim) {
            value.push_normalized(row, &mut x);
        }
        let z: Vec<f32> = targets
            .iter()
            .map(|&t| (t - value.target.mean[0]) / value.target.std[0])
            .collect();
        let mut order: Vec<u32> = (0..rows as u32).collect();
        let (mut xb, mut grad) = (Vec::new(), Vec::new());
        for epoch in 0..config.epochs {
            shuffle(&mut order, &mut rng);
            for chunk in order.chunks(config.batch_size) {
                // A trailing minibatch of one row cannot be batch-normalised.
                if chunk.len() < 2 {
                    continue;
                }
                let b = chunk.len();
                ensure_len(&mut xb, b * state_dim);
                for (dst, &r) in xb.chunks_exact_mut(state_dim).zip(chunk) {
                    let r = r as usize;
                    dst.copy_from_slice(&x[r * state_dim..(r + 1) * state_dim]);
                }
                let out = value.mlp.forward_train(&xb[..b * state_dim], b)?;
                ensure_len(&mut grad, b);
                let scale = 2.0 / b as f32;
                for ((g, &o), &r) in grad.iter_mut().zip(out).zip(chunk) {
                    *g = scale * (o - z[r as usize]);
                }
                value.mlp.backward(&grad[..b])?;
                if !value.mlp.adam_step() || !value.mlp.stats_finite() {
                    return Err(ModelError::NonFinite {
                        what: format!("value network after epoch {epoch}"),
                        index: epoch,
                    });
                }
            }
        }
        Ok(value)
    }

    fn push_normalized(&self, row: &[f32], into: &mut Vec<f32>) {
        into.extend(
            row.iter()
                .zip(&self.input.mean)
                .zip(&self.input.std)
                .map(|((&v, &m), &s)| (v - m) / s),
        );
    }

    /// State dimension the value was fitted for.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// The value of every row of `states` (row-major) into `out` (one per row), within the
    /// training targets' range.
    pub fn predict(&mut self, states: &[f32], out: &mut [f32]) -> Result<(), ModelError> {
        let rows = out.len();
        if states.len() != rows * self.state_dim {
            return Err(ModelError::dim(
                "value states length",
                states.len(),
                format!("{rows} outputs × state_dim {}", self.state_dim),
                rows * self.state_dim,
            ));
        }
        let mut x = std::mem::take(&mut self.x);
        x.clear();
        for row in states.chunks_exact(self.state_dim) {
            self.push_normalized(row, &mut x);
        }
        ensure_len(&mut self.z, rows);
        let result = self.mlp.forward_eval(&x, rows, &mut self.z[..rows]);
        self.x = x;
        result?;
        let (m, s) = (self.target.mean[0], self.target.std[0]);
        let (lo, hi) = self.range;
        for (o, &z) in out.iter_mut().zip(&self.z) {
            *o = (m + s * z).clamp(lo, hi);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Targets that depend on one coordinate only: the value must learn that coordinate
    /// and ignore the others.
    fn data(rows: usize) -> (Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut states = Vec::with_capacity(rows * 3);
        let mut targets = Vec::with_capacity(rows);
        for _ in 0..rows {
            let s: [f32; 3] = [
                rand::RngExt::random_range(&mut rng, -1.0..1.0),
                rand::RngExt::random_range(&mut rng, -1.0..1.0),
                rand::RngExt::random_range(&mut rng, -1.0..1.0),
            ];
            states.extend(s);
            // A cliff: states past 0.5 on the second coordinate lead to a costly end.
            targets.push(if s[1] > 0.5 { -10.0 } else { -1.0 });
        }
        (states, targets)
    }

    #[test]
    fn a_fitted_value_tells_the_states_that_lead_to_a_costly_end_from_the_rest() {
        let (states, targets) = data(400);
        let config = ValueConfig::default();
        let mut value = StateValue::fit(3, &states, &targets, &config, 1).unwrap();
        let probe = [
            0.0, 0.9, 0.0, 0.0, -0.5, 0.0, 0.7, 0.95, -0.3, -0.7, 0.0, 0.6,
        ];
        let mut out = [0.0f32; 4];
        value.predict(&probe, &mut out).unwrap();
        assert!(out[0] < -7.0 && out[2] < -7.0, "{out:?}");
        assert!(out[1] > -3.0 && out[3] > -3.0, "{out:?}");
        // The same data and seed give the same bits.
        let mut again = StateValue::fit(3, &states, &targets, &config, 1).unwrap();
        let mut out2 = [0.0f32; 4];
        again.predict(&probe, &mut out2).unwrap();
        assert_eq!(out, out2);
        // Far from the data the value stays within what the targets spanned.
        let far = [0.0, 50.0, 0.0, 0.0, -50.0, 0.0];
        let mut out = [0.0f32; 2];
        value.predict(&far, &mut out).unwrap();
        assert!(out.iter().all(|v| (-10.0..=-1.0).contains(v)), "{out:?}");
    }

    #[test]
    fn bad_training_data_and_wrong_lengths_are_refused_by_name() {
        let config = ValueConfig::default();
        let err = StateValue::fit(3, &[0.0; 5], &[0.0, 1.0], &config, 0).unwrap_err();
        assert!(err.to_string().contains("value training states"), "{err}");
        let err = StateValue::fit(1, &[0.0, f32::NAN], &[0.0, 1.0], &config, 0).unwrap_err();
        assert!(err.to_string().contains("value training data"), "{err}");
        let err = StateValue::fit(1, &[0.0], &[0.0], &config, 0).unwrap_err();
        assert!(err.to_string().contains("at least 2 rows"), "{err}");
        let (states, targets) = data(40);
        let mut value = StateValue::fit(3, &states, &targets, &config, 0).unwrap();
        let err = value.predict(&[0.0; 5], &mut [0.0; 2]).unwrap_err();
        assert!(err.to_string().contains("value states length"), "{err}");
    }
}
