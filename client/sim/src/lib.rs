//! The built-in soft-robot peg-in-hole simulator on Box2D (paper §IV-A; docs/reference.md
//! "Simulator").
//!
//! A kinematic (velocity-controlled) wrist carries a dynamic gripper holding a peg on
//! eight spring-loaded distance joints; a static surface tilted by φ has a hole whose
//! axis is perpendicular to it. [`PegInHoleSim`] implements
//! [`transam_env::Environment`]; every constant lives in [`SimConfig`].
//! See `docs/simulator.md` for the scene, the constants and the measurements.

pub mod config;
pub mod render;
pub mod scripted;
mod sim;

pub use config::{SPRING_COUNT, SimConfig, SpringConfig, check_phi, default_springs};
pub use scripted::{EpisodeSummary, RandomPolicy, ScriptedController, StraightToHole, run_episode};
pub use sim::{
    ACTION_DIM, ACTION_NAMES, DRIVER, HoleFrame, PegInHoleSim, STATE_DIM, STATE_NAMES,
    SceneGeometry, SceneSnapshot, surface_polygons_local,
};

/// The seven hole orientations of the paper's experiments (rad).
pub const PAPER_PHIS: [f64; 7] = [-0.9, -0.6, -0.3, 0.0, 0.3, 0.6, 0.9];
