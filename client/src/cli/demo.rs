//! `transam demo`: the whole loop on one machine ([`crate::demo`]; its options are
//! [`DemoConfig`]).

use anyhow::Result;

use crate::cli::common::SessionArgs;
use crate::demo::{DemoConfig, DemoOutcome};
use crate::mbrl::{Method, SessionConfig};

/// The demo with the library's session settings, those `transam run` and `transam
/// experiment` use without options.
pub fn run(config: DemoConfig) -> Result<()> {
    crate::demo::run(&config, &SessionConfig::default()).map(|_| ())
}

/// The demo with `base` as the session settings (planner, ensemble, training schedule);
/// `config` overrides episodes and hidden width.
pub fn run_with(config: DemoConfig, base: &SessionArgs) -> Result<DemoOutcome> {
    crate::demo::run(&config, &base.to_config(Method::Transam, 0))
}
