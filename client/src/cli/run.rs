//! `transam run`: TRANS-AM (or an ablation, or the baseline) on one target instance.

use std::path::PathBuf;

use clap::Args;

use crate::cli::common::{REGISTRY, RUN, RegistryArgs, SessionArgs};
use crate::envs::{EnvChoice, EnvKind};
use crate::experiment::target::{ReportTo, TargetRun, run_target};
use crate::mbrl::Method;
use crate::registry::report::unsent_error;

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Environment driver: sim (the built-in Box2D simulator) or ur5 (a real or emulated
    /// UR5 cell through RTDE, with --cell).
    #[arg(long, help_heading = RUN, value_enum, hide_possible_values = true, default_value_t = EnvKind::Sim)]
    pub env: EnvKind,
    /// Hole orientation φ of the target instance (rad).
    #[arg(long, help_heading = RUN, allow_hyphen_values = true)]
    pub phi: f64,
    /// Cell configuration of a UR5 cell (with --env ur5; see client/ur5/cell.example.toml).
    #[arg(long, help_heading = RUN)]
    pub cell: Option<PathBuf>,
    /// Source model files, comma-separated, in row order of θ_agg.
    #[arg(long, help_heading = RUN, value_delimiter = ',')]
    pub sources: Vec<PathBuf>,
    /// Method: transam (adaptive aggregation of the sources plus the auxiliary model),
    /// no-aux (the sources' aggregation only), mean-agg (a fixed mean of the sources plus
    /// the auxiliary model) or scratch (the same MBRL without sources).
    #[arg(long, help_heading = RUN, value_enum, hide_possible_values = true, default_value_t = Method::Transam)]
    pub method: Method,
    /// Number of sessions (seeds first-seed .. first-seed + seeds).
    #[arg(long, help_heading = RUN, default_value_t = 1)]
    pub seeds: usize,
    /// Seed of the first session.
    #[arg(long, help_heading = RUN, default_value_t = 0)]
    pub first_seed: u64,
    /// Output directory (CSV, JSON, plots, checkpoints).
    #[arg(long, help_heading = RUN)]
    pub out: PathBuf,
    /// Continue killed sessions from their checkpoints in OUT/checkpoints.
    #[arg(long, help_heading = RUN)]
    pub resume: bool,
    /// Worker threads (default: all cores): sessions side by side on the simulator; on a
    /// UR5 cell the sessions run one at a time and the threads share its planning.
    #[arg(long, help_heading = RUN)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub session: SessionArgs,
    /// Stream every session to the registry as a run (needs --registry and a token with
    /// runs:write); reports queue in OUT/report and are retried if the network is lost.
    #[arg(long, help_heading = REGISTRY)]
    pub report: bool,
    /// Upload each session's learned model to the registry as an aggregate over its
    /// sources, linked to its run (needs --report and a token with models:write); other
    /// cells can then pull it as a source. The files stay in OUT/models.
    #[arg(long, help_heading = REGISTRY)]
    pub publish: bool,
    #[command(flatten)]
    pub registry: RegistryArgs,
    /// This cell's name in reports.
    #[arg(long, help_heading = REGISTRY, env = "TRANSAM_CELL", default_value = "cell")]
    pub target_cell: String,
    /// Seconds to keep retrying unsent reports after the sessions end.
    #[arg(long, help_heading = REGISTRY, default_value_t = 30.0)]
    pub report_grace: f64,
    /// A best-fit ranking from `transam pull --select best-fit`: checked against this run
    /// (target, sources) before it starts, copied into OUT/selection.json, and sent with
    /// the --report runs.
    #[arg(long, help_heading = REGISTRY)]
    pub selection: Option<PathBuf>,
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let out = args.out.clone();
    let outcome = run_target(&args.to_target_run()?)?;
    if let Some(delivery) = &outcome.delivery
        && let Some(e) = unsent_error(&out, delivery)
    {
        return Err(e);
    }
    Ok(())
}

impl RunArgs {
    /// The run these options describe; the planner's settings are checked here, before
    /// anything is written, so that an error names the flag (--particles, --samples, …).
    pub fn to_target_run(&self) -> anyhow::Result<TargetRun> {
        let session = self.session.to_config(self.method, self.first_seed);
        crate::cli::optimizer::check_planner(&session.planner)?;
        let report = if self.report {
            Some(ReportTo {
                client: self.registry.client()?,
                target_cell: self.target_cell.clone(),
                grace: std::time::Duration::from_secs_f64(self.report_grace.max(0.0)),
            })
        } else {
            None
        };
        Ok(TargetRun {
            env: EnvChoice {
                kind: self.env,
                phi: self.phi,
                cell: self.cell.clone(),
            },
            sources: self.sources.clone(),
            method: self.method,
            session,
            first_seed: self.first_seed,
            seeds: self.seeds,
            out: self.out.clone(),
            resume: self.resume,
            threads: self.threads,
            report,
            selection: self.selection.clone(),
            publish: self.publish,
        })
    }
}
