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
//! here bounds from above what the models foresaw while they planned. The prequential
//! count — each episode judged by the model it was planned with — is in every session's
//! records (`EpisodeRecord::foresight`, the same `transam::mbrl::stop_foresight`) and in
//! the tables.
//!
//! Then, for every stop, whether it could have been avoided at its last step: the episode
//! is replayed in the simulator up to the state before the stop, and from a snapshot of
//! it each action of a 5 × 5 × 5 grid over the action bounds is stepped in the real scene
//! and, one step ahead, by every member of the final model. A stop that some real action
//! avoids was still avoidable there; one the model flags for every action looked
//! unavoidable to the planner.
//!
//! Last, where each stop happened, from the replay: how many steps the peg had been in
//! contact before the stopping step, the largest spring deflection in the state before
//! it, and where the peg's bottom was (along the surface from the hole's axis, and above
//! it), split by whether the planning model (prequentially) foresaw the stop. It tells
//! apart a stop at first touch from one after a stretch of contact — what the shield's
//! avoided stops became (`--shield`).
//!
//! ```sh
//! cargo run --release -p transam --example stop_foresight -- --phi 0.3 \
//!     --sources S/sim-m06.safetensors,S/sim-p06.safetensors --seeds 4
//! ```

use anyhow::{Context, Result, bail};
use clap::Parser;
use transam::mbrl::{episode_env_seed, run_session, stop_foresight};
use transam::sources::LoadedSource;
use transam_env::{Environment, Termination};
use transam_models::Dynamics;
use transam_models::data::Transitions;
use transam_models::dynamics::Batch;
use transam_sim::{ACTION_DIM, PegInHoleSim, STATE_DIM, SimConfig};

mod pilot;

#[derive(Debug, Parser)]
struct Args {
    #[command(flatten)]
    pilot: pilot::PilotArgs,
    /// Print every stop episode's replay to stderr, one line per step before the stop:
    /// contact, largest spring deflection, peg angle error, peg-to-hole distance, action.
    #[arg(long)]
    trace: bool,
}

/// Five levels per action dimension over the bounds: 125 actions, row-major.
fn action_grid(env: &PegInHoleSim) -> Vec<f32> {
    let spec = env.spec();
    let level = |i: usize, j: usize| {
        let (lo, hi) = (spec.action_low[i], spec.action_high[i]);
        lo + (hi - lo) * j as f32 / 4.0
    };
    let mut grid = Vec::with_capacity(125 * ACTION_DIM);
    for x in 0..5 {
        for y in 0..5 {
            for w in 0..5 {
                grid.extend([level(0, x), level(1, y), level(2, w)]);
            }
        }
    }
    grid
}

/// What the real scene and the model say about the actions at the state before a stop.
struct Avoidance {
    /// Grid actions that the real scene steps without a safety stop.
    real_safe: usize,
    /// Grid actions that no member predicts as a stop.
    model_safe: usize,
    /// Where the stop happened.
    place: StopPlace,
}

/// The replay's view of the moments before a stop.
#[derive(Debug, Clone, Copy, Default)]
struct StopPlace {
    /// Consecutive steps before the stopping one that ended with the peg in contact.
    contact_run: usize,
    /// The largest spring deflection (su) in the state before the stop.
    deflection: f64,
    /// The peg's bottom-centre before the stop in the hole frame: along the surface
    /// from the hole's axis, and along its normal (above the entrance: > 0).
    along: f32,
    above: f32,
}

/// Mean of [`StopPlace`] fields over a group of stops, printed as one line.
#[derive(Debug, Default)]
struct PlaceStats {
    n: usize,
    first_touch: usize,
    contact_run: f64,
    deflection: f64,
    at_hole: usize,
    in_hole: usize,
}

impl PlaceStats {
    fn add(&mut self, p: &StopPlace) {
        self.n += 1;
        self.first_touch += usize::from(p.contact_run == 0);
        self.contact_run += p.contact_run as f64;
        self.deflection += p.deflection;
        // Within the hole's half-width plus the peg's: the lips or the hole itself.
        self.at_hole += usize::from(p.along.abs() < 0.25);
        self.in_hole += usize::from(p.above < 0.0);
    }

    fn line(&self, what: &str) -> String {
        let n = self.n.max(1) as f64;
        format!(
            "{what}: {} stops; at first touch (no contact the step before) {}, mean contact run before the stop {:.1} steps, mean deflection before it {:.3} su, peg within 0.25 su of the hole axis {}, of them below the entrance (in the hole) {}",
            self.n,
            self.first_touch,
            self.contact_run / n,
            self.deflection / n,
            self.at_hole,
            self.in_hole
        )
    }
}

/// One episode of a session's buffer.
struct Episode {
    session: u64,
    /// 0-based episode index.
    e: usize,
    /// Its transitions in the buffer.
    rows: std::ops::Range<usize>,
}

/// Replays `episode` up to the state before its last transition and tries every grid
/// action there, in the scene and with every member of `model`; with `trace`, prints the
/// replay's steps to stderr.
fn avoidance(
    env: &mut PegInHoleSim,
    model: &mut dyn Dynamics,
    buf: &Transitions,
    episode: Episode,
    grid: &[f32],
    trace: bool,
) -> Result<Avoidance> {
    let Episode { session, e, rows } = episode;
    let mut state = env.reset(episode_env_seed(session, e))?;
    let mut place = StopPlace::default();
    for r in rows.start..rows.end - 1 {
        let action = &buf.actions[r * ACTION_DIM..(r + 1) * ACTION_DIM];
        let step = env.step(action)?;
        place.contact_run = if step.info.contact {
            place.contact_run + 1
        } else {
            0
        };
        let raw = |name: &str| pilot::raw(&step.info, name).unwrap_or(0.0);
        place.deflection = raw("max_spring_deflection");
        if trace {
            eprintln!(
                "seed {session} episode {} step {}: contact {} deflection {:.3} peg angle error {:+.3} peg to hole {:.3} action {:+.2} {:+.2} {:+.2}",
                e + 1,
                r - rows.start + 1,
                u8::from(step.info.contact),
                place.deflection,
                raw("peg_angle_error"),
                raw("peg_to_hole"),
                action[0],
                action[1],
                action[2]
            );
        }
        state = step.state;
    }
    let frame = env.hole_frame();
    let peg = [state[6], state[7]];
    place.along = peg[0] * frame.t[0] + peg[1] * frame.t[1];
    place.above = peg[0] * frame.n[0] + peg[1] * frame.n[1];
    let last = rows.end - 1;
    if state[..] != buf.states[last * STATE_DIM..(last + 1) * STATE_DIM] {
        bail!(
            "session {session} episode {}: the replay left the recorded states",
            e + 1
        );
    }
    let n = grid.len() / ACTION_DIM;
    let snapshot = env.snapshot()?;
    let mut real_safe = 0;
    for a in grid.chunks_exact(ACTION_DIM) {
        let step = env.step(a)?;
        real_safe += usize::from(!matches!(
            step.info.termination,
            Some(Termination::Safety { .. })
        ));
        env.restore(&snapshot)?;
    }
    let states: Vec<f32> = state.iter().copied().cycle().take(n * STATE_DIM).collect();
    let members = model.ensemble_size();
    let mut flagged = vec![false; n];
    let mut next = vec![0.0f32; n * STATE_DIM];
    let mut which = vec![0u32; n];
    let mut ends = vec![None; n];
    for m in 0..members {
        which.fill(m as u32);
        let rows: &[u32] = if members > 1 { &which } else { &[] };
        model.predict(Batch::new(&states, grid, rows), &mut next)?;
        env.termination_batch(&states, grid, &next, 1, 0.0, &mut ends)?;
        for (f, end) in flagged.iter_mut().zip(&ends) {
            *f |= end.is_some_and(|c| c < 0.0);
        }
    }
    Ok(Avoidance {
        real_safe,
        model_safe: flagged.iter().filter(|f| !**f).count(),
        place,
    })
}

fn main() -> Result<()> {
    let Args { pilot: args, trace } = Args::parse();
    let pilot::Pilot {
        loaded,
        ids,
        method,
    } = args.load()?;
    println!(
        "phi {:+.2}, {} sources, {method:?}; per session: stop transitions, and how many the final model predicts as stops (any member / every member / the mean over members of the share), then the false alarms among the member predictions of the other transitions",
        args.phi,
        loaded.len()
    );
    let (mut all_stops, mut all_any, mut all_false, mut all_other) = (0, 0, 0, 0);
    // Stops avoidable in the scene / that the model saw as avoidable, and the grid shares.
    let (mut real_avoidable, mut model_avoidable, mut real_share, mut model_share) =
        (0, 0, 0.0, 0.0);
    // Where the stops happened, by whether the model they were planned with foresaw them
    // one step ahead (the session's own prequential record).
    let (mut foreseen_places, mut unforeseen_places) =
        (PlaceStats::default(), PlaceStats::default());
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
        // Episode by episode, as the sessions record it, but with the final model.
        let (mut from, mut stops, mut any, mut every, mut share) = (0, 0, 0, 0, 0.0);
        let (mut false_alarms, mut other) = (0, 0);
        let grid = action_grid(&env);
        let cells = (grid.len() / ACTION_DIM) as f64;
        for (e, record) in outcome.result.episodes.iter().enumerate() {
            let rows = from..from + record.steps;
            from = rows.end;
            let stopped = matches!(record.termination, Termination::Safety { .. });
            if stopped {
                let episode = Episode {
                    session: seed,
                    e,
                    rows: rows.clone(),
                };
                let av = avoidance(&mut env, &mut model, &buf, episode, &grid, trace)?;
                real_avoidable += usize::from(av.real_safe > 0);
                model_avoidable += usize::from(av.model_safe > 0);
                real_share += av.real_safe as f64 / cells;
                model_share += av.model_safe as f64 / cells;
                let foreseen = record
                    .foresight
                    .and_then(|f| f.stop_members)
                    .is_some_and(|k| k > 0);
                if foreseen {
                    foreseen_places.add(&av.place);
                } else {
                    unforeseen_places.add(&av.place);
                }
            }
            let f = stop_foresight(
                &mut model,
                &env,
                &buf.states[rows.start * STATE_DIM..rows.end * STATE_DIM],
                &buf.actions[rows.start * ACTION_DIM..rows.end * ACTION_DIM],
                stopped,
                0.0,
            )?;
            if let Some(k) = f.stop_members {
                stops += 1;
                any += usize::from(k > 0);
                every += usize::from(k == f.members);
                share += f64::from(k) / f64::from(f.members);
            }
            false_alarms += f.false_stops as usize;
            other += f.other_predictions as usize;
        }
        let n = buf.len();
        println!(
            "seed {seed}: {stops} stops in {n} transitions; foreseen by any member {any}, by every member {every}, mean share {:.2}; false alarms {false_alarms} of {other} member predictions",
            share / f64::from(stops.max(1))
        );
        all_stops += stops;
        all_any += any;
        all_false += false_alarms;
        all_other += other;
    }
    println!(
        "all: {all_any} of {all_stops} stops foreseen by at least one member ({:.0} %); false alarms {all_false} of {all_other} member predictions ({:.1} %)",
        100.0 * all_any as f64 / all_stops.max(1) as f64,
        100.0 * all_false as f64 / all_other.max(1) as f64
    );
    let stops = all_stops.max(1) as f64;
    println!(
        "at the state before each stop, over a 5x5x5 action grid: avoidable in the scene {real_avoidable} of {all_stops} ({:.0} %, mean share of grid actions that avoid it {:.2}); avoidable by every member of the final model {model_avoidable} of {all_stops} ({:.0} %, share {:.2})",
        100.0 * real_avoidable as f64 / stops,
        real_share / stops,
        100.0 * model_avoidable as f64 / stops,
        model_share / stops
    );
    println!(
        "{}",
        foreseen_places.line("stops the planning model foresaw")
    );
    println!("{}", unforeseen_places.line("stops it did not foresee"));
    Ok(())
}
