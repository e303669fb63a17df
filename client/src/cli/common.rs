//! Argument groups shared by several commands: the MBRL session, the planner, the registry.

use anyhow::{Result, bail};
use clap::Args;
use transam_models::ensemble::EnsembleConfig;
use transam_planner::{CemConfig, Propagation};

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

/// The MBRL session: episodes, training schedule, model architecture, planner. Every
/// default is [`SessionConfig::default`]'s.
#[derive(Debug, Clone, Args)]
pub struct SessionArgs {
    /// Episodes per session.
    #[arg(long, default_value_t = defaults().episodes)]
    pub episodes: usize,
    /// Leading episodes with uniformly random actions.
    #[arg(long, default_value_t = defaults().random_episodes)]
    pub random_episodes: usize,
    /// Training epochs over the whole replay buffer after every episode.
    #[arg(long, default_value_t = defaults().train_epochs)]
    pub train_epochs: usize,
    /// Hidden width of the auxiliary model (two hidden layers; sources define their own).
    #[arg(long, default_value_t = default_hidden())]
    pub hidden: usize,
    /// Ensemble members of the auxiliary model.
    #[arg(long, default_value_t = defaults().aux.members)]
    pub members: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = defaults().aux.lr)]
    pub lr: f32,
    /// Adam learning rate of the aggregation weights θ_agg (default: --lr).
    #[arg(long)]
    pub agg_lr: Option<f32>,
    /// Initial weight of the auxiliary model's row of θ_agg (default 1: start as "w/o
    /// adaptive agg.", source mean plus residual; 0: start as the plain source mean, which
    /// traps the row near 0 in the loop — docs/method.md).
    #[arg(long, allow_hyphen_values = true, default_value_t = defaults().aux_init)]
    pub aux_init: f32,
    #[command(flatten)]
    pub planner: PlannerArgs,
    /// A soft barrier under the safety limits (off at 0): the planner's reward of a
    /// predicted state loses this much for each of the tightened limits (margins 0.3, 0.2,
    /// 0.1) it crosses, so it keeps clear of a limit it is already near. On the simulator
    /// 0.02 halves the safety stops and delays the first success.
    #[arg(long, default_value_t = defaults().safety_barrier, value_parser = parse_safety_barrier)]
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

/// The CEM-MPC planner (defaults: the paper's, SPEC §3, and mbrl-lib's where it is silent).
#[derive(Debug, Clone, Args)]
pub struct PlannerArgs {
    /// MPC horizon.
    #[arg(long, default_value_t = CemConfig::default().horizon)]
    pub horizon: usize,
    /// CEM samples per iteration.
    #[arg(long, default_value_t = CemConfig::default().samples)]
    pub samples: usize,
    /// CEM elites.
    #[arg(long, default_value_t = CemConfig::default().elites)]
    pub elites: usize,
    /// CEM iterations per step.
    #[arg(long, default_value_t = CemConfig::default().iterations)]
    pub iterations: usize,
    #[command(flatten)]
    pub sampling: SamplingArgs,
}

/// PETS's trajectory sampling: particles per action sequence and how they propagate.
#[derive(Debug, Clone, Args)]
pub struct SamplingArgs {
    /// Particles per sampled action sequence (at most --samples).
    #[arg(long, default_value_t = CemConfig::default().particles, value_parser = parse_count)]
    pub particles: usize,
    /// Trajectory sampling: ts1 (new member every step) or ts-inf (one member per particle).
    #[arg(long, value_enum, default_value_t = CemConfig::default().propagation.into())]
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
    #[arg(long, env = "TRANSAM_REGISTRY")]
    pub registry: Option<String>,
    /// Bearer token (scopes models:read, models:write, runs:write as needed).
    #[arg(long, env = "TRANSAM_TOKEN", hide_env_values = true)]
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
