//! Yanking from the cell's side, over loopback with the real registry in-process:
//! `transam models yank` takes a model out of `transam pull`'s choice (unless
//! `--include-yanked`), a pinned digest still pulls, `transam models unyank` puts it back;
//! bad yanks are refused naming what was wrong.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use transam::registry::cache;
use transam::registry::client::ModelQuery;
use transam_e2e::{digest_of, tiny_source, transam};
use transam_testkit::registry::Registry;

/// `transam pull --phi 0.3 --k K` into `cache` with `extra` flags.
fn pull(url: &str, token: &str, k: &str, cache: &Path, extra: &[&str]) -> anyhow::Result<()> {
    let mut args = vec![
        "pull",
        "--registry",
        url,
        "--token",
        token,
        "--phi",
        "0.3",
        "--k",
        k,
        "--cache",
        cache.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    transam(&args)
}

fn cached(cache: &Path, digest: &str) -> bool {
    cache::cached_path(cache, digest).exists()
}

#[test]
fn pull_skips_a_yanked_model_unless_asked_or_pinned() {
    let tmp = tempfile::tempdir().unwrap();
    let reg = Registry::start(&tmp.path().join("registry"));
    // line-b's token yanks line-b's model; line-a pushes its own.
    let (url, token) = (reg.url(), reg.cell_token("line-b"));
    let line_a = reg.cell_token("line-a");
    // φ = 0.6 is the nearest to the target φ = 0.3; φ = −0.6 the other.
    let far = tiny_source(tmp.path(), -0.6, "line-a");
    let near = tiny_source(tmp.path(), 0.6, "line-b");
    for (f, pusher) in [(&far, &line_a), (&near, &token)] {
        transam(&[
            "push",
            f.to_str().unwrap(),
            "--registry",
            &url,
            "--token",
            pusher,
        ])
        .unwrap();
    }
    let (df, dn) = (digest_of(&far), digest_of(&near));
    let c = tmp.path().join("cache-before");
    pull(&url, &token, "1", &c, &[]).unwrap();
    assert!(cached(&c, &dn) && !cached(&c, &df), "nearest first");

    // Yank the nearest: pull takes the other one.
    transam(&[
        "models",
        "yank",
        &dn,
        "--reason",
        "gripper slipped while recording",
        "--registry",
        &url,
        "--token",
        &token,
    ])
    .unwrap();
    let c = tmp.path().join("cache-yanked");
    pull(&url, &token, "1", &c, &[]).unwrap();
    assert!(
        cached(&c, &df) && !cached(&c, &dn),
        "the yanked model is skipped"
    );
    // Best-fit ranks only what is not yanked.
    let ranking = tmp.path().join("rank.json");
    pull(
        &url,
        &token,
        "1",
        &c,
        &[
            "--select",
            "best-fit",
            "--ranking",
            ranking.to_str().unwrap(),
        ],
    )
    .unwrap();
    let ranked: transam::registry::select::Ranking =
        serde_json::from_str(&std::fs::read_to_string(&ranking).unwrap()).unwrap();
    assert_eq!(
        ranked
            .candidates
            .iter()
            .map(|c| c.digest.as_str())
            .collect::<Vec<_>>(),
        [df.as_str()]
    );
    // Two sources are more than the registry offers now; the message lists what is left.
    let err = pull(&url, &token, "2", &tmp.path().join("cache-k2"), &[]).unwrap_err();
    let text = format!("{err:#}");
    assert!(
        text.contains("only 1 matching") && text.contains(&df[..12]),
        "{text}"
    );
    // Unless yanked models are asked for …
    let c = tmp.path().join("cache-include");
    pull(&url, &token, "1", &c, &["--include-yanked"]).unwrap();
    assert!(cached(&c, &dn), "--include-yanked lets nearest choose it");
    // … or its digest is pinned, as a lockfile pins a yanked crate.
    let c = tmp.path().join("cache-pinned");
    pull(&url, &token, "1", &c, &["--select", &dn]).unwrap();
    assert!(cached(&c, &dn), "a pinned digest still pulls");
    let client = reg.client(&token);
    let record = client.get_model(&dn).unwrap();
    let yank = record.yanked.as_ref().unwrap();
    assert_eq!(yank.reason, "gripper slipped while recording");
    assert_eq!(yank.by, "line-b");
    let warning = transam::registry::pull::yank_warning(
        &record,
        &transam::registry::pull::Selection::Digests(vec![dn.clone()]),
    )
    .unwrap();
    assert!(
        warning.contains("yanked") && warning.contains("pins its digest"),
        "{warning}"
    );
    // Listings leave it out unless asked.
    let listed = |include_yanked| {
        client
            .list_models(&ModelQuery {
                include_yanked,
                ..ModelQuery::default()
            })
            .unwrap()
            .len()
    };
    assert_eq!((listed(false), listed(true)), (1, 2));

    // Bad yanks, each refused with what was wrong.
    let yank = |digest: &str, reason: &str| {
        transam(&[
            "models",
            "yank",
            digest,
            "--reason",
            reason,
            "--registry",
            &url,
            "--token",
            &token,
        ])
        .map_err(|e| format!("{e:#}"))
    };
    let err = yank(&dn, "again").unwrap_err();
    assert!(
        err.contains("409") && err.contains("already yanked"),
        "{err}"
    );
    let err = yank(&df, "").unwrap_err();
    assert!(err.contains("422") && err.contains("reason"), "{err}");
    let err = yank("line-b-latest", "x").unwrap_err();
    assert!(
        err.contains("DIGEST") && err.contains("not a sha256 digest"),
        "{err}"
    );
    let err = yank(&"0".repeat(64), "x").unwrap_err();
    assert!(err.contains("404"), "{err}");
    let reader = reg.token("reader", &[transam_registry::auth::Scope::ModelsRead]);
    let err = transam(&[
        "models",
        "yank",
        &df,
        "--reason",
        "x",
        "--registry",
        &url,
        "--token",
        &reader,
    ])
    .unwrap_err();
    let err = format!("{err:#}");
    assert!(err.contains("403") && err.contains("scope"), "{err}");

    // Un-yank: pull chooses it again; un-yanking twice is refused.
    let unyank = || {
        transam(&[
            "models",
            "unyank",
            &dn,
            "--registry",
            &url,
            "--token",
            &token,
        ])
        .map_err(|e| format!("{e:#}"))
    };
    unyank().unwrap();
    let c = tmp.path().join("cache-after");
    pull(&url, &token, "1", &c, &[]).unwrap();
    assert!(cached(&c, &dn) && !cached(&c, &df), "nearest again");
    let err = unyank().unwrap_err();
    assert!(err.contains("409") && err.contains("not yanked"), "{err}");
    let history = client.yank_history(&dn).unwrap();
    let actions: Vec<(&str, &str)> = history
        .events
        .iter()
        .map(|e| (e.action.as_str(), e.by.as_str()))
        .collect();
    assert_eq!(actions, [("yank", "line-b"), ("unyank", "line-b")]);
}
