//! Conformance of the emulator with a real third-party RTDE client: SDU Robotics'
//! `ur_rtde` (PyPI `ur-rtde`), whose RTDEReceiveInterface always connects to port 30004.

use std::process::Command;

use transam_ur5::emulator::{Emulator, EmulatorConfig};

#[test]
fn ur_rtde_receive_interface_reads_the_emulator() {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/ur_rtde_check.py");
    // ur_rtde has no port argument: the emulator must own 30004 on loopback.
    let config = EmulatorConfig {
        rtde_port: 30004,
        secondary_port: 0,
        ft_port: 0,
        ..EmulatorConfig::default()
    };
    let emulator = match Emulator::start(config) {
        Ok(e) => e,
        Err(e) => panic!(
            "cannot start the emulator on 127.0.0.1:30004 ({e}); ur_rtde only talks to port \
             30004, so free it (another emulator or test running?) and rerun"
        ),
    };
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".to_string());
    let out = Command::new(&python)
        .arg(script)
        .arg("127.0.0.1")
        .arg("-v")
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python}: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.code() != Some(3),
        "the ur_rtde Python module is missing: run `pip install ur-rtde` ({stderr})"
    );
    assert!(
        out.status.success(),
        "ur_rtde check failed ({}): {stdout}\n{stderr}",
        out.status
    );
    // ur_rtde's verbose lines come first; the script's JSON is the last line.
    let last = stdout.lines().last().unwrap_or("");
    let v: serde_json::Value =
        serde_json::from_str(last).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    let pose: Vec<f64> = serde_json::from_value(v["actual_TCP_pose"].clone()).unwrap();
    let status = emulator.status();
    for k in 0..3 {
        assert!(
            (pose[k] - status.tip[k]).abs() < 1e-6,
            "pose {pose:?} vs emulator {:?}",
            status.tip
        );
    }
    assert_eq!(v["robot_mode"], 7);
    assert_eq!(v["safety_mode"], 1);
    assert_eq!(v["runtime_state"], 1, "no program running yet: stopped");
    assert_eq!(v["protective_stopped"], false);
}
