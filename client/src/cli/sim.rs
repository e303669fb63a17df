//! `transam sim ...`: render the simulator's scene, measure its speed, and evaluate the
//! reference policies.

use std::path::PathBuf;
use std::time::Instant;

use crate::cli::common::{PlannerArgs, SessionArgs};
use crate::experiment::run::Progress;
use crate::mbrl::{Method, run_session};
use crate::oracle::OraclePlanner;
use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use rayon::prelude::*;
use transam_env::{Environment, Termination};
use transam_sim::render::{Pixmap, View, draw_scene, encode_png, side_by_side, write_gif};
use transam_sim::{
    EpisodeSummary, PAPER_PHIS, PegInHoleSim, RandomPolicy, ScriptedController, SimConfig,
    StraightToHole, run_episode,
};

#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Draw an episode: a PNG of the last frame with the peg's path, or a GIF of every step.
    Render(RenderArgs),
    /// Environment steps per second on one thread, and the cost of a reset.
    Bench(BenchArgs),
    /// Success rate of a reference policy over many episodes per φ.
    Eval(EvalArgs),
    /// How hard the task is for learning: the scratch baseline's first-success episode per
    /// φ (real MBRL sessions) and the random policy's success rate — the tuning check of
    /// docs/simulator.md.
    Difficulty(DifficultyArgs),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PolicyKind {
    /// The hand-written insertion controller (uses the true state and φ).
    Scripted,
    /// Uniform random actions within the bounds.
    Random,
    /// Naive: peg straight at the hole, wrist never turned.
    Straight,
    /// The CEM-MPC planner with a perfect model: its imagined rollouts run in the
    /// simulator itself, from a snapshot of the scene (what planning could do if the
    /// learned model made no error). Slow: seconds per step.
    Oracle,
}

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Hole orientation(s) φ in rad; several (comma-separated) are drawn side by side.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "0.3"
    )]
    phi: Vec<f64>,
    /// Episode seed (initial arm position; the random policy's stream is derived from it).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, value_enum, default_value_t = PolicyKind::Scripted)]
    policy: PolicyKind,
    /// Control steps to run at most (default: the episode length).
    #[arg(long)]
    steps: Option<usize>,
    /// Output file: `.png` (final frame with the path) or `.gif` (every step).
    #[arg(long)]
    out: PathBuf,
    /// Simulator constants as JSON (a `SimConfig`); default: the built-in defaults.
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Hole orientation φ (rad).
    #[arg(long, default_value_t = 0.3, allow_hyphen_values = true)]
    phi: f64,
    /// Environment steps to time (random actions, episodes reset as they end).
    #[arg(long, default_value_t = 20_000)]
    steps: usize,
    /// Resets to time.
    #[arg(long, default_value_t = 500)]
    resets: usize,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    #[arg(long, value_enum, default_value_t = PolicyKind::Random)]
    policy: PolicyKind,
    /// Episodes per φ (seeds 0..N).
    #[arg(long, default_value_t = 200)]
    episodes: u64,
    /// Hole orientations (rad); default: the paper's seven.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    phi: Vec<f64>,
    /// Simulator constants as JSON (a `SimConfig`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The oracle's planner (the sessions' defaults; other policies ignore these).
    #[command(flatten)]
    planner: PlannerArgs,
    /// Worker threads for the oracle's episodes, which run in parallel (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
pub struct DifficultyArgs {
    /// Hole orientations (rad); default: the paper's seven.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    phi: Vec<f64>,
    /// Scratch sessions per φ (session seeds 0..N, as the experiments' baseline).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Random-policy episodes per φ (seeds 0..N).
    #[arg(long, default_value_t = 200)]
    random_trials: u64,
    /// Simulator constants as JSON (a `SimConfig`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Worker threads for parallel sessions (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    #[command(flatten)]
    session: SessionArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: SimCommand) -> anyhow::Result<()> {
    match cmd {
        SimCommand::Render(args) => render(args),
        SimCommand::Bench(args) => bench(args),
        SimCommand::Eval(args) => eval(args),
        SimCommand::Difficulty(args) => difficulty(args),
    }
}

fn load_config(path: Option<&PathBuf>) -> anyhow::Result<SimConfig> {
    match path {
        None => Ok(SimConfig::default()),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading simulator config {}", p.display()))?;
            let config: SimConfig = serde_json::from_str(&text)
                .with_context(|| format!("parsing simulator config {}", p.display()))?;
            config.validate()?;
            Ok(config)
        }
    }
}

/// The φ list given on the command line, or the paper's seven.
fn phis_or_paper(given: &[f64]) -> Vec<f64> {
    if given.is_empty() {
        PAPER_PHIS.to_vec()
    } else {
        given.to_vec()
    }
}

/// Seed of the random policy's action stream for episode `seed` (kept apart from the
/// initial-position stream).
fn policy_seed(seed: u64) -> u64 {
    seed ^ 0x9e37_79b9_7f4a_7c15
}

enum Policy {
    Scripted(ScriptedController),
    Random(Box<RandomPolicy>),
    Straight(StraightToHole),
}

impl Policy {
    fn new(kind: PolicyKind, sim: &PegInHoleSim, seed: u64) -> anyhow::Result<Self> {
        Ok(match kind {
            PolicyKind::Scripted => Policy::Scripted(ScriptedController::new(sim)),
            PolicyKind::Random => {
                Policy::Random(Box::new(RandomPolicy::new(sim.spec(), policy_seed(seed))))
            }
            PolicyKind::Straight => Policy::Straight(StraightToHole::new(sim)),
            // The oracle plans over the scene itself (`oracle_episode`), in `sim eval` only.
            PolicyKind::Oracle => bail!(
                "--policy oracle is evaluated by `transam sim eval`; \
                 render a scripted, random or straight episode here"
            ),
        })
    }
    fn act(&mut self, state: &[f32]) -> [f32; 3] {
        match self {
            Policy::Scripted(c) => c.act(state),
            Policy::Straight(c) => c.act(state),
            Policy::Random(r) => {
                let mut a = [0.0; 3];
                r.act_into(&mut a);
                a
            }
        }
    }
}

fn render(args: RenderArgs) -> anyhow::Result<()> {
    let config = load_config(args.config.as_ref())?;
    let ext = args
        .out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let gif = match ext.as_deref() {
        Some("png") => false,
        Some("gif") => true,
        _ => bail!("--out must end in .png or .gif, got {}", args.out.display()),
    };
    if args.phi.is_empty() {
        bail!("--phi needs at least one value");
    }
    let view = View::default();
    // frames[panel][step]
    let mut panels: Vec<Vec<Pixmap>> = Vec::new();
    for &phi in &args.phi {
        let mut sim = PegInHoleSim::new(config.clone(), phi)?;
        let frame = sim.hole_frame();
        let mut policy = Policy::new(args.policy, &sim, args.seed)?;
        let mut state = sim.reset(args.seed)?;
        let steps = args.steps.unwrap_or(sim.spec().max_steps);
        let mut path = vec![[state[6], state[7]]];
        let mut frames = Vec::new();
        if gif {
            frames.push(draw_scene(&view, &sim.geometry()?, &frame, &path)?);
        }
        let mut ending = None;
        for _ in 0..steps {
            let action = policy.act(&state);
            let step = sim.step(&action)?;
            state = step.state;
            path.push([state[6], state[7]]);
            if gif {
                frames.push(draw_scene(&view, &sim.geometry()?, &frame, &path)?);
            }
            if step.done {
                ending = step.info.termination;
                break;
            }
        }
        if !gif {
            frames.push(draw_scene(&view, &sim.geometry()?, &frame, &path)?);
        }
        eprintln!(
            "phi {phi:+.2} seed {}: {} steps, ended {}, final peg-to-hole {:.3} su",
            args.seed,
            sim.steps_taken(),
            describe_ending(ending.as_ref()),
            sim.peg_to_hole(&state)
        );
        panels.push(frames);
    }
    if gif {
        // Panels side by side; shorter episodes hold their last frame.
        let longest = panels.iter().map(Vec::len).max().unwrap_or(0);
        let mut frames = Vec::with_capacity(longest);
        for t in 0..longest {
            let row: Vec<_> = panels
                .iter()
                .filter_map(|p| p.get(t).or_else(|| p.last()).cloned())
                .collect();
            frames.push(side_by_side(&row)?);
        }
        let file = std::fs::File::create(&args.out)
            .with_context(|| format!("creating {}", args.out.display()))?;
        let delay_cs = (config.control_period() * 100.0)
            .round()
            .clamp(1.0, 65535.0) as u16;
        write_gif(std::io::BufWriter::new(file), &frames, delay_cs)?;
    } else {
        let row: Vec<_> = panels.iter().filter_map(|p| p.last().cloned()).collect();
        let image = side_by_side(&row)?;
        std::fs::write(&args.out, encode_png(&image)?)
            .with_context(|| format!("writing {}", args.out.display()))?;
    }
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

fn describe_ending(t: Option<&Termination>) -> String {
    match t {
        None => "not done".into(),
        Some(Termination::Success) => "in success".into(),
        Some(Termination::StepLimit) => "at the step limit".into(),
        Some(Termination::Safety { reason }) => format!("by safety stop ({reason})"),
    }
}

fn bench(args: BenchArgs) -> anyhow::Result<()> {
    if args.steps == 0 || args.resets == 0 {
        bail!("--steps and --resets must be at least 1");
    }
    let mut sim = PegInHoleSim::new(SimConfig::default(), args.phi)?;
    let mut policy = RandomPolicy::new(sim.spec(), 1);
    let mut action = [0.0f32; 3];
    let mut seed = 0u64;
    sim.reset(seed)?;
    // Time steps only: resets inside the loop are timed and subtracted.
    let mut reset_time = 0.0f64;
    let start = Instant::now();
    for _ in 0..args.steps {
        policy.act_into(&mut action);
        let step = sim.step(&action)?;
        if step.done {
            seed += 1;
            let r = Instant::now();
            sim.reset(seed)?;
            reset_time += r.elapsed().as_secs_f64();
        }
    }
    let step_time = start.elapsed().as_secs_f64() - reset_time;
    let start = Instant::now();
    for s in 0..args.resets {
        sim.reset(s as u64)?;
    }
    let per_reset = start.elapsed().as_secs_f64() / args.resets as f64;
    let per_step = step_time / args.steps as f64;
    let physics_steps = sim.config().physics_steps_per_control;
    if args.json {
        let out = serde_json::json!({
            "phi": args.phi,
            "steps": args.steps,
            "steps_per_second": 1.0 / per_step,
            "step_us": per_step * 1e6,
            "box2d_steps_per_env_step": physics_steps,
            "resets": args.resets,
            "reset_us": per_reset * 1e6,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "phi {:+.2}: {} env steps ({} Box2D steps each) at {:.0} steps/s ({:.1} us/step); reset {:.1} us (mean of {})",
            args.phi,
            args.steps,
            physics_steps,
            1.0 / per_step,
            per_step * 1e6,
            per_reset * 1e6,
            args.resets
        );
    }
    Ok(())
}

fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let config = load_config(args.config.as_ref())?;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let phis = phis_or_paper(&args.phi);
    let outcomes = if args.policy == PolicyKind::Oracle {
        oracle_outcomes(&args, &config, &phis)?
    } else {
        let mut all = Vec::with_capacity(phis.len());
        for &phi in &phis {
            let mut sim = PegInHoleSim::new(config.clone(), phi)?;
            all.push(
                (0..args.episodes)
                    .map(|seed| policy_episode(&mut sim, args.policy, seed))
                    .collect::<anyhow::Result<Vec<_>>>()?,
            );
        }
        all
    };
    let mut rows = Vec::new();
    for (&phi, episodes) in phis.iter().zip(&outcomes) {
        let (mut successes, mut safety, mut contact_episodes, mut steps_to_success) =
            (0u64, 0u64, 0u64, 0usize);
        let mut min_distance_sum = 0.0f64;
        for outcome in episodes {
            match outcome.termination {
                Some(Termination::Success) => {
                    successes += 1;
                    steps_to_success += outcome.steps;
                }
                Some(Termination::Safety { .. }) => safety += 1,
                _ => {}
            }
            contact_episodes += u64::from(outcome.touched);
            min_distance_sum += f64::from(outcome.min_distance);
        }
        let n = args.episodes as f64;
        rows.push(serde_json::json!({
            "phi": phi,
            "episodes": args.episodes,
            "successes": successes,
            "success_rate": successes as f64 / n,
            "safety_stops": safety,
            "episodes_with_contact": contact_episodes,
            "mean_min_peg_to_hole": min_distance_sum / n,
            "mean_steps_to_success": if successes > 0 { steps_to_success as f64 / successes as f64 } else { f64::NAN },
        }));
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        println!(
            "policy {:?}, {} episodes per phi (seeds 0..{})",
            args.policy, args.episodes, args.episodes
        );
        println!("   phi  success  safety  contact  mean min dist  steps to success");
        for r in &rows {
            println!(
                "{:+6.2}  {:>7}  {:>6}  {:>7}  {:>13.3}  {:>16.1}",
                r["phi"].as_f64().unwrap_or(f64::NAN),
                format!("{}/{}", r["successes"], r["episodes"]),
                r["safety_stops"].as_u64().unwrap_or(0),
                r["episodes_with_contact"].as_u64().unwrap_or(0),
                r["mean_min_peg_to_hole"].as_f64().unwrap_or(f64::NAN),
                r["mean_steps_to_success"].as_f64().unwrap_or(f64::NAN),
            );
        }
    }
    Ok(())
}

/// A pool of `threads` workers (default: all cores) and the (φ, seed) jobs of `seeds` seeds
/// per φ, in φ-major order — the layout the per-φ summaries slice back out.
fn phi_seed_jobs(
    threads: Option<usize>,
    phis: &[f64],
    seeds: u64,
) -> anyhow::Result<(rayon::ThreadPool, Vec<(f64, u64)>)> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()
        .context("starting the worker threads")?;
    let jobs = phis
        .iter()
        .flat_map(|&phi| (0..seeds).map(move |seed| (phi, seed)))
        .collect();
    Ok((pool, jobs))
}

/// The oracle planner's episodes (seeds 0..N per φ), in parallel: each runs on its own
/// simulator (Box2D worlds stay on their thread), so the order of finishing never changes
/// a result.
fn oracle_outcomes(
    args: &EvalArgs,
    config: &SimConfig,
    phis: &[f64],
) -> anyhow::Result<Vec<Vec<EpisodeSummary>>> {
    let cem = args.planner.cem();
    crate::cli::optimizer::check_planner(&cem)?;
    for &phi in phis {
        transam_sim::check_phi(phi)?;
    }
    let (pool, jobs) = phi_seed_jobs(args.threads, phis, args.episodes)?;
    let progress = Progress::new(jobs.len() as u64, "oracle episodes");
    let done: Vec<EpisodeSummary> = pool.install(|| {
        jobs.par_iter()
            .map(|&(phi, seed)| {
                let mut sim = PegInHoleSim::new(config.clone(), phi)?;
                let judge = PegInHoleSim::new(config.clone(), phi)?;
                let mut planner = OraclePlanner::new(&judge, &cem, policy_seed(seed))?;
                let e = run_episode(&mut sim, seed, |sim, s| planner.act(sim, s))
                    .with_context(|| format!("oracle episode seed {seed} at phi {phi}"))?;
                progress.episode();
                progress.println(&format!(
                    "phi {phi:+.2} seed {seed}: {} steps, ended {}",
                    e.steps,
                    describe_ending(e.termination.as_ref())
                ));
                Ok(e)
            })
            .collect::<anyhow::Result<Vec<_>>>()
    })?;
    progress.finish();
    let per_phi = args.episodes as usize;
    let mut done = done.into_iter();
    Ok(phis
        .iter()
        .map(|_| done.by_ref().take(per_phi).collect())
        .collect())
}

/// Runs one episode of `kind` from episode seed `seed` to its end.
fn policy_episode(
    sim: &mut PegInHoleSim,
    kind: PolicyKind,
    seed: u64,
) -> anyhow::Result<EpisodeSummary> {
    let mut policy = Policy::new(kind, sim, seed)?;
    run_episode(sim, seed, |_, state| Ok(policy.act(state)))
}

/// Random-policy episodes out of `trials` that succeed at `phi`.
fn random_successes(config: &SimConfig, phi: f64, trials: u64) -> anyhow::Result<u64> {
    let mut sim = PegInHoleSim::new(config.clone(), phi)?;
    let mut successes = 0;
    for seed in 0..trials {
        let outcome = policy_episode(&mut sim, PolicyKind::Random, seed)?;
        successes += u64::from(outcome.success);
    }
    Ok(successes)
}

/// The band the tuning requirement asks the scratch baseline's first success to fall in
/// (issue 3: "typically between episodes 4 and 12 of 20").
const TARGET_BAND: std::ops::RangeInclusive<usize> = 4..=12;

fn difficulty(args: DifficultyArgs) -> anyhow::Result<()> {
    let config = load_config(args.config.as_ref())?;
    if args.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let phis = phis_or_paper(&args.phi);
    for &phi in &phis {
        transam_sim::check_phi(phi)?;
    }
    crate::cli::optimizer::check_planner(&args.session.planner.cem())?;
    let (pool, jobs) = phi_seed_jobs(args.threads, &phis, args.seeds)?;
    let progress = Progress::new(
        jobs.len() as u64 * args.session.episodes as u64,
        "difficulty",
    );
    let firsts: Vec<Option<usize>> = pool.install(|| {
        jobs.par_iter()
            .map(|&(phi, seed)| {
                let mut sim = PegInHoleSim::new(config.clone(), phi)?;
                let session = args.session.to_config(Method::Scratch, seed);
                let result = run_session(
                    &mut sim,
                    Vec::new(),
                    &[],
                    &session,
                    None,
                    false,
                    &mut |_| progress.episode(),
                )
                .with_context(|| format!("scratch session seed {seed} at phi {phi}"))?
                .result;
                progress.session(&format!("phi {phi:+.2}"), &result);
                Ok(result.first_success)
            })
            .collect::<anyhow::Result<Vec<_>>>()
    })?;
    progress.finish();
    let randoms = phis
        .par_iter()
        .map(|&phi| random_successes(&config, phi, args.random_trials))
        .collect::<anyhow::Result<Vec<_>>>()?;

    let summarise = |fs: &[Option<usize>]| {
        let succeeded: Vec<f64> = fs.iter().flatten().map(|&f| f as f64).collect();
        serde_json::json!({
            "first_success": fs,
            "mean_first_success": crate::stats::mean(&succeeded),
            "never": fs.iter().filter(|f| f.is_none()).count(),
            "in_band": fs.iter().flatten().filter(|f| TARGET_BAND.contains(f)).count(),
            "before_band": fs.iter().flatten().filter(|f| **f < *TARGET_BAND.start()).count(),
            "sessions": fs.len(),
        })
    };
    let per_seed = args.seeds as usize;
    let rows: Vec<serde_json::Value> = phis
        .iter()
        .enumerate()
        .map(|(i, &phi)| {
            let mut row = summarise(&firsts[i * per_seed..(i + 1) * per_seed]);
            row["phi"] = phi.into();
            row["random_successes"] = randoms[i].into();
            row["random_trials"] = args.random_trials.into();
            row
        })
        .collect();
    let mut all = summarise(&firsts);
    all["random_successes"] = randoms.iter().sum::<u64>().into();
    all["random_trials"] = (args.random_trials * phis.len() as u64).into();
    if args.json {
        let out = serde_json::json!({ "per_phi": rows, "all": all, "config": config });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    let text = |f: &Option<usize>| f.map_or("-".to_string(), |f| f.to_string());
    println!(
        "scratch baseline, {} sessions per phi, {} episodes ({} random); band {}..={}",
        args.seeds,
        args.session.episodes,
        args.session.random_episodes,
        TARGET_BAND.start(),
        TARGET_BAND.end()
    );
    println!("   phi  first successes               mean  <band  band  never  random");
    let line = |label: String, r: &serde_json::Value, fs: &[Option<usize>]| {
        let list: Vec<String> = fs.iter().map(text).collect();
        let count = |key: &str| r[key].as_u64().unwrap_or(0);
        let mean = r["mean_first_success"]
            .as_f64()
            .map_or("-".to_string(), |m| format!("{m:.1}"));
        let random = format!("{}/{}", count("random_successes"), count("random_trials"));
        println!(
            "{label:>6}  {:<28}  {mean:>4}  {:>5}  {:>4}  {:>5}  {random}",
            list.join(" "),
            count("before_band"),
            count("in_band"),
            count("never"),
        );
    };
    for (i, (&phi, r)) in phis.iter().zip(&rows).enumerate() {
        line(
            format!("{phi:+.2}"),
            r,
            &firsts[i * per_seed..(i + 1) * per_seed],
        );
    }
    line("all".to_string(), &all, &[]);
    Ok(())
}
