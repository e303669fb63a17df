//! The web view in a real headless Chromium (Debian's `chromium`): pages load, the
//! expected elements are in the rendered DOM, user text is escaped, screenshots are
//! written (with TRANSAM_UPDATE_DOC_IMAGES=1, one of each page is copied to
//! docs/img/registry-*.png).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::{TestRegistry, model_bytes};
use reqwest::Method;
use serde_json::{Value, json};

fn chromium() -> PathBuf {
    for name in ["chromium", "chromium-browser", "google-chrome"] {
        for dir in ["/usr/bin", "/usr/local/bin", "/snap/bin"] {
            let p = Path::new(dir).join(name);
            if p.exists() {
                return p;
            }
        }
    }
    panic!(
        "headless Chromium not found: install it with `apt-get update && apt-get install -y chromium` \
         (CI's .ci/run installs it)"
    );
}

fn chromium_args(profile: &Path) -> Vec<String> {
    [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--hide-scrollbars",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([format!("--user-data-dir={}", profile.display())])
    .collect()
}

/// Runs Chromium with a timeout; returns stdout.
fn run_chromium(extra: &[String], url: &str) -> String {
    let profile = tempfile::tempdir().unwrap();
    let mut child = Command::new(chromium())
        .args(chromium_args(profile.path()))
        .args(extra)
        .arg(url)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if start.elapsed() > Duration::from_secs(90) {
            let _ = child.kill();
            panic!("chromium timed out on {url}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    String::from_utf8_lossy(&out.stdout).to_string()
}

async fn dump_dom(url: String) -> String {
    tokio::task::spawn_blocking(move || {
        run_chromium(
            &["--dump-dom".into(), "--virtual-time-budget=2000".into()],
            &url,
        )
    })
    .await
    .unwrap()
}

async fn screenshot(url: String, file: PathBuf, size: &str) {
    let args = vec![
        format!("--screenshot={}", file.display()),
        format!("--window-size={size}"),
    ];
    tokio::task::spawn_blocking(move || run_chromium(&args, &url))
        .await
        .unwrap();
    let bytes =
        std::fs::read(&file).unwrap_or_else(|e| panic!("no screenshot {}: {e}", file.display()));
    assert!(
        bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
        "{} is not a PNG",
        file.display()
    );
    assert!(
        bytes.len() > 5000,
        "{} is suspiciously small",
        file.display()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pages_render_in_headless_chromium() {
    let _ = chromium(); // fail early with the install hint
    let reg = TestRegistry::start().await;
    let mut digests = Vec::new();
    for (i, phi) in [-0.6, -0.3, 0.3, 0.6].iter().enumerate() {
        let q = format!(
            "cell=line-{}&tags=sim,peg&description=trained%20at%20{phi}",
            i + 1
        );
        let m: Value = reg
            .upload(model_bytes(i as u64, *phi, 8, &[16, 16], 2), &q)
            .await
            .json()
            .await
            .unwrap();
        digests.push(m["digest"].as_str().unwrap().to_string());
    }
    // User-supplied markup must come out as text.
    let evil: Value = reg
        .upload(
            model_bytes(42, 0.9, 8, &[8], 1),
            "cell=%3Cb%3Eevil%3C%2Fb%3E&description=%3Cscript%3Ealert(1)%3C%2Fscript%3E",
        )
        .await
        .json()
        .await
        .unwrap();

    // Two completed transfer runs and one still running, all for target sim φ=0.
    let mut run_ids = Vec::new();
    for (n, (srcs, method)) in [
        (vec![digests[1].clone(), digests[2].clone()], "transam"),
        (vec![digests[1].clone(), digests[2].clone()], "transam"),
        (vec![], "scratch"),
    ]
    .into_iter()
    .enumerate()
    {
        let mut body = json!({"target_cell": "cell-7", "instance": {"driver": "sim", "phi": 0.0},
            "sources": srcs, "method": method, "client_version": "transam 0.1.0", "state_dim": 8});
        if n == 0 {
            // The first run's sources came from a best-fit ranking of all four models.
            let ranked = [(2, 0.0123), (1, 0.0456), (3, 0.2), (0, 0.9)];
            body["selection"] = json!({"method": "best-fit", "seed": 7, "transitions": 99,
                "candidates": ranked.iter().enumerate().map(|(r, (i, e))| json!({
                    "rank": r + 1, "digest": digests[*i], "one_step_error": e})).collect::<Vec<_>>()});
        }
        let (s, run) = reg
            .send_json(Method::POST, "/api/v1/runs", &reg.cell, &body)
            .await;
        assert_eq!(s, 201, "{run}");
        let id = run["id"].as_i64().unwrap();
        for i in 1..=12u32 {
            let ret = -60.0 + 4.5 * f64::from(i) + f64::from(n as u32);
            let success = i >= 7 - 2 * n as u32 && i % 2 == 1;
            let (s, _) = reg
                .send_json(
                    Method::POST,
                    &format!("/api/v1/runs/{id}/episodes"),
                    &reg.cell,
                    &json!({"index": i, "return": ret, "success": success, "steps": 80}),
                )
                .await;
            assert_eq!(s, 201);
        }
        if n < 2 {
            let theta: Vec<Vec<f64>> = (0..3)
                .map(|r| {
                    (0..8)
                        .map(|c| {
                            if r == 2 {
                                0.1 * (c as f64 - 3.5)
                            } else {
                                0.5 + 0.05 * (r as f64) - 0.02 * c as f64 + 0.01 * n as f64
                            }
                        })
                        .collect()
                })
                .collect();
            let (s, b) = reg
                .send_json(
                    Method::POST,
                    &format!("/api/v1/runs/{id}/complete"),
                    &reg.cell,
                    &json!({"theta_agg": theta, "row_labels": ["line-2", "line-3", "aux"]}),
                )
                .await;
            assert_eq!(s, 200, "{b}");
        }
        run_ids.push(id);
    }

    let shots = tempfile::tempdir().unwrap();
    // Tests never write into the source tree unless asked: set TRANSAM_UPDATE_DOC_IMAGES=1
    // to refresh docs/img/registry-*.png from this run's screenshots.
    let docs_img = std::env::var_os("TRANSAM_UPDATE_DOC_IMAGES")
        .map(|_| Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/img"));

    // Model list with filter form.
    let dom = dump_dom(reg.url("/")).await;
    assert!(dom.contains("id=\"filters\""), "{dom}");
    assert_eq!(dom.matches("class=\"model\"").count(), 5);
    assert!(dom.contains("id=\"targets\""));
    assert!(!dom.contains("<b>evil</b>"), "cell markup was not escaped");
    assert!(dom.contains("&lt;b&gt;evil&lt;/b&gt;"));
    let dom = dump_dom(reg.url("/?driver=&phi_min=0&phi_max=&tag=peg&cell=")).await;
    assert_eq!(dom.matches("class=\"model\"").count(), 2);

    // Model page: metadata, tensors with shapes, download link.
    let dom = dump_dom(reg.url(&format!("/models/{}", digests[0]))).await;
    assert!(dom.contains("id=\"metadata\"") && dom.contains("id=\"tensors\""));
    let listing = transam_models::format::inspect(&model_bytes(0, -0.6, 8, &[16, 16], 2)).unwrap();
    assert_eq!(
        dom.matches("class=\"tensor\"").count(),
        listing.tensors.len()
    );
    assert!(dom.contains(&format!("href=\"/api/v1/models/{}/download\"", digests[0])));
    let dom = dump_dom(reg.url(&format!("/models/{}", evil["digest"].as_str().unwrap()))).await;
    assert!(!dom.contains("<script>alert(1)</script>"));
    assert!(dom.contains("&lt;script&gt;alert(1)&lt;/script&gt;"));

    // Completed run: heatmap with (K+1)×D cells and row labels, curve with successes.
    let dom = dump_dom(reg.url(&format!("/runs/{}", run_ids[0]))).await;
    assert!(dom.contains("id=\"theta-heatmap\""));
    assert_eq!(dom.matches("class=\"cell\"").count(), 3 * 8);
    assert!(
        dom.contains("line-2 φ=-0.30") && dom.contains("line-3 φ=+0.30") && dom.contains(">aux<")
    );
    assert!(dom.contains("class=\"legend\""));
    assert!(dom.contains("id=\"return-curve\""));
    assert_eq!(dom.matches("class=\"success\"").count(), 3); // episodes 7, 9, 11
    assert!(!dom.contains("http-equiv=\"refresh\""));
    // Its source selection: the best-fit ranking, the two used candidates marked.
    assert!(dom.contains("id=\"selection\""), "{dom}");
    assert!(dom.contains(
        "Source selection: best-fit by one-step error on episode 1 (random actions, seed 7, 99 transitions)"
    ));
    assert_eq!(dom.matches("class=\"candidate").count(), 4);
    assert_eq!(dom.matches("class=\"candidate chosen\"").count(), 2);
    assert!(dom.contains(">0.012300<") && dom.contains(">0.900000<"));
    assert!(dom.contains("source row 2") && dom.contains("source row 1"));
    // Running run: live refresh, no heatmap yet.
    let dom = dump_dom(reg.url(&format!("/runs/{}", run_ids[2]))).await;
    assert!(dom.contains("http-equiv=\"refresh\""));
    assert!(dom.contains("id=\"theta-pending\""));
    assert!(
        !dom.contains("id=\"selection\""),
        "no selection was reported for this run"
    );
    assert!(dom.contains("class=\"status-running\""));

    // Target comparison.
    let dom = dump_dom(reg.url("/targets?driver=sim&phi=0.0")).await;
    assert_eq!(dom.matches("class=\"run\"").count(), 3);
    assert_eq!(dom.matches("class=\"group\"").count(), 2);
    assert!(dom.contains("id=\"mean-heatmap-0\""));
    // Sources in row order are ranks 2 and 1 of the four candidates.
    assert!(dom.contains("best-fit (rank 2, 1 of 4)"), "{dom}");
    assert_eq!(dom.matches("class=\"selected-by\"").count(), 3);
    assert!(
        dom.contains("6.00 ± 1.41"),
        "first successes 7 and 5 → 6.00 ± 1.41: {dom}"
    );

    for (name, path, size) in [
        ("models", "/".to_string(), "1300,700"),
        ("model", format!("/models/{}", digests[0]), "1300,1400"),
        ("run", format!("/runs/{}", run_ids[0]), "1300,1450"),
        (
            "target",
            "/targets?driver=sim&phi=0.0".to_string(),
            "1300,1000",
        ),
    ] {
        let file = shots.path().join(format!("registry-{name}.png"));
        screenshot(reg.url(&path), file.clone(), size).await;
        if let Some(dir) = &docs_img {
            std::fs::copy(&file, dir.join(format!("registry-{name}.png"))).unwrap();
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn web_view_can_require_a_token() {
    let reg = TestRegistry::start_with(|c| c.web_requires_token = true).await;
    let r = reg.http.get(reg.url("/")).send().await.unwrap();
    assert_eq!(r.status(), 401);
    let r = reg
        .http
        .get(reg.url("/"))
        .header("cookie", format!("transam_token={}", reg.cell))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let r = reg
        .http
        .get(reg.url("/"))
        .bearer_auth(&reg.cell)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
}
