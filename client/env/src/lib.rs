//! The environment-driver interface: what the MBRL loop needs from a cell, simulated
//! (`transam-sim`) or real (`transam-ur5`).
//!
//! A driver is built for one *instance* (an [`InstanceDescription`]: driver id, hole
//! orientation φ, every physical constant or the cell configuration); `reset(seed)` starts
//! an episode of that instance from a seeded initial condition.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Dimensions and bounds of an environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Dimension D of the state vector.
    pub state_dim: usize,
    /// Dimension A of the action vector.
    pub action_dim: usize,
    /// Per-dimension lower action bounds (length A).
    pub action_low: Vec<f32>,
    /// Per-dimension upper action bounds (length A).
    pub action_high: Vec<f32>,
    /// Steps after which an episode ends.
    pub max_steps: usize,
    /// Control rate in steps per second (simulated or real).
    pub control_hz: f32,
    /// Human-readable names of the state dimensions (length D), for plots and reports.
    pub state_names: Vec<String>,
    /// Human-readable names of the action dimensions (length A).
    pub action_names: Vec<String>,
}

/// A serialisable description of an environment instance: it goes into model metadata
/// and transfer-run reports, and is enough to rebuild the same instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstanceDescription {
    /// Driver id, e.g. `"sim"` or `"ur5"`.
    pub driver: String,
    /// Hole orientation φ in radians.
    pub phi: f64,
    /// Every other parameter of the instance (physical constants, cell config), by name.
    pub params: serde_json::Map<String, serde_json::Value>,
}

/// Why an episode ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Termination {
    /// The peg reached the hole.
    Success,
    /// The episode hit `max_steps`.
    StepLimit,
    /// A safety limit ended the episode (force, distance, robot mode, stale sensor, lost
    /// link); the driver has already stopped the hardware.
    Safety { reason: String },
}

impl Termination {
    /// True for endings that interrupted the episode (anything but success or step limit).
    pub fn is_abort(&self) -> bool {
        matches!(self, Termination::Safety { .. })
    }
}

/// Everything a step reports besides the next state and reward.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StepInfo {
    /// The success condition holds after this step.
    pub success: bool,
    /// The peg touches the hole's surface.
    pub contact: bool,
    /// Set when the episode ended with this step.
    pub termination: Option<Termination>,
    /// Raw sensor readings by name (unscaled), for logs.
    pub raw: Vec<(String, f64)>,
}

/// The result of one environment step.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub state: Vec<f32>,
    pub reward: f32,
    /// The episode is over (see `info.termination`).
    pub done: bool,
    pub info: StepInfo,
}

/// Errors of environment drivers. Bad parameters are refused before any physics runs.
#[derive(Debug, Error)]
pub enum EnvError {
    /// A parameter or an action is out of its allowed range.
    #[error("invalid {field}: {reason}")]
    InvalidParameter { field: String, reason: String },
    /// `step` was called on an episode that has ended, or before `reset`.
    #[error("no episode in progress: call reset first")]
    NotRunning,
    /// A link to hardware failed; the driver has stopped the arm.
    #[error("link failure: {0}")]
    Link(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

impl EnvError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        EnvError::InvalidParameter {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// An environment driver: one instance of the peg-in-hole task.
pub trait Environment {
    /// Dimensions, bounds and episode length.
    fn spec(&self) -> &EnvSpec;
    /// The instance this driver runs.
    fn describe(&self) -> InstanceDescription;
    /// Starts a new episode from the initial condition drawn from `seed`; returns the state.
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvError>;
    /// Applies `action` for one control period.
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError>;
    /// The reward of a transition, batched over `n` rows of (state, action, next state):
    /// the same function `step` uses, so the planner can score imagined trajectories.
    /// `out` has one entry per row.
    fn reward_batch(&self, states: &[f32], actions: &[f32], next_states: &[f32], out: &mut [f32]);
    /// Which of `n` predicted transitions would end the episode, and what ending there
    /// costs beyond the step's own reward: the predicate `step` applies, computed from the
    /// states alone, so the planner can stop an imagined trajectory where the real one
    /// would stop (mbrl-lib's `termination_fn`). `steps_after` is the episode's step count
    /// after these transitions. `ends[r]` becomes `None` (the episode goes on) or
    /// `Some(charge)`: the episode ends and its return gains `charge` (0 for a success or
    /// the step limit; for a safety stop, what `step` charges for the steps never taken).
    /// `limit_margin` in `[0, 1)` judges each safety limit L at L·(1 − limit_margin):
    /// how near a limit a state is (the planner's soft safety barrier, the run
    /// diagnostics' near-limit transitions); 0 is exactly the rule `step` applies.
    /// Success and the step limit are never tightened. Rows of the wrong width are refused.
    fn termination_batch(
        &self,
        states: &[f32],
        actions: &[f32],
        next_states: &[f32],
        steps_after: usize,
        limit_margin: f32,
        ends: &mut [Option<f32>],
    ) -> Result<(), EnvError>;
    /// How many timed planner steps the driver wants before the first episode to set its
    /// compute budget: a driver on a real clock (the UR5 cell) sends each command a fixed
    /// budget after the state it was planned on, and the budget must hold the planner.
    /// 0, the default, for a driver without a clock (the simulator).
    fn compute_calibration_steps(&self) -> usize {
        0
    }
    /// Fits the compute budget to the worst of the calibration steps' planner times (ms);
    /// returns the budget now in effect (ms), or `None` for a driver without a clock. An
    /// error (naming the setting) when the planner does not fit the control period.
    fn fit_compute_budget(&mut self, _worst_ms: f64) -> Result<Option<f64>, EnvError> {
        Ok(None)
    }
}

/// The worst time (ms) of `steps` calls of `plan` after one untimed warm-up call (which
/// grows the planner's buffers): what [`Environment::fit_compute_budget`] takes. `steps`
/// is the driver's [`Environment::compute_calibration_steps`]; 0 calls nothing.
pub fn worst_step_ms<E>(steps: usize, mut plan: impl FnMut() -> Result<(), E>) -> Result<f64, E> {
    if steps == 0 {
        return Ok(0.0);
    }
    plan()?;
    let mut worst = 0.0f64;
    for _ in 0..steps {
        let t = std::time::Instant::now();
        plan()?;
        worst = worst.max(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(worst)
}

/// A driver's safety stop charges the stopped step's `reward` once more for each of the
/// `max_steps − steps` steps never taken, so stopping never scores better than going on
/// at that reward. `step` and the termination predicate charge the same.
pub fn stop_charge(reward: f32, max_steps: usize, steps: usize) -> f32 {
    reward * max_steps.saturating_sub(steps) as f32
}

/// How a predicted next state ends an episode by a driver's rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RowEnding {
    /// The task is done: no charge.
    Success,
    /// A safety limit is crossed: charged [`stop_charge`] of the state's `reward`.
    SafetyStop { reward: f32 },
}

/// The contract of [`Environment::termination_batch`] in one place, for a driver whose
/// rule is a function of the next state alone: the rows' width, the margin's range, the
/// step limit and the charges.
#[derive(Debug, Clone, Copy)]
pub struct TerminationRule<'a> {
    /// Named in the errors.
    pub driver: &'a str,
    pub state_dim: usize,
    pub max_steps: usize,
}

impl TerminationRule<'_> {
    /// Fills `ends` from `next_states` (see [`Environment::termination_batch`]).
    /// `ending(state, limit_scale)` judges one row with every safety limit multiplied by
    /// `limit_scale` (`1 − limit_margin`).
    pub fn apply(
        &self,
        next_states: &[f32],
        steps_after: usize,
        limit_margin: f32,
        ends: &mut [Option<f32>],
        mut ending: impl FnMut(&[f32], f32) -> Option<RowEnding>,
    ) -> Result<(), EnvError> {
        let (driver, state_dim) = (self.driver, self.state_dim);
        if next_states.len() != ends.len() * state_dim {
            return Err(EnvError::invalid(
                "next_states",
                format!(
                    "{driver} termination predicate got {} values for {} rows of {state_dim}",
                    next_states.len(),
                    ends.len()
                ),
            ));
        }
        if !(0.0..1.0).contains(&limit_margin) {
            return Err(EnvError::invalid(
                "limit_margin",
                format!("{driver} termination predicate got {limit_margin}; it must be in [0, 1)"),
            ));
        }
        let limit_scale = 1.0 - limit_margin;
        for (end, s) in ends.iter_mut().zip(next_states.chunks_exact(state_dim)) {
            *end = match ending(s, limit_scale) {
                Some(RowEnding::Success) => Some(0.0),
                Some(RowEnding::SafetyStop { reward }) => {
                    Some(stop_charge(reward, self.max_steps, steps_after))
                }
                None if steps_after >= self.max_steps => Some(0.0),
                None => None,
            };
        }
        Ok(())
    }
}

/// Checks an action against a spec: right length, finite, within bounds.
pub fn check_action(spec: &EnvSpec, action: &[f32]) -> Result<(), EnvError> {
    if action.len() != spec.action_dim {
        return Err(EnvError::invalid(
            "action",
            format!(
                "has {} values but the environment takes {}",
                action.len(),
                spec.action_dim
            ),
        ));
    }
    for (i, &v) in action.iter().enumerate() {
        let name = spec.action_names.get(i).map(String::as_str).unwrap_or("?");
        if !v.is_finite() {
            return Err(EnvError::invalid(
                format!("action[{i}] ({name})"),
                format!("{v} is not finite"),
            ));
        }
        let (lo, hi) = (spec.action_low[i], spec.action_high[i]);
        if v < lo || v > hi {
            return Err(EnvError::invalid(
                format!("action[{i}] ({name})"),
                format!("{v} is outside [{lo}, {hi}]"),
            ));
        }
    }
    Ok(())
}
