//! The dependency boundaries ARCHITECTURE.md states as invariants, checked on the real
//! dependency graph: a change that crosses one fails here, not in review.
//!
//! `cargo tree` rather than walking `cargo metadata` by hand: it resolves features for the
//! one package it is given, exactly as `cargo build -p PKG` does, where `cargo metadata`
//! unifies them across the workspace (whose server needs axum).

// A failed `cargo tree` should panic with its cause.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeSet;
use std::process::Command;

/// Crate names in `package`'s normal and build dependency tree (`extra`: feature flags).
fn dependencies(package: &str, extra: &[&str]) -> BTreeSet<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "tree",
            "-p",
            package,
            "-e",
            "normal,build",
            "--prefix",
            "none",
        ])
        .args(extra)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    transam_testkit::process::ok(&out)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_owned)
        .collect()
}

/// `package`'s dependency tree (`extra`: feature flags) holds every crate of `required`
/// and none of `forbidden`.
fn check_tree(package: &str, extra: &[&str], required: &[&str], forbidden: &[&str]) {
    let names = dependencies(package, extra);
    for krate in required {
        assert!(
            names.contains(*krate),
            "{krate} is missing from {package}'s dependency tree: {names:?}"
        );
    }
    for krate in forbidden {
        assert!(
            !names.contains(*krate),
            "{krate} is in {package}'s dependency tree: {names:?}"
        );
    }
}

/// The registry's own stack (tower and tower-http are not here: reqwest uses them too).
const SERVER_SIDE: [&str; 6] = [
    "transam-registry",
    "axum",
    "sqlx",
    "sqlx-sqlite",
    "libsqlite3-sys",
    "utoipa",
];

#[test]
fn the_cell_without_the_embedded_registry_links_no_server_crate() {
    let flags = ["--no-default-features"];
    check_tree("transam", &flags, &["transam-registry-api"], &SERVER_SIDE);
}

/// The README's first command (`cargo run --release -p transam -- demo`) builds the
/// embedded registry without its `s3` feature: no object store, no TLS stack (the
/// previous attempt's object_store built aws-lc-sys, about five minutes of C).
#[test]
fn the_demo_build_links_no_object_store_or_tls() {
    let tls = [
        "object_store",
        "rustls",
        "ring",
        "hyper-rustls",
        "aws-lc-sys",
        "aws-lc-rs",
    ];
    check_tree("transam", &[], &["transam-registry"], &tls);
}

/// The registry's own build has the S3 store, on rustls with ring, never aws-lc.
#[test]
fn the_registry_reaches_s3_without_aws_lc() {
    let s3 = ["object_store", "rustls", "ring"];
    check_tree("transam-registry", &[], &s3, &["aws-lc-sys", "aws-lc-rs"]);
}

/// The check above can fail: the default build does pull the server in.
#[test]
fn the_default_cell_build_links_the_embedded_registry() {
    check_tree("transam", &[], &["transam-registry", "axum", "sqlx"], &[]);
}

#[test]
fn the_registry_never_links_the_simulator_the_planner_or_the_cell() {
    let cell_side = [
        "transam",
        "transam-sim",
        "boxdd",
        "transam-planner",
        "transam-ur5",
        "reqwest",
    ];
    check_tree("transam-registry", &[], &["transam-models"], &cell_side);
}

#[test]
fn the_learning_core_does_no_network_and_no_async() {
    let network = ["tokio", "reqwest", "hyper", "axum", "sqlx", "transam-env"];
    check_tree("transam-models", &[], &[], &network);
}

#[test]
fn the_planner_knows_no_environment() {
    let environments = ["transam-env", "transam-sim", "transam-ur5", "boxdd"];
    check_tree("transam-planner", &[], &[], &environments);
}

#[test]
fn the_wire_types_need_no_framework() {
    let frameworks = ["utoipa", "axum", "sqlx", "tokio", "reqwest"];
    check_tree("transam-registry-api", &[], &[], &frameworks);
}

/// Rust files under `dir`, recursively.
fn rust_files(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|x| x == "rs") {
            out.push(path);
        }
    }
}

/// The cell reaches the server crate through one door, `embedded.rs`, which re-exports
/// what the demo needs. Everything else speaks the API crate.
#[test]
fn the_cell_uses_the_server_crate_only_through_the_embedded_registry() {
    let client_src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../client/src");
    let mut files = Vec::new();
    rust_files(&client_src, &mut files);
    assert!(files.len() > 20, "{files:?}");
    let allowed = ["embedded.rs"];
    for path in files {
        let text = std::fs::read_to_string(&path).unwrap();
        let relative = path.strip_prefix(&client_src).unwrap().to_string_lossy();
        if text.contains("transam_registry::") {
            assert!(
                allowed.contains(&relative.as_ref()),
                "{relative} uses transam_registry:: (only {allowed:?} may)"
            );
        }
    }
}

/// The client library exports what its binary (`cli`) and the end-to-end tests (the demo,
/// the registry's cell side, the environment choice) need; the rest is private, so no
/// test or example reaches into the loop's internals.
#[test]
fn the_client_library_exports_only_what_its_binary_and_tests_use() {
    let lib = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../client/src/lib.rs");
    let text = std::fs::read_to_string(&lib).unwrap();
    let public: Vec<&str> = text
        .lines()
        .filter_map(|l| l.strip_prefix("pub mod "))
        .map(|l| l.trim_end_matches(';'))
        .collect();
    assert_eq!(
        public,
        ["cli", "demo", "envs", "registry"],
        "{}",
        lib.display()
    );
    assert!(
        !text.contains("pub use"),
        "client/src/lib.rs re-exports something"
    );
}
