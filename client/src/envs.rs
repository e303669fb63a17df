//! Building environment drivers from the command line's choice.

use std::path::PathBuf;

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
                let config = transam_ur5::config::CellConfig::load(path)
                    .with_context(|| format!("cell configuration {}", path.display()))?;
                if (config.hole.phi - self.phi).abs() > 1e-9 {
                    bail!(
                        "--phi {} does not match hole.phi = {} in {}; the cell's hole orientation is \
                         set in its configuration",
                        self.phi,
                        config.hole.phi,
                        path.display()
                    );
                }
                let env = transam_ur5::Ur5Env::connect(config)
                    .with_context(|| format!("connecting to the cell of {}", path.display()))?;
                Ok(Box::new(env))
            }
        }
    }
}
