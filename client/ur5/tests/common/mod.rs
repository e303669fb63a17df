//! Shared set-up: an emulator on ephemeral loopback ports and a cell config for it.
#![allow(dead_code, clippy::expect_used, clippy::unwrap_used)]

use transam_ur5::CellConfig;
use transam_ur5::emulator::{Emulator, EmulatorConfig};

pub fn emulator(phi: f64) -> Emulator {
    let mut cfg = EmulatorConfig {
        rtde_port: 0,
        secondary_port: 0,
        ft_port: 0,
        seed: 7,
        ..EmulatorConfig::default()
    };
    cfg.peg.hole_phi = phi;
    Emulator::start(cfg).expect("emulator starts on ephemeral ports")
}

pub fn cell_config(emulator: &Emulator, phi: f64, log: Option<&std::path::Path>) -> CellConfig {
    let p = emulator.ports();
    let hole = transam_ur5::peg::PegModel::default().hole_position;
    let log_line = log
        .map(|l| format!("log_path = {:?}\n", l.display().to_string()))
        .unwrap_or_default();
    let text = format!(
        r#"{log_line}
[controller]
host = "127.0.0.1"
rtde_port = {}
secondary_port = {}
[ft300]
port = {}
[hole]
position = [{}, {}, {}]
phi = {phi}
"#,
        p.rtde, p.secondary, p.ft, hole[0], hole[1], hole[2]
    );
    CellConfig::from_toml(&text).expect("valid test config")
}
