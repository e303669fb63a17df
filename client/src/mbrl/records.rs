//! What a session records: one [`EpisodeRecord`] per episode (with the run diagnostics
//! of `super::diagnostics`), the [`SessionResult`] and what a finished session leaves.

use serde::{Deserialize, Serialize};
use transam_env::Termination;
use transam_models::data::Transitions;
use transam_models::transam::TransAm;

use super::config::Method;

/// The outcome of one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// 1-based episode index.
    pub episode: usize,
    pub ret: f64,
    pub success: bool,
    pub steps: usize,
    pub termination: Termination,
    /// Mean one-step training loss after this episode's training.
    pub train_loss: f64,
    /// Prequential model error: the mean squared one-step error (state units², over rows
    /// and state dimensions) of the model this episode was planned with — trained on
    /// episodes 1..e−1 only — on this episode's own transitions, with the ensemble's mean
    /// prediction. Separates model quality from the planner. `None` in results written
    /// before it was recorded.
    #[serde(default)]
    pub model_error: Option<f64>,
    /// Prequential stop foresight: what the model this episode was planned with foresaw of
    /// the episode's safety stop, and how often it predicted stops that did not happen.
    /// `None` for the random episodes (no model planned them) and in results written
    /// before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub foresight: Option<StopForesight>,
    /// Prequential reward optimism: the mean, over this episode's transitions, of the
    /// driver's reward of the planning model's (mean) prediction less the reward of the
    /// true next state. Above 0, the model expected more progress than came. On a planned
    /// episode the planner chose the actions for their predicted reward, so an error in
    /// the model's favour is what an optimiser selects. `None` in results written before
    /// it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward_optimism: Option<f64>,
    /// The same prequential error and optimism on this episode's transitions in contact
    /// (the driver's `StepInfo::contact` after the step), and on those that enter contact.
    /// `None` in results written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact: Option<ContactError>,
    /// The same prequential error on this episode's transitions near a safety limit alone
    /// (the jams that end in a stop). `None` in results written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub near_limit: Option<NearLimitError>,
}

/// [`EpisodeRecord::model_error`] restricted to the transitions whose true next state the
/// driver's predicate, at [`NEAR_LIMIT_MARGIN`], would stop (the stops themselves among
/// them). The episode-level error averages these few steps with the free motion around
/// them; this is the error where the planner decides whether pushing on frees the peg.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NearLimitError {
    /// Transitions near a limit.
    pub rows: u32,
    /// Of them, those whose predicted next state is near a limit too (by the same rule):
    /// how often the model sees the load coming at all, where the error says how far off
    /// it is.
    pub predicted_near: u32,
    /// Their mean squared one-step error (state units², over rows and state dimensions);
    /// `None` when `rows` is 0.
    pub model_error: Option<f64>,
    /// Their [`EpisodeRecord::reward_optimism`]; `None` when `rows` is 0.
    pub reward_optimism: Option<f64>,
}

/// [`EpisodeRecord::model_error`] and [`EpisodeRecord::reward_optimism`] on the
/// transitions that end in contact, and the optimism on those that begin it (in contact
/// after the step, not before): where the peg meets the hole, which approach the model
/// believes slides in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactError {
    /// Transitions ending in contact.
    pub rows: u32,
    /// Of them, those entering contact (the first step of a contact run).
    pub entries: u32,
    /// MSE on the contact rows (state units²); `None` when `rows` is 0.
    pub model_error: Option<f64>,
    /// Optimism on the contact rows; `None` when `rows` is 0.
    pub reward_optimism: Option<f64>,
    /// Optimism on the entering rows; `None` when `entries` is 0.
    pub entry_optimism: Option<f64>,
}

/// The driver's termination predicate — as the planner applies it — on each ensemble member's one-step prediction of an episode's transitions
/// from the true state and action. A "predicted stop" is an end the planner is charged
/// for (a charge below zero); success and the step limit are not stops. This is what the
/// planner could have known one step ahead: the oracle planner avoids every stop with one
/// exact step of foresight (docs/results/planner-pilots/).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StopForesight {
    /// Ensemble members asked.
    pub members: u32,
    /// For an episode that ended in a safety stop, the members that predicted a stop on
    /// its last transition; `None` when the episode did not end in one.
    pub stop_members: Option<u32>,
    /// Predicted stops on the episode's other transitions (false alarms), out of
    /// `other_predictions` = members × those transitions.
    pub false_stops: u32,
    pub other_predictions: u32,
    /// For a safety stop, the members whose rollout of the episode's own actions from 2
    /// and 3 steps before the stop (the planner's default horizon) predicts a stop on one
    /// of those steps; `None` when the episode was shorter. Absent in results written
    /// before it was recorded.
    #[serde(default)]
    pub stop_members_ahead: [Option<u32>; 2],
}

/// Wall-clock split of a session (not part of the deterministic results).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub plan_s: f64,
    pub train_s: f64,
    pub env_s: f64,
    /// The compute budget a driver on a clock fitted to the planner (ms).
    pub compute_budget_ms: Option<f64>,
}

/// The result of a whole session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionResult {
    pub seed: u64,
    pub method: Method,
    pub episodes: Vec<EpisodeRecord>,
    pub first_success: Option<usize>,
    /// θ_agg after the last episode, `(K+1) × D` row-major (last row: auxiliary model).
    pub weights: Vec<f32>,
    pub weight_rows: usize,
    pub weight_cols: usize,
    #[serde(skip)]
    pub timing: Timing,
}

/// What a finished session leaves: its result, the trained target model and the data.
pub struct SessionOutcome {
    pub result: SessionResult,
    pub model: TransAm,
    pub buffer: Transitions,
}
