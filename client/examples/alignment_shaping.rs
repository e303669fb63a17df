//! Does a stronger alignment term in the reward keep the learned planner from entering the
//! hole misaligned? (issue 12: the stops are decided at the entry; the learned model
//! predicts the peg's angle one step ahead to about 0.01 rad, `velocity_information`, yet
//! the episodes that stop enter at 0.10 rad on average.)
//!
//! The simulator's reward is `−(‖p_peg − p_hole‖ + w·|gripper centroid's offset from the
//! hole axis|)`, `w = alignment_weight` (default 1, `docs/simulator.md`). The planner
//! maximises that reward through the model, so `w` sets how much an aligned approach is
//! worth against progress toward the hole. This pilot runs the same sessions at each `w`
//! given and prints how the planned episodes end. The safety limits never change; the
//! returns are not comparable across `w` (the reward itself differs), the outcomes are.
//!
//! ```sh
//! cargo run --release -p transam --example alignment_shaping -- --phi 0.3 \
//!     --sources S/sim-m06.safetensors,S/sim-p06.safetensors --seeds 4 --weights 1,2,4
//! ```

use anyhow::{Context, Result, bail};
use clap::Parser;
use transam::mbrl::SessionResult;
use transam_env::Termination;
use transam_sim::SimConfig;

mod pilot;
use pilot::{Pilot, PilotArgs, two_at_a_time};

#[derive(Debug, Parser)]
struct Args {
    #[command(flatten)]
    pilot: PilotArgs,
    /// The reward's alignment weights to run, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1")]
    weights: Vec<f32>,
}

fn session(args: &PilotArgs, pilot: &Pilot, weight: f32, seed: u64) -> Result<SessionResult> {
    let config = SimConfig {
        alignment_weight: weight,
        ..SimConfig::default()
    };
    config.validate()?;
    let (_, outcome) = pilot
        .session(args, config, seed)
        .with_context(|| format!("alignment weight {weight}"))?;
    Ok(outcome.result)
}

fn main() -> Result<()> {
    let args = Args::parse();
    let pilot = args.pilot.load()?;
    if let Some(w) = args.weights.iter().find(|w| !(w.is_finite() && **w >= 0.0)) {
        bail!("--weights: {w} is not a weight ≥ 0");
    }
    let seeds: Vec<u64> = (0..args.pilot.seeds).collect();
    println!(
        "phi {:+.2}, {} sources, {} sessions: planned episodes by how they end",
        args.pilot.phi,
        pilot.loaded.len(),
        seeds.len()
    );
    println!(
        "| alignment weight | planned episodes | safety stops | successes | step limit | first successes |"
    );
    println!("|---|---|---|---|---|---|");
    for &weight in &args.weights {
        let results = two_at_a_time(&seeds, &|seed| session(&args.pilot, &pilot, weight, seed))?;
        let random = args.pilot.session.random_episodes;
        let planned: Vec<_> = results
            .iter()
            .flat_map(|r| r.episodes.iter().skip(random))
            .collect();
        let n = planned.len().max(1) as f64;
        let stops = planned
            .iter()
            .filter(|e| matches!(e.termination, Termination::Safety { .. }))
            .count();
        let successes = planned.iter().filter(|e| e.success).count();
        let firsts: Vec<String> = results
            .iter()
            .map(|r| r.first_success.map_or("never".into(), |e| e.to_string()))
            .collect();
        println!(
            "| {weight} | {} | {:.2} | {:.2} | {:.2} | {} |",
            planned.len(),
            stops as f64 / n,
            successes as f64 / n,
            (planned.len() - stops - successes) as f64 / n,
            firsts.join(", ")
        );
        eprintln!("alignment weight {weight}: done");
    }
    Ok(())
}
