//! Argument groups shared by several commands: the MBRL session, the planner, the registry.

use anyhow::{Result, bail};
use clap::Args;
use transam_models::ensemble::EnsembleConfig;
use transam_planner::{CemConfig, Optimizer, Propagation};

use crate::cli::optimizer::parse_optimizer;

use crate::mbrl::{Method, SessionConfig};
use crate::registry::RegistryClient;

/// The library's session settings, which every option of [`SessionArgs`] defaults to.
fn defaults() -> SessionConfig {
    SessionConfig::default()
}

/// The auxiliary model's default hidden width (both hidden layers).
fn default_hidden() -> usize {
    defaults().aux.hidden.first().copied().unwrap_or_default()
}

/// Help headings of the shared options (`transam run --help`).
pub const RUN: &str = "Run";
pub const SESSION: &str = "Session";
pub const MODEL: &str = "Model";
pub const PLANNER: &str = "Planner";
pub const REGISTRY: &str = "Registry";

/// The session options `flags` give (e.g. `transam_testkit::session::TINY`), parsed as
/// `transam run` parses them: the unit tests' way to build a session.
#[cfg(test)]
pub fn session_args(flags: &[&str]) -> SessionArgs {
    #[derive(clap::Parser)]
    struct Flags {
        #[command(flatten)]
        session: SessionArgs,
    }
    let argv = std::iter::once("test").chain(flags.iter().copied());
    <Flags as clap::Parser>::parse_from(argv).session
}

/// The MBRL session: episodes, training schedule, model architecture, planner. Every
/// default is [`SessionConfig::default`]'s.
#[derive(Debug, Clone, Args)]
pub struct SessionArgs {
    /// Episodes per session: more give the method more tries to succeed and take longer.
    #[arg(long, help_heading = SESSION, default_value_t = defaults().episodes)]
    pub episodes: usize,
    /// Leading episodes with uniformly random actions, which collect the first data
    /// before any episode is planned.
    #[arg(long, help_heading = SESSION, default_value_t = defaults().random_episodes)]
    pub random_episodes: usize,
    /// Training epochs over the whole replay buffer after every episode: a closer fit to
    /// the data for more time between episodes.
    #[arg(long, help_heading = SESSION, default_value_t = defaults().train_epochs)]
    pub train_epochs: usize,
    /// Hidden width of the auxiliary model (two hidden layers; sources define their own).
    #[arg(long, help_heading = MODEL, default_value_t = default_hidden())]
    pub hidden: usize,
    /// Ensemble members of the auxiliary model: a better estimate of what it does not
    /// know for proportionally more training and planning time.
    #[arg(long, help_heading = MODEL, default_value_t = defaults().aux.members)]
    pub members: usize,
    /// Adam learning rate of the auxiliary model.
    #[arg(long, help_heading = MODEL, default_value_t = defaults().aux.lr)]
    pub lr: f32,
    /// Adam learning rate of the aggregation weights θ_agg (default: --lr).
    #[arg(long, help_heading = MODEL)]
    pub agg_lr: Option<f32>,
    /// Initial weight of the auxiliary model's row of θ_agg: 1 starts as "w/o adaptive
    /// agg." (the source mean plus the auxiliary model's residual), 0 as the plain source
    /// mean (docs/method.md).
    #[arg(long, help_heading = MODEL, allow_hyphen_values = true, default_value_t = defaults().aux_init)]
    pub aux_init: f32,
    #[command(flatten)]
    pub planner: PlannerArgs,
    /// Soft safety barrier, in reward units per step (off at 0): the planner's reward of a
    /// predicted state loses this much for each tightened safety limit (at 70, 80 and 90 %
    /// of the limit) it crosses, so plans keep clear of a limit they are near. It trades
    /// fewer safety stops for a later first success: on the simulator's pilot setting
    /// 0.02 cut the safety-stop share of planned episodes from 0.50 to 0.39 and their
    /// success share from 0.49 to 0.42; in Table I (K = 2) stops 0.64 → 0.32, success by
    /// episode 20 0.85 → 0.77, mean first success 6.2 → 7.0 (docs/results/planner-pilots/).
    #[arg(long, help_heading = PLANNER, default_value_t = defaults().safety_barrier, value_parser = parse_safety_barrier)]
    pub safety_barrier: f32,
}

/// A count that must be at least 1 (`--particles`): clap names the flag in the error.
pub fn parse_count(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("{text:?} is not a whole number")),
    }
}

/// A finite number that `ok` accepts, for a clap value parser (clap names the flag); the
/// error reads "{value} {expected}".
pub fn parse_bounded(text: &str, ok: fn(f32) -> bool, expected: &str) -> Result<f32, String> {
    let v: f32 = text
        .parse()
        .map_err(|_| format!("{text:?} is not a number"))?;
    if v.is_finite() && ok(v) {
        Ok(v)
    } else {
        Err(format!("{v} {expected}"))
    }
}

/// `--safety-barrier`: a finite cost ≥ 0 in the reward's units.
fn parse_safety_barrier(text: &str) -> Result<f32, String> {
    parse_bounded(
        text,
        |b| b >= 0.0,
        "is not a cost ≥ 0: 0 plans with the driver's reward alone, 0.02 charges 0.02 per tightened limit crossed",
    )
}

/// The sampling MPC planner (defaults: the paper's CEM, docs/reference.md
/// "Hyper-parameters", and mbrl-lib's where it is silent: [`CemConfig::default`]). Every
/// option trades planning time per step for a better plan.
#[derive(Debug, Clone, Args)]
pub struct PlannerArgs {
    /// MPC horizon: steps of the planned action sequence.
    #[arg(long, help_heading = PLANNER, default_value_t = CemConfig::default().horizon)]
    pub horizon: usize,
    /// CEM samples (action sequences) per iteration.
    #[arg(long, help_heading = PLANNER, default_value_t = CemConfig::default().samples)]
    pub samples: usize,
    /// CEM elites: the best samples that refit the sampling distribution.
    #[arg(long, help_heading = PLANNER, default_value_t = CemConfig::default().elites)]
    pub elites: usize,
    /// CEM iterations per step.
    #[arg(long, help_heading = PLANNER, default_value_t = CemConfig::default().iterations)]
    pub iterations: usize,
    #[command(flatten)]
    pub sampling: SamplingArgs,
    #[command(flatten)]
    pub optimizer: OptimizerArg,
}

/// The trajectory optimiser: one option whatever it is, so that `--help` does not grow by
/// an optimiser's worth of flags (client/src/cli/optimizer.rs parses it).
#[derive(Debug, Clone, Args)]
pub struct OptimizerArg {
    /// Trajectory optimiser, as NAME[:KEY=VALUE,...] or @FILE.toml (`name` and the same
    /// keys).
    ///
    /// cem: the paper's, set by --samples, --elites and --iterations.
    ///
    /// icem: CEM with colored (time-correlated) noise, a population that decays by
    /// population_decay_factor each iteration and elites carried across iterations and
    /// steps: meant to reach CEM's plans from several times fewer model evaluations
    /// (Pinneri et al. 2020). Keys population, elite_ratio, iterations,
    /// population_decay_factor, colored_noise_exponent (0 to 5), keep_elite_frac, alpha.
    ///
    /// mppi: no elites, every sample weighted by exp(gamma·return) and smoothed in time
    /// by beta: smooth plans, but gamma must suit the reward's scale. Keys population,
    /// iterations, gamma (temperature, > 0), sigma, beta.
    ///
    /// Defaults (mbrl-lib's) and their sources: docs/method.md "Trajectory optimisers".
    #[arg(long, help_heading = PLANNER, value_name = "SPEC", default_value = "cem", value_parser = parse_optimizer)]
    pub optimizer: Optimizer,
}

/// PETS's trajectory sampling: particles per action sequence and how they propagate.
#[derive(Debug, Clone, Args)]
pub struct SamplingArgs {
    /// Particles (model rollouts) per sampled action sequence, at most --samples: a
    /// sequence's return averages over more of the ensemble's predictions for
    /// proportionally more model evaluations.
    #[arg(long, help_heading = PLANNER, default_value_t = CemConfig::default().particles, value_parser = parse_count)]
    pub particles: usize,
    /// Trajectory sampling: ts1 (a new ensemble member every step) or ts-inf (one member
    /// per particle for the whole horizon).
    #[arg(long, help_heading = PLANNER, value_enum, default_value_t = CemConfig::default().propagation.into())]
    pub propagation: PropagationArg,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PropagationArg {
    Ts1,
    TsInf,
}

impl From<Propagation> for PropagationArg {
    fn from(p: Propagation) -> PropagationArg {
        match p {
            Propagation::Ts1 => PropagationArg::Ts1,
            Propagation::TsInf => PropagationArg::TsInf,
        }
    }
}

impl From<PropagationArg> for Propagation {
    fn from(p: PropagationArg) -> Propagation {
        match p {
            PropagationArg::Ts1 => Propagation::Ts1,
            PropagationArg::TsInf => Propagation::TsInf,
        }
    }
}

impl PlannerArgs {
    /// The planner's configuration (seeded by the caller).
    pub fn cem(&self) -> CemConfig {
        CemConfig {
            horizon: self.horizon,
            samples: self.samples,
            elites: self.elites,
            iterations: self.iterations,
            particles: self.sampling.particles,
            propagation: self.sampling.propagation.into(),
            optimizer: self.optimizer.optimizer,
            ..CemConfig::default()
        }
    }
}

impl SessionArgs {
    /// The session configuration for `method` and session seed `seed`.
    pub fn to_config(&self, method: Method, seed: u64) -> SessionConfig {
        let aux = EnsembleConfig {
            members: self.members,
            hidden: vec![self.hidden, self.hidden],
            lr: self.lr,
            ..EnsembleConfig::default()
        };
        let planner = self.planner.cem();
        SessionConfig {
            method,
            episodes: self.episodes,
            random_episodes: self.random_episodes,
            train_epochs: self.train_epochs,
            aux,
            planner,
            seed,
            agg_lr: self.agg_lr,
            aux_init: self.aux_init,
            safety_barrier: self.safety_barrier,
        }
    }
}

/// Where the registry is and who we are.
#[derive(Debug, Clone, Args)]
pub struct RegistryArgs {
    /// Registry base URL, e.g. http://127.0.0.1:8080.
    #[arg(long, help_heading = REGISTRY, env = "TRANSAM_REGISTRY")]
    pub registry: Option<String>,
    /// Bearer token (scopes models:read, models:write, runs:write as needed).
    #[arg(long, help_heading = REGISTRY, env = "TRANSAM_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

impl RegistryArgs {
    /// The client, or an error naming the missing option.
    pub fn client(&self) -> Result<RegistryClient> {
        let Some(url) = &self.registry else {
            bail!("no registry given: pass --registry URL or set TRANSAM_REGISTRY");
        };
        Ok(RegistryClient::new(url, self.token.as_deref())?)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// Without options the session is the library's default one.
    #[test]
    fn the_options_default_to_the_library_defaults() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            session: SessionArgs,
        }
        let cli = Cli::try_parse_from(["t"]).unwrap();
        assert_eq!(
            cli.session.to_config(Method::Transam, 0),
            SessionConfig::default()
        );
    }

    #[test]
    fn bounded_numbers_refuse_text_non_finite_values_and_what_the_bound_refuses() {
        let positive = |v: f32| v > 0.0;
        assert_eq!(parse_bounded("0.5", positive, "is not > 0"), Ok(0.5));
        assert_eq!(
            parse_bounded("-1", positive, "is not > 0"),
            Err("-1 is not > 0".to_string())
        );
        // A bound that holds for infinity still refuses it, and NaN.
        assert!(parse_bounded("inf", positive, "is not > 0").is_err());
        assert!(parse_bounded("NaN", |_| true, "is no number").is_err());
        assert_eq!(
            parse_bounded("half", positive, "is not > 0"),
            Err("\"half\" is not a number".to_string())
        );
    }
}
