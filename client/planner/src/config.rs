//! The planner's hyper-parameters ([`CemConfig`], the trajectory [`Optimizer`] it runs,
//! their defaults and checks) and its errors.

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
    /// The trajectory optimiser. CEM (the default) uses `samples`, `elites`,
    /// `iterations` and `alpha` above; iCEM and MPPI carry their own. Left out of the
    /// serialised form for CEM, so a CEM configuration serialises (and fingerprints) as
    /// before the field existed.
    #[serde(skip_serializing_if = "Optimizer::is_cem")]
    pub optimizer: Optimizer,
}

/// Which trajectory optimiser `act` runs, with its parameters, named as in mbrl-lib 0.2.0
/// (`mbrl/planning/trajectory_opt.py`); docs/method.md "Trajectory optimisers" gives the
/// algorithms, the defaults and their sources.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Optimizer {
    /// The cross-entropy method with [`CemConfig`]'s `samples`, `elites`, `iterations`
    /// and `alpha` (mbrl-lib's `CEMOptimizer`).
    #[default]
    Cem,
    /// iCEM (Pinneri et al. 2020; mbrl-lib's `ICEMOptimizer`).
    Icem(IcemConfig),
    /// MPPI (mbrl-lib's `MPPIOptimizer`).
    Mppi(MppiConfig),
}

impl Optimizer {
    /// Whether this is the default CEM (whose configuration leaves the field out).
    pub fn is_cem(&self) -> bool {
        matches!(self, Optimizer::Cem)
    }

    /// The optimiser's name as `--optimizer` spells it.
    pub fn name(&self) -> &'static str {
        match self {
            Optimizer::Cem => "cem",
            Optimizer::Icem(_) => "icem",
            Optimizer::Mppi(_) => "mppi",
        }
    }
}

/// iCEM's parameters. Defaults: mbrl-lib's `pets_icem_cartpole.yaml` (the paper's
/// population of 300 instead of its 200, so that `icem` and `cem` sample alike).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IcemConfig {
    /// Fresh sequences of the first iteration (mbrl-lib's `population_size`).
    #[serde(alias = "population_size")]
    pub population: usize,
    /// Elites as a share of `population`, rounded up (mbrl-lib's `elite_ratio`).
    pub elite_ratio: f32,
    /// Refits per `act` (mbrl-lib's `num_iterations`).
    #[serde(alias = "num_iterations")]
    pub iterations: usize,
    /// Iteration i samples `ceil(population / population_decay_factor^i)` fresh sequences.
    pub population_decay_factor: f32,
    /// β of the noise's power spectrum 1/f^β over the horizon: 0 is white noise, larger
    /// is smoother in time.
    pub colored_noise_exponent: f32,
    /// Share of the elites carried into the next iteration (and, shifted by one step,
    /// into the next `act`).
    pub keep_elite_frac: f32,
    /// Momentum, as CEM's.
    pub alpha: f32,
}

impl Default for IcemConfig {
    fn default() -> Self {
        IcemConfig {
            population: 300,
            elite_ratio: 0.1,
            iterations: 5,
            population_decay_factor: 1.3,
            colored_noise_exponent: 2.0,
            keep_elite_frac: 0.3,
            alpha: 0.1,
        }
    }
}

/// `ceil(x)` of a product of counts and ratios, forgiving the rounding of the ratio's
/// decimal (300 × 0.1 is 30 elites, not 31).
fn ceil_count(x: f64) -> usize {
    (x - 1e-6).ceil().max(0.0) as usize
}

impl IcemConfig {
    /// Elites per iteration: `ceil(population · elite_ratio)`.
    pub fn num_elites(&self) -> usize {
        ceil_count(self.population as f64 * f64::from(self.elite_ratio))
    }

    /// Elites carried on: `ceil(keep_elite_frac · num_elites)`.
    pub fn keep_elite_size(&self) -> usize {
        ceil_count(f64::from(self.keep_elite_frac) * self.num_elites() as f64)
    }

    /// Fresh sequences sampled in iteration `i` (0-based).
    pub fn decayed_population(&self, i: usize) -> usize {
        let decay = f64::from(self.population_decay_factor).powi(i as i32);
        ceil_count(self.population as f64 / decay)
    }

    /// The most sequences one iteration evaluates (the first, with the kept elites).
    pub fn max_sequences(&self) -> usize {
        self.population.saturating_add(self.keep_elite_size())
    }

    /// Sequences one `act` evaluates once elites are carried over from the previous one:
    /// each iteration's fresh ones, the kept elites in all but the last, the mean in the
    /// last (as mbrl-lib's `ICEMOptimizer`).
    pub fn sequences_per_act(&self) -> usize {
        (0..self.iterations)
            .map(|i| {
                let extra = if i + 1 == self.iterations && i > 0 {
                    1
                } else {
                    self.keep_elite_size()
                };
                self.decayed_population(i) + extra
            })
            .sum()
    }

    fn validate(&self) -> Result<(), PlannerError> {
        let bad = |param: &str, reason: String| Err(optimizer_error("icem", param, reason));
        check_counts_and_finite(
            "icem",
            &[
                ("population", self.population),
                ("iterations", self.iterations),
            ],
            &[
                ("elite_ratio", self.elite_ratio),
                ("population_decay_factor", self.population_decay_factor),
                ("colored_noise_exponent", self.colored_noise_exponent),
                ("keep_elite_frac", self.keep_elite_frac),
                ("alpha", self.alpha),
            ],
        )?;
        if !(self.elite_ratio > 0.0 && self.elite_ratio <= 1.0) {
            return bad(
                "elite_ratio",
                format!("must be in (0, 1], got {}", self.elite_ratio),
            );
        }
        if self.population_decay_factor < 1.0 {
            return bad(
                "population_decay_factor",
                format!(
                    "must be at least 1 (1 keeps the population), got {}",
                    self.population_decay_factor
                ),
            );
        }
        if !(0.0..=5.0).contains(&self.colored_noise_exponent) {
            return bad(
                "colored_noise_exponent",
                format!(
                    "must be in [0, 5] (0 is white noise, 2 mbrl-lib's default), got {}",
                    self.colored_noise_exponent
                ),
            );
        }
        if !(0.0..=1.0).contains(&self.keep_elite_frac) {
            return bad(
                "keep_elite_frac",
                format!("must be in [0, 1], got {}", self.keep_elite_frac),
            );
        }
        if !(0.0..1.0).contains(&self.alpha) {
            return bad(
                "alpha",
                format!("momentum must be in [0, 1), got {}", self.alpha),
            );
        }
        let elites = self.num_elites();
        let last = self.iterations - 1;
        let smallest = self.decayed_population(last);
        if smallest < elites {
            return bad(
                "population_decay_factor",
                format!(
                    "population {} decays to {smallest} at iteration {} of {}, below its \
                     {elites} elites (elite_ratio {} of {}): lower the decay or the \
                     iterations, or raise the population",
                    self.population,
                    last + 1,
                    self.iterations,
                    self.elite_ratio,
                    self.population
                ),
            );
        }
        Ok(())
    }
}

/// An iCEM or MPPI parameter out of range: reported under the `optimizer` field, the
/// reason naming the optimiser and the parameter.
fn optimizer_error(optimizer: &str, param: &str, reason: String) -> PlannerError {
    PlannerError::config("optimizer", format!("{optimizer} {param}: {reason}"))
}

/// Counts at least 1 and finite numbers, the checks every optimiser's parameters share.
fn check_counts_and_finite(
    optimizer: &str,
    counts: &[(&str, usize)],
    numbers: &[(&str, f32)],
) -> Result<(), PlannerError> {
    if let Some((param, _)) = counts.iter().find(|(_, v)| *v == 0) {
        return Err(optimizer_error(
            optimizer,
            param,
            "must be at least 1, got 0".into(),
        ));
    }
    if let Some((param, v)) = numbers.iter().find(|(_, v)| !v.is_finite()) {
        return Err(optimizer_error(
            optimizer,
            param,
            format!("{v} is not a finite number"),
        ));
    }
    Ok(())
}

/// MPPI's parameters. Defaults: mbrl-lib's `pets_mppi_halfcheetah.yaml` (the paper's
/// population of 300 instead of its 350).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MppiConfig {
    /// Sequences per iteration (mbrl-lib's `population_size`).
    #[serde(alias = "population_size")]
    pub population: usize,
    /// Refinements per `act` (mbrl-lib's `num_iterations`).
    #[serde(alias = "num_iterations")]
    pub iterations: usize,
    /// Temperature: a sequence's weight is `exp(gamma · (return − best return))`; larger
    /// trusts the best returns more.
    pub gamma: f32,
    /// Standard deviation of the sampling noise (capped near the bounds).
    pub sigma: f32,
    /// Smoothing: each step is `beta · (mean + noise) + (1 − beta) · previous step`; 1
    /// is no smoothing.
    pub beta: f32,
}

impl Default for MppiConfig {
    fn default() -> Self {
        MppiConfig {
            population: 300,
            iterations: 5,
            gamma: 0.9,
            sigma: 1.0,
            beta: 0.9,
        }
    }
}

impl MppiConfig {
    fn validate(&self) -> Result<(), PlannerError> {
        let bad = |param: &str, reason: String| Err(optimizer_error("mppi", param, reason));
        check_counts_and_finite(
            "mppi",
            &[
                ("population", self.population),
                ("iterations", self.iterations),
            ],
            &[
                ("gamma", self.gamma),
                ("sigma", self.sigma),
                ("beta", self.beta),
            ],
        )?;
        if self.gamma <= 0.0 {
            return bad(
                "gamma",
                format!("the temperature must be above 0, got {}", self.gamma),
            );
        }
        if self.sigma <= 0.0 {
            return bad("sigma", format!("must be above 0, got {}", self.sigma));
        }
        if !(self.beta > 0.0 && self.beta <= 1.0) {
            return bad(
                "beta",
                format!("must be in (0, 1] (1 is no smoothing), got {}", self.beta),
            );
        }
        Ok(())
    }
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
            optimizer: Optimizer::Cem,
        }
    }
}

impl CemConfig {
    /// Sequences the optimiser samples in its largest iteration.
    pub fn max_sequences(&self) -> usize {
        match &self.optimizer {
            Optimizer::Cem => self.samples,
            Optimizer::Icem(c) => c.max_sequences(),
            Optimizer::Mppi(c) => c.population,
        }
    }

    /// Iterations (refits) per `act`.
    pub fn optimizer_iterations(&self) -> usize {
        match &self.optimizer {
            Optimizer::Cem => self.iterations,
            Optimizer::Icem(c) => c.iterations,
            Optimizer::Mppi(c) => c.iterations,
        }
    }

    /// Sequences one `act` evaluates (for iCEM: once elites carry over from the previous
    /// `act`); each is rolled out by `particles` particles over `horizon` steps.
    pub fn sequences_per_act(&self) -> usize {
        match &self.optimizer {
            Optimizer::Cem => self.samples * self.iterations,
            Optimizer::Icem(c) => c.sequences_per_act(),
            Optimizer::Mppi(c) => c.population * c.iterations,
        }
    }

    /// Checks every field; the error names the first one out of range (`optimizer` for
    /// an iCEM or MPPI parameter, which the reason names).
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
        match &self.optimizer {
            Optimizer::Cem => {}
            Optimizer::Icem(c) => c.validate()?,
            Optimizer::Mppi(c) => c.validate()?,
        }
        let population = match &self.optimizer {
            Optimizer::Cem => self.samples,
            Optimizer::Icem(c) => c.population,
            Optimizer::Mppi(c) => c.population,
        };
        if self.particles > population {
            // Legal arithmetic, but never a sensible plan: more model rollouts per sequence
            // than sequences, which almost certainly swapped the two numbers.
            return Err(PlannerError::config(
                "particles",
                format!(
                    "{} particles per sequence is more than the {population} sequences sampled",
                    self.particles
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
        let rows = self.max_sequences().checked_mul(self.particles);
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
