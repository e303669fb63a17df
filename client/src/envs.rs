//! Building environment drivers from the command line's choice.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use transam_env::Environment;

/// The environment drivers the client can run against.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum EnvKind {
    /// The built-in Box2D soft-robot simulator.
    Sim,
    /// A real (or emulated) UR5 cell through RTDE.
    Ur5,
}

impl EnvKind {
    /// Whether this driver's sessions must run one after another: a real arm runs one
    /// session at a time. The worker threads then all go to that session's planner.
    pub fn one_session_at_a_time(self) -> bool {
        matches!(self, EnvKind::Ur5)
    }

    pub fn driver(self) -> &'static str {
        match self {
            EnvKind::Sim => transam_sim::DRIVER,
            EnvKind::Ur5 => "ur5",
        }
    }
}

/// Where and what to run: the driver and the instance's hole orientation.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvChoice {
    pub kind: EnvKind,
    pub phi: f64,
    /// The cell configuration (TOML) of a UR5 cell; unused by the simulator.
    #[serde(default)]
    pub cell: Option<PathBuf>,
}

impl EnvChoice {
    /// The choice a command line makes with `--env`, `--phi` and `--cell`: the simulator
    /// needs `--phi`; a UR5 cell needs `--cell`, and its φ is the cell configuration's
    /// `hole.phi` (a `--phi` given as well must agree with it — a guard against running
    /// the wrong cell file, checked before the arm moves).
    pub fn from_flags(kind: EnvKind, phi: Option<f64>, cell: Option<&Path>) -> Result<EnvChoice> {
        match kind {
            EnvKind::Sim => {
                let Some(phi) = phi else {
                    bail!("--env sim needs --phi (the hole orientation of the instance, rad)");
                };
                if !phi.is_finite() {
                    bail!("--phi must be a finite angle in rad, got {phi}");
                }
                Ok(EnvChoice {
                    kind,
                    phi,
                    cell: None,
                })
            }
            EnvKind::Ur5 => {
                let Some(path) = cell else {
                    bail!("--env ur5 needs --cell CELL.toml (see docs/ur5.md)");
                };
                let config = load_cell(path)?;
                let choice = EnvChoice {
                    kind,
                    phi: config.hole.phi,
                    cell: Some(path.to_path_buf()),
                };
                if let Some(phi) = phi {
                    check_phi(phi, &config, path)?;
                }
                Ok(choice)
            }
        }
    }

    /// Builds a fresh driver. Simulator worlds are not `Send`, so every session builds its
    /// own on the thread that runs it.
    pub fn build(&self) -> Result<Box<dyn Environment>> {
        match self.kind {
            EnvKind::Sim => {
                let sim =
                    transam_sim::PegInHoleSim::new(transam_sim::SimConfig::default(), self.phi)
                        .with_context(|| format!("building the simulator for φ = {}", self.phi))?;
                Ok(Box::new(sim))
            }
            EnvKind::Ur5 => {
                let Some(path) = &self.cell else {
                    bail!("--env ur5 needs --cell CELL.toml (see docs/ur5.md)");
                };
                let config = load_cell(path)?;
                check_phi(self.phi, &config, path)?;
                let env = transam_ur5::Ur5Env::connect(config)
                    .with_context(|| format!("connecting to the cell of {}", path.display()))?;
                Ok(Box::new(env))
            }
        }
    }
}

fn load_cell(path: &Path) -> Result<transam_ur5::CellConfig> {
    transam_ur5::CellConfig::load(path)
        .with_context(|| format!("cell configuration {}", path.display()))
}

fn check_phi(phi: f64, config: &transam_ur5::CellConfig, path: &Path) -> Result<()> {
    if (config.hole.phi - phi).abs() > 1e-9 {
        bail!(
            "--phi {phi} does not match hole.phi = {} in {}; the cell's hole orientation is \
             set in its configuration",
            config.hole.phi,
            path.display()
        );
    }
    Ok(())
}
