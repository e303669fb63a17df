//! What the issue-12 pilot examples share: the pilot setting's arguments, and the sources
//! and method they imply.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Parser;
use transam::cli::common::SessionArgs;
use transam::mbrl::Method;
use transam::sources::LoadedSource;
use transam_env::StepInfo;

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

/// The driver's raw reading `name` of a step (`StepInfo::raw`), if it reports one.
// (Each example compiles this module on its own; not every one reads raw values.)
#[allow(dead_code)]
pub fn raw(info: &StepInfo, name: &str) -> Option<f64> {
    info.raw.iter().find(|(k, _)| k == name).map(|(_, v)| *v)
}
