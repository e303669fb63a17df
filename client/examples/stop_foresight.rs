//! Do the learned models foresee the safety stops? (issue 12's next diagnostic.)
//!
//! The oracle planner (`transam sim eval --policy oracle --horizon 1`) avoids every stop
//! with one exact step of foresight, so what matters is whether the model's one-step
//! prediction of a transition that ended in a stop is itself a stop. This runs sessions on
//! the simulator, then predicts every transition of each session's buffer with the
//! session's final model, member by member, and asks the driver's termination predicate
//! whether the predicted state is a safety stop.
//!
//! In-sample: the final model was trained on these very transitions, so what it foresees
//! here bounds from above what the models foresaw while they planned.
//!
//! ```sh
//! cargo run --release -p transam --example stop_foresight -- --phi 0.3 \
//!     --sources S/sim-m06.safetensors,S/sim-p06.safetensors --seeds 4
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use transam::cli::common::SessionArgs;
use transam::mbrl::{Method, run_session};
use transam::sources::LoadedSource;
use transam_env::Environment;
use transam_models::Dynamics;
use transam_models::dynamics::Batch;
use transam_sim::{PegInHoleSim, STATE_DIM, SimConfig};

#[derive(Debug, Parser)]
struct Args {
    /// Target hole orientation φ (rad).
    #[arg(long, default_value_t = 0.3, allow_hyphen_values = true)]
    phi: f64,
    /// Source model files (none: the scratch baseline).
    #[arg(long, value_delimiter = ',')]
    sources: Vec<PathBuf>,
    /// Sessions (seeds 0..N).
    #[arg(long, default_value_t = 4)]
    seeds: u64,
    #[command(flatten)]
    session: SessionArgs,
}

/// Which predicted rows the predicate calls a safety stop (success is not a stop).
fn stops(env: &PegInHoleSim, states: &[f32], actions: &[f32], next: &[f32]) -> Result<Vec<bool>> {
    let n = states.len() / STATE_DIM;
    let mut ends = vec![None; n];
    // steps_after = 1: never the step limit.
    env.termination_batch(states, actions, next, 1, 0.0, &mut ends)?;
    let goal = env.config().success_threshold;
    Ok(ends
        .iter()
        .zip(next.chunks_exact(STATE_DIM))
        .map(|(e, s)| e.is_some() && env.peg_to_hole(s) >= goal)
        .collect())
}

fn main() -> Result<()> {
    let args = Args::parse();
    if args.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let loaded = args
        .sources
        .iter()
        .map(|p| LoadedSource::load(p))
        .collect::<Result<Vec<_>>>()?;
    let ids: Vec<String> = loaded.iter().map(|s| s.digest.clone()).collect();
    let method = if loaded.is_empty() {
        Method::Scratch
    } else {
        Method::Transam
    };
    println!(
        "phi {:+.2}, {} sources, {method:?}; per session: stop transitions, and how many the final model predicts as stops (any member / every member / the mean over members of the share), then the false alarms on the other transitions",
        args.phi,
        loaded.len()
    );
    let (mut all_stops, mut all_any, mut all_false, mut all_other) = (0, 0, 0, 0);
    for seed in 0..args.seeds {
        let mut env = PegInHoleSim::new(SimConfig::default(), args.phi)?;
        let sources = loaded
            .iter()
            .map(LoadedSource::instantiate)
            .collect::<Result<Vec<_>>>()?;
        let config = args.session.to_config(method, seed);
        let outcome = run_session(&mut env, sources, &ids, &config, None, false, &mut |_| {})
            .with_context(|| format!("session seed {seed}"))?;
        let (mut model, buf) = (outcome.model, outcome.buffer);
        let truth = stops(&env, &buf.states, &buf.actions, &buf.next_states)?;
        let n = buf.len();
        let e = model.ensemble_size();
        let mut flagged = vec![0usize; n];
        let mut next = vec![0.0f32; n * STATE_DIM];
        let mut members = vec![0u32; n];
        for m in 0..e {
            members.fill(m as u32);
            let which: &[u32] = if e > 1 { &members } else { &[] };
            model.predict(Batch::new(&buf.states, &buf.actions, which), &mut next)?;
            for (f, s) in flagged
                .iter_mut()
                .zip(stops(&env, &buf.states, &buf.actions, &next)?)
            {
                *f += usize::from(s);
            }
        }
        let stop_rows: Vec<usize> = (0..n).filter(|&r| truth[r]).collect();
        let any = stop_rows.iter().filter(|&&r| flagged[r] > 0).count();
        let every = stop_rows.iter().filter(|&&r| flagged[r] == e).count();
        let share: f64 = stop_rows
            .iter()
            .map(|&r| flagged[r] as f64 / e as f64)
            .sum::<f64>()
            / stop_rows.len().max(1) as f64;
        let other = n - stop_rows.len();
        let false_alarms = (0..n).filter(|&r| !truth[r] && flagged[r] > 0).count();
        println!(
            "seed {seed}: {} stops in {n} transitions; foreseen by any member {any}, by every member {every}, mean share {share:.2}; false alarms (any member) {false_alarms} of {other}",
            stop_rows.len()
        );
        all_stops += stop_rows.len();
        all_any += any;
        all_false += false_alarms;
        all_other += other;
    }
    println!(
        "all: {all_any} of {all_stops} stops foreseen by at least one member ({:.0} %); false alarms {all_false} of {all_other} ({:.1} %)",
        100.0 * all_any as f64 / all_stops.max(1) as f64,
        100.0 * all_false as f64 / all_other.max(1) as f64
    );
    Ok(())
}
