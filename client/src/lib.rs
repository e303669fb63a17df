//! The `transam` cell client: command-line front end over the learning core, the planner
//! and the environment drivers.
//!
//! The binary needs [`cli`]; the end-to-end tests drive the demo, the registry's cell side
//! and the environment choice directly. Everything else is the binary's own.

pub mod cli;
pub mod demo;
pub mod envs;
pub mod registry;

mod embedded;
mod experiment;
mod learned;
mod mbrl;
mod oracle;
mod plots;
mod removed;
mod sources;
mod stats;
mod training;
