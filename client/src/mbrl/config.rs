//! What determines a session besides the environment and the sources: the method, the
//! training schedule, the models' and the planner's settings, and their defaults.

use serde::{Deserialize, Serialize};
use transam_models::ensemble::EnsembleConfig;
use transam_models::transam::{AggregationMode, TransAmConfig};
use transam_planner::CemConfig;

/// The four methods of the paper's tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// TRANS-AM: adaptive aggregation of the sources plus the auxiliary model.
    Transam,
    /// Ablation "w/o aux": aggregation of the sources only.
    NoAux,
    /// Ablation "w/o adaptive agg.": fixed mean of the sources, auxiliary model learned.
    MeanAgg,
    /// Baseline: the same MBRL from scratch, no sources.
    Scratch,
}

impl Method {
    pub fn mode(self) -> AggregationMode {
        match self {
            Method::Transam => AggregationMode::Full,
            Method::NoAux => AggregationMode::NoAux,
            Method::MeanAgg => AggregationMode::MeanAgg,
            Method::Scratch => AggregationMode::Scratch,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Method::Transam => "transam",
            Method::NoAux => "no-aux",
            Method::MeanAgg => "mean-agg",
            Method::Scratch => "scratch",
        }
    }

    /// Whether the method uses source models.
    pub fn uses_sources(self) -> bool {
        self != Method::Scratch
    }
}

/// Everything that determines a session besides the environment and the sources.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionConfig {
    pub method: Method,
    /// Episodes per session (paper: 20).
    pub episodes: usize,
    /// Leading episodes with uniformly random actions (paper, real robot: 2).
    pub random_episodes: usize,
    /// Training epochs over the whole buffer after every episode.
    pub train_epochs: usize,
    /// Architecture and optimiser of the auxiliary model (the sources' architecture).
    pub aux: EnsembleConfig,
    pub planner: CemConfig,
    pub seed: u64,
    /// Adam learning rate of θ_agg; `None`: the auxiliary model's. (Left out of the
    /// serialised form when `None`, so older checkpoints keep their fingerprint.)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agg_lr: Option<f32>,
    /// Initial auxiliary row of θ_agg (see [`TransAmConfig::aux_init`]). Always part of
    /// the fingerprint: a checkpoint written before the default became 1 lacks the field,
    /// so it is not mistaken for a session started at 1.
    pub aux_init: f32,
    /// A soft barrier under the safety limits: the planner's reward of a predicted state
    /// loses this much for each of the levels [`BARRIER_LEVELS`] at whose tightened limits
    /// it would be a safety stop. 0 (the default, left out of the serialised form) plans
    /// with the driver's reward alone. On the simulator 0.02 halves the stops and delays
    /// the first success (docs/method.md, "Termination-aware planning").
    #[serde(default, skip_serializing_if = "is_zero")]
    pub safety_barrier: f32,
}

/// The library's defaults, which `transam run` and `transam experiment` use without
/// options: the paper's session (20 episodes, 1 random, 10 epochs after each), the
/// auxiliary model [`EnsembleConfig::default`], the planner [`CemConfig::default`],
/// θ_agg's defaults and no safety barrier.
impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig {
            method: Method::Transam,
            episodes: 20,
            random_episodes: 1,
            train_epochs: 10,
            aux: EnsembleConfig::default(),
            planner: CemConfig::default(),
            seed: 0,
            agg_lr: None,
            aux_init: TransAmConfig::default().aux_init,
            safety_barrier: 0.0,
        }
    }
}

/// Margins at which [`SessionConfig::safety_barrier`] judges a predicted state: a
/// deflection limit of 0.2 su is approached in steps at 0.14, 0.16 and 0.18 su.
pub const BARRIER_LEVELS: [f32; 3] = [0.3, 0.2, 0.1];

fn is_zero(x: &f32) -> bool {
    *x == 0.0
}
