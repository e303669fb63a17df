//! Options transam had and no longer has, and the refusal of what they left on disk.
//!
//! Eight research options whose committed results said "did not help" left the product
//! at once; their results stay in `docs/results/` with [`REMOVED_AT`], the revision that
//! produced them. A session that ran with one of them cannot be continued or reused by
//! this transam: it would compute another session.
//!
//! Checkpoints and finished-session files name their session by a fingerprint, a hash of
//! its configuration's JSON, in which a removed option appeared only when it was set (at
//! its default it was left out, so every default session keeps its fingerprint). Such a
//! file's fingerprint matches no configuration this transam can express; [`diagnose`]
//! finds which removed option (at one of the values the pilots used) reproduces it, so
//! the refusal can name the flag.

use std::path::Path;

use anyhow::{Result, bail};
use serde::Serialize;
use serde_json::Value;
use sha2::{Digest, Sha256};
use transam_env::InstanceDescription;
use transam_models::ensemble::EnsembleConfig;
use transam_planner::{CemConfig, Propagation};

use crate::mbrl::{Method, SessionConfig};

/// The revision whose code produced the removed options' results.
pub const REMOVED_AT: &str = "5148485";

/// A removed option: its key in the serialised configuration, its flag, where its
/// results are, and the values the committed runs used (JSON text, as serialised).
#[derive(Debug, Clone, Copy)]
pub struct RemovedOption {
    /// Key in `SessionConfig` (or in its `CemConfig`).
    pub key: &'static str,
    pub flag: &'static str,
    /// Where the committed results of the option are.
    pub results: &'static str,
    /// The values it was run with (JSON text); a fingerprint is checked against these.
    pub tried: &'static [&'static str],
}

const PILOTS: &str = "docs/results/planner-pilots/";

/// Every removed option: the one table of JSON key → flag.
pub const REMOVED_OPTIONS: &[RemovedOption] = &[
    RemovedOption {
        key: "safety_margin",
        flag: "--safety-margin",
        results: PILOTS,
        tried: &["0.05", "0.1", "0.15", "0.2", "0.25", "0.3", "0.5"],
    },
    RemovedOption {
        key: "near_limit_weight",
        flag: "--near-limit-weight",
        results: PILOTS,
        tried: &["2", "3", "5", "10"],
    },
    RemovedOption {
        key: "stop_risk",
        flag: "--stop-risk",
        results: PILOTS,
        tried: &["0.1", "0.3", "0.5", "1.0", "2.0", "3.0", "5.0", "10.0"],
    },
    RemovedOption {
        key: "particle_return",
        flag: "--particle-return",
        results: PILOTS,
        tried: &["\"worst\""],
    },
    RemovedOption {
        key: "plan_choice",
        flag: "--plan-choice",
        results: PILOTS,
        tried: &["\"best_sample\""],
    },
    RemovedOption {
        key: "shield",
        flag: "--shield",
        results: PILOTS,
        tried: &["true"],
    },
    RemovedOption {
        key: "smoothness",
        flag: "--smoothness",
        results: PILOTS,
        tried: &["0.1", "0.2", "0.5", "1.0", "2.0", "5.0"],
    },
];

impl RemovedOption {
    /// The refusal of `file`, written with this option.
    pub fn refusal(&self, file: &Path) -> anyhow::Error {
        anyhow::anyhow!(
            "{} was written with {}, which transam no longer has (its results: {}, revision \
             {REMOVED_AT}); delete it to run the session again without it",
            file.display(),
            self.flag,
            self.results
        )
    }
}

/// The removed option (and its value's JSON) that makes `config`'s session, on `instance`
/// with `sources`, hash to `stored`: what a file with that fingerprint was written with.
/// `None` when no single removed option at a value it was run with does.
pub fn diagnose(
    config: &SessionConfig,
    instance: &InstanceDescription,
    sources: &[String],
    stored: &str,
) -> Result<Option<(&'static RemovedOption, &'static str)>> {
    for option in REMOVED_OPTIONS {
        for &text in option.tried {
            let value: Value = serde_json::from_str(text)?;
            let Some(legacy) = Legacy::with(config, option.key, value) else {
                bail!("no legacy slot for the removed option {}", option.key);
            };
            if legacy.fingerprint(instance, sources)? == stored {
                return Ok(Some((option, text)));
            }
        }
    }
    Ok(None)
}

/// Refuses `file`, whose session's fingerprint `stored` is not `config`'s: naming the
/// removed option it was written with when [`diagnose`] finds one, else as a different
/// session (`otherwise`).
pub fn refuse_mismatch(
    config: &SessionConfig,
    instance: &InstanceDescription,
    sources: &[String],
    stored: &str,
    file: &Path,
    otherwise: impl FnOnce() -> anyhow::Error,
) -> anyhow::Error {
    match diagnose(config, instance, sources, stored) {
        Ok(Some((option, _))) => option.refusal(file),
        Ok(None) => otherwise(),
        Err(e) => e.context(format!("checking {} for removed options", file.display())),
    }
}

/// The fingerprint revision [`REMOVED_AT`] gave `config`'s session with the removed
/// option `key` set to `value` (JSON text): what a file that session wrote carries.
#[cfg(test)]
pub fn legacy_fingerprint(
    config: &SessionConfig,
    instance: &InstanceDescription,
    sources: &[String],
    key: &str,
    value: &str,
) -> Result<String> {
    let Some(legacy) = Legacy::with(config, key, serde_json::from_str(value)?) else {
        bail!("{key} is not a removed option");
    };
    legacy.fingerprint(instance, sources)
}

/// [`SessionConfig`] as revision [`REMOVED_AT`] serialised it: the same fields in the
/// same order, with the removed ones where they stood (left out when `None`, as they were
/// at their defaults).
#[derive(Serialize)]
struct Legacy<'a> {
    method: Method,
    episodes: usize,
    random_episodes: usize,
    train_epochs: usize,
    aux: &'a EnsembleConfig,
    planner: LegacyPlanner,
    seed: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    agg_lr: Option<f32>,
    aux_init: f32,
    #[serde(skip_serializing_if = "Option::is_none")]
    safety_margin: Option<Value>,
    #[serde(skip_serializing_if = "is_zero")]
    safety_barrier: f32,
    #[serde(skip_serializing_if = "Option::is_none")]
    near_limit_weight: Option<Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    stop_risk: Option<Value>,
}

/// [`CemConfig`] as revision [`REMOVED_AT`] serialised it.
#[derive(Serialize)]
struct LegacyPlanner {
    horizon: usize,
    samples: usize,
    elites: usize,
    iterations: usize,
    alpha: f32,
    particles: usize,
    propagation: Propagation,
    #[serde(skip_serializing_if = "Option::is_none")]
    particle_return: Option<Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    plan_choice: Option<Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    shield: Option<Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    smoothness: Option<Value>,
    seed: u64,
}

fn is_zero(x: &f32) -> bool {
    *x == 0.0
}

impl<'a> Legacy<'a> {
    /// `config` with no removed option set.
    fn of(config: &'a SessionConfig) -> Self {
        let CemConfig {
            horizon,
            samples,
            elites,
            iterations,
            alpha,
            particles,
            propagation,
            seed,
            // Only CEM existed at that revision, and CEM leaves the field out.
            optimizer: _,
        } = config.planner;
        Legacy {
            method: config.method,
            episodes: config.episodes,
            random_episodes: config.random_episodes,
            train_epochs: config.train_epochs,
            aux: &config.aux,
            planner: LegacyPlanner {
                horizon,
                samples,
                elites,
                iterations,
                alpha,
                particles,
                propagation,
                particle_return: None,
                plan_choice: None,
                shield: None,
                smoothness: None,
                seed,
            },
            seed: config.seed,
            agg_lr: config.agg_lr,
            aux_init: config.aux_init,
            safety_margin: None,
            safety_barrier: config.safety_barrier,
            near_limit_weight: None,
            stop_risk: None,
        }
    }

    /// `config` with the removed option `key` set to `value`; `None` for a key that is
    /// not a removed option's.
    fn with(config: &'a SessionConfig, key: &str, value: Value) -> Option<Self> {
        let mut legacy = Legacy::of(config);
        let slot = match key {
            "safety_margin" => &mut legacy.safety_margin,
            "near_limit_weight" => &mut legacy.near_limit_weight,
            "stop_risk" => &mut legacy.stop_risk,
            "particle_return" => &mut legacy.planner.particle_return,
            "plan_choice" => &mut legacy.planner.plan_choice,
            "shield" => &mut legacy.planner.shield,
            "smoothness" => &mut legacy.planner.smoothness,
            _ => return None,
        };
        *slot = Some(value);
        Some(legacy)
    }

    /// The fingerprint revision [`REMOVED_AT`] gave this session (`crate::mbrl::fingerprint`).
    fn fingerprint(&self, instance: &InstanceDescription, sources: &[String]) -> Result<String> {
        let text = serde_json::to_string(&(self, instance, sources))?;
        Ok(Sha256::digest(text.as_bytes())
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn instance() -> InstanceDescription {
        InstanceDescription {
            driver: "sim".into(),
            phi: 0.3,
            params: serde_json::Map::new(),
        }
    }

    /// With no removed option set, the legacy form is the current one byte for byte, so
    /// a diagnosis compares like with like (and a default session's fingerprint is the
    /// one revision 5148485 gave it).
    #[test]
    fn the_legacy_form_without_removed_options_is_the_current_serialisation() {
        let mut config = SessionConfig::default();
        let plain = |c: &SessionConfig| {
            (
                serde_json::to_string(&Legacy::of(c)).unwrap(),
                serde_json::to_string(c).unwrap(),
            )
        };
        let (legacy, current) = plain(&config);
        assert_eq!(legacy, current);
        config.agg_lr = Some(0.01);
        config.safety_barrier = 0.02;
        config.planner.particles = 3;
        config.planner.propagation = Propagation::TsInf;
        let (legacy, current) = plain(&config);
        assert_eq!(legacy, current);
        let sources = ["a".to_string()];
        assert_eq!(
            Legacy::of(&config)
                .fingerprint(&instance(), &sources)
                .unwrap(),
            crate::mbrl::fingerprint(&config, &instance(), &sources).unwrap()
        );
    }

    #[test]
    fn a_fingerprint_written_with_a_removed_option_names_it() {
        let config = SessionConfig::default();
        let sources: Vec<String> = Vec::new();
        for option in REMOVED_OPTIONS {
            let text = option.tried[option.tried.len() - 1];
            let legacy =
                Legacy::with(&config, option.key, serde_json::from_str(text).unwrap()).unwrap();
            let file = Path::new("OUT/checkpoints/session-0.ckpt");
            let err = option.refusal(file).to_string();
            assert!(err.contains(option.flag), "{err}");
            let stored = legacy.fingerprint(&instance(), &sources).unwrap();
            let (found, value) = diagnose(&config, &instance(), &sources, &stored)
                .unwrap()
                .unwrap();
            assert_eq!((found.key, value), (option.key, text));
        }
        let current = crate::mbrl::fingerprint(&config, &instance(), &sources).unwrap();
        assert!(
            diagnose(&config, &instance(), &sources, &current)
                .unwrap()
                .is_none()
        );
    }
}
