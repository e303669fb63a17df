//! `transam pull`: choose K source models for a target from the registry and download
//! them into the verified local cache.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::cli::common::RegistryArgs;
use crate::envs::{EnvChoice, EnvKind};
use crate::registry::cache::{self, Fetched};
use crate::registry::pull::{
    DEFAULT_MAX_DEPTH, PullOptions, Selection, Yanked, pull_from, yank_warning,
};

#[derive(Debug, Args)]
pub struct PullArgs {
    #[command(flatten)]
    pub registry: RegistryArgs,
    /// Environment driver of the target.
    #[arg(long, value_enum, default_value_t = EnvKind::Sim)]
    pub env: EnvKind,
    /// Hole orientation φ of the target instance (rad).
    #[arg(long, allow_hyphen_values = true)]
    pub phi: f64,
    /// Number of source models.
    #[arg(long, default_value_t = 2)]
    pub k: usize,
    /// `nearest` (closest φ), `best-fit` (lowest one-step error on one random-action
    /// episode of the target) or explicit digests `ID,ID`.
    #[arg(long, default_value = "nearest")]
    pub select: String,
    /// Model cache directory (default: $XDG_CACHE_HOME/transam/models or ~/.cache/transam/models).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Seed of best-fit's random-action episode.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where best-fit writes its ranking (JSON; pass it to `transam run --selection`).
    #[arg(long, default_value = "best-fit-ranking.json")]
    pub ranking: PathBuf,
    /// Let nearest and best-fit choose yanked models too (left out by default; digests
    /// given to --select are pulled even when yanked, with a warning).
    #[arg(long)]
    pub include_yanked: bool,
    /// The deepest model to pull: 0 takes factory sources only, 1 also cells' models built
    /// on them, and so on. An aggregate comes with its whole parent closure, and planning
    /// evaluates all of it, so each generation costs act() time. Nearest and best-fit skip
    /// deeper models; a deeper digest given to --select is an error.
    #[arg(long, default_value_t = DEFAULT_MAX_DEPTH)]
    pub max_depth: usize,
}

pub fn run(args: PullArgs) -> Result<()> {
    let client = args.registry.client()?;
    let selection = Selection::parse(&args.select, args.seed, &args.ranking)?;
    let cache_dir = match &args.cache {
        Some(d) => d.clone(),
        None => cache::default_cache_dir()?,
    };
    let env = EnvChoice {
        kind: args.env,
        phi: args.phi,
        cell: None,
    };
    let yanked = if args.include_yanked {
        Yanked::Include
    } else {
        Yanked::Skip
    };
    let options = PullOptions {
        yanked,
        max_depth: args.max_depth,
    };
    let pulled = pull_from(&client, &env, args.k, &selection, &cache_dir, options)?;
    for m in &pulled.models {
        if let Some(w) = yank_warning(m, &selection) {
            eprintln!("{w}");
        }
    }
    if let Some(r) = &pulled.ranking {
        eprintln!(
            "best-fit ranking on {} random-action transitions (seed {}):",
            r.transitions, r.seed
        );
        for c in &r.candidates {
            eprintln!(
                "  {}  φ={:+.3}  cell={}  one-step MSE {:.6}",
                c.digest, c.phi, c.cell, c.error
            );
        }
        eprintln!("ranking written to {}", args.ranking.display());
    }
    let rows = pulled.models.iter().zip(&pulled.paths).zip(&pulled.fetched);
    for (((m, p), f), depth) in rows.zip(&pulled.depths) {
        let how = match f {
            Fetched::Cached => "cached",
            Fetched::Downloaded => "downloaded",
            Fetched::Replaced => "re-downloaded (cache entry failed verification)",
        };
        let closure = match depth {
            0 => String::new(),
            d => format!(", aggregate of depth {d} with its parents"),
        };
        eprintln!(
            "{} φ={:+.3} cell={} → {} ({how}{closure})",
            m.digest,
            m.phi,
            m.cell,
            p.display()
        );
    }
    let joined: Vec<String> = pulled
        .paths
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    println!("{}", joined.join(","));
    Ok(())
}
