//! Step-timing jitter of `Ur5Env` against an in-process emulator, with a busy-loop
//! stand-in for the planner's compute (same measurement as `transam ur5 jitter`).
//!
//! `cargo run -p transam-ur5 --example jitter -- [STEPS] [COMPUTE_MS]`

use std::time::Duration;

use transam_ur5::emulator::{Emulator, EmulatorConfig};
use transam_ur5::{CellConfig, Ur5Env};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let steps: usize = args.next().map_or(Ok(200), |s| s.parse())?;
    let compute_ms: f64 = args.next().map_or(Ok(20.0), |s| s.parse())?;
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
    let mut env = Ur5Env::connect(CellConfig::from_toml(&text)?)?;
    let r = transam_ur5::driver::measure_jitter(
        &mut env,
        steps,
        Duration::from_secs_f64(compute_ms / 1e3),
        0,
    )?;
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}
