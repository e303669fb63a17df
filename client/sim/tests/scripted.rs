//! The scripted controller solves every paper instance: each φ is solvable.
#![allow(clippy::unwrap_used)]

use transam_env::{Environment, Termination};
use transam_sim::{PAPER_PHIS, PegInHoleSim, ScriptedController, SimConfig};

fn run_scripted(phi: f64, seed: u64) -> (Option<Termination>, usize, f32) {
    let mut sim = PegInHoleSim::new(SimConfig::default(), phi).unwrap();
    let mut ctl = ScriptedController::new(&sim);
    let mut state = sim.reset(seed).unwrap();
    let mut min_d = f32::INFINITY;
    for t in 0..sim.spec().max_steps {
        let a = ctl.act(&state);
        let step = sim.step(&a).unwrap();
        state = step.state;
        min_d = min_d.min(sim.peg_to_hole(&state));
        if step.done {
            return (step.info.termination, t + 1, min_d);
        }
    }
    (None, sim.spec().max_steps, min_d)
}

#[test]
fn scripted_succeeds_on_all_seven_phis() {
    let mut failures = Vec::new();
    for &phi in &PAPER_PHIS {
        for seed in 0..5 {
            let (end, steps, min_d) = run_scripted(phi, seed);
            eprintln!(
                "phi {phi:+.1} seed {seed}: {end:?} after {steps} steps (min distance {min_d:.3})"
            );
            if end != Some(Termination::Success) {
                failures.push((phi, seed, end));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "scripted controller failed: {failures:?}"
    );
}
