//! What the issue-12 pilot examples share: the pilot setting's arguments, and the sources
//! and method they imply.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use transam::cli::common::SessionArgs;
use transam::mbrl::{Method, SessionOutcome, run_session};
use transam::sources::LoadedSource;
use transam_env::StepInfo;
use transam_sim::{PegInHoleSim, SimConfig};

// The pilot setting: one target, its sources, N sessions (a plain comment: the doc comment
// would become every example's --help summary).
#[derive(Debug, Parser)]
pub struct PilotArgs {
    /// Target hole orientation φ (rad).
    #[arg(long, default_value_t = 0.3, allow_hyphen_values = true)]
    pub phi: f64,
    /// Source model files (none: the scratch baseline).
    #[arg(long, value_delimiter = ',')]
    pub sources: Vec<PathBuf>,
    /// Sessions (seeds 0..N).
    #[arg(long, default_value_t = 4)]
    pub seeds: u64,
    #[command(flatten)]
    pub session: SessionArgs,
}

/// The loaded sources, their ids, and the method they make (TRANS-AM, or scratch without).
pub struct Pilot {
    pub loaded: Vec<LoadedSource>,
    pub ids: Vec<String>,
    pub method: Method,
}

impl PilotArgs {
    /// Checks the seed count and loads the source files.
    pub fn load(&self) -> Result<Pilot> {
        if self.seeds == 0 {
            bail!("--seeds must be at least 1");
        }
        let loaded = self
            .sources
            .iter()
            .map(|p| LoadedSource::load(p))
            .collect::<Result<Vec<_>>>()?;
        let ids = loaded.iter().map(|s| s.digest.clone()).collect();
        let method = if loaded.is_empty() {
            Method::Scratch
        } else {
            Method::Transam
        };
        Ok(Pilot {
            loaded,
            ids,
            method,
        })
    }
}

impl Pilot {
    /// Runs session `seed` of the pilot on a simulator built from `config`, as `transam
    /// run` would; returns the simulator (for replays) with the outcome.
    // (Not every example runs its sessions through this.)
    #[allow(dead_code)]
    pub fn session(
        &self,
        args: &PilotArgs,
        config: SimConfig,
        seed: u64,
    ) -> Result<(PegInHoleSim, SessionOutcome)> {
        let mut env = PegInHoleSim::new(config, args.phi)?;
        let sources = self
            .loaded
            .iter()
            .map(LoadedSource::instantiate)
            .collect::<Result<Vec<_>>>()?;
        let session = args.session.to_config(self.method, seed);
        let outcome = run_session(
            &mut env,
            sources,
            &self.ids,
            &session,
            None,
            false,
            &mut |_| {},
        )
        .with_context(|| format!("session seed {seed}"))?;
        Ok((env, outcome))
    }
}

/// `f` for every seed, two at a time (the machine's two cores; Box2D worlds are not Send,
/// so each thread builds its own). Results in seed order.
// (Each example compiles this module on its own; not every one runs sessions this way.)
#[allow(dead_code)]
pub fn two_at_a_time<T: Send>(
    seeds: &[u64],
    f: &(dyn Fn(u64) -> Result<T> + Sync),
) -> Result<Vec<T>> {
    let mut out = Vec::with_capacity(seeds.len());
    for pair in seeds.chunks(2) {
        let results = std::thread::scope(|s| {
            let handles: Vec<_> = pair.iter().map(|&seed| s.spawn(move || f(seed))).collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| bail!("a session thread panicked"))
                })
                .collect::<Vec<_>>()
        });
        for r in results {
            out.push(r?);
        }
    }
    Ok(out)
}

/// The driver's raw reading `name` of a step (`StepInfo::raw`), if it reports one.
// (Each example compiles this module on its own; not every one reads raw values.)
#[allow(dead_code)]
pub fn raw(info: &StepInfo, name: &str) -> Option<f64> {
    info.raw.iter().find(|(k, _)| k == name).map(|(_, v)| *v)
}
