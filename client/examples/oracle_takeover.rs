//! Can the exact planner repair what the learned planner entered? (issue 12's hypothesis
//! that a bad first entry into the hole is never repaired.)
//!
//! Runs sessions on the simulator with the learned planner, then, for every planned
//! episode that ended in a safety stop, replays its actions in the simulator and hands the
//! scene to the oracle planner (the same CEM planner over the simulator itself, no model
//! error; `transam sim eval --policy oracle`) at three points:
//!
//! - **start**: the episode's reset (the oracle's own episode, for comparison);
//! - **entry**: the state after the first step that ended in contact;
//! - **jam**: the state before the stopping step.
//!
//! The oracle then plans every remaining step of the episode (the step limit is the
//! episode's, so it has the steps the learned planner had left). Where it succeeds from
//! the entry, the entry was repairable and the learned planner failed to repair it; where
//! it stops or runs out of steps too, the entry itself was the failure. The same for the
//! jam. For each takeover it records the outcome, the steps it took, and how often the
//! peg left contact and came back (a retreat and retry).
//!
//! `--oracle-horizon H` lets the oracle see further than the learned planner did (does an
//! exact planner that looks further ahead back off and retry?), and `--at entry` limits the
//! takeovers to the points named.
//!
//! ```sh
//! cargo run --release -p transam --example oracle_takeover -- --phi 0.3 \
//!     --sources S/sim-m06.safetensors,S/sim-p06.safetensors --seeds 4
//! ```

use anyhow::{Result, bail};
use clap::Parser;
use transam::mbrl::episode_env_seed;
use transam::oracle::OraclePlanner;
use transam_env::{Environment, Termination};
use transam_sim::{ACTION_DIM, PegInHoleSim, SimConfig};

mod pilot;
use pilot::{Pilot, PilotArgs, two_at_a_time};

#[derive(Debug, Parser)]
struct Args {
    #[command(flatten)]
    pilot: PilotArgs,
    /// The oracle's horizon (default: the session's `--horizon`, the learned planner's).
    /// A longer one asks whether an exact planner that sees further backs off and retries.
    #[arg(long)]
    oracle_horizon: Option<usize>,
    /// Where the oracle takes over, comma-separated (default: all three).
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [Point::Start, Point::Entry, Point::Jam])]
    at: Vec<Point>,
}

/// Where the oracle takes over a stopped episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Point {
    Start,
    Entry,
    Jam,
}

/// One takeover's outcome.
#[derive(Debug, Clone, Copy)]
struct Takeover {
    point: Point,
    /// The episode step the oracle planned first (1-based).
    from_step: usize,
    success: bool,
    stopped: bool,
    /// Steps the oracle took until the episode ended.
    steps: usize,
    /// Times the peg left contact and touched again under the oracle.
    retries: usize,
    /// The oracle's own entry, when it took over before contact.
    entry: Option<Entry>,
}

/// The state of the first step that ended in contact.
#[derive(Debug, Clone, Copy)]
struct Entry {
    /// Steps up to and including it.
    step: usize,
    /// The peg's angle from the hole axis (rad): gripper angle − φ.
    angle_error: f32,
    /// The peg bottom's distance from the hole axis, along the surface (su).
    offset: f32,
}

/// A planned episode of the learned planner: how it ended and how it entered.
#[derive(Debug, Clone, Copy)]
struct Planned {
    success: bool,
    stopped: bool,
    entry: Option<Entry>,
}

fn entry_of(env: &PegInHoleSim, step: usize, s: &transam_env::Step) -> Entry {
    let frame = env.hole_frame();
    Entry {
        step,
        angle_error: pilot::raw(&s.info, "peg_angle_error").map_or(f32::NAN, |v| v as f32),
        offset: s.state[6] * frame.t[0] + s.state[7] * frame.t[1],
    }
}

/// Replays `actions` (the first `upto` of them) from the episode's reset, then lets the
/// oracle plan every step until the episode ends.
fn take_over(
    env: &mut PegInHoleSim,
    judge: &PegInHoleSim,
    args: &Args,
    (session, e): (u64, usize),
    actions: &[f32],
    upto: usize,
    point: Point,
) -> Result<Takeover> {
    let seed = episode_env_seed(session, e);
    let mut state = env.reset(seed)?;
    let mut in_contact = false;
    for a in actions[..upto * ACTION_DIM].chunks_exact(ACTION_DIM) {
        let step = env.step(a)?;
        if step.done {
            bail!(
                "session {session} episode {}: the replay ended early",
                e + 1
            );
        }
        in_contact = step.info.contact;
        state = step.state;
    }
    // The session's planner settings at the driver's own limits, as `sim eval` runs it.
    let mut cem = args.pilot.session.planner.cem();
    cem.horizon = args.oracle_horizon.unwrap_or(cem.horizon);
    let mut oracle = OraclePlanner::new(judge, &cem, seed, 0.0)?;
    let (mut steps, mut retries, mut entry) = (0, 0, None);
    // The peg has touched before the takeover at every point but the start.
    let mut touched = point != Point::Start;
    loop {
        let action = oracle.act(env, &state)?;
        let step = env.step(&action)?;
        steps += 1;
        if step.info.contact && !in_contact {
            if touched {
                retries += 1;
            } else {
                entry = Some(entry_of(env, upto + steps, &step));
            }
            touched = true;
        }
        in_contact = step.info.contact;
        state = step.state;
        if step.done {
            return Ok(Takeover {
                point,
                from_step: upto + 1,
                success: step.info.success,
                stopped: matches!(step.info.termination, Some(Termination::Safety { .. })),
                steps,
                retries,
                entry,
            });
        }
    }
}

/// The episode's first step that ended in contact, replayed.
fn first_contact(env: &mut PegInHoleSim, seed: u64, actions: &[f32]) -> Result<Option<Entry>> {
    env.reset(seed)?;
    for (i, a) in actions.chunks_exact(ACTION_DIM).enumerate() {
        let step = env.step(a)?;
        if step.info.contact {
            return Ok(Some(entry_of(env, i + 1, &step)));
        }
    }
    Ok(None)
}

/// Runs session `seed` with the learned planner and the oracle's takeovers of its stops.
fn session(args: &Args, pilot: &Pilot, seed: u64) -> Result<(Vec<Planned>, Vec<Takeover>)> {
    let (mut env, outcome) = pilot.session(&args.pilot, SimConfig::default(), seed)?;
    let judge = PegInHoleSim::new(SimConfig::default(), args.pilot.phi)?;
    let random_episodes = args.pilot.session.random_episodes;
    let buf = outcome.buffer;
    let mut from = 0;
    let (mut planned, mut out) = (Vec::new(), Vec::new());
    for (e, record) in outcome.result.episodes.iter().enumerate() {
        let rows = from..from + record.steps;
        from = rows.end;
        if e < random_episodes {
            continue;
        }
        let actions = &buf.actions[rows.start * ACTION_DIM..rows.end * ACTION_DIM];
        let entry = first_contact(&mut env, episode_env_seed(seed, e), actions)?;
        let stopped = matches!(record.termination, Termination::Safety { .. });
        planned.push(Planned {
            success: record.success,
            stopped,
            entry,
        });
        let (true, Some(entry)) = (stopped, entry) else {
            continue;
        };
        let jam = record.steps - 1;
        for (point, upto) in [
            (Point::Start, 0),
            (Point::Entry, entry.step.min(jam)),
            (Point::Jam, jam),
        ] {
            if !args.at.contains(&point) {
                continue;
            }
            out.push(take_over(
                &mut env,
                &judge,
                args,
                (seed, e),
                actions,
                upto,
                point,
            )?);
        }
    }
    eprintln!("session seed {seed}: {} takeovers", out.len());
    Ok((planned, out))
}

fn main() -> Result<()> {
    let args = Args::parse();
    let pilot = args.pilot.load()?;
    if args.oracle_horizon == Some(0) {
        bail!("--oracle-horizon must be at least 1");
    }
    let seeds: Vec<u64> = (0..args.pilot.seeds).collect();
    let (mut all_planned, mut all) = (Vec::new(), Vec::new());
    for (planned, takeovers) in two_at_a_time(&seeds, &|seed| session(&args, &pilot, seed))? {
        all_planned.extend(planned);
        all.extend(takeovers);
    }
    let horizon = args
        .oracle_horizon
        .map_or(String::new(), |h| format!(" (oracle horizon {h})"));
    println!(
        "phi {:+.2}, {} sources: the oracle planner takes over each stopped planned episode{horizon}",
        args.pilot.phi,
        pilot.loaded.len()
    );
    println!(
        "| takeover at | episodes | oracle succeeds | stops | step limit | mean steps to success | mean episode step taken over | with a retreat and retry |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (point, name) in [
        (Point::Start, "start (the oracle's own episode)"),
        (Point::Entry, "entry (first contact)"),
        (Point::Jam, "jam (state before the stop)"),
    ] {
        if !args.at.contains(&point) {
            continue;
        }
        let sel: Vec<&Takeover> = all.iter().filter(|t| t.point == point).collect();
        let n = sel.len();
        let succ: Vec<&&Takeover> = sel.iter().filter(|t| t.success).collect();
        let stops = sel.iter().filter(|t| t.stopped).count();
        let mean = |v: &mut dyn Iterator<Item = usize>, k: usize| {
            if k == 0 {
                f64::NAN
            } else {
                v.sum::<usize>() as f64 / k as f64
            }
        };
        println!(
            "| {name} | {n} | {} | {stops} | {} | {:.1} | {:.1} | {} |",
            succ.len(),
            n - succ.len() - stops,
            mean(&mut succ.iter().map(|t| t.steps), succ.len()),
            mean(&mut sel.iter().map(|t| t.from_step), n),
            sel.iter().filter(|t| t.retries > 0).count()
        );
    }
    println!();
    println!("Entries: the first step that ended in contact, by how the episode ended");
    println!(
        "| episodes | planner | n | with contact | mean step of entry | mean abs. peg angle from the axis (rad) | mean abs. offset from the axis (su) |"
    );
    println!("|---|---|---|---|---|---|---|");
    let entries = |who: &str, what: &str, e: &mut dyn Iterator<Item = Option<Entry>>| {
        let v: Vec<Option<Entry>> = e.collect();
        let got: Vec<Entry> = v.iter().flatten().copied().collect();
        let mean = |f: &dyn Fn(&Entry) -> f32, digits: usize| {
            if got.is_empty() {
                "—".to_string()
            } else {
                let m = got.iter().map(f).sum::<f32>() / got.len() as f32;
                format!("{m:.digits$}")
            }
        };
        println!(
            "| {what} | {who} | {} | {} | {} | {} | {} |",
            v.len(),
            got.len(),
            mean(&|e| e.step as f32, 1),
            mean(&|e| e.angle_error.abs(), 3),
            mean(&|e| e.offset.abs(), 3),
        );
    };
    let learned = "learned";
    entries(
        learned,
        "succeeded",
        &mut all_planned.iter().filter(|p| p.success).map(|p| p.entry),
    );
    entries(
        learned,
        "safety stop",
        &mut all_planned.iter().filter(|p| p.stopped).map(|p| p.entry),
    );
    entries(
        learned,
        "step limit",
        &mut all_planned
            .iter()
            .filter(|p| !p.success && !p.stopped)
            .map(|p| p.entry),
    );
    entries(
        "oracle, same resets",
        "the stopped ones'",
        &mut all
            .iter()
            .filter(|t| t.point == Point::Start)
            .map(|t| t.entry),
    );
    Ok(())
}
