//! A throw-away PostgreSQL cluster for the registry's tests.
//!
//! With `TRANSAM_TEST_DATABASE=postgres` the [`Server`](crate::registry::Server) (so
//! `TestRegistry` and `Registry`) keeps its metadata in PostgreSQL instead of the data
//! directory's SQLite file, so that the whole registry suite runs on both backends.
//!
//! The cluster is made once per test process ([`cluster`]): Debian's `initdb` and
//! `postgres` (`/usr/lib/postgresql/*/bin`), as `nobody` when the tests run as root
//! (PostgreSQL refuses to run as root), in a fresh temp dir, on a free loopback port,
//! password authentication (so that a wrong password is refused), no fsync (speed). A
//! watchdog shell holds the cluster: when the test process ends, however it ends, its
//! end of the watchdog's stdin closes and the watchdog stops the server and removes the
//! directory. Each data directory gets its own database ([`database_for`]); a server
//! restarted on the same data directory gets the same database back.

use crate::process::free_port;
use std::collections::HashMap;
use std::net::{Ipv4Addr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use sqlx::Connection;

/// The superuser of the test cluster and its password.
pub const USER: &str = "transam";
pub const PASSWORD: &str = "transam-test";

/// Whether this test process runs the registry on PostgreSQL (`TRANSAM_TEST_DATABASE`).
pub fn enabled() -> bool {
    match std::env::var("TRANSAM_TEST_DATABASE").as_deref() {
        Ok("postgres") => true,
        Ok("sqlite") | Ok("") | Err(_) => false,
        Ok(other) => panic!("TRANSAM_TEST_DATABASE={other}: give postgres or sqlite"),
    }
}

/// Prints why a SQLite-only test does nothing on this run and returns true when it
/// should skip (`if postgres::skip("…") { return; }`).
pub fn skip(why: &str) -> bool {
    if enabled() {
        eprintln!("skipped on PostgreSQL (TRANSAM_TEST_DATABASE=postgres): {why}");
    }
    enabled()
}

/// The running cluster.
pub struct Cluster {
    pub port: u16,
    /// `pg_ctl`'s directory and the cluster's data directory, log and server options
    /// (for [`Cluster::stop`] and [`Cluster::start_again`]).
    bin: PathBuf,
    data: PathBuf,
    log: PathBuf,
    options: String,
    /// Keeps the watchdog's stdin open: dropped (at process exit), the cluster stops.
    _watchdog: Mutex<Child>,
}

impl Cluster {
    /// Stops the server as an operator restarting it would (`pg_ctl stop -m fast`: open
    /// sessions are terminated, new connections refused), and waits until it is down.
    pub fn stop(&self) {
        self.pg_ctl(&["stop", "-m", "fast"]);
    }

    /// Starts the server again on the same port and data after [`Cluster::stop`], and
    /// waits until it accepts connections.
    pub fn start_again(&self) {
        let log = self.log.display().to_string();
        self.pg_ctl(&["start", "-l", &log, "-o", &self.options]);
    }

    fn pg_ctl(&self, args: &[&str]) {
        let out = as_unprivileged(self.bin.join("pg_ctl").to_str().unwrap())
            .arg("-D")
            .arg(&self.data)
            .arg("-w")
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "pg_ctl {args:?}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// `postgres://USER:PASSWORD@127.0.0.1:PORT/DB`.
    pub fn url(&self, db: &str) -> String {
        format!("postgres://{USER}:{PASSWORD}@127.0.0.1:{}/{db}", self.port)
    }
}

/// The process's cluster, started on first use.
pub fn cluster() -> &'static Cluster {
    static CLUSTER: OnceLock<Cluster> = OnceLock::new();
    CLUSTER.get_or_init(start)
}

/// `initdb`'s directory: the newest `/usr/lib/postgresql/N/bin`.
fn bin_dir() -> PathBuf {
    let mut found: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let version = e.file_name().to_str()?.parse::<u32>().ok()?;
            let bin = e.path().join("bin");
            bin.join("initdb").exists().then_some((version, bin))
        })
        .collect();
    found.sort();
    match found.pop() {
        Some((_, bin)) => bin,
        None => panic!(
            "TRANSAM_TEST_DATABASE=postgres needs PostgreSQL's server binaries in \
             /usr/lib/postgresql/*/bin: `apt-get install -y postgresql` (.ci/test does)"
        ),
    }
}

/// A command run as `nobody` when we are root (PostgreSQL refuses root), else as us.
fn as_unprivileged(program: &str) -> Command {
    if is_root() {
        let mut c = Command::new("runuser");
        c.args(["-u", "nobody", "--", program]);
        c
    } else {
        Command::new(program)
    }
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false)
}

fn start() -> Cluster {
    let bin = bin_dir();
    // The directory belongs to the server's user, so its watchdog can remove it.
    let made = as_unprivileged("mktemp")
        .args(["-d", "/tmp/transam-pg.XXXXXX"])
        .output()
        .unwrap();
    assert!(made.status.success(), "mktemp: {made:?}");
    let dir = PathBuf::from(String::from_utf8(made.stdout).unwrap().trim());
    let pwfile = dir.join("pw");
    let wrote = as_unprivileged("sh")
        .args([
            "-c",
            &format!("printf %s '{PASSWORD}' > '{}'", pwfile.display()),
        ])
        .status()
        .unwrap();
    assert!(wrote.success());
    let data = dir.join("data");
    let init = as_unprivileged(bin.join("initdb").to_str().unwrap())
        .arg("-D")
        .arg(&data)
        .args([
            "-U",
            USER,
            "--auth=scram-sha-256",
            "-E",
            "UTF8",
            "--locale=C",
        ])
        .arg(format!("--pwfile={}", pwfile.display()))
        .args(["--no-sync", "--no-instructions"])
        .output()
        .unwrap();
    assert!(
        init.status.success(),
        "initdb failed: {}",
        String::from_utf8_lossy(&init.stderr)
    );
    let port = free_port();
    // The watchdog: postgres in the background; when our end of stdin closes (this
    // process ended), an immediate shutdown, then the directory goes.
    let options = format!(
        "-p {port} -c listen_addresses=127.0.0.1 -c unix_socket_directories= -c fsync=off \
         -c synchronous_commit=off -c full_page_writes=off -c max_connections=400 \
         -c shared_buffers=32MB"
    );
    // The server to stop is the one postmaster.pid names: after a `Cluster::stop` and
    // `start_again` it is pg_ctl's child, not the watchdog's.
    let script = format!(
        "'{postgres}' -D '{data}' {options} > '{dir}/log' 2>&1 & pid=$!; cat > /dev/null; \
         p=$(head -1 '{data}/postmaster.pid' 2>/dev/null); [ -n \"$p\" ] && kill -QUIT $p; \
         wait $pid; while [ -n \"$p\" ] && kill -0 $p 2>/dev/null; do sleep 0.1; done; \
         rm -rf '{dir}'",
        postgres = bin.join("postgres").display(),
        data = data.display(),
        dir = dir.display(),
    );
    let watchdog = as_unprivileged("sh")
        .args(["-c", &script])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while TcpStream::connect((Ipv4Addr::LOCALHOST, port)).is_err() {
        assert!(
            Instant::now() < deadline,
            "PostgreSQL did not start on port {port}: {}",
            std::fs::read_to_string(dir.join("log")).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Cluster {
        port,
        log: dir.join("log"),
        bin,
        data,
        options,
        _watchdog: Mutex::new(watchdog),
    }
}

/// Creates a fresh, empty database on the cluster: its URL.
pub async fn fresh_database() -> String {
    static NEXT: AtomicUsize = AtomicUsize::new(1);
    let c = cluster();
    let name = format!("t{}", NEXT.fetch_add(1, Ordering::Relaxed));
    // The server may still be starting up (it accepts TCP before it accepts sessions).
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut admin = loop {
        match sqlx::PgConnection::connect(&c.url("postgres")).await {
            Ok(conn) => break conn,
            Err(_) if Instant::now() < deadline => {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            Err(e) => panic!("cannot connect to the test PostgreSQL: {e}"),
        }
    };
    sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
        .execute(&mut admin)
        .await
        .unwrap();
    let _ = admin.close().await;
    c.url(&name)
}

/// The database of a data directory: fresh on first use, the same one afterwards (a
/// restarted server, a second server on the same directory).
pub async fn database_for(data_dir: &Path) -> String {
    static BY_DIR: OnceLock<Mutex<HashMap<PathBuf, String>>> = OnceLock::new();
    let map = BY_DIR.get_or_init(Default::default);
    if let Some(url) = map.lock().unwrap().get(data_dir) {
        return url.clone();
    }
    let url = fresh_database().await;
    map.lock()
        .unwrap()
        .entry(data_dir.to_path_buf())
        .or_insert(url)
        .clone()
}

/// Environment for a `transam-registry` child on `data_dir`: `TRANSAM_DATABASE_URL` (the
/// directory's database, as its in-process servers get) on PostgreSQL runs, nothing on
/// SQLite ones. Callable from sync tests and async ones alike.
pub fn child_env(data_dir: &Path) -> Vec<(String, String)> {
    if !enabled() {
        return Vec::new();
    }
    let dir = data_dir.to_path_buf();
    // A thread of its own: a runtime cannot be started inside the caller's.
    let url = std::thread::spawn(move || {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
            .block_on(database_for(&dir))
    })
    .join()
    .unwrap();
    vec![("TRANSAM_DATABASE_URL".to_string(), url)]
}
