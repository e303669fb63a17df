//! The cell configuration file (TOML): addresses, hole pose, limits, reset, state scaling.
//! Every value is checked at start-up; an error names the field (`section.key`).

use std::net::{IpAddr, Ipv4Addr};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use transam_env::EnvError;

/// The whole cell configuration. See `client/ur5/cell.example.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellConfig {
    pub controller: ControllerConfig,
    #[serde(default)]
    pub ft300: Ft300Config,
    #[serde(default)]
    pub gripper: GripperConfig,
    pub hole: HoleConfig,
    #[serde(default)]
    pub limits: LimitsConfig,
    #[serde(default)]
    pub reset: ResetConfig,
    #[serde(default)]
    pub scaling: ScalingConfig,
    /// JSONL step log; none = no log.
    #[serde(default)]
    pub log_path: Option<PathBuf>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// The UR controller's address.
    pub host: IpAddr,
    #[serde(default = "d_rtde_port")]
    pub rtde_port: u16,
    #[serde(default = "d_secondary_port")]
    pub secondary_port: u16,
    #[serde(default = "d_connect_timeout_ms")]
    pub connect_timeout_ms: u64,
    /// Send `transam_control` over the secondary interface (false: the operator runs it).
    #[serde(default = "d_true")]
    pub send_program: bool,
    /// A controller data package older than this means the link is lost (ms).
    #[serde(default = "d_link_timeout_ms")]
    pub link_timeout_ms: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ft300Config {
    /// Address of the FT300 stream; defaults to the controller's host (the URCap).
    pub host: Option<IpAddr>,
    pub port: u16,
    /// A frame older than this is stale (ms); the URCap streams at about 100 Hz.
    pub stale_ms: u64,
}

impl Default for Ft300Config {
    fn default() -> Self {
        Self {
            host: None,
            port: 63351,
            stale_ms: 100,
        }
    }
}

/// Where the gripper pose comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperSource {
    /// From the arm's TCP pose plus `offset` (no motion capture in the cell).
    Arm,
    /// From an OptiTrack rigid body over NatNet.
    Natnet,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GripperConfig {
    pub source: GripperSource,
    /// Peg tip relative to the TCP, base frame (m), for `source = "arm"`.
    pub offset: [f64; 3],
    pub natnet_interface: Ipv4Addr,
    pub natnet_port: u16,
    pub natnet_rigid_body_id: i32,
    /// NatNet protocol version `major.minor` of the Motive server.
    pub natnet_version: String,
    pub stale_ms: u64,
}

impl Default for GripperConfig {
    fn default() -> Self {
        Self {
            source: GripperSource::Arm,
            offset: [0.0; 3],
            natnet_interface: Ipv4Addr::UNSPECIFIED,
            natnet_port: 1511,
            natnet_rigid_body_id: 1,
            natnet_version: "4.1".into(),
            stale_ms: 100,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HoleConfig {
    /// Hole entry centre in the robot base frame (m).
    pub position: [f64; 3],
    /// Hole axis tilt about the base Y axis (rad).
    pub phi: f64,
    #[serde(default = "d_depth")]
    pub depth: f64,
    /// Inserted when the peg tip is this deep in the hole (m).
    #[serde(default = "d_insert_depth")]
    pub insert_depth: f64,
    /// ... and this close to the hole axis (m).
    #[serde(default = "d_capture_radius")]
    pub capture_radius: f64,
    /// ... and the force below this (N): with the gripper estimated from the arm pose, a
    /// peg pressed on the surface would otherwise look inserted.
    #[serde(default = "d_success_force")]
    pub success_force_max: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// Per-axis action bound |v_X|, |v_Y|, |v_Z| (m/s).
    pub action_bound: f64,
    /// Tip speed clamp in the URScript program (m/s).
    pub max_speed: f64,
    /// speedl/stopl acceleration (m/s²).
    pub accel: f64,
    /// The episode ends above this force magnitude (N, biased).
    pub force_limit: f64,
    /// The episode ends when the gripper is farther than this from the hole (m).
    pub distance_limit: f64,
    /// The program stops the arm when a command is older than this (s).
    pub command_timeout: f64,
    /// RTDE watchdog minimum update rate (Hz).
    pub watchdog_hz: f64,
    pub max_steps: usize,
    pub control_hz: f64,
    /// Each step's command goes out this long after the tick at which the state it was
    /// planned from was sampled: the planner's compute budget. A fixed offset keeps
    /// the command period at the tick period and the state-to-command latency constant
    /// whatever the compute takes, as long as it fits. `"auto"` (the default) fits it to
    /// the session's planner before the first planned step ([`ComputeBudget::fit`]); a
    /// number of ms fixes it; 0 sends each command as soon as `step` is called (the
    /// period then varies with the compute time).
    pub compute_budget_ms: ComputeBudget,
    /// What a step needs besides the planner (ms): reading the state and the F/T sensor,
    /// checking it, sending the command. The budget must leave it free in every period.
    pub io_margin_ms: f64,
}

/// `limits.compute_budget_ms`: fitted to the planner (`"auto"`) or fixed (ms).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ComputeBudget {
    Auto,
    Fixed(f64),
}

/// How much slower than the worst act() measured before the session the budget allows
/// for: the calibration sees a few dozen steps, a session thousands, and a GEMM-bound
/// act() on a shared core varies by up to 2× between minutes (docs/performance.md).
pub const BUDGET_HEADROOM: f64 = 1.5;

impl ComputeBudget {
    /// The budget for a planner whose act() took at most `worst_ms` over the calibration
    /// steps: [`BUDGET_HEADROOM`] × `worst_ms` for `Auto`, refused when that does not fit
    /// the control period less the I/O margin (the error says what would fit); the value
    /// itself for `Fixed`.
    pub fn fit(self, worst_ms: f64, limits: &LimitsConfig) -> Result<f64, EnvError> {
        let room = 1e3 / limits.control_hz - limits.io_margin_ms;
        match self {
            ComputeBudget::Fixed(ms) => Ok(ms),
            ComputeBudget::Auto => {
                let want = BUDGET_HEADROOM * worst_ms;
                if want.is_finite() && want <= room {
                    Ok(want.max(1.0))
                } else {
                    Err(bad(
                        "limits.compute_budget_ms",
                        format!(
                            "the planner took up to {worst_ms:.1} ms per step; with {BUDGET_HEADROOM}× \
                             headroom that is {want:.1} ms, more than the {room:.1} ms a \
                             {hz} Hz cell leaves after limits.io_margin_ms = {io} ms. Plan with \
                             fewer particles or sources, a cheaper optimiser (--optimizer \
                             icem:population=90,iterations=5 does 1/5 of CEM's work), more \
                             --threads, or lower limits.control_hz (docs/performance.md and \
                             docs/ur5.md list what fits)",
                            hz = limits.control_hz,
                            io = limits.io_margin_ms,
                        ),
                    ))
                }
            }
        }
    }
}

impl std::str::FromStr for ComputeBudget {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s.trim() == "auto" {
            return Ok(ComputeBudget::Auto);
        }
        s.trim()
            .parse::<f64>()
            .map(ComputeBudget::Fixed)
            .map_err(|_| format!("{s:?} is neither \"auto\" nor a number of milliseconds"))
    }
}

impl std::fmt::Display for ComputeBudget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ComputeBudget::Auto => f.write_str("auto"),
            ComputeBudget::Fixed(ms) => write!(f, "{ms}"),
        }
    }
}

impl Serialize for ComputeBudget {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            ComputeBudget::Auto => s.serialize_str("auto"),
            ComputeBudget::Fixed(ms) => s.serialize_f64(*ms),
        }
    }
}

impl<'de> Deserialize<'de> for ComputeBudget {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = ComputeBudget;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("\"auto\" or a number of milliseconds")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<ComputeBudget, E> {
                Ok(ComputeBudget::Fixed(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<ComputeBudget, E> {
                Ok(ComputeBudget::Fixed(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<ComputeBudget, E> {
                Ok(ComputeBudget::Fixed(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<ComputeBudget, E> {
                match v {
                    "auto" => Ok(ComputeBudget::Auto),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(v), &self)),
                }
            }
        }
        d.deserialize_any(Visitor)
    }
}

impl Default for LimitsConfig {
    fn default() -> Self {
        Self {
            action_bound: 0.01,
            max_speed: 0.015,
            accel: 0.5,
            force_limit: 30.0,
            distance_limit: 0.05,
            command_timeout: 0.5,
            watchdog_hz: 2.0,
            max_steps: 100,
            control_hz: 5.0,
            compute_budget_ms: ComputeBudget::Auto,
            io_margin_ms: 20.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ResetConfig {
    /// Start height above the hole entry, base Z (m).
    pub height: f64,
    /// Seeded start offset, uniform in ±this on base X and Y (m).
    pub xy_offset: f64,
    /// Reset speed (m/s), low on purpose.
    pub speed: f64,
    /// Reset gives up after this long (s).
    pub timeout_s: f64,
    /// Start pose reached within this distance (m).
    pub tolerance: f64,
}

impl Default for ResetConfig {
    fn default() -> Self {
        Self {
            height: 0.015,
            xy_offset: 0.004,
            speed: 0.01,
            timeout_s: 20.0,
            tolerance: 0.0005,
        }
    }
}

/// Divisors of the state groups (paper: "normalized by a predefined constant").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScalingConfig {
    /// Metres per state unit for p_grp and p_arm.
    pub position: f64,
    /// Newtons per state unit for f.
    pub force: f64,
}

impl Default for ScalingConfig {
    fn default() -> Self {
        Self {
            position: 0.01,
            force: 10.0,
        }
    }
}

fn d_rtde_port() -> u16 {
    30004
}
fn d_secondary_port() -> u16 {
    30002
}
fn d_connect_timeout_ms() -> u64 {
    2000
}
fn d_link_timeout_ms() -> u64 {
    100
}
fn d_true() -> bool {
    true
}
fn d_depth() -> f64 {
    0.010
}
fn d_insert_depth() -> f64 {
    0.008
}
fn d_capture_radius() -> f64 {
    0.001
}
fn d_success_force() -> f64 {
    5.0
}

fn bad(field: &str, reason: impl Into<String>) -> EnvError {
    EnvError::invalid(field, reason)
}

fn positive(field: &str, v: f64) -> Result<(), EnvError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(bad(field, format!("must be a finite number > 0, got {v}")))
    }
}

impl CellConfig {
    /// Reads and validates a TOML file.
    pub fn load(path: &Path) -> Result<CellConfig, EnvError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            bad(
                "cell config",
                format!("cannot read {}: {e}", path.display()),
            )
        })?;
        Self::from_toml(&text)
    }

    /// Parses and validates TOML text.
    pub fn from_toml(text: &str) -> Result<CellConfig, EnvError> {
        let cfg: CellConfig = toml::from_str(text).map_err(|e| {
            let field = e.span().map_or_else(String::new, |s| {
                let line = text[..s.start.min(text.len())].lines().count().max(1);
                format!(" (line {line})")
            });
            bad("cell config", format!("{}{field}", e.message()))
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every value; the error names the field.
    pub fn validate(&self) -> Result<(), EnvError> {
        let c = &self.controller;
        if c.rtde_port == 0 || c.secondary_port == 0 {
            return Err(bad(
                "controller.rtde_port/secondary_port",
                "port 0 is not a controller port",
            ));
        }
        if c.connect_timeout_ms == 0 {
            return Err(bad("controller.connect_timeout_ms", "must be > 0"));
        }
        if !(8..=10_000).contains(&c.link_timeout_ms) {
            return Err(bad(
                "controller.link_timeout_ms",
                format!("must be in 8..=10000 ms, got {}", c.link_timeout_ms),
            ));
        }
        if self.ft300.port == 0 {
            return Err(bad("ft300.port", "must not be 0"));
        }
        if !(5..=10_000).contains(&self.ft300.stale_ms) {
            return Err(bad(
                "ft300.stale_ms",
                format!("must be in 5..=10000 ms, got {}", self.ft300.stale_ms),
            ));
        }
        let g = &self.gripper;
        if g.offset.iter().any(|v| !v.is_finite() || v.abs() > 0.5) {
            return Err(bad(
                "gripper.offset",
                format!(
                    "each component must be finite and within ±0.5 m, got {:?}",
                    g.offset
                ),
            ));
        }
        if g.source == GripperSource::Natnet {
            self.natnet_version()?;
            if !(5..=10_000).contains(&g.stale_ms) {
                return Err(bad(
                    "gripper.stale_ms",
                    format!("must be in 5..=10000 ms, got {}", g.stale_ms),
                ));
            }
        }
        let h = &self.hole;
        if h.position.iter().any(|v| !v.is_finite() || v.abs() > 1.5) {
            return Err(bad(
                "hole.position",
                format!(
                    "must be finite and within the UR5's reach (±1.5 m), got {:?}",
                    h.position
                ),
            ));
        }
        if !h.phi.is_finite() || h.phi.abs() > 0.8 {
            return Err(bad(
                "hole.phi",
                format!("must be within ±0.8 rad, got {}", h.phi),
            ));
        }
        positive("hole.depth", h.depth)?;
        positive("hole.insert_depth", h.insert_depth)?;
        if h.insert_depth > h.depth {
            return Err(bad(
                "hole.insert_depth",
                format!("{} is deeper than hole.depth {}", h.insert_depth, h.depth),
            ));
        }
        positive("hole.capture_radius", h.capture_radius)?;
        positive("hole.success_force_max", h.success_force_max)?;
        let l = &self.limits;
        positive("limits.action_bound", l.action_bound)?;
        positive("limits.max_speed", l.max_speed)?;
        if l.max_speed > 0.25 {
            return Err(bad(
                "limits.max_speed",
                format!(
                    "{} m/s is above the 0.25 m/s this bridge allows near a hole",
                    l.max_speed
                ),
            ));
        }
        positive("limits.accel", l.accel)?;
        positive("limits.force_limit", l.force_limit)?;
        if h.success_force_max >= l.force_limit {
            return Err(bad(
                "hole.success_force_max",
                "must be below limits.force_limit",
            ));
        }
        positive("limits.distance_limit", l.distance_limit)?;
        positive("limits.command_timeout", l.command_timeout)?;
        positive("limits.watchdog_hz", l.watchdog_hz)?;
        positive("limits.control_hz", l.control_hz)?;
        if l.control_hz > 125.0 {
            return Err(bad(
                "limits.control_hz",
                "must not exceed the controller's 125 Hz",
            ));
        }
        if l.watchdog_hz * 1.0 > l.control_hz {
            return Err(bad(
                "limits.watchdog_hz",
                format!(
                    "{} Hz would fire between two {} Hz steps",
                    l.watchdog_hz, l.control_hz
                ),
            ));
        }
        if l.command_timeout < 1.0 / l.control_hz {
            return Err(bad(
                "limits.command_timeout",
                "must be at least one control period",
            ));
        }
        if l.max_steps == 0 {
            return Err(bad("limits.max_steps", "must be > 0"));
        }
        let period_ms = 1e3 / l.control_hz;
        if !(l.io_margin_ms.is_finite() && l.io_margin_ms >= 0.0 && l.io_margin_ms < period_ms) {
            return Err(bad(
                "limits.io_margin_ms",
                format!(
                    "{} ms must be >= 0 and below the {period_ms} ms control period",
                    l.io_margin_ms
                ),
            ));
        }
        if let ComputeBudget::Fixed(ms) = l.compute_budget_ms
            && !(ms.is_finite() && ms >= 0.0 && ms <= period_ms - l.io_margin_ms)
        {
            return Err(bad(
                "limits.compute_budget_ms",
                format!(
                    "{ms} ms must be >= 0 and leave limits.io_margin_ms = {} ms of the \
                     {period_ms} ms control period (or \"auto\")",
                    l.io_margin_ms
                ),
            ));
        }
        let r = &self.reset;
        positive("reset.height", r.height)?;
        if r.height >= l.distance_limit {
            return Err(bad(
                "reset.height",
                "start pose must be inside limits.distance_limit",
            ));
        }
        if !r.xy_offset.is_finite() || r.xy_offset < 0.0 {
            return Err(bad(
                "reset.xy_offset",
                format!("must be >= 0, got {}", r.xy_offset),
            ));
        }
        positive("reset.speed", r.speed)?;
        if r.speed > l.max_speed {
            return Err(bad("reset.speed", "must not exceed limits.max_speed"));
        }
        positive("reset.timeout_s", r.timeout_s)?;
        positive("reset.tolerance", r.tolerance)?;
        positive("scaling.position", self.scaling.position)?;
        positive("scaling.force", self.scaling.force)?;
        Ok(())
    }

    /// The NatNet version as the crate's type.
    pub fn natnet_version(&self) -> Result<natnet::Version, EnvError> {
        let field = "gripper.natnet_version";
        let v = &self.gripper.natnet_version;
        let (a, b) = v
            .split_once('.')
            .ok_or_else(|| bad(field, format!("expected major.minor, got {v:?}")))?;
        let major: u8 = a
            .parse()
            .map_err(|_| bad(field, format!("bad major in {v:?}")))?;
        let minor: u8 = b
            .parse()
            .map_err(|_| bad(field, format!("bad minor in {v:?}")))?;
        let version = natnet::Version::new(major, minor, 0, 0);
        natnet::Decoder::new(version).map_err(|e| bad(field, format!("{v}: {e}")))?;
        Ok(version)
    }

    /// The FT300 address (defaults to the controller's host).
    pub fn ft300_host(&self) -> IpAddr {
        self.ft300.host.unwrap_or(self.controller.host)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
[controller]
host = "127.0.0.1"
[hole]
position = [-0.1, -0.45, 0.05]
phi = 0.1745
"#;

    #[test]
    fn minimal_config_gets_defaults() {
        let c = CellConfig::from_toml(MINIMAL).unwrap();
        assert_eq!(c.controller.rtde_port, 30004);
        assert_eq!(c.limits.max_steps, 100);
        assert_eq!(c.gripper.source, GripperSource::Arm);
    }

    #[test]
    fn example_file_is_valid() {
        let text = include_str!("../cell.example.toml");
        CellConfig::from_toml(text).unwrap();
    }

    fn err_of(extra: &str) -> String {
        CellConfig::from_toml(&format!("{MINIMAL}{extra}"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_values_name_their_field() {
        assert!(err_of("[limits]\nforce_limit = -1.0\n").contains("limits.force_limit"));
        assert!(err_of("[limits]\nmax_speed = 2.0\n").contains("limits.max_speed"));
        assert!(err_of("[reset]\nheight = 0.2\n").contains("reset.height"));
        assert!(
            err_of("[gripper]\nsource = \"natnet\"\nnatnet_version = \"9.9\"\n")
                .contains("gripper.natnet_version")
        );
        let budget = err_of("[limits]\ncompute_budget_ms = 200.0\n");
        assert!(budget.contains("limits.compute_budget_ms"), "{budget}");
        // 190 ms fits the 200 ms period but not its 20 ms I/O margin.
        let budget = err_of("[limits]\ncompute_budget_ms = 190\n");
        assert!(
            budget.contains("limits.compute_budget_ms") && budget.contains("io_margin_ms"),
            "{budget}"
        );
        let word = err_of("[limits]\ncompute_budget_ms = \"fast\"\n");
        assert!(word.contains("\"auto\" or a number"), "{word}");
        let margin = err_of("[limits]\nio_margin_ms = 200.0\n");
        assert!(margin.contains("limits.io_margin_ms"), "{margin}");
        let unknown = err_of("[limits]\nforce_limt = 3.0\n");
        assert!(unknown.contains("force_limt"), "{unknown}");
        let bad_phi = CellConfig::from_toml(&MINIMAL.replace("0.1745", "2.0"))
            .unwrap_err()
            .to_string();
        assert!(bad_phi.contains("hole.phi"), "{bad_phi}");
    }

    #[test]
    fn the_compute_budget_is_auto_by_default_or_fixed() {
        let c = CellConfig::from_toml(MINIMAL).unwrap();
        assert_eq!(c.limits.compute_budget_ms, ComputeBudget::Auto);
        let fixed = |extra: &str| {
            CellConfig::from_toml(&format!("{MINIMAL}[limits]\n{extra}\n"))
                .unwrap()
                .limits
                .compute_budget_ms
        };
        assert_eq!(fixed("compute_budget_ms = 60"), ComputeBudget::Fixed(60.0));
        assert_eq!(fixed("compute_budget_ms = 0.0"), ComputeBudget::Fixed(0.0));
        assert_eq!(fixed("compute_budget_ms = \"auto\""), ComputeBudget::Auto);
        // Round trip through the instance description's serialisation.
        for b in [ComputeBudget::Auto, ComputeBudget::Fixed(42.5)] {
            let json = serde_json::to_string(&b).unwrap();
            assert_eq!(serde_json::from_str::<ComputeBudget>(&json).unwrap(), b);
            assert_eq!(b.to_string().parse::<ComputeBudget>(), Ok(b));
        }
        assert!("soon".parse::<ComputeBudget>().is_err());
    }

    #[test]
    fn auto_fits_the_planner_with_headroom_and_refuses_what_the_period_cannot_hold() {
        let limits = LimitsConfig::default(); // 5 Hz, 20 ms I/O margin: 180 ms of room
        assert_eq!(ComputeBudget::Auto.fit(40.0, &limits).unwrap(), 60.0);
        assert_eq!(ComputeBudget::Auto.fit(120.0, &limits).unwrap(), 180.0);
        // A planner this fast still gets a budget of at least 1 ms.
        assert_eq!(ComputeBudget::Auto.fit(0.1, &limits).unwrap(), 1.0);
        let err = ComputeBudget::Auto
            .fit(121.0, &limits)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("limits.compute_budget_ms") && err.contains("121.0 ms"),
            "{err}"
        );
        assert!(ComputeBudget::Auto.fit(f64::NAN, &limits).is_err());
        // A fixed budget is the cell's choice, whatever the planner took.
        assert_eq!(
            ComputeBudget::Fixed(60.0).fit(500.0, &limits).unwrap(),
            60.0
        );
    }
}
