//! The web view in a real headless Chromium (Debian's `chromium`): pages load, the
//! expected elements are in the rendered DOM, user text is escaped, screenshots are
//! written (with TRANSAM_UPDATE_DOC_IMAGES=1, one of each page is copied to
//! docs/img/registry-*.png).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::{aggregate_bytes, factory_sources, model_bytes};
use reqwest::Method;
use serde_json::{Value, json};
use transam_registry::auth::Scope;
use transam_testkit::registry::TestRegistry;
use transam_testkit::requests::{episode, run_body};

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

/// One seeded run: its method, (return, success) per episode, and whether it completes.
struct SeedRun {
    method: &'static str,
    episodes: Vec<(f64, bool)>,
    completed: bool,
}

impl SeedRun {
    fn first(&self) -> Option<u32> {
        self.episodes.iter().position(|e| e.1).map(|i| i as u32 + 1)
    }
}

/// Runs at one target with known first successes; returns rise faster with sources, and a
/// successful episode earns more.
fn seeded_runs() -> Vec<SeedRun> {
    let plan: [(&str, Option<u32>, usize, bool); 9] = [
        ("transam", Some(6), 15, true),
        ("transam", Some(4), 15, true),
        ("transam", Some(5), 15, true),
        ("no-aux", Some(7), 15, true),
        ("no-aux", None, 15, true),
        ("scratch", Some(9), 15, true),
        ("scratch", Some(12), 15, true),
        ("scratch", None, 15, true),
        ("mean-agg", None, 5, false),
    ];
    plan.iter()
        .enumerate()
        .map(|(k, &(method, first, n, completed))| {
            let tau = match method {
                "transam" => 3.0,
                "no-aux" => 4.5,
                "mean-agg" => 4.0,
                _ => 7.0,
            };
            let episodes = (1..=n as u32)
                .map(|e| {
                    let success = first
                        .is_some_and(|f| e == f || (e > f && !(e + k as u32).is_multiple_of(4)));
                    let jitter = f64::from((k as u32 * 7 + e * 13) % 9) * 0.8 - 3.2;
                    let ret = -62.0 + 46.0 * (1.0 - (-f64::from(e) / tau).exp()) + jitter;
                    let ret = ret + if success { 6.0 } else { 0.0 };
                    ((ret * 1000.0).round() / 1000.0, success)
                })
                .collect();
            let run = SeedRun {
                method,
                episodes,
                completed,
            };
            assert_eq!(run.first(), first);
            run
        })
        .collect()
}

fn r4(v: f64) -> f64 {
    (v * 1e4).round() / 1e4
}

/// The value of attribute `name` in the first start tag of `tag` (e.g. `<rect class="plot-area"`).
fn attr<'a>(s: &'a str, tag: &str, name: &str) -> &'a str {
    let start = s.find(tag).unwrap_or_else(|| panic!("no {tag} in {s}"));
    let open = &s[start..start + s[start..].find('>').unwrap()];
    let key = format!(" {name}=\"");
    let at = open
        .find(&key)
        .unwrap_or_else(|| panic!("no {name} in {open}"))
        + key.len();
    &open[at..at + open[at..].find('"').unwrap()]
}

fn num(s: &str, tag: &str, name: &str) -> f64 {
    attr(s, tag, name).parse().unwrap()
}

/// A line chart from the DOM: its markup and the geometry of its plot area.
struct Chart<'a> {
    svg: &'a str,
    left: f64,
    top: f64,
    width: f64,
    height: f64,
    y_min: f64,
    y_max: f64,
}

fn svg_by_id<'a>(dom: &'a str, id: &str) -> Chart<'a> {
    let start = dom
        .find(&format!("<svg id=\"{id}\""))
        .unwrap_or_else(|| panic!("no chart {id}: {dom}"));
    let svg = &dom[start..start + dom[start..].find("</svg>").unwrap()];
    let plot = "<rect class=\"plot-area\"";
    Chart {
        svg,
        left: num(svg, plot, "x"),
        top: num(svg, plot, "y"),
        width: num(svg, plot, "width"),
        height: num(svg, plot, "height"),
        y_min: num(svg, "<svg", "data-y-min"),
        y_max: num(svg, "<svg", "data-y-max"),
    }
}

/// One method's line as served: its data attributes and drawn points.
struct ChartSeries {
    method: String,
    runs: usize,
    colour: String,
    values: Vec<Option<f64>>,
    /// (cx, cy) of the point markers, one per episode.
    points: Vec<(f64, f64)>,
    polyline_points: usize,
}

fn chart_series(c: &Chart<'_>) -> Vec<ChartSeries> {
    c.svg
        .split("<g class=\"series\"")
        .skip(1)
        .map(|rest| {
            let g = format!("<g{}", &rest[..rest.find("</g>").unwrap()]);
            let values = attr(&g, "<g", "data-values")
                .split(',')
                .map(|v| (!v.is_empty()).then(|| v.parse::<f64>().unwrap()))
                .collect();
            let points = g
                .split("<circle")
                .skip(1)
                .map(|c| {
                    let c = format!("<circle{c}");
                    (num(&c, "<circle", "cx"), num(&c, "<circle", "cy"))
                })
                .collect();
            ChartSeries {
                method: attr(&g, "<g", "data-method").to_string(),
                runs: attr(&g, "<g", "data-runs").parse().unwrap(),
                colour: attr(&g, "<g", "data-colour").to_string(),
                values,
                points,
                polyline_points: attr(&g, "<polyline", "points").split(' ').count(),
            }
        })
        .collect()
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
        digests.push(
            reg.upload_model_with(&reg.admin, model_bytes(i as u64, *phi, 8, &[16, 16], 2), &q)
                .await,
        );
    }
    // User-supplied markup must come out as text.
    let evil: Value = reg
        .upload_with(
            &reg.admin,
            model_bytes(42, 0.9, 8, &[8], 1),
            "cell=%3Cb%3Eevil%3C%2Fb%3E&description=%3Cscript%3Ealert(1)%3C%2Fscript%3E",
        )
        .await
        .json()
        .await
        .unwrap();

    // A small experiment at target sim φ=0, 15 episodes per run: three TRANS-AM runs (the
    // first reported its best-fit source ranking), two without the aux row (one never
    // succeeded), three from scratch (one never succeeded), all completed; one mean-agg run
    // still running (not in the method charts yet).
    let seeded = seeded_runs();
    let mut run_ids = Vec::new();
    for (k, run) in seeded.iter().enumerate() {
        let srcs: Vec<String> = if run.method == "scratch" {
            vec![]
        } else {
            vec![digests[1].clone(), digests[2].clone()]
        };
        let mut body = run_body("cell-7", 0.0, &srcs, run.method);
        if k == 0 {
            // The first run's sources came from a best-fit ranking of all four models.
            let ranked = [(2, 0.0123), (1, 0.0456), (3, 0.2), (0, 0.9)];
            body["selection"] = json!({"method": "best-fit", "seed": 7, "transitions": 99,
                "candidates": ranked.iter().enumerate().map(|(r, (i, e))| json!({
                    "rank": r + 1, "digest": digests[*i], "one_step_error": e})).collect::<Vec<_>>()});
        }
        let id = reg.create_run(&body).await;
        let episodes: Vec<Value> = (1..)
            .zip(&run.episodes)
            .map(|(i, &(ret, success))| episode(i, ret, success, 80))
            .collect();
        reg.add_episodes(id, &episodes).await;
        if run.completed {
            let rows = if run.method == "scratch" { 1 } else { 3 };
            let theta: Vec<Vec<f64>> = (0..rows)
                .map(|r| {
                    (0..8)
                        .map(|c| {
                            if r == rows - 1 {
                                0.1 * (c as f64 - 3.5) + 0.02 * k as f64
                            } else {
                                0.5 + 0.05 * (r as f64) - 0.02 * c as f64 + 0.01 * k as f64
                            }
                        })
                        .collect()
                })
                .collect();
            let labels: Vec<&str> = ["line-2", "line-3", "aux"][3 - rows..].to_vec();
            reg.complete_run(id, &json!(theta), &labels).await;
        }
        run_ids.push(id);
    }
    let run_id = |method: &str, first: Option<u32>, completed: bool| {
        let k = seeded
            .iter()
            .position(|r| r.method == method && r.first() == first && r.completed == completed)
            .unwrap();
        run_ids[k]
    };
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
    let successes = seeded[0].episodes.iter().filter(|e| e.1).count();
    assert_eq!(successes, 8, "episodes 6, 7, 9, 10, 11, 13, 14, 15");
    assert_eq!(dom.matches("class=\"success\"").count(), successes);
    assert!(dom.contains("id=\"first-success\">episode 6<"), "{dom}");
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
    // A completed run that never succeeded says so, with its episode count.
    let never = run_id("scratch", None, true);
    let dom = dump_dom(reg.url(&format!("/runs/{never}"))).await;
    assert!(
        dom.contains("id=\"first-success\">never (15 episodes)<"),
        "{dom}"
    );
    assert!(!dom.contains("none yet"));
    // Running run: live refresh, no heatmap yet, no success yet.
    let running = run_id("mean-agg", None, false);
    let dom = dump_dom(reg.url(&format!("/runs/{running}"))).await;
    assert!(dom.contains("http-equiv=\"refresh\""));
    assert!(dom.contains("id=\"theta-pending\""));
    assert!(
        !dom.contains("id=\"selection\""),
        "no selection was reported for this run"
    );
    assert!(dom.contains("class=\"status-running\""));
    assert!(dom.contains("id=\"first-success\">none yet<"), "{dom}");
    assert!(!dom.contains("never ("));

    // Target comparison.
    let dom = dump_dom(reg.url("/targets?driver=sim&phi=0.0")).await;
    assert_eq!(dom.matches("class=\"run\"").count(), seeded.len());
    assert_eq!(dom.matches("class=\"group\"").count(), 4);
    assert!(dom.contains("id=\"mean-heatmap-0\""));
    // Sources in row order are ranks 2 and 1 of the four candidates.
    assert!(dom.contains("best-fit (rank 2, 1 of 4)"), "{dom}");
    assert_eq!(dom.matches("class=\"selected-by\"").count(), seeded.len());
    assert!(
        dom.contains("5.00 ± 1.00"),
        "transam first successes 6, 4, 5 → 5.00 ± 1.00: {dom}"
    );
    assert!(
        dom.contains(">7.00 (1 run)<") && !dom.contains("± 0.00"),
        "no-aux: one run succeeded (at 7), no sd: {dom}"
    );
    // The run table: completed runs without a success say "never (15 episodes)".
    let cells: Vec<&str> = dom
        .split("class=\"num first-success\">")
        .skip(1)
        .map(|s| &s[..s.find('<').unwrap()])
        .collect();
    assert_eq!(cells.len(), seeded.len());
    assert_eq!(
        cells
            .iter()
            .filter(|c| **c == "never (15 episodes)")
            .count(),
        2,
        "{cells:?}"
    );
    assert_eq!(cells.iter().filter(|c| **c == "none yet").count(), 1);
    assert!(dom.contains("1 running run(s) are not included yet."));

    // Methods compared: success by episode, per method over its completed runs.
    let chart = svg_by_id(&dom, "success-by-episode");
    let series = chart_series(&chart);
    let methods: Vec<&str> = series.iter().map(|s| s.method.as_str()).collect();
    assert_eq!(
        methods,
        ["transam", "no-aux", "scratch"],
        "the running mean-agg run is not charted"
    );
    let expected_firsts: [(&str, &[Option<u32>]); 3] = [
        ("transam", &[Some(6), Some(4), Some(5)]),
        ("no-aux", &[Some(7), None]),
        ("scratch", &[Some(9), Some(12), None]),
    ];
    for ((method, firsts), s) in expected_firsts.iter().zip(&series) {
        assert_eq!(&s.method, method);
        assert_eq!(s.runs, firsts.len(), "{method}");
        let expect: Vec<f64> = (1..=15u32)
            .map(|e| {
                firsts.iter().filter(|f| f.is_some_and(|f| f <= e)).count() as f64
                    / firsts.len() as f64
            })
            .collect();
        assert_eq!(s.values.len(), 15, "{method}");
        for (e, (got, want)) in s.values.iter().zip(&expect).enumerate() {
            assert!(
                (got.unwrap() - want).abs() < 1e-4,
                "{method}: success ≤ {} is {got:?}, expected {want}",
                e + 1
            );
        }
        // The drawn points sit at those fractions (y axis 0..1 over the plot area).
        assert_eq!(s.points.len(), 15);
        for (e, ((x, y), want)) in s.points.iter().zip(&expect).enumerate() {
            let want_y = chart.top + (1.0 - want) * chart.height;
            assert!(
                (y - want_y).abs() < 0.11,
                "{method} e={}: y {y} vs {want_y}",
                e + 1
            );
            let want_x = chart.left + e as f64 / 14.0 * chart.width;
            assert!((x - want_x).abs() < 0.11, "{method} e={}: x {x}", e + 1);
        }
        assert_eq!(s.polyline_points, 2 * 15 - 1, "a step curve");
    }
    // Spot checks against hand-computed fractions.
    assert_eq!(
        series[0].values[3..6],
        [Some(r4(1.0 / 3.0)), Some(r4(2.0 / 3.0)), Some(1.0)]
    );
    assert_eq!(series[1].values[14], Some(0.5));
    assert_eq!(
        series[2].values[10..12],
        [Some(r4(1.0 / 3.0)), Some(r4(2.0 / 3.0))]
    );
    for (method, n) in [("transam", 3), ("no-aux", 2), ("scratch", 3)] {
        let label = format!(">{method} (n = {n})<");
        assert_eq!(
            dom.matches(&label).count(),
            2,
            "legend {label} in both charts"
        );
    }

    // Methods compared: mean return per episode.
    let rchart = svg_by_id(&dom, "mean-return");
    let rseries = chart_series(&rchart);
    assert_eq!(
        rseries
            .iter()
            .map(|s| s.method.as_str())
            .collect::<Vec<_>>(),
        methods
    );
    for (s, sr) in series.iter().zip(&rseries) {
        assert_eq!(
            s.colour, sr.colour,
            "{}: one colour on both charts",
            s.method
        );
        assert_eq!(s.runs, sr.runs);
        let runs: Vec<&SeedRun> = seeded
            .iter()
            .filter(|r| r.method == s.method && r.completed)
            .collect();
        assert_eq!(runs.len(), sr.runs);
        for e in 0..15 {
            let want = runs.iter().map(|r| r.episodes[e].0).sum::<f64>() / runs.len() as f64;
            let got = sr.values[e].unwrap();
            assert!(
                (got - want).abs() < 1e-4,
                "{} e={}: {got} vs {want}",
                s.method,
                e + 1
            );
            let (lo, hi) = (rchart.y_min, rchart.y_max);
            let want_y = rchart.top + (hi - want) / (hi - lo) * rchart.height;
            assert!(
                (sr.points[e].1 - want_y).abs() < 0.11,
                "{} e={}",
                s.method,
                e + 1
            );
        }
        assert_eq!(sr.polyline_points, 15, "a plain line");
    }
    let mut colours: Vec<&str> = series.iter().map(|s| s.colour.as_str()).collect();
    colours.dedup();
    assert_eq!(colours.len(), 3, "one colour per method");
    assert_eq!(
        rchart.svg.matches("class=\"band\"").count(),
        3,
        "± se bands"
    );
    for (name, path, size) in [
        ("models", "/".to_string(), "1300,700"),
        ("model", format!("/models/{}", digests[0]), "1300,1400"),
        ("run", format!("/runs/{}", run_ids[0]), "1300,1450"),
        (
            "target",
            "/targets?driver=sim&phi=0.0".to_string(),
            "1300,2000",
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
    let r = reg.send(Method::GET, "/", &reg.cell).await;
    assert_eq!(r.status(), 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn yanked_model_is_marked_on_its_page_in_lists_and_on_runs() {
    let _ = chromium(); // fail early with the install hint
    let reg = TestRegistry::start().await;
    let mut digests = Vec::new();
    for (i, phi) in [-0.3, 0.3].iter().enumerate() {
        // Both the writer's own, so that it may yank them.
        let m: Value = reg
            .upload(model_bytes(i as u64, *phi, 8, &[8], 1), "cell=line-1")
            .await
            .json()
            .await
            .unwrap();
        digests.push(m["digest"].as_str().unwrap().to_string());
    }
    let run_id = reg
        .create_run(&run_body("cell-7", 0.0, &digests, "transam"))
        .await;
    let yanked = &digests[1];
    let (s, b) = reg
        .yank(yanked, &reg.writer, "φ mislabelled <i>by hand</i>")
        .await;
    assert_eq!(s, 200, "{b}");

    // The list leaves it out; with "include yanked" it is shown, marked.
    let dom = dump_dom(reg.url("/")).await;
    assert_eq!(dom.matches("class=\"model\"").count(), 1, "{dom}");
    assert!(!dom.contains("class=\"yanked-mark\""));
    assert!(!dom.contains(&format!("/models/{yanked}")));
    let dom = dump_dom(reg.url("/?include_yanked=true&cell=")).await;
    assert_eq!(dom.matches("class=\"model\"").count(), 1, "{dom}");
    assert_eq!(dom.matches("class=\"model yanked\"").count(), 1, "{dom}");
    assert_eq!(dom.matches("class=\"yanked-mark\"").count(), 1);
    assert!(
        dom.contains("name=\"include_yanked\" value=\"true\" checked"),
        "{dom}"
    );

    // Its page: the banner with who and why (escaped), the history, the download link.
    let dom = dump_dom(reg.url(&format!("/models/{yanked}"))).await;
    assert!(dom.contains("id=\"yanked\""), "{dom}");
    assert!(dom.contains("by line-1 at "), "{dom}");
    assert!(
        dom.contains("φ mislabelled &lt;i&gt;by hand&lt;/i&gt;") && !dom.contains("<i>by hand"),
        "{dom}"
    );
    assert_eq!(dom.matches("class=\"yank-event\"").count(), 1);
    assert!(dom.contains(&format!("href=\"/api/v1/models/{yanked}/download\"")));
    let dom = dump_dom(reg.url(&format!("/models/{}", digests[0]))).await;
    assert!(!dom.contains("id=\"yanked\"") && !dom.contains("id=\"yank-history\""));

    // The run that used it keeps it, marked.
    let dom = dump_dom(reg.url(&format!("/runs/{run_id}"))).await;
    assert!(
        dom.contains("1 of this run's 2 sources has been yanked"),
        "{dom}"
    );
    assert_eq!(dom.matches("class=\"yanked-source\"").count(), 1);
    assert_eq!(dom.matches("class=\"yanked-mark\"").count(), 1);

    // Un-yanked: no marks anywhere; the page keeps the history.
    let (s, _) = reg.unyank(yanked, &reg.writer).await;
    assert_eq!(s, 200);
    let dom = dump_dom(reg.url(&format!("/runs/{run_id}"))).await;
    assert!(!dom.contains("yanked-source") && !dom.contains("id=\"yanked-sources\""));
    let dom = dump_dom(reg.url("/")).await;
    assert_eq!(dom.matches("class=\"model\"").count(), 2);
    let dom = dump_dom(reg.url(&format!("/models/{yanked}"))).await;
    assert!(!dom.contains("id=\"yanked\""));
    assert_eq!(dom.matches("class=\"yank-event\"").count(), 2);
}

#[tokio::test]
async fn a_model_page_shows_its_lineage_and_its_transfer_memory() {
    let _ = chromium(); // fail early with the install hint
    let reg = TestRegistry::start().await;
    let [minus, plus] = factory_sources(&reg).await;
    let cell_3 = reg
        .server
        .token("cell-3", &[Scope::ModelsWrite, Scope::ModelsRead])
        .await;
    let child = reg
        .upload_model_with(
            &cell_3,
            aggregate_bytes(3, "sim", 0.1, 8, &[minus.clone(), plus.clone()]),
            "cell=cell-3",
        )
        .await;

    // cell-7 learned φ = 0.1 from both sources (first success at 3, leaning on `minus` with
    // a mean row weight of 0.75) and twice from scratch (first success at 6; never).
    let sources = [minus.clone(), plus.clone()];
    let run = reg
        .create_run(&run_body("cell-7", 0.1, &sources, "transam"))
        .await;
    let eps: Vec<Value> = (1..=4).map(|i| episode(i, -10.0, i >= 3, 20)).collect();
    reg.add_episodes(run, &eps).await;
    let (other, aux) = ([0.25f64; 8], [1.0f64; 8]);
    let rows = json!([[0.5, 1.0, 0.5, 1.0, 0.5, 1.0, 0.5, 1.0], other, aux]);
    reg.complete_run(run, &rows, &["s0", "s1", "aux"]).await;
    for first in [Some(6), None] {
        let id = reg
            .create_run(&run_body("cell-7", 0.1, &[], "scratch"))
            .await;
        let eps: Vec<Value> = (1..=8)
            .map(|i| episode(i, -20.0, first.is_some_and(|f| i >= f), 20))
            .collect();
        reg.add_episodes(id, &eps).await;
        reg.complete_run(id, &json!([aux]), &["aux"]).await;
    }

    let dom = dump_dom(reg.url(&format!("/models/{minus}"))).await;
    assert!(dom.contains("id=\"descendants\""), "{dom}");
    assert!(dom.contains(&format!("href=\"/models/{child}\"")), "{dom}");
    assert!(!dom.contains("id=\"parents\""), "{dom}");
    assert_eq!(dom.matches("class=\"source-use\"").count(), 1, "{dom}");
    let memory = &dom[dom.find("id=\"transfer-memory\"").unwrap()..];
    assert!(
        memory.contains(&format!("href=\"/runs/{run}\"")),
        "{memory}"
    );
    assert!(memory.contains("0.750"), "{memory}");
    assert!(memory.contains("6.00 over 2 run(s), 1 never"), "{memory}");

    let dom = dump_dom(reg.url(&format!("/models/{child}"))).await;
    assert!(dom.contains("<h1>Aggregate"), "{dom}");
    assert_eq!(dom.matches("class=\"lineage-node\"").count(), 2, "{dom}");
    let parents = &dom[dom.find("id=\"parents\"").unwrap()..];
    let (a, b) = (parents.find(&minus).unwrap(), parents.find(&plus).unwrap());
    assert!(a < b, "θ row order: {parents}");
    assert!(!dom.contains("id=\"built-on-yanked\""));

    // Yanking a parent marks the child on its page and in the list.
    let (s, _) = reg.yank(&plus, &reg.writer, "drifted").await;
    assert_eq!(s, 200);
    let dom = dump_dom(reg.url(&format!("/models/{child}"))).await;
    assert!(dom.contains("id=\"built-on-yanked\""), "{dom}");
    let dom = dump_dom(reg.url("/")).await;
    assert_eq!(dom.matches("built-on-yanked\"").count(), 1, "{dom}");
}

#[tokio::test]
async fn a_published_model_and_its_run_link_each_other() {
    let _ = chromium(); // fail early with the install hint
    let reg = TestRegistry::start().await;
    let (sources, run, cell_7) = common::learned_run(&reg).await;
    let unpublished = reg
        .create_run(&run_body("cell-7", 0.1, &sources, "transam"))
        .await;
    let model = reg
        .upload_model_with(
            &cell_7,
            aggregate_bytes(3, "sim", 0.1, 8, &sources),
            &format!("cell=cell-7&run={run}"),
        )
        .await;

    let dom = dump_dom(reg.url(&format!("/models/{model}"))).await;
    let learned = &dom[dom.find("id=\"learned-in\"").expect(&dom)..];
    let learned = &learned[..learned.find("</p>").unwrap()];
    assert!(
        learned.contains(&format!("<a href=\"/runs/{run}\">run #{run}</a>")),
        "{learned}"
    );
    assert!(
        learned.contains("cell-7") && learned.contains("φ=+0.10"),
        "{learned}"
    );
    // A source names no run.
    let dom = dump_dom(reg.url(&format!("/models/{}", sources[0]))).await;
    assert!(!dom.contains("id=\"learned-in\""), "{dom}");

    let dom = dump_dom(reg.url(&format!("/runs/{run}"))).await;
    let published = &dom[dom.find("id=\"published-model\"").expect(&dom)..];
    assert!(
        published.starts_with(&format!(
            "id=\"published-model\">Published as model <a href=\"/models/{model}\"><code>{}</code></a>",
            &model[..12]
        )),
        "{published}"
    );
    let dom = dump_dom(reg.url(&format!("/runs/{unpublished}"))).await;
    assert!(!dom.contains("id=\"published-model\""), "{dom}");

    // The target page's run list links the published run to its model, and only it.
    let dom = dump_dom(reg.url("/targets?driver=sim&phi=0.1")).await;
    let runs = &dom[dom.find("id=\"runs\"").unwrap()..];
    let rows: Vec<&str> = runs.split("<tr class=\"run\">").skip(1).collect();
    assert_eq!(rows.len(), 2, "{runs}");
    let published: Vec<&str> = rows
        .iter()
        .map(|r| {
            let cell = &r[r.find("class=\"published\">").unwrap()..];
            &cell[..cell.find("</td>").unwrap()]
        })
        .collect();
    assert!(rows[0].contains(&format!("href=\"/runs/{run}\"")), "{runs}");
    assert!(
        published[0].contains(&format!("href=\"/models/{model}\"")),
        "{runs}"
    );
    assert!(published[1].ends_with('—'), "{runs}");
}
