//! A real S3 server on loopback for the registry's blob-store tests: moto's server mode
//! (`python3 -m moto.server`, installed by `.ci/test`), started once per test process on
//! a free port, a new bucket per test, and a TCP proxy in front of it that a test can cut
//! (the store failing mid-upload).
//!
//! With `TRANSAM_TEST_BLOB_STORE=s3`, [`crate::registry::Server`] (and so `TestRegistry`
//! and `Registry`) keeps its blobs in a bucket of this server instead of the data
//! directory: the same tests run against both stores.

use crate::process::free_port;
use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use transam_registry::storage::BlobStoreSpec;

/// Whether this test process runs the registry on S3 (`TRANSAM_TEST_BLOB_STORE=s3`).
pub fn enabled() -> bool {
    std::env::var("TRANSAM_TEST_BLOB_STORE").is_ok_and(|v| v == "s3")
}

/// A moto server of this test process.
pub struct Moto {
    addr: SocketAddr,
    // Dropped only when the process exits: its stdin closing ends the watchdog shell,
    // which kills moto (a static is never dropped, so no test can forget to stop it).
    _watchdog: Mutex<(Child, ChildStdin)>,
}

impl Moto {
    /// The process's moto server (anonymous: any credentials are accepted).
    pub fn shared() -> &'static Moto {
        static MOTO: OnceLock<Moto> = OnceLock::new();
        MOTO.get_or_init(|| Moto::start(&[]))
    }

    /// A second moto that checks credentials (IAM auth on from the first request), for
    /// the wrong-credentials test.
    pub fn with_auth() -> &'static Moto {
        static MOTO: OnceLock<Moto> = OnceLock::new();
        MOTO.get_or_init(|| Moto::start(&[("INITIAL_NO_AUTH_ACTION_COUNT", "0")]))
    }

    fn start(env: &[(&str, &str)]) -> Moto {
        let port = free_port();
        let script = format!(
            "python3 -m moto.server -H 127.0.0.1 -p {port} >/dev/null 2>&1 & pid=$!; read _; kill $pid"
        );
        let mut child = Command::new("sh")
            .args(["-c", &script])
            .envs(env.iter().copied())
            .stdin(Stdio::piped())
            .spawn()
            .expect("sh for moto");
        let stdin = child.stdin.take().expect("piped stdin");
        let addr = SocketAddr::from(([127, 0, 0, 1], port));
        let deadline = Instant::now() + Duration::from_secs(60);
        while TcpStream::connect(addr).is_err() {
            assert!(
                Instant::now() < deadline,
                "moto did not listen on {addr} within 60 s (is `moto[server]` installed? .ci/test installs it)"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        Moto {
            addr,
            _watchdog: Mutex::new((child, stdin)),
        }
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Creates a bucket with a name of its own: `{prefix}-{pid}-{n}`.
    pub fn create_bucket(&self, prefix: &str) -> String {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let bucket = format!("{prefix}-{}-{n}", std::process::id());
        let (status, body) = http(self.addr, "PUT", &format!("/{bucket}"));
        assert_eq!(status, 200, "creating bucket {bucket}: {body}");
        bucket
    }

    /// The keys in `bucket` under `prefix` (one listing page: tests store few objects).
    pub fn keys(&self, bucket: &str, prefix: &str) -> Vec<String> {
        let (status, body) = http(
            self.addr,
            "GET",
            &format!("/{bucket}?list-type=2&prefix={prefix}"),
        );
        assert_eq!(status, 200, "listing {bucket}: {body}");
        body.split("<Key>")
            .skip(1)
            .filter_map(|s| s.split_once("</Key>").map(|(k, _)| k.to_string()))
            .collect()
    }

    /// Stores an object directly (an orphan the registry never saw).
    pub fn put(&self, bucket: &str, key: &str, body: &[u8]) {
        let (status, text) = http_with_body(self.addr, "PUT", &format!("/{bucket}/{key}"), body);
        assert_eq!(status, 200, "putting {key}: {text}");
    }
}

/// One plain HTTP/1.0 request to moto (it does not check signatures unless asked to).
fn http(addr: SocketAddr, method: &str, path: &str) -> (u16, String) {
    http_with_body(addr, method, path, b"")
}

fn http_with_body(addr: SocketAddr, method: &str, path: &str, body: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(addr).expect("connect to moto");
    let head = format!(
        "{method} {path} HTTP/1.0\r\nHost: {addr}\r\nContent-Length: {}\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).unwrap();
    s.write_all(body).unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    let status = out
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = out
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (status, body)
}

/// A TCP proxy on loopback in front of moto; [`Proxy::cut`] resets every connection and
/// refuses new ones until [`Proxy::restore`].
pub struct Proxy {
    addr: SocketAddr,
    cut: Arc<AtomicBool>,
    open: Arc<Mutex<Vec<TcpStream>>>,
    stop: Arc<AtomicBool>,
}

impl Proxy {
    pub fn start(upstream: SocketAddr) -> Proxy {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let cut = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let open: Arc<Mutex<Vec<TcpStream>>> = Arc::default();
        let (c, s, o) = (cut.clone(), stop.clone(), open.clone());
        std::thread::spawn(move || {
            for client in listener.incoming() {
                if s.load(Ordering::SeqCst) {
                    return;
                }
                let Ok(client) = client else { continue };
                if c.load(Ordering::SeqCst) {
                    let _ = client.shutdown(Shutdown::Both);
                    continue;
                }
                let Ok(server) = TcpStream::connect(upstream) else {
                    continue;
                };
                {
                    let mut open = o.lock().unwrap();
                    open.retain(|s| s.peer_addr().is_ok());
                    open.push(client.try_clone().unwrap());
                    open.push(server.try_clone().unwrap());
                }
                pipe(client.try_clone().unwrap(), server.try_clone().unwrap());
                pipe(server, client);
            }
        });
        Proxy {
            addr,
            cut,
            open,
            stop,
        }
    }

    /// `http://ADDR` of the proxy.
    pub fn endpoint(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// The store "fails": open connections are shut down, new ones closed at once.
    pub fn cut(&self) {
        self.cut.store(true, Ordering::SeqCst);
        for s in self.open.lock().unwrap().drain(..) {
            let _ = s.shutdown(Shutdown::Both);
        }
    }

    pub fn restore(&self) {
        self.cut.store(false, Ordering::SeqCst);
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.cut();
        self.stop.store(true, Ordering::SeqCst);
        // Wakes the accept loop so that it sees `stop`.
        let _ = TcpStream::connect(self.addr);
    }
}

fn pipe(mut from: TcpStream, mut to: TcpStream) {
    std::thread::spawn(move || {
        let _ = std::io::copy(&mut from, &mut to);
        let _ = to.shutdown(Shutdown::Write);
    });
}

/// A bucket of the shared moto, reached through a proxy of its own.
pub struct S3Bucket {
    pub bucket: String,
    pub proxy: Proxy,
}

impl S3Bucket {
    /// A new bucket and proxy on the process's moto.
    pub fn new() -> S3Bucket {
        let moto = Moto::shared();
        S3Bucket {
            bucket: moto.create_bucket("reg"),
            proxy: Proxy::start(moto.addr()),
        }
    }

    /// The `--blob-store` of this bucket (prefix `reg`), through the proxy.
    pub fn spec(&self) -> BlobStoreSpec {
        spec(&self.bucket, "reg", &self.proxy.endpoint(), "test", "test")
    }

    /// Keys under the store's `reg/` prefix that start with `sub` (`blobs/`, `tmp/`).
    pub fn keys(&self, sub: &str) -> Vec<String> {
        Moto::shared().keys(&self.bucket, &format!("reg/{sub}"))
    }
}

impl Default for S3Bucket {
    fn default() -> Self {
        S3Bucket::new()
    }
}

/// An S3 `--blob-store` for `bucket`/`prefix` at `endpoint` with these credentials
/// (set per store, not through the process environment, so tests can run in parallel).
pub fn spec(bucket: &str, prefix: &str, endpoint: &str, key: &str, secret: &str) -> BlobStoreSpec {
    let options = [
        ("aws_endpoint", endpoint),
        ("aws_allow_http", "true"),
        ("aws_region", "us-east-1"),
        ("aws_access_key_id", key),
        ("aws_secret_access_key", secret),
        // moto serves buckets by path, not as virtual hosts.
        ("aws_virtual_hosted_style_request", "false"),
    ];
    BlobStoreSpec::S3 {
        bucket: bucket.to_string(),
        prefix: prefix.to_string(),
        options: options
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
    }
}
