//! The UR5 controller emulator on ephemeral loopback ports, and a cell configuration that
//! points at it.

use std::path::Path;

use transam_ur5::CellConfig;
use transam_ur5::emulator::{Emulator, EmulatorConfig};

/// An emulator (seed 7) with its hole tilted by `phi`, on ephemeral loopback ports.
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

/// A cell configuration file for an emulator: its ports, the default peg model's hole
/// position, `hole.phi`, and optionally a step log and a step limit.
#[derive(Clone)]
pub struct Cell<'a> {
    emulator: &'a Emulator,
    phi: f64,
    log: Option<&'a Path>,
    max_steps: Option<usize>,
}

impl<'a> Cell<'a> {
    /// The cell of `emulator` with the hole at `phi` (give the emulator's own φ for a
    /// consistent cell).
    pub fn new(emulator: &'a Emulator, phi: f64) -> Self {
        Cell {
            emulator,
            phi,
            log: None,
            max_steps: None,
        }
    }

    /// Logs every step to `path` (`log_path`).
    pub fn log(mut self, path: &'a Path) -> Self {
        self.log = Some(path);
        self
    }

    /// Episodes of at most `steps` steps (`limits.max_steps`).
    pub fn max_steps(mut self, steps: usize) -> Self {
        self.max_steps = Some(steps);
        self
    }

    /// The TOML text.
    pub fn toml(&self) -> String {
        let p = self.emulator.ports();
        let hole = transam_ur5::peg::PegModel::default().hole_position;
        let log_line = self
            .log
            .map(|l| format!("log_path = {:?}\n", l.display().to_string()))
            .unwrap_or_default();
        let limits = self
            .max_steps
            .map(|n| format!("[limits]\nmax_steps = {n}\n"))
            .unwrap_or_default();
        format!(
            "{log_line}[controller]\nhost = \"127.0.0.1\"\nrtde_port = {}\nsecondary_port = {}\n\
             [ft300]\nport = {}\n[hole]\nposition = [{}, {}, {}]\nphi = {:?}\n{limits}",
            p.rtde, p.secondary, p.ft, hole[0], hole[1], hole[2], self.phi
        )
    }

    /// The parsed configuration.
    pub fn config(&self) -> CellConfig {
        CellConfig::from_toml(&self.toml()).expect("valid test config")
    }

    /// Writes the TOML to `path` (for the `transam` command line's `--cell`).
    pub fn write(&self, path: &Path) {
        std::fs::write(path, self.toml()).unwrap();
    }
}

/// The configuration of `emulator`'s cell with the hole at `phi`, logging steps to `log`.
pub fn cell_config(emulator: &Emulator, phi: f64, log: Option<&Path>) -> CellConfig {
    let cell = Cell::new(emulator, phi);
    match log {
        Some(path) => cell.log(path).config(),
        None => cell.config(),
    }
}
