//! The emulator's protocol servers: the RTDE server (recipes, data packages, the input
//! registers), the secondary interface that runs the URScript program, the FT300 ASCII
//! stream and the NatNet gripper stream. They read and write the cell state that
//! [`super`]'s arm model advances; a change of the wire protocols lands here, a change of
//! the arm's behaviour there.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::{Rotation3, UnitQuaternion, Vector3};

use super::{
    CellState, REGISTERS, ReceivedCommand, Shared, robot_mode, runtime_state, safety_mode,
    sleep_until,
};
use crate::kinematics;
use crate::rtde::{self, DataType, FrameDecoder, Value, kind};
use crate::sync::{lock, timed_out};
use crate::urscript;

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
            let (prefix, _) = register(name)?;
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

/// A register variable's name split into its prefix and index, e.g.
/// `input_int_register_24` → (`input_int_register`, 24); `None` when the name has no
/// index or the index is past the registers.
fn register(name: &str) -> Option<(&str, usize)> {
    let (prefix, idx) = name.rsplit_once('_')?;
    let idx: usize = idx.parse().ok()?;
    (idx < REGISTERS).then_some((prefix, idx))
}

fn input_type(name: &str) -> Option<DataType> {
    let (prefix, _) = register(name)?;
    match prefix {
        "input_int_register" => Some(DataType::Int32),
        "input_double_register" => Some(DataType::Double),
        _ => None,
    }
}

pub(super) fn accept_loop(
    listener: TcpListener,
    sh: Arc<Shared>,
    serve: fn(TcpStream, Arc<Shared>),
) {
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

pub(super) fn serve_rtde(stream: TcpStream, sh: Arc<Shared>) {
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
        let Some((prefix, idx)) = register(n) else {
            continue;
        };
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

pub(super) fn serve_secondary(mut stream: TcpStream, sh: Arc<Shared>) {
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

pub(super) fn serve_ft(mut stream: TcpStream, sh: Arc<Shared>) {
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

pub(super) fn natnet_loop(sh: &Shared) {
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
