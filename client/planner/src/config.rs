//! The planner's hyper-parameters ([`CemConfig`], its defaults and checks) and its errors.

use serde::{Deserialize, Serialize};
use thiserror::Error;
use transam_models::ModelError;

/// How predicted rollouts choose ensemble members (PETS §4.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Propagation {
    /// TS1: every row draws a fresh member at every horizon step.
    #[default]
    Ts1,
    /// TS∞: every row keeps one member for the whole horizon (drawn per CEM iteration).
    TsInf,
}

/// Hyper-parameters of the planner. The defaults are the paper's (horizon 3,
/// 300 samples, 100 elites) and mbrl-lib's for what the paper leaves open (5 iterations,
/// momentum 0.1, TS1 with 1 particle; docs/reference.md "Hyper-parameters").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CemConfig {
    /// Steps of the planned action sequence.
    pub horizon: usize,
    /// Sequences sampled per CEM iteration (population size).
    pub samples: usize,
    /// Best sequences that refit the distribution.
    pub elites: usize,
    /// CEM refits per `act`.
    pub iterations: usize,
    /// Momentum: weight of the old distribution in each refit, in `[0, 1)`.
    pub alpha: f32,
    /// Rollouts per sequence; the return is their mean.
    pub particles: usize,
    /// Member assignment of rollouts.
    pub propagation: Propagation,
    /// Seed of the sampling RNG.
    pub seed: u64,
}

impl Default for CemConfig {
    fn default() -> Self {
        CemConfig {
            horizon: 3,
            samples: 300,
            elites: 100,
            iterations: 5,
            alpha: 0.1,
            particles: 1,
            propagation: Propagation::Ts1,
            seed: 0,
        }
    }
}

impl CemConfig {
    /// Checks every field; the error names the first one out of range.
    pub fn validate(&self) -> Result<(), PlannerError> {
        for (field, value) in [
            ("horizon", self.horizon),
            ("samples", self.samples),
            ("elites", self.elites),
            ("iterations", self.iterations),
            ("particles", self.particles),
        ] {
            if value == 0 {
                return Err(PlannerError::config(field, "must be at least 1, got 0"));
            }
        }
        if self.elites > self.samples {
            return Err(PlannerError::config(
                "elites",
                format!(
                    "{} elites cannot be chosen from {} samples",
                    self.elites, self.samples
                ),
            ));
        }
        if self.particles > self.samples {
            // Legal arithmetic, but never a sensible plan: more model rollouts per sequence
            // than sequences, which almost certainly swapped the two numbers.
            return Err(PlannerError::config(
                "particles",
                format!(
                    "{} particles per sequence is more than the {} sequences sampled",
                    self.particles, self.samples
                ),
            ));
        }
        if !(self.alpha.is_finite() && (0.0..1.0).contains(&self.alpha)) {
            return Err(PlannerError::config(
                "alpha",
                format!(
                    "momentum must be in [0, 1), got {} (1 would never move)",
                    self.alpha
                ),
            ));
        }
        let rows = self.samples.checked_mul(self.particles);
        if rows.and_then(|r| r.checked_mul(self.horizon)).is_none()
            || rows.is_some_and(|r| r > u32::MAX as usize)
        {
            return Err(PlannerError::config(
                "samples",
                "samples × particles × horizon is too large",
            ));
        }
        Ok(())
    }
}

/// Why planning failed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PlannerError {
    /// A configuration value or an action bound is out of range.
    #[error("invalid planner {field}: {reason}")]
    InvalidConfig { field: String, reason: String },
    /// Sizes of the state, the model and the bounds disagree.
    #[error("dimension mismatch: {what} is {got} but {expected_from} is {expected}")]
    DimMismatch {
        what: String,
        got: usize,
        expected_from: String,
        expected: usize,
    },
    /// The current state holds a NaN or an infinity.
    #[error("non-finite value in the state at index {index}")]
    NonFiniteState { index: usize },
    /// Every sampled sequence predicted a non-finite state or reward.
    #[error(
        "all {samples} sampled action sequences gave non-finite predicted states or rewards \
         in CEM iteration {iteration}: the model or the reward function is diverging"
    )]
    NoFiniteReturn { iteration: usize, samples: usize },
    /// The termination predicate failed or charged a non-finite amount.
    #[error("termination predicate: {0}")]
    Termination(String),
    /// The dynamics model refused the batch.
    #[error("dynamics model: {0}")]
    Model(#[from] ModelError),
}

impl PlannerError {
    pub(crate) fn config(field: &str, reason: impl Into<String>) -> Self {
        PlannerError::InvalidConfig {
            field: field.to_string(),
            reason: reason.into(),
        }
    }
}
