//! Does the positions-only state leave out what the model needs? (issue 12: the stops are
//! decided at the entry into the hole, and the learned planner enters 2–4× worse aligned
//! than the exact planner from the same resets.)
//!
//! The simulator's state is eight positions; the gripper hangs on 5 Hz springs, so where
//! it goes next also depends on how it is moving now, which the state does not carry.
//! This example measures how much that costs the model, on the data the learned planner
//! collects:
//!
//! 1. it runs the pilot's sessions (the learned planner, as `transam run` does);
//! 2. it replays every episode in the simulator and records, before each step, what the
//!    state leaves out: the gripper's velocity, and the previous action (the kinematic
//!    wrist's velocity, which a controller knows anyway);
//! 3. leaving one session out at a time, it trains the same ensemble (the auxiliary
//!    model's architecture and training) on the other sessions' transitions with five
//!    inputs, and scores each on the held-out session's transitions:
//!    - `positions`: the state as it is (D = 8);
//!    - `+ last action`: the state and the previous action (D = 11);
//!    - `+ last change`: the state and its change over the previous step (D = 16), the
//!      finite-difference velocity any cell can compute;
//!    - `+ gripper velocity`: the state and the gripper's true velocity (D = 11), which a
//!      cell with the wrist's pose tracked at a higher rate could estimate;
//!    - `+ both`: the previous action and the gripper's velocity (D = 14): everything the
//!      scene holds but its contacts.
//!
//! Each is scored on the eight positions of the next state only (the extra inputs' own
//! next values are predicted but not scored): the one-step MSE (su²) and the RMS error of
//! the peg's angle (rad, from the gripper centroid and the peg's bottom) — the quantity
//! the entry needs within about 0.04 rad — in free space, at the step that enters contact,
//! and in contact.
//!
//! ```sh
//! cargo run --release -p transam --example velocity_information -- --phi 0.3 \
//!     --sources S/sim-m06.safetensors,S/sim-p06.safetensors --seeds 4
//! ```

use anyhow::{Result, bail};
use clap::Parser;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use transam::mbrl::episode_env_seed;
use transam_env::Environment;
use transam_models::data::Transitions;
use transam_models::dynamics::Batch;
use transam_models::ensemble::{Ensemble, EnsembleConfig};
use transam_sim::{ACTION_DIM, STATE_DIM, SimConfig};

mod pilot;
use pilot::{Pilot, PilotArgs, two_at_a_time};

#[derive(Debug, Parser)]
struct Args {
    #[command(flatten)]
    pilot: PilotArgs,
    /// Training epochs of each held-out fit (over all the other sessions' transitions).
    #[arg(long, default_value_t = 100)]
    fit_epochs: usize,
}

/// One transition of a replayed episode with what the state leaves out.
#[derive(Debug, Clone)]
struct Row {
    state: [f32; STATE_DIM],
    action: [f32; ACTION_DIM],
    next: [f32; STATE_DIM],
    /// The previous action (zero at an episode's first step: the wrist starts at rest).
    last_action: [f32; ACTION_DIM],
    /// The state one step before (`state` itself at the first step).
    last_state: [f32; STATE_DIM],
    /// The gripper's velocity before the step, and after it (for the next row's target).
    gripper_velocity: [f32; 3],
    next_gripper_velocity: [f32; 3],
    contact_before: bool,
    contact_after: bool,
}

/// The model inputs compared: what is appended to the eight positions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Input {
    Positions,
    LastAction,
    LastChange,
    GripperVelocity,
    Both,
}

const INPUTS: [Input; 5] = [
    Input::Positions,
    Input::LastAction,
    Input::LastChange,
    Input::GripperVelocity,
    Input::Both,
];

impl Input {
    fn name(self) -> &'static str {
        match self {
            Input::Positions => "positions (D = 8)",
            Input::LastAction => "+ last action (D = 11)",
            Input::LastChange => "+ last change (D = 16)",
            Input::GripperVelocity => "+ gripper velocity (D = 11)",
            Input::Both => "+ both (D = 14)",
        }
    }

    fn dim(self) -> usize {
        STATE_DIM
            + match self {
                Input::Positions => 0,
                Input::LastAction | Input::GripperVelocity => 3,
                Input::LastChange => STATE_DIM,
                Input::Both => 6,
            }
    }

    /// The augmented state before and after the row's step.
    fn states(self, r: &Row) -> (Vec<f32>, Vec<f32>) {
        let (mut s, mut n) = (r.state.to_vec(), r.next.to_vec());
        match self {
            Input::Positions => {}
            Input::LastAction => {
                s.extend_from_slice(&r.last_action);
                n.extend_from_slice(&r.action);
            }
            Input::LastChange => {
                s.extend(r.state.iter().zip(&r.last_state).map(|(a, b)| a - b));
                n.extend(r.next.iter().zip(&r.state).map(|(a, b)| a - b));
            }
            Input::GripperVelocity => {
                s.extend_from_slice(&r.gripper_velocity);
                n.extend_from_slice(&r.next_gripper_velocity);
            }
            Input::Both => {
                s.extend_from_slice(&r.last_action);
                s.extend_from_slice(&r.gripper_velocity);
                n.extend_from_slice(&r.action);
                n.extend_from_slice(&r.next_gripper_velocity);
            }
        }
        (s, n)
    }
}

/// Where a transition is: the subsets the errors are reported on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Free,
    Entering,
    Contact,
}

impl Row {
    fn phase(&self) -> Phase {
        match (self.contact_before, self.contact_after) {
            (false, false) => Phase::Free,
            (false, true) => Phase::Entering,
            _ => Phase::Contact,
        }
    }
}

/// The peg's angle from the world's vertical (rad), from the gripper centroid and the peg
/// bottom (the peg axis passes through both).
fn peg_angle(s: &[f32]) -> f32 {
    let (dx, dy) = (s[6] - s[4], s[7] - s[5]);
    dx.atan2(-dy)
}

/// Runs session `seed` and replays its episodes, recording what the state leaves out.
fn session_rows(args: &PilotArgs, pilot: &Pilot, seed: u64) -> Result<Vec<Row>> {
    let (mut env, outcome) = pilot.session(args, SimConfig::default(), seed)?;
    let buf = outcome.buffer;
    let mut rows = Vec::with_capacity(buf.len());
    let mut from = 0;
    for (e, record) in outcome.result.episodes.iter().enumerate() {
        let first = env.reset(episode_env_seed(seed, e))?;
        let mut state = [0.0f32; STATE_DIM];
        state.copy_from_slice(&first);
        let (mut last_state, mut last_action) = (state, [0.0f32; ACTION_DIM]);
        let mut velocity = env.gripper_velocity()?;
        let mut contact = false;
        for i in from..from + record.steps {
            let Some((s, a, s_next)) = buf.row(i) else {
                bail!("session {seed}: the buffer ends before episode {}", e + 1);
            };
            if s != state {
                bail!("session {seed} episode {}: the replay diverged", e + 1);
            }
            let step = env.step(a)?;
            if step.state != s_next {
                bail!("session {seed} episode {}: the replay diverged", e + 1);
            }
            let next_velocity = env.gripper_velocity()?;
            let mut action = [0.0f32; ACTION_DIM];
            action.copy_from_slice(a);
            let mut next = [0.0f32; STATE_DIM];
            next.copy_from_slice(&step.state);
            rows.push(Row {
                state,
                action,
                next,
                last_action,
                last_state,
                gripper_velocity: velocity,
                next_gripper_velocity: next_velocity,
                contact_before: contact,
                contact_after: step.info.contact,
            });
            (last_state, last_action, state) = (state, action, next);
            velocity = next_velocity;
            contact = step.info.contact;
        }
        from += record.steps;
    }
    eprintln!("session seed {seed}: {} transitions", rows.len());
    Ok(rows)
}

/// Squared errors of one held-out prediction, summed per phase.
#[derive(Debug, Clone, Copy, Default)]
struct Score {
    n: usize,
    sq: f64,
    angle_sq: f64,
}

/// Trains the input's ensemble on `train` and scores it on `test` (one entry per phase).
fn fit_and_score(
    input: Input,
    train: &[&Row],
    test: &[&Row],
    epochs: usize,
    seed: u64,
) -> Result<[Score; 3]> {
    let d = input.dim();
    let mut data = Transitions::new(d, ACTION_DIM);
    for r in train {
        let (s, n) = input.states(r);
        data.push(&s, &r.action, &n)?;
    }
    let config = EnsembleConfig::default();
    let mut model = Ensemble::new(d, ACTION_DIM, &config, seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7665_6c6f);
    model.train(&data, epochs, &mut rng)?;
    let (mut states, mut actions) = (Vec::new(), Vec::new());
    for r in test {
        states.extend(input.states(r).0);
        actions.extend_from_slice(&r.action);
    }
    let mut deltas = vec![0.0f32; states.len()];
    model.predict_deltas(Batch::mean(&states, &actions), &mut deltas)?;
    let mut scores = [Score::default(); 3];
    for (k, r) in test.iter().enumerate() {
        let mut predicted = [0.0f32; STATE_DIM];
        for (j, p) in predicted.iter_mut().enumerate() {
            *p = r.state[j] + deltas[k * d + j];
        }
        let score = &mut scores[r.phase() as usize];
        score.n += 1;
        score.sq += predicted
            .iter()
            .zip(&r.next)
            .map(|(p, t)| f64::from(p - t).powi(2))
            .sum::<f64>()
            / STATE_DIM as f64;
        score.angle_sq += f64::from(peg_angle(&predicted) - peg_angle(&r.next)).powi(2);
    }
    Ok(scores)
}

fn main() -> Result<()> {
    let args = Args::parse();
    let pilot = args.pilot.load()?;
    if args.pilot.seeds < 2 {
        bail!("--seeds must be at least 2: each session is scored by a model of the others");
    }
    if args.fit_epochs == 0 {
        bail!("--fit-epochs must be at least 1");
    }
    let seeds: Vec<u64> = (0..args.pilot.seeds).collect();
    let sessions = two_at_a_time(&seeds, &|seed| session_rows(&args.pilot, &pilot, seed))?;
    let all: usize = sessions.iter().map(Vec::len).sum();
    let count = |p: Phase| sessions.iter().flatten().filter(|r| r.phase() == p).count();
    println!(
        "phi {:+.2}, {} sources, {} sessions: {all} transitions ({} in free space, {} entering contact, {} in contact); \
         each session scored by a model of the others ({} epochs)",
        args.pilot.phi,
        pilot.loaded.len(),
        sessions.len(),
        count(Phase::Free),
        count(Phase::Entering),
        count(Phase::Contact),
        args.fit_epochs
    );
    println!(
        "| model input | MSE free (su²) | entering contact | in contact | all | peg angle RMS free (rad) | entering contact | in contact | all |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for input in INPUTS {
        let mut total = [Score::default(); 3];
        for (held, test) in sessions.iter().enumerate() {
            let train: Vec<&Row> = sessions
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != held)
                .flat_map(|(_, rows)| rows.iter())
                .collect();
            let test: Vec<&Row> = test.iter().collect();
            let scores = fit_and_score(input, &train, &test, args.fit_epochs, held as u64)?;
            for (t, s) in total.iter_mut().zip(scores) {
                t.n += s.n;
                t.sq += s.sq;
                t.angle_sq += s.angle_sq;
            }
        }
        let all = total.iter().fold(Score::default(), |a, s| Score {
            n: a.n + s.n,
            sq: a.sq + s.sq,
            angle_sq: a.angle_sq + s.angle_sq,
        });
        let mse = |s: &Score| {
            if s.n == 0 {
                "—".to_string()
            } else {
                format!("{:.2e}", s.sq / s.n as f64)
            }
        };
        let angle = |s: &Score| {
            if s.n == 0 {
                "—".to_string()
            } else {
                format!("{:.4}", (s.angle_sq / s.n as f64).sqrt())
            }
        };
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            input.name(),
            mse(&total[0]),
            mse(&total[1]),
            mse(&total[2]),
            mse(&all),
            angle(&total[0]),
            angle(&total[1]),
            angle(&total[2]),
            angle(&all),
        );
        eprintln!("{}: done", input.name());
    }
    Ok(())
}
