//! Helpers shared by the end-to-end tests in `tests/tests/`: tiny source models, the
//! `transam` command line run in-process, a fake HTTP server for bad-input cases and a
//! proxy that cuts connections. The registry in-process and the tiny session settings are
//! `transam_testkit`'s (`registry::Registry`, `session::TINY_E2E`).
#![allow(clippy::unwrap_used, clippy::expect_used)]
// Test support: failures here are test failures, so panicking with a message is right.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use clap::Parser;
use transam_testkit::session::TINY_E2E;

/// Runs the `transam` command line in-process.
pub fn transam(args: &[&str]) -> anyhow::Result<()> {
    let mut argv = vec!["transam"];
    argv.extend_from_slice(args);
    let cli = transam::cli::Cli::try_parse_from(argv)?;
    transam::cli::run(cli)
}

/// Trains a tiny source model for `phi` into `dir` (2 episodes), returns its path.
pub fn tiny_source(dir: &Path, phi: f64, cell: &str) -> PathBuf {
    let path = dir.join(format!("source-{cell}.safetensors"));
    let phi_text = phi.to_string();
    let mut args = vec![
        "source",
        "train",
        "--phi",
        &phi_text,
        "--out",
        path.to_str().unwrap(),
        "--cell-name",
        cell,
        "--episodes",
        "2",
        "--final-epochs",
        "3",
    ];
    args.extend_from_slice(&TINY_E2E);
    transam(&args).unwrap();
    path
}

/// Two factory lines' tiny sources, line-a at φ = −0.6 and line-b at +0.6, trained into
/// `dir` and uploaded to `reg` by each line with its own token; returns their paths.
pub fn two_lines(reg: &transam_testkit::registry::Registry, dir: &Path) -> (PathBuf, PathBuf) {
    use transam_registry::auth::Scope;
    let a = tiny_source(dir, -0.6, "line-a");
    let b = tiny_source(dir, 0.6, "line-b");
    for (file, line) in [(&a, "line-a"), (&b, "line-b")] {
        let token = reg.token(line, &[Scope::ModelsRead, Scope::ModelsWrite]);
        reg.client(&token)
            .upload(std::fs::read(file).unwrap(), line, None, &[], None)
            .unwrap();
    }
    (a, b)
}

/// sha256 of a file, lowercase hex.
pub fn digest_of(path: &Path) -> String {
    use sha2::Digest;
    let bytes = std::fs::read(path).unwrap();
    sha2::Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A fake HTTP/1.1 server on loopback: `respond(path)` gives (status line, content type,
/// body). Counts requests per path prefix via `hits`.
pub struct FakeServer {
    pub addr: SocketAddr,
    pub hits: Arc<AtomicUsize>,
}

impl FakeServer {
    pub fn start(
        respond: impl Fn(&str) -> (String, String, Vec<u8>) + Send + 'static,
    ) -> FakeServer {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let hits = Arc::new(AtomicUsize::new(0));
        let counter = Arc::clone(&hits);
        std::thread::spawn(move || {
            for stream in listener.incoming() {
                let Ok(mut stream) = stream else { continue };
                let mut head = Vec::new();
                let mut byte = [0u8; 1];
                while !head.ends_with(b"\r\n\r\n") {
                    match stream.read(&mut byte) {
                        Ok(1) => head.push(byte[0]),
                        _ => break,
                    }
                }
                let text = String::from_utf8_lossy(&head).to_string();
                let path = text.split_whitespace().nth(1).unwrap_or("/").to_string();
                counter.fetch_add(1, Ordering::SeqCst);
                let (status, content_type, body) = respond(&path);
                let header = format!(
                    "HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                    body.len()
                );
                let _ = stream.write_all(header.as_bytes());
                let _ = stream.write_all(&body);
            }
        });
        FakeServer { addr, hits }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }
}

/// An HTTP/1.1 pass-through to `upstream` that forwards the first `allow` request/response
/// exchanges and then cuts: every later request has its connection closed (a transient
/// failure to the client) until [`CutProxy::restore`]. Makes "the registry went away after
/// the run's creation" deterministic however fast the run is. Bodies must carry
/// Content-Length (the client's requests and the registry's responses do).
pub struct CutProxy {
    pub addr: SocketAddr,
    allowed: Arc<AtomicUsize>,
    forwarded: Arc<AtomicUsize>,
}

impl CutProxy {
    pub fn start(upstream: SocketAddr, allow: usize) -> CutProxy {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let allowed = Arc::new(AtomicUsize::new(allow));
        let forwarded = Arc::new(AtomicUsize::new(0));
        let (a, f) = (Arc::clone(&allowed), Arc::clone(&forwarded));
        std::thread::spawn(move || {
            for client in listener.incoming() {
                let Ok(client) = client else { continue };
                let (a, f) = (Arc::clone(&a), Arc::clone(&f));
                std::thread::spawn(move || proxy_connection(client, upstream, &a, &f));
            }
        });
        CutProxy {
            addr,
            allowed,
            forwarded,
        }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Exchanges forwarded so far.
    pub fn forwarded(&self) -> usize {
        self.forwarded.load(Ordering::SeqCst)
    }

    /// Forwards everything from now on.
    pub fn restore(&self) {
        self.allowed.store(usize::MAX, Ordering::SeqCst);
    }
}

fn proxy_connection(
    mut client: std::net::TcpStream,
    upstream: SocketAddr,
    allowed: &AtomicUsize,
    forwarded: &AtomicUsize,
) {
    let mut server: Option<std::net::TcpStream> = None;
    while let Some(request) = read_message(&mut client) {
        // Claim a slot before forwarding, so exactly `allow` exchanges get through.
        let slot = forwarded.fetch_add(1, Ordering::SeqCst);
        if slot >= allowed.load(Ordering::SeqCst) {
            forwarded.fetch_sub(1, Ordering::SeqCst);
            return; // dropping `client` closes the connection
        }
        if server.is_none() {
            server = std::net::TcpStream::connect(upstream).ok();
        }
        let Some(up) = server.as_mut() else { return };
        if up.write_all(&request).is_err() {
            return;
        }
        let Some(response) = read_message(up) else {
            return;
        };
        if client.write_all(&response).is_err() {
            return;
        }
    }
}

/// One HTTP/1.1 message (head and Content-Length body), or None at end of stream.
fn read_message(stream: &mut std::net::TcpStream) -> Option<Vec<u8>> {
    let mut message = Vec::new();
    let mut byte = [0u8; 1];
    while !message.ends_with(b"\r\n\r\n") {
        match stream.read(&mut byte) {
            Ok(1) => message.push(byte[0]),
            _ => return None,
        }
    }
    let head = String::from_utf8_lossy(&message).to_ascii_lowercase();
    let length = head
        .lines()
        .find_map(|l| l.strip_prefix("content-length:"))
        .map_or(0, |v| v.trim().parse::<usize>().unwrap());
    let start = message.len();
    message.resize(start + length, 0);
    stream.read_exact(&mut message[start..]).ok()?;
    Some(message)
}
