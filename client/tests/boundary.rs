//! The cell's dependency boundary (ARCHITECTURE.md, "the cell needs only the API"): built
//! without `embedded-registry`, `transam` links the registry's wire types and no
//! server-side crate.
//!
//! `cargo tree` rather than walking `cargo metadata` by hand: it resolves features for the
//! one package it is given, exactly as `cargo build -p transam --no-default-features` does,
//! where `cargo metadata` unifies them across the workspace (whose server needs axum).

// A failed `cargo tree` should panic with its cause.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeSet;
use std::process::Command;

/// Crate names in `transam`'s normal and build dependency tree for `features`.
fn dependency_names(extra: &[&str]) -> BTreeSet<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "tree",
            "-p",
            "transam",
            "-e",
            "normal,build",
            "--prefix",
            "none",
        ])
        .args(extra)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_owned)
        .collect()
}

/// The server's own stack (tower and tower-http are not here: reqwest uses them too).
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
    let names = dependency_names(&["--no-default-features"]);
    assert!(names.contains("transam-registry-api"), "{names:?}");
    for krate in SERVER_SIDE {
        assert!(
            !names.contains(krate),
            "{krate} is in the cell's tree: {names:?}"
        );
    }
}

/// The check above can fail: the default build does pull the server in.
#[test]
fn the_default_build_links_the_embedded_registry() {
    let names = dependency_names(&[]);
    for krate in ["transam-registry", "axum", "sqlx"] {
        assert!(names.contains(krate), "{krate} missing: {names:?}");
    }
}
