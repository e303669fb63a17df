//! The run diagnostics recorded with every episode: the prequential one-step error of the
//! model the episode was planned with, its reward optimism, the same near a safety limit
//! and in contact, and its stop foresight.

use anyhow::Result;
use transam_env::Environment;
use transam_models::Dynamics;
use transam_models::data::Transitions;
use transam_models::dynamics::Batch;

use super::records::{ContactError, NearLimitError, StopForesight};

/// Margin at which the driver's termination predicate marks a true next state as near a
/// safety limit for [`NearLimitError`]: the simulator's spring limit of 0.2 su at 0.15 su.
/// The stops are jams held at 0.16–0.18 su (docs/results/planner-pilots/, "Where the
/// stops happen"), so this takes in the steps of a jam and few others.
pub const NEAR_LIMIT_MARGIN: f32 = 0.25;

/// What [`one_step_error`] scores of a model on an episode's transitions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct OneStepError {
    pub(super) model_error: Option<f64>,
    pub(super) reward_optimism: Option<f64>,
    pub(super) near_limit: Option<NearLimitError>,
    pub(super) contact: Option<ContactError>,
}

/// Mean squared one-step error of `model`'s mean prediction on the buffer's rows from
/// `from` on, its reward optimism, and the same on those of them near a safety limit
/// ([`NearLimitError`]) and in contact ([`ContactError`]; `contact[r]`: row `from + r`
/// ended in contact, shorter means not); all `None` when there are no rows.
pub(super) fn one_step_error(
    model: &mut dyn Dynamics,
    env: &dyn Environment,
    buffer: &Transitions,
    from: usize,
    contact: &[bool],
) -> Result<OneStepError> {
    let (d, a) = (buffer.state_dim, buffer.action_dim);
    let n = buffer.len().saturating_sub(from);
    if n == 0 {
        return Ok(OneStepError {
            model_error: None,
            reward_optimism: None,
            near_limit: None,
            contact: None,
        });
    }
    let (states, actions) = (&buffer.states[from * d..], &buffer.actions[from * a..]);
    let truth = &buffer.next_states[from * d..];
    let mut predicted = vec![0.0f32; n * d];
    model.predict(Batch::mean(states, actions), &mut predicted)?;
    let near = near_limit(env, states, actions, truth)?;
    let predicted_near = near_limit(env, states, actions, &predicted)?;
    let (mut predicted_reward, mut true_reward) = (vec![0.0f32; n], vec![0.0f32; n]);
    env.reward_batch(states, actions, &predicted, &mut predicted_reward);
    env.reward_batch(states, actions, truth, &mut true_reward);
    // Per row: its squared error summed over dimensions, and the reward it gains.
    let (mut sum, mut squared, mut gain) = (0.0f64, vec![0.0f64; n], vec![0.0f64; n]);
    for (r, (p, t)) in predicted
        .chunks_exact(d)
        .zip(truth.chunks_exact(d))
        .enumerate()
    {
        // Element by element into `sum`: the order the episode error was always summed in.
        for (&p, &t) in p.iter().zip(t) {
            let e = (f64::from(p) - f64::from(t)).powi(2);
            sum += e;
            squared[r] += e;
        }
        gain[r] = f64::from(predicted_reward[r]) - f64::from(true_reward[r]);
    }
    // Rows, MSE and mean gain over the rows `keep` selects (`None`s when it selects none).
    let subset = |keep: &dyn Fn(usize) -> bool| {
        let rows: Vec<usize> = (0..n).filter(|&r| keep(r)).collect();
        let k = rows.len() as f64;
        let mse = rows.iter().map(|&r| squared[r]).sum::<f64>() / (k * d as f64);
        let optimism = rows.iter().map(|&r| gain[r]).sum::<f64>() / k;
        (
            rows.len() as u32,
            (k > 0.0).then_some(mse),
            (k > 0.0).then_some(optimism),
        )
    };
    let all = subset(&|_| true);
    let (near_rows, near_error, near_optimism) = subset(&|r| near[r]);
    let in_contact = |r: usize| contact.get(r).copied().unwrap_or(false);
    let (contact_rows, contact_error, contact_optimism) = subset(&in_contact);
    let entering = |r: usize| in_contact(r) && (r == 0 || !in_contact(r - 1));
    let (entries, _, entry_optimism) = subset(&entering);
    Ok(OneStepError {
        model_error: Some(sum / (n * d) as f64),
        reward_optimism: all.2,
        near_limit: Some(NearLimitError {
            rows: near_rows,
            predicted_near: (0..n).filter(|&r| near[r] && predicted_near[r]).count() as u32,
            model_error: near_error,
            reward_optimism: near_optimism,
        }),
        contact: Some(ContactError {
            rows: contact_rows,
            entries,
            model_error: contact_error,
            reward_optimism: contact_optimism,
            entry_optimism,
        }),
    })
}

/// Which of the transitions (row-major) end in a true next state near a safety limit:
/// one the driver's predicate, at [`NEAR_LIMIT_MARGIN`], would stop. One step taken, so
/// the step limit never marks a row.
fn near_limit(
    env: &dyn Environment,
    states: &[f32],
    actions: &[f32],
    next_states: &[f32],
) -> Result<Vec<bool>> {
    let mut ends = vec![None; next_states.len() / env.spec().state_dim.max(1)];
    env.termination_batch(
        states,
        actions,
        next_states,
        1,
        NEAR_LIMIT_MARGIN,
        &mut ends,
    )?;
    Ok(ends
        .iter()
        .map(|end| end.is_some_and(|charge| charge < 0.0))
        .collect())
}

/// [`StopForesight`] of `model` on an episode's transitions (`states` and `actions`,
/// row-major); `stopped`: the last transition was a safety stop. The predicate
/// is asked with one step taken, so the step limit never ends a row.
pub fn stop_foresight(
    model: &mut dyn Dynamics,
    env: &dyn Environment,
    states: &[f32],
    actions: &[f32],
    stopped: bool,
) -> Result<StopForesight> {
    let d = model.state_dim();
    let n = states.len() / d;
    let members = model.ensemble_size().max(1);
    let mut flagged = vec![0u32; n];
    let mut predicted = vec![0.0f32; n * d];
    let mut ends = vec![None; n];
    let mut which = vec![0u32; n];
    for m in 0..members {
        which.fill(m as u32);
        let rows: &[u32] = if members > 1 { &which } else { &[] };
        model.predict(Batch::new(states, actions, rows), &mut predicted)?;
        env.termination_batch(states, actions, &predicted, 1, 0.0, &mut ends)?;
        for (f, end) in flagged.iter_mut().zip(&ends) {
            *f += u32::from(end.is_some_and(|charge| charge < 0.0));
        }
    }
    let others = if stopped { n.saturating_sub(1) } else { n };
    let a = model.action_dim();
    let mut stop_members_ahead = [None; 2];
    if stopped {
        for (lead, slot) in (2..).zip(stop_members_ahead.iter_mut()) {
            if n >= lead {
                *slot = Some(rollout_foresees_stop(
                    model,
                    env,
                    &states[(n - lead) * d..(n - lead + 1) * d],
                    &actions[(n - lead) * a..],
                )?);
            }
        }
    }
    Ok(StopForesight {
        members: members as u32,
        stop_members: (stopped && n > 0).then(|| flagged[n - 1]),
        false_stops: flagged[..others].iter().sum(),
        other_predictions: (others * members) as u32,
        stop_members_ahead,
    })
}

/// How many members, each rolling `actions` (row-major, one per step) out from `start`,
/// predict a costly end on one of those steps.
fn rollout_foresees_stop(
    model: &mut dyn Dynamics,
    env: &dyn Environment,
    start: &[f32],
    actions: &[f32],
) -> Result<u32> {
    let (d, a) = (model.state_dim(), model.action_dim());
    let members = model.ensemble_size().max(1);
    let mut states: Vec<f32> = start.iter().copied().cycle().take(members * d).collect();
    let mut next = vec![0.0f32; members * d];
    let mut step_actions = vec![0.0f32; members * a];
    let which: Vec<u32> = (0..members as u32).collect();
    let rows: &[u32] = if members > 1 { &which } else { &[] };
    let mut ends = vec![None; members];
    let mut foresaw = vec![false; members];
    for action in actions.chunks_exact(a) {
        for row in step_actions.chunks_exact_mut(a) {
            row.copy_from_slice(action);
        }
        model.predict(Batch::new(&states, &step_actions, rows), &mut next)?;
        env.termination_batch(&states, &step_actions, &next, 1, 0.0, &mut ends)?;
        for (f, end) in foresaw.iter_mut().zip(&ends) {
            *f |= end.is_some_and(|charge| charge < 0.0);
        }
        std::mem::swap(&mut states, &mut next);
    }
    Ok(foresaw.iter().filter(|f| **f).count() as u32)
}
