//! The `transam` cell client: command-line front end over the learning core, the planner
//! and the environment drivers.

pub mod cli;
pub mod plots;
pub mod stats;
