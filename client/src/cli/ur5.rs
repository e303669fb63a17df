//! `transam ur5-emulator`: run the UR5 controller emulator for tests and rehearsals, and
//! `transam ur5 ...`: tools for the UR5 bridge (step-timing jitter).

use std::io::BufRead;
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Subcommand};
use transam_ur5::emulator::{Emulator, EmulatorConfig, Event};
use transam_ur5::{CellConfig, Ur5Env};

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
    /// Step-timing jitter at the control rate: p50/p99 of the period between commands.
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
    /// Busy compute before each step, standing in for planning (ms).
    #[arg(long, default_value_t = 20.0)]
    pub compute_ms: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(cmd: Ur5Command) -> anyhow::Result<()> {
    match cmd {
        Ur5Command::Jitter(a) => jitter(a),
    }
}

fn jitter(a: JitterArgs) -> anyhow::Result<()> {
    if !(a.compute_ms.is_finite() && a.compute_ms >= 0.0) {
        anyhow::bail!("--compute-ms must be >= 0");
    }
    if a.steps == 0 {
        anyhow::bail!("--steps must be > 0");
    }
    let (_emulator, config) = match &a.cell {
        Some(path) => (None, CellConfig::load(path)?),
        None => {
            let emu = Emulator::start(EmulatorConfig {
                rtde_port: 0,
                secondary_port: 0,
                ft_port: 0,
                ..EmulatorConfig::default()
            })?;
            let p = emu.ports();
            let h = transam_ur5::peg::PegModel::default().hole_position;
            let text = format!(
                "[controller]\nhost = \"127.0.0.1\"\nrtde_port = {}\nsecondary_port = {}\n[ft300]\nport = {}\n[hole]\nposition = [{}, {}, {}]\nphi = 0.0\n",
                p.rtde, p.secondary, p.ft, h[0], h[1], h[2]
            );
            (Some(emu), CellConfig::from_toml(&text)?)
        }
    };
    let mut env = Ur5Env::connect(config)?;
    let report = transam_ur5::driver::measure_jitter(
        &mut env,
        a.steps,
        Duration::from_secs_f64(a.compute_ms / 1e3),
        a.seed,
    )?;
    println!("{}", serde_json::to_string(&report)?);
    eprintln!(
        "step period over {} steps ({} episodes, {:.0} ms compute stand-in): p50 {:.2} ms, p99 {:.2} ms (target {:.0} ms), min {:.2}, max {:.2}, overruns {}",
        report.steps,
        report.episodes,
        report.compute_ms,
        report.p50_ms,
        report.p99_ms,
        report.target_ms,
        report.min_ms,
        report.max_ms,
        report.overruns
    );
    Ok(())
}
