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
//!
//! This file is the arm model (configuration, events, the physics tick) and the handle
//! tests hold; the protocol servers the threads run are in `emulator/servers.rs`.

use std::collections::HashMap;
use std::net::{IpAddr, Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::{Rotation3, Vector3, Vector6};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use crate::kinematics::{self, HOME_Q};
use crate::peg::{Contact, PegModel};
use crate::rtde;
use crate::sync::lock;
use crate::urscript::{self, ScriptParams};

mod servers;
use servers::{accept_loop, natnet_loop, serve_ft, serve_rtde, serve_secondary};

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
