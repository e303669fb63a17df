//! The output of a program a test ran (`transam`, `transam-registry`, `cargo tree`).

use std::process::Output;

/// Stdout of a run that must succeed; both streams in the failure message.
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "{}\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Stderr of a run that must fail.
pub fn failed(out: &Output) -> String {
    assert!(
        !out.status.success(),
        "expected a failure, got stdout: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A loopback port free at the moment of asking, for a server a test starts (PostgreSQL,
/// moto, nginx) that cannot be told to pick one itself.
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind((std::net::Ipv4Addr::LOCALHOST, 0)).unwrap();
    l.local_addr().unwrap().port()
}
