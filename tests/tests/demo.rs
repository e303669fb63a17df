//! `transam demo` over loopback: what it refuses before learning anything (a URL that is
//! not a registry, a closed port, a token without the scopes, a port already taken), and
//! that a cached source failing verification is learned again instead of used.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use clap::Parser;
use transam::cli::demo::run_with;
use transam::cli::{Cli, Command};
use transam::demo::{self, DemoConfig, SourceOrigin};
use transam_e2e::{FakeServer, transam};
use transam_registry::auth::Scope;
use transam_testkit::registry::Registry;
use transam_testkit::session::{TINY_E2E, session_args};

/// `transam demo ARGS` with [`TINY_DEMO`], parsed.
fn demo_args(args: &[&str]) -> DemoConfig {
    let mut argv = vec!["transam", "demo"];
    argv.extend_from_slice(args);
    argv.extend_from_slice(&TINY_DEMO);
    match Cli::try_parse_from(argv).unwrap().command {
        Command::Demo(a) => a,
        _ => unreachable!(),
    }
}

/// The demo's own settings for a tiny run: two episodes on sources of two episodes and 16
/// hidden units.
const TINY_DEMO: [&str; 6] = [
    "--episodes",
    "2",
    "--source-episodes",
    "2",
    "--hidden",
    "16",
];

/// The e2e tests' tiny MBRL settings as the demo takes them.
fn tiny_session() -> transam::cli::common::SessionArgs {
    session_args(&TINY_E2E)
}

/// Source files (learned or cached) under a demo cache.
fn cached_sources(cache: &Path) -> Vec<std::path::PathBuf> {
    let dir = cache.join("demo");
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut files: Vec<_> = entries
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    files.sort();
    files
}

/// `transam demo` against `registry` with `token`: the error text. Nothing may be learned.
fn refused(cache: &Path, registry: &str, token: &str) -> String {
    let err = transam(&[
        "demo",
        "--no-serve",
        "--registry",
        registry,
        "--token",
        token,
        "--cache",
        cache.to_str().unwrap(),
    ])
    .unwrap_err();
    assert!(
        cached_sources(cache).is_empty(),
        "nothing is learned before the registry is checked"
    );
    format!("{err:#}")
}

#[test]
fn a_url_that_is_not_a_registry_is_refused_before_learning() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let html = FakeServer::start(|_| {
        (
            "404 Not Found".into(),
            "text/html".into(),
            b"<html>no registry here</html>".to_vec(),
        )
    });
    let text = refused(&cache, &html.url(), "tam_anything");
    assert!(text.contains(&html.url()), "{text}");
    assert!(
        text.contains("does not look like a TRANS-AM registry"),
        "{text}"
    );

    // A closed port.
    let dead = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let dead_url = format!("http://{}", dead.local_addr().unwrap());
    drop(dead);
    let text = refused(&cache, &dead_url, "tam_anything");
    assert!(text.contains(&dead_url), "{text}");
    assert!(text.contains("cannot reach"), "{text}");
}

#[test]
fn a_token_that_is_not_admin_is_refused_before_learning() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let reg = Registry::start(&tmp.path().join("registry"));

    // The demo mints a token per line and one for the cell, so it needs admin.
    for (principal, scopes) in [
        ("reader", vec![Scope::ModelsRead]),
        (
            "cell",
            vec![Scope::ModelsRead, Scope::ModelsWrite, Scope::RunsWrite],
        ),
    ] {
        let token = reg.token(principal, &scopes);
        let text = refused(&cache, &reg.url(), &token);
        assert!(text.contains("is not admin"), "{text}");
        assert!(
            text.contains(&format!("acting for \"{principal}\"")),
            "{text}"
        );
        assert!(text.contains(&reg.url()), "{text}");
    }

    let text = refused(&cache, &reg.url(), "tam_not-a-real-token");
    assert!(text.contains("401"), "{text}");

    // The checks changed nothing on the registry.
    let admin = reg.token("admin", &[Scope::Admin]);
    let client = reg.client(&admin);
    assert!(client.list_models(&Default::default()).unwrap().is_empty());
    assert!(
        client.has_scope(Scope::RunsWrite).unwrap(),
        "admin holds every scope"
    );
}

#[test]
fn a_port_in_use_is_named_with_a_hint() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let bind = format!("127.0.0.1:{port}");
    let err = transam(&[
        "demo",
        "--no-serve",
        "--bind",
        &bind,
        "--cache",
        cache.to_str().unwrap(),
    ])
    .unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains(&format!("port {port}")), "{text}");
    assert!(text.contains("already in use"), "{text}");
    assert!(text.contains("--bind"), "{text}");
    assert!(cached_sources(&cache).is_empty());
    drop(taken);
}

/// A tiny demo run with a fixed cache.
fn tiny_demo(cache: &Path, out: &Path) -> demo::DemoOutcome {
    let args = demo_args(&[
        "--no-serve",
        "--bind",
        "127.0.0.1:0",
        "--cache",
        cache.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--sessions",
        "1",
    ]);
    run_with(args, &tiny_session()).unwrap()
}

#[test]
fn a_cached_source_failing_verification_is_relearned_never_used() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let out = tmp.path().join("out");

    let first = tiny_demo(&cache, &out);
    assert_eq!(
        first.sources,
        vec![SourceOrigin::Trained, SourceOrigin::Trained]
    );
    // demo.json holds both methods, paired on the same seeds, each reported as a run.
    let json: demo::DemoResult =
        serde_json::from_slice(&std::fs::read(&first.json).unwrap()).unwrap();
    assert_eq!(json, first.result);
    assert_eq!(json.seeds, vec![0]);
    assert_eq!(json.never_counts_as, 3);
    for method in ["scratch", "transam"] {
        let m = &json.methods[method];
        assert_eq!(m.first_success.len(), 1, "{method}");
        assert_eq!(m.runs.len(), 1, "{method} reported");
    }
    assert_eq!(json.methods["transam"].weight_rows.len(), 3);
    assert!(json.methods["scratch"].weight_rows.is_empty());
    // TRANS-AM's sessions published what they learned; scratch learns no aggregate.
    assert_eq!(json.methods["transam"].published.len(), 1);
    assert!(json.methods["scratch"].published.is_empty());
    assert!(
        json.target_page.ends_with("/targets?driver=sim&phi=0.3"),
        "{}",
        json.target_page
    );

    // Same settings: the cache is used.
    let again = tiny_demo(&cache, &out);
    assert_eq!(
        again.sources,
        vec![SourceOrigin::Reused, SourceOrigin::Reused]
    );
    // Deterministic: the same sources and seeds give the same first successes.
    assert_eq!(again.result.methods, {
        let mut m = first.result.methods.clone();
        // Run ids, and the published models' digests (their files say when they were
        // made), are the only things that differ.
        for (name, r) in &mut m {
            r.runs = again.result.methods[name].runs.clone();
            r.published = again.result.methods[name].published.clone();
        }
        m
    });

    // One file truncated, one with a flipped byte that still parses as a model file.
    let files = cached_sources(&cache);
    assert_eq!(files.len(), 2, "{files:?}");
    let bytes = std::fs::read(&files[0]).unwrap();
    std::fs::write(&files[0], &bytes[..bytes.len() / 2]).unwrap();
    let mut bytes = std::fs::read(&files[1]).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x01;
    std::fs::write(&files[1], &bytes).unwrap();

    let relearned = tiny_demo(&cache, &out);
    for origin in &relearned.sources {
        match origin {
            SourceOrigin::Relearned(reason) => {
                assert!(reason.contains("sha256"), "{reason}");
            }
            other => panic!("expected a relearned source, got {other:?}"),
        }
    }
    // The relearned files are whole again, and used next time.
    let fourth = tiny_demo(&cache, &out);
    assert_eq!(
        fourth.sources,
        vec![SourceOrigin::Reused, SourceOrigin::Reused]
    );
}

/// GET `url` (http://host:port/path) over a plain socket: (status line, body).
fn http_get(url: &str) -> (String, String) {
    use std::io::{Read, Write};
    let rest = url.strip_prefix("http://").unwrap();
    let (host, path) = rest.split_at(rest.find('/').unwrap());
    let mut stream = std::net::TcpStream::connect(host).unwrap();
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    stream.read_to_string(&mut text).unwrap();
    let status = text.lines().next().unwrap_or("").to_string();
    (status, text)
}

#[test]
fn against_a_running_registry_both_methods_are_reported_and_compared() {
    let tmp = tempfile::tempdir().unwrap();
    let reg = Registry::start(&tmp.path().join("registry"));
    let (url, token) = (reg.url(), reg.token("ops", &[Scope::Admin]));
    let args = demo_args(&[
        "--no-serve",
        "--registry",
        &url,
        "--token",
        &token,
        "--cache",
        tmp.path().join("cache").to_str().unwrap(),
        "--out",
        tmp.path().join("out").to_str().unwrap(),
        "--sessions",
        "2",
    ]);
    let outcome = run_with(args, &tiny_session()).unwrap();
    let client = reg.client(&token);
    for method in ["scratch", "transam"] {
        let runs = client
            .find_runs(demo::TARGET_CELL, "sim", 0.3, method)
            .unwrap();
        assert_eq!(runs.len(), 2, "{method}: one run per seed");
        for r in &runs {
            assert_eq!(r.status, "completed", "{method}");
            assert_eq!(r.episodes.len(), 2, "{method}");
        }
        let mut ids: Vec<i64> = runs.iter().map(|r| r.id).collect();
        ids.sort();
        let mut reported: Vec<i64> = outcome.result.methods[method]
            .runs
            .values()
            .copied()
            .collect();
        reported.sort();
        assert_eq!(ids, reported, "{method}: demo.json names the runs");
        // Each TRANS-AM run names the model it published, as demo.json does.
        let published = &outcome.result.methods[method].published;
        for (seed, id) in &outcome.result.methods[method].runs {
            let run = runs.iter().find(|r| r.id == *id).unwrap();
            assert_eq!(
                run.published_model.as_ref(),
                published.get(seed),
                "{method}"
            );
        }
        assert_eq!(published.len(), if method == "transam" { 2 } else { 0 });
    }
    assert_eq!(
        outcome.result.target_page,
        format!("{url}/targets?driver=sim&phi=0.3")
    );
    let (status, page) = http_get(&outcome.result.target_page);
    assert!(status.contains("200"), "{status}");
    assert!(
        page.contains("scratch") && page.contains("transam"),
        "the target page compares both methods"
    );
    for digest in outcome.result.methods["transam"].published.values() {
        assert!(
            page.contains(&format!("/models/{digest}")),
            "the target page links the published model {digest}"
        );
    }
}
