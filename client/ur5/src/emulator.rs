//! A protocol-faithful UR controller emulator for tests and rehearsals: the RTDE server
//! (TCP 30004), the secondary interface accepting the URScript program (TCP 30002), the
//! Robotiq FT300 ASCII stream (TCP 63351), optionally the gripper pose over OptiTrack
//! NatNet (UDP), a UR5 arm (real kinematics, resolved-rate `speedl`), the compliant-peg
//! model of [`crate::peg`], and triggerable safety events.
//!
//! Std threads with blocking sockets: one acceptor per port, one reader and one writer
//! thread per RTDE client, one thread per FT client, and the physics loop at the
//! controller rate on a deadline clock. Everything it received is recorded so tests can
//! check that no motion command arrived after a stop.

use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::{IpAddr, Shutdown, SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::{Rotation3, UnitQuaternion, Vector3, Vector6};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use crate::kinematics::{self, HOME_Q};
use crate::peg::{Contact, PegModel};
use crate::rtde::{self, DataType, FrameDecoder, Value, kind};
use crate::sync::{lock, timed_out};
use crate::urscript::{self, ScriptParams};

/// UR robot modes used here.
pub mod robot_mode {
    pub const POWER_OFF: i32 = 3;
    pub const RUNNING: i32 = 7;
}
/// UR safety modes used here.
pub mod safety_mode {
    pub const NORMAL: i32 = 1;
    pub const PROTECTIVE_STOP: i32 = 3;
    pub const ROBOT_EMERGENCY_STOP: i32 = 7;
}
/// UR runtime states used here.
pub mod runtime_state {
    pub const STOPPED: u32 = 1;
    pub const PLAYING: u32 = 2;
    pub const PAUSED: u32 = 4;
}

/// Emulator settings.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    pub bind: IpAddr,
    /// 0 picks an ephemeral port (see [`Emulator::ports`]).
    pub rtde_port: u16,
    pub secondary_port: u16,
    pub ft_port: u16,
    /// Controller rate (125 CB3, 500 e-Series); the reported controller version follows.
    pub hz: f64,
    /// FT300 stream rate (Hz).
    pub ft_hz: f64,
    pub peg: PegModel,
    /// Arm-tip start position (m, base frame); the tool points down.
    pub start_tip: [f64; 3],
    /// Constant offset of the raw FT reading (N): what biasing at episode start removes.
    pub ft_bias: [f64; 3],
    /// Standard deviation of FT noise (N).
    pub ft_noise: f64,
    /// Above this contact force the controller protective-stops by itself (N).
    pub protective_force_limit: f64,
    /// Where to stream the gripper rigid body over NatNet, if anywhere.
    pub natnet_target: Option<SocketAddr>,
    pub natnet_rigid_body_id: i32,
    pub seed: u64,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        let peg = PegModel::default();
        let h = peg.hole_position;
        Self {
            bind: IpAddr::from([127, 0, 0, 1]),
            rtde_port: rtde::RTDE_PORT,
            secondary_port: 30002,
            ft_port: 63351,
            hz: 125.0,
            ft_hz: 100.0,
            start_tip: [h[0], h[1], h[2] + 0.03],
            peg,
            ft_bias: [1.5, -0.8, 4.2],
            ft_noise: 0.05,
            protective_force_limit: 150.0,
            natnet_target: None,
            natnet_rigid_body_id: 1,
            seed: 0,
        }
    }
}

/// A safety event or an operator action.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    ProtectiveStop,
    EmergencyStop,
    /// Adds `force` (N, base frame) to the measured force for `seconds`.
    ForceSpike {
        force: [f64; 3],
        seconds: f64,
    },
    /// Drops every TCP link and refuses new ones until [`Event::RestoreLink`].
    LinkCut,
    /// The FT300 stream stops sending (the socket stays open).
    FtStall,
    // Operator actions.
    ClearProtectiveStop,
    ReleaseEmergencyStop,
    RestoreLink,
    ResumeFt,
}

impl Event {
    /// Parses a control-console word (`pstop`, `estop`, `spike`, `cut`, `stall`, `clear`,
    /// `release`, `restore`, `resume`).
    pub fn from_command(word: &str) -> Option<Event> {
        Some(match word {
            "pstop" => Event::ProtectiveStop,
            "estop" => Event::EmergencyStop,
            "spike" => Event::ForceSpike {
                force: [0.0, 0.0, 80.0],
                seconds: 0.5,
            },
            "cut" => Event::LinkCut,
            "stall" => Event::FtStall,
            "clear" => Event::ClearProtectiveStop,
            "release" => Event::ReleaseEmergencyStop,
            "restore" => Event::RestoreLink,
            "resume" => Event::ResumeFt,
            _ => return None,
        })
    }
}

/// One input data package the emulator received, with the cell state it found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReceivedCommand {
    /// Controller time (s).
    pub time: f64,
    pub mode: i32,
    pub sequence: i32,
    pub velocity: [f64; 3],
    pub safety_mode: i32,
    pub runtime_state: u32,
}

impl ReceivedCommand {
    /// The package asks the arm to move.
    pub fn is_motion(&self) -> bool {
        self.mode == urscript::MODE_VELOCITY && self.velocity.iter().any(|v| *v != 0.0)
    }
}

/// A snapshot of the arm for tests and the console.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ArmStatus {
    pub time: f64,
    pub tip: [f64; 3],
    pub tip_speed: f64,
    pub peg: [f64; 3],
    pub force: [f64; 3],
    pub inserted_depth: f64,
    pub robot_mode: i32,
    pub safety_mode: i32,
    pub runtime_state: u32,
    pub program_running: bool,
}

/// The ports actually bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Ports {
    pub rtde: u16,
    pub secondary: u16,
    pub ft: u16,
}

const REGISTERS: usize = 48;

struct CellState {
    time: f64,
    q: [f64; 6],
    qd: [f64; 6],
    tip: Vector3<f64>,
    orientation: Rotation3<f64>,
    held_orientation: Rotation3<f64>,
    tip_velocity: Vector3<f64>,
    contact: Contact,
    robot_mode: i32,
    safety_mode: i32,
    runtime_state: u32,
    program: Option<ScriptParams>,
    last_seq: i32,
    silent: f64,
    watchdog_update: f64,
    in_int: [i32; REGISTERS],
    in_double: [f64; REGISTERS],
    owners: HashMap<String, u64>,
    spike: Option<(Vector3<f64>, f64)>,
    measured_force: Vector3<f64>,
    commands: Vec<ReceivedCommand>,
    events: Vec<(f64, String)>,
    rng: ChaCha8Rng,
}

impl CellState {
    fn log(&mut self, what: impl Into<String>) {
        let t = self.time;
        if self.events.len() < 100_000 {
            self.events.push((t, what.into()));
        }
    }

    fn safety_status_bits(&self) -> u32 {
        match self.safety_mode {
            safety_mode::NORMAL => 1,
            safety_mode::PROTECTIVE_STOP => (1 << 2) | (1 << 10),
            safety_mode::ROBOT_EMERGENCY_STOP => (1 << 6) | (1 << 7) | (1 << 10),
            _ => 1 << 10,
        }
    }

    fn robot_status_bits(&self) -> u32 {
        let power = u32::from(self.robot_mode == robot_mode::RUNNING);
        let running = u32::from(self.runtime_state == runtime_state::PLAYING);
        power | (running << 1)
    }

    fn halt(&mut self) {
        self.tip_velocity = Vector3::zeros();
        self.qd = [0.0; 6];
    }
}

struct Shared {
    config: EmulatorConfig,
    state: Mutex<CellState>,
    stop: AtomicBool,
    link_cut: AtomicBool,
    ft_stalled: AtomicBool,
    links: Mutex<Vec<TcpStream>>,
    next_conn: AtomicU64,
    natnet_target: Mutex<Option<SocketAddr>>,
}

impl Shared {
    fn register_link(&self, s: &TcpStream) {
        if let Ok(c) = s.try_clone() {
            let mut links = lock(&self.links);
            links.retain(|l| l.peer_addr().is_ok());
            links.push(c);
        }
    }

    fn cut_links(&self) {
        for l in lock(&self.links).drain(..) {
            let _ = l.shutdown(Shutdown::Both);
        }
    }

    fn running(&self) -> bool {
        !self.stop.load(Ordering::Relaxed)
    }
}

/// A running emulator; dropping it stops every thread.
pub struct Emulator {
    shared: Arc<Shared>,
    ports: Ports,
    threads: Vec<JoinHandle<()>>,
}

impl Emulator {
    /// Binds the ports and starts the threads.
    pub fn start(config: EmulatorConfig) -> std::io::Result<Emulator> {
        if !(config.hz > 0.0 && config.hz <= 1000.0) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("hz must be in (0, 1000], got {}", config.hz),
            ));
        }
        let bind = |port: u16| -> std::io::Result<TcpListener> {
            TcpListener::bind(SocketAddr::new(config.bind, port)).map_err(|e| {
                std::io::Error::new(e.kind(), format!("cannot bind {}:{port}: {e}", config.bind))
            })
        };
        let rtde_l = bind(config.rtde_port)?;
        let sec_l = bind(config.secondary_port)?;
        let ft_l = bind(config.ft_port)?;
        let ports = Ports {
            rtde: rtde_l.local_addr()?.port(),
            secondary: sec_l.local_addr()?.port(),
            ft: ft_l.local_addr()?.port(),
        };

        let target_r = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let (q, err) = kinematics::solve_ik(&HOME_Q, &Vector3::from(config.start_tip), &target_r);
        if err > 1e-4 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "start_tip {:?} is out of the UR5's reach ({err:.3} m short)",
                    config.start_tip
                ),
            ));
        }
        let (tip, orientation) = kinematics::forward(&q);
        let contact = config.peg.settle(&tip, &Vector3::zeros(), false);
        let state = CellState {
            time: 0.0,
            q,
            qd: [0.0; 6],
            tip,
            orientation,
            held_orientation: orientation,
            tip_velocity: Vector3::zeros(),
            contact,
            robot_mode: robot_mode::RUNNING,
            safety_mode: safety_mode::NORMAL,
            runtime_state: runtime_state::STOPPED,
            program: None,
            last_seq: 0,
            silent: 0.0,
            watchdog_update: 0.0,
            in_int: [0; REGISTERS],
            in_double: [0.0; REGISTERS],
            owners: HashMap::new(),
            spike: None,
            measured_force: Vector3::from(config.ft_bias),
            commands: Vec::new(),
            events: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(config.seed),
        };
        let shared = Arc::new(Shared {
            natnet_target: Mutex::new(config.natnet_target),
            config,
            state: Mutex::new(state),
            stop: AtomicBool::new(false),
            link_cut: AtomicBool::new(false),
            ft_stalled: AtomicBool::new(false),
            links: Mutex::new(Vec::new()),
            next_conn: AtomicU64::new(1),
        });
        let mut threads = Vec::new();
        let s = shared.clone();
        threads.push(std::thread::spawn(move || physics_loop(&s)));
        let s = shared.clone();
        threads.push(std::thread::spawn(move || {
            accept_loop(rtde_l, s, serve_rtde)
        }));
        let s = shared.clone();
        threads.push(std::thread::spawn(move || {
            accept_loop(sec_l, s, serve_secondary)
        }));
        let s = shared.clone();
        threads.push(std::thread::spawn(move || accept_loop(ft_l, s, serve_ft)));
        let s = shared.clone();
        threads.push(std::thread::spawn(move || natnet_loop(&s)));
        Ok(Emulator {
            shared,
            ports,
            threads,
        })
    }

    pub fn ports(&self) -> Ports {
        self.ports
    }

    /// Triggers a safety event or an operator action.
    pub fn trigger(&self, event: Event) {
        let sh = &self.shared;
        let mut st = lock(&sh.state);
        st.log(format!("{event:?}"));
        match event {
            Event::ProtectiveStop => {
                st.safety_mode = safety_mode::PROTECTIVE_STOP;
                if st.program.is_some() {
                    st.runtime_state = runtime_state::PAUSED;
                }
                st.halt();
            }
            Event::EmergencyStop => {
                st.safety_mode = safety_mode::ROBOT_EMERGENCY_STOP;
                st.robot_mode = robot_mode::POWER_OFF;
                st.runtime_state = runtime_state::STOPPED;
                st.program = None;
                st.halt();
            }
            Event::ForceSpike { force, seconds } => {
                let until = st.time + seconds;
                st.spike = Some((Vector3::from(force), until));
            }
            Event::LinkCut => {
                drop(st);
                sh.link_cut.store(true, Ordering::SeqCst);
                sh.cut_links();
            }
            Event::FtStall => sh.ft_stalled.store(true, Ordering::SeqCst),
            Event::ClearProtectiveStop => {
                if st.safety_mode == safety_mode::PROTECTIVE_STOP {
                    st.safety_mode = safety_mode::NORMAL;
                }
            }
            Event::ReleaseEmergencyStop => {
                if st.safety_mode == safety_mode::ROBOT_EMERGENCY_STOP {
                    st.safety_mode = safety_mode::NORMAL;
                    st.robot_mode = robot_mode::RUNNING;
                }
            }
            Event::RestoreLink => sh.link_cut.store(false, Ordering::SeqCst),
            Event::ResumeFt => sh.ft_stalled.store(false, Ordering::SeqCst),
        }
    }

    /// Every input package received so far.
    pub fn commands(&self) -> Vec<ReceivedCommand> {
        lock(&self.shared.state).commands.clone()
    }

    /// Every event with its controller time (triggers, program starts, watchdog stops).
    pub fn events(&self) -> Vec<(f64, String)> {
        lock(&self.shared.state).events.clone()
    }

    pub fn status(&self) -> ArmStatus {
        let st = lock(&self.shared.state);
        ArmStatus {
            time: st.time,
            tip: st.tip.into(),
            tip_speed: st.tip_velocity.norm(),
            peg: st.contact.peg_position.into(),
            force: st.contact.force.into(),
            inserted_depth: st.contact.depth,
            robot_mode: st.robot_mode,
            safety_mode: st.safety_mode,
            runtime_state: st.runtime_state,
            program_running: st.program.is_some() && st.runtime_state == runtime_state::PLAYING,
        }
    }

    /// Starts (or redirects) the NatNet gripper stream.
    pub fn set_natnet_target(&self, target: Option<SocketAddr>) {
        *lock(&self.shared.natnet_target) = target;
    }

    /// Stops every thread and closes the ports.
    pub fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.cut_links();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Sleeps until `deadline` in short slices so a stop request is seen quickly.
fn sleep_until(deadline: Instant) {
    let now = Instant::now();
    if deadline > now {
        std::thread::sleep(deadline - now);
    }
}

fn physics_loop(sh: &Shared) {
    let dt = 1.0 / sh.config.hz;
    let period = Duration::from_secs_f64(dt);
    let mut next = Instant::now() + period;
    let noise = Normal::new(0.0, sh.config.ft_noise.max(0.0)).ok();
    while sh.running() {
        sleep_until(next);
        next += period;
        let now = Instant::now();
        if next + period * 10 < now {
            next = now + period; // fell far behind (debugger, overload): re-base
        }
        let mut st = lock(&sh.state);
        physics_tick(&mut st, &sh.config, dt, noise.as_ref());
    }
}

fn physics_tick(st: &mut CellState, cfg: &EmulatorConfig, dt: f64, noise: Option<&Normal<f64>>) {
    st.time += dt;
    let powered = st.robot_mode == robot_mode::RUNNING && st.safety_mode == safety_mode::NORMAL;
    let mut commanded = Vector3::zeros();
    let mut accel = 1.0;
    if !powered {
        st.halt();
    } else if let (Some(p), runtime_state::PLAYING) = (st.program, st.runtime_state) {
        accel = p.accel;
        if st.time - st.watchdog_update > 1.0 / p.watchdog_hz {
            // rtde_set_watchdog(..., "stop"): the program stops, the arm decelerates.
            st.program = None;
            st.runtime_state = runtime_state::STOPPED;
            st.log("rtde watchdog: input_int_register_25 not updated, program stopped");
        } else {
            let seq = st.in_int[urscript::SEQUENCE_REGISTER];
            if seq != st.last_seq {
                st.last_seq = seq;
                st.silent = 0.0;
            } else {
                st.silent += dt;
            }
            if st.in_int[urscript::MODE_REGISTER] == urscript::MODE_VELOCITY
                && st.silent < p.command_timeout
            {
                let r = urscript::VELOCITY_REGISTER;
                let v = Vector3::new(st.in_double[r], st.in_double[r + 1], st.in_double[r + 2]);
                let n = v.norm();
                commanded = if n > p.max_speed && n > 0.0 {
                    v * (p.max_speed / n)
                } else {
                    v
                };
            }
        }
    }
    if powered {
        // speedl/stopl: the tip velocity approaches the command at the script's acceleration.
        let dv = commanded - st.tip_velocity;
        let max_dv = accel * dt;
        st.tip_velocity += if dv.norm() > max_dv {
            dv * (max_dv / dv.norm())
        } else {
            dv
        };
        let w =
            kinematics::small_rotation_vector(&(st.held_orientation * st.orientation.inverse()))
                * 2.0;
        let v = st.tip_velocity;
        let twist = Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z);
        let dq = kinematics::joint_velocity(&st.q, &twist);
        if dq.iter().all(|x| x.is_finite()) {
            for k in 0..6 {
                st.q[k] += dq[k] * dt;
                st.qd[k] = dq[k];
            }
        } else {
            // A real controller faults rather than moving on garbage.
            st.safety_mode = safety_mode::PROTECTIVE_STOP;
            st.halt();
            st.log("protective stop: joint velocity not finite");
        }
        let (tip, r) = kinematics::forward(&st.q);
        st.tip = tip;
        st.orientation = r;
    }
    st.contact = cfg.peg.settle(&st.tip, &st.tip_velocity, st.contact.inside);
    if powered && st.contact.force.norm() > cfg.protective_force_limit {
        st.safety_mode = safety_mode::PROTECTIVE_STOP;
        if st.program.is_some() {
            st.runtime_state = runtime_state::PAUSED;
        }
        st.halt();
        st.log("protective stop: contact force above the controller limit");
    }
    let mut f = st.contact.force + Vector3::from(cfg.ft_bias);
    if let Some((extra, until)) = st.spike {
        if st.time <= until {
            f += extra;
        } else {
            st.spike = None;
        }
    }
    if let Some(n) = noise {
        for k in 0..3 {
            f[k] += n.sample(&mut st.rng);
        }
    }
    st.measured_force = f;
}

/// The type of an output variable, or None (NOT_FOUND).
fn output_type(name: &str) -> Option<DataType> {
    use DataType::*;
    Some(match name {
        "timestamp" | "speed_scaling" | "target_speed_fraction" | "actual_execution_time" => Double,
        "actual_TCP_pose" | "actual_TCP_speed" | "actual_TCP_force" | "actual_q" | "actual_qd"
        | "target_q" | "target_qd" | "target_TCP_pose" | "target_TCP_speed" | "ft_raw_wrench" => {
            Vector6d
        }
        "robot_mode" | "safety_mode" => Int32,
        "runtime_state" | "safety_status_bits" | "robot_status_bits" => Uint32,
        "joint_mode" => Vector6Int32,
        _ => {
            let (prefix, idx) = name.rsplit_once('_')?;
            let idx: usize = idx.parse().ok()?;
            if idx >= REGISTERS {
                return None;
            }
            match prefix {
                "output_int_register" | "input_int_register" => Int32,
                "output_double_register" | "input_double_register" => Double,
                _ => return None,
            }
        }
    })
}

fn output_value(name: &str, st: &CellState) -> Value {
    let pose = |p: &Vector3<f64>, r: &Rotation3<f64>| {
        let rv = kinematics::rotvec(r);
        Value::Vector6d([p.x, p.y, p.z, rv[0], rv[1], rv[2]])
    };
    let v = st.tip_velocity;
    let f = st.contact.force;
    match name {
        "timestamp" => Value::Double(st.time),
        "speed_scaling" | "target_speed_fraction" => Value::Double(1.0),
        "actual_execution_time" => Value::Double(0.2),
        "actual_TCP_pose" | "target_TCP_pose" => pose(&st.tip, &st.orientation),
        "actual_TCP_speed" | "target_TCP_speed" => Value::Vector6d([v.x, v.y, v.z, 0.0, 0.0, 0.0]),
        "actual_TCP_force" => Value::Vector6d([f.x, f.y, f.z, 0.0, 0.0, 0.0]),
        "ft_raw_wrench" => {
            let m = st.measured_force;
            Value::Vector6d([m.x, m.y, m.z, 0.0, 0.0, 0.0])
        }
        "actual_q" | "target_q" => Value::Vector6d(st.q),
        "actual_qd" | "target_qd" => Value::Vector6d(st.qd),
        "robot_mode" => Value::Int32(st.robot_mode),
        "safety_mode" => Value::Int32(st.safety_mode),
        "runtime_state" => Value::Uint32(st.runtime_state),
        "safety_status_bits" => Value::Uint32(st.safety_status_bits()),
        "robot_status_bits" => Value::Uint32(st.robot_status_bits()),
        "joint_mode" => Value::Vector6Int32([253; 6]),
        _ => {
            let (prefix, idx) = name.rsplit_once('_').unwrap_or(("", ""));
            let idx: usize = idx.parse().unwrap_or(0).min(REGISTERS - 1);
            match prefix {
                "input_int_register" => Value::Int32(st.in_int[idx]),
                "input_double_register" => Value::Double(st.in_double[idx]),
                "output_int_register" => Value::Int32(0),
                _ => Value::Double(0.0),
            }
        }
    }
}

fn input_type(name: &str) -> Option<DataType> {
    let (prefix, idx) = name.rsplit_once('_')?;
    let idx: usize = idx.parse().ok()?;
    if idx >= REGISTERS {
        return None;
    }
    match prefix {
        "input_int_register" => Some(DataType::Int32),
        "input_double_register" => Some(DataType::Double),
        _ => None,
    }
}

fn accept_loop(listener: TcpListener, sh: Arc<Shared>, serve: fn(TcpStream, Arc<Shared>)) {
    if listener.set_nonblocking(true).is_err() {
        return;
    }
    let mut workers: Vec<JoinHandle<()>> = Vec::new();
    while sh.running() {
        match listener.accept() {
            Ok((stream, _)) => {
                if sh.link_cut.load(Ordering::SeqCst) {
                    let _ = stream.shutdown(Shutdown::Both);
                    continue;
                }
                let _ = stream.set_nonblocking(false);
                let _ = stream.set_nodelay(true);
                sh.register_link(&stream);
                let s = sh.clone();
                workers.push(std::thread::spawn(move || serve(stream, s)));
                workers.retain(|w| !w.is_finished());
            }
            Err(_) => std::thread::sleep(Duration::from_millis(10)),
        }
    }
    for w in workers {
        let _ = w.join();
    }
}

struct OutRecipe {
    id: u8,
    names: Vec<String>,
    every: u64,
}

struct InRecipe {
    id: u8,
    names: Vec<String>,
    types: Vec<DataType>,
}

#[derive(Default)]
struct Session {
    protocol_version: u16,
    outputs: Vec<OutRecipe>,
    inputs: Vec<InRecipe>,
    started: bool,
    next_id: u8,
    closed: bool,
}

fn send(writer: &Mutex<TcpStream>, k: u8, payload: &[u8]) -> std::io::Result<()> {
    let bytes =
        rtde::encode_packet(k, payload).map_err(|e| std::io::Error::other(e.to_string()))?;
    lock(writer).write_all(&bytes)
}

fn serve_rtde(stream: TcpStream, sh: Arc<Shared>) {
    let conn = sh.next_conn.fetch_add(1, Ordering::Relaxed);
    let Ok(w) = stream.try_clone() else { return };
    let writer = Arc::new(Mutex::new(w));
    let session = Arc::new(Mutex::new(Session {
        protocol_version: 1,
        next_id: 1,
        ..Session::default()
    }));
    let out_thread = {
        let (sh, writer, session) = (sh.clone(), writer.clone(), session.clone());
        std::thread::spawn(move || rtde_output_loop(&sh, &writer, &session))
    };
    let mut stream = stream;
    let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
    let mut decoder = FrameDecoder::new();
    let mut buf = [0u8; 4096];
    'conn: while sh.running() {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => decoder.push(&buf[..n]),
            Err(e) if timed_out(&e) => continue,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => break,
        }
        loop {
            match decoder.next_packet() {
                Ok(Some(p)) => {
                    if handle_rtde_packet(&p, conn, &sh, &writer, &session).is_err() {
                        break 'conn;
                    }
                }
                Ok(None) => break,
                Err(_) => break 'conn,
            }
        }
    }
    lock(&session).closed = true;
    lock(&sh.state).owners.retain(|_, c| *c != conn);
    let _ = stream.shutdown(Shutdown::Both);
    let _ = out_thread.join();
}

fn handle_rtde_packet(
    p: &rtde::Packet,
    conn: u64,
    sh: &Shared,
    writer: &Mutex<TcpStream>,
    session: &Mutex<Session>,
) -> std::io::Result<()> {
    match p.kind {
        kind::REQUEST_PROTOCOL_VERSION => {
            let v = match p.payload.as_slice() {
                [a, b] => u16::from_be_bytes([*a, *b]),
                _ => 0,
            };
            let ok = v == 1 || v == 2;
            if ok {
                lock(session).protocol_version = v;
            }
            send(writer, kind::REQUEST_PROTOCOL_VERSION, &[u8::from(ok)])
        }
        kind::GET_URCONTROL_VERSION => {
            let (major, minor, bugfix, build) = if sh.config.hz > 125.0 {
                (5u32, 11u32, 0u32, 108_249u32)
            } else {
                (3, 15, 7, 106_331)
            };
            let mut out = Vec::with_capacity(16);
            for x in [major, minor, bugfix, build] {
                out.extend_from_slice(&x.to_be_bytes());
            }
            send(writer, kind::GET_URCONTROL_VERSION, &out)
        }
        kind::TEXT_MESSAGE => {
            if let Ok((m, src, _)) = rtde::parse_text_message(&p.payload) {
                lock(&sh.state).log(format!("text message from {src}: {m}"));
            }
            Ok(())
        }
        kind::SETUP_OUTPUTS => {
            let mut s = lock(session);
            let parsed = rtde::parse_setup_outputs(s.protocol_version, &p.payload);
            let Ok((freq, names)) = parsed else {
                return send(writer, kind::SETUP_OUTPUTS, &[0]);
            };
            let freq = freq.unwrap_or(sh.config.hz);
            let types: Vec<&str> = names
                .iter()
                .map(|n| output_type(n).map_or("NOT_FOUND", DataType::name))
                .collect();
            let valid_freq = freq > 0.0 && freq <= sh.config.hz;
            let ok = !names.is_empty() && valid_freq && !types.contains(&"NOT_FOUND") && !s.started;
            let id = if ok { s.next_id } else { 0 };
            if ok {
                s.next_id = s.next_id.saturating_add(1);
                let every = (sh.config.hz / freq).round().max(1.0) as u64;
                s.outputs.push(OutRecipe {
                    id,
                    names: names.clone(),
                    every,
                });
            }
            drop(s);
            if !valid_freq {
                let msg = format!("output frequency {freq} Hz outside (0, {}]", sh.config.hz);
                send(
                    writer,
                    kind::TEXT_MESSAGE,
                    &rtde::encode_text_message(&msg, "RTDE", rtde::level::ERROR),
                )?;
            }
            send(
                writer,
                kind::SETUP_OUTPUTS,
                &rtde::encode_setup_reply(id, &types),
            )
        }
        kind::SETUP_INPUTS => {
            let Ok(names) = rtde::split_names(&p.payload) else {
                return send(writer, kind::SETUP_INPUTS, &[0]);
            };
            let mut st = lock(&sh.state);
            let types: Vec<&str> = names
                .iter()
                .map(|n| match input_type(n) {
                    None => "NOT_FOUND",
                    Some(_) if st.owners.get(n).is_some_and(|c| *c != conn) => "IN_USE",
                    Some(t) => t.name(),
                })
                .collect();
            let ok = !names.is_empty() && types.iter().all(|t| *t != "NOT_FOUND" && *t != "IN_USE");
            let mut s = lock(session);
            let id = if ok && !s.started { s.next_id } else { 0 };
            if id != 0 {
                s.next_id = s.next_id.saturating_add(1);
                for n in &names {
                    st.owners.insert(n.clone(), conn);
                }
                let dtypes = names.iter().filter_map(|n| input_type(n)).collect();
                s.inputs.push(InRecipe {
                    id,
                    names: names.clone(),
                    types: dtypes,
                });
            }
            drop(s);
            drop(st);
            send(
                writer,
                kind::SETUP_INPUTS,
                &rtde::encode_setup_reply(id, &types),
            )
        }
        kind::START => {
            let mut s = lock(session);
            let ok = !s.outputs.is_empty() || !s.inputs.is_empty();
            s.started = ok || s.started;
            drop(s);
            send(writer, kind::START, &[u8::from(ok)])
        }
        kind::PAUSE => {
            lock(session).started = false;
            send(writer, kind::PAUSE, &[1])
        }
        kind::DATA_PACKAGE => {
            let s = lock(session);
            let id = p.payload.first().copied().unwrap_or(0);
            let Some(recipe) = s.inputs.iter().find(|r| r.id == id) else {
                drop(s);
                let msg = format!("data package for unknown input recipe {id}");
                return send(
                    writer,
                    kind::TEXT_MESSAGE,
                    &rtde::encode_text_message(&msg, "RTDE", rtde::level::ERROR),
                );
            };
            let Ok((_, values)) = rtde::decode_data_package(&p.payload, &recipe.types) else {
                return Ok(());
            };
            let names = recipe.names.clone();
            drop(s);
            apply_inputs(&mut lock(&sh.state), &names, &values);
            Ok(())
        }
        _ => Ok(()),
    }
}

fn apply_inputs(st: &mut CellState, names: &[String], values: &[Value]) {
    let mut touched_command = false;
    for (n, v) in names.iter().zip(values) {
        let Some((prefix, idx)) = n.rsplit_once('_') else {
            continue;
        };
        let Ok(idx) = idx.parse::<usize>() else {
            continue;
        };
        if idx >= REGISTERS {
            continue;
        }
        match (prefix, v) {
            ("input_int_register", Value::Int32(x)) => {
                st.in_int[idx] = *x;
                if idx == urscript::SEQUENCE_REGISTER {
                    st.watchdog_update = st.time;
                }
                touched_command |=
                    idx == urscript::MODE_REGISTER || idx == urscript::SEQUENCE_REGISTER;
            }
            ("input_double_register", Value::Double(x)) => {
                st.in_double[idx] = *x;
                touched_command |=
                    (urscript::VELOCITY_REGISTER..urscript::VELOCITY_REGISTER + 3).contains(&idx);
            }
            _ => {}
        }
    }
    if touched_command && st.commands.len() < 1_000_000 {
        let r = urscript::VELOCITY_REGISTER;
        let c = ReceivedCommand {
            time: st.time,
            mode: st.in_int[urscript::MODE_REGISTER],
            sequence: st.in_int[urscript::SEQUENCE_REGISTER],
            velocity: [st.in_double[r], st.in_double[r + 1], st.in_double[r + 2]],
            safety_mode: st.safety_mode,
            runtime_state: st.runtime_state,
        };
        st.commands.push(c);
    }
}

fn rtde_output_loop(sh: &Shared, writer: &Mutex<TcpStream>, session: &Mutex<Session>) {
    let period = Duration::from_secs_f64(1.0 / sh.config.hz);
    let mut next = Instant::now() + period;
    let mut tick: u64 = 0;
    let mut payloads: Vec<Vec<u8>> = Vec::new();
    while sh.running() {
        sleep_until(next);
        next += period;
        if next + period * 10 < Instant::now() {
            next = Instant::now() + period;
        }
        tick += 1;
        payloads.clear();
        {
            let s = lock(session);
            if s.closed {
                return;
            }
            if !s.started {
                continue;
            }
            let st = lock(&sh.state);
            for r in s.outputs.iter().filter(|r| tick.is_multiple_of(r.every)) {
                let values: Vec<Value> = r.names.iter().map(|n| output_value(n, &st)).collect();
                payloads.push(rtde::encode_data_package(r.id, &values));
            }
        }
        for p in &payloads {
            if send(writer, kind::DATA_PACKAGE, p).is_err() {
                return;
            }
        }
    }
}

fn serve_secondary(mut stream: TcpStream, sh: Arc<Shared>) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
    let mut text = String::new();
    let mut pending = Vec::new();
    let mut buf = [0u8; 4096];
    while sh.running() {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => pending.extend_from_slice(&buf[..n]),
            Err(e) if timed_out(&e) => continue,
            Err(_) => break,
        }
        while let Some(pos) = pending.iter().position(|b| *b == b'\n') {
            let line: Vec<u8> = pending.drain(..=pos).collect();
            let line = String::from_utf8_lossy(&line).trim_end().to_string();
            if text.is_empty() && !line.starts_with("def ") && !line.starts_with("sec ") {
                // A single primary/secondary command line, e.g. `stopl(1.0)`.
                if line.trim().starts_with("stopl(") || line.trim().starts_with("stopj(") {
                    let mut st = lock(&sh.state);
                    st.program = None;
                    st.runtime_state = runtime_state::STOPPED;
                    st.log(format!("secondary: {line}"));
                }
                continue;
            }
            text.push_str(&line);
            text.push('\n');
            if line == "end" {
                run_program(&sh, &text);
                text.clear();
            }
        }
    }
}

fn run_program(sh: &Shared, program: &str) {
    let mut st = lock(&sh.state);
    if st.safety_mode != safety_mode::NORMAL || st.robot_mode != robot_mode::RUNNING {
        let (s, r) = (st.safety_mode, st.robot_mode);
        st.log(format!("program refused: safety mode {s}, robot mode {r}"));
        return;
    }
    match urscript::parse(program) {
        Some(params) => {
            st.program = Some(params);
            st.runtime_state = runtime_state::PLAYING;
            st.last_seq = st.in_int[urscript::SEQUENCE_REGISTER];
            st.silent = 0.0;
            st.watchdog_update = st.time;
            st.log(format!("program transam_control started {params:?}"));
        }
        None => {
            // A new program replaces the running one; this emulator only runs its own.
            st.program = None;
            st.runtime_state = runtime_state::STOPPED;
            let first = program.lines().next().unwrap_or("").to_string();
            st.log(format!(
                "unsupported program stopped the running one: {first}"
            ));
        }
    }
}

fn serve_ft(mut stream: TcpStream, sh: Arc<Shared>) {
    let period = Duration::from_secs_f64(1.0 / sh.config.ft_hz.max(1.0));
    let mut next = Instant::now();
    while sh.running() {
        if sh.link_cut.load(Ordering::SeqCst) {
            break;
        }
        sleep_until(next);
        next += period;
        if sh.ft_stalled.load(Ordering::SeqCst) {
            continue;
        }
        let f = lock(&sh.state).measured_force;
        // Torque about the sensor from the force acting at the peg tip, 0.15 m below it.
        let lever = Vector3::new(0.0, 0.0, -0.15);
        let m = lever.cross(&f);
        let frame = format!(
            "( {:.2} , {:.2} , {:.2} , {:.3} , {:.3} , {:.3} )",
            f.x, f.y, f.z, m.x, m.y, m.z
        );
        if stream.write_all(frame.as_bytes()).is_err() {
            break;
        }
    }
    let _ = stream.shutdown(Shutdown::Both);
}

fn natnet_loop(sh: &Shared) {
    let Ok(socket) = UdpSocket::bind(SocketAddr::new(sh.config.bind, 0)) else {
        return;
    };
    let server = natnet::SyntheticServer::new(natnet::Version::V4_1, 1_000_000);
    let period = Duration::from_secs_f64(1.0 / 120.0);
    let mut next = Instant::now();
    let mut frame: i32 = 0;
    while sh.running() {
        sleep_until(next);
        next += period;
        let Some(target) = *lock(&sh.natnet_target) else {
            continue;
        };
        let (pos, rot, t) = {
            let st = lock(&sh.state);
            (
                st.contact.peg_position,
                st.contact.gripper_tilt * st.orientation,
                st.time,
            )
        };
        let q = UnitQuaternion::from_rotation_matrix(&rot);
        let body = natnet::PlannedBody::tracked(
            sh.config.natnet_rigid_body_id,
            [pos.x as f32, pos.y as f32, pos.z as f32],
            [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
        );
        frame = frame.wrapping_add(1);
        if let Ok(bytes) = server.datagram(frame, t, &[body]) {
            let _ = socket.send_to(&bytes, target);
        }
    }
}
