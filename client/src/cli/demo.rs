//! `transam demo`: the whole loop on one machine ([`crate::demo`]; its options are
//! [`DemoConfig`]).

use anyhow::{Result, anyhow};
use clap::Parser;

use crate::cli::common::SessionArgs;
use crate::demo::{DemoConfig, DemoOutcome};
use crate::mbrl::Method;

/// The session settings `transam run` and `transam experiment` use without options.
pub fn default_session_args() -> Result<SessionArgs> {
    #[derive(Parser)]
    struct SessionDefaults {
        #[command(flatten)]
        session: SessionArgs,
    }
    SessionDefaults::try_parse_from(["transam"])
        .map(|d| d.session)
        .map_err(|e| anyhow!("the default session settings: {e}"))
}

pub fn run(config: DemoConfig) -> Result<()> {
    let base = default_session_args()?;
    run_with(config, &base).map(|_| ())
}

/// The demo with `base` as the session settings (planner, ensemble, training schedule);
/// `config` overrides episodes and hidden width.
pub fn run_with(config: DemoConfig, base: &SessionArgs) -> Result<DemoOutcome> {
    crate::demo::run(&config, &base.to_config(Method::Transam, 0))
}
