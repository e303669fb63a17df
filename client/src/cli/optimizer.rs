//! `--optimizer SPEC`: the planner's trajectory optimiser and its parameters in one value —
//! `cem` (the default), `icem`, `icem:population=75,population_decay_factor=1.3`,
//! `mppi:gamma=10`, or `@FILE.toml` (a table with `name` and the same keys). This module
//! only parses: names, keys and numbers. Whether the values make sense (ranges, a
//! population that decays below its elites, non-finite numbers) is the planner's
//! [`CemConfig::validate`](transam_planner::CemConfig::validate), which
//! [`check_planner`] reports under the flag's name before planning starts.

use anyhow::bail;
use transam_planner::{CemConfig, IcemConfig, MppiConfig, Optimizer};

/// The parameters each optimiser takes in the spec (mbrl-lib's names; `population` and
/// `iterations` also as mbrl-lib's `population_size` and `num_iterations`).
const ICEM_KEYS: &[&str] = &[
    "population",
    "elite_ratio",
    "iterations",
    "population_decay_factor",
    "colored_noise_exponent",
    "keep_elite_frac",
    "alpha",
];
const MPPI_KEYS: &[&str] = &["population", "iterations", "gamma", "sigma", "beta"];

/// mbrl-lib's names for ours.
fn canonical(key: &str) -> &str {
    match key {
        "population_size" => "population",
        "num_iterations" => "iterations",
        other => other,
    }
}

/// A clap value parser for `--optimizer` (clap names the flag in the error).
pub fn parse_optimizer(text: &str) -> Result<Optimizer, String> {
    if let Some(path) = text.strip_prefix('@') {
        return from_file(path);
    }
    let (name, params) = match text.split_once(':') {
        Some((name, params)) => (name, params),
        None => (text, ""),
    };
    let mut pairs = Vec::new();
    for item in params.split(',').filter(|p| !p.trim().is_empty()) {
        let Some((key, value)) = item.split_once('=') else {
            return Err(format!(
                "{item:?} is not KEY=VALUE (e.g. icem:population=75,population_decay_factor=1.3)"
            ));
        };
        pairs.push((key.trim().to_string(), value.trim().to_string()));
    }
    build(name.trim(), &pairs)
}

/// `@FILE.toml`: `name = "icem"` and the optimiser's keys, e.g. `population = 75`.
fn from_file(path: &str) -> Result<Optimizer, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {path:?}: {e}"))?;
    let table: toml::Table = text
        .parse()
        .map_err(|e| format!("{path:?} is not TOML: {e}"))?;
    let Some(name) = table.get("name").and_then(|n| n.as_str()) else {
        return Err(format!(
            "{path:?} needs name = \"cem\", \"icem\" or \"mppi\""
        ));
    };
    let mut pairs = Vec::new();
    for (key, value) in table.iter().filter(|(k, _)| *k != "name") {
        let value = match value {
            toml::Value::Integer(i) => i.to_string(),
            toml::Value::Float(f) => f.to_string(),
            other => {
                return Err(format!("{path:?}: {key} = {other} is not a number"));
            }
        };
        pairs.push((key.clone(), value));
    }
    build(name, &pairs).map_err(|e| format!("{path:?}: {e}"))
}

fn count(key: &str, value: &str) -> Result<usize, String> {
    value
        .parse()
        .map_err(|_| format!("{key}={value} is not a whole number"))
}

/// Any number, NaN and infinities included: the planner's check refuses those naming the
/// parameter.
fn number(key: &str, value: &str) -> Result<f32, String> {
    value
        .parse()
        .map_err(|_| format!("{key}={value} is not a number"))
}

/// The optimiser `name` with `pairs` over its defaults; refuses unknown names, unknown
/// keys, keys of another optimiser and keys given twice.
fn build(name: &str, pairs: &[(String, String)]) -> Result<Optimizer, String> {
    let keys: &[&str] = match name {
        "cem" => &[],
        "icem" => ICEM_KEYS,
        "mppi" => MPPI_KEYS,
        other => {
            return Err(format!("unknown optimizer {other:?}: cem, icem or mppi"));
        }
    };
    let mut seen: Vec<&str> = Vec::new();
    for (key, _) in pairs {
        let key = canonical(key);
        if seen.contains(&key) {
            return Err(format!("{key} is given twice"));
        }
        seen.push(key);
        if keys.contains(&key) {
            continue;
        }
        let owners: Vec<&str> = [("icem", ICEM_KEYS), ("mppi", MPPI_KEYS)]
            .iter()
            .filter(|(_, k)| k.contains(&key))
            .map(|(n, _)| *n)
            .collect();
        return Err(match (name, owners.is_empty()) {
            ("cem", false) => format!(
                "{key} is a parameter of {}, not of cem (cem's population, elites and \
                 iterations are --samples, --elites and --iterations)",
                owners.join(" and ")
            ),
            ("cem", true) => format!(
                "unknown parameter {key}: cem takes none here (its population, elites and \
                 iterations are --samples, --elites and --iterations)"
            ),
            (_, false) => format!(
                "{key} is a parameter of {}, not of {name} ({name} takes {})",
                owners.join(" and "),
                keys.join(", ")
            ),
            (_, true) => format!(
                "unknown {name} parameter {key} ({name} takes {})",
                keys.join(", ")
            ),
        });
    }
    Ok(match name {
        "icem" => {
            let mut c = IcemConfig::default();
            for (key, value) in pairs {
                match canonical(key) {
                    "population" => c.population = count(key, value)?,
                    "iterations" => c.iterations = count(key, value)?,
                    "elite_ratio" => c.elite_ratio = number(key, value)?,
                    "population_decay_factor" => c.population_decay_factor = number(key, value)?,
                    "colored_noise_exponent" => c.colored_noise_exponent = number(key, value)?,
                    "keep_elite_frac" => c.keep_elite_frac = number(key, value)?,
                    _ => c.alpha = number(key, value)?,
                }
            }
            Optimizer::Icem(c)
        }
        "mppi" => {
            let mut c = MppiConfig::default();
            for (key, value) in pairs {
                match canonical(key) {
                    "population" => c.population = count(key, value)?,
                    "iterations" => c.iterations = count(key, value)?,
                    "gamma" => c.gamma = number(key, value)?,
                    "sigma" => c.sigma = number(key, value)?,
                    _ => c.beta = number(key, value)?,
                }
            }
            Optimizer::Mppi(c)
        }
        _ => Optimizer::Cem,
    })
}

/// Refuses a planner configuration before anything runs, naming the flag: `--optimizer`
/// for an iCEM or MPPI parameter out of range (the reason names the parameter),
/// `--samples`, `--particles`, … for the rest; and CEM's own flags changed while another
/// optimiser is chosen (they would be ignored).
pub fn check_planner(config: &CemConfig) -> anyhow::Result<()> {
    if !config.optimizer.is_cem() {
        let cem = CemConfig::default();
        for (flag, given, default) in [
            ("samples", config.samples, cem.samples),
            ("elites", config.elites, cem.elites),
            ("iterations", config.iterations, cem.iterations),
        ] {
            if given != default {
                bail!(
                    "--{flag}: sets CEM's {flag}, which {} does not use: give its own in \
                     --optimizer (e.g. {}:population=150,iterations=3)",
                    config.optimizer.name(),
                    config.optimizer.name()
                );
            }
        }
    }
    match config.validate() {
        Err(transam_planner::PlannerError::InvalidConfig { field, reason }) => {
            bail!("--{field}: {reason}")
        }
        Err(other) => Err(other.into()),
        Ok(()) => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn specs_parse_over_the_defaults() {
        assert_eq!(parse_optimizer("cem"), Ok(Optimizer::Cem));
        assert_eq!(
            parse_optimizer("icem"),
            Ok(Optimizer::Icem(IcemConfig::default()))
        );
        assert_eq!(
            parse_optimizer("icem:population=75,population_decay_factor=1.3"),
            Ok(Optimizer::Icem(IcemConfig {
                population: 75,
                population_decay_factor: 1.3,
                ..IcemConfig::default()
            }))
        );
        // mbrl-lib's names for the population and the iterations work too.
        assert_eq!(
            parse_optimizer("mppi:gamma=10, population_size=50,num_iterations=2"),
            Ok(Optimizer::Mppi(MppiConfig {
                gamma: 10.0,
                population: 50,
                iterations: 2,
                ..MppiConfig::default()
            }))
        );
    }

    #[test]
    fn bad_specs_are_refused_naming_what_is_wrong() {
        for (spec, says) in [
            ("pso", "unknown optimizer \"pso\""),
            ("icem:gamma=1", "gamma is a parameter of mppi, not of icem"),
            (
                "mppi:keep_elite_frac=0.2",
                "keep_elite_frac is a parameter of icem",
            ),
            ("cem:population=100", "--samples"),
            ("cem:colour=1", "unknown parameter colour"),
            ("icem:decay=1.3", "unknown icem parameter decay"),
            (
                "icem:population=75.5",
                "population=75.5 is not a whole number",
            ),
            ("mppi:gamma=hot", "gamma=hot is not a number"),
            ("icem:population", "is not KEY=VALUE"),
            (
                "icem:population=5,population_size=6",
                "population is given twice",
            ),
        ] {
            let err = parse_optimizer(spec).unwrap_err();
            assert!(err.contains(says), "{spec}: {err}");
        }
    }

    #[test]
    fn out_of_range_values_are_refused_by_the_check_naming_the_flag_and_parameter() {
        let config = |spec: &str| CemConfig {
            optimizer: parse_optimizer(spec).unwrap(),
            ..CemConfig::default()
        };
        for (spec, says) in [
            ("icem:colored_noise_exponent=6", "colored_noise_exponent"),
            ("icem:alpha=inf", "alpha"),
            (
                "icem:population=20,population_decay_factor=3",
                "below its 2 elites",
            ),
            ("mppi:gamma=0", "gamma"),
            ("mppi:sigma=NaN", "sigma"),
        ] {
            let err = check_planner(&config(spec)).unwrap_err().to_string();
            assert!(err.starts_with("--optimizer: "), "{spec}: {err}");
            assert!(err.contains(says), "{spec}: {err}");
        }
        check_planner(&config("icem")).unwrap();
        // CEM's flags with another optimiser would be ignored: refused.
        let ignored = CemConfig {
            samples: 100,
            ..config("icem")
        };
        let err = check_planner(&ignored).unwrap_err().to_string();
        assert!(err.starts_with("--samples: "), "{err}");
    }

    #[test]
    fn a_toml_file_gives_the_same_optimizer() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("icem.toml");
        std::fs::write(
            &path,
            "name = \"icem\"\npopulation = 75\npopulation_decay_factor = 1.3\n",
        )
        .unwrap();
        let from_file = parse_optimizer(&format!("@{}", path.display())).unwrap();
        assert_eq!(
            Ok(from_file),
            parse_optimizer("icem:population=75,population_decay_factor=1.3")
        );
        std::fs::write(&path, "name = \"mppi\"\nelite_ratio = 0.1\n").unwrap();
        let err = parse_optimizer(&format!("@{}", path.display())).unwrap_err();
        assert!(err.contains("elite_ratio is a parameter of icem"), "{err}");
        let err = parse_optimizer("@/nonexistent/optimizer.toml").unwrap_err();
        assert!(err.contains("cannot read"), "{err}");
    }
}
