//! `transam report --resume OUT`: deliver what a run's outbox still holds.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use clap::Args;

use crate::cli::common::RegistryArgs;
use crate::registry::report::{resend, unsent_error};

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Output directory of a `transam run --report` whose reports were not all sent.
    #[arg(long)]
    pub resume: PathBuf,
    /// Registry (default: the one the run reported to).
    #[command(flatten)]
    pub registry: RegistryArgs,
    /// Give up after retrying transient failures this long (seconds).
    #[arg(long, default_value_t = 30.0)]
    pub grace: f64,
}

pub fn run(args: ReportArgs) -> Result<()> {
    let (before, delivery, client) = resend(
        &args.resume,
        args.registry.registry.as_deref(),
        args.registry.token.as_deref(),
        Duration::from_secs_f64(args.grace.max(0.0)),
    )?;
    if let Some(e) = unsent_error(&args.resume, &delivery) {
        return Err(e);
    }
    println!("sent {before} queued report(s) to {}", client.base_url());
    Ok(())
}
