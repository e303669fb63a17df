//! The `transam` cell client: command-line front end over the learning core, the planner
//! and the environment drivers.

pub mod cli;
pub mod demo;
pub mod embedded;
pub mod envs;
pub mod experiment;
pub mod mbrl;
pub mod oracle;
pub mod plots;
pub mod registry;
pub mod removed;
pub mod sources;
pub mod stats;
pub mod training;
