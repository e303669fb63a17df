//! The whole loop over loopback: the real registry in-process, the `transam` command line
//! in-process — push, list, pull, run with live reports, read the run back; a registry
//! that goes away mid-run; wrong tokens and unreachable registries; bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::time::{Duration, Instant};

use transam::registry::cache::{self, Fetched};
use transam::registry::outbox;
use transam_e2e::{CutProxy, FakeServer, digest_of, tiny_source, transam};
use transam_registry::auth::Scope;
use transam_testkit::registry::Registry;
use transam_testkit::session::TINY_E2E;

/// A registry in a temp dir with the token of the cell `cell-under-test` (it may also
/// push) and two sources pushed by their lines.
struct Fixture {
    tmp: tempfile::TempDir,
    reg: Registry,
    token: String,
    url: String,
    /// Digests of the sources on line-a (φ = −0.6) and line-b (φ = 0.6).
    digests: (String, String),
}

fn fixture() -> Fixture {
    let tmp = tempfile::tempdir().unwrap();
    let reg = Registry::start(&tmp.path().join("registry"));
    let (url, token) = (reg.url(), reg.cell_token("cell-under-test"));
    let digests = push_two(&reg, tmp.path());
    Fixture {
        tmp,
        reg,
        token,
        url,
        digests,
    }
}

/// Two tiny sources (φ = −0.6 on line-a, 0.6 on line-b), each pushed with its line's
/// token; returns their digests.
fn push_two(reg: &Registry, dir: &Path) -> (String, String) {
    let a = tiny_source(dir, -0.6, "line-a");
    let b = tiny_source(dir, 0.6, "line-b");
    let url = reg.url();
    for (f, line) in [(&a, "line-a"), (&b, "line-b")] {
        let token = reg.token(line, &[Scope::ModelsRead, Scope::ModelsWrite]);
        transam(&at(
            &url,
            &token,
            &["push", f.to_str().unwrap(), "--tag", "stage=test"],
        ))
        .unwrap();
    }
    (digest_of(&a), digest_of(&b))
}

/// `args` followed by the registry's address and token.
fn at<'a>(url: &'a str, token: &'a str, args: &[&'a str]) -> Vec<&'a str> {
    let mut all = args.to_vec();
    all.extend(["--registry", url, "--token", token]);
    all
}

/// `transam pull --phi PHI --k K --cache CACHE` against `url`.
fn pull(url: &str, token: &str, phi: &str, k: &str, cache: &str) -> anyhow::Result<()> {
    transam(&at(
        url,
        token,
        &["pull", "--phi", phi, "--k", k, "--cache", cache],
    ))
}

fn run_args<'a>(
    out: &'a str,
    sources: &'a str,
    episodes: &'a str,
    url: &'a str,
    token: &'a str,
) -> Vec<&'a str> {
    let mut args = vec![
        "run",
        "--phi",
        "0.3",
        "--sources",
        sources,
        "--seeds",
        "1",
        "--episodes",
        episodes,
        "--out",
        out,
        "--report",
        "--registry",
        url,
        "--token",
        token,
        "--target-cell",
        "cell-under-test",
    ];
    args.extend_from_slice(&TINY_E2E);
    args
}

#[test]
fn push_pull_run_report_and_read_back() {
    let Fixture {
        tmp,
        reg,
        token,
        url,
        digests: (da, db),
    } = fixture();

    // Pushing the same bytes again is not new, and listing filters by tag and φ.
    let client = reg.client(&token);
    let listed = client
        .list_models(&transam::registry::client::ModelQuery {
            tag: Some("stage:test".into()),
            phi_min: Some(0.0),
            ..Default::default()
        })
        .unwrap();
    assert_eq!(
        listed.iter().map(|m| m.digest.as_str()).collect::<Vec<_>>(),
        [db.as_str()]
    );

    // Pull by nearest into a private cache: both files, named by digest.
    let cache_dir = tmp.path().join("cache");
    let cache_text = cache_dir.to_str().unwrap();
    pull(&url, &token, "0.3", "2", cache_text).unwrap();
    let pa = cache::cached_path(&cache_dir, &da);
    let pb = cache::cached_path(&cache_dir, &db);
    assert_eq!(digest_of(&pa), da);
    assert_eq!(digest_of(&pb), db);
    // A second pull revalidates (304) instead of downloading.
    let env = transam::envs::EnvChoice {
        kind: transam::envs::EnvKind::Sim,
        phi: 0.3,
        cell: None,
    };
    let again = transam::registry::pull::pull(
        &client,
        &env,
        2,
        &transam::registry::pull::Selection::Nearest,
        &cache_dir,
    )
    .unwrap();
    assert_eq!(again.fetched, [Fetched::Cached, Fetched::Cached]);
    // φ=0.6 is nearer to 0.3 than −0.6: row order follows the ranking.
    assert_eq!(again.models[0].digest, db);

    // Best fit: rank by one-step error on one random-action episode of the target.
    let ranking_path = tmp.path().join("rank.json");
    let best = transam::registry::pull::pull(
        &client,
        &env,
        1,
        &transam::registry::pull::Selection::BestFit {
            seed: 7,
            ranking: ranking_path.clone(),
        },
        &cache_dir,
    )
    .unwrap();
    let ranking = best.ranking.as_ref().unwrap();
    assert_eq!(ranking.candidates.len(), 2);
    assert!(ranking.candidates[0].error <= ranking.candidates[1].error);
    assert!(
        ranking
            .candidates
            .iter()
            .all(|c| c.error.is_finite() && c.error > 0.0)
    );
    assert!(ranking.transitions > 0);
    assert_eq!(best.models[0].digest, ranking.candidates[0].digest);
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&ranking_path).unwrap()).unwrap();
    assert_eq!(on_disk["candidates"].as_array().unwrap().len(), 2);

    // The same ranking from the command line, as a cell would make it.
    let cli_ranking = tmp.path().join("rank-cli.json");
    transam(&at(
        &url,
        &token,
        &[
            "pull",
            "--phi",
            "0.3",
            "--k",
            "1",
            "--select",
            "best-fit",
            "--seed",
            "7",
            "--ranking",
            cli_ranking.to_str().unwrap(),
            "--cache",
            cache_text,
        ],
    ))
    .unwrap();
    let from_cli: transam::registry::select::Ranking =
        serde_json::from_str(&std::fs::read_to_string(&cli_ranking).unwrap()).unwrap();
    assert_eq!(&from_cli, ranking, "same seed, same target, same ranking");

    // Run 3 episodes with live reports; the best-fit ranking goes into the report.
    let out = tmp.path().join("out");
    let sources = format!("{},{}", pb.display(), pa.display());
    let mut args = run_args(out.to_str().unwrap(), &sources, "3", &url, &token);
    args.extend_from_slice(&["--selection", cli_ranking.to_str().unwrap()]);
    transam(&args).unwrap();

    let state = outbox::load_state(&outbox::report_dir(&out)).unwrap();
    assert_eq!(
        state.sent,
        1 + 3 + 1,
        "create, 3 episodes, complete all acknowledged"
    );
    let id = state.runs[&0];
    let run = client.get_run(id).unwrap();
    assert_eq!(run.status, "completed");
    assert_eq!(run.target_cell, "cell-under-test");
    assert_eq!(run.method, "transam");
    let sources: Vec<&str> = run.sources.iter().map(|s| s.digest.as_str()).collect();
    assert_eq!(sources, [db.as_str(), da.as_str()]);
    assert_eq!(
        run.episodes.iter().map(|e| e.index).collect::<Vec<_>>(),
        [1, 2, 3]
    );
    let theta = run.theta_agg.as_ref().unwrap();
    assert_eq!(theta.len(), 3, "K+1 rows");
    assert!(theta.iter().all(|row| row.len() == run.state_dim as usize));
    let labels = run.row_labels.as_ref().unwrap();
    assert_eq!(labels.len(), 3);
    assert_eq!(labels[2], "aux");
    // The reported metrics are the local ones.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let local_first = summary["first_success"][0].as_u64().map(|v| v as u32);
    assert_eq!(run.first_success, local_first);
    let local_returns: Vec<f64> = summary["return_mean"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let reported: Vec<f64> = run.episodes.iter().map(|e| e.ep_return).collect();
    assert_eq!(reported.len(), local_returns.len());
    for (r, l) in reported.iter().zip(&local_returns) {
        assert!(
            (r - l).abs() <= 1e-9 * l.abs().max(1.0),
            "reported return {r} vs local {l}"
        );
    }
    let up_to = run.success_up_to.as_ref().unwrap();
    assert_eq!(up_to["5"], if local_first.is_some() { 1.0 } else { 0.0 });

    // The run as read back carries the ranking: every candidate, best first, with its
    // one-step error, and which θ_agg row each became.
    let selection = run.selection.as_ref().expect("the ranking was reported");
    assert_eq!(selection.method, "best-fit");
    assert_eq!(selection.seed, Some(7));
    assert_eq!(selection.transitions, Some(ranking.transitions as u32));
    assert_eq!(selection.candidates.len(), ranking.candidates.len());
    for (i, (got, want)) in selection
        .candidates
        .iter()
        .zip(&ranking.candidates)
        .enumerate()
    {
        assert_eq!(got.rank as usize, i + 1);
        assert_eq!(got.digest, want.digest);
        assert_eq!(got.one_step_error, Some(want.error));
        assert_eq!(got.cell, want.cell);
        let row = [db.as_str(), da.as_str()]
            .iter()
            .position(|d| *d == want.digest)
            .map(|p| p as u32);
        assert_eq!(got.source_position, row);
    }
    assert!(out.join("selection.json").exists());
}

#[test]
fn registry_outage_mid_run_loses_nothing_and_duplicates_nothing() {
    let Fixture {
        tmp,
        mut reg,
        token,
        digests: (da, db),
        ..
    } = fixture();
    let dir = tmp.path().to_path_buf();
    let sources = format!(
        "{},{}",
        dir.join("source-line-a.safetensors").display(),
        dir.join("source-line-b.safetensors").display()
    );
    let out = tmp.path().join("out");
    let out_text = out.to_str().unwrap().to_string();
    // The run reports through a proxy that lets four exchanges through — the check of whom
    // the token acts for, the lookup of an earlier run with the session's key, the
    // creation, the first episode — and then cuts, however fast the run is; the registry
    // also restarts meanwhile.
    let proxy = CutProxy::start(reg.addr(), 4);
    let (url2, token2) = (proxy.url(), token.clone());
    let runner =
        std::thread::spawn(move || transam(&run_args(&out_text, &sources, "6", &url2, &token2)));

    // Wait until the run queued something the registry has not seen.
    let report = outbox::report_dir(&out);
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        if let (Ok(lines), Ok(state)) = (outbox::read_lines(&report), outbox::load_state(&report))
            && state.sent == 2
            && lines.len() > state.sent
        {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "nothing was queued during the outage: state {:?}, {:?} lines, {} exchanges forwarded",
            outbox::load_state(&report).map(|s| s.sent),
            outbox::read_lines(&report).map(|l| l.len()),
            proxy.forwarded()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(
        proxy.forwarded(),
        4,
        "the principal check, lookup, creation and episode 1 got through"
    );
    reg.stop();
    std::thread::sleep(Duration::from_millis(1500));
    reg.restart();
    proxy.restore();
    runner.join().unwrap().unwrap();

    let state = outbox::load_state(&report).unwrap();
    let run = reg.client(&token).get_run(state.runs[&0]).unwrap();
    assert_eq!(run.status, "completed");
    assert_eq!(
        run.episodes.iter().map(|e| e.index).collect::<Vec<_>>(),
        [1, 2, 3, 4, 5, 6]
    );
    let sources: Vec<&str> = run.sources.iter().map(|s| s.digest.as_str()).collect();
    assert_eq!(sources, [da.as_str(), db.as_str()]);
    // Exactly one run was created for the session.
    let runs = reg
        .client(&token)
        .find_runs("cell-under-test", "sim", 0.3, "transam")
        .unwrap();
    assert_eq!(runs.len(), 1);
}

#[test]
fn wrong_token_and_unreachable_registry_keep_local_results() {
    let Fixture {
        tmp,
        reg,
        token,
        url,
        digests: (_, _),
    } = fixture();
    let sources = format!(
        "{},{}",
        tmp.path().join("source-line-a.safetensors").display(),
        tmp.path().join("source-line-b.safetensors").display()
    );

    // Wrong token: refused at the run's creation, the run itself finishes locally.
    let out = tmp.path().join("wrong-token");
    let err = transam(&run_args(
        out.to_str().unwrap(),
        &sources,
        "2",
        &url,
        "tam_not-a-real-token",
    ))
    .unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains("report --resume"), "{text}");
    assert!(out.join("summary.json").exists(), "local results kept");
    // Sending with the right token completes it.
    let resend = [
        "report",
        "--resume",
        out.to_str().unwrap(),
        "--token",
        &token,
    ];
    transam(&resend).unwrap();
    let state = outbox::load_state(&outbox::report_dir(&out)).unwrap();
    assert_eq!(
        reg.client(&token).get_run(state.runs[&0]).unwrap().status,
        "completed"
    );
    // Resuming again is a no-op and still succeeds.
    transam(&resend).unwrap();

    // Unreachable registry (nothing listens on the port): bounded retries, then a clear error.
    let dead = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let dead_url = format!("http://{}", dead.local_addr().unwrap());
    drop(dead);
    let out = tmp.path().join("unreachable");
    let mut args = run_args(out.to_str().unwrap(), &sources, "2", &dead_url, &token);
    args.extend_from_slice(&["--report-grace", "1"]);
    let err = transam(&args).unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains("still queued"), "{text}");
    assert!(out.join("summary.json").exists(), "local results kept");
    assert_eq!(
        outbox::read_lines(&outbox::report_dir(&out)).unwrap().len(),
        1 + 2 + 1
    );
    // Later, against the real registry, everything arrives.
    transam(&at(
        &url,
        &token,
        &["report", "--resume", out.to_str().unwrap()],
    ))
    .unwrap();
    let state = outbox::load_state(&outbox::report_dir(&out)).unwrap();
    let run = reg.client(&token).get_run(state.runs[&0]).unwrap();
    assert_eq!(run.status, "completed");
    assert_eq!(run.episodes.len(), 2);
}

#[test]
fn bad_input_is_refused_clearly() {
    let Fixture {
        tmp,
        reg,
        token,
        url,
        digests: (da, _),
    } = fixture();
    let cache_dir = tmp.path().join("cache");
    let cache_text = cache_dir.to_str().unwrap();

    // A URL that is not the registry.
    let html = FakeServer::start(|_| {
        (
            "404 Not Found".into(),
            "text/html".into(),
            b"<html>nope</html>".to_vec(),
        )
    });
    let err = transam(&at(&html.url(), &token, &["models", "list"])).unwrap_err();
    assert!(
        format!("{err:#}").contains("does not look like a TRANS-AM registry"),
        "{err:#}"
    );

    // A token without the scope.
    let read_only = reg.token("reader", &[Scope::ModelsRead]);
    let file = tmp.path().join("source-line-a.safetensors");
    let err = transam(&at(&url, &read_only, &["push", file.to_str().unwrap()])).unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains("403") && text.contains("scope"), "{text}");

    // K larger than the matching models: the message lists what exists.
    let err = pull(&url, &token, "0", "3", cache_text).unwrap_err();
    let text = format!("{err:#}");
    assert!(
        text.contains("only 2 matching") && text.contains(&da[..12]),
        "{text}"
    );
    assert!(
        !cache_dir.exists() || std::fs::read_dir(&cache_dir).unwrap().next().is_none(),
        "no partial state"
    );

    // A corrupt cache entry is removed and fetched again.
    pull(&url, &token, "-0.6", "1", cache_text).unwrap();
    let cached = cache::cached_path(&cache_dir, &da);
    let mut bytes = std::fs::read(&cached).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0xff;
    std::fs::write(&cached, &bytes).unwrap();
    let client = reg.client(&token);
    let (path, how) = cache::fetch(&client, &cache_dir, &da).unwrap();
    assert_eq!(how, Fetched::Replaced);
    assert_eq!(digest_of(&path), da);

    // A server that serves wrong bytes: refused after one retry, nothing left in the cache.
    let record = serde_json::to_vec(&client.get_model(&da).unwrap()).unwrap();
    let liar = FakeServer::start(move |path| {
        if path.ends_with("/download") {
            (
                "200 OK".into(),
                "application/octet-stream".into(),
                b"not the model".to_vec(),
            )
        } else {
            ("200 OK".into(), "application/json".into(), record.clone())
        }
    });
    let liar_cache = tmp.path().join("liar-cache");
    let err = transam(&at(
        &liar.url(),
        &token,
        &[
            "pull",
            "--phi",
            "0",
            "--k",
            "1",
            "--select",
            &da,
            "--cache",
            liar_cache.to_str().unwrap(),
        ],
    ))
    .unwrap_err();
    assert!(
        format!("{err:#}").contains("failed digest verification twice"),
        "{err:#}"
    );
    assert_eq!(
        liar.hits.load(std::sync::atomic::Ordering::SeqCst),
        3,
        "one lookup, two downloads"
    );
    assert!(!cache::cached_path(&liar_cache, &da).exists());

    // A malformed or mismatched --selection file: refused before the run starts, naming
    // the file; nothing is run, written or reported.
    let sources = format!(
        "{},{}",
        tmp.path().join("source-line-a.safetensors").display(),
        tmp.path().join("source-line-b.safetensors").display()
    );
    let broken = tmp.path().join("broken-ranking.json");
    std::fs::write(&broken, "{\"candidates\": \"not a list\"").unwrap();
    let other_target = tmp.path().join("other-target.json");
    std::fs::write(
        &other_target,
        serde_json::to_string(&transam::registry::select::Ranking {
            target_driver: "sim".into(),
            target_phi: -1.2,
            seed: 0,
            transitions: 10,
            candidates: vec![],
        })
        .unwrap(),
    )
    .unwrap();
    for (file, why) in [(&broken, "not a ranking"), (&other_target, "target_phi")] {
        let out = tmp.path().join("bad-selection");
        let mut args = run_args(out.to_str().unwrap(), &sources, "2", &url, &token);
        args.extend_from_slice(&["--selection", file.to_str().unwrap()]);
        let text = format!("{:#}", transam(&args).unwrap_err());
        assert!(
            text.contains(file.file_name().unwrap().to_str().unwrap()) && text.contains(why),
            "{text}"
        );
        assert!(!out.join("summary.json").exists(), "nothing ran");
        assert!(!outbox::report_dir(&out).exists(), "nothing queued");
    }
    assert!(
        client
            .find_runs("cell-under-test", "sim", 0.3, "transam")
            .unwrap()
            .is_empty(),
        "nothing reported"
    );
}
