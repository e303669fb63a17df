//! The OpenAPI document is a contract the server keeps: schemathesis (pinned in
//! `.ci/test`) runs every check over every operation — the examples, coverage, fuzzing and
//! stateful phases, at least 200 examples each — against a real registry on loopback with
//! seeded models and runs, and must find nothing.
//!
//! Three allowances, all stated in the generated `schemathesis.toml` below:
//! - `positive_data_acceptance` also accepts 422 on the four operations whose bodies have
//!   rules JSON Schema cannot state (a model file's strict-reader rules; a run's sources
//!   must be registered models of its state dimension; θ_agg must have K + 1 rows of D; a
//!   token's expiry must lie in the future). Everywhere else a schema-valid request that
//!   is refused for its values fails the test.
//! - `use_after_free` is off for `yank_history` alone: `DELETE …/yank` (un-yank) ends a
//!   model's current yank, not the resource that `GET …/yank` reads, which is the model's
//!   yank *history*; that outlives an un-yank by design (nothing is ever deleted).
//! - The runner's admin token gets a row id far above any other (a placeholder row is
//!   inserted first), so that the fuzzer's `DELETE /api/v1/tokens/{id}` with small ids
//!   does not revoke the token the run itself uses.
//!
//! `SCHEMATHESIS_PYTHON` picks the Python that has schemathesis (default `python3`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::process::Command;

use common::model_bytes;
use serde_json::json;
use transam_registry::auth::Scope;
use transam_testkit::registry::TestRegistry;
use transam_testkit::requests::{episode, run_body};

/// The schemathesis version `.ci/test` installs; the run's numbers are those of this one.
const SCHEMATHESIS: &str = "4.32.5";
const SEED: &str = "20261215";
const EXAMPLES_PER_OPERATION: &str = "200";

/// Operations whose bodies have rules that span fields or need the database: 422 there
/// is the server refusing a schema-valid body for such a rule (server/src/contract.rs).
const CROSS_FIELD_RULES: [&str; 4] = ["upload_model", "create_run", "complete_run", "create_token"];

fn config() -> String {
    // Longer stateful scenarios than the default 6 steps: create a run, then append,
    // complete and read it; upload or list, then patch, yank, un-yank and read.
    let stateful = "[phases.stateful]\nmax-steps = 20\n\n".to_string();
    stateful
        + &CROSS_FIELD_RULES
            .iter()
            .map(|op| {
                format!(
                    "[[operations]]\ninclude-operation-id = \"{op}\"\n\
                 checks.positive_data_acceptance.expected-statuses = \
                 [\"2xx\", \"401\", \"403\", \"404\", \"409\", \"422\"]\n\n"
                )
            })
            .collect::<String>()
        + "[[operations]]\ninclude-operation-id = \"yank_history\"\n\
           checks.use_after_free.enabled = false\n\n"
}

fn python() -> String {
    std::env::var("SCHEMATHESIS_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn schemathesis(args: &[&str], cwd: &std::path::Path) -> std::process::Output {
    Command::new(python())
        .arg("-c")
        .arg("import sys; from schemathesis.cli import schemathesis; sys.exit(schemathesis())")
        .args(args)
        .current_dir(cwd)
        .env("NO_COLOR", "1")
        .output()
        .expect("python3 runs")
}

/// Two models, a completed run over both and a running scratch run, so that the reads and
/// the links have something to find.
async fn seed(reg: &TestRegistry) {
    let a = reg
        .upload_model(model_bytes(1, -0.3, 8, &[8], 1), "cell=line-1&tags=sim")
        .await;
    let b = reg
        .upload_model_with(&reg.admin, model_bytes(2, 0.3, 8, &[8], 1), "cell=line-2")
        .await;
    let id = reg
        .create_run(&run_body("cell-7", 0.0, &[a, b], "transam"))
        .await;
    reg.add_episodes(
        id,
        &[episode(1, -3.0, false, 12), episode(2, -3.0, true, 12)],
    )
    .await;
    let theta = json!(vec![vec![0.5; 8]; 3]);
    reg.complete_run(id, &theta, &["line-1", "line-2", "aux"])
        .await;
    reg.create_run(&run_body("cell-7", 0.6, &[], "scratch"))
        .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schemathesis_finds_nothing_in_any_phase() {
    let work = tempfile::tempdir().unwrap();
    let version = schemathesis(&["--version"], work.path());
    let printed = String::from_utf8_lossy(&version.stdout).to_string();
    assert!(
        version.status.success() && printed.contains(SCHEMATHESIS),
        "schemathesis {SCHEMATHESIS} not found for {} (got {printed:?}, {}): install it with \
         `python3 -m pip install schemathesis=={SCHEMATHESIS}` (.ci/test does), or point \
         SCHEMATHESIS_PYTHON at a Python that has it",
        python(),
        String::from_utf8_lossy(&version.stderr).trim(),
    );

    // The fuzzer sends thousands of requests a minute with one token: no rate limit here.
    let reg = TestRegistry::start_with(|c| c.limits.rate_limit = None).await;
    seed(&reg).await;
    sqlx::query(
        "INSERT INTO tokens (id, name, principal, token_hash, scopes, created_at, revoked_at) \
         VALUES (7340032000000000, 'id-offset', 'id-offset', 'not-a-hash', 'admin', 0, 0)",
    )
    .execute(&reg.server.state().db)
    .await
    .unwrap();
    if transam_testkit::postgres::enabled() {
        // SQLite numbers the next token after the largest id; PostgreSQL's identity
        // sequence is moved there by hand.
        sqlx::query("SELECT setval(pg_get_serial_sequence('tokens', 'id'), 7340032000000000)")
            .execute(&reg.server.state().db)
            .await
            .unwrap();
    }
    let token = reg.server.token("schemathesis", &[Scope::Admin]).await;

    std::fs::write(work.path().join("schemathesis.toml"), config()).unwrap();
    let url = reg.url("/api/v1/openapi.json");
    let header = format!("Authorization: Bearer {token}");
    let out = schemathesis(
        &[
            "--config-file",
            "schemathesis.toml",
            "run",
            &url,
            "-H",
            &header,
            "--checks",
            "all",
            "--phases",
            "examples,coverage,fuzzing,stateful",
            "--max-examples",
            EXAMPLES_PER_OPERATION,
            "--seed",
            SEED,
            "--generation-database",
            "none",
            "--workers",
            "1",
            "--no-color",
        ],
        work.path(),
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "schemathesis found failures:\n{stdout}\n{stderr}"
    );
    // Its summary says how many operations it selected and tested: all of the document's.
    let selected = stdout
        .lines()
        .find_map(|l| l.trim().strip_prefix("Selected: "))
        .and_then(|s| s.split_once('/'))
        .map(|(a, b)| (a.trim().to_string(), b.trim().to_string()));
    let Some((selected, total)) = selected else {
        panic!("no 'Selected: N/M' in schemathesis's summary:\n{stdout}");
    };
    assert_eq!(selected, total, "operations left out:\n{stdout}");
    assert!(
        stdout.contains(&format!("Tested: {total}")),
        "not every operation was tested:\n{stdout}"
    );
    assert!(total.parse::<usize>().unwrap_or(0) >= 20, "{stdout}");
    println!("{stdout}");
}
