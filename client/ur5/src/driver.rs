//! [`Ur5Env`]: the UR5 cell as a `transam_env::Environment` (paper §V).
//!
//! State (paper Eq. 4–5), 15 values: `p_grp` (3) gripper (peg tip) position relative to the
//! hole entry, base frame, divided by `scaling.position`; `φ_grp` (6) sin/cos of roll,
//! pitch, yaw; `p_arm` (3) arm tip (TCP) relative to the hole, divided by
//! `scaling.position`; `f` (3) biased wrist force divided by `scaling.force`.
//! Action: tip velocity `[v_X, v_Y, v_Z]` (m/s, base frame) within ±`limits.action_bound`,
//! clamped to `limits.max_speed` in norm (the URScript program clamps the same way).
//! Reward (Eq. 6) on the scaled quantities: `r = −‖p̃_grp − p̃_rest‖² − ‖f̃‖²`, zero with
//! the peg at rest on the hole's bottom ([`Reward`]).
//!
//! Timing: a deadline clock at `limits.control_hz`. `step` returns the state sampled at a
//! tick; the planner computes; the next `step` sends its command `limits.compute_budget_ms`
//! after that tick (it holds until the next step's command), sleeps until the next tick
//! and returns the state sampled there. The period between two commands is the tick
//! period and the state-to-command latency is the budget, whatever the compute takes, as
//! long as it fits the budget (a later command goes out at once and is counted late; one
//! later than the whole period re-bases the clock and is counted as an overrun).
//!
//! The task's rule (reward, state endings) is in `driver/task.rs` and the jitter
//! measurement in `driver/jitter.rs`; the rest stays one file because it is one session
//! with the cell (link, program, clock, episode), whose parts change together.

use std::io::{BufWriter, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use transam_env::{
    EnvError, EnvSpec, Environment, InstanceDescription, RowEnding, Step, StepInfo, Termination,
    TerminationRule, check_action, stop_charge,
};

use crate::config::{CellConfig, ComputeBudget, GripperSource};
use crate::emulator::{robot_mode, runtime_state, safety_mode};
use crate::ft300::{Ft300Stream, FtReading};
use crate::kinematics;
use crate::mocap::NatNetGripper;
use crate::rtde::{self, Recipe, RtdeClient, RtdeStream, Value};
use crate::urscript::{self, ScriptParams};

mod jitter;
mod task;
pub use jitter::{
    JITTER_TOLERANCE_MS, JitterReport, busy_compute, measure_jitter, measure_jitter_with,
    percentile,
};
pub use task::Reward;
use task::{StateEnding, hole_coordinates, state_ending};

/// A command this much after its send time counts as late (sleep granularity).
const LATE_MARGIN: Duration = Duration::from_millis(1);
/// Timed planner steps before a session with `limits.compute_budget_ms = "auto"` (after
/// one untimed warm-up step, which grows the planner's buffers).
pub const COMPUTE_CALIBRATION_STEPS: usize = 20;

/// State dimension (Eq. 4).
pub const STATE_DIM: usize = 15;
/// Output variables the driver reads, in recipe order.
pub const OUTPUT_NAMES: [&str; 8] = [
    "timestamp",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "actual_TCP_force",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "safety_status_bits",
];

/// One controller sample as the driver uses it.
#[derive(Debug, Clone, Copy)]
struct Sample {
    time: f64,
    tcp: [f64; 6],
    tcp_speed: f64,
    robot_mode: i32,
    safety_mode: i32,
    runtime_state: u32,
    age: Duration,
}

/// An observation: sample + sensors + the state vector.
#[derive(Debug, Clone)]
struct Observation {
    sample: Sample,
    p_grp: [f64; 3],
    rpy_grp: [f64; 3],
    force: [f64; 3],
    state: Vec<f32>,
    /// Why the observation is unusable (stale sensor, lost link), if it is.
    fault: Option<String>,
}

struct Link {
    rtde: RtdeStream,
    inputs: Recipe,
    ft: Ft300Stream,
}

/// The UR5 cell driver.
pub struct Ur5Env {
    config: CellConfig,
    spec: EnvSpec,
    link: Option<Link>,
    gripper: Option<NatNetGripper>,
    sequence: i32,
    steps: usize,
    running: bool,
    episode: u64,
    next_tick: Instant,
    last_send: Option<Instant>,
    periods: Vec<f64>,
    overruns: usize,
    late: usize,
    /// The compute budget in effect (ms): `limits.compute_budget_ms` when fixed; when
    /// `"auto"`, 0 (each command at once) until [`Ur5Env::fit_compute_budget`] sets it.
    budget_ms: f64,
    reward: Reward,
    log: Option<BufWriter<std::fs::File>>,
}

fn link_err(e: impl std::fmt::Display) -> EnvError {
    EnvError::Link(e.to_string())
}

impl Ur5Env {
    /// Validates the config, connects to the controller and the sensors (no motion).
    pub fn connect(config: CellConfig) -> Result<Ur5Env, EnvError> {
        config.validate()?;
        let l = &config.limits;
        let spec = EnvSpec {
            state_dim: STATE_DIM,
            action_dim: 3,
            action_low: vec![-l.action_bound as f32; 3],
            action_high: vec![l.action_bound as f32; 3],
            max_steps: l.max_steps,
            control_hz: l.control_hz as f32,
            state_names: [
                "p_grp_x",
                "p_grp_y",
                "p_grp_z",
                "sin_roll",
                "cos_roll",
                "sin_pitch",
                "cos_pitch",
                "sin_yaw",
                "cos_yaw",
                "p_arm_x",
                "p_arm_y",
                "p_arm_z",
                "f_x",
                "f_y",
                "f_z",
            ]
            .map(String::from)
            .to_vec(),
            action_names: ["v_x", "v_y", "v_z"].map(String::from).to_vec(),
        };
        let gripper = match config.gripper.source {
            GripperSource::Arm => None,
            GripperSource::Natnet => Some(
                NatNetGripper::listen(
                    config.gripper.natnet_interface,
                    config.gripper.natnet_port,
                    config.gripper.natnet_rigid_body_id,
                    config.natnet_version()?,
                )
                .map_err(|e| {
                    link_err(format!(
                        "NatNet listener on port {}: {e}",
                        config.gripper.natnet_port
                    ))
                })?,
            ),
        };
        let log = match &config.log_path {
            Some(p) => Some(BufWriter::new(
                std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(p)
                    .map_err(|e| {
                        EnvError::invalid("log_path", format!("cannot open {}: {e}", p.display()))
                    })?,
            )),
            None => None,
        };
        let reward = Reward::of_config(&config);
        let mut env = Ur5Env {
            config,
            spec,
            link: None,
            gripper,
            sequence: 0,
            steps: 0,
            running: false,
            episode: 0,
            next_tick: Instant::now(),
            last_send: None,
            periods: Vec::new(),
            overruns: 0,
            late: 0,
            budget_ms: 0.0,
            reward,
            log,
        };
        if let ComputeBudget::Fixed(ms) = env.config.limits.compute_budget_ms {
            env.budget_ms = ms;
        }
        env.reconnect()?;
        Ok(env)
    }

    /// The NatNet listener's address (where Motive or the emulator must send frames).
    pub fn natnet_addr(&self) -> Option<SocketAddr> {
        self.gripper.as_ref().map(NatNetGripper::local_addr)
    }

    /// Periods between successive step commands so far (s).
    pub fn step_periods(&self) -> &[f64] {
        &self.periods
    }

    /// Steps whose command was sent after its tick (compute took longer than a period).
    pub fn overruns(&self) -> usize {
        self.overruns
    }

    /// The compute budget in effect (ms): each command goes out this long after the tick
    /// its state was sampled at.
    pub fn compute_budget_ms(&self) -> f64 {
        self.budget_ms
    }

    /// Sets the budget for a planner whose act() took at most `worst_ms` (see
    /// [`ComputeBudget::fit`]); returns it. A fixed `limits.compute_budget_ms` stays.
    pub fn fit_compute_budget(&mut self, worst_ms: f64) -> Result<f64, EnvError> {
        self.budget_ms = self
            .config
            .limits
            .compute_budget_ms
            .fit(worst_ms, &self.config.limits)?;
        Ok(self.budget_ms)
    }

    /// Steps whose command went out late, after the compute budget but within the
    /// period (the compute took longer than its budget).
    pub fn late_commands(&self) -> usize {
        self.late
    }

    pub fn config(&self) -> &CellConfig {
        &self.config
    }

    /// The reward function of this cell (what `reward_batch` computes).
    pub fn reward(&self) -> Reward {
        self.reward
    }

    fn timeout(&self) -> Duration {
        Duration::from_millis(self.config.controller.connect_timeout_ms)
    }

    fn reconnect(&mut self) -> Result<(), EnvError> {
        self.link = None;
        let c = &self.config.controller;
        let to = self.timeout();
        let addr = SocketAddr::new(c.host, c.rtde_port);
        let mut client =
            RtdeClient::connect(addr, to).map_err(|e| link_err(format!("RTDE {addr}: {e}")))?;
        client.negotiate_protocol_version(to).map_err(link_err)?;
        let version = client.controller_version(to).map_err(link_err)?;
        let rate = if version.major >= 5 { 500.0 } else { 125.0 };
        client
            .setup_outputs(rate, &OUTPUT_NAMES, to)
            .map_err(link_err)?;
        // A previous connection of ours may still own the registers for a moment while the
        // controller notices it closed; a real other owner still fails after the retries.
        let mut attempts = 0;
        let inputs = loop {
            match client.setup_inputs(&urscript::INPUT_NAMES, to) {
                Err(rtde::RtdeError::InUse { .. }) if attempts < 10 => {
                    attempts += 1;
                    std::thread::sleep(Duration::from_millis(100));
                }
                other => break other.map_err(link_err)?,
            }
        };
        client.start(to).map_err(link_err)?;
        let _ = client.send_text_message("TRANS-AM bridge connected", "transam", rtde::level::INFO);
        let mut rtde = client.into_stream().map_err(link_err)?;
        // Start from a stop command so stale registers from an earlier client never move the arm.
        self.sequence = self.sequence.wrapping_add(1);
        rtde.send_inputs(&inputs, &stop_values(self.sequence))
            .map_err(link_err)?;
        let ft_addr = SocketAddr::new(self.config.ft300_host(), self.config.ft300.port);
        let ft = Ft300Stream::connect(ft_addr, to)
            .map_err(|e| link_err(format!("FT300 stream {ft_addr}: {e}")))?;
        self.link = Some(Link { rtde, inputs, ft });
        // Ready when the first controller package is in.
        let deadline = Instant::now() + to;
        while let Err(e) = self.sample() {
            if Instant::now() > deadline {
                return Err(link_err(format!(
                    "no controller data after connecting: {e}"
                )));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(())
    }

    fn script_params(&self) -> ScriptParams {
        let l = &self.config.limits;
        ScriptParams {
            max_speed: l.max_speed,
            accel: l.accel,
            command_timeout: l.command_timeout,
            watchdog_hz: l.watchdog_hz,
        }
    }

    fn send_secondary(&self, text: &str) -> Result<(), EnvError> {
        let c = &self.config.controller;
        let addr = SocketAddr::new(c.host, c.secondary_port);
        let mut s = TcpStream::connect_timeout(&addr, self.timeout())
            .map_err(|e| link_err(format!("secondary interface {addr}: {e}")))?;
        s.write_all(text.as_bytes())
            .map_err(|e| link_err(format!("secondary interface {addr}: {e}")))?;
        s.flush().map_err(link_err)?;
        Ok(())
    }

    fn sample(&self) -> Result<Sample, String> {
        let Some(link) = &self.link else {
            return Err("lost link: not connected".into());
        };
        if let Some(e) = link.rtde.error() {
            return Err(format!("lost link: RTDE {e}"));
        }
        let Some(p) = link.rtde.latest() else {
            return Err("lost link: no RTDE data yet".into());
        };
        let age = p.received.elapsed();
        if age > Duration::from_millis(self.config.controller.link_timeout_ms) {
            return Err(format!(
                "lost link: newest RTDE package is {} ms old",
                age.as_millis()
            ));
        }
        let v = &p.values;
        let get6 = |i: usize| v.get(i).and_then(Value::as_vec6);
        let (Some(time), Some(tcp), Some(speed)) =
            (v.first().and_then(Value::as_f64), get6(1), get6(2))
        else {
            return Err("RTDE package does not match the output recipe".into());
        };
        let int = |i: usize| v.get(i).and_then(Value::as_f64).unwrap_or(-1.0);
        Ok(Sample {
            time,
            tcp,
            tcp_speed: (speed[0] * speed[0] + speed[1] * speed[1] + speed[2] * speed[2]).sqrt(),
            robot_mode: int(4) as i32,
            safety_mode: int(5) as i32,
            runtime_state: int(6) as u32,
            age,
        })
    }

    fn observe(&self) -> Result<Observation, String> {
        let sample = self.sample()?;
        let mut fault = None;
        let link = self.link.as_ref().ok_or("lost link: not connected")?;
        let force = match link
            .ft
            .read(Duration::from_millis(self.config.ft300.stale_ms))
        {
            FtReading::Fresh { force, .. } => force,
            FtReading::Stale { age } => {
                fault = Some(match age {
                    Some(a) => format!(
                        "stale sensor: newest FT300 frame is {} ms old",
                        a.as_millis()
                    ),
                    None => "stale sensor: no FT300 frame received".to_string(),
                });
                [0.0; 3]
            }
            FtReading::Lost { reason } => {
                fault = Some(format!("lost link: {reason}"));
                [0.0; 3]
            }
        };
        let tcp_p = [sample.tcp[0], sample.tcp[1], sample.tcp[2]];
        let tcp_r = kinematics::rotation_from_rotvec([sample.tcp[3], sample.tcp[4], sample.tcp[5]]);
        let (p_grp, rpy_grp) = match &self.gripper {
            None => {
                let o = self.config.gripper.offset;
                (
                    [tcp_p[0] + o[0], tcp_p[1] + o[1], tcp_p[2] + o[2]],
                    kinematics::roll_pitch_yaw(&tcp_r),
                )
            }
            Some(g) => match g.read(Duration::from_millis(self.config.gripper.stale_ms)) {
                Ok(pose) => (pose.position, pose.rpy),
                Err(e) => {
                    fault.get_or_insert(format!("stale sensor: {e}"));
                    (tcp_p, kinematics::roll_pitch_yaw(&tcp_r))
                }
            },
        };
        let h = self.config.hole.position;
        let (ps, fs) = (self.config.scaling.position, self.config.scaling.force);
        let mut state = Vec::with_capacity(STATE_DIM);
        state.extend((0..3).map(|k| ((p_grp[k] - h[k]) / ps) as f32));
        for a in rpy_grp {
            state.push(a.sin() as f32);
            state.push(a.cos() as f32);
        }
        state.extend((0..3).map(|k| ((tcp_p[k] - h[k]) / ps) as f32));
        state.extend(force.iter().map(|f| (f / fs) as f32));
        Ok(Observation {
            sample,
            p_grp,
            rpy_grp,
            force,
            state,
            fault,
        })
    }

    /// Why the episode must end for safety, if it must.
    fn safety_reason(&self, obs: &Observation) -> Option<String> {
        if let Some(problem) = mode_problem(&obs.sample) {
            return Some(problem);
        }
        if let Some(f) = &obs.fault {
            return Some(f.clone());
        }
        let f = Vector3::from(obs.force).norm();
        if f > self.config.limits.force_limit {
            return Some(format!(
                "force {f:.1} N above the limit {} N",
                self.config.limits.force_limit
            ));
        }
        let h = Vector3::from(self.config.hole.position);
        let d = (Vector3::from(obs.p_grp) - h).norm();
        if d > self.config.limits.distance_limit {
            return Some(format!(
                "gripper {d:.3} m from the hole, above the limit {} m",
                self.config.limits.distance_limit
            ));
        }
        None
    }

    fn inserted(&self, obs: &Observation) -> bool {
        let (depth, radial) = hole_coordinates(&self.config, &obs.p_grp);
        depth >= self.config.hole.insert_depth
            && radial <= self.config.hole.capture_radius
            && Vector3::from(obs.force).norm() < self.config.hole.success_force_max
    }

    fn send_velocity(&mut self, v: [f64; 3]) -> Result<(), EnvError> {
        self.sequence = self.sequence.wrapping_add(1);
        let seq = self.sequence;
        let link = self
            .link
            .as_mut()
            .ok_or_else(|| link_err("not connected"))?;
        let values = [
            Value::Int32(urscript::MODE_VELOCITY),
            Value::Int32(seq),
            Value::Double(v[0]),
            Value::Double(v[1]),
            Value::Double(v[2]),
        ];
        link.rtde
            .send_inputs(&link.inputs, &values)
            .map_err(link_err)
    }

    /// Writes the stop command with sequence number `seq` into the registers, if
    /// connected: the first command a program reads, and the watchdog's food while the
    /// driver waits.
    fn hold_stop(&mut self, seq: i32) -> Result<(), EnvError> {
        match self.link.as_mut() {
            Some(link) => link
                .rtde
                .send_inputs(&link.inputs, &stop_values(seq))
                .map_err(link_err),
            None => Ok(()),
        }
    }

    /// Zero velocity and stopl: the stop command in the registers, then `stopl` on the
    /// secondary interface. Returns what could not be sent.
    fn stop_arm(&mut self) -> Vec<String> {
        let mut failed = Vec::new();
        self.sequence = self.sequence.wrapping_add(1);
        let seq = self.sequence;
        match self.link.as_mut() {
            Some(link) => {
                if let Err(e) = link.rtde.send_inputs(&link.inputs, &stop_values(seq)) {
                    failed.push(format!("stop registers: {e}"));
                }
            }
            None => failed.push("stop registers: not connected".into()),
        }
        if let Err(e) = self.send_secondary(&format!("stopl({:.3})\n", self.config.limits.accel)) {
            failed.push(format!("stopl: {e}"));
            return failed;
        }
        // The secondary interface is asynchronous: wait until the controller reports the
        // program stopped, so a following reset sees the true runtime state.
        let deadline = Instant::now() + Duration::from_millis(500);
        loop {
            match self.sample() {
                Ok(s) if s.runtime_state != runtime_state::PLAYING => break,
                Ok(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(5)),
                Ok(_) => {
                    failed.push("stopl not confirmed by the controller within 500 ms".into());
                    break;
                }
                Err(_) => break, // link gone: reported by the caller's reason
            }
        }
        failed
    }

    fn log_row(&mut self, row: serde_json::Value) {
        if let Some(w) = self.log.as_mut() {
            let _ = serde_json::to_writer(&mut *w, &row);
            let _ = w.write_all(b"\n");
            let _ = w.flush();
        }
    }

    fn ensure_program(&mut self) -> Result<(), EnvError> {
        let s = self.sample().map_err(link_err)?;
        if s.runtime_state == runtime_state::PLAYING {
            return Ok(());
        }
        if !self.config.controller.send_program {
            return Err(link_err(format!(
                "the control program is not playing (runtime state {}): start transam_control on the pendant",
                s.runtime_state
            )));
        }
        // The registers hold a stop command before the program starts reading them.
        let seq = self.sequence.wrapping_add(1);
        self.sequence = seq;
        self.hold_stop(seq)?;
        self.send_secondary(&urscript::render(&self.script_params()))?;
        let deadline = Instant::now() + Duration::from_secs(3);
        loop {
            std::thread::sleep(Duration::from_millis(20));
            // Keep the watchdog fed while waiting.
            self.hold_stop(seq)?;
            let s = self.sample().map_err(link_err)?;
            if s.runtime_state == runtime_state::PLAYING {
                return Ok(());
            }
            // The controller refuses programs in a stop: say so rather than time out.
            if let Some(problem) = arm_problem(&s) {
                return Err(link_err(format!(
                    "the control program cannot start: {problem}; check the cell and clear it at \
                     the pendant, then call reset again"
                )));
            }
            if Instant::now() > deadline {
                return Err(link_err(format!(
                    "the control program did not start within 3 s (runtime state {})",
                    s.runtime_state
                )));
            }
        }
    }

    /// A sample no older than the link timeout, waiting up to the connect timeout for one;
    /// only for when the arm is still (a stale link while moving is a fault at once).
    fn fresh_sample(&self) -> Result<Sample, EnvError> {
        let deadline = Instant::now() + self.timeout();
        loop {
            match self.sample() {
                Ok(s) => return Ok(s),
                // Only lateness is waited out, never a broken connection.
                Err(e)
                    if Instant::now() > deadline
                        || self.link.as_ref().is_none_or(|l| l.rtde.error().is_some()) =>
                {
                    return Err(link_err(e));
                }
                Err(_) => std::thread::sleep(Duration::from_millis(5)),
            }
        }
    }

    /// Moves at low speed to `target` (TCP position), lifting out of the hole first.
    fn move_to(&mut self, target: [f64; 3]) -> Result<(), EnvError> {
        let r = self.config.reset.clone();
        let hole_z = self.config.hole.position[2];
        let deadline = Instant::now() + Duration::from_secs_f64(r.timeout_s);
        let period = Duration::from_millis(40);
        let mut next = Instant::now();
        loop {
            let s = match self.sample() {
                Ok(s) => s,
                Err(e) => {
                    // The reset motion is under way: stop it before reporting.
                    let failed = self.stop_arm();
                    let tail = if failed.is_empty() {
                        String::new()
                    } else {
                        format!(
                            "; stop not delivered ({}): the controller's RTDE watchdog stops the arm",
                            failed.join("; ")
                        )
                    };
                    return Err(link_err(format!("reset interrupted: {e}{tail}")));
                }
            };
            if let Some(reason) = mode_problem(&s) {
                self.stop_arm();
                return Err(link_err(format!("reset interrupted: {reason}")));
            }
            let p = Vector3::new(s.tcp[0], s.tcp[1], s.tcp[2]);
            let goal = Vector3::from(target);
            // Below the entry plane (+3 mm): straight up first, never sideways in the hole.
            let lift = p.z < hole_z + 0.003 && (goal - p).xy().norm() > r.tolerance;
            let aim = if lift {
                Vector3::new(p.x, p.y, hole_z + 0.005)
            } else {
                goal
            };
            let err = aim - p;
            if !lift && err.norm() <= r.tolerance {
                break;
            }
            // Proportional approach (time constant 0.5 s), saturated at the reset speed.
            let mut v = err * 2.0;
            if v.norm() > r.speed {
                v *= r.speed / v.norm();
            }
            self.send_velocity([v.x, v.y, v.z])?;
            if Instant::now() > deadline {
                self.stop_arm();
                return Err(link_err(format!(
                    "reset did not reach the start pose {target:?} within {} s (TCP at {:?}, speed {:.4} m/s)",
                    r.timeout_s,
                    [p.x, p.y, p.z],
                    s.tcp_speed
                )));
            }
            next += period;
            sleep_until(next);
        }
        self.sequence = self.sequence.wrapping_add(1);
        let seq = self.sequence;
        self.hold_stop(seq)?;
        // Wait until the arm is still, feeding the watchdog.
        let settle = Instant::now() + Duration::from_secs(2);
        loop {
            std::thread::sleep(Duration::from_millis(40));
            self.hold_stop(seq)?;
            if self.sample().map_err(link_err)?.tcp_speed < 1e-4 || Instant::now() > settle {
                break;
            }
        }
        Ok(())
    }

    fn end_episode(&mut self, obs: Option<&Observation>, reason: String) -> Termination {
        self.running = false;
        let failed = self.stop_arm();
        let reason = if failed.is_empty() {
            reason
        } else {
            format!(
                "{reason}; stop not delivered ({}): the controller's RTDE watchdog stops the arm",
                failed.join("; ")
            )
        };
        let _ = obs;
        Termination::Safety { reason }
    }
}

fn stop_values(seq: i32) -> [Value; 5] {
    [
        Value::Int32(urscript::MODE_STOP),
        Value::Int32(seq),
        Value::Double(0.0),
        Value::Double(0.0),
        Value::Double(0.0),
    ]
}

fn mode_problem(s: &Sample) -> Option<String> {
    arm_problem(s).or_else(|| {
        (s.runtime_state != runtime_state::PLAYING).then(|| {
            format!(
                "runtime state {} (control program not playing)",
                s.runtime_state
            )
        })
    })
}

/// Why the arm cannot move whatever the program does: its safety or robot mode.
fn arm_problem(s: &Sample) -> Option<String> {
    if s.safety_mode != safety_mode::NORMAL {
        let what = match s.safety_mode {
            safety_mode::PROTECTIVE_STOP => "protective stop",
            6 | safety_mode::ROBOT_EMERGENCY_STOP => "emergency stop",
            _ => "not normal",
        };
        return Some(format!("safety mode {} ({what})", s.safety_mode));
    }
    if s.robot_mode != robot_mode::RUNNING {
        return Some(format!("robot mode {} (not running)", s.robot_mode));
    }
    None
}

fn sleep_until(t: Instant) {
    let now = Instant::now();
    if t > now {
        std::thread::sleep(t - now);
    }
}

fn unix_time() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl Environment for Ur5Env {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The task instance: hole, limits, reset, scaling and where the gripper pose comes
    /// from. Addresses, ports and the log path are left out: they say where the cell is,
    /// not what task it poses, and they must not end up in a published model's metadata
    /// (nor make a checkpoint unusable because an emulator got another port).
    fn describe(&self) -> InstanceDescription {
        let c = &self.config;
        let params = match json!({
            "hole": c.hole,
            "limits": c.limits,
            "reset": c.reset,
            "scaling": c.scaling,
            "gripper": {"source": c.gripper.source, "offset": c.gripper.offset},
        }) {
            serde_json::Value::Object(m) => m,
            _ => serde_json::Map::new(),
        };
        InstanceDescription {
            driver: "ur5".into(),
            phi: self.config.hole.phi,
            params,
        }
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvError> {
        self.running = false;
        let healthy =
            self.link.as_ref().is_some_and(|l| l.rtde.error().is_none()) && self.sample().is_ok();
        if !healthy {
            self.reconnect()?;
        }
        // Nothing moves yet: a late package (a stall of the controller or of this machine,
        // which is what ended the last episode) may be waited out for the connect timeout.
        let s = self.fresh_sample()?;
        if s.safety_mode == 6 || s.safety_mode == safety_mode::ROBOT_EMERGENCY_STOP {
            return Err(link_err(format!(
                "emergency stop active (safety mode {}): TRANS-AM never resets an emergency stop. \
                 Check the cell, release the e-stop and power the arm on at the pendant, then call reset again",
                s.safety_mode
            )));
        }
        if s.safety_mode != safety_mode::NORMAL {
            return Err(link_err(format!(
                "safety mode {} (protective stop or other): check the cell and unlock it at the pendant, then call reset again",
                s.safety_mode
            )));
        }
        if s.robot_mode != robot_mode::RUNNING {
            return Err(link_err(format!(
                "robot mode {} (not running): power the arm on and release the brakes at the pendant",
                s.robot_mode
            )));
        }
        self.ensure_program()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (r, h) = (&self.config.reset, self.config.hole.position);
        let (dx, dy) = if r.xy_offset > 0.0 {
            (
                rng.random_range(-r.xy_offset..=r.xy_offset),
                rng.random_range(-r.xy_offset..=r.xy_offset),
            )
        } else {
            (0.0, 0.0)
        };
        let o = self.config.gripper.offset;
        let target = [h[0] + dx - o[0], h[1] + dy - o[1], h[2] + r.height - o[2]];
        self.move_to(target)?;
        std::thread::sleep(Duration::from_millis(100));
        let stale = Duration::from_millis(self.config.ft300.stale_ms);
        let link = self
            .link
            .as_mut()
            .ok_or_else(|| link_err("not connected"))?;
        let bias = link
            .ft
            .bias(stale)
            .map_err(|e| link_err(format!("FT300 cannot be biased: {e:?}")))?;
        let obs = self.observe().map_err(link_err)?;
        if let Some(reason) = self.safety_reason(&obs) {
            self.stop_arm();
            return Err(link_err(format!("start pose unusable: {reason}")));
        }
        self.episode += 1;
        self.steps = 0;
        self.running = true;
        self.last_send = None;
        let period = Duration::from_secs_f64(1.0 / self.config.limits.control_hz);
        self.next_tick = Instant::now() + period;
        let row = json!({
            "event": "reset", "episode": self.episode, "seed": seed, "time": unix_time(),
            "start_offset": [dx, dy], "ft_bias": bias, "tcp_pose": obs.sample.tcp,
        });
        self.log_row(row);
        Ok(obs.state)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        if !self.running {
            return Err(EnvError::NotRunning);
        }
        check_action(&self.spec, action)?;
        let commanded = [
            f64::from(action[0]),
            f64::from(action[1]),
            f64::from(action[2]),
        ];
        let n = Vector3::from(commanded).norm();
        let max = self.config.limits.max_speed;
        let clamped = if n > max {
            commanded.map(|v| v * max / n)
        } else {
            commanded
        };
        let period = Duration::from_secs_f64(1.0 / self.config.limits.control_hz);
        let budget = Duration::from_secs_f64(self.budget_ms / 1e3);
        // The command goes out `budget` after the tick its state was sampled at, so the
        // command period is the tick period whatever the compute took (if it fit).
        let state_tick = self.next_tick - period;
        let send_at = state_tick + budget;
        let called = Instant::now();
        if called < send_at {
            sleep_until(send_at);
        } else if called > send_at + LATE_MARGIN && called <= self.next_tick {
            self.late += 1;
        }

        // Checks before moving: a fault that appeared during the planner's compute ends the
        // episode without a motion command.
        let pre = self.observe();
        let pre_reason = match &pre {
            Ok(o) => self.safety_reason(o),
            Err(e) => Some(e.clone()),
        };
        let now = Instant::now();
        // From the sample the command was planned on to the command (the budget, or the
        // compute time when that was longer).
        let latency_ms = now.saturating_duration_since(state_tick).as_secs_f64() * 1e3;
        let (obs, reason) = if let Some(reason) = pre_reason {
            (pre.ok(), Some(reason))
        } else {
            if let Err(e) = self.send_velocity(clamped) {
                let reason = format!("lost link: {e}");
                (pre.ok(), Some(reason))
            } else {
                if let Some(last) = self.last_send {
                    self.periods.push(now.duration_since(last).as_secs_f64());
                }
                self.last_send = Some(now);
                if now > self.next_tick {
                    // The compute overran the period: re-base the clock on this command.
                    self.overruns += 1;
                    self.next_tick = now + period - budget;
                }
                sleep_until(self.next_tick);
                self.next_tick += period;
                let post = self.observe();
                match post {
                    Ok(o) => {
                        let r = self.safety_reason(&o);
                        (Some(o), r)
                    }
                    Err(e) => (None, Some(e)),
                }
            }
        };
        self.steps += 1;
        let mut info = StepInfo::default();
        let termination = match (&reason, &obs) {
            (Some(r), _) => Some(self.end_episode(obs.as_ref(), r.clone())),
            (None, Some(o)) if self.inserted(o) => {
                self.running = false;
                self.stop_arm();
                info.success = true;
                Some(Termination::Success)
            }
            (None, _) if self.steps >= self.config.limits.max_steps => {
                self.running = false;
                self.stop_arm();
                Some(Termination::StepLimit)
            }
            _ => None,
        };
        let state = obs
            .as_ref()
            .map_or_else(|| vec![0.0; STATE_DIM], |o| o.state.clone());
        let mut reward = self.reward.of_state(&state);
        if termination.as_ref().is_some_and(Termination::is_abort) {
            reward += stop_charge(reward, self.config.limits.max_steps, self.steps);
        }
        if let Some(o) = &obs {
            info.contact = Vector3::from(o.force).norm() > 1.0;
            info.raw = vec![
                ("tcp_x".into(), o.sample.tcp[0]),
                ("tcp_y".into(), o.sample.tcp[1]),
                ("tcp_z".into(), o.sample.tcp[2]),
                ("grp_x".into(), o.p_grp[0]),
                ("grp_y".into(), o.p_grp[1]),
                ("grp_z".into(), o.p_grp[2]),
                ("f_x".into(), o.force[0]),
                ("f_y".into(), o.force[1]),
                ("f_z".into(), o.force[2]),
                ("controller_time".into(), o.sample.time),
            ];
        }
        info.termination = termination.clone();
        let row = json!({
            "event": "step", "episode": self.episode, "step": self.steps, "time": unix_time(),
            "commanded": commanded, "clamped": clamped, "command_latency_ms": latency_ms,
            "controller_time": obs.as_ref().map(|o| o.sample.time),
            "tcp_pose": obs.as_ref().map(|o| o.sample.tcp),
            "gripper_position": obs.as_ref().map(|o| o.p_grp),
            "gripper_rpy": obs.as_ref().map(|o| o.rpy_grp),
            "force": obs.as_ref().map(|o| o.force),
            "robot_mode": obs.as_ref().map(|o| o.sample.robot_mode),
            "safety_mode": obs.as_ref().map(|o| o.sample.safety_mode),
            "runtime_state": obs.as_ref().map(|o| o.sample.runtime_state),
            "rtde_age_ms": obs.as_ref().map(|o| o.sample.age.as_secs_f64() * 1e3),
            "reward": reward, "termination": termination,
        });
        self.log_row(row);
        Ok(Step {
            state,
            reward,
            done: termination.is_some(),
            info,
        })
    }

    fn reward_batch(
        &self,
        _states: &[f32],
        _actions: &[f32],
        next_states: &[f32],
        out: &mut [f32],
    ) {
        self.reward.batch(next_states, out);
    }

    fn termination_batch(
        &self,
        _states: &[f32],
        _actions: &[f32],
        next_states: &[f32],
        steps_after: usize,
        limit_margin: f32,
        ends: &mut [Option<f32>],
    ) -> Result<(), EnvError> {
        let c = &self.config;
        let rule = TerminationRule {
            driver: "ur5",
            state_dim: STATE_DIM,
            max_steps: c.limits.max_steps,
        };
        rule.apply(
            next_states,
            steps_after,
            limit_margin,
            ends,
            |s, limit_scale| {
                Some(match state_ending(c, s, f64::from(limit_scale))? {
                    StateEnding::Inserted => RowEnding::Success,
                    StateEnding::Unsafe => RowEnding::SafetyStop {
                        reward: self.reward.of_state(s),
                    },
                })
            },
        )
    }

    fn compute_calibration_steps(&self) -> usize {
        match self.config.limits.compute_budget_ms {
            ComputeBudget::Auto => COMPUTE_CALIBRATION_STEPS,
            ComputeBudget::Fixed(_) => 0,
        }
    }

    fn fit_compute_budget(&mut self, worst_ms: f64) -> Result<Option<f64>, EnvError> {
        Ur5Env::fit_compute_budget(self, worst_ms).map(Some)
    }
}

impl Drop for Ur5Env {
    fn drop(&mut self) {
        if self.running {
            self.stop_arm();
        }
    }
}
