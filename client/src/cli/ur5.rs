//! `transam ur5-emulator`: run the UR5 controller emulator for tests and rehearsals, and
//! `transam ur5 ...`: tools for the UR5 bridge (step-timing jitter, with a busy stand-in
//! for the planner or with the real planner in the loop).

use std::io::BufRead;
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Subcommand};
use transam_env::Environment;
use transam_models::ensemble::EnsembleConfig;
use transam_models::transam::{TransAm, TransAmConfig};
use transam_planner::{CemConfig, CemPlanner, Optimizer};
use transam_ur5::config::ComputeBudget;
use transam_ur5::emulator::{Emulator, EmulatorConfig, Event};
use transam_ur5::{CellConfig, Ur5Env};

use crate::cli::common::PlannerArgs;
use crate::mbrl::Method;
use crate::sources::load_for_target;

#[derive(Debug, Args)]
pub struct EmulatorArgs {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: IpAddr,
    /// RTDE port (0 = ephemeral; the bound ports are printed).
    #[arg(long, default_value_t = 30004)]
    pub rtde_port: u16,
    /// Secondary interface port (URScript programs).
    #[arg(long, default_value_t = 30002)]
    pub secondary_port: u16,
    /// Robotiq FT300 stream port.
    #[arg(long, default_value_t = 63351)]
    pub ft_port: u16,
    /// Controller rate: 125 (CB3) or 500 (e-Series).
    #[arg(long, default_value_t = 125.0)]
    pub hz: f64,
    /// Hole axis tilt about the base Y axis (rad).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub phi: f64,
    /// Hole entry centre in the base frame, "x,y,z" in metres.
    #[arg(long, value_delimiter = ',', num_args = 3, allow_hyphen_values = true)]
    pub hole: Option<Vec<f64>>,
    /// Stream the gripper pose over NatNet to this UDP address.
    #[arg(long)]
    pub natnet_to: Option<SocketAddr>,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Runs the emulator; reads console commands from stdin until `quit`.
pub fn run_emulator(args: EmulatorArgs) -> anyhow::Result<()> {
    let mut cfg = EmulatorConfig {
        bind: args.bind,
        rtde_port: args.rtde_port,
        secondary_port: args.secondary_port,
        ft_port: args.ft_port,
        hz: args.hz,
        natnet_target: args.natnet_to,
        seed: args.seed,
        ..EmulatorConfig::default()
    };
    if !(-0.8..=0.8).contains(&args.phi) {
        anyhow::bail!("--phi must be within ±0.8 rad, got {}", args.phi);
    }
    cfg.peg.hole_phi = args.phi;
    if let Some(h) = &args.hole {
        let [x, y, z] = h.as_slice() else {
            anyhow::bail!("--hole takes x,y,z");
        };
        cfg.peg.hole_position = [*x, *y, *z];
        cfg.start_tip = [*x, *y, *z + 0.03];
    }
    let emulator = Emulator::start(cfg).context("starting the UR5 emulator")?;
    let p = emulator.ports();
    println!(
        "{}",
        serde_json::json!({"listening": args.bind.to_string(), "rtde_port": p.rtde, "secondary_port": p.secondary, "ft_port": p.ft})
    );
    eprintln!(
        "UR5 emulator up. Console: pstop estop spike cut stall | clear release restore resume | status commands quit"
    );
    let stdin = std::io::stdin();
    for line in stdin.lock().lines() {
        let line = line.context("reading the console")?;
        let word = line.trim();
        match word {
            "" => {}
            "quit" | "exit" => return Ok(()),
            "status" => println!("{}", serde_json::to_string(&emulator.status())?),
            "commands" => {
                for c in emulator.commands().iter().rev().take(10).rev() {
                    println!("{}", serde_json::to_string(c)?);
                }
            }
            w => match Event::from_command(w) {
                Some(e) => {
                    emulator.trigger(e.clone());
                    println!("{}", serde_json::json!({"triggered": e}));
                }
                None => eprintln!("unknown command {w:?}"),
            },
        }
    }
    // Stdin closed (run in the background): serve until the process is killed.
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}

#[derive(Debug, Subcommand)]
pub enum Ur5Command {
    /// Step-timing jitter at the control rate: p50/p99/max of the period between commands
    /// and of the compute per step, with a busy stand-in (--compute-ms) or the real
    /// planner (--sources, --method) choosing the actions.
    Jitter(JitterArgs),
}

#[derive(Debug, Args)]
pub struct JitterArgs {
    /// Cell config of a real cell or a running emulator; none = an in-process emulator.
    #[arg(long)]
    pub cell: Option<PathBuf>,
    /// Step periods to measure.
    #[arg(long, default_value_t = 200)]
    pub steps: usize,
    /// Stand-in mode (the default): busy compute before each step in place of planning
    /// (ms), then a small random action.
    #[arg(long, conflicts_with_all = ["sources", "method"])]
    pub compute_ms: Option<f64>,
    /// Planning mode: the planner (--optimizer; CEM by default) over TRANS-AM with these
    /// UR5 source models (comma-separated) chooses every action, as in `transam run`.
    #[arg(long, value_delimiter = ',')]
    pub sources: Vec<PathBuf>,
    /// Planning mode's method (default transam; scratch plans with the auxiliary model
    /// alone and takes no --sources).
    #[arg(long, value_enum)]
    pub method: Option<Method>,
    #[command(flatten)]
    pub planner: PlannerArgs,
    /// Override the cell's limits.compute_budget_ms: "auto" fits it to the policy before
    /// the run, a number of ms fixes it (0 sends each command as soon as the policy
    /// returns: the period then varies with the compute time).
    #[arg(long)]
    pub compute_budget_ms: Option<ComputeBudget>,
    /// Worker threads the planner predicts on (default: all cores), as `transam run --env
    /// ur5 --threads` gives its one session: more threads, a smaller step time.
    #[arg(long)]
    pub threads: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(cmd: Ur5Command) -> anyhow::Result<()> {
    match cmd {
        Ur5Command::Jitter(a) => jitter(a),
    }
}

/// The default stand-in compute: 20 ms per step.
const DEFAULT_COMPUTE_MS: f64 = 20.0;

fn jitter(a: JitterArgs) -> anyhow::Result<()> {
    if a.steps == 0 {
        anyhow::bail!("--steps must be > 0");
    }
    let planning = a.method.is_some() || !a.sources.is_empty();
    let method = a.method.unwrap_or(Method::Transam);
    if planning && method.uses_sources() && a.sources.is_empty() {
        anyhow::bail!(
            "--method {} needs --sources FILE[,FILE...] (UR5 source models)",
            method.name()
        );
    }
    if planning && !method.uses_sources() && !a.sources.is_empty() {
        anyhow::bail!("--method scratch plans without sources; drop --sources");
    }
    let compute_ms = a.compute_ms.unwrap_or(DEFAULT_COMPUTE_MS);
    if !(compute_ms.is_finite() && compute_ms >= 0.0) {
        anyhow::bail!("--compute-ms must be >= 0, got {compute_ms}");
    }
    let (_emulator, config) = match &a.cell {
        Some(path) => (
            None,
            CellConfig::load(path)
                .with_context(|| format!("cell configuration {}", path.display()))?,
        ),
        None => {
            let emu = Emulator::start(EmulatorConfig {
                rtde_port: 0,
                secondary_port: 0,
                ft_port: 0,
                ..EmulatorConfig::default()
            })
            .context("starting the in-process UR5 emulator")?;
            let p = emu.ports();
            let h = transam_ur5::peg::PegModel::default().hole_position;
            let text = format!(
                "[controller]\nhost = \"127.0.0.1\"\nrtde_port = {}\nsecondary_port = {}\n[ft300]\nport = {}\n[hole]\nposition = [{}, {}, {}]\nphi = 0.0\n",
                p.rtde, p.secondary, p.ft, h[0], h[1], h[2]
            );
            (Some(emu), CellConfig::from_toml(&text)?)
        }
    };
    let mut config = config;
    if let Some(budget) = a.compute_budget_ms {
        config.limits.compute_budget_ms = budget;
    }
    let mut env = Ur5Env::connect(config).context("connecting to the cell")?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()
        .context("starting the worker threads")?;
    let report = pool.install(|| -> anyhow::Result<_> {
        Ok(if planning {
            let mut planner = PlanningPolicy::new(&env, &a.sources, method, &a.planner, a.seed)?;
            let reward = env.reward();
            let zero = vec![0.0f32; env.spec().state_dim];
            let mut scratch = vec![0.0f32; env.spec().action_dim];
            let steps = env.compute_calibration_steps();
            let worst =
                transam_env::worst_step_ms(steps, || planner.plan(&zero, &reward, &mut scratch))?;
            if steps > 0 {
                env.fit_compute_budget(worst)?;
            }
            let name = planner.name.clone();
            transam_ur5::driver::measure_jitter_with(
                &mut env,
                a.steps,
                a.seed,
                &name,
                |k, s, out| planner.act(k, s, &reward, out),
            )?
        } else {
            transam_ur5::driver::measure_jitter(
                &mut env,
                a.steps,
                Duration::from_secs_f64(compute_ms / 1e3),
                a.seed,
            )?
        })
    })?;
    println!("{}", serde_json::to_string(&report)?);
    eprintln!(
        "step period over {} steps ({} episodes, {}): p50 {:.2} ms, p99 {:.2} ms, min {:.2}, max {:.2} \
         (target {:.0} ± {:.0} ms; {} outside), overruns {}; compute p50 {:.2} ms, p99 {:.2}, max {:.2} \
         (budget {:.0} ms; {} late)",
        report.steps,
        report.episodes,
        report.policy,
        report.p50_ms,
        report.p99_ms,
        report.min_ms,
        report.max_ms,
        report.target_ms,
        report.tolerance_ms,
        report.outside_tolerance,
        report.overruns,
        report.compute_p50_ms,
        report.compute_p99_ms,
        report.compute_max_ms,
        report.compute_budget_ms,
        report.late,
    );
    Ok(())
}

/// The action choice of `transam run` at one step: CEM-MPC over the TRANS-AM model of the
/// sources (θ_agg and the auxiliary model at their initial values — planning costs the
/// same whatever their values; training happens between episodes, off the control loop).
struct PlanningPolicy {
    model: TransAm,
    planner: CemPlanner,
    seed: u64,
    episode: u64,
    name: String,
}

impl PlanningPolicy {
    fn new(
        env: &Ur5Env,
        paths: &[PathBuf],
        method: Method,
        args: &PlannerArgs,
        seed: u64,
    ) -> anyhow::Result<PlanningPolicy> {
        let spec = env.spec();
        let sources = load_for_target(paths, spec, &env.describe())?;
        // The auxiliary model has the sources' architecture (paper §III-B).
        let aux = match sources.first() {
            Some(s) => EnsembleConfig {
                members: s.metadata().ensemble_size,
                hidden: s.metadata().hidden.clone(),
                ..EnsembleConfig::default()
            },
            None => EnsembleConfig::default(),
        };
        let models = sources
            .iter()
            .map(|s| s.instantiate())
            .collect::<anyhow::Result<Vec<_>>>()?;
        let config = TransAmConfig {
            mode: method.mode(),
            aux: aux.clone(),
            ..TransAmConfig::default()
        };
        let model = TransAm::new(models, spec.state_dim, spec.action_dim, &config, seed)
            .context("building the TRANS-AM model")?;
        let cem = CemConfig { seed, ..args.cem() };
        crate::cli::optimizer::check_planner(&cem)?;
        let planner = CemPlanner::new(cem.clone(), &spec.action_low, &spec.action_high)
            .context("building the planner")?;
        let optimizer = match cem.optimizer {
            Optimizer::Cem => format!(
                "CEM horizon {} samples {} elites {} iterations {}",
                cem.horizon, cem.samples, cem.elites, cem.iterations
            ),
            Optimizer::Icem(c) => format!("iCEM horizon {} {c:?}", cem.horizon),
            Optimizer::Mppi(c) => format!("MPPI horizon {} {c:?}", cem.horizon),
        };
        let name = format!(
            "{} K={} (aux {}x{:?}), {optimizer}",
            method.name(),
            sources.len(),
            aux.members,
            aux.hidden,
        );
        Ok(PlanningPolicy {
            model,
            planner,
            seed,
            episode: 0,
            name,
        })
    }

    fn act(
        &mut self,
        step: usize,
        state: &[f32],
        reward: &transam_ur5::driver::Reward,
        action: &mut [f32],
    ) -> anyhow::Result<()> {
        if step == 0 {
            // A new episode: forget the warm start, as the MBRL loop does.
            self.planner.reset();
            self.planner.reseed(crate::mbrl::derive_seed(
                self.seed,
                self.episode as usize,
                3,
            ));
            self.episode += 1;
        }
        self.plan(state, reward, action)
    }

    /// One planner step from `state`, warm-started from the last.
    fn plan(
        &mut self,
        state: &[f32],
        reward: &transam_ur5::driver::Reward,
        action: &mut [f32],
    ) -> anyhow::Result<()> {
        let planned = self
            .planner
            .act(
                &mut self.model,
                state,
                |_: &[f32], _: &[f32], next: &[f32], out: &mut [f32]| reward.batch(next, out),
            )
            .context("planning")?;
        action.copy_from_slice(planned);
        Ok(())
    }
}
