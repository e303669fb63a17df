//! The jitter measurement of the cell's control loop: episodes under a busy stand-in for
//! the planner or a real policy, and the statistics of the period between commands
//! (`transam ur5 jitter`, `examples/jitter.rs`). It drives [`Ur5Env`] from outside, as a
//! caller would; it changes with what the acceptance check reports, not with the driver.

use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_env::{EnvError, Environment};

use super::Ur5Env;

/// Percentile (nearest rank) of a sample, in its units.
pub fn percentile(values: &[f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * v.len() as f64).ceil().max(1.0) as usize;
    v[rank.min(v.len()) - 1]
}

/// Step-period and compute-time statistics of a jitter run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct JitterReport {
    /// Periods measured (between successive commands within an episode).
    pub steps: usize,
    pub episodes: usize,
    /// What computed the actions (the busy stand-in or the planner).
    pub policy: String,
    /// The busy stand-in's compute per step (ms); `None` when a real policy ran.
    pub compute_ms: Option<f64>,
    /// The control period, `1000 / limits.control_hz` (ms).
    pub target_ms: f64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub min_ms: f64,
    pub max_ms: f64,
    /// Periods farther than [`JITTER_TOLERANCE_MS`] from the target.
    pub outside_tolerance: usize,
    pub tolerance_ms: f64,
    /// Commands sent after their tick: the compute took longer than the period.
    pub overruns: usize,
    /// Commands sent after `limits.compute_budget_ms` (but within the period).
    pub late: usize,
    /// The compute budget in effect (ms; fitted when `limits.compute_budget_ms = "auto"`).
    pub compute_budget_ms: f64,
    /// Time the policy took per step (ms), measured around each call.
    pub compute_p50_ms: f64,
    pub compute_p99_ms: f64,
    pub compute_max_ms: f64,
}

/// The jitter target: p99 of the period within ±10 ms of the control period.
pub const JITTER_TOLERANCE_MS: f64 = 10.0;

/// Busy-computes for `d` (a stand-in for the planner: it occupies a core like planning).
pub fn busy_compute(d: Duration) -> u64 {
    let end = Instant::now() + d;
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    while Instant::now() < end {
        for _ in 0..1000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
        }
    }
    std::hint::black_box(x)
}

/// Runs episodes of small seeded random actions with `compute` of busy work before each
/// step until `steps` step periods are measured; reports the period between commands.
pub fn measure_jitter(
    env: &mut Ur5Env,
    steps: usize,
    compute: Duration,
    seed: u64,
) -> Result<JitterReport, EnvError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let bound = f64::from(env.spec().action_high[0]) * 0.3;
    let worst = transam_env::worst_step_ms(env.compute_calibration_steps(), || {
        busy_compute(compute);
        Ok::<(), EnvError>(())
    })?;
    if env.compute_calibration_steps() > 0 {
        env.fit_compute_budget(worst)?;
    }
    let mut report = measure_jitter_with(
        env,
        steps,
        seed,
        &format!(
            "busy {:.1} ms + random actions",
            compute.as_secs_f64() * 1e3
        ),
        |_, _, action: &mut [f32]| {
            busy_compute(compute);
            // Small random motion: a random walk that rarely reaches the surface.
            for v in action.iter_mut() {
                *v = rng.random_range(-bound..=bound) as f32;
            }
            Ok::<(), EnvError>(())
        },
    )?;
    report.compute_ms = Some(compute.as_secs_f64() * 1e3);
    Ok(report)
}

/// Runs episodes with `policy(step_in_episode, state, action)` choosing every action
/// (step 0 follows a reset) until `steps` step periods are measured; reports the period
/// between commands and the time `policy` took. Episode `i` resets with `seed + i`.
/// With `limits.compute_budget_ms = "auto"` the caller fits the budget first
/// ([`Ur5Env::fit_compute_budget`]); unfitted, each command goes out at once.
pub fn measure_jitter_with<E, P>(
    env: &mut Ur5Env,
    steps: usize,
    seed: u64,
    policy_name: &str,
    mut policy: P,
) -> Result<JitterReport, E>
where
    E: From<EnvError>,
    P: FnMut(usize, &[f32], &mut [f32]) -> Result<(), E>,
{
    let mut periods = Vec::with_capacity(steps);
    let mut compute = Vec::with_capacity(steps + 1);
    let mut action = vec![0.0f32; env.spec().action_dim];
    let mut episodes = 0;
    let overruns_before = env.overruns();
    let late_before = env.late_commands();
    while periods.len() < steps {
        let mut state = env.reset(seed.wrapping_add(episodes as u64))?;
        episodes += 1;
        let from = env.step_periods().len();
        for k in 0.. {
            let t = Instant::now();
            policy(k, &state, &mut action)?;
            compute.push(t.elapsed().as_secs_f64() * 1e3);
            let s = env.step(&action)?;
            state = s.state;
            if s.done || env.step_periods().len() - from + periods.len() >= steps {
                break;
            }
        }
        periods.extend_from_slice(&env.step_periods()[from..]);
    }
    periods.truncate(steps);
    let ms: Vec<f64> = periods.iter().map(|p| p * 1e3).collect();
    let target_ms = 1e3 / env.config().limits.control_hz;
    Ok(JitterReport {
        steps: ms.len(),
        episodes,
        policy: policy_name.to_string(),
        compute_ms: None,
        target_ms,
        p50_ms: percentile(&ms, 50.0),
        p99_ms: percentile(&ms, 99.0),
        min_ms: ms.iter().copied().fold(f64::INFINITY, f64::min),
        max_ms: ms.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        outside_tolerance: ms
            .iter()
            .filter(|p| (*p - target_ms).abs() > JITTER_TOLERANCE_MS)
            .count(),
        tolerance_ms: JITTER_TOLERANCE_MS,
        overruns: env.overruns() - overruns_before,
        late: env.late_commands() - late_before,
        compute_budget_ms: env.compute_budget_ms(),
        compute_p50_ms: percentile(&compute, 50.0),
        compute_p99_ms: percentile(&compute, 99.0),
        compute_max_ms: compute.iter().copied().fold(0.0, f64::max),
    })
}
