//! Step 6 of the demo: what it measured, as `demo.json` and as the per-seed comparison on
//! stdout.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::K;
use crate::experiment::report::{SourceInfo, Summary};
use crate::mbrl::Method;
use crate::stats;

/// One method's sessions in `demo.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodResult {
    /// First-success episode per session seed (`null`: never), in the order of `seeds`.
    pub first_success: Vec<Option<usize>>,
    /// Mean first success over all sessions, a session that never succeeded counting as
    /// `never_counts_as`.
    pub mean_first_success: f64,
    pub never: usize,
    /// (e, fraction of sessions whose first success is ≤ e).
    pub success_rate: Vec<(usize, f64)>,
    /// θ_agg rows (label, mean over state dimensions and sessions); empty for scratch.
    pub weight_rows: Vec<(String, f64)>,
    /// Registry run id per session seed.
    pub runs: BTreeMap<u64, i64>,
    /// Digest of the model each session published per session seed (TRANS-AM's; empty
    /// for scratch, which learns no aggregate).
    #[serde(default)]
    pub published: BTreeMap<u64, String>,
}

/// `demo.json`: what the demo measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoResult {
    pub client_version: String,
    pub driver: String,
    pub target_phi: f64,
    pub episodes: usize,
    pub seeds: Vec<u64>,
    /// N + 1: the episode a session that never succeeded counts as in the means.
    pub never_counts_as: usize,
    /// The pulled sources in θ_agg row order.
    pub sources: Vec<SourceInfo>,
    /// "scratch" and "transam".
    pub methods: BTreeMap<String, MethodResult>,
    /// The target's comparison page on the registry.
    pub target_page: String,
    pub seconds: f64,
}

pub(super) fn first_text(first: Option<usize>) -> String {
    first.map_or("never".into(), |f| f.to_string())
}

/// The horizons e of the success rates: 5, 10 and N (those ≤ N).
pub fn success_horizons(episodes: usize) -> Vec<usize> {
    let mut es: Vec<usize> = [5, 10].into_iter().filter(|&e| e < episodes).collect();
    es.push(episodes);
    es
}

/// Mean first success, a session that never succeeded counting as `episodes + 1`.
pub fn mean_first_success(first: &[Option<usize>], episodes: usize) -> f64 {
    let all: Vec<f64> = first
        .iter()
        .map(|f| f.unwrap_or(episodes + 1) as f64)
        .collect();
    stats::mean(&all).unwrap_or(f64::NAN)
}

pub(super) fn method_result(
    summary: &Summary,
    episodes: usize,
    runs: BTreeMap<u64, i64>,
    published: BTreeMap<u64, String>,
) -> MethodResult {
    let first = &summary.first_success;
    MethodResult {
        first_success: first.clone(),
        mean_first_success: mean_first_success(first, episodes),
        never: summary.success.never,
        success_rate: success_horizons(episodes)
            .into_iter()
            .map(|e| (e, stats::success_rate_up_to(first, e)))
            .collect(),
        weight_rows: if summary.method.uses_sources() {
            summary
                .weight_rows
                .iter()
                .cloned()
                .zip(summary.row_weight_mean.iter().copied())
                .collect()
        } else {
            Vec::new()
        },
        runs,
        published,
    }
}

pub(super) fn write_json(path: &Path, result: &DemoResult) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut text = serde_json::to_string_pretty(result).context("serialising demo.json")?;
    text.push('\n');
    let tmp = path.with_extension("json.part");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))
}

/// The comparison on stdout: per seed, then the aggregates.
pub(super) fn print_result(r: &DemoResult) {
    let empty = MethodResult {
        first_success: Vec::new(),
        mean_first_success: f64::NAN,
        never: 0,
        success_rate: Vec::new(),
        weight_rows: Vec::new(),
        runs: BTreeMap::new(),
        published: BTreeMap::new(),
    };
    let scratch = r.methods.get(Method::Scratch.name()).unwrap_or(&empty);
    let transam = r.methods.get(Method::Transam.name()).unwrap_or(&empty);
    let sources: Vec<String> = r.sources.iter().map(|s| s.label.clone()).collect();
    println!(
        "{} φ={:+.2}: TRANS-AM (K={K} nearest: {}) against scratch, {} paired sessions × {} episodes",
        r.driver,
        r.target_phi,
        sources.join(", "),
        r.seeds.len(),
        r.episodes
    );
    println!("first success (episode):");
    println!("seed | scratch | TRANS-AM");
    for (i, seed) in r.seeds.iter().enumerate() {
        let cell = |m: &MethodResult| first_text(m.first_success.get(i).copied().flatten());
        println!("{seed:>4} | {:>7} | {:>8}", cell(scratch), cell(transam));
    }
    let n = r.seeds.len();
    println!(
        "mean first success (never = {}): scratch {:.2}, TRANS-AM {:.2}",
        r.never_counts_as, scratch.mean_first_success, transam.mean_first_success
    );
    println!(
        "never succeeded: scratch {} of {n}, TRANS-AM {} of {n}",
        scratch.never, transam.never
    );
    for (i, (e, rate)) in transam.success_rate.iter().enumerate() {
        let base = scratch.success_rate.get(i).map_or(f64::NAN, |x| x.1);
        println!("success rate up to e={e}: scratch {base:.2}, TRANS-AM {rate:.2}");
    }
    println!("mean θ_agg rows of the TRANS-AM sessions (over state dimensions and sessions):");
    for (label, w) in &transam.weight_rows {
        println!("  {label}: {w:.3}");
    }
}
