//! `transam demo`: the whole loop on one machine ([`crate::demo`]).

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Result, anyhow};
use clap::{Args, Parser};

use crate::cli::common::SessionArgs;
use crate::demo::{DEFAULTS, DemoConfig, DemoOutcome};
use crate::mbrl::Method;

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Exit after the report instead of serving the web view until Ctrl-C.
    #[arg(long)]
    pub no_serve: bool,
    /// Registry data directory (default: a temporary directory removed on exit).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Address of the in-process registry (port 0: any free port).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// Output directory: demo.json and one run directory per method (default: inside the
    /// data directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Cache directory: learned sources in DIR/demo, pulled models in DIR/models (default
    /// $XDG_CACHE_HOME/transam or ~/.cache/transam).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Orientations of the factory lines, one source model each.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, default_values_t = DEFAULTS.source_phis)]
    pub source_phis: Vec<f64>,
    /// Orientation of the target cell.
    #[arg(long, allow_hyphen_values = true, default_value_t = DEFAULTS.target_phi)]
    pub target_phi: f64,
    /// Paired sessions per method (session seeds 0..S).
    #[arg(long, default_value_t = DEFAULTS.sessions)]
    pub sessions: usize,
    /// Episodes per session.
    #[arg(long, default_value_t = DEFAULTS.episodes)]
    pub episodes: usize,
    /// Episodes of each source line's training.
    #[arg(long, default_value_t = DEFAULTS.source_episodes)]
    pub source_episodes: usize,
    /// Hidden width of the source models and of the auxiliary model.
    #[arg(long, default_value_t = DEFAULTS.hidden)]
    pub hidden: usize,
    /// Use this running registry instead of starting one (the compose `cell` service);
    /// needs --token with models:read, models:write and runs:write.
    #[arg(long)]
    pub registry: Option<String>,
    /// Token for --registry.
    #[arg(long, env = "TRANSAM_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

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

pub fn run(args: DemoArgs) -> Result<()> {
    let base = default_session_args()?;
    run_with(args, &base).map(|_| ())
}

/// The demo with `base` as the session settings (planner, ensemble, training schedule);
/// the options of `args` override episodes and hidden width.
pub fn run_with(args: DemoArgs, base: &SessionArgs) -> Result<DemoOutcome> {
    let config = DemoConfig {
        no_serve: args.no_serve,
        data: args.data,
        bind: args.bind,
        out: args.out,
        cache: args.cache,
        source_phis: args.source_phis,
        target_phi: args.target_phi,
        sessions: args.sessions,
        episodes: args.episodes,
        source_episodes: args.source_episodes,
        hidden: args.hidden,
        registry: args.registry,
        token: args.token,
    };
    crate::demo::run(&config, &base.to_config(Method::Transam, 0))
}
