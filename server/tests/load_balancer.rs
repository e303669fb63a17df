//! The `scale` profile's load balancer for real: Debian's nginx on the actual
//! `server/deploy/nginx.conf` (only the upstream addresses, the listen port and the
//! process's file paths changed for loopback) in front of two in-process replicas that
//! share one PostgreSQL database and one S3 bucket (moto). Through nginx's address only:
//! health, a >1 MB upload, downloads with ETag, Range and 304 intact, round robin over
//! both replicas, and reads and a new upload still working after one replica stops.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::net::SocketAddr;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::model_bytes;
use transam_registry::Config;
use transam_registry::auth::Scope;
use transam_registry::db::DatabaseUrl;
use transam_testkit::process::free_port;
use transam_testkit::registry::Server;
use transam_testkit::requests::{assert_range, assert_serves, get_as, uploaded};
use transam_testkit::s3::S3Bucket;

const CONF: &str = include_str!("../deploy/nginx.conf");
const NGINX: &str = "/usr/sbin/nginx";

/// nginx on the deploy conf; killed when dropped, so also when the test panics.
struct Nginx {
    child: Child,
    addr: SocketAddr,
    prefix: tempfile::TempDir,
}

impl Nginx {
    fn start(a: SocketAddr, b: SocketAddr) -> Nginx {
        assert!(
            Path::new(NGINX).exists(),
            "{NGINX} missing: apt-get install nginx-light (.ci/test does)"
        );
        let prefix = tempfile::tempdir().unwrap();
        // Workers run as `nobody` (the tests run as root): they must reach the temp dirs.
        std::fs::set_permissions(prefix.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
        let port = free_port();
        let addr = SocketAddr::from(([127, 0, 0, 1], port));
        let p = prefix.path().display();
        // Files nginx would otherwise put under /var/lib/nginx and /var/log/nginx.
        let paths = format!(
            "http {{\n    access_log {p}/access.log;\n    client_body_temp_path {p}/body;\n    \
             proxy_temp_path {p}/proxy;\n    fastcgi_temp_path {p}/fastcgi;\n    \
             uwsgi_temp_path {p}/uwsgi;\n    scgi_temp_path {p}/scgi;\n"
        );
        let conf = replace_once(CONF, "server registry-a:8080 ", &format!("server {a} "));
        let conf = replace_once(&conf, "server registry-b:8080 ", &format!("server {b} "));
        let conf = replace_once(&conf, "listen 8090;", &format!("listen {addr};"));
        let conf = replace_once(&conf, "http {\n", &paths);
        let conf_path = prefix.path().join("nginx.conf");
        std::fs::write(&conf_path, conf).unwrap();
        let child = Command::new(NGINX)
            .arg("-p")
            .arg(prefix.path())
            .arg("-c")
            .arg(&conf_path)
            // `-e`: the compiled-in /var/log/nginx/error.log is opened before the conf.
            .arg("-e")
            .arg(prefix.path().join("error.log"))
            .arg("-g")
            .arg(format!("daemon off; pid {p}/nginx.pid;"))
            .stdin(Stdio::null())
            // A group of its own, so that Drop can reach the workers too.
            .process_group(0)
            .spawn()
            .expect("spawn nginx");
        let mut nginx = Nginx {
            child,
            addr,
            prefix,
        };
        let deadline = Instant::now() + Duration::from_secs(20);
        while std::net::TcpStream::connect(addr).is_err() {
            if let Some(status) = nginx.child.try_wait().unwrap() {
                panic!("nginx exited ({status}):\n{}", nginx.error_log());
            }
            assert!(Instant::now() < deadline, "nginx did not listen on {addr}");
            std::thread::sleep(Duration::from_millis(50));
        }
        nginx
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    fn error_log(&self) -> String {
        std::fs::read_to_string(self.prefix.path().join("error.log")).unwrap_or_default()
    }
}

impl Drop for Nginx {
    fn drop(&mut self) {
        // Workers outlive a killed master, so: TERM to the master (it stops its workers),
        // then KILL to its process group, for anything still there after 5 s.
        let pid = self.child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = Command::new("kill")
            .args(["-KILL", "--", &format!("-{pid}")])
            .stderr(Stdio::null())
            .status();
        let _ = self.child.wait();
    }
}

/// `text` with `from` replaced; the conf must contain it exactly once, so that a change
/// of the deploy conf breaks this test instead of silently testing something else.
fn replace_once(text: &str, from: &str, to: &str) -> String {
    assert_eq!(
        text.matches(from).count(),
        1,
        "nginx.conf must contain {from:?} once"
    );
    text.replacen(from, to, 1)
}

/// This replica's count of 200 downloads, from its own `/metrics` (one recorder per
/// registry, so each replica counts only what it served).
async fn downloads_served(http: &reqwest::Client, replica: &Server) -> f64 {
    let text = http
        .get(format!("{}/metrics", replica.base_url()))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    text.lines()
        .filter(|l| l.starts_with("transam_http_requests_total{"))
        .filter(|l| l.contains("route=\"/api/v1/models/{ref}/download\""))
        .filter(|l| l.contains("method=\"GET\""))
        .filter(|l| l.contains("status=\"200\""))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nginx_conf_balances_two_replicas_and_survives_one_stopping() {
    let bucket = S3Bucket::new();
    let dir = tempfile::tempdir().unwrap();
    let db = transam_testkit::postgres::database_for(dir.path()).await;
    let tweak = |c: &mut Config| {
        c.blob_store = Some(bucket.spec());
        c.database_url = Some(DatabaseUrl::parse(&db).unwrap());
        // Every download reads the shared bucket, as a fresh replica would.
        c.blob_cache_bytes = 0;
    };
    let mut a = Server::start(dir.path(), tweak).await;
    let b = Server::start(dir.path(), tweak).await;
    let writer = a.token("line-1", &[Scope::ModelsWrite]).await;
    let reader = b.token("cell-7", &[Scope::ModelsRead]).await;
    let nginx = Nginx::start(a.addr(), b.addr());
    let http = reqwest::Client::new();

    let r = http.get(nginx.url("/health")).send().await.unwrap();
    assert_eq!(r.status(), 200, "{}", nginx.error_log());

    // Larger than nginx's default 1 MB body cap: `client_max_body_size 0` lets it through.
    let model = model_bytes(11, 0.6, 8, &[240, 240], 5);
    assert!(model.len() > 1 << 20, "{} bytes", model.len());
    let models = nginx.url("/api/v1/models?cell=line-1");
    let digest = uploaded(&http, &models, &writer, model.clone()).await;
    let download = nginx.url(&format!("/api/v1/models/{digest}/download"));
    let get_download = || http.get(&download).bearer_auth(&reader);

    let r = get_download().send().await.unwrap();
    assert_eq!(r.status(), 200);
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    assert!(etag.contains(&digest), "{etag}");
    assert_eq!(r.bytes().await.unwrap().as_ref(), model.as_slice());

    let r = get_download()
        .header("range", "bytes=100-199")
        .send()
        .await
        .unwrap();
    assert_range(r, 100, 199, &model).await;

    let r = get_download()
        .header("if-none-match", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 304);
    assert!(r.bytes().await.unwrap().is_empty());

    // Round robin: 20 downloads through nginx, and each replica served some of them.
    let (a0, b0) = (
        downloads_served(&http, &a).await,
        downloads_served(&http, &b).await,
    );
    for _ in 0..20 {
        let r = get_download().send().await.unwrap();
        assert_eq!(r.status(), 200);
        assert_eq!(r.bytes().await.unwrap().len(), model.len());
    }
    let (da, db_) = (
        downloads_served(&http, &a).await - a0,
        downloads_served(&http, &b).await - b0,
    );
    assert_eq!(da + db_, 20.0, "a {da}, b {db_}");
    assert!(da >= 1.0 && db_ >= 1.0, "a served {da}, b served {db_}");

    // Replica A goes away: nginx skips the refused upstream (`proxy_next_upstream
    // error`), for reads and, since a refused connection carried no request, uploads.
    a.stop().await;
    // Uploads first, while A still counts as up (`max_fails=2`): round robin hands at
    // least one of them to A, whose refusal nginx logs before passing it on to B.
    let mut digests = Vec::new();
    for i in 0..5 {
        let m = model_bytes(20 + i, 0.3, 8, &[32], 2);
        digests.push((uploaded(&http, &models, &writer, m.clone()).await, m));
    }
    let log = nginx.error_log();
    assert!(
        log.lines().any(|l| l.contains("Connection refused")
            && l.contains(&format!("upstream: \"http://{}", a.addr()))
            && l.contains("request: \"POST ")),
        "no upload was refused by A and passed on:\n{log}"
    );
    for _ in 0..6 {
        let r = get_download().send().await.unwrap();
        assert_eq!(r.status(), 200, "{}", nginx.error_log());
        assert_eq!(r.bytes().await.unwrap().as_ref(), model.as_slice());
    }
    for (d, m) in &digests {
        let download = nginx.url(&format!("/api/v1/models/{d}/download"));
        assert_serves(get_as(&http, download, &reader).await, m).await;
    }
    assert_eq!(downloads_served(&http, &b).await - b0 - db_, 6.0 + 5.0);
    drop(nginx);
}
